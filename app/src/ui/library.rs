//! Saved states and drawings: list, load into the simulator, use as targets, delete, export,
//! import. Kept in browser storage across reloads.

use leptos::prelude::*;
use wasm_bindgen::JsCast;

use super::Shared;
use crate::browser;
use crate::design::DesignItem;
use crate::library::{EntryKind, Library};
use crate::units;

fn draw_thumbnails(lib: &Library) {
    for e in &lib.entries {
        let px: Vec<u8> = e
            .image()
            .iter()
            .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
            .collect();
        browser::put_frame_u8(&format!("thumb-{}", e.id), &px);
    }
}

/// The library panel: saved states and drawings, import and export, target sets.
pub fn section(sh: Shared) -> impl IntoView {
    let library = sh.targets.library;
    Effect::new(move |_| library.with(draw_thumbnails));
    let export = move |_| {
        let text = sh.targets.library.with_untracked(|l| l.to_json());
        match browser::download("scr-library.json", text.as_bytes(), "application/json") {
            Ok(()) => sh.say(
                false,
                format!(
                    "exported {} entries",
                    sh.targets.library.with_untracked(|l| l.entries.len())
                ),
            ),
            Err(e) => sh.say(true, format!("export failed: {e}")),
        }
    };
    let import = move |ev: leptos::ev::Event| import_file(sh, ev);
    // The user's own saved states and drawings (an imported set's targets are in its group).
    let own_entries = move || {
        let own: Vec<_> = library
            .get()
            .entries
            .into_iter()
            .filter(|e| e.group.is_none())
            .collect();
        own
    };
    view! {
        <section class="panel" id="library">
            <h2>"Saved states and drawings"</h2>
            <p class="help" id="help-library">"Your targets, kept in this browser: use one as a plan target, load it back into the simulator, rename, export or import them."</p>
            <div class="buttons">
                <button id="export" on:click=export>"export…"</button>
                <label class="file">"import… "<input type="file" id="import-file" accept=".json" on:change=import /></label>
                <span class="count" id="library-count">{move || format!("{} saved", library.with(|l| l.entries.iter().filter(|e| e.group.is_none()).count()))}</span>
            </div>
            <ul class="entries">
                <For each=own_entries key=|e| e.id let:e>
                    {entry_row(sh, e)}
                </For>
            </ul>
            <h3>"Trajectories"</h3>
            <p class="help">"Target sets bring named trajectories: plan one to see the very targets of the evaluation report. Their targets stay in the set's group."</p>
            <div class="buttons">
                <label>"the evaluation's target sets "
                    <select id="target-set">
                        {scr_core::control::CONTROL_PRESETS.iter().map(|p| view! { <option value=*p>{*p}</option> }).collect_view()}
                    </select></label>
                <button id="add-target-set" on:click=move |_| add_shipped_set(sh)>"add the set"</button>
            </div>
            <ul class="groups" id="target-groups">
                {move || library.with(|l| l.groups()).into_iter().map(|(g, n)| {
                    let name = g.clone();
                    let remove = move |_| remove_group(sh, &name);
                    view! { <li class="group"><span class="label">{format!("set `{g}`: {n} targets")}</span><button class="remove-group" on:click=remove>"remove the set"</button></li> }
                }).collect_view()}
            </ul>
            <ul class="trajectories">
                <For each=move || library.get().trajectories key=|t| t.name.clone() let:t>
                    {
                        let design = t.design.clone();
                        let detail = format!("{}, {} targets, designed with {}", t.design.preset, t.design.items.len(),
                            if t.designed.model.is_empty() { "a recording".to_string() } else { t.designed.model.clone() });
                        let name = t.name.clone();
                        let plan_it = move |_| {
                            sh.planning.design.set(design.clone());
                            sh.say(false, format!("trajectory `{name}` set as the targets (see Planning)"));
                        };
                        view! {
                            <li class="trajectory">
                                <span class="label">{t.name.clone()}</span>
                                <small>{detail}</small>
                                <button class="use-trajectory" on:click=plan_it>"plan this"</button>
                            </li>
                        }
                    }
                </For>
            </ul>
        </section>
    }
}

/// Adds one of the evaluation's target sets (served next to the page, `targets/<name>.json`)
/// to the library, in its own group.
fn add_shipped_set(sh: Shared) {
    let Some(name) = browser::document()
        .and_then(|d| d.get_element_by_id("target-set"))
        .and_then(|e| e.dyn_into::<web_sys::HtmlSelectElement>().ok())
        .map(|s| s.value())
    else {
        return;
    };
    leptos::task::spawn_local(async move {
        let url = format!("targets/{name}.json");
        let parsed = crate::fetch::bytes(&url).await.and_then(|b| {
            std::str::from_utf8(&b)
                .map_err(|_| format!("{url} is not text"))
                .and_then(|t| Library::from_json(t).map_err(|e| format!("{url}: {e}")))
        });
        match parsed {
            Ok(set) => sh.edit_library(|lib| {
                let n = lib.merge_set(set, &name);
                Ok(format!(
                    "added the target set `{name}`: {n} targets, its trajectories below"
                ))
            }),
            Err(e) => sh.say(true, format!("the target set `{name}` was not added: {e}")),
        }
    });
}

/// Removes an imported set: its targets and its trajectories (a design using them says so).
fn remove_group(sh: Shared, group: &str) {
    let group = group.to_owned();
    sh.edit_library(move |lib| {
        let gone: Vec<u64> = lib
            .entries
            .iter()
            .filter(|e| e.group.as_deref() == Some(group.as_str()))
            .map(|e| e.id)
            .collect();
        lib.entries.retain(|e| !gone.contains(&e.id));
        lib.trajectories
            .retain(|t| !t.design.items.iter().any(|i| gone.contains(&i.entry)));
        Ok(format!("removed the set `{group}` ({} targets)", gone.len()))
    });
}

/// Merges a library file chosen in the file input (imports get fresh ids).
fn import_file(sh: Shared, ev: leptos::ev::Event) {
    let Some(input) = ev.target().and_then(|t| t.dyn_into::<web_sys::HtmlInputElement>().ok()) else {
        return;
    };
    leptos::task::spawn_local(async move {
        match browser::read_file(&input).await {
            Ok((name, bytes)) => {
                let parsed = std::str::from_utf8(&bytes)
                    .map_err(|_| "not a text file".to_string())
                    .and_then(Library::from_json);
                match parsed {
                    Ok(other) => sh.edit_library(|lib| {
                        let group = name.trim_end_matches(".json");
                        let n = lib.merge_set(other, group);
                        Ok(format!("imported {n} entries from {name}"))
                    }),
                    Err(e) => sh.say(true, format!("{name}: {e}; nothing was imported")),
                }
            }
            Err(e) => sh.say(true, e),
        }
        input.set_value("");
    });
}

/// What an entry's row says about it: model and pressures, flagged when outside the loaded
/// models' training range (tracked: the flag follows the range as the models load).
fn entry_detail(sh: Shared, kind: &EntryKind) -> String {
    match kind {
        EntryKind::State(s) => {
            let p: Vec<f64> = s.pressures.iter().map(|&v| v as f64).collect();
            let kpa: Vec<String> = p.iter().map(|&v| format!("{:.0}", units::kpa(v))).collect();
            let extra = !units::extrapolated(&p, &sh.live.range.get()).is_empty();
            format!(
                "{}, {} kPa{}",
                s.model,
                kpa.join("/"),
                if extra { ", extrapolated" } else { "" }
            )
        }
        EntryKind::Drawing { .. } => "drawing (static target)".to_string(),
        EntryKind::Observation { pressures, source, .. } => {
            let kpa: Vec<String> = pressures
                .iter()
                .map(|&v| format!("{:.0}", units::kpa(v as f64)))
                .collect();
            format!("recorded frame ({source}), {} kPa", kpa.join("/"))
        }
    }
}

/// One saved state or drawing with its thumbnail and buttons.
fn entry_row(sh: Shared, e: crate::library::Entry) -> impl IntoView {
    let id = e.id;
    let kind = e.kind.clone();
    let target = move |_| {
        sh.planning.design.update(|d| {
            d.items.push(DesignItem {
                entry: id,
                time_s: None,
            })
        });
        sh.say(false, "added to the targets (see Planning)");
    };
    let draw_from = move |_| {
        let _ = super::drawing::start_from(&sh, id);
    };
    let delete = move |_| {
        sh.edit_library(|lib| {
            Ok(if lib.remove(id) {
                "deleted".into()
            } else {
                String::new()
            })
        });
        sh.planning.design.update(|d| d.items.retain(|i| i.entry != id));
    };
    view! {
        <li class="entry">
            <canvas id=format!("thumb-{}", e.id) width="64" height="64"></canvas>
            // Tracked: a renamed entry keeps its row (keyed by id), its label follows.
            <span class="label">{move || sh.targets.library.with(|l| l.get(id).map(|e| e.label.clone()).unwrap_or_default())}</span>
            <small>{move || entry_detail(sh, &kind)}</small>
            <button on:click=move |_| load_entry(sh, id)>"load"</button>
            <button class="use-target" on:click=target>"use as target"</button>
            <button on:click=draw_from>"draw from"</button>
            <button class="rename" on:click=move |_| rename_entry(sh, id)>"rename"</button>
            <button class="delete" on:click=delete>"delete"</button>
        </li>
    }
}

/// "rename": asks for the new label (refused when blank or taken, with the reason).
fn rename_entry(sh: Shared, id: u64) {
    let old = sh
        .targets
        .library
        .with_untracked(|l| l.get(id).map(|e| e.label.clone()))
        .unwrap_or_default();
    let Some(new) = web_sys::window().and_then(|w| w.prompt_with_message_and_default("new label", &old).ok().flatten())
    else {
        return;
    };
    sh.edit_library(|lib| {
        lib.rename(id, &new)
            .map(|_| format!("renamed `{old}` to `{}`", new.trim()))
    });
}

/// "load": a state into its model and the sliders, a drawing into the canvas, a recorded
/// frame's pressures into the sliders.
fn load_entry(sh: Shared, id: u64) {
    let Some(e) = sh.targets.library.with_untracked(|l| l.get(id).cloned()) else {
        return;
    };
    match &e.kind {
        EntryKind::State(s) => {
            for (k, p) in sh.live.kpa.iter().zip(&s.pressures) {
                k.set(units::kpa(*p as f64));
            }
            let mut sim = sh.live.sim.write_value();
            match sim.iter_mut().find(|m| m.name == s.model) {
                Some(m) => match m.set_state(&s.z, &s.z_dot) {
                    Ok(()) => {
                        sh.show(vec![m.name.clone()]);
                        sh.say(false, format!("loaded `{}` into {}", e.label, s.model));
                    }
                    Err(err) => sh.say(true, err),
                },
                None => sh.say(
                    true,
                    format!(
                        "`{}` was saved from model {}, which is not loaded; its pressures were set",
                        e.label, s.model
                    ),
                ),
            }
        }
        EntryKind::Drawing { .. } => {
            let _ = super::drawing::start_from(&sh, id);
        }
        EntryKind::Observation { pressures, .. } => {
            // A recorded frame has no latent state: set the pressures that made it.
            for (k, p) in sh.live.kpa.iter().zip(pressures) {
                k.set(units::kpa(*p as f64));
            }
            sh.say(
                false,
                format!("`{}` is a recorded frame: its pressures were set", e.label),
            );
        }
    }
}

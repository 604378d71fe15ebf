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
    view! {
        <section class="panel" id="library">
            <h2>"Saved states and drawings"</h2>
            <p class="help" id="help-library">"Your targets, kept in this browser: use one as a plan target, load it back into the simulator, rename, export or import them."</p>
            <div class="buttons">
                <button id="export" on:click=export>"export…"</button>
                <label class="file">"import… "<input type="file" id="import-file" accept=".json" on:change=import /></label>
                <span class="count" id="library-count">{move || format!("{} saved", library.with(|l| l.entries.len()))}</span>
            </div>
            <ul class="entries">
                <For each=move || library.get().entries key=|e| e.id let:e>
                    {entry_row(sh, e)}
                </For>
            </ul>
            <h3>"Trajectories"</h3>
            <p class="help">"Target sets (e.g. the evaluation report's, in static/targets/) bring named trajectories: plan one to see the very targets of the report."</p>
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
                        let n = lib.merge(other);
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

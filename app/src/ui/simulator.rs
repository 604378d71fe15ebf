//! The live simulator: pressure sliders (kPa, beyond the training range, flagged, never
//! clamped), the models side by side with their overlays, save-state buttons, the latent plot,
//! the model picker and file loader.

use leptos::prelude::*;
use wasm_bindgen::JsCast;

use super::Shared;

use crate::browser::{self, Line};
use crate::library::EntryKind;
use crate::live::LiveModel;
use crate::plot::COLOURS;
use crate::units;

/// Plots `m`'s latent trail on the latent canvas.
pub fn draw_latents(m: &LiveModel) {
    let l = m.latent.len();
    let series: Vec<Vec<f64>> = (0..l)
        .map(|i| {
            m.trail
                .iter()
                .map(|z| z.get(i).copied().unwrap_or(0.0) as f64)
                .collect()
        })
        .collect();
    let lines: Vec<Line> = series
        .iter()
        .enumerate()
        .map(|(i, s)| Line {
            values: s,
            colour: COLOURS[i % 10],
            dashed: i >= 10,
            name: "",
        })
        .collect();
    let title = format!(
        "{}: latents z over the last 5 s (z0 blue, z1 orange, ... as in tab10)",
        m.name
    );
    browser::plot(
        "latent-plot",
        &lines,
        None,
        &browser::Axes {
            title: &title,
            y: "latent",
            dt: m.model.config().dt,
            unnamed: "z",
            marks: &[],
        },
    );
}

/// The live simulator panel: sliders, model views, latent plot.
pub fn section(sh: Shared) -> impl IntoView {
    let (running, speed, fps) = (sh.live.running, sh.live.speed, sh.live.fps);
    let (show_centres, show_forces, show_envelope) = (sh.live.show_centres, sh.live.show_forces, sh.live.show_envelope);
    let reset = move |_| {
        for m in sh.live.sim.write_value().iter_mut() {
            m.reset();
        }
        sh.show(sh.model_names());
    };
    view! {
        <section class="panel" id="simulator">
            <h2>"Live simulator"</h2>
            <p class="help" id="help-simulator">"Drag a slider (kPa) and every model predicts the camera image live; save a state to make it a target. A model that leaves what it was trained on is flagged; reset brings it back."</p>
            <div class="controls">
                {sliders(sh)}
                <div class="buttons">
                    <button id="run" on:click=move |_| running.update(|r| *r = !*r)>{move || if running.get() { "pause" } else { "run" }}</button>
                    <button id="reset" on:click=reset>"reset"</button>
                    <label>"speed "
                        <select id="speed" on:change=move |ev| speed.set(event_target_value(&ev).parse().unwrap_or(1.0))>
                            <option value="0.25">"0.25x"</option>
                            <option value="0.5">"0.5x"</option>
                            <option value="1" selected>"1x"</option>
                            <option value="2">"2x"</option>
                            <option value="10">"10x"</option>
                            <option value="60">"60x"</option>
                        </select>
                    </label>
                    <span class="fps" id="fps">{move || if running.get() { format!("{:.0} fps", fps.get()) } else { "paused".to_string() }}</span>
                    <label><input type="checkbox" prop:checked=move || show_centres.get() on:change=move |ev| show_centres.set(event_target_checked(&ev)) />" oscillators"</label>
                    <label><input type="checkbox" prop:checked=move || show_forces.get() on:change=move |ev| show_forces.set(event_target_checked(&ev)) />" forces"</label>
                    <label><input type="checkbox" prop:checked=move || show_envelope.get() on:change=move |ev| show_envelope.set(event_target_checked(&ev)) />" training range of motion"</label>
                </div>
            </div>
            {model_views(sh)}
            <p class="legend">"green: pressure range seen in training; outside it the models extrapolate. Oscillators: the VON's attention centres of mass; forces: the input force on each."</p>
            {model_picker(sh)}
            <canvas id="latent-plot" class="plot" width="640" height="160"></canvas>
            <pre id="bench-result"></pre>
        </section>
    }
}

/// The four pressure sliders in kPa, the training range marked green, values outside it
/// flagged (never clamped).
fn sliders(sh: Shared) -> impl IntoView {
    let (range, kpa) = (sh.live.range, sh.live.kpa);
    let flagged = move || {
        let p: Vec<f64> = kpa.iter().map(|k| units::bar(k.get())).collect();
        units::extrapolated(&p, &range.get())
    };
    let (lo, hi) = units::SLIDER_KPA;
    (0..4)
        .map(|i| {
            let k = kpa[i];
            let marks = move || {
                let [a, b] = range.get()[i];
                format!(
                    "background: linear-gradient(to right, #444 {a}%, #4a8f4a {a}%, #4a8f4a {b}%, #444 {b}%)",
                    a = units::slider_percent(a),
                    b = units::slider_percent(b)
                )
            };
            view! {
                <label class="slider">
                    <span>{format!("p{}", i + 1)}</span>
                    <input type="range" id=format!("slider-{i}") min=lo max=hi step="1" style=marks
                        prop:value=move || k.get()
                        on:input=move |ev| k.set(event_target_value(&ev).parse().unwrap_or(0.0)) />
                    <span class="value">{move || format!("{:.0} kPa", k.get())}</span>
                    <span class="flag">{move || if flagged().contains(&i) { "extrapolating" } else { "" }}</span>
                </label>
            }
        })
        .collect_view()
}

/// Which models are shown, one button per shipped model not loaded yet (a first visit loads
/// two), and the model-file input.
fn model_picker(sh: Shared) -> impl IntoView {
    let models = sh.live.models;
    let unloaded = move || {
        let loaded: Vec<String> = models.get().into_iter().map(|m| m.name).collect();
        let rest: Vec<String> = super::SHIPPED
            .iter()
            .chain(crate::shipped::REAL)
            .filter(|s| !loaded.iter().any(|l| l == *s))
            .map(|s| s.to_string())
            .collect();
        rest
    };
    let load_shipped = move |name: String| {
        leptos::task::spawn_local(async move {
            sh.say(false, format!("loading `{name}`…"));
            match sh.load_shipped(&name).await {
                Ok(()) => {
                    sh.remember_loaded();
                    sh.show(vec![name.clone()]);
                    sh.say(false, format!("loaded `{name}` (kept for the next visit)"));
                }
                Err(e) => sh.say(true, e),
            }
        });
    };
    let load_file = move |ev: leptos::ev::Event| load_model_file(sh, ev);
    view! {
        <div class="buttons">
            <span>"models: "</span>
            <For each=move || models.get() key=|m| (m.name.clone(), m.visible) let:m>
                {
                    let name = m.name.clone();
                    view! {
                        <label class="pick"><input type="checkbox" prop:checked=m.visible
                            on:change=move |ev| {
                                let on = event_target_checked(&ev);
                                models.update(|ms| ms.iter_mut().filter(|x| x.name == name).for_each(|x| x.visible = on));
                            } />{format!(" {}", m.name)}</label>
                    }
                }
            </For>
            <For each=unloaded key=|n| n.clone() let:name>
                {
                    let n2 = name.clone();
                    let title = if name.starts_with("ral_") { "the authors' real-robot checkpoint (RGB, 60 Hz), converted: fetch it" } else { "fetch this shipped model" };
                    view! { <button class="load-model" id=format!("load-{name}") title=title
                        on:click=move |_| load_shipped(n2.clone())>{format!("+ {name}")}</button> }
                }
            </For>
            <label class="file">"load a model file… "<input type="file" id="model-file" accept=".scrmodel" on:change=load_file /></label>
        </div>
    }
}

/// Loads a `.scrmodel` chosen in the file input into the simulator.
fn load_model_file(sh: Shared, ev: leptos::ev::Event) {
    let Some(input) = ev.target().and_then(|t| t.dyn_into::<web_sys::HtmlInputElement>().ok()) else {
        return;
    };
    leptos::task::spawn_local(async move {
        match browser::read_file(&input).await {
            Ok((name, bytes)) => {
                let stem = name.trim_end_matches(".scrmodel").to_owned();
                match sh.add_model(&stem, bytes) {
                    Ok(()) => sh.say(
                        false,
                        format!("loaded model `{stem}` from {name}; this page does not keep it: after a reload, load the file again"),
                    ),
                    Err(e) => sh.say(true, format!("{name} is not a usable model: {e}")),
                }
            }
            Err(e) => sh.say(true, e),
        }
        input.set_value("");
    });
}

/// One figure per shown model, with "save state" and "plot latents".
fn model_views(sh: Shared) -> impl IntoView {
    let (models, plot_model) = (sh.live.models, sh.live.plot_model);
    let visible_models = move || {
        let v: Vec<super::ModelInfo> = models.get().into_iter().filter(|m| m.visible).collect();
        v
    };
    // The large view: the selected model's frame (click a small one, or "plot latents"), zoomed.
    let zoom = RwSignal::new(2.0f64);
    view! {
        <div class="live-area">
        <figure class="big-view">
            <canvas id="big-view" class="view big" width="384" height="384"
                style=move || format!("width: {0}px; height: {0}px", (160.0 * zoom.get()).round())></canvas>
            <figcaption><span id="big-view-name">{move || plot_model.get()}</span>" "
                <select id="big-zoom" on:change=move |ev| zoom.set(event_target_value(&ev).parse().unwrap_or(2.0))>
                    <option value="1.5">"zoom 1.5x"</option>
                    <option value="2" selected>"zoom 2x"</option>
                    <option value="3">"zoom 3x"</option>
                </select>
            </figcaption>
        </figure>
        <div class="views">
            <For each=visible_models key=|m| m.name.clone() let:m>
                {
                    let name = m.name.clone();
                    let save = move |_| save_state(sh, &name);
                    let plot_name = m.name.clone();
                    let (warn_name, reset_name) = (m.name.clone(), m.name.clone());
                    let warning = Memo::new(move |_| sh.live.health.with(|h| h.get(&warn_name).cloned()));
                    let clock_name = m.name.clone();
                    let clock = move || sh.live.clock.with(|c| c.get(&clock_name).copied().unwrap_or(0));
                    let reset_one = move |_| {
                        for x in sh.live.sim.write_value().iter_mut().filter(|x| x.name == reset_name) {
                            x.reset();
                        }
                        sh.show(vec![reset_name.clone()]);
                    };
                    view! {
                        <figure>
                            <canvas id=format!("view-{}", m.name) class="view" width="192" height="192"
                                title="click to show it large" on:click={ let n = m.name.clone(); move |_| plot_model.set(n.clone()) }></canvas>
                            <figcaption>{m.name.clone()}<br/><small>{m.summary.clone()}</small><br/>
                                <small class="clock" title="simulated time since this model's last reset">"t = "<span id=format!("clock-{}", m.name)>{move || clock().to_string()}</span>" s"</small><br/>
                                <button class="save-state" id=format!("save-{}", m.name) on:click=save>"save state"</button>
                                <button on:click=move |_| plot_model.set(plot_name.clone())>"plot latents"</button>
                                <br/><span class="error health" id=format!("health-{}", m.name)>{move || warning.get().unwrap_or_default()}</span>
                                <button id=format!("reset-{}", m.name) class:hidden=move || warning.with(Option::is_none) on:click=reset_one>"reset this model"</button>
                            </figcaption>
                        </figure>
                    }
                }
            </For>
        </div>
        </div>
    }
}

/// Saves model `name`'s current state in the library under a fresh label.
fn save_state(sh: Shared, name: &str) {
    let state = sh
        .live
        .sim
        .read_value()
        .iter()
        .find(|x| x.name == name)
        .map(|x| x.save_state());
    match state {
        Some(Ok(s)) => {
            let label = sh
                .targets
                .library
                .with_untracked(|l| l.fresh_label(&format!("{name} state")));
            sh.edit_library(|lib| {
                lib.add(&label, browser::epoch_ms(), EntryKind::State(s))
                    .map(|_| format!("saved `{label}`"))
            });
        }
        Some(Err(e)) => sh.say(true, e),
        None => {}
    }
}

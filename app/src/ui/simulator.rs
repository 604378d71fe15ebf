//! The live simulator: pressure sliders (kPa, beyond the training range, flagged, never
//! clamped), the models side by side with their overlays, save-state buttons, the latent plot,
//! the model picker and file loader, and the frame-rate benchmark (`?bench=von` / `?bench=all`,
//! on each backend).

use leptos::prelude::*;
use wasm_bindgen::JsCast;

use super::Shared;
use burn::prelude::*;

use crate::backend::Backend;
use crate::browser::{self, Line};
use crate::planner::decode_preview;
use crate::library::EntryKind;
use crate::live::LiveModel;
use crate::plot::COLOURS;
use crate::units;

/// Plots `m`'s latent trail on the latent canvas.
pub fn draw_latents(m: &LiveModel) {
    let l = m.latent.len();
    let series: Vec<Vec<f64>> = (0..l)
        .map(|i| m.trail.iter().map(|z| z.get(i).copied().unwrap_or(0.0) as f64).collect())
        .collect();
    let lines: Vec<Line> = series
        .iter()
        .enumerate()
        .map(|(i, s)| Line {
            values: s,
            colour: COLOURS[i % 10],
            dashed: i >= 10,
        })
        .collect();
    browser::plot("latent-plot", &lines, None, &format!("{}: z over the last 5 s", m.name));
}

/// Measures how many frames per second the live view sustains (step + decode + overlay +
/// readback + draw, back to back) for the VON alone and all models, on the CPU and (where the
/// browser offers it) on WebGPU, and the plan preview's decode of 300 frames on each (at most
/// 20 s); writes
/// the result as JSON into `#bench-result` (read by `tests/benches/live_fps.rs`). The live
/// view is left on the backend it was on.
pub async fn benchmark(sh: Shared, which: &str) {
    let frames = 200usize;
    sh.take_models().await;
    let p = sh.pressures();
    let names = sh.model_names();
    let was = sh.backends.with_untracked(|r| r.live);
    let mut backends = vec![(Backend::Cpu, Device::flex())];
    if let Some(g) = sh.webgpu.read_value().as_ref() {
        backends.push((Backend::WebGpu, g.device.clone()));
    }
    let cases: Vec<(String, Vec<String>)> = match which {
        "von" => vec![("von".into(), vec!["von".into()])],
        "all" => vec![("all".into(), names.clone())],
        _ => vec![("von".into(), vec!["von".into()]), ("all".into(), names.clone())],
    };
    let mut out = serde_json::Map::new();
    for (backend, device) in &backends {
        sh.move_live(*backend, device);
        let mut per = serde_json::Map::new();
        for (label, set) in &cases {
            // Time in the models (step + decode + readback) and in drawing, separately.
            // Up to `n` frames or `budget_ms` (SwiftShader's WebGPU takes seconds per frame).
            let run = |n: usize, budget_ms: f64| {
                let p = p.clone();
                async move {
                    let (mut model_ms, mut draw_ms) = (0.0, 0.0);
                    let start = browser::now_ms();
                    let mut done = 0;
                    for k in 0..n {
                        if k > 0 && browser::now_ms() - start > budget_ms {
                            break;
                        }
                        done += 1;
                        let wave = [0.0, 0.3, 0.6, 0.3][k / 25 % 4];
                        let pk: Vec<f64> = p.iter().enumerate().map(|(c, v)| if c % 2 == 1 { wave } else { *v }).collect();
                        for name in set {
                            let t0 = browser::now_ms();
                            let readout = {
                                let mut sim = sh.sim.write_value();
                                let Some(m) = sim.iter_mut().find(|m| &m.name == name) else { continue };
                                m.advance(&pk, 1).map(|_| m.readout())
                            };
                            let frame = match readout {
                                Ok(r) => r.read().await,
                                Err(e) => Err(e),
                            };
                            let t1 = browser::now_ms();
                            if let (Ok(f), Some(m)) = (frame, sh.sim.write_value().iter_mut().find(|m| &m.name == name)) {
                                m.apply(f);
                                sh.draw_model(m);
                            }
                            model_ms += t1 - t0;
                            draw_ms += browser::now_ms() - t1;
                        }
                    }
                    (model_ms / done as f64, draw_ms / done as f64, done)
                }
            };
            run(20, 3000.0).await;
            let t0 = browser::now_ms();
            let (model_ms, draw_ms, done) = run(frames, 15000.0).await;
            let ms = (browser::now_ms() - t0) / done as f64;
            per.insert(
                label.clone(),
                serde_json::json!({"models": set, "frames": done, "ms_per_frame": ms, "fps": 1000.0 / ms, "model_ms": model_ms, "draw_ms": draw_ms}),
            );
        }
        // The plan preview: 300 frames of a VON latent path, decoded in batches of 64.
        if let Some(m) = sh.sim.read_value().iter().find(|m| m.name == "von") {
            let l = m.model.config().latent_dim;
            let path: Vec<Vec<f32>> = (0..300)
                .map(|k| (0..2 * l).map(|i| m.latent.get(i % l).copied().unwrap_or(0.0) + 0.01 * ((k * (i + 1)) % 17) as f32).collect())
                .collect();
            let model = if *backend == Backend::Cpu { m.model.clone() } else { m.model.clone().to_device(device) };
            let _ = decode_preview(&model, &path[..64], device).await;
            // Batch by batch, stopping after 20 s (a software adapter), per frame decoded.
            let t0 = browser::now_ms();
            let (mut frames, mut ok) = (0, true);
            for batch in path.chunks(64) {
                ok &= decode_preview(&model, batch, device).await.is_ok();
                frames += batch.len();
                if browser::now_ms() - t0 > 20000.0 {
                    break;
                }
            }
            let ms = browser::now_ms() - t0;
            per.insert(
                "preview".into(),
                serde_json::json!({"frames": frames, "ms": ms, "ms_per_frame": ms / frames as f64, "ok": ok}),
            );
        }
        out.insert(if *backend == Backend::Cpu { "cpu" } else { "webgpu" }.into(), serde_json::Value::Object(per));
    }
    if let Some((b, d)) = backends.iter().find(|(b, _)| *b == was) {
        sh.move_live(*b, d);
    }
    sh.busy.set_value(false);
    out.insert("adapter".into(), serde_json::json!(sh.webgpu.read_value().as_ref().map(|g| g.adapter.clone())));
    let text = serde_json::Value::Object(out).to_string();
    leptos::logging::log!("benchmark: {text}");
    if let Some(el) = web_sys::window()
        .and_then(|w| w.document())
        .and_then(|d| d.get_element_by_id("bench-result"))
    {
        el.set_text_content(Some(&text));
    }
}

/// The section.
pub fn section(sh: Shared) -> impl IntoView {
    let range = sh.range;
    let kpa = sh.kpa;
    let flagged = move || {
        let p: Vec<f64> = kpa.iter().map(|k| units::bar(k.get())).collect();
        units::extrapolated(&p, &range.get())
    };
    let (lo, hi) = units::SLIDER_KPA;
    let sliders = (0..4)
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
        .collect_view();

    let reset = {
        move |_| {
            for m in sh.sim.write_value().iter_mut() {
                m.reset();
            }
            sh.show(sh.model_names());
        }
    };
    let load_file = {
        move |ev: leptos::ev::Event| {
            let Some(input) = ev
                .target()
                .and_then(|t| t.dyn_into::<web_sys::HtmlInputElement>().ok())
            else {
                return;
            };
            leptos::task::spawn_local(async move {
                match browser::read_file(&input).await {
                    Ok((name, bytes)) => {
                        let stem = name.trim_end_matches(".scrmodel").to_owned();
                        match sh.add_model(&stem, bytes) {
                            Ok(()) => sh.say(false, format!("loaded model `{stem}` from {name}")),
                            Err(e) => sh.say(true, format!("{name} is not a usable model: {e}")),
                        }
                    }
                    Err(e) => sh.say(true, e),
                }
                input.set_value("");
            });
        }
    };
    let models = sh.models;
    let plot_model = sh.plot_model;
    let (running, speed, fps) = (sh.running, sh.speed, sh.fps);
    let (show_centres, show_forces, show_envelope) = (sh.show_centres, sh.show_forces, sh.show_envelope);
    let sh_views = sh;
    // Shipped models not loaded yet (a first visit loads two): one button each.
    let unloaded = move || {
        let loaded: Vec<String> = models.get().into_iter().map(|m| m.name).collect();
        let rest: Vec<String> = super::SHIPPED.iter().filter(|s| !loaded.iter().any(|l| l == *s)).map(|s| s.to_string()).collect();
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
    let visible_models = move || {
        let v: Vec<super::ModelInfo> = models.get().into_iter().filter(|m| m.visible).collect();
        v
    };

    view! {
        <section class="panel" id="simulator">
            <h2>"Live simulator"</h2>
            <div class="controls">
                {sliders}
                <div class="buttons">
                    <button id="run" on:click=move |_| running.update(|r| *r = !*r)>{move || if running.get() { "pause" } else { "run" }}</button>
                    <button id="reset" on:click=reset>"reset"</button>
                    <label>"speed "
                        <select on:change=move |ev| speed.set(event_target_value(&ev).parse().unwrap_or(1.0))>
                            <option value="0.25">"0.25x"</option>
                            <option value="0.5">"0.5x"</option>
                            <option value="1" selected>"1x"</option>
                            <option value="2">"2x"</option>
                        </select>
                    </label>
                    <span class="fps" id="fps">{move || format!("{:.0} fps", fps.get())}</span>
                    <label><input type="checkbox" prop:checked=move || show_centres.get() on:change=move |ev| show_centres.set(event_target_checked(&ev)) />" oscillators"</label>
                    <label><input type="checkbox" prop:checked=move || show_forces.get() on:change=move |ev| show_forces.set(event_target_checked(&ev)) />" forces"</label>
                    <label><input type="checkbox" prop:checked=move || show_envelope.get() on:change=move |ev| show_envelope.set(event_target_checked(&ev)) />" training range of motion"</label>
                </div>
                <p class="legend">"green: pressure range seen in training; outside it the models extrapolate. Oscillators: the VON's attention centres of mass; forces: the input force on each."</p>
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
                            view! { <button class="load-model" id=format!("load-{name}") title="fetch this shipped model"
                                on:click=move |_| load_shipped(n2.clone())>{format!("+ {name}")}</button> }
                        }
                    </For>
                    <label class="file">"load a model file… "<input type="file" id="model-file" accept=".scrmodel" on:change=load_file /></label>
                </div>
            </div>
            <div class="views">
                <For each=visible_models key=|m| m.name.clone() let:m>
                    {
                        let sh = sh_views;
                        let name = m.name.clone();
                        let save = move |_| {
                            let state = sh.sim.read_value().iter().find(|x| x.name == name).map(|x| x.save_state());
                            match state {
                                Some(Ok(s)) => {
                                    let label = sh.library.with_untracked(|l| l.fresh_label(&format!("{} state", name)));
                                    sh.edit_library(|lib| {
                                        lib.add(&label, browser::epoch_ms(), EntryKind::State(s))
                                            .map(|_| format!("saved `{label}`"))
                                    });
                                }
                                Some(Err(e)) => sh.say(true, e),
                                None => {}
                            }
                        };
                        let plot_name = m.name.clone();
                        view! {
                            <figure>
                                <canvas id=format!("view-{}", m.name) class="view" width="192" height="192"></canvas>
                                <figcaption>{m.name.clone()}<br/><small>{m.summary.clone()}</small><br/>
                                    <button class="save-state" id=format!("save-{}", m.name) on:click=save>"save state"</button>
                                    <button on:click=move |_| plot_model.set(plot_name.clone())>"plot latents"</button>
                                </figcaption>
                            </figure>
                        }
                    }
                </For>
            </div>
            <canvas id="latent-plot" class="plot" width="640" height="160"></canvas>
            <pre id="bench-result"></pre>
        </section>
    }
}

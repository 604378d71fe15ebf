//! The browser app (Leptos, client-side rendering), served by `scr-bridge`.
//!
//! This version has the live simulator: the six shipped models (`models/*.scrmodel`) step in
//! wasm at 50 Hz under four pressure sliders (kPa; beyond the training range, which is
//! marked, with extrapolation flagged and never clamped), side by side, with speed, pause,
//! reset and an FPS readout. Saved states, target design, planning and execution follow.

mod fetch;
mod live;
mod units;

use std::cell::RefCell;
use std::rc::Rc;
use std::time::Duration;

use burn::prelude::*;
use leptos::prelude::*;
use live::LiveModel;
use scr_core::model::file::load_model;
use scr_core::twin::{Twin, TwinConfig};
use wasm_bindgen::{Clamped, JsCast};

/// The shipped models, in display order: the six main presets.
const SHIPPED: &[&str] = scr_core::model::PRESETS.split_at(6).0;

/// What the page shows about a loaded model.
#[derive(Clone, Debug, PartialEq)]
struct Shown {
    name: String,
    summary: String,
}

fn now_ms() -> f64 {
    web_sys::window()
        .and_then(|w| w.performance())
        .map_or(0.0, |p| p.now())
}

fn draw(name: &str, rgba: &[u8], side: u32) {
    let Some(doc) = web_sys::window().and_then(|w| w.document()) else {
        return;
    };
    let Some(canvas) = doc
        .get_element_by_id(&format!("view-{name}"))
        .and_then(|e| e.dyn_into::<web_sys::HtmlCanvasElement>().ok())
    else {
        return;
    };
    let Ok(Some(ctx)) = canvas.get_context("2d") else {
        return;
    };
    let Ok(ctx) = ctx.dyn_into::<web_sys::CanvasRenderingContext2d>() else {
        return;
    };
    if let Ok(img) = web_sys::ImageData::new_with_u8_clamped_array_and_sh(Clamped(rgba), side, side)
    {
        let _ = ctx.put_image_data(&img, 0.0, 0.0);
    }
}

fn rest_image() -> Vec<f32> {
    // The rest observation: the twin's camera at rest (the lab this app is shipped for).
    let mut twin = Twin::new(TwinConfig::default(), 0).expect("default twin config is valid");
    twin.observe()
        .image
        .iter()
        .map(|&v| v as f32 / 255.0)
        .collect()
}

#[component]
fn App() -> impl IntoView {
    let sim: Rc<RefCell<Vec<LiveModel>>> = Rc::new(RefCell::new(Vec::new()));
    let (shown, set_shown) = signal(Vec::<Shown>::new());
    let (status, set_status) = signal(String::from("loading the shipped models…"));
    let (range, set_range) = signal(vec![[0.0f64, 0.0]; 4]);
    let kpa = [
        RwSignal::new(0.1),
        RwSignal::new(0.1),
        RwSignal::new(0.1),
        RwSignal::new(0.1),
    ];
    let (running, set_running) = signal(true);
    let (speed, set_speed) = signal(1.0f64);
    let (fps, set_fps) = signal(0.0f64);

    // Load the models.
    {
        let sim = sim.clone();
        leptos::task::spawn_local(async move {
            let rest = rest_image();
            let mut errors = Vec::new();
            let mut ranges = Vec::new();
            for &name in SHIPPED {
                let url = format!("models/{name}.scrmodel");
                let loaded = match fetch::bytes(&url).await {
                    Ok(bytes) => {
                        load_model(&bytes, &Device::flex()).map_err(|e| format!("{url}: {e}"))
                    }
                    Err(e) => Err(e),
                };
                match loaded.and_then(|m| LiveModel::new(name, m, &rest)) {
                    Ok(live) => {
                        let cfg = live.model.config();
                        if let Some(t) = &cfg.trained {
                            ranges.push(t.pressure_range.clone());
                        }
                        let summary = match &cfg.trained {
                            Some(t) => format!("{} ({} epochs)", t.train_preset, t.epochs),
                            None => "untrained".into(),
                        };
                        draw(name, &live.rgba(), cfg.resolution as u32);
                        set_shown.update(|s| {
                            s.push(Shown {
                                name: name.to_owned(),
                                summary,
                            })
                        });
                        sim.borrow_mut().push(live);
                    }
                    Err(e) => errors.push(e),
                }
            }
            set_range.set(units::union_range(&ranges, 4));
            set_status.set(if errors.is_empty() {
                format!(
                    "{} models running on the CPU backend (wasm)",
                    sim.borrow().len()
                )
            } else {
                format!(
                    "loaded {} models; not loaded: {}",
                    sim.borrow().len(),
                    errors.join("; ")
                )
            });
        });
    }

    // The 50 Hz loop: `speed` dynamics steps of 20 ms per tick (fractional speeds accumulate).
    {
        let sim = sim.clone();
        let carry = Rc::new(RefCell::new(0.0f64));
        let frames = Rc::new(RefCell::new((0u32, now_ms())));
        set_interval(
            move || {
                if !running.get_untracked() {
                    return;
                }
                let p: Vec<f64> = kpa.iter().map(|k| units::bar(k.get_untracked())).collect();
                let mut c = carry.borrow_mut();
                *c += speed.get_untracked();
                let steps = c.floor() as usize;
                *c -= steps as f64;
                if steps == 0 {
                    return;
                }
                for m in sim.borrow_mut().iter_mut() {
                    if m.advance(&p, steps).is_ok() {
                        draw(&m.name, &m.rgba(), m.model.config().resolution as u32);
                    }
                }
                let mut f = frames.borrow_mut();
                f.0 += 1;
                let t = now_ms();
                if t - f.1 >= 1000.0 {
                    set_fps.set(f.0 as f64 * 1000.0 / (t - f.1));
                    *f = (0, t);
                }
            },
            Duration::from_millis(20),
        );
    }

    let reset = {
        let sim = sim.clone();
        move |_| {
            for m in sim.borrow_mut().iter_mut() {
                m.reset();
                draw(&m.name, &m.rgba(), m.model.config().resolution as u32);
            }
        }
    };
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
                    "background: linear-gradient(to right, #ddd {a}%, #8fd18f {a}%, #8fd18f {b}%, #ddd {b}%)",
                    a = units::slider_percent(a),
                    b = units::slider_percent(b)
                )
            };
            view! {
                <label class="slider">
                    <span>{format!("p{}", i + 1)}</span>
                    <input type="range" min=lo max=hi step="1" style=marks
                        prop:value=move || k.get()
                        on:input=move |ev| k.set(event_target_value(&ev).parse().unwrap_or(0.0)) />
                    <span class="value">{move || format!("{:.0} kPa", k.get())}</span>
                    <span class="flag">{move || if flagged().contains(&i) { "extrapolating" } else { "" }}</span>
                </label>
            }
        })
        .collect_view();

    view! {
        <main>
            <h1>"SCR latent control"</h1>
            <p class="status">{move || status.get()}</p>
            <section class="controls">
                {sliders}
                <div class="buttons">
                    <button on:click=move |_| set_running.update(|r| *r = !*r)>{move || if running.get() { "pause" } else { "run" }}</button>
                    <button on:click=reset>"reset"</button>
                    <label>"speed "
                        <select on:change=move |ev| set_speed.set(event_target_value(&ev).parse().unwrap_or(1.0))>
                            <option value="0.25">"0.25x"</option>
                            <option value="0.5">"0.5x"</option>
                            <option value="1" selected>"1x"</option>
                            <option value="2">"2x"</option>
                        </select>
                    </label>
                    <span class="fps">{move || format!("{:.0} fps", fps.get())}</span>
                </div>
                <p class="legend">"green: pressure range seen in training; outside it the models extrapolate"</p>
            </section>
            <section class="views">
                <For each=move || shown.get() key=|m| m.name.clone() let:m>
                    <figure>
                        <canvas id=format!("view-{}", m.name) width="32" height="32"></canvas>
                        <figcaption>{m.name.clone()}<br/><small>{m.summary.clone()}</small></figcaption>
                    </figure>
                </For>
            </section>
        </main>
    }
}

fn main() {
    leptos::mount::mount_to_body(App);
}

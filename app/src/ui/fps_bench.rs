//! The page's frame-rate benchmark (`?bench=von`, `?bench=all`, `?bench=real`, or all without
//! a value): how many frames per second the live view sustains (step + decode + overlay +
//! readback + draw, back to back) for the VON alone, the six shipped models and the authors'
//! real-robot models that are loaded (`?models=...,ral_koopman_abcd,...`), on the CPU and (where the browser
//! offers it) on WebGPU, and the plan preview's decode of 300 frames on each (at most 20 s).
//! The result is JSON in `#bench-result`, read by `tests/benches/live_fps.rs`. Apart from the
//! panels (`ui/`): it drives them, it is not one.

use burn::prelude::*;
use leptos::prelude::*;

use super::Shared;
use crate::backend::Backend;
use crate::browser;
use crate::planner::decode_preview;

/// Frames timed per case (after 20 warm-up frames).
const FRAMES: usize = 200;

/// Runs every case on every backend and publishes the JSON; the live view is left on the
/// backend it was on.
pub async fn benchmark(sh: Shared, which: &str) {
    let live = sh.take_models().await;
    let names = sh.model_names();
    let was = sh.live.backends.with_untracked(|r| r.live);
    let mut backends = vec![(Backend::Cpu, Device::flex())];
    if let Some(g) = sh.live.webgpu.read_value().as_ref() {
        backends.push((Backend::WebGpu, g.device.clone()));
    }
    // The six trained here, and the authors' real-robot models (RGB, 60 Hz) where loaded.
    let shipped: Vec<String> = names
        .iter()
        .filter(|n| crate::shipped::SHIPPED.contains(&n.as_str()))
        .cloned()
        .collect();
    let real: Vec<String> = names
        .iter()
        .filter(|n| crate::shipped::REAL.contains(&n.as_str()))
        .cloned()
        .collect();
    let mut cases: Vec<(String, Vec<String>)> = match which {
        "von" => vec![("von".into(), vec!["von".into()])],
        "all" => vec![("all".into(), shipped)],
        "real" => vec![],
        _ => vec![("von".into(), vec!["von".into()]), ("all".into(), shipped)],
    };
    if !real.is_empty() && matches!(which, "real" | "both" | "") {
        cases.push(("real".into(), real));
    }
    let mut out = serde_json::Map::new();
    for (backend, device) in &backends {
        sh.move_live(*backend, device);
        let mut per = serde_json::Map::new();
        for (label, set) in &cases {
            live_frames(sh, set, 20, 3000.0).await;
            let t0 = browser::now_ms();
            let (model_ms, draw_ms, done) = live_frames(sh, set, FRAMES, 15000.0).await;
            let ms = (browser::now_ms() - t0) / done as f64;
            per.insert(
                label.clone(),
                serde_json::json!({"models": set, "frames": done, "ms_per_frame": ms, "fps": 1000.0 / ms, "model_ms": model_ms, "draw_ms": draw_ms}),
            );
        }
        if let Some(p) = preview_decode(sh, *backend, device).await {
            per.insert("preview".into(), p);
        }
        out.insert(
            if *backend == Backend::Cpu { "cpu" } else { "webgpu" }.into(),
            serde_json::Value::Object(per),
        );
    }
    if let Some((b, d)) = backends.iter().find(|(b, _)| *b == was) {
        sh.move_live(*b, d);
    }
    drop(live);
    out.insert(
        "adapter".into(),
        serde_json::json!(sh.live.webgpu.read_value().as_ref().map(|g| g.adapter.clone())),
    );
    publish(&serde_json::Value::Object(out).to_string());
}

/// Steps, reads back and draws the models of `set` for up to `n` frames or `budget_ms`
/// (SwiftShader's WebGPU takes seconds per frame) under a square wave on p2 and p4; returns
/// the mean ms per frame in the models (step + decode + readback) and in drawing, and the
/// frames done.
async fn live_frames(sh: Shared, set: &[String], n: usize, budget_ms: f64) -> (f64, f64, usize) {
    let p = sh.pressures();
    let (mut model_ms, mut draw_ms) = (0.0, 0.0);
    let start = browser::now_ms();
    let mut done = 0;
    for k in 0..n {
        if k > 0 && browser::now_ms() - start > budget_ms {
            break;
        }
        done += 1;
        let wave = [0.0, 0.3, 0.6, 0.3][k / 25 % 4];
        let pk: Vec<f64> = p
            .iter()
            .enumerate()
            .map(|(c, v)| if c % 2 == 1 { wave } else { *v })
            .collect();
        for name in set {
            let t0 = browser::now_ms();
            let readout = {
                let mut sim = sh.live.sim.write_value();
                let Some(m) = sim.iter_mut().find(|m| &m.name == name) else {
                    continue;
                };
                m.advance(&pk, 1).map(|_| m.readout())
            };
            let frame = match readout {
                Ok(r) => r.read().await,
                Err(e) => Err(e),
            };
            let t1 = browser::now_ms();
            if let (Ok(f), Some(m)) = (frame, sh.live.sim.write_value().iter_mut().find(|m| &m.name == name)) {
                m.apply(f);
                sh.draw_model(m);
            }
            model_ms += t1 - t0;
            draw_ms += browser::now_ms() - t1;
        }
    }
    (model_ms / done as f64, draw_ms / done as f64, done)
}

/// The plan preview's work: 300 frames of a VON latent path decoded in batches of 64 on
/// `device`, batch by batch, stopping after 20 s (a software adapter); `None` without a VON.
async fn preview_decode(sh: Shared, backend: Backend, device: &Device) -> Option<serde_json::Value> {
    let (model, path) = {
        let sim = sh.live.sim.read_value();
        let m = sim.iter().find(|m| m.name == "von")?;
        let l = m.model.config().latent_dim;
        let path: Vec<Vec<f32>> = (0..300)
            .map(|k| {
                (0..2 * l)
                    .map(|i| m.latent.get(i % l).copied().unwrap_or(0.0) + 0.01 * ((k * (i + 1)) % 17) as f32)
                    .collect()
            })
            .collect();
        let model = if backend == Backend::Cpu {
            m.model.clone()
        } else {
            m.model.clone().to_device(device)
        };
        (model, path)
    };
    let _ = decode_preview(&model, &path[..64], device).await;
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
    Some(serde_json::json!({"frames": frames, "ms": ms, "ms_per_frame": ms / frames as f64, "ok": ok}))
}

/// Logs the result and writes it into `#bench-result`.
fn publish(text: &str) {
    leptos::logging::log!("benchmark: {text}");
    if let Some(el) = web_sys::window()
        .and_then(|w| w.document())
        .and_then(|d| d.get_element_by_id("bench-result"))
    {
        el.set_text_content(Some(text));
    }
}

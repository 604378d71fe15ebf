//! Frame rate of the live view in headless Chromium on both of the page's backends (the wasm
//! CPU backend, and WebGPU through SwiftShader's software adapter, the only one on this
//! GPU-less machine), for the VON alone and all six shipped models: the page's `?bench=both`
//! mode steps, decodes, reads back and draws up to 200 frames back to back (at most 15 s per
//! case) and reports ms per frame; it also times the plan preview's decode of 300 VON frames on
//! each backend (at most 20 s); and the authors' three real-robot models (RGB 32x32, 60 Hz)
//! together, against the twin's gray 50 Hz six in the same run. Baseline in the same run: the same
//! step + decode natively (scr-core, release,
//! one thread) on this CPU. Goals: VON >= 60 fps, all six >= 50 Hz. Also reads the page's own
//! FPS readout (requestAnimationFrame-paced) with all six running, and which backend the page
//! chose for each use.
//!
//! Run: `cargo bench -p scr-e2e --bench live_fps` (after `app/build.sh`).

use std::time::{Duration, Instant};

use burn::prelude::*;
use scr_core::model::file::load_model;
use scr_core::model::params::tensor;
use scr_e2e::{Browser, Lab, WEBGPU_FLAGS, repo};

fn native_ms_per_frame(names: &[&str]) -> anyhow::Result<f64> {
    let device = Device::flex();
    let mut models = Vec::new();
    for n in names {
        let dir = if n.starts_with("ral_") {
            "static/models/real"
        } else {
            "static/models"
        };
        let bytes = std::fs::read(repo().join(format!("{dir}/{n}.scrmodel")))?;
        models.push(load_model(&bytes, &device)?);
    }
    let frames = 200;
    let mut states: Vec<(Tensor<2>, Tensor<2>)> = models
        .iter()
        .map(|m| {
            let l = m.config().latent_dim;
            (Tensor::zeros([1, l], &device), Tensor::zeros([1, l], &device))
        })
        .collect();
    let mut run = |n: usize| -> anyhow::Result<()> {
        for k in 0..n {
            let p = [0.1f32, [0.0, 0.3, 0.6, 0.3][k / 25 % 4], 0.1, 0.3];
            for (m, s) in models.iter().zip(states.iter_mut()) {
                let c = m.config();
                let u: Vec<f32> = (0..c.actuation_delays).flat_map(|_| p).collect();
                let w = u.len();
                let (z, zd) = m.step(s.0.clone(), s.1.clone(), tensor(u, [1, w], &device))?;
                let img = m.decode(z.clone()).into_data();
                std::hint::black_box(img);
                *s = (z, zd);
            }
        }
        Ok(())
    };
    run(20)?;
    let t0 = Instant::now();
    run(frames)?;
    Ok(t0.elapsed().as_secs_f64() * 1e3 / frames as f64)
}

/// The six shipped models and the authors' three real-robot models (RGB, 60 Hz).
const ALL_AND_REAL: &str =
    "koopman,mlp,oscillator,koopman_abcd,mlp_abcd,von,ral_koopman_abcd,ral_koopman,ral_oscillator";

/// The page's `?bench=both` result and, on the normal page afterwards, its FPS readout and
/// backend report, in a Chromium started with `flags`.
async fn run_page(lab: &Lab, flags: &[&str]) -> anyhow::Result<(serde_json::Value, String, String)> {
    let b = Browser::start(flags).await?;
    b.client
        .goto(&format!("{}&bench=both&models={ALL_AND_REAL}", lab.url()))
        .await?;
    let text = b
        .wait_text("bench-result", Duration::from_secs(900), |t| t.contains("adapter"))
        .await?;
    let v: serde_json::Value = serde_json::from_str(&text)?;
    // The rAF-paced readout of the normal page with all six models.
    b.client.goto(&format!("{}&models=all", lab.url())).await?;
    b.wait_text("status", Duration::from_secs(60), |t| {
        t.contains("models running") || t.starts_with("loaded")
    })
    .await?;
    b.wait_text("backends", Duration::from_secs(120), |t| {
        t.contains("live view:") && !t.contains("looking") && !t.contains("timing the")
    })
    .await?;
    tokio::time::sleep(Duration::from_secs(4)).await;
    let readout = b.text("fps").await;
    let chosen = b.text("backends").await;
    b.close().await;
    Ok((v, readout, chosen))
}

fn report(v: &serde_json::Value, native_von: f64, native_all: f64, native_real: f64) {
    for backend in ["cpu", "webgpu"] {
        let Some(r) = v.get(backend) else {
            println!("  {backend:>6}: not offered by this browser");
            continue;
        };
        // The authors' models run at their own 60 Hz: 60 frames a second keeps them live.
        for (key, native, goal) in [
            ("von", native_von, 60.0),
            ("all", native_all, 50.0),
            ("real", native_real, 60.0),
        ] {
            let ms = r[key]["ms_per_frame"].as_f64().unwrap_or(f64::NAN);
            let (model_ms, draw_ms) = (
                r[key]["model_ms"].as_f64().unwrap_or(f64::NAN),
                r[key]["draw_ms"].as_f64().unwrap_or(f64::NAN),
            );
            let fps = 1000.0 / ms;
            println!(
                "  {backend:>6} {key:>3}: {ms:.2} ms/frame over {} frames (models {model_ms:.2}, drawing {draw_ms:.2}) = {fps:.1} fps (goal {goal:.0}: {}); native step + decode {native:.2} ms/frame; wasm models/native {:.2}x",
                r[key]["frames"],
                if fps >= goal { "met" } else { "MISSED" },
                model_ms / native
            );
        }
    }
    let preview = |b: &str| {
        let p = &v[b]["preview"];
        p["ms_per_frame"]
            .as_f64()
            .map(|ms| (ms, p["frames"].as_u64().unwrap_or(0)))
    };
    if let Some((c, cn)) = preview("cpu") {
        print!("  plan preview decode (VON, batches of 64): CPU {c:.2} ms/frame over {cn} frames");
        match preview("webgpu") {
            Some((g, gn)) => println!(", WebGPU {g:.2} ms/frame over {gn} frames (WebGPU/CPU {:.1}x)", g / c),
            None => println!(),
        }
    }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    let lab = Lab::start(|_| {}).await?;
    // Chromium as users run it here (no WebGPU: GPU process off), then with SwiftShader's
    // WebGPU (which also rasterises the page's canvases in software, slowing the drawing).
    let plain = run_page(&lab, &[]).await?;
    let webgpu = run_page(&lab, WEBGPU_FLAGS).await?;
    lab.bridge.shutdown().await;

    // The same models as the page ran (those shipped).
    let all: Vec<String> = plain.0["cpu"]["all"]["models"]
        .as_array()
        .map(|a| a.iter().filter_map(|x| x.as_str().map(str::to_owned)).collect())
        .unwrap_or_default();
    let all: Vec<&str> = all.iter().map(String::as_str).collect();
    let native_von = native_ms_per_frame(&["von"])?;
    let native_all = native_ms_per_frame(&all)?;
    let native_real = native_ms_per_frame(&["ral_koopman_abcd", "ral_koopman", "ral_oscillator"])?;
    println!("live view frame (step + decode + readback + draw), headless Chromium");
    for (label, (v, readout, chosen)) in [("without WebGPU", &plain), ("with SwiftShader's WebGPU", &webgpu)] {
        println!("{label} (adapter: {}):", v["adapter"]);
        report(v, native_von, native_all, native_real);
        println!("  page readout with all six running (requestAnimationFrame-paced): {readout}");
        println!("  the page's choice: {chosen}");
    }
    Ok(())
}

//! Closed-loop re-plan latency in the page, against the 20 ms step: the page (headless
//! Chromium, the CPU build) plans a hold to a saved state for the VON and for Koopman+ABCD,
//! executes it on the bridge's twin with "closed loop" ticked, and reports its re-plans (each
//! telemetry frame encoded, the estimate updated, and every 5 steps the next 50 steps'
//! commands re-optimised by Adam, `TrackerConfig::iterations`, on the page's main thread) and each
//! amendment's round trip (the page's send to the bridge's answer over the WebSocket).
//! Twice: plain, and with the bridge started with the twin's identified pressure controller
//! (`report/closed_loop/default.actuator.json`, the rig's own model in the page), so the plan
//! is made and tracked through it (the candidate speeds observed too: 21 observers instead of
//! 7). Baseline in the same run: the same tracker natively (scr-core, release, one thread) on
//! the same model, plan preset, controller model and twin.
//!
//! The re-plan does the same work for every preset (its window is the tracker's 50 steps and
//! iterations whatever the trajectory), so one preset per model is measured here;
//! `bench/replan_latency.sh` has the native numbers per trajectory type.
//!
//! Run: `cargo bench -p scr-e2e --bench replan_latency` (after `app/build.sh`).

use std::time::{Duration, Instant};

use burn::prelude::*;
use scr_core::actuator::ActuatorModel;
use scr_core::control::mpc::{Tracker, TrackerConfig};
use scr_core::control::targets::target_from_observation;
use scr_core::control::{ControlSettings, FlatDynamics, PlanRequest, REST_PRESSURE, make_plan};
use scr_core::model::LatentModel;
use scr_core::model::file::load_model;
use scr_core::model::params::tensor;
use scr_core::twin::{Twin, TwinConfig};
use scr_e2e::{Browser, Lab, repo};
use serde_json::json;

const MODELS: [&str; 2] = ["von", "koopman_abcd"];
const PRESET: &str = "setpoint_normal";

/// Encoder mean of a uint8 frame.
fn encode(model: &LatentModel, frame: &[u8]) -> anyhow::Result<Vec<f32>> {
    let c = model.config();
    let px: Vec<f32> = frame.iter().map(|&v| v as f32 / 255.0).collect();
    let (mu, _) = model.encode(tensor(px, [1, c.channels, c.resolution, c.resolution], &Device::flex()))?;
    Ok(mu.into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default())
}

/// The same tracker natively: plans a hold to the twin's frame at a mid pressure, then runs
/// it on the twin with every frame encoded and re-plans when due. Mean and largest ms.
fn native(name: &str, actuator: Option<&ActuatorModel>) -> anyhow::Result<(usize, f64, f64)> {
    let device = Device::flex();
    let model = load_model(
        &std::fs::read(repo().join(format!("static/models/{name}.scrmodel")))?,
        &device,
    )?;
    let mut twin = Twin::new(TwinConfig::default(), 0)?;
    let rest_frame = twin.observe().image;
    let mut held = Twin::new(TwinConfig::default(), 0)?;
    held.command([0.3, 0.1, 0.4, 0.2])?;
    (0..250).for_each(|_| held.advance());
    let to_f32 = |f: &[u8]| f.iter().map(|&v| v as f32 / 255.0).collect::<Vec<f32>>();
    let latent_std = model.config().trained.as_ref().map_or(1.0, |t| t.latent_std as f32);
    let rest = target_from_observation(&model, &to_f32(&rest_frame), None, &device)?;
    let request = PlanRequest {
        // As the page: a plan through the controller model keeps its waypoints longer.
        settings: ControlSettings::preset(PRESET)?.for_actuator(actuator.is_some(), scr_core::control::DT),
        targets: vec![target_from_observation(
            &model,
            &to_f32(&held.observe().image),
            None,
            &device,
        )?],
        rest: rest.clone(),
        rest_pressure: vec![REST_PRESSURE; 4],
        latent_std,
        model: name.into(),
        rig_max_pressure: 0.9,
        rig_max_step_change: Some(0.1),
        actuator: actuator.cloned(),
    };
    let dynamics = FlatDynamics::<f32>::from_model(&model)?;
    let plan = make_plan(&dynamics, &request, &mut |_, _| true)?;
    let start: Vec<f32> = rest.z.iter().chain(&rest.z_dot).copied().collect();
    let mut tracker = Tracker::new(
        dynamics,
        &plan,
        &start,
        latent_std,
        0.9,
        Some(0.1),
        TrackerConfig::default(),
    )?;
    if let Some(a) = actuator {
        tracker.through_actuator(a.clone())?;
    }
    let mut pressures = plan.pressures.clone();
    let mut ms = Vec::new();
    for k in 0..pressures.len() {
        let o = twin.observe();
        let t0 = Instant::now();
        tracker.measured(k, &o.measured.map(|p| p as f32))?;
        tracker.observe(k, &encode(&model, &o.image)?)?;
        if tracker.due(k) {
            if let Some(a) = tracker.replan()? {
                pressures.truncate(a.from_step);
                pressures.extend(a.pressures);
            }
            ms.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        let p = &pressures[k];
        twin.command(std::array::from_fn(|c| p[c] as f64))?;
        twin.advance();
    }
    let mean = ms.iter().sum::<f64>() / ms.len().max(1) as f64;
    Ok((ms.len(), mean, ms.iter().copied().fold(0.0, f64::max)))
}

/// What the page's `#loop-status` says, as numbers.
#[derive(Debug, Default)]
struct PageLoop {
    replans: usize,
    mean_ms: f64,
    max_ms: f64,
    round_trip: (f64, f64),
    taken: usize,
    late: usize,
}

/// The number right before `after` in `text`, e.g. `12 re-plans`.
fn before(text: &str, after: &str) -> f64 {
    text.split(after)
        .next()
        .and_then(|s| s.split_whitespace().last())
        .and_then(|n| n.trim_start_matches('(').parse().ok())
        .unwrap_or(f64::NAN)
}

/// The number right after `label` in `text`, e.g. `mean 3.1`.
fn after(text: &str, label: &str) -> f64 {
    text.split(label)
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(f64::NAN)
}

fn parse(status: &str) -> PageLoop {
    let trip = status.split("amend round trip").nth(1).unwrap_or("");
    PageLoop {
        replans: before(status, " re-plans") as usize,
        mean_ms: after(status, "re-plans (mean"),
        max_ms: after(status.split("against").next().unwrap_or(""), "largest"),
        round_trip: (after(trip, "mean"), after(trip, "largest")),
        taken: before(status, " amendments taken") as usize,
        late: before(status, " late") as usize,
    }
}

/// One closed-loop run from the page for `name`.
async fn page(lab: &Lab, name: &str) -> anyhow::Result<(PageLoop, String)> {
    let b = Browser::start(&[]).await?;
    b.client
        .goto(&format!("{}&models={name}&backend=cpu", lab.url()))
        .await?;
    b.wait_text("link", Duration::from_secs(60), |t| t.contains("connected (control)"))
        .await?;
    b.wait_text("status", Duration::from_secs(60), |t| {
        !t.is_empty() && !t.starts_with("loading")
    })
    .await?;
    b.click(&format!("save-{name}")).await?;
    b.wait_text("library-count", Duration::from_secs(10), |t| t == "1 saved")
        .await?;
    b.js("document.querySelector('#library .use-target').click();", vec![])
        .await?;
    for (id, v) in [("plan-model", name), ("plan-preset", PRESET)] {
        b.js(
            "const s = document.getElementById(arguments[0]); s.value = arguments[1]; s.dispatchEvent(new Event('change', {bubbles: true}));",
            vec![json!(id), json!(v)],
        )
        .await?;
    }
    b.click("plan-start").await?;
    b.wait_text("plan-summary", Duration::from_secs(300), |t| t.contains("steps"))
        .await?;
    b.click("closed-loop").await?;
    b.click("execute").await?;
    let result = b
        .wait_text("exec-result", Duration::from_secs(120), |t| {
            t.contains("steps streamed")
        })
        .await?;
    let status = b.text("loop-status").await;
    b.close().await;
    Ok((parse(&status), format!("{result} | {status}")))
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let text = std::fs::read_to_string(repo().join("report/closed_loop/default.actuator.json"))?;
    let actuator = ActuatorModel::from_json(&text, 4)?;
    println!(
        "closed-loop re-plan latency, preset {PRESET}, against the 20 ms step (page: headless Chromium, CPU build)"
    );
    println!(
        "| model | controller model | page re-plans | page mean ms | page largest ms | amend round trip mean / largest ms | taken | late | native mean ms | native largest ms | page / native (mean) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for through in [None, Some(&actuator)] {
        // The rig's own controller model: the page plans and tracks through it.
        let lab = Lab::start(|c| c.actuator = through.cloned()).await?;
        for name in MODELS {
            let (n_native, native_mean, native_max) = native(name, through)?;
            let (p, raw) = page(&lab, name).await?;
            eprintln!("{name}: {raw}");
            println!(
                "| {name} | {} | {} | {:.1} | {:.1} | {:.1} / {:.1} | {} | {} | {native_mean:.1} ({n_native} re-plans) | {native_max:.1} | {:.2}x |",
                if through.is_some() { "the twin's" } else { "none" },
                p.replans,
                p.mean_ms,
                p.max_ms,
                p.round_trip.0,
                p.round_trip.1,
                p.taken,
                p.late,
                p.mean_ms / native_mean
            );
        }
        lab.bridge.shutdown().await;
    }
    Ok(())
}

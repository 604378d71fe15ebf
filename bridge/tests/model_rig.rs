//! A rig made from a model behind the bridge (`--rig model:FILE`): the authors' real-robot
//! Koopman + ABCD streams at its own 60 Hz, in colour, under the same protocol and safety as
//! the twin; a model that diverges is a lost rig (the run stops, vents, is recorded).

mod common;

use std::path::Path;
use std::sync::atomic::Ordering;

use burn::prelude::*;
use common::*;
use scr_bridge::rig::model::ModelRig;
use scr_core::model::{Dynamics, LatentModel};
use scr_core::model_rig::ModelRigConfig;
use serde_json::{Value, json};

/// The authors' Koopman + ABCD as shipped (imported with the real robot's rest frame).
fn real_model() -> LatentModel {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../static/models/real/ral_koopman_abcd.scrmodel");
    scr_core::model::file::load_model(&std::fs::read(path).unwrap(), &Device::flex()).unwrap()
}

/// Streams `plan` (heartbeating), returns the telemetry frames' lengths and `completed`.
async fn run(c: &mut Ws, plan: &[Vec<f64>], dt: f64) -> (Vec<usize>, Value) {
    send(
        c,
        json!({"v":1,"type":"upload_plan","plan_id":"p1","dt":dt,"pressures":plan}),
    )
    .await;
    assert_eq!(expect(c, "validation", 5).await["ok"], true);
    send(c, json!({"v":1,"type":"execute","plan_id":"p1"})).await;
    let mut frames = Vec::new();
    loop {
        let Some(t) = next_text(c).await else {
            panic!("socket ended")
        };
        let v: Value = serde_json::from_str(t.as_str()).unwrap();
        match v["type"].as_str().unwrap() {
            "telemetry" => frames.push(v["frame"].as_array().map_or(0, Vec::len)),
            "completed" => return (frames, v),
            _ => {}
        }
        send(c, json!({"v":1,"type":"heartbeat","seq":frames.len()})).await;
    }
}

async fn recording(lab: &Lab, done: &Value) -> scr_core::data::Recording {
    let id = done["recording_id"].as_str().unwrap();
    let (code, npz) = http_get(lab.bridge.addr, &format!("/recordings/{id}.npz?token={TOKEN}")).await;
    assert_eq!(code, 200, "the run is recorded");
    scr_core::data::Recording::from_npz(&npz).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_model_rig_streams_at_its_models_rate_in_colour() {
    let rig = ModelRig::new(real_model(), "ral_koopman_abcd", ModelRigConfig::default(), 0).unwrap();
    let lab = lab_with(Box::new(rig), 60_000).await;
    let mut c = ws(lab.bridge.addr, TOKEN).await;
    send(&mut c, json!({"v":1,"type":"hello","token":TOKEN,"role":"control"})).await;
    let w = expect(&mut c, "welcome", 5).await;
    assert_eq!(w["frame"], json!({"channels":3,"height":32,"width":32}));
    assert_eq!(w["limits"]["dt"], json!(0.01667));
    assert!(
        w["rig"]["firmware"]
            .as_str()
            .unwrap()
            .contains("a learned model of a robot, not the robot"),
        "{w}"
    );
    // A plan at the twin's 50 Hz is refused by name.
    send(
        &mut c,
        json!({"v":1,"type":"upload_plan","plan_id":"p0","dt":0.02,"pressures":ramp(10, 0.2)}),
    )
    .await;
    let v = expect(&mut c, "validation", 5).await;
    assert_eq!(v["violations"][0]["code"], "wrong_dt", "{v}");
    let plan = ramp(90, 0.4);
    let (frames, done) = run(&mut c, &plan, 0.01667).await;
    assert_eq!(
        (done["aborted"].clone(), done["steps"].clone()),
        (json!(false), json!(90))
    );
    assert!(
        frames.iter().all(|&n| n == 3 * 32 * 32),
        "every telemetry frame is RGB 32x32"
    );
    let rec = recording(&lab, &done).await;
    assert_eq!((rec.len(), rec.frames.channels, rec.dt), (91, 3, 0.01667));
    // The stream's period is the rig's: frames were taken 1/60 s apart, not 20 ms.
    let t = rec.frame_time.as_ref().unwrap();
    let mut steps: Vec<f64> = t.windows(2).skip(1).map(|w| w[1] - w[0]).collect();
    steps.sort_by(f64::total_cmp);
    let median = steps[steps.len() / 2];
    assert!((median - 0.01667).abs() < 0.002, "median frame interval {median} s");
    let span = t[90] - t[1];
    assert!((span - 89.0 * 0.01667).abs() < 0.05, "89 steps took {span} s");
    lab.bridge.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_diverging_model_stops_the_run_vents_and_is_recorded() {
    let mut model = real_model();
    // An unstable operator: the state grows threefold a step and leaves f32 within a minute.
    if let Dynamics::Koopman(k) = &mut model.dynamics {
        k.k = burn::module::Param::from_tensor(k.k.val().mul_scalar(3.0));
    }
    let rig = ModelRig::new(model, "unstable", ModelRigConfig::default(), 0).unwrap();
    let lab = lab_with(Box::new(rig), 60_000).await;
    let mut c = controller(lab.bridge.addr).await;
    let plan = ramp(3000, 0.3);
    let (_, done) = run(&mut c, &plan, 0.01667).await;
    assert_eq!(done["aborted"], true, "{done}");
    let reason = done["reason"].as_str().unwrap();
    assert!(
        reason.contains("diverged") && reason.contains("not the robot"),
        "{reason}"
    );
    let steps = done["steps"].as_u64().unwrap() as usize;
    assert!(steps < plan.len(), "stopped at step {steps}");
    assert!(lab.vents.load(Ordering::SeqCst) >= 2, "vented before and after the run");
    let rec = recording(&lab, &done).await;
    assert!(
        rec.len() >= steps,
        "the recording keeps what was streamed: {} frames for {steps} steps",
        rec.len()
    );
    lab.bridge.shutdown().await;
}

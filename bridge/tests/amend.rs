//! `amend` over real sockets: an amendment due now or past is refused and the
//! stream unchanged; one with a rate-limit violation at the splice is refused; a valid one
//! takes effect exactly at its step (the recorded commands prove it); observers cannot
//! amend; without amendments the plan runs as uploaded.

mod common;

use common::*;
use scr_bridge::rig::twin::TwinRig;
use serde_json::{Value, json};

/// The next telemetry's step.
async fn step_now(c: &mut Ws) -> usize {
    expect(c, "telemetry", 5).await["step"].as_u64().unwrap() as usize
}

fn commanded_rows(rec: &scr_core::data::Recording) -> Vec<Vec<f64>> {
    rec.commanded.as_ref().unwrap().chunks(4).map(<[f64]>::to_vec).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn amendments_are_applied_at_their_step_or_refused_whole() {
    let lab = lab_with(Box::new(TwinRig::new(12).unwrap()), 60_000).await;
    let addr = lab.bridge.addr;
    let mut c = controller(addr).await;
    let plan = climb(250, 0.002, 0.3);
    upload(&mut c, "p", &plan).await;
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"p"})).await;
    let now = step_now(&mut c).await;
    // Late: a step already sent.
    send(
        &mut c,
        json!({"v":1,"type":"amend","plan_id":"p","from_step":now,"pressures":[[0.001,0.2,0.001,0.001]]}),
    )
    .await;
    let e = expect(&mut c, "error", 5).await;
    assert_eq!(e["code"], "amend_late", "{e}");
    // A jump at the splice: 0.3 bar above the step before it.
    let at = now + 60;
    let jump: Vec<Vec<f64>> = vec![vec![0.001, plan[at - 1][1] + 0.3, 0.001, 0.001]; 10];
    send(
        &mut c,
        json!({"v":1,"type":"amend","plan_id":"p","from_step":at,"pressures":jump}),
    )
    .await;
    let v = expect(&mut c, "validation", 5).await;
    assert_eq!(v["violations"][0]["code"], "step_too_large", "{v}");
    assert_eq!(v["violations"][0]["step"], 0, "counted from the splice");
    assert_eq!(expect(&mut c, "error", 5).await["code"], "plan_rejected");
    // An observer cannot amend; an unknown plan is not streaming.
    let mut o = observer(addr).await;
    send(
        &mut o,
        json!({"v":1,"type":"amend","plan_id":"p","from_step":at,"pressures":[[0.001,0.1,0.001,0.001]]}),
    )
    .await;
    assert_eq!(expect(&mut o, "error", 5).await["code"], "not_controller");
    send(
        &mut c,
        json!({"v":1,"type":"amend","plan_id":"other","from_step":at,"pressures":[[0.001,0.1,0.001,0.001]]}),
    )
    .await;
    assert_eq!(expect(&mut c, "error", 5).await["code"], "unknown_plan");
    // A valid amendment: from `at` on, channel 1 ramps down and the plan gets shorter.
    let tail: Vec<Vec<f64>> = (0..40)
        .map(|k| {
            vec![
                0.001,
                (plan[at - 1][1] - 0.005 * (k + 1) as f64).max(0.001),
                0.001,
                0.001,
            ]
        })
        .collect();
    send(
        &mut c,
        json!({"v":1,"type":"amend","plan_id":"p","from_step":at,"pressures":tail}),
    )
    .await;
    let a = expect(&mut c, "amended", 5).await;
    assert_eq!(
        (a["from_step"].clone(), a["steps"].clone()),
        (json!(at), json!(at + 40)),
        "{a}"
    );
    // How early it came: the stream had not reached `at`, and had passed the step the
    // telemetry showed before the late amendment.
    let next = a["next_step"].as_u64().expect("amended says the stream's next step") as usize;
    assert!(next >= now && next < at, "next_step {next}: between {now} and {at}");
    let done: Value = expect(&mut c, "completed", 15).await;
    assert_eq!(
        (done["aborted"].clone(), done["steps"].clone()),
        (json!(false), json!(at + 40)),
        "{done}"
    );
    let rows = commanded_rows(&recording(addr, &done).await);
    // Frame k holds setpoint k (the one sent after it).
    for k in 0..at {
        assert_eq!(rows[k], plan[k], "step {k} is the original");
    }
    for k in 0..40 {
        assert_eq!(rows[at + k], tail[k], "step {} is the amendment", at + k);
    }
    lab.bridge.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plan_nobody_amends_runs_as_uploaded() {
    let lab = lab_with(Box::new(TwinRig::new(13).unwrap()), 60_000).await;
    let addr = lab.bridge.addr;
    let mut c = controller(addr).await;
    let plan = climb(80, 0.004, 0.3);
    upload(&mut c, "p", &plan).await;
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"p"})).await;
    let done = expect(&mut c, "completed", 10).await;
    assert_eq!(done["steps"], 80);
    let rows = commanded_rows(&recording(addr, &done).await);
    assert_eq!(&rows[..80], &plan[..]);
    // Nothing runs now: an amendment has no plan to go to.
    send(
        &mut c,
        json!({"v":1,"type":"amend","plan_id":"p","from_step":90,"pressures":[[0.001,0.1,0.001,0.001]]}),
    )
    .await;
    assert_eq!(expect(&mut c, "error", 5).await["code"], "unknown_plan");
    lab.bridge.shutdown().await;
}

/// A rig whose settle before a run from rest takes a second (a serial rig waits 6 s), so that
/// an amendment sent meanwhile waits in the streaming thread's queue past its answer.
struct SlowSettle(TwinRig);

impl scr_bridge::rig::Rig for SlowSettle {
    fn info(&self) -> scr_bridge::rig::RigInfo {
        self.0.info()
    }
    fn tick(&mut self, sp: &[f64]) -> Result<scr_bridge::rig::Sample, scr_bridge::rig::RigError> {
        self.0.tick(sp)
    }
    fn vent(&mut self) -> Result<(), scr_bridge::rig::RigError> {
        self.0.vent()
    }
    fn observe(&mut self) -> Result<scr_bridge::rig::Sample, scr_bridge::rig::RigError> {
        self.0.observe()
    }
    fn settle(&mut self) -> Result<(), scr_bridge::rig::RigError> {
        std::thread::sleep(std::time::Duration::from_millis(1000));
        self.0.settle()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_amendment_answered_as_refused_is_never_applied() {
    let lab = lab_with(Box::new(SlowSettle(TwinRig::new(3).unwrap())), 60_000).await;
    let mut c = controller(lab.bridge.addr).await;
    let plan = climb(100, 0.002, 0.2);
    upload(&mut c, "p", &plan).await;
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"p"})).await;
    // During the settle: the stream is not running yet, so the amendment is refused.
    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    // On a channel the plan holds at 0.001 bar (and within one step's change of it).
    let marker = 0.0456;
    send(&mut c, json!({"v":1,"type":"amend","plan_id":"p","from_step":30,"pressures":vec![vec![0.001, 0.06, marker, 0.001]; 70]})).await;
    let e = expect(&mut c, "error", 5).await;
    assert_eq!(e["code"], "unknown_plan", "{e}");
    let done = completed_after(&mut c, 99).await;
    assert_eq!(done["aborted"], false, "{done}");
    let sent = lab.log.lock().unwrap().clone();
    assert!(sent.len() >= 100);
    assert!(
        !sent.iter().any(|(_, sp)| (sp[2] - marker).abs() < 1e-12),
        "a refused amendment's setpoints reached the rig"
    );
    lab.bridge.shutdown().await;
}

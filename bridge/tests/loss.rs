//! Losing the controller ramps at the rig's hardware-safe rate, not the plans' rate limit:
//! from 0.9 bar the setpoints are at rest within the rig's loss ramp (4 steps) plus the step
//! that notices, and every observer sees the ramp's setpoints as `ramp`, then `completed`.

mod common;

use std::time::Instant;

use common::*;
use scr_bridge::rig::LOSS_RAMP_STEPS;
use serde_json::json;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lost_controller_at_full_pressure_is_at_rest_within_the_loss_ramp() {
    let lab = lab_with(Box::new(scr_bridge::rig::twin::TwinRig::new(0).unwrap()), 60_000).await;
    let mut o = observer(lab.bridge.addr).await;
    let mut c = controller(lab.bridge.addr).await;
    upload(&mut c, "full", &climb(200, 0.09, 0.9)).await;
    send(
        &mut c,
        json!({"v":1,"type":"execute","plan_id":"full","start":"current"}),
    )
    .await;
    loop {
        let t = expect(&mut c, "telemetry", 10).await;
        if t["step"] == 20 {
            break;
        }
    }
    let lost = Instant::now();
    drop(c);
    // The observer sees the ramp's setpoints, then `completed`.
    let mut ramped = Vec::new();
    let done = loop {
        let v = next_message(&mut o).await;
        match v["type"].as_str() {
            Some("ramp") => ramped.push(v),
            Some("completed") => break v,
            _ => {}
        }
    };
    assert_eq!(done["reason"], "controlling client lost", "{done}");
    let after: Vec<(Instant, Vec<f64>)> = lab
        .log
        .lock()
        .unwrap()
        .iter()
        .filter(|(t, _)| *t > lost)
        .cloned()
        .collect();
    let rest = after
        .iter()
        .position(|(_, sp)| sp.iter().all(|p| (p - 0.001).abs() < 1e-9))
        .expect("the setpoints reach rest");
    // At most the steps that were due before the bridge heard the socket close, then the
    // rig's loss ramp (the plans' 0.1 bar per step would take 9 steps from 0.9 bar).
    let ramp: Vec<&Vec<f64>> = after[..=rest]
        .iter()
        .map(|(_, sp)| sp)
        .filter(|sp| sp[1] < 0.9 - 1e-9)
        .collect();
    assert_eq!(ramp.len(), LOSS_RAMP_STEPS, "the ramp from 0.9 bar: {ramp:?}");
    assert!(
        rest <= LOSS_RAMP_STEPS + 2,
        "{rest} setpoints before rest after the loss: {after:?}"
    );
    println!(
        "at rest {:.0} ms after the controller's socket closed ({} setpoints)",
        (after[rest].0 - lost).as_secs_f64() * 1e3,
        rest + 1
    );
    let shown: Vec<Vec<f64>> = ramped
        .iter()
        .map(|v| serde_json::from_value(v["commanded"].clone()).unwrap())
        .collect();
    assert_eq!(
        shown.iter().collect::<Vec<_>>(),
        ramp,
        "observers see each setpoint of the ramp"
    );
    assert!(
        ramped.iter().all(|v| v["reason"] == "controlling client lost"),
        "{ramped:?}"
    );
    lab.bridge.shutdown().await;
}

/// The next message, whatever its type, within 10 s.
async fn next_message(ws: &mut Ws) -> serde_json::Value {
    use futures_util::StreamExt;
    let m = tokio::time::timeout(std::time::Duration::from_secs(10), ws.next())
        .await
        .expect("a message within 10 s");
    let m = m.expect("the socket is open").expect("a message");
    serde_json::from_str(m.to_text().unwrap()).unwrap()
}

//! Every end of a run ramps at the rate limit, the normal end included: a plan that ends at
//! 0.9 bar comes down in steps of at most the rate limit before the vent, never at once.

mod common;

use common::*;
use serde_json::json;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plan_that_ends_high_ramps_down_before_the_vent() {
    let lab = lab().await;
    let mut c = controller(lab.bridge.addr).await;
    // Up to 0.9 bar on two channels in steps of 0.09, held, and the plan ends there.
    let plan: Vec<Vec<f64>> = (0..40)
        .map(|k| {
            let p = (0.001 + 0.09 * (k + 1) as f64).min(0.9);
            vec![0.001, p, 0.001, p]
        })
        .collect();
    send(
        &mut c,
        json!({"v":1,"type":"upload_plan","plan_id":"high","dt":0.02,"pressures":plan}),
    )
    .await;
    assert_eq!(expect(&mut c, "validation", 5).await["ok"], true);
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"high"})).await;
    let done = completed_after(&mut c, 39).await;
    assert_eq!(done["aborted"], false, "a normal end: {done}");
    let sent: Vec<Vec<f64>> = lab.log.lock().unwrap().iter().map(|(_, sp)| sp.clone()).collect();
    assert!(
        sent.len() > plan.len(),
        "the ramp's setpoints follow the plan's: {} sent",
        sent.len()
    );
    for w in sent.windows(2) {
        for (a, b) in w[0].iter().zip(&w[1]) {
            assert!(
                (a - b).abs() <= 0.1 + 1e-9,
                "a step of {} bar: {:?} -> {:?}",
                (a - b).abs(),
                w[0],
                w[1]
            );
        }
    }
    let last = sent.last().unwrap();
    assert!(
        last.iter().all(|p| (p - 0.001).abs() < 1e-9),
        "the ramp ends at rest before the vent: {last:?}"
    );
    lab.bridge.shutdown().await;
}

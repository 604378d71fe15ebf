//! A refused re-upload never leaves the older plan to run: the page sends upload and execute
//! back to back under ids of the second, so a bad plan made within the same second as a good
//! one would have run the good one.

mod common;

use std::sync::atomic::Ordering;

use common::*;
use serde_json::json;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_refused_reupload_forgets_the_plan_it_names() {
    let lab = lab().await;
    let mut c = controller(lab.bridge.addr).await;
    let good = ramp(30, 0.3);
    for bad in [
        r#"{"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":[[null,0,0,0]]}"#,
        r#"{"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":[[1e999,0,0,0]]}"#,
        r#"{"v":1,"type":"upload_plan","plan_id":"p","pressures":[[0,0,0,0]]}"#,
        r#"{"v":2,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":[[0,0,0,0]]}"#,
        r#"{"v":1,"type":"upload_plan","plan_id":"q","plan_id":"p","dt":0.02,"pressures":[[0,0,0,0]]}"#,
    ] {
        send(
            &mut c,
            json!({"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":good}),
        )
        .await;
        assert_eq!(expect(&mut c, "validation", 5).await["ok"], true);
        c_send_text(&mut c, bad).await;
        let e = expect(&mut c, "error", 5).await;
        assert!(e["message"].as_str().unwrap().contains("forgotten"), "{bad}: {e}");
        send(&mut c, json!({"v":1,"type":"execute","plan_id":"p"})).await;
        let e = expect(&mut c, "error", 5).await;
        assert_eq!(e["code"], "unknown_plan", "{bad}: the old plan must not run: {e}");
    }
    tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    assert_eq!(lab.ticks.load(Ordering::SeqCst), 0, "no setpoint reached the rig");
    lab.bridge.shutdown().await;
}

async fn c_send_text(c: &mut Ws, text: &str) {
    use futures_util::SinkExt;
    c.send(tokio_tungstenite::tungstenite::Message::text(text.to_owned()))
        .await
        .unwrap();
}

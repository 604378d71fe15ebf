//! A controller must show it is alive and reading: one that heartbeats but never reads its
//! socket loses its run within the pong timeout, and an idle one that goes silent loses
//! control, so a frozen page cannot hold the rig.

mod common;

use std::time::Duration;

use common::*;
use futures_util::{SinkExt, StreamExt};
use serde_json::json;
use tokio_tungstenite::tungstenite::Message;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_controller_that_heartbeats_but_does_not_read_loses_its_run() {
    let lab = lab_with(Box::new(scr_bridge::rig::twin::TwinRig::new(0).unwrap()), 1000).await;
    let mut o = observer(lab.bridge.addr).await;
    let mut c = controller(lab.bridge.addr).await;
    // 30 s of telemetry with frames, more than the socket buffers hold.
    upload(&mut c, "long", &ramp(1500, 0.3)).await;
    send(
        &mut c,
        json!({"v":1,"type":"execute","plan_id":"long","start":"current"}),
    )
    .await;
    // From here on the client only writes: heartbeats every 100 ms, never a read.
    let (mut sink, _unread) = c.split();
    let beats = tokio::spawn(async move {
        for seq in 0.. {
            if sink
                .send(Message::text(json!({"v":1,"type":"heartbeat","seq":seq}).to_string()))
                .await
                .is_err()
            {
                return;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    });
    let done = expect(&mut o, "completed", 10).await;
    assert!(done["reason"].as_str().unwrap().contains("stopped reading"), "{done}");
    // The pong timeout is 1 s here: stopped within a few seconds of 50 Hz steps, not 30 s.
    let steps = done["steps"].as_u64().unwrap();
    assert!(steps < 200, "{steps} steps streamed to a controller that did not read");
    beats.abort();
    lab.bridge.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_idle_controller_that_goes_silent_loses_control() {
    let lab = lab_config(Box::new(scr_bridge::rig::twin::TwinRig::new(0).unwrap()), |cfg| {
        cfg.idle_control_timeout = Duration::from_millis(1000);
    })
    .await;
    let mut frozen = controller(lab.bridge.addr).await;
    // No heartbeat from now on (it still reads, so its socket answers pings).
    let e = expect_error(&mut frozen, 5).await;
    assert_eq!(e["code"], "not_controller", "{e}");
    assert!(e["message"].as_str().unwrap().contains("no heartbeat for 1.0 s"), "{e}");
    // Another window may take control now.
    let mut next = ws(lab.bridge.addr, TOKEN).await;
    send(&mut next, json!({"v":1,"type":"hello","token":TOKEN,"role":"control"})).await;
    assert_eq!(expect(&mut next, "welcome", 5).await["role"], "control");
    // The frozen one, back, observes: its execute is refused.
    send(&mut frozen, json!({"v":1,"type":"execute","plan_id":"x"})).await;
    assert_eq!(expect_error(&mut frozen, 5).await["code"], "not_controller");
    lab.bridge.shutdown().await;
}

/// The next `error` message within `secs`.
async fn expect_error(ws: &mut Ws, secs: u64) -> serde_json::Value {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(secs);
    loop {
        let m = tokio::time::timeout_at(deadline, ws.next())
            .await
            .expect("an error in time")
            .unwrap()
            .unwrap();
        if let Message::Text(t) = m {
            let v: serde_json::Value = serde_json::from_str(t.as_str()).unwrap();
            if v["type"] == "error" {
                return v;
            }
        }
    }
}

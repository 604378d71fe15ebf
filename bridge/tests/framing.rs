//! A session ended by a framing error (an invalid UTF-8 text frame, the socket left open)
//! gives up control at once: its running plan stops at the next step, not after the 2 s
//! drain of the rest of its bytes.

mod common;

use std::time::{Duration, Instant};

use common::*;
use futures_util::SinkExt;
use serde_json::json;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::protocol::frame::Frame;
use tokio_tungstenite::tungstenite::protocol::frame::coding::{Data, OpCode};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_framing_error_stops_the_run_at_once() {
    let lab = lab().await;
    let mut c = controller(lab.bridge.addr).await;
    upload(&mut c, "p", &climb(500, 0.002, 0.3)).await;
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"p"})).await;
    for _ in 0..20 {
        expect(&mut c, "telemetry", 5).await;
    }
    let broken = Frame::message(vec![0xff, 0xfe, 0xfd], OpCode::Data(Data::Text), true);
    let at = Instant::now();
    c.send(Message::Frame(broken)).await.unwrap();
    // The socket stays open; the run must stop within a few steps.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let after = lab
        .log
        .lock()
        .unwrap()
        .iter()
        .filter(|(t, sp)| *t > at && sp[1] > 0.01)
        .count();
    assert!(
        after <= 5,
        "{after} plan setpoints after the framing error (the ramp to rest aside)"
    );
    drop(c);
    lab.bridge.shutdown().await;
}

//! The 50 Hz stream's schedule error (lateness of each setpoint against its absolute
//! deadline: p50, p99, max) on the twin rig, alone and with 100 observers receiving every
//! telemetry sample (with the twin's camera frame), and the latency of uploading a
//! T = 1000 plan until its validation arrives.
//!
//! `cargo bench -p scr-bridge --bench stream`

use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use scr_bridge::rig::twin::TwinRig;
use scr_bridge::server::{Bridge, BridgeConfig};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn next_of(ws: &mut Ws, ty: &str) -> Value {
    loop {
        let Some(Ok(Message::Text(t))) = ws.next().await else {
            panic!("socket ended")
        };
        let v: Value = serde_json::from_str(t.as_str()).expect("json");
        if v["type"] == ty {
            return v;
        }
    }
}

async fn client(addr: std::net::SocketAddr, role: &str) -> Ws {
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/ws?token=t"))
        .await
        .expect("connect");
    ws.send(Message::text(
        json!({"v":1,"type":"hello","token":"t","role":role}).to_string(),
    ))
    .await
    .expect("send");
    next_of(&mut ws, "welcome").await;
    ws
}

fn plan(n: usize) -> Vec<Vec<f64>> {
    (0..n)
        .map(|k| {
            vec![
                0.001,
                0.001 + 0.3 * (k as f64 * 0.05).sin().abs(),
                0.001,
                0.001,
            ]
        })
        .collect()
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let dir = tempfile::tempdir().expect("dir");
    let mut cfg = BridgeConfig::new("127.0.0.1:0".parse().expect("addr"), "t".into(), 4, 2.0);
    cfg.static_dir = dir.path().into();
    cfg.recordings_dir = dir.path().join("rec");
    cfg.heartbeat_timeout = Duration::from_secs(600);
    let bridge = Bridge::start(cfg, Box::new(TwinRig::new(0).expect("twin")))
        .await
        .expect("bridge");
    let addr = bridge.addr;
    let mut c = client(addr, "control").await;
    let steps = 500;
    for observers in [0usize, 100] {
        let mut obs = Vec::new();
        for _ in 0..observers {
            let mut o = client(addr, "observe").await;
            obs.push(tokio::spawn(async move {
                loop {
                    if next_of(&mut o, "completed").await["type"] == "completed" {
                        break;
                    }
                }
            }));
        }
        let id = format!("b{observers}");
        c.send(Message::text(
            json!({"v":1,"type":"upload_plan","plan_id":id,"dt":0.02,"pressures":plan(steps)})
                .to_string(),
        ))
        .await
        .expect("send");
        next_of(&mut c, "validation").await;
        c.send(Message::text(
            json!({"v":1,"type":"execute","plan_id":id}).to_string(),
        ))
        .await
        .expect("send");
        let done = next_of(&mut c, "completed").await;
        for o in obs {
            o.await.expect("observer");
        }
        let t = &done["timing"];
        println!(
            "stream of {steps} steps at 50 Hz, {observers:>3} observers: setpoint lateness p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms",
            t["p50_ms"].as_f64().unwrap_or(f64::NAN),
            t["p99_ms"].as_f64().unwrap_or(f64::NAN),
            t["max_ms"].as_f64().unwrap_or(f64::NAN)
        );
    }
    let big = json!({"v":1,"type":"upload_plan","plan_id":"big","dt":0.02,"pressures":plan(1000)})
        .to_string();
    let mut times = Vec::new();
    for _ in 0..30 {
        let t0 = Instant::now();
        c.send(Message::text(big.clone())).await.expect("send");
        next_of(&mut c, "validation").await;
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "upload + validation of a T = 1000 plan ({} KB of JSON): median {:.2} ms, max {:.2} ms over 30",
        big.len() / 1024,
        times[15],
        times[29]
    );
    bridge.shutdown().await;
}

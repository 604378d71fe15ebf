//! The 50 Hz stream's schedule error (lateness of each setpoint against its absolute
//! deadline: p50, p99, max) on the twin rig, alone, with 100 observers receiving every
//! telemetry sample (with the twin's camera frame), and under fault load (100 stalled
//! downloads of a 16 MB file, 20 silent connections, 30 observers that never read, garbage
//! and oversized messages; with the page's GET latency and the memory it costs), and the
//! latency of uploading a T = 1000 plan, and of a hostile 4 MB one, until its validation.
//!
//! `cargo bench -p scr-bridge --bench stream`

use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use scr_bridge::rig::twin::TwinRig;
use scr_bridge::server::{Bridge, BridgeConfig};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

type Ws = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn next_of(ws: &mut Ws, ty: &str) -> Value {
    loop {
        let t = match ws.next().await {
            Some(Ok(Message::Text(t))) => t,
            // The bridge pings its controller; the socket answers by itself.
            Some(Ok(Message::Ping(_) | Message::Pong(_))) => continue,
            _ => panic!("socket ended"),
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
        .map(|k| vec![0.001, 0.001 + 0.3 * (k as f64 * 0.05).sin().abs(), 0.001, 0.001])
        .collect()
}

/// This process's resident memory, MB.
fn rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(0.0, |kb| kb / 1024.0)
}

/// The fault load of the soak test, held until dropped: stalled downloads, silent
/// connections, observers that never read, and a task sending garbage and oversized messages.
struct Load {
    _held: Vec<tokio::net::TcpStream>,
    _deaf: Vec<Ws>,
    garbage: tokio::task::JoinHandle<()>,
}

async fn load(addr: std::net::SocketAddr) -> Load {
    use tokio::io::AsyncWriteExt;
    let mut held = Vec::new();
    for _ in 0..100 {
        let mut s = tokio::net::TcpStream::connect(addr).await.expect("connect");
        s.write_all(format!("GET /big.bin HTTP/1.1\r\nhost: {addr}\r\n\r\n").as_bytes())
            .await
            .expect("write");
        held.push(s);
    }
    for _ in 0..20 {
        held.push(tokio::net::TcpStream::connect(addr).await.expect("connect"));
    }
    let mut deaf = Vec::new();
    for _ in 0..30 {
        deaf.push(client(addr, "observe").await);
    }
    let garbage = tokio::spawn(async move {
        loop {
            if let Ok(mut s) = tokio::net::TcpStream::connect(addr).await {
                let _ = s.write_all(&[0xde, 0xad, 0xbe, 0xef].repeat(500)).await;
            }
            let mut o = client(addr, "observe").await;
            let _ = o
                .send(Message::text(r#"{"v":1,"type":"heartbeat","type":"vent"}"#))
                .await;
            let pad = format!("{{\"v\":1,\"type\":\"vent\",\"pad\":\"{}\"}}", "x".repeat(5 << 20));
            let _ = tokio::time::timeout(Duration::from_millis(500), o.send(Message::text(pad))).await;
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    });
    Load {
        _held: held,
        _deaf: deaf,
        garbage,
    }
}

/// Median and largest time of a plain `GET /`, ms, over `n`.
async fn page_latency(addr: std::net::SocketAddr, n: usize) -> (f64, f64, usize) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut times = Vec::new();
    let mut ok = 0;
    for _ in 0..n {
        let t0 = Instant::now();
        let mut s = tokio::net::TcpStream::connect(addr).await.expect("connect");
        s.write_all(format!("GET / HTTP/1.1\r\nhost: {addr}\r\n\r\n").as_bytes())
            .await
            .expect("write");
        let mut buf = Vec::new();
        let _ = tokio::time::timeout(Duration::from_secs(30), s.read_to_end(&mut buf)).await;
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        ok += buf.starts_with(b"HTTP/1.1 200") as usize;
    }
    times.sort_by(f64::total_cmp);
    (times[n / 2], times[n - 1], ok)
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
    std::fs::write(dir.path().join("big.bin"), vec![1u8; 16 << 20]).expect("big file");
    std::fs::write(dir.path().join("index.html"), "<html>bench</html>").expect("index");
    let mut c = client(addr, "control").await;
    let steps = 500;
    let (p50, max, _) = page_latency(addr, 20).await;
    println!("GET / alone: median {p50:.2} ms, max {max:.2} ms over 20");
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
            json!({"v":1,"type":"upload_plan","plan_id":id,"dt":0.02,"pressures":plan(steps)}).to_string(),
        ))
        .await
        .expect("send");
        next_of(&mut c, "validation").await;
        c.send(Message::text(json!({"v":1,"type":"execute","plan_id":id}).to_string()))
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
    // Under fault load.
    let rss0 = rss_mb();
    let fault = load(addr).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    c.send(Message::text(
        json!({"v":1,"type":"upload_plan","plan_id":"load","dt":0.02,"pressures":plan(steps)}).to_string(),
    ))
    .await
    .expect("send");
    next_of(&mut c, "validation").await;
    c.send(Message::text(
        json!({"v":1,"type":"execute","plan_id":"load"}).to_string(),
    ))
    .await
    .expect("send");
    let (p50, max, ok) = page_latency(addr, 20).await;
    let done = loop {
        let v = next_of(&mut c, "completed").await;
        if v["plan_id"] == "load" {
            break v;
        }
    };
    let t = &done["timing"];
    println!(
        "stream of {steps} steps at 50 Hz under fault load: setpoint lateness p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms; aborted: {}",
        t["p50_ms"].as_f64().unwrap_or(f64::NAN),
        t["p99_ms"].as_f64().unwrap_or(f64::NAN),
        t["max_ms"].as_f64().unwrap_or(f64::NAN),
        done["aborted"]
    );
    println!(
        "GET / under fault load: {ok}/20 answered 200, median {p50:.2} ms, max {max:.2} ms; memory +{:.0} MB (bench process, bridge and load together)",
        rss_mb() - rss0
    );
    fault.garbage.abort();
    drop(fault);
    let hostile = json!({"v":1,"type":"upload_plan","plan_id":"bad","dt":0.02,"pressures":vec![vec![-0.123_456_789_012_345_68_f64; 4]; 30_000]}).to_string();
    let t0 = Instant::now();
    c.send(Message::text(hostile.clone())).await.expect("send");
    let v = next_of(&mut c, "validation").await;
    println!(
        "upload + validation of a hostile plan ({} KB, every value wrong): {:.1} ms, {} violations listed",
        hostile.len() / 1024,
        t0.elapsed().as_secs_f64() * 1e3,
        v["violations"].as_array().map_or(0, |a| a.len())
    );
    let big = json!({"v":1,"type":"upload_plan","plan_id":"big","dt":0.02,"pressures":plan(1000)}).to_string();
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

//! Fault-injection soak: for a bounded time, many clients against one bridge on
//! the twin rig — controllers that leave right after `execute` (close frame or TCP reset),
//! go silent mid-run or abort; observers that read slowly, never read, or stop the rig;
//! slow downloads; abrupt disconnects; garbage bytes and messages; oversized messages — with
//! an invariant checker on the rig side:
//!
//! * every setpoint finite, within `0..=max`, and within the rate limit of the one before
//!   (from rest after a vent);
//! * no setpoint of a client's plan later than 40 ms after that client was gone (closed,
//!   reset, or its heartbeats older than the timeout): each client's plans carry its own
//!   marker value on channel 3, so the rig knows whose plan a setpoint belongs to;
//! * the bridge's memory stays bounded;
//! * then a legitimate client's run, in the middle of the noise, completes with its
//!   recording.

mod common;

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::*;
use futures_util::{SinkExt, StreamExt};
use scr_bridge::rig::twin::TwinRig;
use scr_bridge::rig::{Rig, RigError, RigInfo, Sample};
use serde_json::json;
use tokio::io::AsyncWriteExt;
use tokio::net::TcpStream;
use tokio_tungstenite::MaybeTlsStream;
use tokio_tungstenite::tungstenite::Message;

const REST: f64 = 0.001;
const MAX_STEP: f64 = 0.1;
const HEARTBEAT_MS: u64 = 300;
/// How long after its controller is gone a plan's setpoint may still go out.
const GRACE: Duration = Duration::from_millis(40);

/// The channel-3 value that marks the plans of client `id`.
fn marker(id: u64) -> f64 {
    0.01 + id as f64 * 1e-4
}

fn client_of(ch3: f64) -> Option<u64> {
    let id = ((ch3 - 0.01) / 1e-4).round();
    (id >= 1.0 && (marker(id as u64) - ch3).abs() < 1e-12).then_some(id as u64)
}

/// Everything the checker saw.
#[derive(Default)]
struct Seen {
    violations: Vec<String>,
    /// Plan setpoints per client: send times.
    plan_ticks: HashMap<u64, Vec<Instant>>,
    ticks: usize,
}

/// The rig-side invariant checker around the twin.
struct Checker {
    inner: TwinRig,
    max: f64,
    prev: Vec<f64>,
    seen: Arc<Mutex<Seen>>,
}

impl Rig for Checker {
    fn info(&self) -> RigInfo {
        self.inner.info()
    }
    fn tick(&mut self, sp: &[f64]) -> Result<Sample, RigError> {
        let now = Instant::now();
        let mut seen = self.seen.lock().unwrap();
        seen.ticks += 1;
        for (c, (&p, &q)) in sp.iter().zip(&self.prev).enumerate() {
            if !(p.is_finite() && (0.0..=self.max).contains(&p)) {
                seen.violations
                    .push(format!("channel {c}: {p} bar outside 0..={}", self.max));
            }
            if (p - q).abs() > MAX_STEP + 1e-9 {
                seen.violations
                    .push(format!("channel {c}: step {q} -> {p} over the rate limit"));
            }
        }
        if let Some(id) = client_of(sp[3]) {
            seen.plan_ticks.entry(id).or_default().push(now);
        }
        self.prev = sp.to_vec();
        drop(seen);
        self.inner.tick(sp)
    }
    fn vent(&mut self) -> Result<(), RigError> {
        self.prev = vec![REST; 4];
        self.inner.vent()
    }
    fn observe(&mut self) -> Result<Sample, RigError> {
        self.inner.observe()
    }
    fn settle(&mut self) -> Result<(), RigError> {
        self.prev = vec![REST; 4];
        self.inner.settle()
    }
}

/// When each client was gone (from the bridge's point of view at the latest).
type Gone = Arc<Mutex<HashMap<u64, Instant>>>;

fn plan_of(id: u64, steps: usize) -> Vec<Vec<f64>> {
    (0..steps)
        .map(|k| {
            let x = (0.001 + 0.008 * k as f64).min(0.5);
            vec![0.001, x, 0.5 * x, marker(id)]
        })
        .collect()
}

/// One faulty controller's attempt: connect as control; if granted, upload, execute, then
/// fault in the way `kind` says, recording when it was gone.
async fn faulty_controller(addr: std::net::SocketAddr, id: u64, kind: u64, gone: Gone) {
    let Ok(Ok((mut c, _))) = tokio::time::timeout(
        Duration::from_secs(2),
        tokio_tungstenite::connect_async(format!("ws://{addr}/ws?token={TOKEN}")),
    )
    .await
    else {
        return;
    };
    let _ = c
        .send(Message::text(
            json!({"v":1,"type":"hello","token":TOKEN,"role":"control"}).to_string(),
        ))
        .await;
    let granted = loop {
        match tokio::time::timeout(Duration::from_secs(2), c.next()).await {
            Ok(Some(Ok(Message::Text(t)))) if t.contains("\"welcome\"") => break t.contains("\"role\":\"control\""),
            Ok(Some(Ok(_))) => continue,
            _ => return,
        }
    };
    if !granted {
        return;
    }
    let up = json!({"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":plan_of(id, 150)});
    let _ = c.send(Message::text(up.to_string())).await;
    let _ = c
        .send(Message::text(json!({"v":1,"type":"execute","plan_id":"p"}).to_string()))
        .await;
    match kind % 4 {
        // Close right after execute.
        0 => {
            let _ = c.close(None).await;
            gone.lock().unwrap().insert(id, Instant::now());
        }
        // TCP reset right after execute.
        1 => {
            if let MaybeTlsStream::Plain(tcp) = c.get_ref() {
                #[allow(deprecated)]
                let _ = tcp.set_linger(Some(Duration::ZERO));
            }
            drop(c);
            gone.lock().unwrap().insert(id, Instant::now());
        }
        // Heartbeats for a while, then frozen (connected, silent, not reading).
        2 => {
            let mut last = Instant::now();
            for seq in 0..10 {
                tokio::time::sleep(Duration::from_millis(40)).await;
                let _ = c
                    .send(Message::text(json!({"v":1,"type":"heartbeat","seq":seq}).to_string()))
                    .await;
                last = Instant::now();
            }
            gone.lock()
                .unwrap()
                .insert(id, last + Duration::from_millis(HEARTBEAT_MS));
            tokio::time::sleep(Duration::from_millis(HEARTBEAT_MS + 700)).await;
            drop(c);
        }
        // A normal run with heartbeats, left mid-way.
        _ => {
            for seq in 0..15 {
                tokio::time::sleep(Duration::from_millis(50)).await;
                let _ = c
                    .send(Message::text(json!({"v":1,"type":"heartbeat","seq":seq}).to_string()))
                    .await;
            }
            drop(c);
            gone.lock().unwrap().insert(id, Instant::now());
        }
    }
}

/// Noise: observers that read slowly or never, observers that stop the rig, slow downloads,
/// abrupt disconnects, garbage, oversized messages. Runs until `stop`.
async fn noise(addr: std::net::SocketAddr, seed: u64, stop: Arc<AtomicBool>, stops_rig: bool) {
    let mut rng = Rng(seed | 1);
    while !stop.load(Ordering::SeqCst) {
        match rng.next() % 7 {
            0 => {
                // A slow download of the app's big file, held for a while.
                if let Ok(mut s) = TcpStream::connect(addr).await {
                    let _ = s
                        .write_all(format!("GET /big.bin HTTP/1.1\r\nhost: {addr}\r\n\r\n").as_bytes())
                        .await;
                    tokio::time::sleep(Duration::from_millis(rng.next() % 1500)).await;
                }
            }
            1 => {
                // Garbage bytes where a request head should be.
                if let Ok(mut s) = TcpStream::connect(addr).await {
                    let junk: Vec<u8> = (0..(rng.next() % 4000)).map(|_| rng.next() as u8).collect();
                    let _ = s.write_all(&junk).await;
                }
            }
            2 | 3 => {
                // An observer: garbage messages, slow reads or none, maybe an abort.
                let Ok(Ok((mut o, _))) = tokio::time::timeout(
                    Duration::from_secs(2),
                    tokio_tungstenite::connect_async(format!("ws://{addr}/ws?token={TOKEN}")),
                )
                .await
                else {
                    continue;
                };
                let _ = o
                    .send(Message::text(
                        json!({"v":1,"type":"hello","token":TOKEN,"role":"observe"}).to_string(),
                    ))
                    .await;
                let bad = [
                    "not json".to_string(),
                    r#"{"v":1,"type":"heartbeat","type":"vent"}"#.into(),
                    r#"{"v":1,"type":"abort","x":1}"#.into(),
                    r#"{"v":7,"type":"vent"}"#.into(),
                    json!({"v":1,"type":"upload_plan","plan_id":"o","dt":0.02,"pressures":[[9.0,9.0,9.0,9.0]]})
                        .to_string(),
                    json!({"v":1,"type":"execute","plan_id":"p"}).to_string(),
                ];
                let _ = o
                    .send(Message::text(bad[(rng.next() % bad.len() as u64) as usize].clone()))
                    .await;
                let _ = o.send(Message::binary(vec![1u8, 2, 3])).await;
                if stops_rig && rng.next().is_multiple_of(3) {
                    let _ = o.send(Message::text(json!({"v":1,"type":"abort"}).to_string())).await;
                }
                let reads = rng.next() % 40;
                for _ in 0..reads {
                    if tokio::time::timeout(Duration::from_millis(100), o.next())
                        .await
                        .is_err()
                    {
                        break;
                    }
                    tokio::time::sleep(Duration::from_millis(30)).await;
                }
                // Sometimes held without reading at all for a while.
                if rng.next().is_multiple_of(2) {
                    tokio::time::sleep(Duration::from_millis(rng.next() % 1000)).await;
                }
            }
            4 => {
                // An oversized message.
                if let Ok(Ok((o, _))) = tokio::time::timeout(
                    Duration::from_secs(2),
                    tokio_tungstenite::connect_async(format!("ws://{addr}/ws?token={TOKEN}")),
                )
                .await
                {
                    let (mut tx, _rx) = o.split();
                    let _ = tx
                        .send(Message::text(
                            json!({"v":1,"type":"hello","token":TOKEN,"role":"observe"}).to_string(),
                        ))
                        .await;
                    let _ = tokio::time::timeout(
                        Duration::from_secs(2),
                        tx.send(Message::text(format!(
                            "{{\"v\":1,\"type\":\"vent\",\"pad\":\"{}\"}}",
                            "x".repeat(5 << 20)
                        ))),
                    )
                    .await;
                }
            }
            5 => {
                // Connect and vanish: before hello, or without the token.
                let _ = TcpStream::connect(addr).await;
                let _ = raw_upgrade(addr, "/ws?token=wrong", None).await;
            }
            _ => {
                // An ordinary page load.
                let _ = tokio::time::timeout(Duration::from_secs(3), http_get(addr, "/")).await;
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn soak_under_faults_keeps_every_invariant() {
    let seen = Arc::new(Mutex::new(Seen::default()));
    let checker = Checker {
        inner: TwinRig::new(11).unwrap(),
        max: 0.9,
        prev: vec![REST; 4],
        seen: seen.clone(),
    };
    let lab = lab_config(Box::new(checker), |cfg| {
        cfg.heartbeat_timeout = Duration::from_millis(HEARTBEAT_MS);
        cfg.request_timeout = Duration::from_secs(1);
        cfg.max_connections = 128;
        cfg.max_transfers = 16;
    })
    .await;
    let addr = lab.bridge.addr;
    std::fs::write(lab.dir.path().join("static/big.bin"), vec![1u8; 8 << 20]).unwrap();
    let rss0 = rss_mb();
    let peak = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(AtomicBool::new(false));
    let sampler = {
        let (peak, stop) = (peak.clone(), stop.clone());
        tokio::spawn(async move {
            while !stop.load(Ordering::SeqCst) {
                peak.fetch_max(rss_mb() as u64, Ordering::SeqCst);
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        })
    };
    // Phase 1 (12 s): faulty controllers take turns, in the middle of all the noise,
    // observers among it stopping runs now and then.
    let noise_stop = Arc::new(AtomicBool::new(false));
    let mut noisy: Vec<_> = (0..12)
        .map(|i| tokio::spawn(noise(addr, 0x9e37 + i, noise_stop.clone(), true)))
        .collect();
    let gone: Gone = Arc::default();
    let phase1 = Instant::now() + Duration::from_secs(12);
    let mut id = 1;
    while Instant::now() < phase1 {
        faulty_controller(addr, id, id, gone.clone()).await;
        id += 1;
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    noise_stop.store(true, Ordering::SeqCst);
    for t in noisy.drain(..) {
        let _ = t.await;
    }
    // Phase 2: noise that does not stop the rig, and the lab's own run in its middle.
    let noise_stop = Arc::new(AtomicBool::new(false));
    let noisy: Vec<_> = (0..12)
        .map(|i| tokio::spawn(noise(addr, 0x51ed + i, noise_stop.clone(), false)))
        .collect();
    tokio::time::sleep(Duration::from_secs(1)).await;
    let mut c = loop {
        let mut c = ws(addr, TOKEN).await;
        send(&mut c, json!({"v":1,"type":"hello","token":TOKEN,"role":"control"})).await;
        if expect(&mut c, "welcome", 5).await["role"] == "control" {
            break c;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    };
    let legit = 800;
    upload(&mut c, "lab", &plan_of(legit, 150)).await;
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"lab"})).await;
    let mut seq = 0;
    let done = loop {
        let m = tokio::time::timeout(Duration::from_millis(100), c.next()).await;
        seq += 1;
        send(&mut c, json!({"v":1,"type":"heartbeat","seq":seq})).await;
        if let Ok(Some(Ok(Message::Text(t)))) = m
            && t.contains("\"completed\"")
        {
            break serde_json::from_str::<serde_json::Value>(t.as_str()).unwrap();
        }
    };
    noise_stop.store(true, Ordering::SeqCst);
    for t in noisy {
        let _ = t.await;
    }
    stop.store(true, Ordering::SeqCst);
    let _ = sampler.await;
    assert_eq!(
        (done["aborted"].clone(), done["steps"].clone()),
        (json!(false), json!(150)),
        "{done}"
    );
    let rec = recording(addr, &done).await;
    // The initial frame, 150 steps, and the ramp from the plan's last setpoint to rest.
    let ramp = scr_bridge::safety::ramp_to_rest(&plan_of(legit, 150)[149], &[0.001; 4], MAX_STEP).len();
    assert_eq!(rec.len(), 151 + ramp);
    // The invariants (the locks released before the shutdown awaits).
    let (runs, ticks) = {
        let seen = seen.lock().unwrap();
        assert!(
            seen.violations.is_empty(),
            "{:?}",
            &seen.violations[..seen.violations.len().min(10)]
        );
        let gone = gone.lock().unwrap();
        let mut late = Vec::new();
        for (client, at) in gone.iter() {
            for t in seen.plan_ticks.get(client).into_iter().flatten() {
                if *t > *at + GRACE {
                    late.push(format!("client {client}: a setpoint {:?} after it was gone", *t - *at));
                }
            }
        }
        assert!(late.is_empty(), "{late:?}");
        (seen.plan_ticks.len(), seen.ticks)
    };
    assert!(
        id > 8 && runs >= 4,
        "the soak exercised {id} controllers, {runs} of them streamed"
    );
    let grown = peak.load(Ordering::SeqCst) as f64 - rss0;
    assert!(grown < 400.0, "memory grew by {grown:.0} MB at the peak");
    eprintln!(
        "soak: {} controllers ({runs} streamed), {} setpoints, peak memory +{grown:.0} MB, the lab's run complete",
        id - 1,
        ticks
    );
    lab.bridge.shutdown().await;
}

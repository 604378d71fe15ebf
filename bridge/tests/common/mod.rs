//! Helpers of the bridge's socket tests: a bridge on the twin (or any rig) with a rig
//! wrapper that logs every setpoint with its time, WebSocket and raw HTTP clients.
#![allow(dead_code)]

use std::net::SocketAddr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use scr_bridge::rig::twin::TwinRig;
use scr_bridge::rig::{Rig, RigError, RigInfo, Sample};
use scr_bridge::server::{Bridge, BridgeConfig};
use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::Message;

pub type Ws = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<TcpStream>>;

pub const TOKEN: &str = "test-token-0123";

/// Every setpoint a rig received, with the time it was sent.
pub type SetpointLog = Arc<Mutex<Vec<(Instant, Vec<f64>)>>>;

/// A rig wrapper counting what reaches the valves, and logging every setpoint with the
/// time it was sent.
pub struct Counting {
    pub inner: Box<dyn Rig>,
    pub ticks: Arc<AtomicUsize>,
    pub vents: Arc<AtomicUsize>,
    pub log: SetpointLog,
}

impl Rig for Counting {
    fn info(&self) -> RigInfo {
        self.inner.info()
    }
    fn tick(&mut self, sp: &[f64]) -> Result<Sample, RigError> {
        self.ticks.fetch_add(1, Ordering::SeqCst);
        self.log.lock().unwrap().push((Instant::now(), sp.to_vec()));
        self.inner.tick(sp)
    }
    fn vent(&mut self) -> Result<(), RigError> {
        self.vents.fetch_add(1, Ordering::SeqCst);
        self.inner.vent()
    }
    fn observe(&mut self) -> Result<Sample, RigError> {
        self.inner.observe()
    }
    fn settle(&mut self) -> Result<(), RigError> {
        self.inner.settle()
    }
}

pub struct Lab {
    pub bridge: Bridge,
    pub ticks: Arc<AtomicUsize>,
    pub vents: Arc<AtomicUsize>,
    /// Every setpoint the rig received, with its time.
    pub log: SetpointLog,
    pub dir: tempfile::TempDir,
}

pub async fn lab_with(rig: Box<dyn Rig>, heartbeat_ms: u64) -> Lab {
    lab_config(rig, |cfg| cfg.heartbeat_timeout = Duration::from_millis(heartbeat_ms)).await
}

/// A bridge on `rig` with the test's settings changed by `edit`.
pub async fn lab_config(rig: Box<dyn Rig>, edit: impl FnOnce(&mut BridgeConfig)) -> Lab {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("static")).unwrap();
    std::fs::write(dir.path().join("static/index.html"), "<html>scr app</html>").unwrap();
    let info = rig.info();
    let mut cfg = BridgeConfig::new(
        "127.0.0.1:0".parse().unwrap(),
        TOKEN.into(),
        info.channels,
        info.max_pressure,
    );
    cfg.static_dir = dir.path().join("static");
    cfg.recordings_dir = dir.path().join("recordings");
    edit(&mut cfg);
    let ticks = Arc::new(AtomicUsize::new(0));
    let vents = Arc::new(AtomicUsize::new(0));
    let log = Arc::new(Mutex::new(Vec::new()));
    let rig = Box::new(Counting {
        inner: rig,
        ticks: ticks.clone(),
        vents: vents.clone(),
        log: log.clone(),
    });
    let bridge = Bridge::start(cfg, rig).await.unwrap();
    Lab {
        bridge,
        ticks,
        vents,
        log,
        dir,
    }
}

pub async fn lab() -> Lab {
    lab_with(Box::new(TwinRig::new(0).unwrap()), 60_000).await
}

pub async fn ws(addr: SocketAddr, token: &str) -> Ws {
    let (ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/ws?token={token}"))
        .await
        .unwrap();
    ws
}

/// The next text message, skipping the bridge's pings (the socket answers them itself);
/// `None` when the socket ends.
pub async fn next_text(ws: &mut Ws) -> Option<String> {
    loop {
        match ws.next().await {
            Some(Ok(Message::Text(t))) => return Some(t.to_string()),
            Some(Ok(Message::Ping(_) | Message::Pong(_))) => continue,
            _ => return None,
        }
    }
}

pub async fn send(ws: &mut Ws, v: Value) {
    ws.send(Message::text(v.to_string())).await.unwrap();
}

/// Next message of `type`, skipping others (telemetry, status), within `secs`.
pub async fn expect(ws: &mut Ws, ty: &str, secs: u64) -> Value {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(secs);
    loop {
        let msg = tokio::time::timeout_at(deadline, ws.next())
            .await
            .unwrap_or_else(|_| panic!("no `{ty}` within {secs} s"));
        let t = match msg {
            Some(Ok(Message::Text(t))) => t,
            // The bridge pings its controller; the socket answers by itself.
            Some(Ok(Message::Ping(_) | Message::Pong(_))) => continue,
            _ => panic!("socket ended waiting for `{ty}`: {msg:?}"),
        };
        let v: Value = serde_json::from_str(t.as_str()).unwrap();
        assert_eq!(v["v"], 1);
        if v["type"] == ty {
            return v;
        }
        assert_ne!(v["type"], "error", "unexpected error while waiting for `{ty}`: {v}");
    }
}

pub async fn controller(addr: SocketAddr) -> Ws {
    let mut c = ws(addr, TOKEN).await;
    send(&mut c, json!({"v":1,"type":"hello","token":TOKEN,"role":"control"})).await;
    let w = expect(&mut c, "welcome", 5).await;
    assert_eq!(w["role"], "control");
    c
}

pub fn ramp(n: usize, peak: f64) -> Vec<Vec<f64>> {
    (0..n)
        .map(|k| {
            let x = (std::f64::consts::PI * k as f64 / (n - 1) as f64).sin() * peak + 0.001;
            vec![0.001, x, 0.001, x * 0.5]
        })
        .collect()
}

pub async fn http_get(addr: SocketAddr, path: &str) -> (u16, Vec<u8>) {
    let mut s = TcpStream::connect(addr).await.unwrap();
    s.write_all(format!("GET {path} HTTP/1.1\r\nhost: {addr}\r\n\r\n").as_bytes())
        .await
        .unwrap();
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await.unwrap();
    let text = String::from_utf8_lossy(&buf);
    let code: u16 = text[9..12].parse().unwrap();
    let body_at = buf.windows(4).position(|w| w == b"\r\n\r\n").unwrap() + 4;
    (code, buf[body_at..].to_vec())
}

pub async fn raw_upgrade(addr: SocketAddr, path: &str, origin: Option<&str>) -> u16 {
    let mut s = TcpStream::connect(addr).await.unwrap();
    let origin = origin.map(|o| format!("origin: {o}\r\n")).unwrap_or_default();
    let req = format!(
        "GET {path} HTTP/1.1\r\nhost: {addr}\r\nupgrade: websocket\r\nconnection: Upgrade\r\nsec-websocket-version: 13\r\nsec-websocket-key: dGhlIHNhbXBsZSBub25jZQ==\r\n{origin}\r\n"
    );
    s.write_all(req.as_bytes()).await.unwrap();
    let mut buf = [0u8; 256];
    let n = s.read(&mut buf).await.unwrap();
    String::from_utf8_lossy(&buf[..n])[9..12].parse().unwrap()
}

/// Sends a raw request and reads the whole response: status and body.
pub async fn raw_request(addr: SocketAddr, request: &str) -> (u16, Vec<u8>) {
    let mut s = TcpStream::connect(addr).await.unwrap();
    s.write_all(request.as_bytes()).await.unwrap();
    let mut buf = Vec::new();
    let _ = s.read_to_end(&mut buf).await;
    let text = String::from_utf8_lossy(&buf);
    let code: u16 = text.get(9..12).and_then(|c| c.parse().ok()).unwrap_or(0);
    let body_at = buf
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .map_or(buf.len(), |p| p + 4);
    (code, buf[body_at..].to_vec())
}

/// This process's resident memory, MB (Linux).
pub fn rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(0.0, |kb| kb / 1024.0)
}

/// An observer's socket.
pub async fn observer(addr: SocketAddr) -> Ws {
    let mut o = ws(addr, TOKEN).await;
    send(&mut o, json!({"v":1,"type":"hello","token":TOKEN,"role":"observe"})).await;
    expect(&mut o, "welcome", 5).await;
    o
}

/// Uploads a plan and checks that it was accepted.
pub async fn upload(c: &mut Ws, id: &str, plan: &[Vec<f64>]) {
    send(
        c,
        json!({"v":1,"type":"upload_plan","plan_id":id,"dt":0.02,"pressures":plan}),
    )
    .await;
    let v = expect(c, "validation", 10).await;
    assert_eq!(v["ok"], true, "{v}");
}

/// A plan that climbs on channel 1 by `rate` bar per step to `peak` and holds there.
pub fn climb(n: usize, rate: f64, peak: f64) -> Vec<Vec<f64>> {
    (0..n)
        .map(|k| vec![0.001, (0.001 + rate * (k + 1) as f64).min(peak), 0.001, 0.001])
        .collect()
}

/// Heartbeats through a running plan's telemetry up to step `last`, then returns its
/// `completed`.
pub async fn completed_after(c: &mut Ws, last: u64) -> Value {
    loop {
        let v = expect(c, "telemetry", 10).await;
        send(c, json!({"v":1,"type":"heartbeat","seq":0})).await;
        if v["step"] == last {
            return expect(c, "completed", 10).await;
        }
    }
}

/// The recording of a completed run.
pub async fn recording(addr: SocketAddr, done: &Value) -> scr_core::data::Recording {
    let id = done["recording_id"].as_str().unwrap();
    let (code, bytes) = http_get(addr, &format!("/recordings/{id}.npz?token={TOKEN}")).await;
    assert_eq!(code, 200, "recording {id}");
    scr_core::data::Recording::from_npz(&bytes).unwrap()
}

/// Whether counters are used (silences dead-code analysis of the helpers per test binary).
pub fn ticks(lab: &Lab) -> usize {
    lab.ticks.load(Ordering::SeqCst)
}

/// A small deterministic generator (xorshift), for seeded tests.
pub struct Rng(pub u64);

impl Rng {
    pub fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    /// Uniform in `0..n` (0 for `n` 0).
    pub fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
}

/// Starts `scr-rig-emulator` with `args`; returns it and its pseudo-terminal's path.
pub fn start_emulator(args: &[&str]) -> (std::process::Child, String) {
    use std::io::BufRead;
    let mut emu = std::process::Command::new(env!("CARGO_BIN_EXE_scr-rig-emulator"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufReader::new(emu.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let path = line
        .trim()
        .strip_prefix("SCR_RIG_PTY=")
        .unwrap_or_else(|| panic!("unexpected emulator output `{line}`"))
        .to_owned();
    (emu, path)
}

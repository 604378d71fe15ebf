//! The invariant checker: a seeded random population of clients (controllers, observers,
//! token-less clients) sends random valid and invalid messages, frames and disconnects to a
//! bridge on the twin rig and on the rig emulator, then the bridge is shut down mid-stream.
//! Every setpoint the rig received (logged by a wrapper around the twin, by the emulator's
//! `--log` on the serial path) and every reply are checked:
//!
//! * no setpoint outside `0..=0.9` bar, no rise over the rate limit, no fall faster than
//!   the rig's loss ramp;
//! * no setpoint of a client's plan later than one step after the client was gone;
//! * no refused plan or amendment streamed (each plan and amendment carries its own marker
//!   value on channel 4, so the rig's log says whose setpoint each one was);
//! * the rig at rest within [`REST_WITHIN`] of every loss of a streaming controller;
//! * the bridge's memory below a bound;
//! * every `completed` matched by a recording.
//!
//! On failure it prints the seed and the shortest action sequence found that still fails.
//! `SCR_SOAK_SECONDS` (default 25 per rig) sets how long each rig is soaked; a benchmark run
//! is `SCR_SOAK_SECONDS=300 cargo test --release --locked --workspace --test invariants`.

mod common;

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::*;
use futures_util::{SinkExt, StreamExt};
use scr_bridge::rig::twin::TwinRig;
use scr_bridge::rig::{Rig, RigError, RigInfo, Sample};
use scr_bridge::server::{Bridge, BridgeConfig};
use serde_json::{Value, json};
use tokio::io::AsyncWriteExt;
use tokio::sync::mpsc;
use tokio_tungstenite::tungstenite::Message;

const MAX: f64 = 0.9;
const MAX_STEP: f64 = 0.1;
/// The fastest fall of the rig's loss ramp: its full scale (the twin's 2 bar valve, behind
/// the emulator too) in [`scr_bridge::rig::LOSS_RAMP_STEPS`] steps.
const MAX_FALL: f64 = 2.0 / scr_bridge::rig::LOSS_RAMP_STEPS as f64;
const REST: f64 = 0.001;
const HEARTBEAT_MS: u64 = 300;
/// A plan's setpoint may still go out this long after its client was gone (the step that
/// notices, and a loaded machine's slack).
const GRACE_US: u64 = 45_000;
/// After a streaming controller is lost the rig is at rest (or vented) within this: the
/// step that notices and the rig's 4-step loss ramp, 100 ms, with a loaded machine's slack.
const REST_WITHIN_US: u64 = 160_000;
/// The documented bound, for the message.
const REST_WITHIN: &str = "160 ms";
/// Memory the bridge (and this test's clients, in the same process) may grow by at the peak.
const RSS_BOUND_MB: f64 = 64.0;
/// Client slots in a scenario.
const SLOTS: usize = 4;

fn now_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

/// What a scenario does, one action after the other.
#[derive(Clone, Debug)]
enum Action {
    /// Connect a client in `slot` (closing the one there): control, observe, or without the token.
    Connect { slot: usize, role: &'static str },
    /// Upload a plan (refused by the rig's limits when `valid` is false) and execute it
    /// (`slot` [`SLOTS`]: whichever client controls, a new one if none does).
    Run { slot: usize, valid: bool, from_rest: bool },
    /// Amend the running plan 10 steps ahead (a tail that jumps when `valid` is false;
    /// `slot` [`SLOTS`]: whichever client controls).
    Amend { slot: usize, valid: bool },
    /// Abort or vent (any client).
    Stop { slot: usize, vent: bool },
    /// A bad message, a binary frame, invalid UTF-8 or a 4 MB hostile `validate`.
    Junk { slot: usize, kind: u8 },
    /// Close the socket, reset it, or go silent (no heartbeats, no reads).
    Leave { slot: usize, how: u8 },
    /// A token-less connection: a slow request head, a wrong token, garbage.
    Stranger { kind: u8 },
    /// Wait, letting the stream run.
    Wait { ms: u64 },
}

fn scenario(seed: u64, actions: usize) -> Vec<Action> {
    let mut r = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
    (0..actions)
        .map(|_| {
            let slot = r.below(SLOTS as u64) as usize;
            // Most plans and amendments go to the client in control, if any.
            let sender = if r.below(4) > 0 { SLOTS } else { slot };
            match r.below(24) {
                0 | 1 => Action::Connect {
                    slot,
                    role: ["control", "control", "control", "observe", "tokenless"][r.below(5) as usize],
                },
                2..=7 => Action::Run {
                    slot: sender,
                    valid: r.below(5) > 0,
                    from_rest: r.below(4) == 0,
                },
                8..=11 => Action::Amend {
                    slot: sender,
                    valid: r.below(3) > 0,
                },
                12 => Action::Stop {
                    slot,
                    vent: r.below(2) == 0,
                },
                13 | 14 => Action::Junk {
                    slot,
                    kind: r.below(5) as u8,
                },
                15 | 16 => Action::Leave {
                    slot,
                    how: r.below(3) as u8,
                },
                17 => Action::Stranger { kind: r.below(3) as u8 },
                _ => Action::Wait { ms: 100 + r.below(600) },
            }
        })
        .collect()
}

/// Who each channel-4 marker belongs to.
#[derive(Clone, Debug)]
struct Mark {
    conn: u64,
    /// Refused by the bridge (a plan over the limits, an amendment not answered `amended`).
    refused: bool,
    what: String,
}

#[derive(Default)]
struct Book {
    marks: HashMap<u64, Mark>,
    /// When each connection was gone, unix µs (closed, reset, or silent plus the timeout).
    gone: HashMap<u64, u64>,
    completed: Vec<Value>,
    next_mark: u64,
    next_conn: u64,
}

/// Marks per scenario: whole millibar (the serial path rounds to them), at most 0.09 bar (a
/// plan's first step from rest stays within the rate limit).
const MARKS: u64 = 80;

fn marker(id: u64) -> f64 {
    0.01 + id as f64 * 1e-3
}

/// A plan's (or amendment's) row at pressure `p`: channel 3 is half of channel 2 plus
/// 0.05 bar, a relation no ramp to rest keeps (it pulls every channel toward rest at once),
/// so a ramp's setpoint is never taken for a plan's.
fn row(p: f64, mark: u64) -> Vec<f64> {
    vec![REST, p, 0.5 * p + 0.05, marker(mark)]
}

/// The mark of a plan's or amendment's setpoint; `None` for any other (a ramp's).
fn mark_of(sp: &[f64]) -> Option<u64> {
    // Whole millibar on the serial path: 0.75 mbar of rounding at most.
    let planned = (sp[0] - REST).abs() < 1e-3 && (sp[2] - (0.5 * sp[1] + 0.05)).abs() < 1.2e-3;
    let id = ((sp[3] - 0.01) / 1e-3).round();
    (planned && id >= 0.0 && id < MARKS as f64 && (marker(id as u64) - sp[3]).abs() < 1e-9).then_some(id as u64)
}

/// Channel 2 of every plan: up at 8 mbar a step to 0.6 bar, from step `k` of the plan.
fn level(k: usize) -> f64 {
    (REST + 0.008 * (k + 1) as f64).min(0.6)
}

fn plan(mark: u64, steps: usize, valid: bool) -> Vec<Vec<f64>> {
    (0..steps)
        .map(|k| row(if !valid && k == 5 { 0.95 } else { level(k) }, mark))
        .collect()
}

/// One client: its socket served by a task (reading, answering pings, heartbeating while it
/// controls), commanded through a channel.
struct Client {
    conn: u64,
    tx: mpsc::UnboundedSender<Out>,
    last_step: Arc<AtomicU64>,
    answers: mpsc::UnboundedReceiver<Value>,
    /// The id of the plan it executed last.
    last_plan: Option<String>,
    /// Whether the bridge made it the controller.
    controls: Arc<std::sync::atomic::AtomicBool>,
}

enum Out {
    Text(String),
    Raw(Message),
    Close,
    Reset,
    Mute,
}

async fn connect(addr: std::net::SocketAddr, role: &str, book: &Arc<Mutex<Book>>) -> Option<Client> {
    let token = if role == "tokenless" { "not-the-token" } else { TOKEN };
    let (ws, _) = tokio::time::timeout(
        Duration::from_secs(2),
        tokio_tungstenite::connect_async(format!("ws://{addr}/ws?token={token}")),
    )
    .await
    .ok()?
    .ok()?;
    let conn = {
        let mut b = book.lock().unwrap();
        b.next_conn += 1;
        b.next_conn
    };
    let (tx, mut rx) = mpsc::unbounded_channel::<Out>();
    let (answer_tx, answers) = mpsc::unbounded_channel();
    let last_step = Arc::new(AtomicU64::new(u64::MAX));
    let controls = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (step, book, granted) = (last_step.clone(), book.clone(), controls.clone());
    let role = role.to_owned();
    tokio::spawn(async move {
        let mut ws = ws;
        let _ = ws.send(Message::text(json!({"v":1,"type":"hello","token":TOKEN,"role":if role == "control" { "control" } else { "observe" }}).to_string())).await;
        let mut beat = tokio::time::interval(Duration::from_millis(100));
        let mut seq = 0u64;
        loop {
            tokio::select! {
                out = rx.recv() => match out {
                    Some(Out::Text(t)) => { let _ = ws.send(Message::text(t)).await; }
                    Some(Out::Raw(m)) => { let _ = ws.send(m).await; }
                    Some(Out::Mute) => {
                        // Silent and not reading, until closed.
                        book.lock().unwrap().gone.entry(conn).or_insert(now_us() + HEARTBEAT_MS * 1000);
                        while let Some(o) = rx.recv().await {
                            if matches!(o, Out::Close | Out::Reset) { break; }
                        }
                        return;
                    }
                    Some(Out::Reset) => {
                        if let tokio_tungstenite::MaybeTlsStream::Plain(tcp) = ws.get_ref() {
                            #[allow(deprecated)]
                            let _ = tcp.set_linger(Some(Duration::ZERO));
                        }
                        book.lock().unwrap().gone.entry(conn).or_insert(now_us());
                        return;
                    }
                    Some(Out::Close) | None => {
                        book.lock().unwrap().gone.entry(conn).or_insert(now_us());
                        let _ = tokio::time::timeout(Duration::from_millis(200), ws.close(None)).await;
                        return;
                    }
                },
                _ = beat.tick() => {
                    seq += 1;
                    if role == "control" && ws.send(Message::text(json!({"v":1,"type":"heartbeat","seq":seq}).to_string())).await.is_err() {
                        book.lock().unwrap().gone.entry(conn).or_insert(now_us());
                        return;
                    }
                }
                msg = ws.next() => {
                    let Some(Ok(msg)) = msg else {
                        book.lock().unwrap().gone.entry(conn).or_insert(now_us());
                        return;
                    };
                    let Ok(v) = serde_json::from_str::<Value>(msg.to_text().unwrap_or("")) else { continue };
                    match v["type"].as_str() {
                        Some("telemetry") => step.store(v["step"].as_u64().unwrap_or(0), Ordering::SeqCst),
                        Some("welcome") => granted.store(v["role"] == "control", Ordering::SeqCst),
                        Some("completed") => {
                            // Every client hears it: kept once.
                            let mut b = book.lock().unwrap();
                            if !b.completed.iter().any(|c| c["recording_id"] == v["recording_id"] && c["plan_id"] == v["plan_id"]) {
                                b.completed.push(v);
                            }
                        }
                        Some("amended" | "error") => { let _ = answer_tx.send(v); }
                        _ => {}
                    }
                }
            }
        }
    });
    Some(Client {
        conn,
        tx,
        last_step,
        answers,
        last_plan: None,
        controls,
    })
}

/// The client in `slot`, or for [`SLOTS`] the one in control.
fn pick(slots: &mut [Option<Client>], slot: usize) -> Option<&mut Client> {
    if slot < SLOTS {
        return slots[slot].as_mut();
    }
    slots.iter_mut().flatten().find(|c| c.controls.load(Ordering::SeqCst))
}

/// Runs `actions` against a bridge at `addr`; the clients and marks go into `book`.
async fn play(addr: std::net::SocketAddr, actions: &[Action], book: &Arc<Mutex<Book>>) {
    let mut slots: Vec<Option<Client>> = (0..SLOTS).map(|_| None).collect();
    let new_mark = |conn: u64, refused: bool, what: String| {
        let mut b = book.lock().unwrap();
        let id = b.next_mark;
        (id < MARKS).then(|| {
            b.next_mark += 1;
            b.marks.insert(id, Mark { conn, refused, what });
            id
        })
    };
    for (i, a) in actions.iter().enumerate() {
        match *a {
            Action::Connect { slot, role } => {
                if let Some(old) = slots[slot].take() {
                    let _ = old.tx.send(Out::Close);
                }
                slots[slot] = connect(addr, role, book).await;
                tokio::time::sleep(Duration::from_millis(30)).await;
            }
            Action::Run { slot, valid, from_rest } => {
                if slot == SLOTS && pick(&mut slots, slot).is_none() {
                    // Nobody controls: a new controller comes (in the first free slot).
                    let free = slots.iter().position(Option::is_none).unwrap_or(0);
                    if let Some(old) = slots[free].take() {
                        let _ = old.tx.send(Out::Close);
                    }
                    slots[free] = connect(addr, "control", book).await;
                    tokio::time::sleep(Duration::from_millis(60)).await;
                }
                let Some(c) = pick(&mut slots, slot) else { continue };
                let Some(id) = new_mark(c.conn, !valid, format!("action {i}: plan")) else {
                    continue;
                };
                c.last_plan = Some(format!("m{id}"));
                let pressures = plan(id, 150, valid);
                let start = if from_rest { "rest" } else { "current" };
                let _ = c.tx.send(Out::Text(
                    json!({"v":1,"type":"upload_plan","plan_id":format!("m{id}"),"dt":0.02,"pressures":pressures})
                        .to_string(),
                ));
                let _ = c.tx.send(Out::Text(
                    json!({"v":1,"type":"execute","plan_id":format!("m{id}"),"start":start}).to_string(),
                ));
                tokio::time::sleep(Duration::from_millis(40)).await;
            }
            Action::Amend { slot, valid } => {
                let Some(c) = pick(&mut slots, slot) else { continue };
                let at = c.last_step.load(Ordering::SeqCst);
                let from = if at == u64::MAX { 20 } else { at as usize + 10 };
                let Some(id) = new_mark(c.conn, true, format!("action {i}: amendment from step {from}")) else {
                    continue;
                };
                let plan_id = c.last_plan.clone().unwrap_or_else(|| "none".into());
                let tail: Vec<Vec<f64>> = (from..from + 60)
                    .map(|k| row(if valid { level(k) } else { (level(k) + 0.3).min(MAX) }, id))
                    .collect();
                while c.answers.try_recv().is_ok() {}
                let _ = c.tx.send(Out::Text(
                    json!({"v":1,"type":"amend","plan_id":plan_id,"from_step":from,"pressures":tail}).to_string(),
                ));
                // Refused unless answered `amended` for this step within a second.
                let deadline = tokio::time::Instant::now() + Duration::from_secs(1);
                while let Ok(Some(v)) = tokio::time::timeout_at(deadline, c.answers.recv()).await {
                    if v["type"] == "amended" && v["from_step"] == from {
                        book.lock().unwrap().marks.get_mut(&id).unwrap().refused = false;
                        break;
                    }
                }
            }
            Action::Stop { slot, vent } => {
                let Some(c) = &slots[slot] else { continue };
                let _ = c.tx.send(Out::Text(
                    json!({"v":1,"type":if vent { "vent" } else { "abort" }}).to_string(),
                ));
            }
            Action::Junk { slot, kind } => {
                let Some(c) = &slots[slot] else { continue };
                let m = match kind {
                    0 => Out::Text(r#"{"v":1,"type":"heartbeat","type":"vent"}"#.into()),
                    1 => Out::Raw(Message::binary(vec![1u8, 2, 3])),
                    2 => Out::Text(
                        json!({"v":1,"type":"upload_plan","plan_id":"m1","dt":0.02,"pressures":[[null,0,0,0]]})
                            .to_string(),
                    ),
                    3 => Out::Text(format!(
                        r#"{{"v":1,"type":"validate","plan_id":"p","x":[{}]}}"#,
                        vec![r#"{"":0}"#; 500_000].join(",")
                    )),
                    _ => Out::Text(
                        json!({"v":1,"type":"amend","plan_id":"m1","from_step":1,"pressures":[[0.5,0.5,0.5,0.5]]})
                            .to_string(),
                    ),
                };
                let _ = c.tx.send(m);
            }
            Action::Leave { slot, how } => {
                let Some(c) = slots[slot].take() else { continue };
                let _ = c.tx.send(match how {
                    0 => Out::Close,
                    1 => Out::Reset,
                    _ => Out::Mute,
                });
                if how == 2 {
                    // The muted client stays, silent, until the scenario ends.
                    slots[slot] = Some(c);
                }
            }
            Action::Stranger { kind } => {
                let head = match kind {
                    0 => format!("GET / HTTP/1.1\r\nhost: {addr}\r\nx-slow: "),
                    1 => format!(
                        "GET /ws?token=wrong HTTP/1.1\r\nhost: {addr}\r\nupgrade: websocket\r\nconnection: Upgrade\r\nsec-websocket-version: 13\r\nsec-websocket-key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n"
                    ),
                    _ => "\u{1}\u{2}garbage\r\n\r\n".into(),
                };
                tokio::spawn(async move {
                    if let Ok(mut s) = tokio::net::TcpStream::connect(addr).await {
                        let _ = s.write_all(head.as_bytes()).await;
                        tokio::time::sleep(Duration::from_secs(3)).await;
                    }
                });
            }
            Action::Wait { ms } => tokio::time::sleep(Duration::from_millis(ms)).await,
        }
    }
    // Everyone leaves at the end but one observer, who hears the shutdown.
    tokio::time::sleep(Duration::from_millis(200)).await;
    for c in slots.into_iter().flatten() {
        let _ = c.tx.send(Out::Close);
    }
}

/// One line of the rig's log: when (unix µs), and the setpoint (`None`: a vent).
type Logged = (u64, Option<Vec<f64>>);

/// The twin, logging what it is sent as the emulator's `--log` does.
struct LoggingTwin {
    inner: TwinRig,
    log: Arc<Mutex<Vec<Logged>>>,
}

impl Rig for LoggingTwin {
    fn info(&self) -> RigInfo {
        self.inner.info()
    }
    fn tick(&mut self, sp: &[f64]) -> Result<Sample, RigError> {
        self.log.lock().unwrap().push((now_us(), Some(sp.to_vec())));
        self.inner.tick(sp)
    }
    fn vent(&mut self) -> Result<(), RigError> {
        self.log.lock().unwrap().push((now_us(), None));
        self.inner.vent()
    }
    fn observe(&mut self) -> Result<Sample, RigError> {
        self.inner.observe()
    }
    fn settle(&mut self) -> Result<(), RigError> {
        self.log.lock().unwrap().push((now_us(), None));
        self.inner.settle()
    }
}

/// Which rig a scenario runs on.
#[derive(Clone, Copy, Debug)]
enum RigKind {
    Twin,
    Emulator,
}

/// Reads a rig's log once the bridge is down.
type LogReader = Box<dyn FnOnce() -> Vec<Logged>>;

/// The rig, and how to read its log once the bridge is down.
fn open_rig(kind: RigKind, dir: &std::path::Path) -> (Box<dyn Rig>, LogReader, Option<std::process::Child>) {
    match kind {
        RigKind::Twin => {
            let log = Arc::new(Mutex::new(Vec::new()));
            let rig = LoggingTwin {
                inner: TwinRig::new(5).unwrap(),
                log: log.clone(),
            };
            (Box::new(rig), Box::new(move || log.lock().unwrap().clone()), None)
        }
        RigKind::Emulator => {
            let path = dir.join("emulator.log");
            let (emu, pty) = start_emulator(&["--log", path.to_str().unwrap()]);
            let port = serialport::new(&pty, 115_200)
                .timeout(Duration::from_millis(5))
                .open_native()
                .unwrap();
            let rig = scr_bridge::rig::serial::SerialRig::connect(Box::new(port), "emulator")
                .unwrap()
                .with_settle_time(Duration::from_millis(500));
            let read = move || {
                std::fs::read_to_string(&path)
                    .unwrap_or_default()
                    .lines()
                    .filter_map(|l| {
                        let mut f = l.split(' ');
                        let t: u64 = f.next()?.parse().ok()?;
                        let rest: Vec<&str> = f.collect();
                        Some((
                            t,
                            (rest != ["vent"]).then(|| rest.iter().filter_map(|v| v.parse().ok()).collect()),
                        ))
                    })
                    .collect()
            };
            (Box::new(rig), Box::new(read), Some(emu))
        }
    }
}

/// Plays `actions` on a fresh bridge on `kind`, shuts it down mid-stream, and returns the
/// invariants it broke.
async fn check(kind: RigKind, actions: &[Action]) -> (Vec<String>, String) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("static")).unwrap();
    std::fs::write(dir.path().join("static/index.html"), "app").unwrap();
    let (rig, read_log, emulator) = open_rig(kind, dir.path());
    assert!(
        (rig.info().max_fall_step - MAX_FALL).abs() < 1e-9,
        "the rig's loss ramp: {}",
        rig.info().max_fall_step
    );
    let mut cfg = BridgeConfig::new("127.0.0.1:0".parse().unwrap(), TOKEN.into(), 4, rig.info().max_pressure);
    cfg.static_dir = dir.path().join("static");
    cfg.recordings_dir = dir.path().join("recordings");
    cfg.heartbeat_timeout = Duration::from_millis(HEARTBEAT_MS);
    cfg.request_timeout = Duration::from_secs(2);
    let bridge = Bridge::start(cfg, rig).await.unwrap();
    let addr = bridge.addr;
    let book = Arc::new(Mutex::new(Book::default()));
    let witness = connect(addr, "observe", &book).await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let rss0 = rss_mb();
    let peak = Arc::new(AtomicU64::new(rss0 as u64));
    let sampler = {
        let peak = peak.clone();
        tokio::spawn(async move {
            loop {
                peak.fetch_max(rss_mb() as u64, Ordering::SeqCst);
                tokio::time::sleep(Duration::from_millis(25)).await;
            }
        })
    };
    // The last action starts a run, so the shutdown comes mid-stream.
    let mut all = actions.to_vec();
    all.extend([
        Action::Connect {
            slot: 0,
            role: "control",
        },
        Action::Run {
            slot: 0,
            valid: true,
            from_rest: false,
        },
        Action::Wait { ms: 400 },
    ]);
    play(addr, &all, &book).await;
    bridge.shutdown().await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    sampler.abort();
    drop(witness);
    if let Some(mut e) = emulator {
        let _ = e.kill();
        let _ = e.wait();
    }
    let log = read_log();
    let grown = peak.load(Ordering::SeqCst) as f64 - rss0;
    let book = book.lock().unwrap();
    let mut broken = violations(&log, &book, grown);
    let recordings: Vec<String> = std::fs::read_dir(dir.path().join("recordings")).map_or(vec![], |d| {
        d.filter_map(|e| e.ok()?.file_name().into_string().ok()).collect()
    });
    for done in &book.completed {
        let id = done["recording_id"].as_str().unwrap_or("");
        if id.is_empty() || !recordings.contains(&format!("{id}.npz")) {
            broken.push(format!(
                "`completed` of {} has no recording ({id:?}, {})",
                done["plan_id"], done["recording_error"]
            ));
        }
    }
    let streamed = book
        .marks
        .keys()
        .filter(|m| {
            log.iter()
                .any(|(_, sp)| sp.as_ref().is_some_and(|sp| mark_of(sp) == Some(**m)))
        })
        .count();
    let reasons: Vec<String> = book
        .completed
        .iter()
        .map(|c| format!("{} steps: {}", c["steps"], c["reason"].as_str().unwrap_or("to its end")))
        .collect();
    let summary = format!(
        "{} setpoints, {} plans and amendments ({streamed} streamed), {} completed ({}), memory +{grown:.0} MB",
        log.len(),
        book.marks.len(),
        book.completed.len(),
        reasons.join("; ")
    );
    (broken, summary)
}

/// The invariants over the rig's log and the book of clients and marks.
fn violations(log: &[Logged], book: &Book, grown_mb: f64) -> Vec<String> {
    let mut out = Vec::new();
    let mut prev = vec![REST; 4];
    for (t, sp) in log {
        let Some(sp) = sp else {
            prev = vec![REST; 4];
            continue;
        };
        for (c, (&p, &q)) in sp.iter().zip(&prev).enumerate() {
            if !(p.is_finite() && (0.0..=MAX + 1e-9).contains(&p)) {
                out.push(format!("t={t}: channel {c} at {p} bar, outside 0..={MAX}"));
            }
            // Setpoints travel as whole millibar on the serial path. A fall may be as fast as
            // the rig's loss ramp (after a lost controller); a rise never above the limit.
            let limit = if p < q { MAX_STEP.max(MAX_FALL) } else { MAX_STEP };
            if (p - q).abs() > limit + 1.5e-3 {
                out.push(format!(
                    "t={t}: channel {c} stepped {q} -> {p}, over the rate limit ({limit} bar)"
                ));
            }
        }
        prev = sp.clone();
        let Some(mark) = mark_of(sp).and_then(|m| book.marks.get(&m)) else {
            continue;
        };
        if mark.refused {
            out.push(format!("t={t}: a setpoint of {} (refused) was streamed", mark.what));
        }
        if let Some(&gone) = book.gone.get(&mark.conn)
            && *t > gone + GRACE_US
        {
            out.push(format!(
                "t={t}: a setpoint of {} {} ms after its client was gone",
                mark.what,
                (*t - gone) / 1000
            ));
        }
    }
    // Rest after every loss of a streaming controller.
    for (&conn, &gone) in &book.gone {
        let streaming = log.iter().any(|(t, sp)| {
            *t + 40_000 >= gone
                && *t <= gone + GRACE_US
                && sp
                    .as_ref()
                    .and_then(|sp| mark_of(sp))
                    .and_then(|m| book.marks.get(&m))
                    .is_some_and(|m| m.conn == conn)
        });
        if !streaming {
            continue;
        }
        let rest = log
            .iter()
            .find(|(t, sp)| *t >= gone && sp.as_ref().is_none_or(|sp| sp.iter().all(|p| (p - REST).abs() < 2e-3)));
        match rest {
            Some((t, _)) if *t <= gone + REST_WITHIN_US => {}
            Some((t, _)) => out.push(format!(
                "client {conn} lost at {gone}: at rest only {} ms later (documented: {REST_WITHIN})",
                (t - gone) / 1000
            )),
            None => out.push(format!("client {conn} lost at {gone}: never at rest")),
        }
    }
    if grown_mb > RSS_BOUND_MB {
        out.push(format!(
            "memory grew by {grown_mb:.0} MB at the peak (bound {RSS_BOUND_MB} MB)"
        ));
    }
    out
}

/// The shortest sub-sequence of `actions` found (by removing chunks, within `budget`) that
/// still breaks an invariant.
async fn shrink(kind: RigKind, mut actions: Vec<Action>, budget: Duration) -> Vec<Action> {
    let until = Instant::now() + budget;
    let mut chunk = actions.len() / 2;
    while chunk >= 1 && Instant::now() < until {
        let mut i = 0;
        let mut removed = false;
        while i < actions.len() && Instant::now() < until {
            let mut fewer = actions.clone();
            fewer.drain(i..(i + chunk).min(actions.len()));
            if !check(kind, &fewer).await.0.is_empty() {
                actions = fewer;
                removed = true;
            } else {
                i += chunk;
            }
        }
        if !removed {
            chunk /= 2;
        }
    }
    actions
}

/// One soak at a time: the memory bound is the process's.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

// Held across the whole soak on purpose: the soaks run one after the other.
#[allow(clippy::await_holding_lock)]
async fn soak(kind: RigKind) {
    let _alone = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let seconds: u64 = std::env::var("SCR_SOAK_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(25);
    let until = Instant::now() + Duration::from_secs(seconds);
    let base: u64 = std::env::var("SCR_SOAK_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let mut seed = base;
    while seed == base || Instant::now() < until {
        let actions = scenario(seed, 60);
        let (broken, summary) = check(kind, &actions).await;
        eprintln!("{kind:?} seed {seed}: {summary}");
        if !broken.is_empty() {
            let shortest = shrink(kind, actions, Duration::from_secs(120)).await;
            panic!(
                "{kind:?} seed {seed} broke {} invariant(s), e.g. {:?}\nthe shortest sequence found that still fails ({} actions; rerun with SCR_SOAK_SEED={seed}):\n{shortest:#?}",
                broken.len(),
                &broken[..broken.len().min(5)],
                shortest.len()
            );
        }
        seed += 1;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn random_clients_never_break_an_invariant_on_the_twin() {
    soak(RigKind::Twin).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn random_clients_never_break_an_invariant_on_the_emulator() {
    soak(RigKind::Emulator).await;
}

/// The checker itself catches each kind of break, on logs made by hand.
#[test]
fn the_checker_catches_every_kind_of_break() {
    let mut book = Book::default();
    book.marks.insert(
        1,
        Mark {
            conn: 1,
            refused: false,
            what: "plan 1".into(),
        },
    );
    book.marks.insert(
        2,
        Mark {
            conn: 1,
            refused: true,
            what: "plan 2".into(),
        },
    );
    let at = |ms: u64| 1_000_000 + ms * 1000;
    let sp = |k: usize, m: u64| Some(row(level(k), m));
    let good: Vec<Logged> = (0..5)
        .map(|k| (at(20 * k as u64), sp(k, 1)))
        .chain([(at(100), Some(vec![REST; 4]))])
        .collect();
    assert!(
        violations(&good, &book, 1.0).is_empty(),
        "{:?}",
        violations(&good, &book, 1.0)
    );
    let has = |log: &[Logged], book: &Book, grown: f64, needle: &str| {
        let v = violations(log, book, grown);
        assert!(v.iter().any(|m| m.contains(needle)), "`{needle}` not found in {v:?}");
    };
    has(
        &[(at(0), Some(vec![REST, 0.95, 0.5, 0.5]))],
        &book,
        0.0,
        "outside 0..=0.9",
    );
    has(
        &[(at(0), sp(0, 1)), (at(20), Some(row(0.3, 1)))],
        &book,
        0.0,
        "over the rate limit",
    );
    has(&[(at(0), sp(0, 2))], &book, 0.0, "(refused) was streamed");
    book.gone.insert(1, at(0));
    has(&good, &book, 0.0, "after its client was gone");
    // Lost at 0 ms while streaming, at rest only 340 ms later.
    let slow: Vec<Logged> = [
        (at(0), sp(0, 1)),
        (at(20), sp(1, 1)),
        (at(40), sp(2, 1)),
        (at(340), Some(vec![REST; 4])),
    ]
    .into();
    has(&slow, &book, 0.0, "at rest only 340 ms later");
    has(&good[..1], &book, 100.0, "memory grew by 100 MB");
}

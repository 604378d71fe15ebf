//! The bridge hardened, each probe over real sockets against the twin rig:
//! a run never starts without its controller, a frozen controller loses its run and
//! control, observers can stop the rig, plans are checked once and capped, the ramp to rest
//! keeps the rate limit, runs start from rest, Host and token guard everything private,
//! and slow or silent connections cannot exhaust the bridge.

mod common;

use std::time::{Duration, Instant};

use common::*;
use futures_util::SinkExt;
use scr_bridge::rig::twin::TwinRig;
use serde_json::json;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_tungstenite::MaybeTlsStream;

fn twin(seed: u64) -> Box<TwinRig> {
    Box::new(TwinRig::new(seed).unwrap())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_leaves_right_after_execute_gets_no_run() {
    // Before: the plan streamed for ~1.05 s (51-53 steps) with nobody connected, in 14 of
    // 15 tries (close frame) and 6 of 15 (TCP reset), until the heartbeat timeout.
    let lab = lab_with(twin(3), 60_000).await;
    let addr = lab.bridge.addr;
    let mut obs = observer(addr).await;
    let plan = climb(300, 0.01, 0.4);
    for attempt in 0..16 {
        let mut c = controller(addr).await;
        upload(&mut c, "p", &plan).await;
        send(&mut c, json!({"v":1,"type":"execute","plan_id":"p"})).await;
        if attempt % 2 == 0 {
            let _ = c.close(None).await;
        } else if let MaybeTlsStream::Plain(tcp) = c.get_ref() {
            // A reset, not a close: linger 0 makes the kernel send RST.
            #[allow(deprecated)]
            tcp.set_linger(Some(Duration::ZERO)).unwrap();
        }
        let before = ticks(&lab);
        drop(c);
        // A reset may destroy the `execute` before the bridge reads it: then nothing runs.
        let done = if attempt % 2 == 1 {
            completed_within(&mut obs, 2).await
        } else {
            Some(expect(&mut obs, "completed", 10).await)
        };
        let Some(done) = done else {
            assert_eq!(
                ticks(&lab),
                before,
                "attempt {attempt}: no run, and nothing reached the rig"
            );
            continue;
        };
        assert_eq!(done["reason"], "controlling client lost", "attempt {attempt}: {done}");
        assert!(done["steps"].as_u64().unwrap() <= 1, "attempt {attempt}: {done}");
    }
    lab.bridge.shutdown().await;
}

/// The next `completed` within `secs`, or `None` if none came (other messages skipped).
async fn completed_within(ws: &mut Ws, secs: u64) -> Option<serde_json::Value> {
    use futures_util::StreamExt;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(secs);
    loop {
        let m = tokio::time::timeout_at(deadline, ws.next()).await.ok()??.ok()?;
        let v: serde_json::Value = serde_json::from_str(m.to_text().unwrap_or("null")).unwrap_or_default();
        if v["type"] == "completed" {
            return Some(v);
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frozen_controller_loses_its_run_at_the_timeout_and_its_control() {
    // Before: the plan ran on for 1.1 s after the last heartbeat (a 50 ms watchdog poll on a
    // 1 s timeout) and the frozen client kept control.
    let lab = lab_with(twin(4), 300).await;
    let addr = lab.bridge.addr;
    let mut obs = observer(addr).await;
    let mut c = controller(addr).await;
    upload(&mut c, "p", &climb(500, 0.005, 0.3)).await;
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"p"})).await;
    let mut last_beat = Instant::now();
    for seq in 0..25 {
        expect(&mut c, "telemetry", 5).await;
        send(&mut c, json!({"v":1,"type":"heartbeat","seq":seq})).await;
        last_beat = Instant::now();
    }
    // Frozen: the socket stays open, nothing is read or sent.
    let done = expect(&mut obs, "completed", 10).await;
    assert_eq!(done["reason"], "heartbeats missed", "{done}");
    let steps = done["steps"].as_u64().unwrap() as usize;
    let log = lab.log.lock().unwrap().clone();
    let last_plan_step = log[steps - 1].0;
    let late = last_plan_step.saturating_duration_since(last_beat);
    assert!(
        late <= Duration::from_millis(300 + 30),
        "a plan step {late:?} after the last heartbeat"
    );
    // Control was revoked: a new client takes it while the frozen one is still connected,
    // and the frozen one, thawed, is refused.
    let mut other = ws(addr, TOKEN).await;
    send(&mut other, json!({"v":1,"type":"hello","token":TOKEN,"role":"control"})).await;
    assert_eq!(expect(&mut other, "welcome", 5).await["role"], "control");
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"p"})).await;
    assert_eq!(expect(&mut c, "error", 5).await["code"], "not_controller");
    lab.bridge.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_observer_can_stop_the_rig_but_not_start_it() {
    let lab = lab_with(twin(5), 60_000).await;
    let addr = lab.bridge.addr;
    let mut obs = observer(addr).await;
    let mut c = controller(addr).await;
    upload(&mut c, "p", &climb(400, 0.005, 0.3)).await;
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"p"})).await;
    for _ in 0..10 {
        expect(&mut obs, "telemetry", 5).await;
    }
    // Before: `not_controller`, the plan streamed on.
    send(&mut obs, json!({"v":1,"type":"abort"})).await;
    let done = expect(&mut c, "completed", 5).await;
    assert_eq!(
        (done["aborted"].clone(), done["reason"].clone()),
        (json!(true), json!("abort requested by an observer"))
    );
    assert!(done["steps"].as_u64().unwrap() < 60, "{done}");
    let vents = lab.vents.load(std::sync::atomic::Ordering::SeqCst);
    send(&mut obs, json!({"v":1,"type":"vent"})).await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(
        lab.vents.load(std::sync::atomic::Ordering::SeqCst) > vents,
        "the observer vented"
    );
    send(&mut obs, json!({"v":1,"type":"execute","plan_id":"p"})).await;
    assert_eq!(expect(&mut obs, "error", 5).await["code"], "not_controller");
    lab.bridge.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_ramp_to_rest_keeps_the_rate_limit_and_the_next_run_starts_from_rest() {
    let lab = lab_with(twin(6), 60_000).await;
    let addr = lab.bridge.addr;
    let mut c = controller(addr).await;
    upload(&mut c, "up", &climb(300, 0.02, 0.7)).await;
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"up"})).await;
    loop {
        let t = expect(&mut c, "telemetry", 5).await;
        if t["commanded"][1].as_f64().unwrap() >= 0.6 {
            break;
        }
    }
    send(&mut c, json!({"v":1,"type":"abort"})).await;
    let first = expect(&mut c, "completed", 5).await;
    let rec = recording(addr, &first).await;
    let cmd = rec.commanded.as_ref().unwrap();
    // Before: a fixed 4-step ramp, 0.15 bar per step from 0.6 bar.
    let rows: Vec<&[f64]> = cmd.chunks(4).collect();
    for w in rows.windows(2) {
        for ch in 0..4 {
            assert!((w[1][ch] - w[0][ch]).abs() <= 0.1 + 1e-9, "{:?} -> {:?}", w[0], w[1]);
        }
    }
    assert!(
        rows.last().unwrap().iter().all(|p| (p - 0.001).abs() < 1e-6),
        "{:?}",
        rows.last()
    );
    // Executed at once: the twin settles (simulated) and the run starts at rest. Before,
    // it started from the aborted run's pressures and a bent robot.
    upload(&mut c, "low", &climb(20, 0.01, 0.1)).await;
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"low"})).await;
    let second = recording(addr, &expect(&mut c, "completed", 10).await).await;
    assert!(
        second.pressure[..4].iter().all(|p| p.abs() < 0.01),
        "{:?}",
        &second.pressure[..4]
    );
    let (t0, t1) = (rec.tip.as_ref().unwrap(), second.tip.as_ref().unwrap());
    assert!(
        (t0[0] - t1[0]).hypot(t0[1] - t1[1]) < 1e-3,
        "both runs start at the rest tip"
    );
    // Unless the run asks to start where the robot is.
    upload(&mut c, "hold", &climb(60, 0.01, 0.3)).await;
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"hold"})).await;
    expect(&mut c, "completed", 10).await;
    upload(&mut c, "next", &climb(10, 0.01, 0.3)).await;
    send(
        &mut c,
        json!({"v":1,"type":"execute","plan_id":"next","start":"current"}),
    )
    .await;
    let third = recording(addr, &expect(&mut c, "completed", 10).await).await;
    assert!(
        third.pressure[1] > 0.02,
        "started from the previous run's state: {}",
        third.pressure[1]
    );
    lab.bridge.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plans_are_checked_once_capped_in_violations_and_in_number() {
    let lab = lab().await;
    let addr = lab.bridge.addr;
    let mut c = controller(addr).await;
    let before = rss_mb();
    // A 30000-step plan with every value wrong, about 3.9 MB of JSON: before, 1.2 s of CPU
    // and 400 MB per message for a million violations.
    let bad: Vec<Vec<f64>> = vec![vec![-0.123_456_789_012_345_68; 4]; 30_000];
    for i in 0..12 {
        send(
            &mut c,
            json!({"v":1,"type":"upload_plan","plan_id":format!("bad{i}"),"dt":0.02,"pressures":bad}),
        )
        .await;
        let v = expect(&mut c, "validation", 20).await;
        assert_eq!(v["violations"].as_array().unwrap().len(), 100, "capped at 100");
    }
    // Twelve 30000-step valid plans: eight are kept, the oldest forgotten.
    let good = climb(30_000, 0.0001, 0.6);
    for i in 0..12 {
        upload(&mut c, &format!("good{i}"), &good).await;
    }
    send(&mut c, json!({"v":1,"type":"validate","plan_id":"good0"})).await;
    assert_eq!(expect(&mut c, "error", 5).await["code"], "unknown_plan");
    send(&mut c, json!({"v":1,"type":"validate","plan_id":"good11"})).await;
    assert_eq!(expect(&mut c, "validation", 5).await["ok"], true);
    let grown = rss_mb() - before;
    // Before: 8 x 4 MB uploads held 613 MB.
    assert!(grown < 250.0, "memory grew by {grown:.0} MB");
    // Over the step limit: refused whole, one violation.
    send(
        &mut c,
        json!({"v":1,"type":"upload_plan","plan_id":"long","dt":0.02,"pressures":vec![vec![0.001; 4]; 30_001]}),
    )
    .await;
    let v = expect(&mut c, "validation", 10).await;
    assert_eq!(v["violations"].as_array().unwrap().len(), 1);
    assert_eq!(v["violations"][0]["code"], "too_long");
    lab.bridge.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn duplicate_keys_and_unknown_fields_do_nothing() {
    let lab = lab_with(twin(7), 60_000).await;
    let addr = lab.bridge.addr;
    let mut c = controller(addr).await;
    // The streaming thread vents once as it starts: count from after that.
    let t0 = Instant::now();
    while lab.vents.load(std::sync::atomic::Ordering::SeqCst) == 0 && t0.elapsed() < Duration::from_secs(5) {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let vents = lab.vents.load(std::sync::atomic::Ordering::SeqCst);
    // Before: read as `vent` (a JSON value keeps the last duplicate).
    c.send(tokio_tungstenite::tungstenite::Message::text(
        r#"{"v":1,"type":"heartbeat","type":"vent"}"#,
    ))
    .await
    .unwrap();
    let e = expect(&mut c, "error", 5).await;
    assert_eq!(e["code"], "bad_message");
    assert!(e["message"].as_str().unwrap().contains("duplicate field"), "{e}");
    upload(&mut c, "p", &climb(200, 0.005, 0.3)).await;
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"p"})).await;
    expect(&mut c, "telemetry", 5).await;
    // Before: accepted, and the run aborted.
    send(&mut c, json!({"v":1,"type":"abort","force":true})).await;
    let e = expect(&mut c, "error", 5).await;
    assert!(e["message"].as_str().unwrap().contains("unknown field `force`"), "{e}");
    loop {
        let m = expect(&mut c, "telemetry", 5).await;
        send(&mut c, json!({"v":1,"type":"heartbeat","seq":1})).await;
        if m["step"] == 199 {
            break;
        }
    }
    let done = expect(&mut c, "completed", 5).await;
    assert_eq!(done["aborted"], false, "{done}");
    // Only the run's vent after it (settling before it vents inside the twin, uncounted).
    assert_eq!(
        lab.vents.load(std::sync::atomic::Ordering::SeqCst),
        vents + 1,
        "no vent from the duplicate"
    );
    lab.bridge.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn host_and_token_guard_everything_private() {
    let lab = lab().await;
    let addr = lab.bridge.addr;
    let get = |host: &str, path: &str| format!("GET {path} HTTP/1.1\r\nhost: {host}\r\n\r\n");
    let own = addr.to_string();
    let local = format!("localhost:{}", addr.port());
    assert_eq!(raw_request(addr, &get(&own, "/")).await.0, 200);
    assert_eq!(raw_request(addr, &get(&local, "/")).await.0, 200);
    // A DNS-rebinding page reaches the port under its own name: refused everywhere.
    for path in ["/", &format!("/recordings?token={TOKEN}"), "/index.html"] {
        assert_eq!(
            raw_request(addr, &get(&format!("evil.example:{}", addr.port()), path))
                .await
                .0,
            421,
            "{path}"
        );
    }
    assert_eq!(
        raw_request(addr, "GET / HTTP/1.0\r\n\r\n").await.0,
        421,
        "no Host at all"
    );
    let upgrade = format!(
        "GET /ws?token={TOKEN} HTTP/1.1\r\nhost: evil.example:{}\r\nupgrade: websocket\r\nconnection: Upgrade\r\nsec-websocket-version: 13\r\nsec-websocket-key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n",
        addr.port()
    );
    assert_eq!(raw_request(addr, &upgrade).await.0, 421, "before: a WebSocket");
    // Recordings: the token in the query or as a bearer header.
    assert_eq!(raw_request(addr, &get(&own, "/recordings")).await.0, 401);
    let bearer = format!("GET /recordings HTTP/1.1\r\nhost: {own}\r\nauthorization: Bearer {TOKEN}\r\n\r\n");
    let (code, body) = raw_request(addr, &bearer).await;
    assert_eq!(code, 200, "{}", String::from_utf8_lossy(&body));
    lab.bridge.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slow_readers_and_silent_connections_cannot_exhaust_the_bridge() {
    let lab = lab_config(twin(8), |cfg| {
        cfg.request_timeout = Duration::from_secs(2);
        cfg.max_connections = 100;
        cfg.max_transfers = 20;
    })
    .await;
    let addr = lab.bridge.addr;
    std::fs::write(lab.dir.path().join("static/big.wasm"), vec![7u8; 16 << 20]).unwrap();
    // The lab's client is connected before the flood.
    let mut c = controller(addr).await;
    upload(&mut c, "p", &climb(30, 0.01, 0.3)).await;
    let before = rss_mb();
    // 150 clients ask for a 16 MB file and never read on; before, each read the file whole
    // into memory (100 such clients: 3.5 GB, a normal GET took 7.7 s).
    let mut held = Vec::new();
    for _ in 0..150 {
        let mut s = TcpStream::connect(addr).await.unwrap();
        s.write_all(format!("GET /big.wasm HTTP/1.1\r\nhost: {addr}\r\n\r\n").as_bytes())
            .await
            .unwrap();
        held.push(s);
    }
    let (mut served, mut refused) = (0, 0);
    for s in &mut held {
        let mut head = [0u8; 12];
        if let Ok(Ok(_)) = tokio::time::timeout(Duration::from_secs(5), s.read_exact(&mut head)).await {
            match &head[9..12] {
                b"200" => served += 1,
                b"503" => refused += 1,
                other => panic!("status {}", String::from_utf8_lossy(other)),
            }
        }
    }
    assert!(served <= 20, "{served} transfers at once, the cap is 20");
    assert_eq!(served + refused, 150, "every client got an answer at once");
    let grown = rss_mb() - before;
    assert!(
        grown < 100.0,
        "memory grew by {grown:.0} MB with {served} stalled downloads"
    );
    // 40 connect and say nothing: closed with 408 after the head timeout.
    let mut silent = Vec::new();
    for _ in 0..40 {
        silent.push(TcpStream::connect(addr).await.unwrap());
    }
    // Meanwhile the lab's run completes and its recording downloads (behind the token, it
    // does not queue behind public file transfers).
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"p"})).await;
    let done = expect(&mut c, "completed", 10).await;
    assert_eq!(done["aborted"], false);
    // The initial frame, 30 steps, and the ramp from the plan's last 0.3 bar down to rest.
    let last = climb(30, 0.01, 0.3).pop().unwrap();
    let ramp = scr_bridge::safety::ramp_to_rest(&last, &[0.001; 4], 0.1).len();
    assert_eq!(recording(addr, &done).await.len(), 31 + ramp);
    let mut buf = Vec::new();
    let mut s = silent.pop().unwrap();
    let _ = tokio::time::timeout(Duration::from_secs(5), s.read_to_end(&mut buf)).await;
    assert!(
        String::from_utf8_lossy(&buf).starts_with("HTTP/1.1 408"),
        "{}",
        String::from_utf8_lossy(&buf)
    );
    drop(silent);
    drop(held);
    lab.bridge.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_over_the_cap_make_room_by_closing_the_slowest_head() {
    let lab = lab_config(twin(9), |cfg| {
        cfg.request_timeout = Duration::from_secs(5);
        cfg.max_connections = 30;
    })
    .await;
    let addr = lab.bridge.addr;
    let mut silent = Vec::new();
    for _ in 0..30 {
        silent.push(TcpStream::connect(addr).await.unwrap());
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    // Full of silent connections: a request that says what it wants still gets its answer,
    // and the longest-silent connection is closed for it.
    let (code, body) = raw_request(addr, &format!("GET / HTTP/1.1\r\nhost: {addr}\r\n\r\n")).await;
    assert_eq!(code, 200, "{}", String::from_utf8_lossy(&body));
    let mut buf = [0u8; 1];
    let first = tokio::time::timeout(Duration::from_secs(1), silent[0].read(&mut buf)).await;
    assert!(
        matches!(first, Ok(Ok(0)) | Ok(Err(_))),
        "the oldest silent connection is closed: {first:?}"
    );
    drop(silent);
    lab.bridge.shutdown().await;
}

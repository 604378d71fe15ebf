//! The bridge end to end over real sockets (and a real pseudo-terminal for the serial path):
//! the happy path, every rejection, cross-origin and token-less attempts (the rig receives
//! no setpoint), a client killed mid-plan, missed heartbeats, the emulator killed mid-plan,
//! and 100 observers while streaming.

mod common;

use std::sync::atomic::Ordering;
use std::time::Duration;

use common::*;
use futures_util::{SinkExt, StreamExt};
use scr_bridge::rig::twin::TwinRig;
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn happy_path_streams_records_and_serves() {
    let lab = lab().await;
    let addr = lab.bridge.addr;
    let (code, body) = http_get(addr, "/").await;
    assert_eq!((code, body.as_slice()), (200, b"<html>scr app</html>".as_slice()));
    assert_eq!(http_get(addr, "/../Cargo.toml").await.0, 404);
    let mut c = controller(addr).await;
    let plan = ramp(60, 0.4);
    send(
        &mut c,
        json!({"v":1,"type":"upload_plan","plan_id":"p1","dt":0.02,"pressures":plan}),
    )
    .await;
    let v = expect(&mut c, "validation", 5).await;
    assert_eq!(
        (v["ok"].clone(), v["violations"].as_array().unwrap().len()),
        (json!(true), 0)
    );
    send(&mut c, json!({"v":1,"type":"validate","plan_id":"p1"})).await;
    assert_eq!(expect(&mut c, "validation", 5).await["ok"], true);
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"p1"})).await;
    let mut telemetry = 0;
    let done = loop {
        let Some(t) = next_text(&mut c).await else {
            panic!("socket ended")
        };
        let v: Value = serde_json::from_str(t.as_str()).unwrap();
        match v["type"].as_str().unwrap() {
            "telemetry" => {
                assert_eq!(v["commanded"], json!(plan[v["step"].as_u64().unwrap() as usize]));
                assert_eq!(
                    v["frame"].as_array().unwrap().len(),
                    1024,
                    "the twin sends its camera frame"
                );
                telemetry += 1;
            }
            "completed" => break v,
            _ => {}
        }
        send(&mut c, json!({"v":1,"type":"heartbeat","seq":telemetry})).await;
    };
    assert_eq!(telemetry, 60);
    assert_eq!(
        (done["aborted"].clone(), done["steps"].clone()),
        (json!(false), json!(60))
    );
    assert!(
        done["timing"]["p99_ms"].as_f64().is_some(),
        "the completion reports schedule timing: {done}"
    );
    assert_eq!(lab.ticks.load(Ordering::SeqCst), 60);
    assert!(
        lab.vents.load(Ordering::SeqCst) >= 2,
        "vented at start and after the plan"
    );
    let id = done["recording_id"].as_str().unwrap().to_owned();
    // Recordings are behind the token (camera frames and pressures).
    assert_eq!(http_get(addr, "/recordings").await.0, 401);
    assert_eq!(http_get(addr, &format!("/recordings/{id}.npz")).await.0, 401);
    assert_eq!(http_get(addr, "/recordings?token=wrong").await.0, 401);
    let (code, list) = http_get(addr, &format!("/recordings?token={TOKEN}")).await;
    assert_eq!(code, 200);
    let list: Value = serde_json::from_slice(&list).unwrap();
    assert_eq!(list["recordings"], json!([id.clone()]));
    let (code, npz) = http_get(addr, &format!("/recordings/{id}.npz?token={TOKEN}")).await;
    assert_eq!(code, 200);
    let rec = scr_core::data::Recording::from_npz(&npz).unwrap();
    assert_eq!(rec.len(), 61, "the initial observation and one frame per setpoint");
    let cmd = rec.commanded.as_ref().unwrap();
    assert!(
        (cmd[4 * 29 + 1] - plan[29][1]).abs() < 1e-12 && (cmd[4 * 60 + 1] - plan[59][1]).abs() < 1e-12,
        "frame k holds setpoint k, the one sent after it; the last frame repeats the last"
    );
    assert!(
        rec.pressure[4 * 40 + 1] > 0.1,
        "the twin's measured pressure follows the plan"
    );
    assert_eq!(rec.trajectory_time.as_ref().unwrap()[0], 0.0);
    assert_eq!(
        http_get(addr, &format!("/recordings/nope.npz?token={TOKEN}")).await.0,
        404
    );
    lab.bridge.shutdown().await;
}

/// A plan uploaded with its scoring (as the page sends it) is recorded with it: the recording
/// scores its own frames as the page scores the telemetry (the same frames, the same rule), and
/// a scoring that does not fit the rig's frames is refused with the plan, named.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plan_with_its_scoring_is_recorded_with_it() {
    let lab = lab().await;
    let addr = lab.bridge.addr;
    let mut c = controller(addr).await;
    let plan = ramp(30, 0.3);
    let target: Vec<f32> = (0..1024).map(|i| (i % 7) as f32 / 7.0).collect();
    let scoring = scr_core::data::PlanScoring {
        model: "von".into(),
        model_digest: "1011563 bytes, crc32 ce5d79ff".into(),
        rule: scr_core::data::SCORING_RULE.into(),
        pairs: vec![(10, Some(0)), (20, Some(0)), (30, None)],
        targets: vec![target],
        rest: vec![0.05; 1024],
    };
    let mut bad = json!({"v":1,"type":"upload_plan","plan_id":"bad","dt":0.02,"pressures":plan,"scoring":scoring});
    bad["scoring"]["rest"] = json!(vec![0.0; 16]);
    send(&mut c, bad).await;
    let e = expect(&mut c, "error", 5).await;
    assert!(
        e["message"]
            .as_str()
            .unwrap()
            .contains("the rest image has 16 values, the rig's frames 1024"),
        "{e}"
    );
    send(
        &mut c,
        json!({"v":1,"type":"upload_plan","plan_id":"p1","dt":0.02,"pressures":plan,"scoring":scoring}),
    )
    .await;
    assert_eq!(expect(&mut c, "validation", 5).await["ok"], true);
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"p1"})).await;
    let mut frames: Vec<Vec<u8>> = Vec::new();
    let done = loop {
        let Some(t) = next_text(&mut c).await else {
            panic!("socket ended")
        };
        let v: Value = serde_json::from_str(t.as_str()).unwrap();
        match v["type"].as_str().unwrap() {
            "telemetry" => {
                frames.push(serde_json::from_value(v["frame"].clone()).unwrap());
                send(&mut c, json!({"v":1,"type":"heartbeat","seq":0})).await;
            }
            "completed" => break v,
            _ => {}
        }
    };
    // The page's number: state j is telemetry step j - 1.
    let page = scr_core::control::pairs_mse(&scoring.pairs, &scoring.targets, &scoring.rest, |j| {
        j.checked_sub(1).and_then(|k| frames.get(k)).map(Vec::as_slice)
    })
    .unwrap()
    .unwrap();
    let rec = recording(addr, &done).await;
    let kept = rec.scoring.clone().expect("the recording carries its scoring");
    assert_eq!((kept.plan_id.as_str(), &kept.scoring), ("p1", &scoring));
    assert_eq!(kept.planned, plan.iter().flatten().copied().collect::<Vec<f64>>());
    let l = rec.frames.frame_len();
    let scr_core::data::FrameData::U8(px) = &rec.frames.data else {
        panic!("uint8 frames")
    };
    let from_file = kept.scoring.score(|j| px.get(j * l..(j + 1) * l)).unwrap();
    assert_eq!(from_file, page, "the recording scores as the page does");
    lab.bridge.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cross_origin_and_tokenless_attempts_never_reach_the_rig() {
    let lab = lab().await;
    let addr = lab.bridge.addr;
    assert_eq!(
        raw_upgrade(addr, &format!("/ws?token={TOKEN}"), Some("http://evil.example")).await,
        403
    );
    assert_eq!(raw_upgrade(addr, "/ws", Some(&format!("http://{addr}"))).await, 401);
    assert_eq!(raw_upgrade(addr, "/ws?token=wrong", None).await, 401);
    assert_eq!(
        raw_upgrade(addr, &format!("/ws?token={TOKEN}"), Some(&format!("http://{addr}"))).await,
        101
    );
    // The right token in the URL but a wrong one in hello: refused and closed.
    let mut c = ws(addr, TOKEN).await;
    send(&mut c, json!({"v":1,"type":"hello","token":"nope","role":"control"})).await;
    assert_eq!(expect(&mut c, "error", 5).await["code"], "bad_token");
    assert!(matches!(
        c.next().await,
        None | Some(Ok(Message::Close(_))) | Some(Err(_))
    ));
    // Anything before hello is refused too.
    let mut c = ws(addr, TOKEN).await;
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"p"})).await;
    assert_eq!(expect(&mut c, "error", 5).await["code"], "bad_token");
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(lab.ticks.load(Ordering::SeqCst), 0, "no setpoint reached the rig");
    lab.bridge.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_bad_message_and_plan_is_refused_with_a_code() {
    let lab = lab().await;
    let addr = lab.bridge.addr;
    let mut c = controller(addr).await;
    let cases: Vec<(String, &str, &str)> = vec![
        ("not json".into(), "bad_message", "not JSON"),
        (
            json!({"v":1,"type":"fly"}).to_string(),
            "bad_message",
            "unknown message type `fly`",
        ),
        (json!({"v":2,"type":"abort"}).to_string(), "bad_version", "version 2"),
        (
            json!({"type":"abort"}).to_string(),
            "bad_version",
            "missing protocol version",
        ),
        (
            json!({"v":1,"type":"execute","plan_id":"ghost"}).to_string(),
            "unknown_plan",
            "ghost",
        ),
        (
            json!({"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":[[null,0,0,0]]}).to_string(),
            "bad_message",
            "null",
        ),
        (
            json!({"v":1,"type":"hello","token":TOKEN,"role":"control"}).to_string(),
            "bad_message",
            "already authenticated",
        ),
        (
            json!({"v":1,"type":"upload_plan","plan_id":"a b","dt":0.02,"pressures":[[0,0,0,0]]}).to_string(),
            "bad_message",
            "plan id",
        ),
    ];
    for (text, code, needle) in cases {
        c.send(Message::text(text)).await.unwrap();
        let e = expect(&mut c, "error", 10).await;
        assert_eq!(e["code"], code, "{e}");
        assert!(e["message"].as_str().unwrap().contains(needle), "{e}");
    }
    // Over the size limit: `too_large`, and that connection ends (the rest of the message is
    // drained so the client reads the error); 5 MB and 20 MB alike (20 MB used to be closed
    // as `bad_message`).
    for size in [5usize << 20, 20 << 20] {
        let big = ws(addr, TOKEN).await;
        let (mut tx, mut rx) = big.split();
        tx.send(Message::text(
            json!({"v":1,"type":"hello","token":TOKEN,"role":"observe"}).to_string(),
        ))
        .await
        .unwrap();
        let pad = format!("{{\"v\":1,\"type\":\"abort\",\"pad\":\"{}\"}}", "x".repeat(size));
        let writer = tokio::spawn(async move { tx.send(Message::text(pad)).await });
        let e = loop {
            let Some(Ok(Message::Text(t))) = rx.next().await else {
                panic!("no error for {size} bytes")
            };
            let v: Value = serde_json::from_str(t.as_str()).unwrap();
            if v["type"] == "error" {
                break v;
            }
        };
        assert_eq!(e["code"], "too_large", "{size}: {e}");
        assert!(e["message"].as_str().unwrap().contains("exceeds the limit"), "{e}");
        let _ = writer.await;
    }
    // Plans that violate limits: every violation with step and channel; execute refuses.
    let mut bad = ramp(10, 0.3);
    bad[3][2] = -0.1;
    bad[5][1] = 1.5;
    bad[7] = vec![0.1, 0.1];
    send(
        &mut c,
        json!({"v":1,"type":"upload_plan","plan_id":"bad","dt":0.02,"pressures":bad}),
    )
    .await;
    let v = expect(&mut c, "validation", 5).await;
    assert_eq!(v["ok"], false);
    let codes: Vec<(Value, Value, Value)> = v["violations"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| (x["step"].clone(), x["channel"].clone(), x["code"].clone()))
        .collect();
    assert!(codes.contains(&(json!(3), json!(2), json!("negative"))), "{codes:?}");
    assert!(codes.contains(&(json!(5), json!(1), json!("above_max"))), "{codes:?}");
    assert!(
        codes.contains(&(json!(7), Value::Null, json!("wrong_channels"))),
        "{codes:?}"
    );
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"bad"})).await;
    assert_eq!(expect(&mut c, "error", 5).await["code"], "plan_rejected");
    let jump = vec![vec![0.001; 4], vec![0.5, 0.001, 0.001, 0.001]];
    send(
        &mut c,
        json!({"v":1,"type":"upload_plan","plan_id":"jump","dt":0.02,"pressures":jump}),
    )
    .await;
    assert_eq!(
        expect(&mut c, "validation", 5).await["violations"][0]["code"],
        "step_too_large"
    );
    send(
        &mut c,
        json!({"v":1,"type":"upload_plan","plan_id":"slow","dt":0.01,"pressures":[[0.001,0.001,0.001,0.001]]}),
    )
    .await;
    assert_eq!(
        expect(&mut c, "validation", 5).await["violations"][0]["code"],
        "wrong_dt"
    );
    send(
        &mut c,
        json!({"v":1,"type":"upload_plan","plan_id":"empty","dt":0.02,"pressures":[]}),
    )
    .await;
    assert_eq!(expect(&mut c, "validation", 5).await["violations"][0]["code"], "empty");
    // A rejected re-upload (another dt) leaves nothing under that id: execute does not
    // stream the earlier, valid plan.
    send(
        &mut c,
        json!({"v":1,"type":"upload_plan","plan_id":"again","dt":0.02,"pressures":ramp(10, 0.2)}),
    )
    .await;
    assert_eq!(expect(&mut c, "validation", 5).await["ok"], true);
    send(
        &mut c,
        json!({"v":1,"type":"upload_plan","plan_id":"again","dt":0.01,"pressures":ramp(10, 0.2)}),
    )
    .await;
    assert_eq!(expect(&mut c, "validation", 5).await["ok"], false);
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"again"})).await;
    assert_eq!(expect(&mut c, "error", 5).await["code"], "plan_rejected");
    // A second controller observes; observers cannot drive.
    let mut o = ws(addr, TOKEN).await;
    send(&mut o, json!({"v":1,"type":"hello","token":TOKEN,"role":"control"})).await;
    assert_eq!(expect(&mut o, "error", 5).await["code"], "not_controller");
    assert_eq!(expect(&mut o, "welcome", 5).await["role"], "observe");
    send(
        &mut o,
        json!({"v":1,"type":"upload_plan","plan_id":"o1","dt":0.02,"pressures":ramp(10, 0.2)}),
    )
    .await;
    assert_eq!(expect(&mut o, "error", 5).await["code"], "not_controller");
    send(&mut o, json!({"v":1,"type":"execute","plan_id":"again"})).await;
    assert_eq!(expect(&mut o, "error", 5).await["code"], "not_controller");
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(
        lab.ticks.load(Ordering::SeqCst),
        0,
        "nothing of a rejected plan reached the rig"
    );
    lab.bridge.shutdown().await;
}

async fn wait_completed(ws: &mut Ws) -> Value {
    expect(ws, "completed", 15).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_client_or_missed_heartbeats_ramp_to_rest_and_vent() {
    let lab = lab_with(Box::new(TwinRig::new(1).unwrap()), 300).await;
    let addr = lab.bridge.addr;
    let mut observer = ws(addr, TOKEN).await;
    send(
        &mut observer,
        json!({"v":1,"type":"hello","token":TOKEN,"role":"observe"}),
    )
    .await;
    expect(&mut observer, "welcome", 5).await;
    // Client killed mid-plan.
    let mut c = controller(addr).await;
    send(
        &mut c,
        json!({"v":1,"type":"upload_plan","plan_id":"long","dt":0.02,"pressures":ramp(400, 0.5)}),
    )
    .await;
    expect(&mut c, "validation", 5).await;
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"long"})).await;
    // Alive until killed: a heartbeat with every telemetry, so that on a loaded machine (ten
    // telemetry messages later than the 300 ms heartbeat window) the plan is not aborted for
    // missed heartbeats before the kill this part is about.
    for seq in 0..10 {
        expect(&mut c, "telemetry", 5).await;
        send(&mut c, json!({"v":1,"type":"heartbeat","seq":seq})).await;
    }
    let vents_before = lab.vents.load(Ordering::SeqCst);
    drop(c);
    let done = wait_completed(&mut observer).await;
    assert_eq!(done["aborted"], true);
    assert_eq!(done["reason"], "controlling client lost");
    assert!(done["steps"].as_u64().unwrap() < 100, "{done}");
    assert!(lab.vents.load(Ordering::SeqCst) > vents_before);
    let id = done["recording_id"].as_str().unwrap();
    let rec =
        scr_core::data::Recording::from_npz(&http_get(addr, &format!("/recordings/{id}.npz?token={TOKEN}")).await.1)
            .unwrap();
    let n = rec.len();
    let last = &rec.commanded.as_ref().unwrap()[(n - 1) * 4..];
    assert!(
        last.iter().all(|p| (p - 0.001).abs() < 1e-9),
        "the recording ends with the ramp at rest: {last:?}"
    );
    // Missed heartbeats: the controller stays connected but silent. (Plans live as long as
    // the session that uploaded them: a new session uploads again.)
    let mut c = controller(addr).await;
    send(
        &mut c,
        json!({"v":1,"type":"upload_plan","plan_id":"long","dt":0.02,"pressures":ramp(400, 0.5)}),
    )
    .await;
    expect(&mut c, "validation", 5).await;
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"long"})).await;
    let done = wait_completed(&mut c).await;
    assert_eq!(
        (done["aborted"].clone(), done["reason"].clone()),
        (json!(true), json!("heartbeats missed"))
    );
    assert!(done["steps"].as_u64().unwrap() < 60, "aborted about 300 ms in: {done}");
    lab.bridge.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_hundred_observers_all_receive_the_stream() {
    let lab = lab().await;
    let addr = lab.bridge.addr;
    let mut observers = Vec::new();
    for _ in 0..100 {
        let mut o = ws(addr, TOKEN).await;
        send(&mut o, json!({"v":1,"type":"hello","token":TOKEN,"role":"observe"})).await;
        expect(&mut o, "welcome", 10).await;
        observers.push(o);
    }
    let mut c = controller(addr).await;
    send(
        &mut c,
        json!({"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":ramp(50, 0.3)}),
    )
    .await;
    expect(&mut c, "validation", 5).await;
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"p"})).await;
    let tasks: Vec<_> = observers
        .into_iter()
        .map(|mut o| {
            tokio::spawn(async move {
                let mut telemetry = 0;
                loop {
                    let msg = tokio::time::timeout(Duration::from_secs(20), o.next())
                        .await
                        .expect("observer starved");
                    let Some(Ok(Message::Text(t))) = msg else {
                        panic!("observer socket ended")
                    };
                    let v: Value = serde_json::from_str(t.as_str()).unwrap();
                    match v["type"].as_str().unwrap() {
                        "telemetry" => telemetry += 1,
                        "completed" => break telemetry,
                        _ => {}
                    }
                }
            })
        })
        .collect();
    let done = wait_completed(&mut c).await;
    assert_eq!(done["aborted"], false);
    for t in tasks {
        assert_eq!(t.await.unwrap(), 50, "every observer saw every telemetry sample");
    }
    lab.bridge.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_rigs_controller_model_comes_with_welcome() {
    let mut model = scr_core::actuator::ActuatorModel::ideal(4, 0.02);
    model.source = "the lab's controller".into();
    let speeds: std::collections::BTreeMap<String, f64> =
        [("von".to_string(), 0.942), ("mlp".to_string(), 1.009)].into();
    let with = lab_config(Box::new(TwinRig::new(0).unwrap()), |cfg| {
        cfg.actuator = Some(model.clone());
        cfg.model_speeds = speeds.clone();
        cfg.model_speed_digests = [("von".to_string(), "12 bytes, crc32 0badf00d".to_string())].into();
    })
    .await;
    let mut c = ws(with.bridge.addr, TOKEN).await;
    send(&mut c, json!({"v":1,"type":"hello","token":TOKEN,"role":"observe"})).await;
    let w = expect(&mut c, "welcome", 5).await;
    assert_eq!(w["actuator"]["source"], "the lab's controller");
    let back: scr_core::actuator::ActuatorModel = serde_json::from_value(w["actuator"].clone()).unwrap();
    assert_eq!(back, model);
    assert_eq!(w["model_speeds"], json!({"mlp": 1.009, "von": 0.942}));
    assert_eq!(w["model_speed_digests"], json!({"von": "12 bytes, crc32 0badf00d"}));
    with.bridge.shutdown().await;
    // Without them, `welcome` has no `actuator` and no `model_speeds` at all.
    let lab = lab().await;
    let mut c = ws(lab.bridge.addr, TOKEN).await;
    send(&mut c, json!({"v":1,"type":"hello","token":TOKEN,"role":"observe"})).await;
    let w = expect(&mut c, "welcome", 5).await;
    assert!(
        w.get("actuator").is_none() && w.get("model_speeds").is_none() && w.get("model_speed_digests").is_none(),
        "{w}"
    );
    lab.bridge.shutdown().await;
}

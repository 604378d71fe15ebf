//! The serial path over real pseudo-terminals: the driver against a scripted "firmware"
//! (garbage, truncated, bad-checksum and overlong lines are skipped; silence is a lost rig),
//! and the whole bridge against the `scr-rig-emulator` binary, killed mid-plan.

mod common;

use std::io::{Read, Write};
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use scr_bridge::rig::serial::SerialRig;
use scr_bridge::rig::{Rig, RigError};
use scr_bridge::serial::frame::{Frame, decode, encode};
use scr_bridge::server::{Bridge, BridgeConfig};
use serde_json::{Value, json};
use serialport::SerialPort;
use tokio_tungstenite::tungstenite::Message;

fn open(path: &str) -> Box<dyn scr_bridge::rig::serial::Port> {
    Box::new(
        serialport::new(path, 115_200)
            .timeout(Duration::from_millis(5))
            .open_native()
            .unwrap(),
    )
}

/// Reads one line from the firmware side.
fn read_line(port: &mut serialport::TTYPort) -> Vec<u8> {
    let mut line = Vec::new();
    let mut b = [0u8; 1];
    let deadline = std::time::Instant::now() + Duration::from_secs(2);
    while std::time::Instant::now() < deadline {
        match port.read(&mut b) {
            Ok(1) if b[0] == b'\n' => return line,
            Ok(1) => line.push(b[0]),
            _ => {}
        }
    }
    panic!("no line from the host");
}

#[test]
fn the_driver_skips_bad_frames_and_reports_silence() {
    let (mut fw, slave) = serialport::TTYPort::pair().unwrap();
    fw.set_timeout(Duration::from_millis(5)).unwrap();
    let path = slave.name().unwrap();
    let host = std::thread::spawn(move || {
        let mut rig = SerialRig::connect(open(&path), "serial").unwrap();
        let info = rig.info();
        let first = rig.tick(&[0.1, 0.2, 0.0, 0.3]);
        let refused = rig.tick(&[0.1, 5.0, 0.0, 0.3]);
        let silent = rig.tick(&[0.1, 0.2, 0.0, 0.3]);
        (info, first, refused, silent)
    });
    // Handshake.
    assert_eq!(decode(&read_line(&mut fw)).unwrap(), Frame::Hello { protocol: 1 });
    fw.write_all(b"garbage before the handshake\n").unwrap();
    fw.write_all(
        encode(&Frame::Firmware {
            version: "fw-test-3".into(),
            channels: 4,
            max_mbar: 1500,
        })
        .as_bytes(),
    )
    .unwrap();
    // First setpoint: garbage, a truncated frame, a bad checksum, an overlong line, a stale
    // measurement, then the right one.
    let sp = decode(&read_line(&mut fw)).unwrap();
    let Frame::Setpoint { seq, mbar } = sp else {
        panic!("expected a setpoint, got {sp:?}")
    };
    assert_eq!(mbar, vec![100, 200, 0, 300], "bar become integer millibar");
    fw.write_all(b"\x00\xff noise\n$MEAS,1,5,1\n$MEAS,1,5,1,2,3,4*0000\n")
        .unwrap();
    fw.write_all(&[b'$'; 300]).unwrap();
    fw.write_all(b"\n").unwrap();
    fw.write_all(
        encode(&Frame::Measurement {
            seq: seq.wrapping_sub(1),
            t_ms: 1,
            mbar: vec![9, 9, 9, 9],
        })
        .as_bytes(),
    )
    .unwrap();
    fw.write_all(
        encode(&Frame::Measurement {
            seq,
            t_ms: 20,
            mbar: vec![95, 190, -2, 280],
        })
        .as_bytes(),
    )
    .unwrap();
    // The silent tick: read its setpoint and answer nothing.
    let _ = read_line(&mut fw);
    let (info, first, refused, silent) = host.join().unwrap();
    assert_eq!(
        (info.firmware.as_str(), info.channels, info.max_pressure),
        ("fw-test-3", 4, 1.5)
    );
    assert_eq!(first.unwrap().measured, vec![0.095, 0.19, -0.002, 0.28]);
    assert!(
        matches!(refused, Err(RigError::Refused(ref m)) if m.contains("channel 1: 5 bar")),
        "{refused:?}"
    );
    assert!(
        matches!(silent, Err(RigError::Lost(ref m)) if m.contains("no measurement")),
        "{silent:?}"
    );
}

#[test]
fn a_device_that_never_answers_fails_the_handshake_clearly() {
    let (_fw, slave) = serialport::TTYPort::pair().unwrap();
    let err = SerialRig::connect(open(&slave.name().unwrap()), "serial")
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("no `$FW` handshake reply within 1000 ms"), "{err}");
}

async fn expect(
    ws: &mut (impl StreamExt<Item = Result<Message, tokio_tungstenite::tungstenite::Error>> + Unpin),
    ty: &str,
) -> Value {
    loop {
        let msg = tokio::time::timeout(Duration::from_secs(15), ws.next())
            .await
            .expect("timed out");
        let t = match msg {
            Some(Ok(Message::Text(t))) => t,
            Some(Ok(Message::Ping(_) | Message::Pong(_))) => continue,
            _ => panic!("socket ended"),
        };
        let v: Value = serde_json::from_str(t.as_str()).unwrap();
        if v["type"] == ty {
            return v;
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_bridge_streams_to_the_emulator_and_survives_its_death() {
    let (mut emu, path) = common::start_emulator(&[]);
    let rig = SerialRig::connect(open(&path), "emulator").unwrap();
    assert_eq!(rig.info().firmware, "emu-twin-1");
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = BridgeConfig::new("127.0.0.1:0".parse().unwrap(), "tok".into(), 4, 2.0);
    cfg.static_dir = dir.path().into();
    cfg.recordings_dir = dir.path().join("rec");
    let bridge = Bridge::start(cfg, Box::new(rig)).await.unwrap();
    let (mut c, _) = tokio_tungstenite::connect_async(format!("ws://{}/ws?token=tok", bridge.addr))
        .await
        .unwrap();
    c.send(Message::text(
        json!({"v":1,"type":"hello","token":"tok","role":"control"}).to_string(),
    ))
    .await
    .unwrap();
    assert_eq!(expect(&mut c, "welcome").await["rig"]["kind"], "emulator");
    let plan: Vec<Vec<f64>> = (0..300)
        .map(|k| vec![0.001, (0.001 + k as f64 * 0.004).min(0.6), 0.001, 0.001])
        .collect();
    let up = json!({"v":1,"type":"upload_plan","plan_id":"e1","dt":0.02,"pressures":plan[..40]});
    c.send(Message::text(up.to_string())).await.unwrap();
    assert_eq!(expect(&mut c, "validation").await["ok"], true);
    c.send(Message::text(
        json!({"v":1,"type":"execute","plan_id":"e1"}).to_string(),
    ))
    .await
    .unwrap();
    let done = expect(&mut c, "completed").await;
    assert_eq!(
        (done["aborted"].clone(), done["steps"].clone()),
        (json!(false), json!(40))
    );
    let rec_dir = dir.path().join("rec");
    let rec = scr_core::data::Recording::from_npz(
        &std::fs::read(rec_dir.join(format!("{}.npz", done["recording_id"].as_str().unwrap()))).unwrap(),
    )
    .unwrap();
    assert!(
        rec.pressure[4 * 40 + 1] > 0.05,
        "the emulator's twin follows the setpoints: {}",
        rec.pressure[4 * 40 + 1]
    );
    // Kill the emulator mid-plan: the bridge reports the rig lost and keeps the recording.
    let up = json!({"v":1,"type":"upload_plan","plan_id":"e2","dt":0.02,"pressures":plan});
    c.send(Message::text(up.to_string())).await.unwrap();
    expect(&mut c, "validation").await;
    // From where e1 left the robot: a run from rest would first wait out the serial rig's
    // settling time (6 s after the last pressurised setpoint).
    c.send(Message::text(
        json!({"v":1,"type":"execute","plan_id":"e2","start":"current"}).to_string(),
    ))
    .await
    .unwrap();
    for _ in 0..10 {
        expect(&mut c, "telemetry").await;
    }
    emu.kill().unwrap();
    let _ = emu.wait();
    let done = expect(&mut c, "completed").await;
    assert_eq!(done["aborted"], true);
    assert!(done["reason"].as_str().unwrap().contains("rig lost"), "{done}");
    let rec = std::fs::read(rec_dir.join(format!("{}.npz", done["recording_id"].as_str().unwrap()))).unwrap();
    let rec = scr_core::data::Recording::from_npz(&rec).unwrap();
    assert!(rec.len() >= 11 && rec.len() < 300, "{}", rec.len());
    // The rig is marked disconnected; further plans are refused.
    c.send(Message::text(
        json!({"v":1,"type":"execute","plan_id":"e1"}).to_string(),
    ))
    .await
    .unwrap();
    let e = expect(&mut c, "error").await;
    assert_eq!(e["code"], "rig_failure", "{e}");
    bridge.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_emulator_lost_while_idle_is_noticed_before_the_next_run() {
    let (mut emu, path) = common::start_emulator(&[]);
    let rig = SerialRig::connect(open(&path), "emulator").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let token = "tok-0123456789abcdef";
    let mut cfg = BridgeConfig::new("127.0.0.1:0".parse().unwrap(), token.into(), 4, 2.0);
    cfg.static_dir = dir.path().into();
    cfg.recordings_dir = dir.path().join("rec");
    let bridge = Bridge::start(cfg, Box::new(rig)).await.unwrap();
    let (mut c, _) = tokio_tungstenite::connect_async(format!("ws://{}/ws?token={token}", bridge.addr))
        .await
        .unwrap();
    c.send(Message::text(
        json!({"v":1,"type":"hello","token":token,"role":"control"}).to_string(),
    ))
    .await
    .unwrap();
    assert_eq!(expect(&mut c, "welcome").await["rig"]["state"], "idle");
    let up = json!({"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":vec![vec![0.001; 4]; 20]});
    c.send(Message::text(up.to_string())).await.unwrap();
    assert_eq!(expect(&mut c, "validation").await["ok"], true);
    // Unplugged while nothing runs: every client hears it within the idle check.
    emu.kill().unwrap();
    let _ = emu.wait();
    let lost = std::time::Instant::now();
    loop {
        let s = expect(&mut c, "rig_status").await;
        if s["rig"]["state"] == "disconnected" {
            break;
        }
    }
    assert!(
        lost.elapsed() < Duration::from_secs(3),
        "noticed after {:?}",
        lost.elapsed()
    );
    // The next run is refused by name, not accepted and lost at step 0.
    c.send(Message::text(json!({"v":1,"type":"execute","plan_id":"p"}).to_string()))
        .await
        .unwrap();
    let e = expect(&mut c, "error").await;
    assert_eq!(e["code"], "rig_failure", "{e}");
    bridge.shutdown().await;
}

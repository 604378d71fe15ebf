//! The `scr-bridge` binary: prints its URL with a token, serves, vents on Ctrl-C (SIGINT)
//! and exits cleanly, with the twin and with the emulator rig; bad flags fail clearly.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

fn bridge(args: &[&str]) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_scr-bridge"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn run_and_interrupt(rig: &str) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("index.html"), "app").unwrap();
    let d = dir.path().to_str().unwrap();
    let rec = dir.path().join("rec");
    let mut child = bridge(&[
        "--listen",
        "127.0.0.1:0",
        "--rig",
        rig,
        "--static-dir",
        d,
        "--recordings-dir",
        rec.to_str().unwrap(),
    ]);
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut lines = Vec::new();
    let url = loop {
        let mut l = String::new();
        assert!(out.read_line(&mut l).unwrap() > 0, "bridge ended early: {lines:?}");
        lines.push(l.clone());
        if let Some(u) = l.trim().strip_prefix("open ") {
            break u.to_owned();
        }
    };
    assert!(lines[0].contains(&format!("rig {rig}")), "{lines:?}");
    let token = url.split("token=").nth(1).unwrap();
    assert_eq!(token.len(), 32, "a 128-bit hex token: {url}");
    // The app is served at the printed URL's host.
    let host = url.trim_start_matches("http://").split('/').next().unwrap();
    let mut s = std::net::TcpStream::connect(host).unwrap();
    use std::io::{Read, Write};
    s.write_all(format!("GET / HTTP/1.1\r\nhost: {host}\r\n\r\n").as_bytes())
        .unwrap();
    let mut resp = String::new();
    s.read_to_string(&mut resp).unwrap();
    assert!(resp.starts_with("HTTP/1.1 200") && resp.ends_with("app"), "{resp}");
    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let mut rest = String::new();
    out.read_to_string(&mut rest).unwrap();
    let code = child.wait().unwrap();
    assert!(code.success(), "exit {code:?}");
    assert!(
        rest.contains("SIGINT: shutting down") && rest.contains("vented; bye"),
        "{rest}"
    );
}

#[test]
fn the_daemon_serves_and_vents_on_ctrl_c() {
    run_and_interrupt("twin");
    run_and_interrupt("emulator");
}

#[test]
fn bad_flags_fail_clearly() {
    let out = Command::new(env!("CARGO_BIN_EXE_scr-bridge"))
        .args(["--rig", "serial"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--rig serial needs --serial-port"));
    let out = Command::new(env!("CARGO_BIN_EXE_scr-bridge"))
        .args(["--rig", "serial", "--serial-port", "/dev/does-not-exist"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot open serial port /dev/does-not-exist"));
    let out = Command::new(env!("CARGO_BIN_EXE_scr-bridge"))
        .args(["--listen", "nonsense"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("--listen"));
    // An actuator model that cannot be read, or is not one, is named.
    let out = Command::new(env!("CARGO_BIN_EXE_scr-bridge"))
        .args([
            "--rig",
            "twin",
            "--listen",
            "127.0.0.1:0",
            "--actuator",
            "/does/not/exist.json",
        ])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot read the actuator model /does/not/exist.json"));
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, r#"{"version":1,"dt":0.02,"channels":[]}"#).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_scr-bridge"))
        .args([
            "--rig",
            "twin",
            "--listen",
            "127.0.0.1:0",
            "--actuator",
            bad.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("the rig has 4 pressure channels"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // So is a speeds file that cannot be read, or holds a speed no planner can use.
    let out = Command::new(env!("CARGO_BIN_EXE_scr-bridge"))
        .args([
            "--rig",
            "twin",
            "--listen",
            "127.0.0.1:0",
            "--model-speeds",
            "/does/not/speeds.json",
        ])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot read the model speeds /does/not/speeds.json"));
    let speeds = dir.path().join("speeds.json");
    std::fs::write(
        &speeds,
        r#"{"version":1,"recording":"r.npz","models":{"von":{"speed":-1.0,"table":[],"windows":1,"horizon":50}}}"#,
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_scr-bridge"))
        .args([
            "--rig",
            "twin",
            "--listen",
            "127.0.0.1:0",
            "--model-speeds",
            speeds.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--model-speeds") && err.contains("models.von.speed"),
        "{err}"
    );
    // Camera flags: an unknown source, a crop without a camera, a crop that does not fit
    // the replayed frames, a rotation that is not a quarter turn: each named.
    let frames = scr_core::data::Frames::gray_u8(2, 48, 64, vec![9u8; 2 * 48 * 64]);
    let rec = scr_core::data::Recording::new(frames, 4, vec![0.0; 8]).unwrap();
    let replay = dir.path().join("replay.npz");
    std::fs::write(&replay, rec.to_npz().unwrap()).unwrap();
    let replay_arg = format!("replay:{}", replay.display());
    for (args, want) in [
        (vec!["--camera", "usb0"], "v4l2:/dev/videoN or replay:FILE.npz"),
        (vec!["--camera-crop", "0,0,10,10"], "--camera-crop needs --camera"),
        (
            vec!["--camera", &replay_arg, "--camera-crop", "0,0,64,64"],
            "does not fit the 64x48 camera image",
        ),
        (
            vec!["--camera", &replay_arg, "--camera-rotate", "45"],
            "0, 90, 180 or 270",
        ),
        (vec!["--camera", &replay_arg, "--camera-crop", "1,2,3"], "four numbers"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_scr-bridge"))
            .args(["--rig", "twin", "--listen", "127.0.0.1:0"])
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(want), "{args:?}: {err}");
    }
    // A rate limit of NaN, infinity, zero or below is refused (NaN used to turn it off).
    for bad in ["NaN", "inf", "0", "-0.1"] {
        let out = Command::new(env!("CARGO_BIN_EXE_scr-bridge"))
            .args([
                "--rig",
                "twin",
                "--listen",
                "127.0.0.1:0",
                &format!("--max-step-change={bad}"),
            ])
            .output()
            .unwrap();
        assert!(!out.status.success(), "--max-step-change {bad} accepted");
        assert!(
            String::from_utf8_lossy(&out.stderr).contains("--max-step-change must be a finite change"),
            "{bad}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

/// SIGTERM (systemd stop, `kill`) mid-plan, with the process at a low open-file limit and
/// flooded by 300 idle connections: the flood is refused quietly (no accept busy loop:
/// before, 1.6 M log lines in 6 s, and the run's recording was lost), and SIGTERM ramps to
/// rest, vents and saves the recording before the exit (before: an exit at once).
#[test]
fn sigterm_mid_plan_vents_and_records_even_under_a_connection_flood() {
    use futures_util::{SinkExt, StreamExt};
    use tokio_tungstenite::tungstenite::Message;
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("index.html"), "app").unwrap();
    let rec = dir.path().join("rec");
    let mut child = Command::new("bash")
        .arg("-c")
        .arg("ulimit -n 96 && exec \"$0\" \"$@\"")
        .arg(env!("CARGO_BIN_EXE_scr-bridge"))
        .args([
            "--listen",
            "127.0.0.1:0",
            "--token",
            "tok-0123456789abcdef",
            "--heartbeat-timeout-ms",
            "10000",
        ])
        .args([
            "--static-dir",
            dir.path().to_str().unwrap(),
            "--recordings-dir",
            rec.to_str().unwrap(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (host, mut out) = served_at(&mut child);
    let rt = tokio::runtime::Runtime::new().unwrap();
    let flood = rt.block_on(async {
        let (mut c, _) = tokio_tungstenite::connect_async(format!("ws://{host}/ws?token=tok-0123456789abcdef"))
            .await
            .unwrap();
        let msg = |v: serde_json::Value| Message::text(v.to_string());
        c.send(msg(
            serde_json::json!({"v":1,"type":"hello","token":"tok-0123456789abcdef","role":"control"}),
        ))
        .await
        .unwrap();
        let plan: Vec<Vec<f64>> = (0..250)
            .map(|k| vec![0.001, (0.001 + 0.005 * k as f64).min(0.5), 0.001, 0.001])
            .collect();
        c.send(msg(
            serde_json::json!({"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":plan}),
        ))
        .await
        .unwrap();
        c.send(msg(serde_json::json!({"v":1,"type":"execute","plan_id":"p"})))
            .await
            .unwrap();
        let mut flood = Vec::new();
        for _ in 0..300 {
            if let Ok(s) = tokio::net::TcpStream::connect(&host).await {
                flood.push(s);
            }
        }
        // Into the run, then the signal.
        let mut telemetry = 0;
        while telemetry < 60 {
            if let Some(Ok(Message::Text(t))) = c.next().await
                && t.contains("\"telemetry\"")
            {
                telemetry += 1;
            }
        }
        (c, flood)
    });
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut out, &mut rest).unwrap();
    let code = child.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    drop(flood);
    assert!(code.success(), "exit {code:?}: {err}");
    assert!(
        rest.contains("SIGTERM: shutting down") && rest.contains("vented; bye"),
        "{rest}"
    );
    assert!(err.lines().count() < 60, "{} log lines:\n{err}", err.lines().count());
    let files: Vec<_> = std::fs::read_dir(&rec).unwrap().filter_map(|e| e.ok()).collect();
    assert_eq!(files.len(), 1, "the stopped run's recording was saved");
    let r = scr_core::data::Recording::from_npz(&std::fs::read(files[0].path()).unwrap()).unwrap();
    assert!(r.len() > 60 && r.len() < 251, "stopped early: {} frames", r.len());
    let cmd = r.commanded.unwrap();
    let last = &cmd[cmd.len() - 4..];
    assert!(
        last.iter().all(|p| (p - 0.001).abs() < 1e-6),
        "ramped to rest: {last:?}"
    );
}

/// A truncated, foreign or unusable model given to `--rig model:` stops the start, named.
#[test]
fn a_model_rig_of_a_bad_file_does_not_start() {
    let dir = tempfile::tempdir().unwrap();
    let real = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../static/models/real/ral_koopman_abcd.scrmodel"
    ))
    .unwrap();
    let truncated = dir.path().join("truncated.scrmodel");
    std::fs::write(&truncated, &real[..real.len() / 3]).unwrap();
    let foreign = dir.path().join("foreign.scrmodel");
    std::fs::write(&foreign, b"\x89PNG not a model at all").unwrap();
    // The twin's Koopman as shipped: 4 chambers, but no rest frame of its own to hold.
    let no_rest = concat!(env!("CARGO_MANIFEST_DIR"), "/../static/models/koopman.scrmodel");
    for (file, needle) in [
        (truncated.to_str().unwrap(), "truncated"),
        (foreign.to_str().unwrap(), "not an scr model file"),
        ("/does/not/exist.scrmodel", "cannot read the model"),
        (no_rest, "no rest frame"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_scr-bridge"))
            .args(["--rig", &format!("model:{file}"), "--listen", "127.0.0.1:0"])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains("--rig model:") && err.contains(needle),
            "{file}: {err}"
        );
    }
}

/// The `host:port` a bridge process prints once it serves, and the rest of its output.
fn served_at(child: &mut std::process::Child) -> (String, BufReader<std::process::ChildStdout>) {
    let mut out = BufReader::new(child.stdout.take().unwrap());
    loop {
        let mut l = String::new();
        assert!(out.read_line(&mut l).unwrap() > 0, "bridge ended early");
        if let Some(u) = l.trim().strip_prefix("open http://") {
            return (u.split('/').next().unwrap().to_owned(), out);
        }
    }
}

/// A bridge process on `rec`, with its `host:port` once it serves.
fn spawn_bridge(dir: &std::path::Path, rec: &std::path::Path) -> (std::process::Child, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_scr-bridge"))
        .args([
            "--listen",
            "127.0.0.1:0",
            "--token",
            "tok-0123456789abcdef",
            "--heartbeat-timeout-ms",
            "10000",
        ])
        .args([
            "--static-dir",
            dir.to_str().unwrap(),
            "--recordings-dir",
            rec.to_str().unwrap(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let (host, mut out) = served_at(&mut child);
    // Keep reading its output, so it never blocks on a full pipe.
    std::thread::spawn(move || std::io::copy(&mut out, &mut std::io::sink()));
    (child, host)
}

/// Starts a 5 s plan on `host` and returns its controller and an observer once 60 steps
/// have streamed.
async fn into_a_run(host: &str) -> (common_ws::Ws, common_ws::Ws) {
    use common_ws::*;
    let mut o = hello(host, "observe").await;
    let mut c = hello(host, "control").await;
    let plan: Vec<Vec<f64>> = (0..250)
        .map(|k| vec![0.001, (0.001 + 0.005 * k as f64).min(0.5), 0.001, 0.001])
        .collect();
    send(
        &mut c,
        serde_json::json!({"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":plan}),
    )
    .await;
    send(&mut c, serde_json::json!({"v":1,"type":"execute","plan_id":"p"})).await;
    let mut telemetry = 0;
    while telemetry < 60 {
        if next_text(&mut o)
            .await
            .expect("the observer's socket is open")
            .contains("\"telemetry\"")
        {
            telemetry += 1;
        }
    }
    (c, o)
}

/// What the tests of a bridge process need of a WebSocket client.
mod common_ws {
    use futures_util::{SinkExt, StreamExt};
    use tokio_tungstenite::tungstenite::Message;
    pub type Ws = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

    pub async fn hello(host: &str, role: &str) -> Ws {
        let (mut c, _) = tokio_tungstenite::connect_async(format!("ws://{host}/ws?token=tok-0123456789abcdef"))
            .await
            .unwrap();
        send(
            &mut c,
            serde_json::json!({"v":1,"type":"hello","token":"tok-0123456789abcdef","role":role}),
        )
        .await;
        c
    }

    pub async fn send(c: &mut Ws, v: serde_json::Value) {
        c.send(Message::text(v.to_string())).await.unwrap();
    }

    /// The next text message (pings skipped), `None` once the socket ends.
    pub async fn next_text(c: &mut Ws) -> Option<String> {
        loop {
            match tokio::time::timeout(std::time::Duration::from_secs(10), c.next())
                .await
                .ok()?
            {
                Some(Ok(Message::Text(t))) => return Some(t.to_string()),
                Some(Ok(Message::Close(_))) | None | Some(Err(_)) => return None,
                Some(Ok(_)) => {}
            }
        }
    }
}

/// SIGINT mid-run: every client, controller and observer, reads the run's `completed`
/// before its socket closes (one of four shutdowns lost it before: the process exited with
/// the message still queued).
#[test]
fn after_sigint_every_client_hears_the_run_completed() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("index.html"), "app").unwrap();
    let rt = tokio::runtime::Runtime::new().unwrap();
    for round in 0..4 {
        let rec = dir.path().join(format!("rec{round}"));
        let (mut child, host) = spawn_bridge(dir.path(), &rec);
        let (mut c, mut o) = rt.block_on(into_a_run(&host));
        assert!(
            Command::new("kill")
                .args(["-INT", &child.id().to_string()])
                .status()
                .unwrap()
                .success()
        );
        for (who, ws) in [("controller", &mut c), ("observer", &mut o)] {
            let heard = rt.block_on(async {
                while let Some(t) = common_ws::next_text(ws).await {
                    if t.contains("\"completed\"") {
                        return Some(t);
                    }
                }
                None
            });
            let done = heard.unwrap_or_else(|| panic!("round {round}: the {who}'s socket closed without `completed`"));
            assert!(done.contains("bridge shutting down"), "{done}");
        }
        assert!(child.wait().unwrap().success());
    }
}

/// A bridge killed mid-run (SIGKILL: no ramp, no save) leaves the run's write-ahead file;
/// the next start on that folder saves what was streamed as a recording.
#[test]
fn a_run_cut_short_by_a_crash_is_recovered_at_the_next_start() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("index.html"), "app").unwrap();
    let rec = dir.path().join("rec");
    let (mut child, host) = spawn_bridge(dir.path(), &rec);
    let rt = tokio::runtime::Runtime::new().unwrap();
    let clients = rt.block_on(into_a_run(&host));
    child.kill().unwrap();
    child.wait().unwrap();
    drop(clients);
    let names = || -> Vec<String> {
        std::fs::read_dir(&rec)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect()
    };
    let left = names();
    assert!(left.len() == 1 && left[0].ends_with(".npz.partial"), "{left:?}");
    let (mut again, _) = spawn_bridge(dir.path(), &rec);
    let now = names();
    assert_eq!(
        now,
        vec![left[0].trim_end_matches(".partial").to_owned()],
        "recovered at start"
    );
    let r = scr_core::data::Recording::from_npz(&std::fs::read(rec.join(&now[0])).unwrap()).unwrap();
    assert!(
        r.len() >= 61 && r.len() < 251,
        "{} frames: the 60 steps seen and the initial frame at least",
        r.len()
    );
    let _ = again.kill();
    let _ = again.wait();
}

/// The bridge process's resident memory, now and at its peak (VmRSS, VmHWM), MB.
fn memory_of(pid: u32) -> (f64, f64) {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
            .map_or(0.0, |kb| kb / 1024.0)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

/// The hostile mix of any token holder: 32 clients at once (one of them the controller) each
/// sending 4 MB messages of `[{"":0},...]` (the most costly shape to decode before). The
/// bridge's peak memory stays within 64 MB of idle (+95 MB before, 66 MB of it held after).
#[test]
fn a_hostile_mix_of_large_messages_costs_little_memory() {
    use futures_util::SinkExt;
    use std::time::Duration;
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("index.html"), "app").unwrap();
    let (mut child, host) = spawn_bridge(dir.path(), &dir.path().join("rec"));
    std::thread::sleep(Duration::from_millis(500));
    let (idle, _) = memory_of(child.id());
    let rt = tokio::runtime::Runtime::new().unwrap();
    let junk = format!(
        r#"{{"v":1,"type":"validate","plan_id":"p","x":[{}]}}"#,
        vec![r#"{"":0}"#; 590_000].join(",")
    );
    assert!(junk.len() < 4 << 20);
    rt.block_on(async {
        let mut tasks = Vec::new();
        for i in 0..32 {
            let (host, junk) = (host.clone(), junk.clone());
            tasks.push(tokio::spawn(async move {
                let mut c = common_ws::hello(&host, if i == 0 { "control" } else { "observe" }).await;
                // Observers are cut off at their limit: their sends then fail.
                for _ in 0..3 {
                    if c.send(tokio_tungstenite::tungstenite::Message::text(junk.clone()))
                        .await
                        .is_err()
                        || common_ws::next_text(&mut c).await.is_none()
                    {
                        break;
                    }
                }
            }));
        }
        for t in tasks {
            t.await.unwrap();
        }
    });
    let (now, peak) = memory_of(child.id());
    let _ = child.kill();
    let _ = child.wait();
    println!("bridge memory: idle {idle:.0} MB, peak {peak:.0} MB, after {now:.0} MB");
    assert!(peak - idle < 64.0, "the peak was {:.0} MB above idle", peak - idle);
    assert!(now - idle < 32.0, "{:.0} MB above idle stayed held", now - idle);
}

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
        assert!(
            out.read_line(&mut l).unwrap() > 0,
            "bridge ended early: {lines:?}"
        );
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
    assert!(
        resp.starts_with("HTTP/1.1 200") && resp.ends_with("app"),
        "{resp}"
    );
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
    assert!(
        String::from_utf8_lossy(&out.stderr)
            .contains("cannot open serial port /dev/does-not-exist")
    );
    let out = Command::new(env!("CARGO_BIN_EXE_scr-bridge"))
        .args(["--listen", "nonsense"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("--listen"));
    // A rate limit of NaN, infinity, zero or below is refused (NaN used to turn it off).
    for bad in ["NaN", "inf", "0", "-0.1"] {
        let out = Command::new(env!("CARGO_BIN_EXE_scr-bridge"))
            .args(["--rig", "twin", "--listen", "127.0.0.1:0", &format!("--max-step-change={bad}")])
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

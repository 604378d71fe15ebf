//! `scr plan` end to end: targets from a recorded static set, the versioned plan file, open-loop
//! execution on the twin, and clear errors.

use std::process::{Command, Output};

fn scr(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_scr"))
        .args(args)
        .output()
        .expect("run scr")
}

fn ok(o: &Output) -> String {
    assert!(o.status.success(), "scr failed: {}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn plan_from_static_targets_and_execute_on_the_twin() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_owned();
    ok(&scr(&[
        "record",
        "--kind",
        "steps",
        "--minutes",
        "1.3",
        "--seed",
        "3",
        "--out",
        &p("steps.npz"),
    ]));
    ok(&scr(&[
        "record",
        "--kind",
        "static",
        "--from",
        &p("steps.npz"),
        "--out",
        &p("static.npz"),
    ]));
    ok(&scr(&[
        "init-model",
        "--preset",
        "koopman_abcd",
        "--seed",
        "1",
        "--out",
        &p("m.scrmodel"),
    ]));
    for preset in ["setpoint_normal", "dynamic_fast"] {
        let out = ok(&scr(&[
            "plan",
            "--model",
            &p("m.scrmodel"),
            "--targets",
            &p("static.npz"),
            "--preset",
            preset,
            "--out",
            &p("plan.json"),
            "--execute-twin",
        ]));
        assert!(out.contains("image MSE to the targets"), "{out}");
        let plan: serde_json::Value = serde_json::from_slice(&std::fs::read(p("plan.json")).unwrap()).unwrap();
        assert_eq!(plan["version"], 1);
        assert_eq!(plan["preset"], preset);
        assert_eq!(plan["model"], "koopman_abcd");
        assert_eq!(plan["dt"], 0.02);
        let pressures = plan["pressures"].as_array().unwrap();
        let expected = if preset == "setpoint_normal" { 4 * 100 } else { 150 };
        assert_eq!(pressures.len(), expected, "{preset}");
        for row in pressures {
            let row = row.as_array().unwrap();
            assert_eq!(row.len(), 4);
            assert!(row.iter().all(|v| (0.0..=0.9).contains(&v.as_f64().unwrap())));
        }
        assert_eq!(plan["latent"].as_array().unwrap().len(), expected);
        assert_eq!(plan["latent"][0].as_array().unwrap().len(), 20);
        assert!(!plan["cost"].as_array().unwrap().is_empty());
    }
}

#[test]
fn plan_errors_are_clear() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_owned();
    ok(&scr(&["init-model", "--preset", "koopman", "--out", &p("m.scrmodel")]));
    ok(&scr(&[
        "record",
        "--kind",
        "smooth",
        "--minutes",
        "0.1",
        "--out",
        &p("rec.npz"),
    ]));
    let fails = |args: &[&str], needle: &str| {
        let o = scr(args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains(needle),
            "{args:?}: expected `{needle}` in {err}"
        );
    };
    let base = [
        "plan",
        "--model",
        &p("m.scrmodel"),
        "--targets",
        &p("rec.npz"),
        "--out",
        &p("x.json"),
    ];
    let with = |extra: &[&'static str]| -> Vec<String> {
        base.iter()
            .map(|s| s.to_string())
            .chain(extra.iter().map(|s| s.to_string()))
            .collect()
    };
    let run = |v: Vec<String>, needle: &str| fails(&v.iter().map(String::as_str).collect::<Vec<_>>(), needle);
    run(with(&["--preset", "zigzag"]), "unknown preset `zigzag`");
    run(
        with(&["--preset", "setpoint_normal", "--max-step-change=-0.1"]),
        "--max-step-change -0.1 must be a pressure change in bar >= 0",
    );
    run(with(&["--preset", "dynamic_normal", "--latent-std", "0"]), "latent_std");
    run(with(&["--preset", "dynamic_normal"]), "do not fit a horizon");
    run(with(&["--preset", "setpoint_normal", "--limit", "0"]), "--limit");
    fails(
        &["init-model", "--preset", "nope", "--out", &p("y")],
        "unknown preset `nope`",
    );
    assert!(!std::path::Path::new(&p("x.json")).exists());
}

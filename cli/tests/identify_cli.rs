//! `scr identify-actuator` end to end: the twin's controller identified from an excitation
//! run in-process (its parameters are the truth), from a recording `scr record` wrote (and
//! a slower twin variant from its own run), and every recording that cannot be identified
//! refused by name; then `scr plan --actuator` reads the file and refuses a bad one.

mod common;

use std::path::Path;

use common::{fails, ok, s, scr};

use scr_core::actuator::ActuatorModel;

fn read(p: &Path) -> ActuatorModel {
    ActuatorModel::from_json(&std::fs::read_to_string(p).unwrap(), 4).unwrap()
}

#[test]
fn the_twins_controller_is_identified_from_an_excitation_run() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("actuator.json");
    let text = ok(&scr(&[
        "identify-actuator",
        "--twin",
        "--seconds",
        "40",
        "--out",
        s(&out),
    ]));
    assert!(text.contains("p4") && text.contains("RMSE"), "{text}");
    let m = read(&out);
    for c in &m.channels {
        assert!((c.time_constant - 0.08).abs() < 0.008, "{c:?}");
        assert!(
            (c.rise_rate - 1.5).abs() < 0.15 && (c.fall_rate - 1.5).abs() < 0.15,
            "{c:?}"
        );
    }
    assert!(m.source.contains("excitation"), "{}", m.source);
    assert!(dir.path().join("actuator.png").is_file() && dir.path().join("actuator.svg").is_file());
    // A slower variant, from its own run.
    let slow = dir.path().join("slow.toml");
    std::fs::write(&slow, "[pressure]\ntime_constant = 0.16\nrate_limit = 0.75\n").unwrap();
    let out2 = dir.path().join("slow.json");
    ok(&scr(&[
        "identify-actuator",
        "--twin",
        "--twin-config",
        s(&slow),
        "--seconds",
        "40",
        "--out",
        s(&out2),
    ]));
    for c in &read(&out2).channels {
        assert!(
            (c.time_constant - 0.16).abs() < 0.016 && (c.rise_rate - 0.75).abs() < 0.075,
            "{c:?}"
        );
    }
}

#[test]
fn recordings_are_identified_or_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("steps.npz");
    ok(&scr(&[
        "record",
        "--kind",
        "steps",
        "--minutes",
        "1",
        "--seed",
        "4",
        "--out",
        s(&rec),
    ]));
    let out = dir.path().join("a.json");
    ok(&scr(&["identify-actuator", "--recording", s(&rec), "--out", s(&out)]));
    for c in &read(&out).channels {
        assert!((c.time_constant - 0.08).abs() < 0.008, "{c:?}");
    }
    // Without commanded pressures.
    let mut r = scr_core::data::Recording::from_npz(&std::fs::read(&rec).unwrap()).unwrap();
    r.commanded = None;
    let bare = dir.path().join("bare.npz");
    std::fs::write(&bare, r.to_npz().unwrap()).unwrap();
    fails(
        &scr(&["identify-actuator", "--recording", s(&bare), "--out", s(&out)]),
        "no commanded pressures",
    );
    fails(
        &scr(&["identify-actuator", "--out", s(&out)]),
        "say where the pressures come from",
    );
    fails(
        &scr(&["identify-actuator", "--twin", "--seconds", "2", "--out", s(&out)]),
        "too short",
    );
    // A bad actuator file is refused by `scr plan` with the key named.
    let mut bad = read(&out);
    bad.channels[1].rise_rate = -1.0;
    let bad_path = dir.path().join("bad.json");
    std::fs::write(&bad_path, bad.to_json()).unwrap();
    let model = dir.path().join("m.scrmodel");
    ok(&scr(&["init-model", "--preset", "koopman", "--out", s(&model)]));
    let plan = dir.path().join("plan.json");
    fails(
        &scr(&[
            "plan",
            "--model",
            s(&model),
            "--targets",
            s(&rec),
            "--preset",
            "dynamic_fast",
            "--limit",
            "1",
            "--out",
            s(&plan),
            "--actuator",
            s(&bad_path),
        ]),
        "channels[1].rise_rate",
    );
}

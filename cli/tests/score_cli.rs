//! `scr score`: a recording that carries its scoring gives the page's number; one without it,
//! or a file that is not a recording, is refused by name. The expectation is worked by hand:
//! frames 0, 255 and 0 against a target of 0.5 and the rest image 0.

mod common;

use std::path::Path;
use std::process::Command;

use scr_core::data::{Frames, PlanScoring, Recording, RunScoring, SCORING_RULE};

fn scr(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_scr"))
        .args(args)
        .output()
        .expect("scr runs")
}

/// Four 2x2 gray frames (the rest frame, then the states after steps 0-2) and the scoring of
/// a plan that scores state 2 against target 0 and state 3 against rest.
fn recording(scored: bool) -> Recording {
    let px: Vec<u8> = [9u8, 0, 255, 0].iter().flat_map(|&v| [v; 4]).collect();
    let mut rec = Recording::new(Frames::gray_u8(4, 2, 2, px), 4, vec![0.0; 16]).unwrap();
    rec.dt = 0.02;
    rec.scoring = scored.then(|| RunScoring {
        plan_id: "p1".into(),
        planned: vec![0.1; 12],
        scoring: PlanScoring {
            model: "von".into(),
            model_digest: "1011563 bytes, crc32 ce5d79ff".into(),
            rule: SCORING_RULE.into(),
            pairs: vec![(2, Some(0)), (3, None)],
            targets: vec![vec![0.5; 4]],
            rest: vec![0.0; 4],
        },
    });
    rec
}

#[test]
fn a_recording_with_its_scoring_gives_the_pages_number() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.npz");
    std::fs::write(&path, recording(true).to_npz().unwrap()).unwrap();
    // The scoring survives the file: read back as written.
    let back = Recording::from_npz(&std::fs::read(&path).unwrap()).unwrap();
    assert_eq!(back.scoring, recording(true).scoring);
    let out = scr(&["score", path.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    // (255/255 - 0.5)^2 = 0.25 at state 2, (0 - 0)^2 = 0 at state 3: 0.125; holding rest (0)
    // scores (0 - 0.5)^2 = 0.25 and 0: 0.125 too.
    assert!(
        text.contains(
            "image MSE to the targets 1.250e-1 (holding rest would score 1.250e-1) over 2 of 2 scored frames"
        ),
        "{text}"
    );
    assert!(
        text.contains("plan p1 (3 steps) of model von (1011563 bytes, crc32 ce5d79ff), 1 targets, rule image_mse_v1"),
        "{text}"
    );
}

#[test]
fn a_recording_without_scoring_or_not_a_recording_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let plain = dir.path().join("plain.npz");
    std::fs::write(&plain, recording(false).to_npz().unwrap()).unwrap();
    let out = scr(&["score", plain.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("plain.npz carries no scoring"),
        "{err}"
    );
    let junk = dir.path().join("junk.npz");
    std::fs::write(&junk, b"not a zip").unwrap();
    let out = scr(&["score", junk.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("junk.npz is not a recording"),
        "{err}"
    );
    let missing = Path::new("/nonexistent/run.npz");
    assert!(!scr(&["score", missing.to_str().unwrap()]).status.success());
}

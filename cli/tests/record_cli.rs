//! `scr record` end to end: files that numpy reads with the authors' layout, the static set
//! recomputed independently in numpy, determinism, and clean failures.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;
use common::python;

fn scr(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_scr"))
        .args(args)
        .output()
        .expect("run scr")
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

fn numpy_check(args: &[&str]) {
    let script = root().join("tests/python/check_recording.py");
    let out = Command::new(python())
        .arg(script)
        .args(args)
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "numpy check {args:?} failed:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "scr failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn recordings_load_in_numpy_with_the_authors_layout() {
    let dir = tempfile::tempdir().unwrap();
    let smooth = dir.path().join("smooth.npz");
    let steps = dir.path().join("steps.npz");
    let stat = dir.path().join("static.npz");
    ok(&scr(&[
        "record",
        "--kind",
        "smooth",
        "--minutes",
        "0.2",
        "--seed",
        "1",
        "--out",
        smooth.to_str().unwrap(),
    ]));
    ok(&scr(&[
        "record",
        "--kind",
        "steps",
        "--minutes",
        "1.3",
        "--seed",
        "2",
        "--out",
        steps.to_str().unwrap(),
    ]));
    let out = scr(&[
        "record",
        "--kind",
        "static",
        "--from",
        steps.to_str().unwrap(),
        "--out",
        stat.to_str().unwrap(),
    ]);
    ok(&out);
    assert!(String::from_utf8_lossy(&out.stdout).contains("3 frames"));
    numpy_check(&["layout", smooth.to_str().unwrap(), "smooth"]);
    numpy_check(&["layout", steps.to_str().unwrap(), "steps"]);
    numpy_check(&["static", steps.to_str().unwrap(), stat.to_str().unwrap()]);
}

#[test]
fn same_seed_same_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = |name: &str| dir.path().join(name).to_str().unwrap().to_owned();
    for (name, seed) in [("a.npz", "5"), ("b.npz", "5"), ("c.npz", "6")] {
        ok(&scr(&[
            "record",
            "--kind",
            "steps",
            "--minutes",
            "0.1",
            "--seed",
            seed,
            "--out",
            &path(name),
        ]));
    }
    let read = |name: &str| std::fs::read(dir.path().join(name)).unwrap();
    assert_eq!(read("a.npz"), read("b.npz"));
    assert_ne!(read("a.npz"), read("c.npz"));
}

/// `--kind replay` replays another recording's commands: with that recording's seed the twin
/// films the same run, byte for byte; without `--from` it says what it needs.
#[test]
fn a_replay_with_the_recordings_seed_is_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    let path = |name: &str| dir.path().join(name).to_str().unwrap().to_owned();
    ok(&scr(&[
        "record",
        "--kind",
        "smooth",
        "--minutes",
        "0.1",
        "--seed",
        "3",
        "--out",
        &path("a.npz"),
    ]));
    ok(&scr(&[
        "record",
        "--kind",
        "replay",
        "--from",
        &path("a.npz"),
        "--seed",
        "3",
        "--out",
        &path("b.npz"),
    ]));
    let read = |name: &str| std::fs::read(dir.path().join(name)).unwrap();
    assert_eq!(read("a.npz"), read("b.npz"));
    numpy_check(&["layout", &path("b.npz"), "smooth"]);
    fails_with(
        &["record", "--kind", "replay", "--out", &path("c.npz")],
        "--kind replay needs --from",
    );
    fails_with(
        &[
            "record",
            "--kind",
            "smooth",
            "--from",
            &path("a.npz"),
            "--out",
            &path("c.npz"),
        ],
        "--from is only for --kind static and --kind replay",
    );
}

fn fails_with(args: &[&str], needle: &str) {
    let out = scr(args);
    assert!(!out.status.success(), "{args:?} should fail");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(needle), "{args:?}: expected `{needle}` in:\n{err}");
}

#[test]
fn bad_input_is_a_clear_error_and_leaves_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.npz");
    let o = out.to_str().unwrap();
    fails_with(
        &["record", "--kind", "wiggle", "--out", o],
        "invalid value 'wiggle' for '--kind",
    );
    fails_with(
        &["record", "--kind", "smooth", "--minutes", "0", "--out", o],
        "duration 0 min is invalid",
    );
    fails_with(
        &["record", "--kind", "smooth", "--minutes", "-2", "--out", o],
        "duration -2 min is invalid",
    );
    fails_with(
        &["record", "--kind", "smooth", "--minutes", "nan", "--out", o],
        "duration NaN min is invalid",
    );
    fails_with(
        &["record", "--kind", "smooth", "--minutes", "ten", "--out", o],
        "invalid value 'ten'",
    );
    fails_with(
        &["record", "--kind", "smooth", "--frobnicate", "--out", o],
        "unexpected argument '--frobnicate'",
    );
    fails_with(
        &["record", "--kind", "static", "--out", o],
        "--kind static needs --from",
    );
    fails_with(
        &["record", "--kind", "static", "--from", "/no/such.npz", "--out", o],
        "cannot read /no/such.npz",
    );
    let not_npz = dir.path().join("notes.npz");
    std::fs::write(&not_npz, b"hello").unwrap();
    fails_with(
        &[
            "record",
            "--kind",
            "static",
            "--from",
            not_npz.to_str().unwrap(),
            "--out",
            o,
        ],
        "truncated or corrupt",
    );
    fails_with(
        &[
            "record",
            "--kind",
            "smooth",
            "--minutes",
            "0.05",
            "--out",
            "/no/such/dir/x.npz",
        ],
        "cannot write /no/such/dir/x.npz",
    );
    fails_with(
        &[
            "record",
            "--kind",
            "smooth",
            "--minutes",
            "0.05",
            "--out",
            dir.path().to_str().unwrap(),
        ],
        "is a directory",
    );
    // Nothing was written, and no temporary file was left behind.
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(
        left,
        vec![std::ffi::OsString::from("notes.npz")],
        "left behind: {left:?}"
    );
}

//! Helpers of the CLI's end-to-end tests: run `scr`, expect success or a named failure.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs `scr` with `args`.
pub fn scr(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_scr"))
        .args(args)
        .output()
        .expect("run scr")
}

/// Asserts success; returns stdout and stderr together.
pub fn ok(out: &Output) -> String {
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "scr failed:\n{text}");
    text
}

/// Asserts failure with `needle` in stderr.
pub fn fails(out: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "expected a failure");
    assert!(err.contains(needle), "expected `{needle}` in:\n{err}");
}

/// A path as a flag value.
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The Python with numpy: $SCR_PYTHON, else the project's .venv (`./test.sh` creates it).
pub fn python() -> PathBuf {
    if let Ok(p) = std::env::var("SCR_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python");
    assert!(
        venv.exists(),
        "no Python with numpy: set SCR_PYTHON or create {} (./test.sh does it)",
        venv.display()
    );
    venv
}

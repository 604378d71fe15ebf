//! The fuzz targets' checks (`fuzz/src/checks.rs`, run by `cargo fuzz` on nightly) on stable:
//! every corpus input, then seeded random mutations of them (bit flips, bytes set, inserted
//! and deleted, ranges repeated, inputs spliced) for a bounded time, `SCR_FUZZ_SECONDS` per
//! target (default 5; longer as a benchmark). A failing input is printed and written to
//! `fuzz/artifacts/<target>/`, where `cargo fuzz run` replays it.

#[path = "../../fuzz/src/checks.rs"]
mod checks;
mod common;

use common::Rng;

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::PathBuf;
use std::time::{Duration, Instant};

fn corpus(target: &str) -> Vec<Vec<u8>> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../fuzz/corpus")
        .join(target);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files.iter().map(|f| std::fs::read(f).unwrap()).collect()
}

/// Bytes the parsers care about, more likely than any other.
const SPECIAL: &[u8] = b"{}[]\",:0123456789.-eE$*\n\r\\u";

fn below(rng: &mut Rng, n: usize) -> usize {
    rng.below(n as u64) as usize
}

fn mutate(rng: &mut Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    let mut d = seeds[below(rng, seeds.len())].clone();
    for _ in 0..1 + below(rng, 4) {
        let at = below(rng, d.len() + 1);
        match below(rng, 7) {
            0 if !d.is_empty() => {
                let i = at.min(d.len() - 1);
                d[i] ^= 1 << below(rng, 8);
            }
            1 if !d.is_empty() => {
                let i = at.min(d.len() - 1);
                d[i] = rng.next() as u8;
            }
            2 => d.insert(at, SPECIAL[below(rng, SPECIAL.len())]),
            3 if !d.is_empty() => {
                let end = (at + 1 + below(rng, 16)).min(d.len());
                d.drain(at.min(end)..end);
            }
            4 if !d.is_empty() => {
                let start = at.min(d.len() - 1);
                let end = (start + 1 + below(rng, 32)).min(d.len());
                let piece = d[start..end].to_vec();
                for _ in 0..1 + below(rng, 8) {
                    d.splice(start..start, piece.iter().copied());
                }
            }
            5 => {
                let other = &seeds[below(rng, seeds.len())];
                let cut = below(rng, other.len() + 1);
                d.truncate(at);
                d.extend_from_slice(&other[cut..]);
            }
            _ => d.insert(at, rng.next() as u8),
        }
    }
    d
}

/// One target at a time: the silenced panic hook is the process's.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn fuzz(target: &str, check: fn(&[u8])) {
    let _alone = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let seeds = corpus(target);
    let seconds: u64 = std::env::var("SCR_FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    let until = Instant::now() + Duration::from_secs(seconds);
    let mut rng = Rng(0x5eed_f022 ^ target.len() as u64);
    let (mut runs, mut inputs) = (0u64, seeds.clone());
    let quiet = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    while runs < seeds.len() as u64 || Instant::now() < until {
        let input = if (runs as usize) < seeds.len() {
            seeds[runs as usize].clone()
        } else {
            mutate(&mut rng, &inputs)
        };
        runs += 1;
        if let Err(why) = catch_unwind(AssertUnwindSafe(|| check(&input))) {
            std::panic::set_hook(quiet);
            let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("../fuzz/artifacts")
                .join(target);
            let _ = std::fs::create_dir_all(&dir);
            let file = dir.join(format!("crash-{runs}"));
            let _ = std::fs::write(&file, &input);
            let why = why
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| why.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            panic!(
                "{target}: input {:?} fails after {runs} runs: {why} (written to {})",
                String::from_utf8_lossy(&input),
                file.display()
            );
        }
        // Inputs that parse are kept as seeds too, so mutations reach deeper.
        if inputs.len() < 4096 && runs.is_multiple_of(64) {
            inputs.push(input);
        }
    }
    std::panic::set_hook(quiet);
    eprintln!("{target}: {runs} inputs checked");
}

#[test]
fn client_messages_decode_without_panic_and_round_trip() {
    fuzz("client_message", checks::client_message);
}

#[test]
fn serial_frames_decode_without_panic_and_round_trip() {
    fuzz("serial_frame", checks::serial_frame);
}

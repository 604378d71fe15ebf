//! The benchmarks' timing rule, shared by source (`#[path]`) so every benchmark program
//! times the same way: 3 warm-up runs, then the median of at least 10 runs and 1 s.

use std::time::Instant;

/// Median wall time in ms of `f`, over at least 10 runs and 1 s (after 3 warm-up runs).
pub fn timed(mut f: impl FnMut()) -> f64 {
    for _ in 0..3 {
        f();
    }
    let mut times = Vec::new();
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < 1.0 || times.len() < 10 {
        let t = Instant::now();
        f();
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

//! A short excitation plan for identifying a rig's pressure controller within its limits:
//! per channel, moves to random levels at random speeds up to the rate limit (fast moves
//! show the controller's rate limits, small and slow ones its lag), holds, and returns to
//! rest; the channels move independently; the plan starts and ends at rest.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The plan: `seconds` of steps of `dt`, every value in `rest..=max_pressure`, no change
/// above `max_step_change` per step (from `rest` before the first step and back to it at
/// the end), as a row per step with `channels` values.
pub fn excitation(
    channels: usize,
    max_pressure: f64,
    max_step_change: f64,
    rest: f64,
    seconds: f64,
    dt: f64,
    seed: u64,
) -> Vec<Vec<f64>> {
    let steps = (seconds / dt).round().max(1.0) as usize;
    let top = (0.85 * max_pressure).max(rest);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut columns: Vec<Vec<f64>> = (0..channels).map(|_| channel(&mut rng, steps, rest, top, max_step_change, dt)).collect();
    // Back to rest within the rate limit at the end.
    for col in &mut columns {
        let mut p = *col.last().unwrap_or(&rest);
        while (p - rest).abs() > 1e-12 {
            p = if p > rest { (p - max_step_change).max(rest) } else { (p + max_step_change).min(rest) };
            col.push(p);
        }
    }
    let len = columns.iter().map(Vec::len).max().unwrap_or(0);
    (0..len).map(|k| columns.iter().map(|c| *c.get(k).unwrap_or(&rest)).collect()).collect()
}

/// One channel: a sequence of move-and-hold segments.
fn channel(rng: &mut ChaCha8Rng, steps: usize, rest: f64, top: f64, max_step: f64, dt: f64) -> Vec<f64> {
    let mut out = Vec::with_capacity(steps + 64);
    let mut p = rest;
    // A staggered start, so that channels do not move together.
    let delay = rng.random_range(0..(0.5 / dt) as usize + 1);
    out.extend(std::iter::repeat_n(rest, delay));
    while out.len() < steps {
        let target = match rng.random_range(0..6) {
            0 => rest,
            // A small move: the lag without the rate limit.
            1 => (p + rng.random_range(-0.06..0.06)).clamp(rest, top),
            _ => rng.random_range(rest..=top),
        };
        // Half the moves at the rate limit, the others slower.
        let speed = if rng.random_bool(0.5) { max_step } else { max_step * rng.random_range(0.1..0.8) };
        while (target - p).abs() > 1e-12 {
            p += (target - p).clamp(-speed, speed);
            out.push(p);
        }
        let hold = rng.random_range((0.3 / dt) as usize..=(1.2 / dt) as usize);
        out.extend(std::iter::repeat_n(p, hold));
    }
    out.truncate(steps);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_excitation_keeps_the_limits_and_ends_at_rest() {
        let plan = excitation(4, 0.9, 0.1, 0.001, 30.0, 0.02, 7);
        assert!(plan.len() >= 1500);
        let mut prev = vec![0.001; 4];
        for row in &plan {
            for (p, q) in row.iter().zip(&prev) {
                assert!((0.001..=0.9).contains(p), "{p}");
                assert!((p - q).abs() <= 0.1 + 1e-12, "{q} -> {p}");
            }
            prev = row.clone();
        }
        assert!(plan.last().unwrap().iter().all(|p| (p - 0.001).abs() < 1e-12));
        // It moves each channel over most of the range.
        for c in 0..4 {
            let max = plan.iter().map(|r| r[c]).fold(0.0, f64::max);
            assert!(max > 0.5, "channel {c} reaches {max}");
        }
    }
}

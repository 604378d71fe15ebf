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
    let mut columns: Vec<Vec<f64>> = (0..channels)
        .map(|_| channel(&mut rng, steps, rest, top, max_step_change, dt))
        .collect();
    // Back to rest within the rate limit at the end.
    for col in &mut columns {
        let mut p = *col.last().unwrap_or(&rest);
        while (p - rest).abs() > 1e-12 {
            p = if p > rest {
                (p - max_step_change).max(rest)
            } else {
                (p + max_step_change).min(rest)
            };
            col.push(p);
        }
    }
    let len = columns.iter().map(Vec::len).max().unwrap_or(0);
    (0..len)
        .map(|k| columns.iter().map(|c| *c.get(k).unwrap_or(&rest)).collect())
        .collect()
}

/// The plan for a rig of `limits`, up to 0.9 bar or its lowest channel limit (which it
/// returns), as the f32 rows a rig takes: rate limited again after the conversion
/// ([`crate::control::plan::rate_limit`]), since a step of exactly the rig's limit in f64 can
/// come out a rounding above it in f32, and the bridge refuses the plan (found by the
/// evaluation's test through a bridge). What `scr identify-actuator` and the learned
/// controller's warm-up (the CLI's and the page's) run.
pub fn for_rig(limits: &crate::protocol::Limits, seconds: f64, seed: u64) -> (Vec<Vec<f32>>, f64) {
    let max = limits
        .max_pressure
        .iter()
        .cloned()
        .fold(f64::INFINITY, f64::min)
        .min(0.9);
    let m = limits.max_pressure.len();
    let plan = excitation(
        m,
        max,
        limits.max_step_change,
        crate::control::REST_PRESSURE as f64,
        seconds,
        limits.dt,
        seed,
    );
    let mut flat: Vec<f32> = plan.iter().flatten().map(|&v| v as f32).collect();
    crate::control::plan::rate_limit(&mut flat, m, limits.max_step_change);
    (flat.chunks(m.max(1)).map(<[f32]>::to_vec).collect(), max)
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
        let speed = if rng.random_bool(0.5) {
            max_step
        } else {
            max_step * rng.random_range(0.1..0.8)
        };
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

    /// Every step of the plan as a rig receives it (f32) keeps the rig's rate limit as the
    /// bridge checks it (in f64, to 1e-12), from rest on; before the projection 18 steps of a
    /// 10 s plan came out a rounding above 0.1 bar and the bridge refused it.
    #[test]
    fn the_plan_for_a_rig_keeps_its_rate_limit_after_the_conversion_to_f32() {
        for (limit, seed) in [(0.1, 0), (0.1, 3), (0.05, 1), (0.03, 2)] {
            let limits = crate::protocol::Limits {
                max_pressure: vec![1.0; 4],
                max_step_change: limit,
                max_steps: 10_000,
                dt: 0.02,
            };
            let (rows, max) = for_rig(&limits, 10.0, seed);
            assert_eq!(max, 0.9);
            let mut prev = vec![crate::control::REST_PRESSURE; 4];
            for row in &rows {
                for (p, q) in row.iter().zip(&prev) {
                    assert!(
                        (*p as f64 - *q as f64).abs() <= limit + 1e-12,
                        "limit {limit}, seed {seed}: {q} -> {p}"
                    );
                }
                prev = row.clone();
            }
        }
    }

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

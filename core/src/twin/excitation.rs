//! Pressure command signals for recordings, like the authors' datasets.
//!
//! * **smooth**: blocks of 8-20 s that are either sums of sinusoids (at most `max_frequency`)
//!   or linear interpolation between random points (0.25-2.5 s apart), cross-faded over 1 s,
//!   in `0..=max_pressure` on every input;
//! * **steps**: random setpoints on every input, each held for a fixed time.

use rand::Rng;

use super::pressure::INPUTS;

/// Parameters of the smooth excitation.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SmoothParams {
    /// Upper pressure bound, in bar (the authors: 0.86) (default: 0.86).
    pub max_pressure: f64,
    /// Highest sinusoid frequency, in Hz (the authors: about 2) (default: 2.0).
    pub max_frequency: f64,
    /// Block duration range, in s (default: `(8.0, 20.0)`).
    pub block_seconds: (f64, f64),
    /// Time between interpolation points, in s (default: `(0.25, 2.5)`).
    pub point_interval: (f64, f64),
    /// Cross-fade between blocks, in s (default: 1.0).
    pub crossfade: f64,
}

impl Default for SmoothParams {
    fn default() -> Self {
        Self {
            max_pressure: 0.86,
            max_frequency: 2.0,
            block_seconds: (8.0, 20.0),
            point_interval: (0.25, 2.5),
            crossfade: 1.0,
        }
    }
}

/// One block of one input channel.
enum Block {
    Sines { offset: f64, parts: Vec<(f64, f64, f64)> },
    Ramps { times: Vec<f64>, values: Vec<f64> },
}

impl Block {
    fn eval(&self, t: f64) -> f64 {
        match self {
            Block::Sines { offset, parts } => {
                offset
                    + parts
                        .iter()
                        .map(|(a, f, ph)| a * (std::f64::consts::TAU * f * t + ph).sin())
                        .sum::<f64>()
            }
            Block::Ramps { times, values } => {
                let i = times.partition_point(|&x| x <= t).clamp(1, times.len() - 1);
                let (t0, t1) = (times[i - 1], times[i]);
                let w = ((t - t0) / (t1 - t0)).clamp(0.0, 1.0);
                values[i - 1] * (1.0 - w) + values[i] * w
            }
        }
    }
}

fn random_block(p: &SmoothParams, duration: f64, rng: &mut impl Rng) -> Block {
    if rng.random_bool(0.5) {
        let max = p.max_pressure;
        let offset = rng.random_range(0.2 * max..0.8 * max);
        let room = offset.min(max - offset);
        let count = rng.random_range(1..=3);
        let weights: Vec<f64> = (0..count).map(|_| rng.random_range(0.2..1.0)).collect();
        let total: f64 = weights.iter().sum();
        let parts = weights
            .iter()
            .map(|w| {
                let f = rng.random_range(0.05..p.max_frequency);
                let ph = rng.random_range(0.0..std::f64::consts::TAU);
                (room * w / total, f, ph)
            })
            .collect();
        Block::Sines { offset, parts }
    } else {
        let mut times = vec![0.0];
        let mut values = vec![rng.random_range(0.0..p.max_pressure)];
        while *times.last().unwrap_or(&0.0) < duration {
            let dt = rng.random_range(p.point_interval.0..p.point_interval.1);
            times.push(times.last().unwrap_or(&0.0) + dt);
            values.push(rng.random_range(0.0..p.max_pressure));
        }
        Block::Ramps { times, values }
    }
}

/// Smooth random excitation of `frames` frames at interval `dt`, starting at zero and fading
/// in over the first cross-fade.
pub fn smooth(frames: usize, dt: f64, p: &SmoothParams, rng: &mut impl Rng) -> Vec<[f64; INPUTS]> {
    let total = frames as f64 * dt;
    // Block boundaries shared by all inputs; each input draws its own block signals.
    let mut starts = vec![0.0];
    while *starts.last().unwrap_or(&0.0) < total {
        let d = rng.random_range(p.block_seconds.0..p.block_seconds.1);
        starts.push(starts.last().unwrap_or(&0.0) + d);
    }
    let blocks: Vec<[Block; INPUTS]> = starts
        .windows(2)
        .map(|w| {
            let d = w[1] - w[0] + p.crossfade;
            std::array::from_fn(|_| random_block(p, d, rng))
        })
        .collect();
    let fade = |x: f64| 0.5 - 0.5 * (std::f64::consts::PI * x.clamp(0.0, 1.0)).cos();
    (0..frames)
        .map(|i| {
            let t = i as f64 * dt;
            let b = starts
                .partition_point(|&s| s <= t)
                .saturating_sub(1)
                .min(blocks.len() - 1);
            let local = t - starts[b];
            std::array::from_fn(|c| {
                let mut v = blocks[b][c].eval(local);
                if local < p.crossfade {
                    // Fade in from the previous block (or from rest for the first one).
                    let prev = if b == 0 {
                        0.0
                    } else {
                        blocks[b - 1][c].eval(t - starts[b - 1])
                    };
                    let w = fade(local / p.crossfade);
                    v = prev * (1.0 - w) + v * w;
                }
                v.clamp(0.0, p.max_pressure)
            })
        })
        .collect()
}

/// Random step setpoints in `0..=max_pressure`, each held `hold_frames` frames.
pub fn steps(frames: usize, hold_frames: usize, max_pressure: f64, rng: &mut impl Rng) -> Vec<[f64; INPUTS]> {
    let mut out = Vec::with_capacity(frames);
    let mut current = [0.0; INPUTS];
    for i in 0..frames {
        if i % hold_frames.max(1) == 0 {
            current = std::array::from_fn(|_| rng.random_range(0.0..=max_pressure));
        }
        out.push(current);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn smooth_stays_in_range_and_starts_at_rest() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let u = smooth(50 * 120, 0.02, &SmoothParams::default(), &mut rng);
        assert_eq!(u[0], [0.0; 4]);
        assert!(u.iter().flatten().all(|v| (0.0..=0.86).contains(v)));
        // It moves: every channel spans a good part of the range.
        for c in 0..4 {
            let (lo, hi) = u
                .iter()
                .fold((1.0f64, 0.0f64), |(lo, hi), x| (lo.min(x[c]), hi.max(x[c])));
            assert!(hi - lo > 0.4, "channel {c} spans only {lo}..{hi}");
        }
        // Smooth: no frame-to-frame jump larger than a 2 Hz full-range sine would produce,
        // except where linear segments change (bounded by range / 0.25 s).
        let max_jump: f64 = 0.86 / 0.25 * 0.02 + 1e-9;
        for w in u.windows(2) {
            for (before, after) in w[0].iter().zip(&w[1]) {
                assert!((after - before).abs() <= max_jump.max(0.86 * std::f64::consts::PI * 2.0 * 0.02));
            }
        }
    }

    #[test]
    fn steps_hold_their_value() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let u = steps(2000, 900, 0.86, &mut rng);
        assert!(u[..900].iter().all(|x| *x == u[0]));
        assert!(u[900..1800].iter().all(|x| *x == u[900]));
        assert_ne!(u[0], u[900]);
    }
}

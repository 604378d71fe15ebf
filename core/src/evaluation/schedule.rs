//! Pressure schedules: what a designer does with the live simulator's sliders, written down.
//!
//! A [`Schedule`] is a list of keyframes `(t s, pressures bar)`, interpolated linearly or
//! with a cosine (smooth start and stop, as the paper's stress-test ramps); before the first
//! keyframe the rest pressure applies, after the last the last pressures are held. Sampled at
//! 50 Hz, step `i` (the command held from `i dt` to `(i + 1) dt`) gets the schedule's value at
//! `(i + 1) dt`, so the state after `n` steps, at time `n dt`, was driven by `p(n dt)` last.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::EvaluationError;
use crate::control::{DT, REST_PRESSURE};

/// How pressures move between keyframes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Interpolation {
    /// Straight lines.
    Linear,
    /// Half a cosine between keyframes: zero slope at each keyframe.
    #[default]
    Cosine,
    /// Each keyframe's pressures hold until the next (steps).
    Hold,
}

/// One keyframe.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Keyframe {
    /// Time, s from the start (rest before it).
    pub t: f64,
    /// Pressures, bar, one per channel.
    pub p: Vec<f64>,
}

/// A pressure schedule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Schedule {
    /// Keyframes, strictly increasing in time.
    pub keyframes: Vec<Keyframe>,
    /// Interpolation between them.
    #[serde(default)]
    pub interpolation: Interpolation,
}

impl Schedule {
    /// Checks times (finite, `>= 0`, strictly increasing) and pressures (`channels` finite
    /// values each, within `lo..=hi` bar).
    pub fn validate(&self, channels: usize, lo: f64, hi: f64) -> Result<(), EvaluationError> {
        if self.keyframes.is_empty() {
            return Err(EvaluationError::invalid(
                "keyframes",
                "a schedule needs at least one keyframe",
            ));
        }
        let mut last = f64::NEG_INFINITY;
        for (k, f) in self.keyframes.iter().enumerate() {
            let field = format!("keyframes[{k}]");
            if !(f.t.is_finite() && f.t >= 0.0 && f.t > last) {
                return Err(EvaluationError::invalid(
                    &field,
                    format!("time {} s must be >= 0 and after the previous keyframe", f.t),
                ));
            }
            if f.p.len() != channels {
                return Err(EvaluationError::invalid(
                    &field,
                    format!("{} pressures for {channels} channels", f.p.len()),
                ));
            }
            if let Some(p) = f.p.iter().find(|p| !(p.is_finite() && (lo..=hi).contains(*p))) {
                return Err(EvaluationError::invalid(
                    &field,
                    format!("pressure {p} bar is outside {lo}..={hi} bar"),
                ));
            }
            last = f.t;
        }
        Ok(())
    }

    /// The pressures at time `t`, s.
    pub fn at(&self, t: f64) -> Vec<f64> {
        let m = self.keyframes.first().map_or(0, |f| f.p.len());
        let rest = Keyframe {
            t: 0.0,
            p: vec![REST_PRESSURE as f64; m],
        };
        let next = self.keyframes.iter().position(|f| f.t >= t);
        let (a, b) = match next {
            None => return self.keyframes.last().map(|f| f.p.clone()).unwrap_or_default(),
            Some(0) if self.keyframes[0].t <= t || self.keyframes[0].t == 0.0 => {
                return self.keyframes[0].p.clone();
            }
            Some(0) => (&rest, &self.keyframes[0]),
            Some(i) => (&self.keyframes[i - 1], &self.keyframes[i]),
        };
        let s = ((t - a.t) / (b.t - a.t)).clamp(0.0, 1.0);
        let w = match self.interpolation {
            Interpolation::Linear => s,
            Interpolation::Cosine => 0.5 - 0.5 * (std::f64::consts::PI * s).cos(),
            Interpolation::Hold => (s >= 1.0) as u8 as f64,
        };
        a.p.iter().zip(&b.p).map(|(x, y)| x + w * (y - x)).collect()
    }

    /// The commands of `steps` steps at 50 Hz (step `i` gets `p((i + 1) dt)`), f32 bar.
    pub fn sample(&self, steps: usize) -> Vec<Vec<f32>> {
        self.sample_at(steps, DT)
    }

    /// The commands of `steps` steps of `dt` s (step `i` gets `p((i + 1) dt)`), f32 bar.
    pub fn sample_at(&self, steps: usize, dt: f64) -> Vec<Vec<f32>> {
        (0..steps)
            .map(|i| self.at((i + 1) as f64 * dt).iter().map(|&v| v as f32).collect())
            .collect()
    }

    /// The last keyframe's time, s.
    pub fn end(&self) -> f64 {
        self.keyframes.last().map_or(0.0, |f| f.t)
    }
}

/// A pressure range, bar.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Range {
    /// Lowest, bar.
    pub low: f64,
    /// Highest, bar.
    pub high: f64,
}

impl Range {
    fn check(&self, field: &str) -> Result<(), EvaluationError> {
        if !(self.low.is_finite() && self.high.is_finite() && 0.0 <= self.low && self.low <= self.high) {
            return Err(EvaluationError::invalid(
                field,
                format!("{}..{} bar must be finite with 0 <= low <= high", self.low, self.high),
            ));
        }
        Ok(())
    }

    fn draw(&self, rng: &mut ChaCha8Rng) -> f64 {
        if self.high > self.low {
            rng.random_range(self.low..=self.high)
        } else {
            self.low
        }
    }
}

/// Seeded generator of random keyframe schedules: a new random pressure vector every
/// `every_s` seconds (each channel uniform in `range`), cosine-interpolated, from rest.
pub fn random_keyframes(
    rng: &mut ChaCha8Rng,
    channels: usize,
    duration_s: f64,
    every_s: f64,
    range: Range,
) -> Result<Schedule, EvaluationError> {
    range.check("range")?;
    if !(every_s.is_finite() && every_s >= 2.0 * DT && duration_s.is_finite() && duration_s > 0.0) {
        return Err(EvaluationError::invalid(
            "every_s",
            format!(
                "{every_s} s must be at least {} s, the duration {duration_s} s > 0",
                2.0 * DT
            ),
        ));
    }
    let n = (duration_s / every_s).floor().max(1.0) as usize;
    let keyframes = (1..=n)
        .map(|k| Keyframe {
            t: k as f64 * every_s,
            p: (0..channels).map(|_| range.draw(rng)).collect(),
        })
        .collect();
    Ok(Schedule {
        keyframes,
        interpolation: Interpolation::Cosine,
    })
}

/// Seeded random setpoint pressures: each channel uniform in `range`, and `extrapolated` of
/// the channels (chosen at random) uniform in `beyond` instead (pressures outside the training
/// range).
pub fn random_setpoint(
    rng: &mut ChaCha8Rng,
    channels: usize,
    range: Range,
    extrapolated: usize,
    beyond: Range,
) -> Result<Vec<f64>, EvaluationError> {
    range.check("range")?;
    beyond.check("beyond")?;
    if extrapolated > channels {
        return Err(EvaluationError::invalid(
            "extrapolated",
            format!("{extrapolated} channels of {channels}"),
        ));
    }
    let mut p: Vec<f64> = (0..channels).map(|_| range.draw(rng)).collect();
    let mut order: Vec<usize> = (0..channels).collect();
    for i in 0..channels {
        order.swap(i, rng.random_range(i..channels));
    }
    for &c in &order[..extrapolated] {
        p[c] = beyond.draw(rng);
    }
    Ok(p)
}

/// A cosine ramp from rest to `target` over `ramp_s`, then held (stress test b; setpoint design).
pub fn cosine_ramp(target: &[f64], ramp_s: f64) -> Schedule {
    Schedule {
        keyframes: vec![Keyframe {
            t: ramp_s.max(DT),
            p: target.to_vec(),
        }],
        interpolation: Interpolation::Cosine,
    }
}

/// A cosine excitation `mean + amplitude (1 - cos(2 pi f t)) / 2` per channel for `duration_s`,
/// then released to rest (stress test c; upswing design). Sampled as keyframes at 50 Hz.
pub fn cosine_excitation(amplitude: &[f64], freq_hz: f64, duration_s: f64, release: bool) -> Schedule {
    let steps = (duration_s / DT).round() as usize;
    let mut keyframes: Vec<Keyframe> = (1..=steps)
        .map(|i| {
            let t = i as f64 * DT;
            let w = 0.5 - 0.5 * (2.0 * std::f64::consts::PI * freq_hz * t).cos();
            Keyframe {
                t,
                p: amplitude.iter().map(|a| REST_PRESSURE as f64 + a * w).collect(),
            }
        })
        .collect();
    if release {
        keyframes.push(Keyframe {
            t: (steps + 1) as f64 * DT,
            p: vec![REST_PRESSURE as f64; amplitude.len()],
        });
    }
    Schedule {
        keyframes,
        interpolation: Interpolation::Linear,
    }
}

/// The generator's random source for a seed (ChaCha8: the same stream on every platform).
pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keyframes_interpolate_from_rest_and_hold_the_last() {
        let s = Schedule {
            keyframes: vec![Keyframe { t: 1.0, p: vec![0.4] }, Keyframe { t: 2.0, p: vec![0.0] }],
            interpolation: Interpolation::Linear,
        };
        s.validate(1, 0.0, 1.0).unwrap();
        let r = REST_PRESSURE as f64;
        assert!((s.at(0.0)[0] - r).abs() < 1e-12);
        assert!((s.at(0.5)[0] - (r + 0.5 * (0.4 - r))).abs() < 1e-12);
        assert!((s.at(1.5)[0] - 0.2).abs() < 1e-12);
        assert_eq!(s.at(9.0), vec![0.0]);
        let c = Schedule {
            interpolation: Interpolation::Cosine,
            ..s.clone()
        };
        // Half way the cosine and the line agree; a quarter in, the cosine is slower.
        assert!((c.at(1.5)[0] - 0.2).abs() < 1e-12);
        assert!(c.at(1.25)[0] > s.at(1.25)[0]);
        // Step i is driven by p((i + 1) dt).
        let p = s.sample(100);
        assert!(
            (p[49][0] as f64 - 0.4).abs() < 1e-6,
            "after 50 steps (1 s) the keyframe is reached"
        );
        assert!(
            s.validate(2, 0.0, 1.0)
                .unwrap_err()
                .to_string()
                .contains("1 pressures for 2")
        );
        let mut bad = s.clone();
        bad.keyframes[1].t = 1.0;
        assert!(
            bad.validate(1, 0.0, 1.0)
                .unwrap_err()
                .to_string()
                .contains("keyframes[1]")
        );
        assert!(
            s.validate(1, 0.0, 0.3)
                .unwrap_err()
                .to_string()
                .contains("0.4 bar is outside")
        );
    }

    #[test]
    fn generators_repeat_for_a_seed_and_keep_their_ranges() {
        let r = Range { low: 0.1, high: 0.5 };
        let a = random_keyframes(&mut rng(3), 4, 2.0, 0.5, r).unwrap();
        let b = random_keyframes(&mut rng(3), 4, 2.0, 0.5, r).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, random_keyframes(&mut rng(4), 4, 2.0, 0.5, r).unwrap());
        assert_eq!(a.keyframes.len(), 4);
        a.validate(4, 0.1, 0.5).unwrap();
        let beyond = Range { low: 0.87, high: 0.89 };
        let p = random_setpoint(&mut rng(1), 4, r, 2, beyond).unwrap();
        assert_eq!(p.iter().filter(|v| **v > 0.8).count(), 2);
        let e = cosine_excitation(&[0.4, 0.0], 1.0, 1.0, true);
        assert!(
            (e.at(0.5)[0] - (REST_PRESSURE as f64 + 0.4)).abs() < 1e-9,
            "peak at half a period"
        );
        assert!((e.at(5.0)[0] - REST_PRESSURE as f64).abs() < 1e-9, "released to rest");
    }
}

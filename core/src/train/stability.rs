//! The long-hold stability probe (a model on the page must hold rest for ten
//! minutes and come back from any slider excursion; nothing here exists in the authors' code).
//!
//! From the encoded rest frame with zero velocity, one batch of rollouts: row 0 holds the rest
//! pressure for the whole duration (default 10 minutes, 30 000 steps); every other row first
//! holds an excursion pressure for a few seconds (default 5 s at each corner of the live
//! simulator's slider box, -1..2 bar per channel, and at each channel's ends alone), then the
//! rest pressure for the remainder.
//! Once a second the largest latent distance from the start, in the model's latent stds (the
//! measure of the page's model-health flag, see [`ENVELOPE_STDS`]), is recorded.
//! A model passes when the rest row never leaves [`StabilitySettings::hold_stds`] and every
//! row ends within [`StabilitySettings::recovered_stds`] of rest, all of it finite.

use burn::prelude::*;
use serde::{Deserialize, Serialize};

use super::TrainError;
use super::eval::to_vec;
use crate::control::REST_PRESSURE;
use crate::model::LatentModel;
use crate::model::params::tensor;

/// How far from rest, in latent stds (`TrainedStats::latent_std`), a live state may be before
/// the page says the model has left its training envelope. Set from the shipped models: held
/// at the corners of the training pressures for 5 s they reach at most 27 stds, while the
/// failures that made this probe passed 40 and kept growing (the plain Koopman at rest: 17 stds after
/// 25 s, 81 after 30 s; the MLP drifted a std a second). Excursions to the corners of the
/// slider box (outside the training pressures) may pass it: the page flags them, and the
/// probe asks only that the model comes back.
pub const ENVELOPE_STDS: f64 = 40.0;

/// The live simulator's slider range, in bar (as in the authors' PyQt simulator: -1 to 2 bar, never clamped).
pub const SLIDER_RANGE: [f64; 2] = [-1.0, 2.0];

/// What the probe runs and what it calls a pass.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StabilitySettings {
    /// Steps of every row (default 30 000: 10 minutes at 50 Hz).
    pub steps: usize,
    /// Steps each excursion pressure is held before the return to rest (default 250: 5 s).
    pub excursion_steps: usize,
    /// Excursion pressures in bar, one row each (default: the 2^m corners of [`SLIDER_RANGE`],
    /// then each channel alone at either end, the others at rest).
    pub excursions: Vec<Vec<f64>>,
    /// Steps between two recorded distances (default 50: once a second).
    pub sample_every: usize,
    /// The rest row may never be farther from its start than this (latent stds).
    pub hold_stds: f64,
    /// Every row must end at most this far from the start (latent stds).
    pub recovered_stds: f64,
}

impl StabilitySettings {
    /// The defaults for a model with `m` pressure inputs.
    pub fn for_inputs(m: usize) -> Self {
        let mut excursions: Vec<Vec<f64>> = (0..1usize << m.min(8))
            .map(|bits| (0..m).map(|c| SLIDER_RANGE[(bits >> c) & 1]).collect())
            .collect();
        for c in 0..m {
            for end in SLIDER_RANGE {
                let mut p = vec![REST_PRESSURE as f64; m];
                p[c] = end;
                excursions.push(p);
            }
        }
        Self {
            steps: 30_000,
            excursion_steps: 250,
            excursions,
            sample_every: 50,
            hold_stds: 3.0,
            recovered_stds: 3.0,
        }
    }
}

/// One row of the probe.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StabilityTrace {
    /// The excursion pressure (bar), `None` for the rest row.
    pub excursion: Option<Vec<f64>>,
    /// Largest latent distance from the start (latent stds) at every sample, the first after
    /// `sample_every` steps; NaN once the state is not finite.
    pub stds: Vec<f64>,
    /// Largest distance over the row (infinite if the state stopped being finite).
    pub max_stds: f64,
    /// Distance at the end.
    pub final_stds: f64,
}

/// The probe's result for one model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StabilityReport {
    /// Model name.
    pub model: String,
    /// The settings it ran with.
    pub settings: StabilitySettings,
    /// The latent std the distances are measured in.
    pub latent_std: f64,
    /// Row 0 (rest), then one per excursion.
    pub traces: Vec<StabilityTrace>,
}

impl StabilityReport {
    /// The rest row.
    pub fn rest(&self) -> &StabilityTrace {
        &self.traces[0]
    }

    /// The worst final distance over the excursion rows (0 without excursions).
    pub fn worst_recovery(&self) -> f64 {
        self.traces[1..].iter().map(|t| t.final_stds).fold(0.0, nan_max)
    }

    /// Whether the model holds rest and recovers from every excursion.
    pub fn passed(&self) -> bool {
        self.failures().is_empty()
    }

    /// What failed, one line each (empty when the model passed).
    pub fn failures(&self) -> Vec<String> {
        let s = &self.settings;
        let minutes = s.steps as f64 * 0.02 / 60.0;
        let mut out = Vec::new();
        let rest = self.rest();
        if rest.max_stds.is_nan() || rest.max_stds > s.hold_stds {
            out.push(format!(
                "at rest it moves {:.1} latent stds from rest within {minutes:.0} min (at most {} allowed)",
                rest.max_stds, s.hold_stds
            ));
        }
        for t in &self.traces[1..] {
            if t.final_stds.is_nan() || t.final_stds > s.recovered_stds {
                let p = t.excursion.as_deref().unwrap_or_default();
                out.push(format!(
                    "after {:.0} s at {} kPa it ends {:.1} latent stds from rest (at most {} allowed)",
                    s.excursion_steps as f64 * 0.02,
                    p.iter()
                        .map(|v| format!("{:.0}", v * 100.0))
                        .collect::<Vec<_>>()
                        .join("/"),
                    t.final_stds,
                    s.recovered_stds
                ));
            }
        }
        out
    }
}

fn nan_max(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() { f64::NAN } else { a.max(b) }
}

/// Runs the probe on `model` (a plain device) from `rest_image` (`C * H * W` in `[0, 1]`).
pub fn stability_probe(
    model: &LatentModel,
    rest_image: &[f32],
    settings: &StabilitySettings,
) -> Result<StabilityReport, TrainError> {
    let cfg = model.config();
    let (m, d, l) = (cfg.actuation_dim, cfg.actuation_delays, cfg.latent_dim);
    let std = cfg.trained.as_ref().map_or(f64::NAN, |t| t.latent_std);
    if !(std.is_finite() && std > 0.0) {
        return Err(TrainError::Data(format!(
            "model `{}` carries no latent std (train it first)",
            cfg.name
        )));
    }
    if let Some(p) = settings.excursions.iter().find(|p| p.len() != m) {
        return Err(TrainError::Config(format!(
            "an excursion of {} pressures for a model of {m} inputs",
            p.len()
        )));
    }
    if settings.steps == 0 || settings.sample_every == 0 {
        return Err(TrainError::Config(
            "the probe needs at least one step and one sample".into(),
        ));
    }
    let side = cfg.resolution;
    if rest_image.len() != cfg.channels * side * side {
        return Err(TrainError::Data(format!(
            "the rest image has {} values, the model takes {}",
            rest_image.len(),
            cfg.channels * side * side
        )));
    }
    let device = Device::flex();
    let rows = 1 + settings.excursions.len();
    let x = tensor(rest_image.to_vec(), [1, cfg.channels, side, side], &device);
    let (start, _) = model.encode(x)?;
    let start_v = to_vec(start.clone());
    let mut z = start.clone().expand([rows, l]);
    let mut zd = z.zeros_like();
    let rest = vec![REST_PRESSURE as f64; m];
    let pressure = |row: usize, t: usize| -> &[f64] {
        if row == 0 || t >= settings.excursion_steps {
            &rest
        } else {
            &settings.excursions[row - 1]
        }
    };
    // Delay-stacked inputs, oldest first; constant (and built once) except near the switch.
    let stacked = |t: usize| -> Tensor<2> {
        let v: Vec<f32> = (0..rows)
            .flat_map(|r| {
                (0..d)
                    .rev()
                    .flat_map(move |k| pressure(r, t.saturating_sub(k)).iter().map(|&p| p as f32))
            })
            .collect();
        tensor(v, [rows, m * d], &device)
    };
    let (u_excursion, u_rest) = (stacked(0), stacked(settings.excursion_steps + d));
    let mut traces: Vec<StabilityTrace> = (0..rows)
        .map(|r| StabilityTrace {
            excursion: (r > 0).then(|| settings.excursions[r - 1].clone()),
            stds: Vec::with_capacity(settings.steps / settings.sample_every + 1),
            max_stds: 0.0,
            final_stds: 0.0,
        })
        .collect();
    for t in 0..settings.steps {
        let u = if t + d <= settings.excursion_steps {
            u_excursion.clone()
        } else if t >= settings.excursion_steps + d {
            u_rest.clone()
        } else {
            stacked(t)
        };
        (z, zd) = model.step(z, zd, u)?;
        if (t + 1) % settings.sample_every == 0 || t + 1 == settings.steps {
            record(
                &mut traces,
                &to_vec(z.clone()),
                &to_vec(zd.clone()),
                &start_v,
                std,
                (t + 1) % settings.sample_every == 0,
            );
        }
    }
    Ok(StabilityReport {
        model: cfg.name.clone(),
        settings: settings.clone(),
        latent_std: std,
        traces,
    })
}

/// Adds one sample to every row: the largest latent distance from `start`, in stds.
fn record(traces: &mut [StabilityTrace], z: &[f32], zd: &[f32], start: &[f32], std: f64, keep: bool) {
    let l = start.len();
    for (r, tr) in traces.iter_mut().enumerate() {
        let row = &z[r * l..(r + 1) * l];
        let finite = row.iter().chain(&zd[r * l..(r + 1) * l]).all(|v| v.is_finite());
        let far = if finite {
            row.iter()
                .zip(start)
                .map(|(a, b)| (a - b).abs() as f64)
                .fold(0.0, f64::max)
                / std
        } else {
            f64::NAN
        };
        tr.max_stds = if far.is_nan() {
            f64::INFINITY
        } else {
            tr.max_stds.max(far)
        };
        tr.final_stds = if far.is_nan() { f64::INFINITY } else { far };
        if keep {
            tr.stds.push(far);
        }
    }
}

//! Evaluation of a trained model on recordings (nothing here exists in the authors' code):
//!
//! * **multi-step image MSE**: from evenly spaced validation frames, encode the frame with its
//!   JVP latent velocity (central-difference observation velocity), roll the dynamics out
//!   driven by the recorded pressures, decode every step, and average the pixel MSE to the
//!   recorded frames over the first 25 steps (0.5 s) and the first 50 steps (1 s);
//! * **static-hold drift**: from static states (saved image and pressure), hold the pressure
//!   for 500 steps from zero velocity and measure how far the latent state and the decoded
//!   image move;
//! * the **latent std** the control cost divides errors by: the standard deviation of the
//!   static states' latents per dimension, averaged over dimensions.

use burn::prelude::*;
use serde::{Deserialize, Serialize};

use super::TrainError;
use super::data::Dataset;
use crate::model::params::tensor;
use crate::model::{LatentModel, stack_delays};

/// Evaluation settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalSettings {
    /// Validation windows (default: 50).
    pub windows: usize,
    /// Horizons (steps) at which the mean MSE is reported (default: `[25, 50]`).
    pub horizons: Vec<usize>,
    /// Static states used for the hold test (at most) (default: 50).
    pub hold_states: usize,
    /// Steps held (default: 500).
    pub hold_steps: usize,
}

impl Default for EvalSettings {
    fn default() -> Self {
        Self {
            windows: 50,
            horizons: vec![25, 50],
            hold_states: 50,
            hold_steps: 500,
        }
    }
}

/// The evaluation of one model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Model name.
    pub model: String,
    /// `(horizon steps, mean image MSE over steps 1..=horizon)`.
    pub multi_step: Vec<(usize, f64)>,
    /// Windows evaluated.
    pub windows: usize,
    /// Mean image MSE of the decoded encoded start frames (the autoencoder's floor).
    pub reconstruction: f64,
    /// Static states held.
    pub hold_states: usize,
    /// RMS latent displacement after the hold, in units of the latent std.
    pub hold_latent_drift: f64,
    /// Mean image MSE between the decoded held state and the static image.
    pub hold_image_mse: f64,
    /// Mean image MSE between the decoded initial state and the static image.
    pub hold_image_mse_start: f64,
    /// The latent std (see the module docs).
    pub latent_std: f64,
}

/// A tensor's values as f32 (empty if they cannot be read back).
pub(super) fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default()
}

fn mean_sq(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum::<f64>() / a.len().max(1) as f64
}

/// The latent std of the model's encoder means on `frames` (`(N, C, H, W)` flattened).
pub fn latent_std(model: &LatentModel, data: &Dataset, indices: &[usize]) -> Result<f64, TrainError> {
    if indices.len() < 2 {
        return Err(TrainError::Data("the latent std needs at least two states".into()));
    }
    let mut img = Vec::with_capacity(indices.len() * data.frame_len);
    for &i in indices {
        img.extend_from_slice(&data.frames[i * data.frame_len..(i + 1) * data.frame_len]);
    }
    latent_std_of(model, img, indices.len())
}

/// The latent std of the model's encoder means on `count` frames `images` (`(N, C, H, W)`
/// flattened, the model's shape, `[0, 1]`): e.g. frames of the robot in different states, for
/// an imported model that has no validation set.
pub fn latent_std_of(model: &LatentModel, images: Vec<f32>, count: usize) -> Result<f64, TrainError> {
    if count < 2 {
        return Err(TrainError::Data("the latent std needs at least two states".into()));
    }
    let device = Device::flex();
    let cfg = model.config();
    let (c, r) = (cfg.channels, cfg.resolution);
    if images.len() != count * c * r * r {
        return Err(TrainError::Data(format!(
            "{} values are not {count} frames of {}",
            images.len(),
            cfg.frame_shape()
        )));
    }
    let indices = 0..count;
    let (mu, _) = model.encode(tensor(images, [count, c, r, r], &device))?;
    let l = model.config().latent_dim;
    let v = to_vec(mu);
    let n = indices.len() as f64;
    let mut total = 0.0;
    for d in 0..l {
        let mean = indices.clone().map(|i| v[i * l + d] as f64).sum::<f64>() / n;
        let var = indices
            .clone()
            .map(|i| (v[i * l + d] as f64 - mean).powi(2))
            .sum::<f64>()
            / (n - 1.0);
        total += var.sqrt();
    }
    Ok(total / l as f64)
}

/// Evaluates `model` (on a plain device) on validation frames `val` of `data` and, if given,
/// on a static set.
pub fn evaluate(
    model: &LatentModel,
    data: &Dataset,
    val: std::ops::Range<usize>,
    static_set: Option<&Dataset>,
    settings: &EvalSettings,
) -> Result<EvalReport, TrainError> {
    let horizon = settings.horizons.iter().copied().max().unwrap_or(25).max(1);
    if val.len() < horizon + 3 {
        return Err(TrainError::Data(format!(
            "the validation part has {} frames; the evaluation needs more than {}",
            val.len(),
            horizon + 2
        )));
    }
    let starts = window_starts(&val, horizon, settings.windows);
    let (per_step, reconstruction) = multi_step_errors(model, data, &starts, horizon, 1.0)?;
    let multi_step = settings
        .horizons
        .iter()
        .map(|&n| {
            let h = n.min(horizon);
            (n, per_step[..h].iter().sum::<f64>() / h.max(1) as f64)
        })
        .collect();
    let hold = match static_set {
        Some(st) if st.len.min(settings.hold_states) >= 2 => Some(hold_test(model, st, settings)?),
        _ => None,
    };
    let std = match &hold {
        Some(h) if h.latent_std.is_finite() => h.latent_std,
        // No static set: the spread of the validation start frames' latents.
        _ => latent_std(model, data, &starts)?,
    };
    Ok(EvalReport {
        model: model.config().name.clone(),
        multi_step,
        windows: starts.len(),
        reconstruction,
        hold_states: hold.as_ref().map_or(0, |h| h.states),
        hold_latent_drift: hold.as_ref().map_or(f64::NAN, |h| h.drift),
        hold_image_mse: hold.as_ref().map_or(f64::NAN, |h| h.image_mse),
        hold_image_mse_start: hold.as_ref().map_or(f64::NAN, |h| h.image_mse_start),
        latent_std: std,
    })
}

/// Up to `windows` evenly spaced start frames in `val`, each with a frame before (for the
/// velocity) and `horizon` after.
pub(super) fn window_starts(val: &std::ops::Range<usize>, horizon: usize, windows: usize) -> Vec<usize> {
    let first = val.start + 1;
    let last = val.end - horizon - 1;
    let k = windows.max(1).min(last - first + 1);
    (0..k)
        .map(|i| first + if k == 1 { 0 } else { i * (last - first) / (k - 1) })
        .collect()
}

/// Image MSE after each of `horizon` steps of rollouts from `starts` (encoded with JVP
/// velocities, driven by the recorded pressures), and the reconstruction MSE of the starts.
/// `speed` runs the dynamics at that multiple of their learned speed, `s' = s + r (F(s, u) -
/// s)` as [`crate::control::FlatDynamics::time_scaled`] (1: the model as learned).
pub(super) fn multi_step_errors(
    model: &LatentModel,
    data: &Dataset,
    starts: &[usize],
    horizon: usize,
    speed: f64,
) -> Result<(Vec<f64>, f64), TrainError> {
    let device = Device::flex();
    let [c, h, w] = data.shape;
    let (m, d) = (model.config().actuation_dim, model.config().actuation_delays);
    let k = starts.len();
    let fl = data.frame_len;
    let mut img = Vec::with_capacity(k * fl);
    let mut vel = Vec::with_capacity(k * fl);
    for &s in starts {
        img.extend_from_slice(&data.frames[s * fl..(s + 1) * fl]);
        let (a, b) = (
            &data.frames[(s + 1) * fl..(s + 2) * fl],
            &data.frames[(s - 1) * fl..s * fl],
        );
        vel.extend(a.iter().zip(b).map(|(x, y)| (x - y) / (2.0 * data.dt as f32)));
    }
    let images = tensor(img.clone(), [k, c, h, w], &device);
    let (mut z, mut zd) = model.encode_with_velocity(images, tensor(vel, [k, c, h, w], &device))?;
    let reconstruction = mean_sq(&to_vec(model.decode(z.clone())), &img);
    // Inputs per window: the recorded pressures from the start, delays from the history.
    let hist = d.saturating_sub(1);
    let stacked: Vec<Vec<f32>> = starts
        .iter()
        .map(|&s| {
            let from = s.saturating_sub(hist);
            let st = stack_delays(&data.pressure[from * m..(s + horizon) * m], m, d);
            st[(s - from) * m * d..].to_vec()
        })
        .collect();
    let mut per_step = Vec::with_capacity(horizon);
    for t in 0..horizon {
        let u: Vec<f32> = stacked
            .iter()
            .flat_map(|v| v[t * m * d..(t + 1) * m * d].iter().copied())
            .collect();
        let (mut zn, mut zdn) = model.step(z.clone(), zd.clone(), tensor(u, [k, m * d], &device))?;
        if speed != 1.0 {
            zn = z.clone() + (zn - z) * speed;
            zdn = zd.clone() + (zdn - zd) * speed;
        }
        let pred = to_vec(model.decode(zn.clone()));
        let truth: Vec<f32> = starts
            .iter()
            .flat_map(|&s| data.frames[(s + t + 1) * fl..(s + t + 2) * fl].iter().copied())
            .collect();
        per_step.push(mean_sq(&pred, &truth));
        z = zn;
        zd = zdn;
    }
    Ok((per_step, reconstruction))
}

/// The static-hold test's results.
struct Hold {
    states: usize,
    /// RMS latent drift in latent stds.
    drift: f64,
    image_mse: f64,
    image_mse_start: f64,
    latent_std: f64,
}

/// Holds up to `hold_states` static states at their pressure for `hold_steps` steps: the
/// latent drift and the image MSE at the end (and at the start) against the saved frames.
fn hold_test(model: &LatentModel, st: &Dataset, settings: &EvalSettings) -> Result<Hold, TrainError> {
    let device = Device::flex();
    let (l, d) = (model.config().latent_dim, model.config().actuation_delays);
    let n = st.len.min(settings.hold_states);
    let idx: Vec<usize> = (0..n).collect();
    let std = latent_std(model, st, &idx)?;
    let truth = st.frames[..n * st.frame_len].to_vec();
    let (z0, _) = model.encode(st.images(0, n, &device))?;
    let start_img = to_vec(model.decode(z0.clone()));
    let u = st.inputs(0, n, 1, &device);
    // Delay-stacked constant input: the same pressure in every slot.
    let u = if d > 1 { Tensor::cat(vec![u; d], 1) } else { u };
    let (mut z, mut zd) = (z0.clone(), z0.zeros_like());
    for _ in 0..settings.hold_steps {
        let (zn, zdn) = model.step(z, zd, u.clone())?;
        z = zn;
        zd = zdn;
    }
    let end_img = to_vec(model.decode(z.clone()));
    let dz = to_vec(z - z0);
    let drift = (dz.iter().map(|v| (*v as f64).powi(2)).sum::<f64>() / (n * l) as f64).sqrt() / std;
    Ok(Hold {
        states: n,
        drift,
        image_mse: mean_sq(&end_img, &truth),
        image_mse_start: mean_sq(&start_img, &truth),
        latent_std: std,
    })
}

//! Target states designed the live simulator's way (Sec. V-A): start a model at its encoded
//! rest observation, drive it with a pressure sequence, and "save state" at given steps. The
//! saved state is exactly what the browser app's save-state button stores (the authors'
//! `obs_decoded`, `prev_decoded = decode(z - dt z_dot)`, `next_decoded = decode(step(z,
//! z_dot, u))`, `z`, `z_dot`, `u`), so the page and `scr design` make the same targets.

use burn::prelude::*;

use super::EvaluationError;
use crate::control::REST_PRESSURE;
use crate::control::targets::SavedState;
use crate::model::LatentModel;
use crate::model::params::tensor;

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default()
}

/// Rounds pixels to `1 / 1000` (files stay a third of the size; the MSE this adds is below
/// 1e-6) and clamps them to `[0, 1]`, as the app does for saved states.
fn pixels(v: Vec<f32>) -> Vec<f32> {
    v.into_iter()
        .map(|x| (x.clamp(0.0, 1.0) * 1000.0).round() / 1000.0)
        .collect()
}

/// Runs `model` from its encoded `rest_image` (zero velocity, rest pressure in every delay
/// slot) under `pressures` (one row per step, bar) and saves the state after each step count in
/// `save_after` (increasing, each `1..=pressures.len()`). `name` is the model name stored in the
/// states.
pub fn design_states(
    model: &LatentModel,
    name: &str,
    rest_image: &[f32],
    pressures: &[Vec<f32>],
    save_after: &[usize],
) -> Result<Vec<SavedState>, EvaluationError> {
    let cfg = model.config();
    let (m, d, l) = (cfg.actuation_dim, cfg.actuation_delays.max(1), cfg.latent_dim);
    let side = cfg.resolution;
    if rest_image.len() != cfg.channels * side * side {
        return Err(EvaluationError::invalid(
            "rest image",
            format!(
                "{} pixels, the model expects {}x{side}x{side}",
                rest_image.len(),
                cfg.channels
            ),
        ));
    }
    if let Some(row) = pressures.iter().find(|r| r.len() != m) {
        return Err(EvaluationError::invalid(
            "pressures",
            format!("a row of {} pressures for a model of {m} inputs", row.len()),
        ));
    }
    let increasing = save_after.windows(2).all(|w| w[0] < w[1]);
    if !increasing
        || save_after.first().is_some_and(|&s| s == 0)
        || save_after.last().is_some_and(|&s| s > pressures.len())
    {
        return Err(EvaluationError::invalid(
            "save times",
            format!("steps {save_after:?} must increase within 1..={}", pressures.len()),
        ));
    }
    let device = Device::flex();
    let x = tensor(rest_image.to_vec(), [1, cfg.channels, side, side], &device);
    let (mut z, _) = model.encode(x)?;
    let mut z_dot = z.zeros_like();
    let mut history = vec![vec![REST_PRESSURE; m]; d];
    let mut out = Vec::with_capacity(save_after.len());
    let mut next_save = save_after.iter().peekable();
    for (i, p) in pressures.iter().enumerate() {
        if next_save.peek().is_none() {
            break;
        }
        history.remove(0);
        history.push(p.clone());
        let u: Vec<f32> = history.iter().flatten().copied().collect();
        (z, z_dot) = model.step(z, z_dot, tensor(u, [1, m * d], &device))?;
        if next_save.peek() == Some(&&(i + 1)) {
            next_save.next();
            out.push(save_state(model, name, &z, &z_dot, &history)?);
        }
    }
    if let Some(v) = out
        .iter()
        .flat_map(|s| s.z.iter().chain(&s.z_dot))
        .find(|v| !v.is_finite())
    {
        return Err(EvaluationError::invalid(
            "model",
            format!("the latent state became non-finite ({v}) under this schedule"),
        ));
    }
    debug_assert_eq!(out.first().map_or(l, |s| s.z.len()), l);
    Ok(out)
}

/// The saved state of `(z, z_dot)` with the input history `history` (oldest first).
fn save_state(
    model: &LatentModel,
    name: &str,
    z: &Tensor<2>,
    z_dot: &Tensor<2>,
    history: &[Vec<f32>],
) -> Result<SavedState, EvaluationError> {
    let cfg = model.config();
    let device = z.device();
    let now = to_vec(model.decode(z.clone()));
    let prev = to_vec(model.decode(z.clone() - z_dot.clone().mul_scalar(cfg.dt as f32)));
    let u: Vec<f32> = history.iter().flatten().copied().collect();
    let n = u.len();
    let (zn, _) = model.step(z.clone(), z_dot.clone(), tensor(u, [1, n], &device))?;
    let next = to_vec(model.decode(zn));
    Ok(SavedState {
        version: 1,
        model: name.to_owned(),
        shape: [cfg.channels, cfg.resolution, cfg.resolution],
        image: pixels(now),
        prev: pixels(prev),
        next: pixels(next),
        z: to_vec(z.clone()),
        z_dot: to_vec(z_dot.clone()),
        pressures: history.last().cloned().unwrap_or_default(),
    })
}

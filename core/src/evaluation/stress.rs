//! The simulation stress tests of Fig. 6: roll a model out from encoded observations under
//! pressure sequences and measure, over time, the image MSE of its decoded prediction to
//! reference frames.
//!
//! * (a) static holding: start at each static state, hold its pressure; reference: the
//!   initial observation;
//! * (b) a cosine ramp to pressures outside the training range, then hold; reference: the
//!   designed final state (and, beyond the paper, the twin's own frames under the same
//!   pressures);
//! * (c) cosine excitation inside the range, then release; reference: the rest observation.
//!
//! The caller builds the sequences and references; [`rollout_mse`] is the one engine.

use burn::prelude::*;

use super::EvaluationError;
use super::score::image_mse;
use crate::model::LatentModel;
use crate::model::params::tensor;

/// MSE over time of a batch of rollouts.
#[derive(Clone, Debug, PartialEq)]
pub struct MseCurve {
    /// Steps at which the prediction was decoded (`stride, 2 stride, ..`, and the last step).
    pub steps: Vec<usize>,
    /// Per reference kind, the MSE at each of `steps`, averaged over the batch.
    pub mse: Vec<Vec<f64>>,
    /// The decoded prediction of every batch item at the last step, `[0, 1]`.
    pub final_images: Vec<Vec<f32>>,
    /// Whether any latent turned non-finite (the curve is then cut where it did).
    pub diverged: bool,
}

/// Rolls `model` out from the encoded `starts` (images in `[0, 1]`, zero velocity) under
/// `inputs[b][t]` (pressures of step `t` for item `b`, all items the same length; every delay
/// slot starts at the first row), decodes every `stride` steps and scores each item against
/// `references(kind, b, step)` for each of `kinds` reference kinds (`None`: not scored).
pub fn rollout_mse<'a>(
    model: &LatentModel,
    starts: &[Vec<f32>],
    inputs: &[Vec<Vec<f32>>],
    stride: usize,
    kinds: usize,
    references: impl Fn(usize, usize, usize) -> Option<&'a [f32]>,
) -> Result<MseCurve, EvaluationError> {
    let cfg = model.config();
    let (m, d) = (cfg.actuation_dim, cfg.actuation_delays.max(1));
    let per = cfg.channels * cfg.resolution * cfg.resolution;
    let b = starts.len();
    let steps = inputs.first().map_or(0, Vec::len);
    if b == 0 || inputs.len() != b || steps == 0 || stride == 0 {
        return Err(EvaluationError::invalid(
            "rollout",
            format!(
                "{b} start images, {} input sequences of {steps} steps, stride {stride}",
                inputs.len()
            ),
        ));
    }
    if let Some(s) = starts.iter().find(|s| s.len() != per) {
        return Err(EvaluationError::invalid(
            "start image",
            format!("{} pixels, the model expects {per}", s.len()),
        ));
    }
    if inputs
        .iter()
        .any(|seq| seq.len() != steps || seq.iter().any(|r| r.len() != m))
    {
        return Err(EvaluationError::invalid(
            "inputs",
            format!("every sequence must have {steps} rows of {m} pressures"),
        ));
    }
    let device = Device::flex();
    let shape = [b, cfg.channels, cfg.resolution, cfg.resolution];
    let (mut z, _) = model.encode(tensor(starts.concat(), shape, &device))?;
    let mut z_dot = z.zeros_like();
    // Delay slots, oldest first, per item.
    let mut history: Vec<Vec<Vec<f32>>> = inputs.iter().map(|s| vec![s[0].clone(); d]).collect();
    let mut curve = MseCurve {
        steps: Vec::new(),
        mse: vec![Vec::new(); kinds],
        final_images: Vec::new(),
        diverged: false,
    };
    for t in 0..steps {
        for (h, seq) in history.iter_mut().zip(inputs) {
            h.remove(0);
            h.push(seq[t].clone());
        }
        let u: Vec<f32> = history.iter().flatten().flatten().copied().collect();
        (z, z_dot) = model.step(z, z_dot, tensor(u, [b, m * d], &device))?;
        let step = t + 1;
        if step % stride != 0 && step != steps {
            continue;
        }
        let decoded = model
            .decode(z.clone())
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .unwrap_or_default();
        if decoded.iter().any(|v| !v.is_finite()) {
            curve.diverged = true;
            break;
        }
        curve.steps.push(step);
        for (kind, series) in curve.mse.iter_mut().enumerate() {
            let scored: Vec<f64> = (0..b)
                .filter_map(|i| references(kind, i, step).map(|r| image_mse(&decoded[i * per..(i + 1) * per], r)))
                .collect();
            series.push(if scored.is_empty() {
                f64::NAN
            } else {
                scored.iter().sum::<f64>() / scored.len() as f64
            });
        }
        curve.final_images = decoded
            .chunks(per)
            .map(|c| c.iter().map(|v| v.clamp(0.0, 1.0)).collect())
            .collect();
    }
    Ok(curve)
}

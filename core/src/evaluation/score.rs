//! The scoring rules of Sec. V-B and of the ablation (Sec. V-C).
//!
//! * **Image MSE** of an executed plan: the mean pixel MSE (images in `[0, 1]`) between the
//!   camera frame after step `j` and the target due at `j`, over the plan's evaluation pairs
//!   ([`crate::control::Plan::evaluation`]): every waypoint except the initial one for dynamic
//!   plans, every observation after a setpoint segment's first for setpoints.
//! * **Tip error**: the same pairs, the distance between the executed and the target's true
//!   tip position, in mm, where both are known (setpoints from a recording of the twin).
//! * **Pressure MAE**: the planned pressures held at the end of a setpoint segment against the
//!   pressures that produced the target, in kPa (the ablation's indicator).

use super::EvaluationError;
use crate::control::{Plan, evaluation_mse};

/// The score of one executed plan.
#[derive(Clone, Debug, PartialEq)]
pub struct ControlScore {
    /// Mean image MSE over the evaluation pairs.
    pub image_mse: f64,
    /// Evaluation pairs scored.
    pub frames: usize,
    /// Mean tip-position error, mm, over the pairs whose target has a true tip.
    pub tip_error_mm: Option<f64>,
}

/// True tip positions for the tip error, m.
#[derive(Clone, Copy, Debug)]
pub struct Tips<'a> {
    /// The executed tip after each step (index as the frames).
    pub run: &'a [[f64; 2]],
    /// Each target's true tip, where known.
    pub targets: &'a [Option<[f64; 2]>],
    /// The rest tip, where known.
    pub rest: Option<[f64; 2]>,
}

/// Scores an executed plan. `frames[j]` is the uint8 camera frame after step `j` (frame 0
/// before the first step); `targets[k]` target `k`'s image in `[0, 1]`, `rest` the rest image.
/// With `tips`, the tip error is scored too.
pub fn score_execution(
    plan: &Plan,
    targets: &[Vec<f32>],
    rest: &[f32],
    frames: &[Vec<u8>],
    tips: Option<Tips<'_>>,
) -> Result<ControlScore, EvaluationError> {
    if let Some(&(j, _)) = plan.evaluation.iter().find(|(j, _)| *j >= frames.len()) {
        return Err(EvaluationError::invalid(
            "frames",
            format!(
                "the plan scores the frame after step {j}, the run has {} frames (stopped early?)",
                frames.len()
            ),
        ));
    }
    let image_mse = evaluation_mse(plan, targets, rest, |j| frames.get(j).map(Vec::as_slice))?
        .ok_or_else(|| EvaluationError::invalid("plan", "the plan has no evaluation steps"))?;
    let tip_error_mm = tips.and_then(
        |Tips {
             run,
             targets: truth,
             rest: rest_tip,
         }| {
            let errors: Vec<f64> = plan
                .evaluation
                .iter()
                .filter_map(|&(j, k)| {
                    let want = match k {
                        Some(k) => truth.get(k).copied().flatten(),
                        None => rest_tip,
                    }?;
                    let got = run.get(j)?;
                    Some(1e3 * (got[0] - want[0]).hypot(got[1] - want[1]))
                })
                .collect();
            (!errors.is_empty()).then(|| errors.iter().sum::<f64>() / errors.len() as f64)
        },
    );
    Ok(ControlScore {
        image_mse,
        frames: plan.evaluation.len(),
        tip_error_mm,
    })
}

/// Mean absolute difference of two pressure vectors (bar), in kPa.
pub fn pressure_mae_kpa(planned: &[f32], truth: &[f32]) -> Result<f64, EvaluationError> {
    if planned.len() != truth.len() || planned.is_empty() {
        return Err(EvaluationError::invalid(
            "pressures",
            format!("{} planned pressures against {} recorded", planned.len(), truth.len()),
        ));
    }
    Ok(100.0
        * planned
            .iter()
            .zip(truth)
            .map(|(a, b)| (*a as f64 - *b as f64).abs())
            .sum::<f64>()
        / planned.len() as f64)
}

/// Mean pixel MSE of a uint8 frame (`/255`) against an image in `[0, 1]`.
pub fn frame_mse(frame: &[u8], image: &[f32]) -> f64 {
    frame
        .iter()
        .zip(image)
        .map(|(&a, &b)| (a as f64 / 255.0 - b as f64).powi(2))
        .sum::<f64>()
        / frame.len().max(1) as f64
}

/// Mean pixel MSE of two images in `[0, 1]`.
pub fn image_mse(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - *y as f64).powi(2))
        .sum::<f64>()
        / a.len().max(1) as f64
}

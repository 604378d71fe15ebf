//! The static set: one settled configuration per step of a step-excitation recording,
//! derived exactly as the authors do.
//!
//! For setpoint indices `offset, offset + spacing, ...` (below N; the authors use
//! `arange(1782, N, 900)` for the two-segment robot) take the `window` frames before the
//! index. The saved pressure is the window's mean pressure; the saved image is the frame of
//! the window closest (mean squared error, first on ties) to the window's mean image.

use super::recording::{DataError, Recording};

/// Where the setpoints are and how long the averaging window is (in frames).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct StaticSetParams {
    /// First setpoint index.
    pub offset: usize,
    /// Frames between setpoints.
    pub spacing: usize,
    /// Frames averaged before each setpoint.
    pub window: usize,
}

impl StaticSetParams {
    /// The authors' values for data of step `dt` (s): the same times (35.64 s, then every
    /// 18 s, a 1 s window), in frames of that rate.
    pub fn at(dt: f64) -> Self {
        let d = Self::default();
        let frames = |n: usize| ((n as f64 * crate::data::SCR_MATCH2_DT / dt).round() as usize).max(1);
        Self {
            offset: frames(d.offset),
            spacing: frames(d.spacing),
            window: frames(d.window),
        }
    }
}

impl Default for StaticSetParams {
    /// The authors' two-segment values: `arange(1782, N, 900)`, 50-frame window.
    fn default() -> Self {
        Self {
            offset: 1782,
            spacing: 900,
            window: 50,
        }
    }
}

/// Setpoint indices and, for each, the chosen frame index.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StaticSelection {
    /// Setpoint indices `offset + k spacing`.
    pub setpoints: Vec<usize>,
    /// Chosen frame (absolute index) per setpoint.
    pub frames: Vec<usize>,
}

/// Derives the static set from a step recording. The result has frames and mean pressures
/// only (no time base), like the authors' `*_static_processed.npz`.
pub fn derive_static_set(
    steps: &Recording,
    params: StaticSetParams,
) -> Result<(Recording, StaticSelection), DataError> {
    if params.spacing == 0 {
        return Err(DataError::InvalidArgument {
            name: "spacing",
            why: "must be > 0".into(),
        });
    }
    if params.window == 0 || params.window > params.offset {
        return Err(DataError::InvalidArgument {
            name: "window",
            why: format!("must be in 1..={} (the offset)", params.offset),
        });
    }
    let n = steps.len();
    let setpoints: Vec<usize> = (params.offset..n).step_by(params.spacing).collect();
    if setpoints.is_empty() {
        return Err(DataError::TooShort(format!(
            "{n} frames, but the first setpoint is at frame {}",
            params.offset
        )));
    }
    let k = steps.actuation_dim;
    let pix = steps.frames.frame_len();
    let mut chosen = Vec::with_capacity(setpoints.len());
    let mut pressure = Vec::with_capacity(setpoints.len() * k);
    let mut mean_img = vec![0.0f64; pix];
    for &idx in &setpoints {
        let start = idx - params.window;
        for c in 0..k {
            let sum: f64 = (start..idx).map(|i| steps.pressure_at(i)[c]).sum();
            pressure.push(sum / params.window as f64);
        }
        mean_img.iter_mut().for_each(|v| *v = 0.0);
        let frames: Vec<Vec<f64>> = (start..idx).map(|i| steps.frames.frame_raw_f64(i)).collect();
        for f in &frames {
            for (m, v) in mean_img.iter_mut().zip(f) {
                *m += v;
            }
        }
        mean_img.iter_mut().for_each(|v| *v /= params.window as f64);
        let mut best = (f64::INFINITY, 0);
        for (j, f) in frames.iter().enumerate() {
            let mse = f.iter().zip(&mean_img).map(|(a, b)| (a - b) * (a - b)).sum::<f64>() / pix as f64;
            if mse < best.0 {
                best = (mse, j);
            }
        }
        chosen.push(start + best.1);
    }
    let mut rec = Recording::new(steps.frames.select(&chosen), k, pressure)?;
    rec.dt = steps.dt;
    rec.layout = steps.layout;
    Ok((
        rec,
        StaticSelection {
            setpoints,
            frames: chosen,
        },
    ))
}

//! How fast the robot moves against a learned model: the speed `r` at which the model,
//! driven by a recording's measured pressures, best predicts the recording's frames.
//!
//! Why: a model can be right about where a pressure takes the robot and wrong about how fast
//! it gets there. Plans through the pressure controller are timed to the model's speed (issue
//! 16: the VON, the oscillator and both Koopman models run 3-6 % fast for the motions such
//! plans make, and their plans then arrive early). The speed is measured the way `scr
//! identify-actuator` measures the controller: from recordings of the robot (best, a bridge's
//! recordings of a few plans' runs, whose motions the plans will make again), never from the
//! targets a plan is scored on. It is a property of a model and a robot together, so it
//! lives beside the model, not in it ([`crate::control::FlatDynamics::time_scaled`] plans
//! with it).
//!
//! The fit: from evenly spaced windows of the recording (each start frame encoded with its
//! JVP velocity, as the multi-step MSE of [`super::eval`]), roll the model out at each
//! candidate speed on the recorded pressures, decode every step and average the image MSE over
//! the horizon; the best grid speed, refined by the vertex of the parabola through it and its
//! neighbours (kept within them).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::TrainError;
use super::data::Dataset;
use super::eval::{multi_step_errors, window_starts};
use crate::model::LatentModel;

/// Settings of a speed fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpeedFitSettings {
    /// Candidate speeds, increasing (each in `[0.25, 4]`) (default: 0.70 to 1.30 in steps of 0.05).
    pub speeds: Vec<f64>,
    /// Steps per window (50: 1 s, long enough for a step response to settle) (default: 50).
    pub horizon: usize,
    /// Windows (at most), evenly spaced over the range (default: 100).
    pub windows: usize,
}

impl Default for SpeedFitSettings {
    fn default() -> Self {
        Self {
            speeds: (0..13).map(|i| 0.7 + 0.05 * i as f64).collect(),
            horizon: 50,
            windows: 100,
        }
    }
}

impl SpeedFitSettings {
    /// Checks the settings, naming the one that is wrong.
    pub fn validate(&self) -> Result<(), TrainError> {
        if self.speeds.is_empty() {
            return Err(TrainError::Config(
                "speed fit: speeds: needs at least one candidate".into(),
            ));
        }
        if let Some(r) = self.speeds.iter().find(|r| !is_usable_speed(**r)) {
            return Err(TrainError::Config(format!(
                "speed fit: speeds: {r} must be a speed in [0.25, 4]"
            )));
        }
        if !self.speeds.windows(2).all(|w| w[0] < w[1]) {
            return Err(TrainError::Config(format!(
                "speed fit: speeds: {:?} must increase",
                self.speeds
            )));
        }
        if self.horizon == 0 || self.windows == 0 {
            return Err(TrainError::Config(format!(
                "speed fit: horizon ({}) and windows ({}) must be at least 1",
                self.horizon, self.windows
            )));
        }
        Ok(())
    }
}

/// The result of a speed fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpeedFit {
    /// The fitted speed (1: the model as learned).
    pub speed: f64,
    /// `(speed, mean image MSE over the horizon)` per candidate.
    pub table: Vec<(f64, f64)>,
    /// Windows used.
    pub windows: usize,
    /// Steps per window.
    pub horizon: usize,
    /// The digest of the model file fitted ([`crate::model::file::digest`]): a speed is a property of
    /// those weights, so a retrained model's file does not match. `None` in files written
    /// before it was recorded (then nothing is checked).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
}

impl SpeedFit {
    /// The mean image MSE at the model's own speed, if 1 was a candidate.
    pub fn at_one(&self) -> Option<f64> {
        self.table.iter().find(|(r, _)| *r == 1.0).map(|x| x.1)
    }
}

/// Format version of a speeds file ([`ModelSpeeds`]).
pub const SPEEDS_VERSION: u32 = 1;

/// Whether `r` is a speed the planner takes (finite, in `[0.25, 4]`): the one rule for the fit's
/// candidates, a speeds file and the speeds a bridge sends the page.
pub fn is_usable_speed(r: f64) -> bool {
    r.is_finite() && (0.25..=4.0).contains(&r)
}

/// A speeds file (`scr fit-speed`): per model name, the speed fitted on one recording, which
/// `scr evaluate control --model-speeds` and `scr plan --model-speeds` plan with.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSpeeds {
    /// Format version ([`SPEEDS_VERSION`]).
    pub version: u32,
    /// The recordings the speeds were fitted on (their paths, joined by ", ").
    pub recording: String,
    /// Per model name (the model file's stem), its fit.
    pub models: BTreeMap<String, SpeedFit>,
}

impl ModelSpeeds {
    /// Reads a speeds file, checking the version and that every speed is usable.
    pub fn from_json(text: &str) -> Result<Self, TrainError> {
        let s: Self = serde_json::from_str(text).map_err(|e| TrainError::Config(format!("speeds file: {e}")))?;
        if s.version != SPEEDS_VERSION {
            return Err(TrainError::Config(format!(
                "speeds file: version {} (this program reads version {SPEEDS_VERSION})",
                s.version
            )));
        }
        for (name, fit) in &s.models {
            if !is_usable_speed(fit.speed) {
                return Err(TrainError::Config(format!(
                    "speeds file: models.{name}.speed: {} must be a speed in [0.25, 4]",
                    fit.speed
                )));
            }
        }
        Ok(s)
    }

    /// The file's text.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// The speed of model `name` whose file has `digest` ([`crate::model::file::digest`]): `Ok(None)` where
    /// the file has no fit for it, an error saying both digests where the fit was made for
    /// another model file (retrained since: fit again). A fit without a digest is taken.
    pub fn speed_of_file(&self, name: &str, digest: &str) -> Result<Option<f64>, String> {
        let Some(fit) = self.models.get(name) else {
            return Ok(None);
        };
        match &fit.model {
            Some(fitted) if fitted != digest => Err(format!(
                "the speed of `{name}` was fitted for another model file ({fitted}; this one: {digest}): fit it again with scr fit-speed"
            )),
            _ => Ok(Some(fit.speed)),
        }
    }
}

/// Fits the speed of `model` against frames `range` of `data` (see the module docs);
/// `progress` is called after each candidate speed with it.
pub fn fit_speed(
    model: &LatentModel,
    data: &Dataset,
    range: std::ops::Range<usize>,
    settings: &SpeedFitSettings,
    progress: &mut dyn FnMut(f64),
) -> Result<SpeedFit, TrainError> {
    fit_speed_on(model, &[(data, range)], settings, progress)
}

/// [`fit_speed`] over several recordings (e.g. a bridge's recordings of a few plans' runs):
/// the windows are shared out evenly among them (at least one each) and the image MSE of a
/// candidate is the mean over all windows.
pub fn fit_speed_on(
    model: &LatentModel,
    parts: &[(&Dataset, std::ops::Range<usize>)],
    settings: &SpeedFitSettings,
    progress: &mut dyn FnMut(f64),
) -> Result<SpeedFit, TrainError> {
    settings.validate()?;
    let h = settings.horizon;
    if parts.is_empty() {
        return Err(TrainError::Data("the speed fit needs at least one recording".into()));
    }
    let mut starts = Vec::with_capacity(parts.len());
    for (k, (data, range)) in parts.iter().enumerate() {
        if range.end > data.len || range.len() < h + 3 {
            return Err(TrainError::Data(format!(
                "the speed fit needs more than {} frames of each recording; recording {} has {} in {range:?}",
                h + 2,
                k + 1,
                range.end.min(data.len).saturating_sub(range.start)
            )));
        }
        starts.push(window_starts(range, h, (settings.windows / parts.len()).max(1)));
    }
    let windows: usize = starts.iter().map(Vec::len).sum();
    let mut table = Vec::with_capacity(settings.speeds.len());
    for &r in &settings.speeds {
        let mut sum = 0.0;
        for ((data, _), st) in parts.iter().zip(&starts) {
            let (per_step, _) = multi_step_errors(model, data, st, h, r)?;
            // Mean over the horizon, weighted by this recording's windows.
            sum += per_step.iter().sum::<f64>() / h as f64 * st.len() as f64;
        }
        let mse = sum / windows as f64;
        if !mse.is_finite() {
            return Err(TrainError::Data(format!(
                "the model at {r} times its speed gives a non-finite image MSE"
            )));
        }
        table.push((r, mse));
        progress(r);
    }
    Ok(SpeedFit {
        speed: refine(&table),
        table,
        windows,
        horizon: h,
        model: None,
    })
}

/// The best candidate of `table` (ties: the one nearest 1), moved to the vertex of the parabola through it and its two
/// neighbours when it has both and the parabola opens upwards (clamped to the neighbours, so a
/// flat or noisy table never extrapolates).
fn refine(table: &[(f64, f64)]) -> f64 {
    // Ties go to the speed nearest the model's own.
    let key = |i: usize| (table[i].1, (table[i].0 - 1.0).abs());
    let Some(i) = (0..table.len()).min_by(|&a, &b| key(a).partial_cmp(&key(b)).unwrap_or(std::cmp::Ordering::Equal))
    else {
        return 1.0;
    };
    if i == 0 || i + 1 == table.len() {
        return table[i].0;
    }
    let ((x0, y0), (x1, y1), (x2, y2)) = (table[i - 1], table[i], table[i + 1]);
    // Vertex of the interpolating parabola (divided differences).
    let d01 = (y1 - y0) / (x1 - x0);
    let d12 = (y2 - y1) / (x2 - x1);
    let curvature = (d12 - d01) / (x2 - x0);
    if curvature <= 0.0 || !curvature.is_finite() {
        return x1;
    }
    // p(x) = y0 + d01 (x - x0) + c (x - x0)(x - x1), p'(x) = 0.
    let vertex = (x0 + x1) / 2.0 - d01 / (2.0 * curvature);
    vertex.clamp(x0, x2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::file::digest as model_digest;

    #[test]
    fn the_refinement_finds_the_vertex_of_a_parabola() {
        // y = (x - 0.93)^2 + 1 sampled on the default grid: the vertex is exact.
        let table: Vec<(f64, f64)> = SpeedFitSettings::default()
            .speeds
            .iter()
            .map(|&x| (x, (x - 0.93f64).powi(2) + 1.0))
            .collect();
        assert!((refine(&table) - 0.93).abs() < 1e-9, "{}", refine(&table));
    }

    #[test]
    fn the_refinement_keeps_an_edge_and_never_leaves_the_neighbours() {
        let rising: Vec<(f64, f64)> = [0.9, 1.0, 1.1].iter().map(|&x| (x, x)).collect();
        assert_eq!(refine(&rising), 0.9);
        let symmetric: Vec<(f64, f64)> = [0.9, 1.0, 1.1]
            .iter()
            .map(|&x| (x, if x == 1.0 { 0.5 } else { 1.0 }))
            .collect();
        assert!((refine(&symmetric) - 1.0).abs() < 1e-12);
        let flat: Vec<(f64, f64)> = [0.9, 1.0, 1.1].iter().map(|&x| (x, 1.0)).collect();
        assert_eq!(refine(&flat), 1.0);
    }

    #[test]
    fn a_speeds_file_round_trips_and_bad_ones_are_named() {
        let fit = SpeedFit {
            speed: 0.9,
            table: vec![(0.9, 1e-3), (1.0, 2e-3)],
            windows: 3,
            horizon: 50,
            model: Some(model_digest(b"weights")),
        };
        let file = ModelSpeeds {
            version: SPEEDS_VERSION,
            recording: "r.npz".into(),
            models: [("von".to_string(), fit)].into(),
        };
        let back = ModelSpeeds::from_json(&file.to_json()).unwrap();
        assert_eq!(back, file);
        // The fit belongs to the file it was made for.
        assert_eq!(back.speed_of_file("von", &model_digest(b"weights")), Ok(Some(0.9)));
        assert_eq!(back.speed_of_file("mlp", &model_digest(b"weights")), Ok(None));
        let e = back.speed_of_file("von", &model_digest(b"retrained")).unwrap_err();
        assert!(
            e.contains("7 bytes") && e.contains("9 bytes") && e.contains("fit it again"),
            "{e}"
        );
        let mut legacy = back.clone();
        legacy.models.get_mut("von").unwrap().model = None;
        assert_eq!(
            legacy.speed_of_file("von", "anything"),
            Ok(Some(0.9)),
            "a file from before digests"
        );
        assert_eq!(
            model_digest(b"weights"),
            format!("7 bytes, crc32 {:08x}", crc32fast::hash(b"weights"))
        );
        let wrong = file.to_json().replace("\"version\": 1", "\"version\": 7");
        assert!(
            ModelSpeeds::from_json(&wrong)
                .unwrap_err()
                .to_string()
                .contains("version 7")
        );
        let wrong = file.to_json().replace("\"speed\": 0.9", "\"speed\": -1.0");
        assert!(
            ModelSpeeds::from_json(&wrong)
                .unwrap_err()
                .to_string()
                .contains("models.von.speed")
        );
        let wrong = file.to_json().replace("\"recording\"", "\"recordin\"");
        assert!(
            ModelSpeeds::from_json(&wrong)
                .unwrap_err()
                .to_string()
                .contains("recordin")
        );
    }

    #[test]
    fn bad_settings_are_named() {
        let bad = SpeedFitSettings {
            speeds: vec![1.0, 0.9],
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("must increase"));
        let bad = SpeedFitSettings {
            speeds: vec![f64::NAN],
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("speeds"));
    }
}

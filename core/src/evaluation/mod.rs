//! The paper's evaluation (Sec. V of the control paper), the parts that need no files:
//!
//! * [`schedule`]: pressure schedules (keyframes with linear or cosine interpolation, cosine
//!   ramps and excitations) and their seeded random generators;
//! * [`design`]: target states made the live simulator's way, by running a model under a
//!   schedule and saving its state ("save state") at given times;
//! * [`score`]: the scoring rules: image MSE of executed frames at a plan's evaluation steps,
//!   tip-position error where the truth is known, pressure MAE of planned setpoints;
//! * [`stress`]: the simulation stress tests of Fig. 6 (rollouts under a pressure sequence,
//!   image MSE to reference frames over time).
//!
//! The `scr evaluate` command runs these over target sets, models and a rig and writes the
//! report; nothing here exists in the authors' code (the authors' public code has no evaluation code).

pub mod design;
pub mod schedule;
pub mod score;
pub mod stress;

use crate::control::ControlError;
use crate::model::ModelError;

/// Why an evaluation step failed.
#[derive(Debug, thiserror::Error)]
pub enum EvaluationError {
    /// An input is invalid.
    #[error("invalid `{field}`: {why}")]
    Invalid {
        /// What was wrong (a field or argument name).
        field: String,
        /// What the value should have been.
        why: String,
    },
    /// The model refused an input.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// Planning failed.
    #[error(transparent)]
    Control(#[from] ControlError),
}

impl EvaluationError {
    pub(crate) fn invalid(field: &str, why: impl Into<String>) -> Self {
        Self::Invalid {
            field: field.into(),
            why: why.into(),
        }
    }
}

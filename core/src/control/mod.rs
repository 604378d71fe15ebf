//! Optimal control in latent space (single shooting), as in the control paper, open loop, and
//! closed loop on top of it.
//!
//! * [`flat`]: the trained dynamics exported to plain arrays with an exact hand-derived adjoint;
//! * [`rollout`]: a preallocated rollout over the horizon and its gradient;
//! * [`problem`]: targets, waypoints and assignment, weights, the paper's six presets;
//! * [`optimize`]: the cost terms and Adam with step decay on `u = u_max sigmoid(raw)`;
//! * [`targets`]: latent targets from observations, saved states and drawings;
//! * [`mpc`]: closed-loop tracking of a running plan from camera frames (receding horizon,
//!   offset-free observer), sending the plan's new tail as `amend`s;
//! * [`plan`]: setpoint chaining with a return to rest, dynamic references
//!   `[rest, targets..., rest]`, and the versioned plan format.

pub mod adam;
pub mod flat;
pub mod lead;
pub mod mpc;
pub mod optimize;
pub mod plan;
pub mod problem;
pub mod rollout;
pub mod targets;

pub use flat::{FlatDynamics, Real};
pub use optimize::CostTerms;
pub use plan::{PLAN_VERSION, Plan, PlanRequest, evaluation_mse, make_plan, pairs_mse};
pub use problem::{Assignment, CONTROL_PRESETS, ControlSettings, LatentTarget, Weights};
pub use rollout::Rollout;

/// The step of the models, the plans and the rig, s (50 Hz).
pub const DT: f64 = 0.02;

/// The rest (vented) pressure of every chamber, bar: what the authors' recordings read at
/// rest, the plans' fixed first input and the bridge's rest setpoint.
pub const REST_PRESSURE: f32 = 0.001;

/// Why a plan could not be made.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum ControlError {
    /// A field of the request is invalid.
    #[error("invalid `{field}`: {why}")]
    Invalid {
        /// The request field or setting that is wrong (e.g. `targets[2]`).
        field: String,
        /// What is wrong.
        why: String,
    },
    /// The optimisation produced a non-finite cost.
    #[error("the optimisation diverged (non-finite cost) at iteration {iteration}")]
    Diverged {
        /// Zero-based optimiser iteration at which the cost was first non-finite.
        iteration: usize,
    },
    /// Cancelled by the caller.
    #[error("cancelled")]
    Cancelled,
    /// The model could not be exported.
    #[error(transparent)]
    Model(#[from] crate::model::ModelError),
}

//! Open-loop optimal control in latent space (single shooting), as in the control paper.
//!
//! So far: the trained dynamics exported to flat arrays with an exact hand-derived adjoint
//! ([`flat`]) and a preallocated rollout with its gradient ([`rollout`]). The cost terms,
//! targets, presets and the optimiser build on these.

pub mod flat;
pub mod rollout;

pub use flat::{FlatDynamics, Real};
pub use rollout::Rollout;

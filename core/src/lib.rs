//! `scr-core`: the physics twin of the two-segment soft continuum robot, the recording
//! formats, the latent models, training, control (optionally through an identified model of
//! the rig's pressure controller, [`actuator`]), the target library and the paper's
//! evaluation (scoring rules, target design and stress tests).
//!
//! The crate does no file or network I/O and spawns no threads, so it runs unchanged in the
//! browser (`wasm32-unknown-unknown`), in the CLI and in the bridge.
//!
//! Units: pressures in bar, time in s, lengths in m; images are uint8 on disk and f32 in
//! `[0, 1]` in models, row 0 at the top (the robot's base). Frame shape, channels and rate come from the data
//! ([`data::DataFormat`]): the twin's are gray 32x32 at 50 Hz, the authors' real-robot models'
//! RGB 32x32 at 60 Hz.

#![warn(missing_docs)]

pub mod actuator;
pub mod control;
pub mod data;
pub mod evaluation;
pub mod library;
pub(crate) mod linalg;
pub mod model;
pub mod model_rig;
pub mod protocol;
pub mod query;
pub mod train;
pub mod twin;

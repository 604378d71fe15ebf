//! The `scr` command line as a library, so that end-to-end tests can reuse its file handling.

pub mod cli;
pub mod design;
pub mod evaluate;
pub mod fit_speed;
pub mod fsio;
pub mod help;
pub mod identify;
pub mod inputs;
pub mod models;
pub mod plan;
pub mod plot;
pub mod record;
pub mod rig_spec;
pub mod score;
pub mod stability;
pub mod stabilize;
pub mod torch;
pub mod track;
pub mod train;
pub mod twin_config;

//! Training the latent models with the control paper's complete method.
//!
//! * [`config`]: the training settings, the paper's presets, its ablations and a CPU profile;
//! * [`data`]: recordings checked against the model and cut into batches of consecutive
//!   frames with observation velocities;
//! * [`loss`]: every loss term of the paper, returned separately;
//! * `lanes`: a step's loss spread over several autodiff graphs that run at once (both
//!   cores of a 2-core CPU);
//! * [`trainer`]: AdamW with the paper's parameter groups, warmup, step decay, global
//!   gradient clipping, seeded noise, and checkpoints that resume exactly;
//! * [`eval`]: multi-step image MSE, the static-hold drift test and the latent std;
//! * [`stability`]: the ten-minute rest hold and the return from slider excursions;
//! * [`stabilize`]: a fine-tune of the dynamics that holds rest and returns to it;
//! * [`speed`]: how fast the robot of a recording moves against the model.
//!
//! The crate does no I/O: checkpoints and models are bytes; the CLI writes them.
//!
//! ```no_run
//! use burn::prelude::*;
//! use scr_core::data::Recording;
//! use scr_core::train::{Dataset, TrainConfig, Trainer};
//! # let bytes: Vec<u8> = vec![];
//! let rec = Recording::from_npz(&bytes).unwrap();
//! let (cfg, model_cfg) = TrainConfig::preset("von@tiny").unwrap();
//! let data = Dataset::new(&rec, &model_cfg, "smooth.npz").unwrap();
//! let device = Device::flex().autodiff();
//! let mut trainer = Trainer::new(cfg, model_cfg, &device).unwrap();
//! let split = (data.len as f64 * 0.8) as usize;
//! while !trainer.finished() {
//!     let record = trainer.run_epoch(&data, 0..split, None, &device, &mut |_| {}).unwrap();
//!     println!("epoch {} loss {}", record.epoch, record.train.total);
//! }
//! ```

pub mod config;
pub mod data;
pub mod eval;
mod grads;
mod lanes;
pub mod loss;
pub mod speed;
pub mod stability;
pub mod stabilize;
pub mod trainer;

pub use config::{LossWeights, Profile, TRAIN_CONFIG_VERSION, TrainConfig, train_presets};
pub use data::{Batch, Dataset};
pub use eval::{EvalReport, EvalSettings, evaluate, latent_std, latent_std_of};
pub use loss::{LossValues, losses};
pub use speed::{ModelSpeeds, SPEEDS_VERSION, SpeedFit, SpeedFitSettings, fit_speed, fit_speed_on};
pub use stability::{ENVELOPE_STDS, StabilityReport, StabilitySettings, StabilityTrace, stability_probe};
pub use stabilize::{StabilizeConfig, StabilizeRecord, Stabilizer};
pub use trainer::{CHECKPOINT_VERSION, EpochRecord, StepInfo, Trainer};

use crate::model::ModelError;

/// Why training or evaluation cannot proceed.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum TrainError {
    /// A setting is invalid or unknown.
    #[error("training config: {0}")]
    Config(String),
    /// The data does not fit the model or the preset.
    #[error("training data: {0}")]
    Data(String),
    /// A checkpoint cannot be used.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// The model failed.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The loss became NaN or infinite.
    #[error("training diverged: loss {loss} at epoch {epoch}, step {step}")]
    Diverged {
        /// Zero-based epoch of the bad loss.
        epoch: usize,
        /// Global optimiser step of the bad loss.
        step: usize,
        /// The non-finite total loss.
        loss: f64,
    },
}

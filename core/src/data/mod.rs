//! Data formats: recordings in the authors' `.npz` layouts and the static set.
//!
//! Everything here works on bytes; opening files is the caller's job (the CLI, the bridge).

pub mod format;
pub mod npz;
pub mod recording;
pub mod scoring;
pub mod static_set;

pub use format::{DataFormat, FormatMismatch, FrameShape};
pub use npz::{Array, ArrayData, NpzError, NpzReader, NpzWriter};
pub use recording::{
    BAR_PER_ATM, Backbone, DataError, FrameData, Frames, Layout, RAL_DT, Recording, SCR_MATCH2_DT, read_frames,
};
pub use scoring::{PlanScoring, RunScoring, SCORING_RULE};
pub use static_set::{StaticSelection, StaticSetParams, derive_static_set};

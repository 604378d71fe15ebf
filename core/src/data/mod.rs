//! Data formats: recordings in the authors' `.npz` layouts and the static set.
//!
//! Everything here works on bytes; opening files is the caller's job (the CLI, the bridge).

pub mod npz;
pub mod recording;
pub mod static_set;

pub use npz::{Array, ArrayData, NpzError, NpzReader, NpzWriter};
pub use recording::{
    Backbone, DataError, FrameData, Frames, Layout, Recording, BAR_PER_ATM, RAL_DT, SCR_MATCH2_DT,
};
pub use static_set::{derive_static_set, StaticSelection, StaticSetParams};

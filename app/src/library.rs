//! The user's library (saved states, drawings, recorded frames, trajectories): the format and
//! its rules live in `scr_core::library` (the CLI writes target sets in it); the page keeps it
//! in `localStorage` under [`STORAGE_KEY`].

pub use scr_core::library::*;

/// The `localStorage` key.
pub const STORAGE_KEY: &str = "scr.library.v1";

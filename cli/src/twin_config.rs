//! `--twin-config FILE`: a twin variant (a partial TOML of `TwinConfig`, e.g. `[pressure]
//! time_constant = 0.16`) wherever the twin runs; without it, today's twin.

use std::path::Path;

use anyhow::Context;
use scr_core::twin::TwinConfig;

/// The twin of `--twin-config`, or the default twin.
pub fn load(path: Option<&Path>) -> anyhow::Result<TwinConfig> {
    let Some(path) = path else {
        return Ok(TwinConfig::default());
    };
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read the twin config {}", path.display()))?;
    TwinConfig::from_toml(&text).with_context(|| format!("--twin-config {}", path.display()))
}

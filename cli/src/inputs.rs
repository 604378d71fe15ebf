//! The files the commands read besides their own arguments: model files, target sets, speeds
//! files and controller models. Shared by `evaluate`, `plan`, `fit-speed` and `track`.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use burn::prelude::*;
use scr_core::control::CONTROL_PRESETS;
use scr_core::library::Library;
use scr_core::model::LatentModel;
use scr_core::train::ModelSpeeds;

use crate::fsio;

/// A model file, loaded or not (a file that does not load fails its cells, the rest go on).
pub struct NamedModel {
    /// File stem.
    pub name: String,
    /// The file.
    pub path: PathBuf,
    /// The model, or why it did not load.
    pub model: Result<LatentModel, String>,
    /// What the file holds (its length and CRC-32), to tell a retrained model from the one
    /// cached cells were made with.
    pub digest: String,
}

/// A target set (a library file with trajectories).
pub struct TargetSet {
    /// File stem.
    pub name: String,
    /// Its contents.
    pub library: Library,
}

/// The files of `paths`: a folder gives its files ending in `.ext` (sorted), a file itself;
/// a path that does not exist is refused, `what` naming it.
pub fn files_in(paths: &[PathBuf], ext: &str, what: &str) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut found: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("cannot list {}", p.display()))?
                .flatten()
                .map(|e| e.path())
                .filter(|f| f.extension().is_some_and(|e| e == ext))
                .collect();
            found.sort();
            out.extend(found);
        } else if p.exists() {
            out.push(p.clone());
        } else {
            bail!("{what} {} does not exist", p.display());
        }
    }
    Ok(out)
}

/// The model files of `paths` (folders give their `.scrmodel` files), each loaded.
pub fn load_models(paths: &[PathBuf]) -> anyhow::Result<Vec<NamedModel>> {
    let files = files_in(paths, "scrmodel", "model")?;
    let device = Device::flex();
    Ok(files
        .into_iter()
        .map(|path| {
            // Read once: the model and its digest come from the same bytes.
            let bytes = fsio::read(&path);
            let digest = bytes
                .as_ref()
                .map_or_else(|e| format!("unreadable: {e:#}"), |b| scr_core::model::file::digest(b));
            let model = bytes.map_err(|e| format!("{e:#}")).and_then(|b| {
                scr_core::model::file::load_model(&b, &device)
                    .map_err(|e| format!("cannot load model {}: {e}", path.display()))
            });
            NamedModel {
                name: crate::design::model_name(&path),
                model,
                digest,
                path,
            }
        })
        .collect())
}

/// The target sets of `paths` (folders give their `.json` files), in the paper's type order.
pub fn load_sets(paths: &[PathBuf]) -> anyhow::Result<Vec<TargetSet>> {
    let mut sets = Vec::new();
    for path in files_in(paths, "json", "target set")? {
        let text =
            std::fs::read_to_string(&path).with_context(|| format!("cannot read target set {}", path.display()))?;
        let library = Library::from_json(&text).map_err(|e| anyhow::anyhow!("target set {}: {e}", path.display()))?;
        if library.trajectories.is_empty() {
            bail!(
                "target set {} has no trajectories (make one with `scr design`)",
                path.display()
            );
        }
        sets.push(TargetSet {
            name: crate::design::model_name(&path),
            library,
        });
    }
    if sets.is_empty() {
        bail!("no target sets found in {paths:?}");
    }
    let order = |s: &TargetSet| {
        let preset = &s.library.trajectories[0].design.preset;
        CONTROL_PRESETS
            .iter()
            .position(|p| p == preset)
            .unwrap_or(CONTROL_PRESETS.len())
    };
    sets.sort_by_key(order);
    Ok(sets)
}

/// Reads a speeds file (`scr fit-speed --out`).
pub fn read_speeds(path: &Path) -> anyhow::Result<ModelSpeeds> {
    let text = String::from_utf8(fsio::read(path)?).with_context(|| format!("{} is not text", path.display()))?;
    ModelSpeeds::from_json(&text).with_context(|| format!("--model-speeds {}", path.display()))
}

/// The speed model `name` (its file's digest `digest`) plans with: the file's fit, else (with a
/// warning: no fit, or a fit for another model file) its learned speed.
pub fn speed_of(speeds: Option<&ModelSpeeds>, name: &str, digest: &str) -> f64 {
    let Some(s) = speeds else { return 1.0 };
    match s.speed_of_file(name, digest) {
        Ok(Some(r)) => r,
        Ok(None) => {
            tracing::warn!("the speeds file has no fit for model `{name}`: it plans at its learned speed (1.0)");
            1.0
        }
        Err(why) => {
            tracing::warn!("{why}; it plans at its learned speed (1.0)");
            1.0
        }
    }
}

/// Reads an actuator file for a rig of `channels` channels.
pub fn read_actuator(path: &std::path::Path, channels: usize) -> anyhow::Result<scr_core::actuator::ActuatorModel> {
    let text = String::from_utf8(fsio::read(path)?).with_context(|| format!("{} is not text", path.display()))?;
    scr_core::actuator::ActuatorModel::from_json(&text, channels)
        .with_context(|| format!("--actuator {}", path.display()))
}

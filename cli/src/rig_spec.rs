//! `--rig`: where plans run and recordings are made in-process: the physics twin, or a rig
//! made from a model (`model:FILE.scrmodel`, [`scr_core::model_rig`]: a learned model of a
//! robot, not the robot).

use std::path::{Path, PathBuf};

use anyhow::Context;
use burn::prelude::*;
use scr_core::model::LatentModel;
use scr_core::model_rig::ModelRigConfig;

/// A parsed `--rig`.
#[derive(Clone, Debug, PartialEq)]
pub enum RigSpec {
    /// The physics twin (the default).
    Twin,
    /// A rig made from the model file.
    Model(PathBuf),
}

impl std::str::FromStr for RigSpec {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s.split_once(':') {
            _ if s == "twin" => Ok(Self::Twin),
            Some(("model", file)) if !file.is_empty() => Ok(Self::Model(PathBuf::from(file))),
            _ => Err(format!(
                "the rig is `twin` or `model:FILE.scrmodel` (a rig made from a model), got `{s}`"
            )),
        }
    }
}

/// The plant model of `--rig model:FILE`, refused by name when the file is truncated, foreign
/// or has no rest frame.
pub fn load_plant(path: &Path) -> anyhow::Result<LatentModel> {
    let bytes = crate::fsio::read(path)?;
    let model = scr_core::model::file::load_model(&bytes, &Device::flex())
        .with_context(|| format!("--rig model:{}: cannot load the model", path.display()))?;
    if model.config().rest_frame.is_none() {
        anyhow::bail!(
            "--rig model:{}: the model carries no rest frame, so the rig would not know what the robot looks like at rest; add one with `scr import-torch --rest-from FRAMES.npz` (models trained by `scr train` carry one)",
            path.display()
        );
    }
    Ok(model)
}

/// The in-process rig of `spec`: the twin (a variant with `twin_config`) or a model rig
/// (`twin_config` then holds its pressure loop), seeded.
pub fn in_process(
    spec: &RigSpec,
    twin_config: Option<&Path>,
    seed: u64,
) -> anyhow::Result<Box<dyn crate::evaluate::runner::PlanRunner>> {
    use crate::evaluate::{model_rig::ModelRigRunner, runner::TwinRunner};
    Ok(match spec {
        RigSpec::Twin => Box::new(TwinRunner::new(crate::twin_config::load(twin_config)?, seed)),
        RigSpec::Model(path) => {
            let plant = load_plant(path)?;
            Box::new(ModelRigRunner::new(
                plant,
                &crate::design::model_name(path),
                model_rig_config(twin_config)?,
                seed,
            )?)
        }
    })
}

/// The model rig's settings of `--twin-config` (its `[pressure]` and `pixel_noise`), or the
/// defaults.
pub fn model_rig_config(path: Option<&Path>) -> anyhow::Result<ModelRigConfig> {
    let Some(path) = path else {
        return Ok(ModelRigConfig::default());
    };
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read the rig config {}", path.display()))?;
    ModelRigConfig::from_toml(&text).with_context(|| {
        format!(
            "--twin-config {} (with --rig model: a [pressure] section and pixel_noise)",
            path.display()
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rig_specs_parse_or_say_what_they_take() {
        assert_eq!("twin".parse::<RigSpec>().unwrap(), RigSpec::Twin);
        assert_eq!(
            "model:a/b.scrmodel".parse::<RigSpec>().unwrap(),
            RigSpec::Model("a/b.scrmodel".into())
        );
        for bad in ["model:", "serial", "modle:x"] {
            assert!(bad.parse::<RigSpec>().unwrap_err().contains("model:FILE"), "{bad}");
        }
    }
}

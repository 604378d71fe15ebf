//! The model file: a versioned config plus a burn record, in one file the browser can load.
//!
//! Layout (little endian):
//!
//! | bytes | content |
//! |---|---|
//! | 8 | magic `SCRMODEL` |
//! | 4 | file format version (u32, currently 2; version 1 is read too) |
//! | 4 | length `n` of the config (u32) |
//! | n | [`ModelConfig`] as JSON (it carries its own `version`) |
//! | rest | the parameters as a burn record (burn-store's burnpack format) |
//!
//! Version 2 names the parameters after the model's variant enums
//! (`decoder.Abcd.…`, `dynamics.Oscillator.damping.Full.…`, `….input_map.Mlp.…`); version 1
//! (the first file version) named them after optional fields (`abcd.…`,
//! `dynamics.oscillator.d_raw`, `….input_map.mlp.…`) and is renamed on load.
//!
//! Loading checks every part and reports which one is wrong: magic, version, truncation,
//! config fields, missing or mis-shaped tensors, and non-finite values.

use burn::prelude::*;
use burn::store::{BurnpackStore, KeyRemapper, ModuleSnapshot};
use burn::tensor::Bytes;

use super::{LatentModel, ModelConfig, ModelError};

const MAGIC: &[u8; 8] = b"SCRMODEL";
/// Current version of the container format.
pub const FILE_VERSION: u32 = 2;
/// The oldest version this build reads.
pub const OLDEST_FILE_VERSION: u32 = 1;

/// Version 1's parameter paths to version 2's, in order (regex, replacement).
const V1_PATHS: &[(&str, &str)] = &[
    (r"^deconv\.", "decoder.Deconv."),
    (r"^abcd\.", "decoder.Abcd."),
    (r"^dynamics\.koopman\.", "dynamics.Koopman."),
    (r"^dynamics\.mlp\.", "dynamics.Mlp."),
    (r"^dynamics\.oscillator\.d_raw$", "dynamics.Oscillator.damping.Full.raw"),
    (
        r"^dynamics\.oscillator\.d_ground$",
        "dynamics.Oscillator.damping.Full.ground",
    ),
    (
        r"^dynamics\.oscillator\.d_scale$",
        "dynamics.Oscillator.damping.Full.scale",
    ),
    (
        r"^dynamics\.oscillator\.(alpha|beta)$",
        "dynamics.Oscillator.damping.Rayleigh.$1",
    ),
    (r"^dynamics\.oscillator\.", "dynamics.Oscillator."),
    (r"\.input_map\.mlp\.", ".input_map.Mlp."),
    (r"\.input_map\.linear$", ".input_map.Linear"),
];

/// The renaming that reads a file of `version` with today's parameter paths.
fn remapper(version: u32) -> Result<KeyRemapper, ModelError> {
    let mut r = KeyRemapper::new();
    if version == 1 {
        for (from, to) in V1_PATHS {
            r = r
                .add_pattern(*from, *to)
                .map_err(|e| ModelError::File(format!("version-1 path rule `{from}`: {e}")))?;
        }
    }
    Ok(r)
}

/// Serialises a model (config and parameters).
pub fn save_model(model: &LatentModel) -> Result<Vec<u8>, ModelError> {
    let mut store = BurnpackStore::from_bytes(None).metadata("scr_model", model.config().name.clone());
    model
        .save_into(&mut store)
        .map_err(|e| ModelError::File(format!("cannot write the record: {e}")))?;
    let record = store
        .get_bytes()
        .map_err(|e| ModelError::File(format!("cannot write the record: {e}")))?;
    let json = model.config().to_json();
    let mut out = Vec::with_capacity(16 + json.len() + record.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&FILE_VERSION.to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(json.as_bytes());
    out.extend_from_slice(&record);
    Ok(out)
}

/// The digest of a model file's bytes: its length and CRC-32, as `scr evaluate` pins it in
/// its cells and `scr fit-speed` in a speeds file. Enough to tell a retrained or another model
/// from the one a result was made with; not a security check.
pub fn digest(bytes: &[u8]) -> String {
    format!("{} bytes, crc32 {:08x}", bytes.len(), crc32fast::hash(bytes))
}

/// Reads only the config of a model file.
pub fn read_config(bytes: &[u8]) -> Result<ModelConfig, ModelError> {
    Ok(split(bytes)?.0)
}

/// The container's version, config and parameter record.
fn split(bytes: &[u8]) -> Result<(ModelConfig, &[u8]), ModelError> {
    let (_, cfg, record) = split_versioned(bytes)?;
    Ok((cfg, record))
}

fn split_versioned(bytes: &[u8]) -> Result<(u32, ModelConfig, &[u8]), ModelError> {
    if bytes.len() < 16 || &bytes[..8] != MAGIC {
        return Err(ModelError::File(
            "not an scr model file (it does not start with SCRMODEL); convert PyTorch checkpoints with `scr import-torch`".into(),
        ));
    }
    let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
    if !(OLDEST_FILE_VERSION..=FILE_VERSION).contains(&version) {
        return Err(ModelError::File(format!(
            "model file format version {version} is not supported (this build reads {OLDEST_FILE_VERSION} to {FILE_VERSION})"
        )));
    }
    let n = u32::from_le_bytes([bytes[12], bytes[13], bytes[14], bytes[15]]) as usize;
    let rest = &bytes[16..];
    if rest.len() < n {
        return Err(ModelError::File(format!(
            "truncated: the config needs {n} bytes, {} remain",
            rest.len()
        )));
    }
    let json = std::str::from_utf8(&rest[..n]).map_err(|_| ModelError::File("the config is not UTF-8 text".into()))?;
    let cfg = ModelConfig::from_json(json)?;
    Ok((version, cfg, &rest[n..]))
}

/// Loads a model file onto `device`.
pub fn load_model(bytes: &[u8], device: &Device) -> Result<LatentModel, ModelError> {
    let (version, cfg, record) = split_versioned(bytes)?;
    if record.is_empty() {
        return Err(ModelError::File(
            "truncated: the file has a config but no parameters".into(),
        ));
    }
    let mut model = LatentModel::new(cfg, 0, device)?;
    // Validation off: mismatches come back in the result and are reported by tensor name.
    let mut store = BurnpackStore::from_bytes(Some(Bytes::from_bytes_vec(record.to_vec())))
        .validate(false)
        .remap(remapper(version)?);
    let result = model.load_from(&mut store).map_err(|e| {
        ModelError::File(format!(
            "the parameter record is unreadable (truncated or corrupt?): {e}"
        ))
    })?;
    if let Some(e) = result.errors.first() {
        return Err(match e {
            burn::store::ApplyError::ShapeMismatch { path, expected, found } => ModelError::ShapeMismatch {
                tensor: path.clone(),
                expected: expected.to_vec(),
                found: found.to_vec(),
            },
            other => ModelError::File(format!("{other}")),
        });
    }
    if let Some((path, _)) = result.missing.first() {
        return Err(ModelError::MissingTensor {
            tensor: path.clone(),
            expected: vec![],
        });
    }
    if !result.unused.is_empty() {
        return Err(ModelError::ExtraTensors {
            tensors: result.unused.join(", "),
        });
    }
    check_finite(&model)?;
    Ok(model)
}

/// Fails on the first parameter holding NaN or infinity.
pub fn check_finite(model: &LatentModel) -> Result<(), ModelError> {
    for t in model.collect(None, None, false) {
        let name = t.name.clone();
        let (_, dtype, _, _, bytes) = t
            .into_parts()
            .map_err(|e| ModelError::File(format!("tensor `{name}`: {e}")))?;
        if dtype != burn::tensor::DType::F32 {
            continue;
        }
        for (i, c) in bytes.chunks_exact(4).enumerate() {
            if !f32::from_le_bytes([c[0], c[1], c[2], c[3]]).is_finite() {
                return Err(ModelError::NonFinite { tensor: name, index: i });
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::PRESETS;

    /// File version 1's parameter path of version 2's `path`, as version 1's structs wrote it (optional
    /// fields `deconv`, `abcd`, `dynamics.{koopman,mlp,oscillator}`, `d_raw`, `d_ground`,
    /// `d_scale`, `alpha`, `beta`, `input_map.{mlp,linear}`).
    fn version_one_path(path: &str) -> String {
        let p = path
            .replace("decoder.Deconv.", "deconv.")
            .replace("decoder.Abcd.", "abcd.")
            .replace("dynamics.Koopman.", "dynamics.koopman.")
            .replace("dynamics.Mlp.", "dynamics.mlp.")
            .replace("damping.Full.raw", "d_raw")
            .replace("damping.Full.ground", "d_ground")
            .replace("damping.Full.scale", "d_scale")
            .replace("damping.Rayleigh.", "")
            .replace("dynamics.Oscillator.", "dynamics.oscillator.")
            .replace("input_map.Mlp.", "input_map.mlp.");
        match p.strip_suffix("input_map.Linear") {
            Some(head) => format!("{head}input_map.linear"),
            None => p,
        }
    }

    #[test]
    fn version_one_paths_of_every_preset_map_to_todays() {
        let device = Device::flex();
        let r = remapper(1).unwrap();
        for preset in PRESETS {
            let model = LatentModel::new(ModelConfig::preset(preset).unwrap(), 0, &device).unwrap();
            for t in model.collect(None, None, false) {
                let today = t.name.clone();
                let old = version_one_path(&today);
                // Version 1 had no enums: every path segment was a snake_case field name.
                assert!(
                    !old.chars().any(|c| c.is_ascii_uppercase()),
                    "{preset}: {today} -> {old}"
                );
                let mut renamed = old.clone();
                for (re, to) in r.to_regex_pairs() {
                    renamed = re.replace_all(&renamed, to.as_str()).into_owned();
                }
                assert_eq!(renamed, today, "{preset}: {old}");
            }
        }
    }

    #[test]
    fn other_versions_are_refused_by_number() {
        let device = Device::flex();
        let model = LatentModel::new(ModelConfig::preset("koopman").unwrap(), 0, &device).unwrap();
        let mut bytes = save_model(&model).unwrap();
        assert_eq!(u32::from_le_bytes(bytes[8..12].try_into().unwrap()), FILE_VERSION);
        for v in [0u32, FILE_VERSION + 1] {
            bytes[8..12].copy_from_slice(&v.to_le_bytes());
            let err = load_model(&bytes, &device).unwrap_err().to_string();
            assert!(err.contains(&format!("version {v} is not supported")), "{err}");
        }
    }
}

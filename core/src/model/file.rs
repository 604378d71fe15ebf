//! The model file: a versioned config plus a burn record, in one file the browser can load.
//!
//! Layout (little endian):
//!
//! | bytes | content |
//! |---|---|
//! | 8 | magic `SCRMODEL` |
//! | 4 | file format version (u32, currently 1) |
//! | 4 | length `n` of the config (u32) |
//! | n | [`ModelConfig`] as JSON (it carries its own `version`) |
//! | rest | the parameters as a burn record (burn-store's burnpack format) |
//!
//! Loading checks every part and reports which one is wrong: magic, version, truncation,
//! config fields, missing or mis-shaped tensors, and non-finite values.

use burn::prelude::*;
use burn::store::{BurnpackStore, ModuleSnapshot};
use burn::tensor::Bytes;

use super::{LatentModel, ModelConfig, ModelError};

const MAGIC: &[u8; 8] = b"SCRMODEL";
/// Current version of the container format.
pub const FILE_VERSION: u32 = 1;

/// Serialises a model (config and parameters).
pub fn save_model(model: &LatentModel) -> Result<Vec<u8>, ModelError> {
    let mut store =
        BurnpackStore::from_bytes(None).metadata("scr_model", model.config().name.clone());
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

/// Reads only the config of a model file.
pub fn read_config(bytes: &[u8]) -> Result<ModelConfig, ModelError> {
    Ok(split(bytes)?.0)
}

fn split(bytes: &[u8]) -> Result<(ModelConfig, &[u8]), ModelError> {
    if bytes.len() < 16 || &bytes[..8] != MAGIC {
        return Err(ModelError::File(
            "not an scr model file (it does not start with SCRMODEL); convert PyTorch checkpoints with `scr import-torch`".into(),
        ));
    }
    let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
    if version != FILE_VERSION {
        return Err(ModelError::File(format!(
            "model file format version {version} is not supported (this build reads {FILE_VERSION})"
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
    let json = std::str::from_utf8(&rest[..n])
        .map_err(|_| ModelError::File("the config is not UTF-8 text".into()))?;
    let cfg = ModelConfig::from_json(json)?;
    Ok((cfg, &rest[n..]))
}

/// Loads a model file onto `device`.
pub fn load_model(bytes: &[u8], device: &Device) -> Result<LatentModel, ModelError> {
    let (cfg, record) = split(bytes)?;
    if record.is_empty() {
        return Err(ModelError::File(
            "truncated: the file has a config but no parameters".into(),
        ));
    }
    let mut model = LatentModel::new(cfg, 0, device)?;
    // Validation off: mismatches come back in the result and are reported by tensor name.
    let mut store =
        BurnpackStore::from_bytes(Some(Bytes::from_bytes_vec(record.to_vec()))).validate(false);
    let result = model.load_from(&mut store).map_err(|e| {
        ModelError::File(format!(
            "the parameter record is unreadable (truncated or corrupt?): {e}"
        ))
    })?;
    if let Some(e) = result.errors.first() {
        return Err(match e {
            burn::store::ApplyError::ShapeMismatch {
                path,
                expected,
                found,
            } => ModelError::ShapeMismatch {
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
                return Err(ModelError::NonFinite {
                    tensor: name,
                    index: i,
                });
            }
        }
    }
    Ok(())
}

//! Reading the authors' PyTorch checkpoints (`model_checkpoint.pt`, zip format) with
//! burn-store's PyTorch reader. It needs a file (tensor data lives outside the pickle), which
//! is why this is in the CLI and not in `scr-core`.

use std::path::Path;

use anyhow::{Context, bail};
use scr_core::model::TensorMap;

/// The state dicts of an authors' checkpoint.
pub const STATE_DICTS: [&str; 2] = ["vae_state_dict", "latent_dynamics_state_dict"];

/// All float32 tensors of the checkpoint's VAE and dynamics state dicts, by PyTorch name.
pub fn read_checkpoint(path: &Path) -> anyhow::Result<TensorMap> {
    if !path.is_file() {
        bail!("cannot read checkpoint {}: no such file", path.display());
    }
    let mut map = TensorMap::new();
    for key in STATE_DICTS {
        let reader = pytorch_reader::PytorchReader::with_top_level_key(path, key).with_context(|| {
            format!(
                "cannot read `{key}` from {} (not a PyTorch checkpoint of the authors' format?)",
                path.display()
            )
        })?;
        for (name, t) in reader.into_tensors() {
            if t.dtype() != pytorch_reader::DType::F32 {
                bail!(
                    "tensor `{name}` in {} is {:?}; only float32 is supported",
                    path.display(),
                    t.dtype()
                );
            }
            let bytes = t
                .read()
                .with_context(|| format!("cannot read tensor `{name}` from {}", path.display()))?;
            let data = bytes
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            map.insert(&name, t.shape().to_vec(), data)?;
        }
    }
    Ok(map)
}

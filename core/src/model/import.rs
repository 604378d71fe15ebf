//! Import of the authors' PyTorch checkpoints (`model_checkpoint.pt` + `config.json`).
//!
//! The caller reads the checkpoint (the CLI uses burn-store's PyTorch reader, which needs a
//! file) into one [`TensorMap`] holding the `vae_state_dict` and `latent_dynamics_state_dict`
//! tensors; the model is built from it through the same construction path as a new model, so
//! every tensor is matched by its PyTorch name and shape. A missing, extra or mis-shaped
//! tensor is an error naming the tensor and both shapes.
//!
//! The authors' `config.json` is translated to a [`ModelConfig`]. Their code changed between
//! the RA-L paper and the control paper while keeping the option names, so the variant is
//! inferred (control-paper configs carry `use_linear_control`) or given explicitly:
//!
//! | option | RA-L code | control-paper code |
//! |---|---|---|
//! | Koopman `B` | `m -> 16 -> LeakyReLU(0.01) -> 2L` | `m -> 32 -> GELU -> 16 -> GELU -> 2L` |
//! | `symplectic_euler` | explicit | implicit damping (`symplectic_euler_old` = explicit) |

use burn::prelude::*;
use serde_json::Value;

use super::config::*;
use super::{LatentModel, ModelError, TensorMap};

/// Which version of the authors' code wrote a checkpoint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CodeVariant {
    /// The RA-L 2026 paper's code (the published checkpoints).
    Ral,
    /// The open-loop control paper's code.
    Control,
}

fn field<'a>(cfg: &'a Value, key: &str) -> Result<&'a Value, ModelError> {
    cfg.get(key)
        .ok_or_else(|| ModelError::Config(format!("config.json has no `{key}`")))
}

fn uint(cfg: &Value, key: &str) -> Result<usize, ModelError> {
    field(cfg, key)?
        .as_u64()
        .map(|v| v as usize)
        .ok_or_else(|| ModelError::Config(format!("config.json `{key}` is not a non-negative integer")))
}

fn float(cfg: &Value, key: &str) -> Result<f64, ModelError> {
    field(cfg, key)?
        .as_f64()
        .ok_or_else(|| ModelError::Config(format!("config.json `{key}` is not a number")))
}

fn string<'a>(cfg: &'a Value, key: &str) -> Result<&'a str, ModelError> {
    field(cfg, key)?
        .as_str()
        .ok_or_else(|| ModelError::Config(format!("config.json `{key}` is not a string")))
}

/// Translates the authors' `config.json` to our config; `channels` comes from the checkpoint.
pub fn config_from_torch(json: &str, channels: usize, variant: Option<CodeVariant>) -> Result<ModelConfig, ModelError> {
    let cfg: Value = serde_json::from_str(json).map_err(|e| ModelError::Config(format!("config.json: {e}")))?;
    let variant = variant.unwrap_or(if cfg.get("use_linear_control").is_some() {
        CodeVariant::Control
    } else {
        CodeVariant::Ral
    });
    let dynamics_type = string(&cfg, "dynamics_type")?;
    let dynamics = torch_dynamics(&cfg, dynamics_type, variant)?;
    let decoder = torch_decoder(&cfg, dynamics_type.contains("harmonic2d"))?;
    if !cfg.get("use_vae").and_then(Value::as_bool).unwrap_or(true) {
        return Err(unsupported("`use_vae` = false (plain autoencoder)"));
    }
    let dataset = cfg.get("dataset").and_then(Value::as_str).unwrap_or("torch");
    let out = ModelConfig {
        version: CONFIG_VERSION,
        name: format!("{dataset}-{dynamics_type}"),
        channels,
        resolution: uint(&cfg, "resolution")?,
        latent_dim: uint(&cfg, "latent_dim")?,
        actuation_dim: uint(&cfg, "actuation_dim")?,
        actuation_delays: cfg.get("num_actuation_delays").and_then(Value::as_u64).unwrap_or(1) as usize,
        dt: float(&cfg, "delta_t")?,
        decoder,
        dynamics,
        trained: None,
        rest_frame: None,
    };
    out.validate()?;
    Ok(out)
}

fn unsupported(what: &str) -> ModelError {
    ModelError::Config(format!("config.json {what} is not supported"))
}

/// The dynamics of `dynamics_type`, with the input map and widths of the code `variant`
/// (the authors changed them between papers under the same option names).
fn torch_dynamics(cfg: &Value, dynamics_type: &str, variant: CodeVariant) -> Result<DynamicsConfig, ModelError> {
    let linear = cfg.get("use_linear_control").and_then(Value::as_bool).unwrap_or(false);
    let lrelu = Activation::LeakyRelu { slope: 0.01 };
    let input_map = |hidden: Vec<usize>, activation| {
        if linear {
            InputMap::Linear
        } else {
            InputMap::Mlp { hidden, activation }
        }
    };
    Ok(match dynamics_type {
        "koopman" => DynamicsConfig::Koopman {
            input_map: match variant {
                CodeVariant::Ral => input_map(vec![16], lrelu),
                CodeVariant::Control => input_map(vec![32, 16], Activation::Gelu),
            },
        },
        "mlp" => {
            let n = cfg.get("mlp_neurons").and_then(Value::as_u64).unwrap_or(32) as usize;
            DynamicsConfig::Mlp {
                hidden: vec![n, n],
                activation: Activation::Gelu,
                input_map: input_map(vec![32, 16], Activation::Gelu),
            }
        }
        t if t.starts_with("harmonic") => {
            let two_d = t.contains("harmonic2d");
            DynamicsConfig::Oscillator {
                node_dim: if two_d { 2 } else { 1 },
                damping: torch_damping(cfg)?,
                integrator: torch_integrator(cfg, variant)?,
                learn_rest: two_d,
                input_map: input_map(vec![32, 32], lrelu),
            }
        }
        other => return Err(unsupported(&format!("`dynamics_type` = `{other}`"))),
    })
}

fn torch_damping(cfg: &Value) -> Result<Damping, ModelError> {
    match string(cfg, "harmonic_damping_type")? {
        "full" => Ok(Damping::Full),
        "rayleigh" => Ok(Damping::Rayleigh),
        other => Err(unsupported(&format!("`harmonic_damping_type` = `{other}`"))),
    }
}

/// `symplectic_euler` is the explicit integrator in the RA-L code and the implicit-damping
/// one in the control paper's (which renamed the explicit one `symplectic_euler_old`).
fn torch_integrator(cfg: &Value, variant: CodeVariant) -> Result<Integrator, ModelError> {
    if cfg
        .get("harmonic_use_nonlinear_forcing")
        .and_then(Value::as_bool)
        .unwrap_or(false)
    {
        return Err(unsupported("`harmonic_use_nonlinear_forcing` = true"));
    }
    match (string(cfg, "harmonic_prediction_function")?, variant) {
        ("symplectic_euler", CodeVariant::Ral) | ("symplectic_euler_old", CodeVariant::Control) => {
            Ok(Integrator::ExplicitSymplectic)
        }
        ("symplectic_euler", CodeVariant::Control) => Ok(Integrator::ImplicitDamping),
        (other, _) => Err(unsupported(&format!("`harmonic_prediction_function` = `{other}`"))),
    }
}

/// The plain decoder, or the ABCD with the authors' widths.
fn torch_decoder(cfg: &Value, two_d: bool) -> Result<DecoderConfig, ModelError> {
    if !field(cfg, "use_attention_decoder")?.as_bool().unwrap_or(false) {
        return Ok(DecoderConfig::Deconv);
    }
    let down = cfg
        .get("attention_downsample_factor")
        .and_then(Value::as_u64)
        .unwrap_or(1);
    if down != 1 {
        return Err(ModelError::Config(format!(
            "config.json `attention_downsample_factor` = {down} is not supported (only 1)"
        )));
    }
    Ok(DecoderConfig::Abcd(AbcdConfig {
        feature_dim: uint(cfg, "attention_feature_dim")?,
        background_logit: float(cfg, "background_token_value")?,
        dims_per_map: if two_d { 2 } else { 1 },
        attention_hidden: vec![128, 64, 64],
        decoder_hidden: vec![64, 64, 64],
        gumbel_noise: cfg.get("gumbel_noise_strength").and_then(Value::as_f64).unwrap_or(0.0),
    }))
}

/// Builds our model from an authors' checkpoint's tensors and its `config.json`.
pub fn model_from_torch(
    mut map: TensorMap,
    config_json: &str,
    variant: Option<CodeVariant>,
    device: &Device,
) -> Result<LatentModel, ModelError> {
    let channels = map
        .shape_of("encoder.0.weight")
        .and_then(|s| s.get(1).copied())
        .ok_or_else(|| ModelError::MissingTensor {
            tensor: "encoder.0.weight".into(),
            expected: vec![32, 0, 4, 4],
        })?;
    let cfg = config_from_torch(config_json, channels, variant)?;
    let model = LatentModel::from_source(cfg, &mut map, device)?;
    map.finish()?;
    Ok(model)
}

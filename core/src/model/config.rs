//! One serde config describes every model: the beta-VAE encoder, the decoder (plain
//! deconvolution or ABCD) and the latent dynamics (Koopman, MLP, oscillator network and all
//! their variants). Presets give the control paper's six models and seven VON ablations.

use serde::{Deserialize, Serialize};

use super::ModelError;

/// Current version of [`ModelConfig`] (and of the model file format).
pub const CONFIG_VERSION: u32 = 1;

/// The six main models and the seven VON ablations of the control paper.
pub const PRESETS: [&str; 13] = [
    "koopman",
    "koopman_abcd",
    "mlp",
    "mlp_abcd",
    "oscillator",
    "von",
    "von_ablation1",
    "von_ablation2",
    "von_ablation3",
    "von_ablation4",
    "von_ablation5",
    "von_ablation6",
    "von_ablation7",
];

/// A nonlinearity between layers.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Activation {
    /// `max(x, slope x)`; PyTorch's `nn.LeakyReLU()` default slope is 0.01.
    LeakyRelu {
        /// Negative slope.
        slope: f64,
    },
    /// Exact (erf) GELU, PyTorch's `nn.GELU()` default.
    Gelu,
    /// `max(x, 0)`.
    Relu,
    /// `tanh(x)`.
    Tanh,
}

/// How the (delay-stacked) pressures enter the dynamics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum InputMap {
    /// An MLP `inputs -> hidden... -> outputs` with biases.
    Mlp {
        /// Hidden layer widths.
        hidden: Vec<usize>,
        /// Nonlinearity after every hidden layer.
        activation: Activation,
    },
    /// A linear map without bias (`u @ B^T`).
    Linear,
}

/// Damping matrix of the oscillator network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Damping {
    /// A learned coupling matrix built like the stiffness.
    Full,
    /// Rayleigh damping `D = exp(alpha) M + exp(beta) K`.
    Rayleigh,
}

/// Time integrator of the oscillator network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Integrator {
    /// Symplectic Euler with implicit (diagonal) damping (control paper).
    ImplicitDamping,
    /// Explicit symplectic Euler (RA-L paper; ablation 7).
    ExplicitSymplectic,
}

/// The latent dynamics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum DynamicsConfig {
    /// `x' = K x + B(u)` on `x = [z, z_dot]`.
    Koopman {
        /// `B`, output size `2 L`.
        input_map: InputMap,
    },
    /// `z_dot' = f([z, z_dot]) + B(u)`, `z' = z + dt z_dot'`.
    Mlp {
        /// Hidden widths of `f`.
        hidden: Vec<usize>,
        /// Nonlinearity of `f`.
        activation: Activation,
        /// `B`, output size `L`.
        input_map: InputMap,
    },
    /// Coupled damped oscillators `M z'' + D z' + K (z - z0) = B(u)`.
    Oscillator {
        /// Latent dimensions per oscillator node (1, or 2 for the VON).
        node_dim: usize,
        /// Damping model.
        damping: Damping,
        /// How the oscillator network is integrated over one step.
        integrator: Integrator,
        /// Learnable rest position `z0` (else 0).
        learn_rest: bool,
        /// `B`, output size `L`.
        input_map: InputMap,
    },
}

/// The attention broadcast decoder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AbcdConfig {
    /// Features per latent dimension (`F`).
    pub feature_dim: usize,
    /// Constant background logit (`background_token_value`).
    pub background_logit: f64,
    /// Latent dimensions sharing one attention map (2 for 2-D oscillator nodes).
    pub dims_per_map: usize,
    /// Hidden widths of the 1x1-conv attention network.
    pub attention_hidden: Vec<usize>,
    /// Hidden widths of the 1x1-conv pixel decoder.
    pub decoder_hidden: Vec<usize>,
    /// Gumbel noise on the logits during training (0 disables).
    pub gumbel_noise: f64,
}

/// Which decoder turns latents into images.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum DecoderConfig {
    /// Linear + transposed convolutions.
    Deconv,
    /// Attention broadcast decoder.
    Abcd(AbcdConfig),
}

/// A complete model description.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Format version ([`CONFIG_VERSION`]).
    pub version: u32,
    /// Preset or model name.
    pub name: String,
    /// Image channels (1 grayscale, 3 RGB).
    pub channels: usize,
    /// Image side in pixels (16, 32 or 64).
    pub resolution: usize,
    /// Latent size `L`.
    pub latent_dim: usize,
    /// Pressure inputs per time step.
    pub actuation_dim: usize,
    /// Stacked past inputs fed to the dynamics (1 = current only; oldest first).
    pub actuation_delays: usize,
    /// Time step of the dynamics, in s.
    pub dt: f64,
    /// How latents become images.
    pub decoder: DecoderConfig,
    /// How latents evolve under the pressures.
    pub dynamics: DynamicsConfig,
    /// What training measured on the data (absent for untrained or imported models).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trained: Option<TrainedStats>,
    /// What the robot looks like at rest, `C * H * W` uint8, row 0 at the top: the rest
    /// observation plans start from and the live simulator shows first. Training stores its
    /// recording's first frame; `scr import-torch --rest-from` adds one to a checkpoint
    /// (default: none: a file without one falls back to the twin's rest frame, its training
    /// recording's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rest_frame: Option<Vec<u8>>,
}

/// Statistics a trained model carries for planning and for the live simulator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainedStats {
    /// Mean over latent dimensions of the latent standard deviation over the static
    /// validation states: the scale `s` the control cost divides errors by.
    pub latent_std: f64,
    /// Per channel `[min, max]` of the training pressures, in bar.
    pub pressure_range: Vec<[f64; 2]>,
    /// Per pixel maximum over the training frames (uint8, `C * H * W`): the range of motion
    /// seen in the data, for the live simulator's overlay.
    pub motion_envelope: Vec<u8>,
    /// The training preset that produced the model.
    pub train_preset: String,
    /// Epochs trained.
    pub epochs: usize,
    /// Steps of the stability fine-tune of its dynamics (`scr stabilize`), 0 if none.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub stabilized: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

impl ModelConfig {
    /// One of [`PRESETS`] for the two-segment robot (grayscale 32x32, L = 10, 4 inputs, 50 Hz).
    pub fn preset(name: &str) -> Result<Self, ModelError> {
        let (decoder, dynamics) = preset_parts(name).ok_or_else(|| {
            ModelError::Config(format!("unknown preset `{name}`; presets are: {}", PRESETS.join(", ")))
        })?;
        let cfg = Self {
            version: CONFIG_VERSION,
            name: name.to_owned(),
            channels: 1,
            resolution: 32,
            latent_dim: 10,
            actuation_dim: 4,
            actuation_delays: 1,
            dt: 0.02,
            decoder,
            dynamics,
            trained: None,
            rest_frame: None,
        };
        cfg.validate()?;
        Ok(cfg)
    }

    /// The shape of the frames the model takes.
    pub fn frame_shape(&self) -> crate::data::FrameShape {
        crate::data::FrameShape::square(self.channels, self.resolution)
    }

    /// Frame shape, step and inputs: what data and rigs must match.
    pub fn format(&self) -> crate::data::DataFormat {
        crate::data::DataFormat {
            frame: self.frame_shape(),
            dt: self.dt,
            inputs: self.actuation_dim,
        }
    }

    /// The same model for data of `format`: its frame side and channels, its step and its
    /// inputs (a preset is written for the twin's gray 32x32 at 50 Hz; training adapts it to
    /// the recording it is given).
    pub fn for_format(mut self, format: &crate::data::DataFormat) -> Result<Self, ModelError> {
        let f = format.frame;
        if f.height != f.width {
            return Err(ModelError::Config(format!(
                "the frames are {}x{} pixels; models take square frames (crop the camera: scr-bridge --camera-crop)",
                f.height, f.width
            )));
        }
        self.channels = f.channels;
        self.resolution = f.height;
        self.dt = format.dt;
        self.actuation_dim = format.inputs;
        self.validate()?;
        Ok(self)
    }

    /// The rest frame in `[0, 1]`, if the file carries one.
    pub fn rest_frame_f32(&self) -> Option<Vec<f32>> {
        self.rest_frame
            .as_ref()
            .map(|v| v.iter().map(|&x| x as f32 / 255.0).collect())
    }

    /// The same config carrying `frame` (`C * H * W` in `[0, 1]`) as its rest frame.
    pub fn with_rest_frame(mut self, frame: &[f32]) -> Result<Self, ModelError> {
        self.rest_frame = Some(
            frame
                .iter()
                .map(|&v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
                .collect(),
        );
        self.validate()?;
        Ok(self)
    }

    /// Parses and validates a JSON config (as stored in model files).
    pub fn from_json(json: &str) -> Result<Self, ModelError> {
        let cfg: Self =
            serde_json::from_str(json).map_err(|e| ModelError::Config(format!("model config JSON: {e}")))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The config as pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Number of encoder convolutions for the resolution (3 up to 32 px, 4 for 64 px).
    pub fn conv_layers(&self) -> usize {
        if self.resolution <= 32 { 3 } else { 4 }
    }

    /// Side of the encoder's last feature map (and the deconv decoder's first).
    pub fn bottleneck_side(&self) -> usize {
        self.resolution >> self.conv_layers()
    }

    /// Channels of the encoder's last feature map.
    pub fn bottleneck_channels(&self) -> usize {
        32 << (self.conv_layers() - 1)
    }

    /// Inputs of the dynamics' input map per step (`actuation_dim * actuation_delays`).
    pub fn input_width(&self) -> usize {
        self.actuation_dim * self.actuation_delays
    }

    /// Checks sizes and cross-field consistency; every error names the field.
    pub fn validate(&self) -> Result<(), ModelError> {
        self.validate_sizes()?;
        let node_dim = self.validate_dynamics()?;
        if let DecoderConfig::Abcd(a) = &self.decoder {
            self.validate_abcd(a, node_dim)?;
        }
        if let Some(t) = &self.trained {
            self.validate_trained(t)?;
        }
        if let Some(r) = &self.rest_frame
            && r.len() != self.frame_shape().len()
        {
            let why = format!(
                "{} values, the model's frames are {} ({})",
                r.len(),
                self.frame_shape(),
                self.frame_shape().len()
            );
            return bad("rest_frame", why);
        }
        Ok(())
    }

    /// Version, image and latent sizes, inputs and step.
    fn validate_sizes(&self) -> Result<(), ModelError> {
        if self.version != CONFIG_VERSION {
            let why = format!("{} is not supported (this build reads {CONFIG_VERSION})", self.version);
            return bad("version", why);
        }
        if !(1..=4).contains(&self.channels) {
            return bad("channels", format!("{} must be 1..=4", self.channels));
        }
        if ![16, 32, 64].contains(&self.resolution) {
            return bad("resolution", format!("{} must be 16, 32 or 64", self.resolution));
        }
        if !(1..=256).contains(&self.latent_dim) {
            return bad("latent_dim", format!("{} must be 1..=256", self.latent_dim));
        }
        if !(1..=64).contains(&self.actuation_dim) {
            return bad("actuation_dim", format!("{} must be 1..=64", self.actuation_dim));
        }
        if !(1..=64).contains(&self.actuation_delays) {
            return bad("actuation_delays", format!("{} must be 1..=64", self.actuation_delays));
        }
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return bad("dt", format!("{} must be a finite number > 0", self.dt));
        }
        Ok(())
    }

    /// The dynamics' widths and activations; returns the latent node size (1 unless a 2-D
    /// oscillator), which the ABCD's maps must match.
    fn validate_dynamics(&self) -> Result<usize, ModelError> {
        match &self.dynamics {
            DynamicsConfig::Koopman { input_map } => {
                check_input_map(input_map)?;
                Ok(1)
            }
            DynamicsConfig::Mlp {
                hidden,
                activation,
                input_map,
            } => {
                if !widths_ok(hidden) {
                    return bad("dynamics.hidden", format!("{hidden:?}: widths must be 1..=4096"));
                }
                check_activation("dynamics.activation", activation)?;
                check_input_map(input_map)?;
                Ok(1)
            }
            DynamicsConfig::Oscillator {
                node_dim, input_map, ..
            } => {
                if !(*node_dim == 1 || *node_dim == 2) {
                    return bad("dynamics.node_dim", format!("{node_dim} must be 1 or 2"));
                }
                if !self.latent_dim.is_multiple_of(*node_dim) {
                    let why = format!("latent_dim {} is not a multiple of {node_dim}", self.latent_dim);
                    return bad("dynamics.node_dim", why);
                }
                check_input_map(input_map)?;
                Ok(*node_dim)
            }
        }
    }

    /// The ABCD's sizes, and that its maps are the oscillator's nodes.
    fn validate_abcd(&self, a: &AbcdConfig, node_dim: usize) -> Result<(), ModelError> {
        if !(1..=256).contains(&a.feature_dim) {
            return bad("decoder.feature_dim", format!("{} must be 1..=256", a.feature_dim));
        }
        if !a.background_logit.is_finite() {
            return bad("decoder.background_logit", "must be finite".into());
        }
        if !(a.dims_per_map == 1 || a.dims_per_map == 2) || !self.latent_dim.is_multiple_of(a.dims_per_map) {
            let why = format!("{} must be 1 or 2 and divide latent_dim", a.dims_per_map);
            return bad("decoder.dims_per_map", why);
        }
        if a.dims_per_map != node_dim {
            let why = format!("{} must equal the oscillator node_dim {node_dim}", a.dims_per_map);
            return bad("decoder.dims_per_map", why);
        }
        for (field, widths) in [
            ("decoder.attention_hidden", &a.attention_hidden),
            ("decoder.decoder_hidden", &a.decoder_hidden),
        ] {
            if widths.is_empty() || !widths_ok(widths) {
                return bad(field, format!("{widths:?}: need >= 1 width in 1..=4096"));
            }
        }
        if !(a.gumbel_noise.is_finite() && a.gumbel_noise >= 0.0) {
            return bad("decoder.gumbel_noise", format!("{} must be >= 0", a.gumbel_noise));
        }
        Ok(())
    }

    /// What training measured fits the model: latent std, pressure channels, envelope size.
    fn validate_trained(&self, t: &TrainedStats) -> Result<(), ModelError> {
        if !(t.latent_std.is_finite() && t.latent_std > 0.0) {
            let why = format!("{} must be a finite number > 0", t.latent_std);
            return bad("trained.latent_std", why);
        }
        if t.pressure_range.len() != self.actuation_dim {
            let why = format!(
                "{} channels, the model has {}",
                t.pressure_range.len(),
                self.actuation_dim
            );
            return bad("trained.pressure_range", why);
        }
        let pix = self.channels * self.resolution * self.resolution;
        if !t.motion_envelope.is_empty() && t.motion_envelope.len() != pix {
            let why = format!("{} values, the images have {pix}", t.motion_envelope.len());
            return bad("trained.motion_envelope", why);
        }
        Ok(())
    }

    /// Number of attention maps of the ABCD (`L / dims_per_map`), if it has one.
    pub fn attention_maps(&self) -> Option<usize> {
        match &self.decoder {
            DecoderConfig::Abcd(a) => Some(self.latent_dim / a.dims_per_map),
            DecoderConfig::Deconv => None,
        }
    }
}

/// The decoder and dynamics of a preset (the authors' widths and activations).
fn preset_parts(name: &str) -> Option<(DecoderConfig, DynamicsConfig)> {
    let gelu_b = || InputMap::Mlp {
        hidden: vec![32, 16],
        activation: Activation::Gelu,
    };
    let lrelu_b = || InputMap::Mlp {
        hidden: vec![32, 32],
        activation: Activation::LeakyRelu { slope: 0.01 },
    };
    let koopman = || DynamicsConfig::Koopman { input_map: gelu_b() };
    let mlp = || DynamicsConfig::Mlp {
        hidden: vec![24, 24],
        activation: Activation::Gelu,
        input_map: gelu_b(),
    };
    let osc = |node_dim, damping, integrator, learn_rest, input_map| DynamicsConfig::Oscillator {
        node_dim,
        damping,
        integrator,
        learn_rest,
        input_map,
    };
    let von = |damping, integrator, input_map| (abcd(1.0, 2), osc(2, damping, integrator, true, input_map));
    Some(match name {
        "koopman" => (DecoderConfig::Deconv, koopman()),
        "koopman_abcd" => (abcd(3.0, 1), koopman()),
        "mlp" => (DecoderConfig::Deconv, mlp()),
        "mlp_abcd" => (abcd(3.0, 1), mlp()),
        "oscillator" => (
            DecoderConfig::Deconv,
            osc(1, Damping::Full, Integrator::ImplicitDamping, false, lrelu_b()),
        ),
        // Ablations 2-5 change only training settings (loss weights, beta, rest loss,
        // single-step loss); their architecture is the VON's.
        "von" | "von_ablation2" | "von_ablation3" | "von_ablation4" | "von_ablation5" => {
            von(Damping::Full, Integrator::ImplicitDamping, lrelu_b())
        }
        "von_ablation1" => von(Damping::Full, Integrator::ImplicitDamping, InputMap::Linear),
        "von_ablation6" => von(Damping::Rayleigh, Integrator::ImplicitDamping, lrelu_b()),
        "von_ablation7" => von(Damping::Full, Integrator::ExplicitSymplectic, lrelu_b()),
        _ => return None,
    })
}

/// The authors' ABCD: 8 features per map, attention MLP 128-64-64, decoder MLP 64-64-64.
fn abcd(background_logit: f64, dims_per_map: usize) -> DecoderConfig {
    DecoderConfig::Abcd(AbcdConfig {
        feature_dim: 8,
        background_logit,
        dims_per_map,
        attention_hidden: vec![128, 64, 64],
        decoder_hidden: vec![64, 64, 64],
        gumbel_noise: 0.0,
    })
}

/// A config error naming its field.
fn bad<T>(field: &str, why: String) -> Result<T, ModelError> {
    Err(ModelError::Config(format!("`{field}`: {why}")))
}

/// Layer widths of 1..=4096.
fn widths_ok(w: &[usize]) -> bool {
    w.iter().all(|&x| (1..=4096).contains(&x))
}

fn check_activation(field: &str, a: &Activation) -> Result<(), ModelError> {
    match a {
        Activation::LeakyRelu { slope } if !slope.is_finite() => {
            bad(field, format!("leaky slope {slope} is not finite"))
        }
        _ => Ok(()),
    }
}

fn check_input_map(m: &InputMap) -> Result<(), ModelError> {
    match m {
        InputMap::Mlp { hidden, activation } => {
            if !widths_ok(hidden) {
                let why = format!("{hidden:?}: widths must be 1..=4096");
                return bad("dynamics.input_map.hidden", why);
            }
            check_activation("dynamics.input_map.activation", activation)
        }
        InputMap::Linear => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_is_valid_and_round_trips_through_json() {
        for name in PRESETS {
            let cfg = ModelConfig::preset(name).unwrap();
            assert_eq!(ModelConfig::from_json(&cfg.to_json()).unwrap(), cfg);
        }
        assert!(
            ModelConfig::preset("vonn")
                .unwrap_err()
                .to_string()
                .contains("unknown preset `vonn`")
        );
    }

    #[test]
    fn bad_configs_name_the_field() {
        let mut cfg = ModelConfig::preset("von").unwrap();
        cfg.resolution = 48;
        assert!(cfg.validate().unwrap_err().to_string().contains("`resolution`"));
        let mut cfg = ModelConfig::preset("von").unwrap();
        cfg.latent_dim = 9;
        assert!(cfg.validate().unwrap_err().to_string().contains("node_dim"));
        let err = ModelConfig::from_json("{\"version\": 1}").unwrap_err().to_string();
        assert!(err.contains("missing field"), "{err}");
        let mut json: serde_json::Value =
            serde_json::from_str(&ModelConfig::preset("koopman").unwrap().to_json()).unwrap();
        json["surprise"] = 1.into();
        assert!(
            ModelConfig::from_json(&json.to_string())
                .unwrap_err()
                .to_string()
                .contains("unknown field `surprise`")
        );
    }
}

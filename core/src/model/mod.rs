//! The latent models: one burn module type used unchanged by training, the browser and the
//! CLI. The backend is the tensors' device, chosen at runtime (`Device::flex()` on the CPU,
//! `.autodiff()` for training, wgpu with the `wgpu` feature).
//!
//! A model is a beta-VAE encoder, a decoder (plain deconvolution or the attention broadcast
//! decoder, ABCD) and latent dynamics (Koopman, MLP or oscillator network; oscillator + ABCD
//! is the VON), all described by one [`ModelConfig`].
//!
//! ```
//! use burn::prelude::*;
//! use scr_core::model::{LatentModel, ModelConfig};
//! let device = Device::flex();
//! let model = LatentModel::new(ModelConfig::preset("von").unwrap(), 0, &device).unwrap();
//! let images = Tensor::<4>::zeros([2, 1, 32, 32], &device);
//! let (mu, _logvar) = model.encode(images).unwrap();
//! let decoded = model.decode(mu.clone());
//! assert_eq!(decoded.dims(), [2, 1, 32, 32]);
//! let u = Tensor::<2>::zeros([2, 4], &device);
//! let (z1, z_dot1) = model.step(mu.clone(), mu.zeros_like(), u).unwrap();
//! assert_eq!(z1.dims(), [2, 10]);
//! # let _ = z_dot1;
//! ```

pub mod abcd;
pub mod config;
pub mod conformance;
pub mod decoder;
pub mod deconv;
pub mod dynamics;
pub mod encoder;
pub mod file;
pub mod import;
pub mod layers;
pub mod params;
pub mod rest;

pub use abcd::{Abcd, Attention, attention_centres};
pub use config::{
    AbcdConfig, Activation, CONFIG_VERSION, Damping, DecoderConfig, DynamicsConfig, InputMap, Integrator, ModelConfig,
    PRESETS, TrainedStats,
};
pub use decoder::Decoder;
pub use dynamics::{DampingParams, Dynamics, InputMapModule, stack_delays};
pub use encoder::Encoder;
pub use params::{Init, ParamSource, RandomInit, Recorder, TensorMap};

use burn::prelude::*;

/// Everything that can go wrong building, loading or running a model.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum ModelError {
    /// A config field is invalid.
    #[error("invalid model config: {0}")]
    Config(String),
    /// A tensor the architecture needs is not in the checkpoint.
    #[error("tensor `{tensor}` is missing (the model expects shape {expected:?})")]
    MissingTensor {
        /// PyTorch name.
        tensor: String,
        /// Expected shape.
        expected: Vec<usize>,
    },
    /// A tensor has the wrong shape.
    #[error("tensor `{tensor}` has shape {found:?}, the model expects {expected:?}")]
    ShapeMismatch {
        /// PyTorch name.
        tensor: String,
        /// Expected shape.
        expected: Vec<usize>,
        /// Shape in the file.
        found: Vec<usize>,
    },
    /// The checkpoint has tensors the architecture does not use.
    #[error("the checkpoint has tensors this model does not use: {tensors}")]
    ExtraTensors {
        /// Names and shapes.
        tensors: String,
    },
    /// A parameter holds NaN or infinity.
    #[error("tensor `{tensor}` has a non-finite value at flat index {index}")]
    NonFinite {
        /// The parameter's record path, e.g. `encoder.conv1.weight`.
        tensor: String,
        /// First bad index.
        index: usize,
    },
    /// A model file or checkpoint is unreadable.
    #[error("model file: {0}")]
    File(String),
    /// An input of the wrong size.
    #[error("bad input: {0}")]
    Input(String),
}

/// A complete latent model.
#[derive(Module, Debug)]
pub struct LatentModel {
    /// Images to latent mean and log-variance (and, by its tangent, latent velocity).
    pub encoder: Encoder,
    /// Latents to images.
    pub decoder: Decoder,
    /// Latent state and pressures to the next latent state.
    pub dynamics: Dynamics,
    #[module(skip)]
    config: ModelConfig,
}

impl LatentModel {
    /// A new model with the authors' initialisation, seeded.
    pub fn new(config: ModelConfig, seed: u64, device: &Device) -> Result<Self, ModelError> {
        Self::from_source(config, &mut RandomInit::new(seed), device)
    }

    /// Builds a model taking every parameter from `src` by its PyTorch name.
    pub fn from_source(config: ModelConfig, src: &mut dyn ParamSource, device: &Device) -> Result<Self, ModelError> {
        config.validate()?;
        let encoder = Encoder::load(&config, src, device)?;
        let decoder = Decoder::load(&config, src, device)?;
        let dynamics = Dynamics::load(&config, src, device)?;
        Ok(Self {
            encoder,
            decoder,
            dynamics,
            config,
        })
    }

    /// The same model carrying `stats` (what training measured) in its config.
    pub fn with_trained(mut self, stats: TrainedStats) -> Result<Self, ModelError> {
        let mut cfg = self.config.clone();
        cfg.trained = Some(stats);
        cfg.validate()?;
        self.config = cfg;
        Ok(self)
    }

    /// The same model carrying `frame` (`C * H * W` in `[0, 1]`) as what the robot looks
    /// like at rest ([`ModelConfig::rest_frame`]).
    pub fn with_rest_frame(mut self, frame: &[f32]) -> Result<Self, ModelError> {
        self.config = self.config.clone().with_rest_frame(frame)?;
        Ok(self)
    }

    /// The model's config.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// Encoder mean and log-variance `(B, L)` of images `(B, C, H, W)` in `[0, 1]`.
    pub fn encode(&self, images: Tensor<4>) -> Result<(Tensor<2>, Tensor<2>), ModelError> {
        self.encoder.check_input(images.dims())?;
        Ok(self.encoder.forward(images))
    }

    /// Encoder mean and latent velocity: the Jacobian-vector product of the mean at `images`
    /// along the observation velocity `images_dot` (exact; the encoder is piecewise linear).
    pub fn encode_with_velocity(
        &self,
        images: Tensor<4>,
        images_dot: Tensor<4>,
    ) -> Result<(Tensor<2>, Tensor<2>), ModelError> {
        self.encoder.check_input(images.dims())?;
        if images_dot.dims() != images.dims() {
            return Err(ModelError::Input(format!(
                "observation velocity has shape {:?}, the images {:?}",
                images_dot.dims(),
                images.dims()
            )));
        }
        Ok(self.encoder.jvp(images, images_dot))
    }

    /// Decoded images `(B, C, H, W)` in `[0, 1]` of latents `(B, L)`.
    pub fn decode(&self, z: Tensor<2>) -> Tensor<4> {
        self.decoder.forward(z)
    }

    /// [`decode`](Self::decode) and, for the ABCD, the attention maps `(B, maps, H, W)` of the
    /// same pass.
    pub fn decode_with_attention(&self, z: Tensor<2>) -> (Tensor<4>, Option<Tensor<4>>) {
        self.decoder.forward_with_attention(z)
    }

    /// [`decode`](Self::decode) with additive noise `(B, H * W, maps + 1)` on the ABCD's
    /// attention logits (training's optional Gumbel noise; ignored by the plain decoder).
    pub fn decode_with_noise(&self, z: Tensor<2>, noise: Option<Tensor<3>>) -> Tensor<4> {
        self.decoder.forward_with_noise(z, noise)
    }

    /// The latent rest position `z0 (L)`: the oscillator's learned rest, else zero.
    pub fn rest_position(&self, device: &Device) -> Tensor<1> {
        match self.dynamics.oscillator() {
            Some(o) => o.rest(device),
            None => Tensor::zeros([self.config.latent_dim], device),
        }
    }

    /// The ABCD's attention maps and background weight (None for the plain decoder).
    pub fn attention(&self, z: Tensor<2>) -> Option<Attention> {
        self.decoder.attention(z)
    }

    /// One dynamics step from `(z, z_dot)` under delay-stacked inputs `u (B, m * delays)`.
    pub fn step(&self, z: Tensor<2>, z_dot: Tensor<2>, u: Tensor<2>) -> Result<(Tensor<2>, Tensor<2>), ModelError> {
        let l = self.config.latent_dim;
        let m = self.config.input_width();
        let [b, zl] = z.dims();
        if zl != l || z_dot.dims() != [b, l] {
            return Err(ModelError::Input(format!(
                "latent state has shapes {:?} and {:?}, the model expects ({b}, {l})",
                z.dims(),
                z_dot.dims()
            )));
        }
        if u.dims() != [b, m] {
            return Err(ModelError::Input(format!(
                "inputs have shape {:?}, the model expects ({b}, {m}) = {} pressures x {} delays",
                u.dims(),
                self.config.actuation_dim,
                self.config.actuation_delays
            )));
        }
        Ok(self.dynamics.step(z, z_dot, u))
    }

    /// Rolls out `steps` steps from `(z0, z_dot0)` `(B, L)` under delay-stacked inputs
    /// `u (steps, B, m * delays)`; returns the states after each step `(steps, B, L)` twice.
    pub fn rollout(
        &self,
        z0: Tensor<2>,
        z_dot0: Tensor<2>,
        u: Tensor<3>,
    ) -> Result<(Tensor<3>, Tensor<3>), ModelError> {
        let [steps, _, _] = u.dims();
        let (mut z, mut zd) = (z0, z_dot0);
        let mut zs = Vec::with_capacity(steps);
        let mut zds = Vec::with_capacity(steps);
        for t in 0..steps {
            let ut = u.clone().narrow(0, t, 1).squeeze_dim(0);
            let (zn, zdn) = self.step(z, zd, ut)?;
            zs.push(zn.clone());
            zds.push(zdn.clone());
            z = zn;
            zd = zdn;
        }
        if steps == 0 {
            return Err(ModelError::Input("a rollout needs at least one step".into()));
        }
        Ok((Tensor::stack(zs, 0), Tensor::stack(zds, 0)))
    }
}

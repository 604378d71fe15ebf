//! The decoder of a model: plain deconvolution or the attention broadcast decoder (ABCD),
//! as the config's [`DecoderConfig`] says.

use burn::prelude::*;

use super::abcd::{Abcd, Attention};
use super::deconv::DeconvDecoder;
use super::params::ParamSource;
use super::{DecoderConfig, ModelConfig, ModelError};

/// Latents `(B, L)` to images `(B, C, H, W)` in `[0, 1]`.
#[derive(Module, Debug)]
pub enum Decoder {
    /// Transposed convolutions from a linear layer.
    Deconv(DeconvDecoder),
    /// The attention broadcast decoder: attention maps, a background map, broadcast features.
    Abcd(Abcd),
}

impl Decoder {
    /// Builds the configured decoder from the authors' parameter names.
    pub fn load(config: &ModelConfig, src: &mut dyn ParamSource, device: &Device) -> Result<Self, ModelError> {
        Ok(match &config.decoder {
            DecoderConfig::Deconv => Self::Deconv(DeconvDecoder::load(config, src, device)?),
            DecoderConfig::Abcd(a) => Self::Abcd(Abcd::load(config, a, src, device)?),
        })
    }

    /// Decoded images.
    pub fn forward(&self, z: Tensor<2>) -> Tensor<4> {
        match self {
            Self::Deconv(d) => d.forward(z),
            Self::Abcd(a) => a.forward(z),
        }
    }

    /// Decoded images and, for the ABCD, the attention maps `(B, maps, H, W)` of the same pass.
    pub fn forward_with_attention(&self, z: Tensor<2>) -> (Tensor<4>, Option<Tensor<4>>) {
        match self {
            Self::Deconv(d) => (d.forward(z), None),
            Self::Abcd(a) => {
                let (img, maps) = a.forward_with_attention(z);
                (img, Some(maps))
            }
        }
    }

    /// Decoded images with additive noise `(B, H * W, maps + 1)` on the ABCD's attention
    /// logits (training's optional Gumbel noise; the plain decoder has no logits to perturb).
    pub fn forward_with_noise(&self, z: Tensor<2>, noise: Option<Tensor<3>>) -> Tensor<4> {
        match self {
            Self::Deconv(d) => d.forward(z),
            Self::Abcd(a) => a.forward_with_noise(z, noise),
        }
    }

    /// The ABCD, if this is one.
    pub fn abcd(&self) -> Option<&Abcd> {
        match self {
            Self::Abcd(a) => Some(a),
            Self::Deconv(_) => None,
        }
    }

    /// The ABCD's attention maps and background weight (None for the plain decoder).
    pub fn attention(&self, z: Tensor<2>) -> Option<Attention> {
        self.abcd().map(|a| a.attention(z))
    }
}

//! The plain decoder: linear to a `128 x 4 x 4` map, then 4x4 stride-2 transposed
//! convolutions (halving channels) with LeakyReLU(0.2), and a sigmoid.

use burn::module::Param;
use burn::prelude::*;
use burn::tensor::activation::sigmoid;
use burn::tensor::module::conv_transpose2d;
use burn::tensor::ops::ConvTransposeOptions;

use super::ModelError;
use super::config::ModelConfig;
use super::layers::{Dense, leaky_relu};
use super::params::{Init, ParamSource, tensor};

/// A 4x4, stride 2, padding 1 transposed convolution.
#[derive(Module, Debug)]
pub struct UpConv {
    /// Weight `(in, out, 4, 4)` (PyTorch's layout).
    pub weight: Param<Tensor<4>>,
    /// Bias `(out)`.
    pub bias: Param<Tensor<1>>,
}

/// The deconvolution decoder.
#[derive(Module, Debug)]
pub struct DeconvDecoder {
    /// `L -> C0 * s * s`.
    pub stem: Dense,
    /// Transposed convolutions.
    pub ups: Vec<UpConv>,
    #[module(skip)]
    start: [usize; 3],
}

impl DeconvDecoder {
    /// Builds from PyTorch names `decoder.0` (linear) and `decoder.{2,4,6}` (transposed convs).
    pub fn load(cfg: &ModelConfig, src: &mut dyn ParamSource, device: &Device) -> Result<Self, ModelError> {
        let layers = cfg.conv_layers();
        let c0 = cfg.bottleneck_channels();
        let side = cfg.bottleneck_side();
        let stem = Dense::load(
            src,
            "decoder.0",
            cfg.latent_dim,
            c0 * side * side,
            true,
            (Init::XavierUniform, Init::Constant(0.0)),
            device,
        )?;
        let mut ups = Vec::with_capacity(layers);
        let mut cin = c0;
        for i in 0..layers {
            let cout = if i + 1 == layers { cfg.channels } else { cin / 2 };
            let name = format!("decoder.{}", 2 * i + 2);
            let w = src.take(&format!("{name}.weight"), &[cin, cout, 4, 4], Init::XavierUniform)?;
            let b = src.take(&format!("{name}.bias"), &[cout], Init::Constant(0.0))?;
            ups.push(UpConv {
                weight: Param::from_tensor(tensor(w, [cin, cout, 4, 4], device)),
                bias: Param::from_tensor(tensor(b, [cout], device)),
            });
            cin = cout;
        }
        Ok(Self {
            stem,
            ups,
            start: [c0, side, side],
        })
    }

    /// Images `(B, C, H, W)` in `[0, 1]` from latents `(B, L)`.
    pub fn forward(&self, z: Tensor<2>) -> Tensor<4> {
        let b = z.dims()[0];
        let [c, h, w] = self.start;
        let mut x: Tensor<4> = self.stem.forward(z).reshape([b, c, h, w]);
        let last = self.ups.len() - 1;
        let opts = ConvTransposeOptions::new([2, 2], [1, 1], [0, 0], [1, 1], 1);
        for (i, up) in self.ups.iter().enumerate() {
            x = conv_transpose2d(x, up.weight.val(), Some(up.bias.val()), opts.clone());
            x = if i < last { leaky_relu(x, 0.2) } else { sigmoid(x) };
        }
        x
    }
}

//! The beta-VAE encoder: 4x4 stride-2 convolutions (32, 64, 128[, 256] channels) with
//! LeakyReLU(0.2), then a linear layer to the mean and log-variance.
//!
//! The encoder is piecewise linear, so its Jacobian-vector product is exact and cheap: the
//! tangent runs through the same convolutions without biases, multiplied by each
//! activation's slope (1 or 0.2) at the primal pre-activation ([`Encoder::jvp`]).

use burn::module::Param;
use burn::prelude::*;
use burn::tensor::module::conv2d;
use burn::tensor::ops::ConvOptions;

use super::ModelError;
use super::config::ModelConfig;
use super::layers::{Dense, leaky_relu};
use super::params::{Init, ParamSource, tensor};

const SLOPE: f64 = 0.2;

/// A 4x4, stride 2, padding 1 convolution.
#[derive(Module, Debug)]
pub struct DownConv {
    /// Weight `(out, in, 4, 4)`.
    pub weight: Param<Tensor<4>>,
    /// Bias `(out)`.
    pub bias: Param<Tensor<1>>,
}

fn options() -> ConvOptions<2> {
    ConvOptions::new([2, 2], [1, 1], [1, 1], 1)
}

impl DownConv {
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        conv2d(x, self.weight.val(), Some(self.bias.val()), options())
    }

    fn forward_tangent(&self, t: Tensor<4>) -> Tensor<4> {
        conv2d(t, self.weight.val(), None, options())
    }
}

/// The beta-VAE encoder: 4x4 stride-2 convolutions, then linear maps to the latent mean and log-variance.
#[derive(Module, Debug)]
pub struct Encoder {
    /// The convolutions.
    pub convs: Vec<DownConv>,
    /// `flatten -> 2 L` (mean, then log-variance).
    pub head: Dense,
    #[module(skip)]
    latent_dim: usize,
    #[module(skip)]
    input: [usize; 3],
}

impl Encoder {
    /// Builds from PyTorch names `encoder.{0,2,4}` (convolutions) and `encoder.7` (linear), or
    /// `encoder.{0,2,4,6}` and `encoder.9` at 64 px. Xavier-uniform weights, zero biases.
    pub fn load(cfg: &ModelConfig, src: &mut dyn ParamSource, device: &Device) -> Result<Self, ModelError> {
        let layers = cfg.conv_layers();
        let mut convs = Vec::with_capacity(layers);
        let mut cin = cfg.channels;
        for i in 0..layers {
            let cout = 32 << i;
            let name = format!("encoder.{}", 2 * i);
            let w = src.take(&format!("{name}.weight"), &[cout, cin, 4, 4], Init::XavierUniform)?;
            let b = src.take(&format!("{name}.bias"), &[cout], Init::Constant(0.0))?;
            convs.push(DownConv {
                weight: Param::from_tensor(tensor(w, [cout, cin, 4, 4], device)),
                bias: Param::from_tensor(tensor(b, [cout], device)),
            });
            cin = cout;
        }
        let side = cfg.bottleneck_side();
        let flat = cin * side * side;
        let head = Dense::load(
            src,
            &format!("encoder.{}", 2 * layers + 1),
            flat,
            2 * cfg.latent_dim,
            true,
            (Init::XavierUniform, Init::Constant(0.0)),
            device,
        )?;
        Ok(Self {
            convs,
            head,
            latent_dim: cfg.latent_dim,
            input: [cfg.channels, cfg.resolution, cfg.resolution],
        })
    }

    /// Checks an image batch `(B, C, H, W)` against the model.
    pub fn check_input(&self, dims: [usize; 4]) -> Result<(), ModelError> {
        if dims[1..] != self.input {
            return Err(ModelError::Input(format!(
                "images are {}x{}x{} (channels x height x width), the model expects {}x{}x{}",
                dims[1], dims[2], dims[3], self.input[0], self.input[1], self.input[2]
            )));
        }
        Ok(())
    }

    /// Mean and log-variance `(B, L)` of images `(B, C, H, W)` in `[0, 1]`.
    pub fn forward(&self, x: Tensor<4>) -> (Tensor<2>, Tensor<2>) {
        let mut h = x;
        for conv in &self.convs {
            h = leaky_relu(conv.forward(h), SLOPE);
        }
        let out = self.head.forward(h.flatten(1, 3));
        let l = self.latent_dim;
        (out.clone().narrow(1, 0, l), out.narrow(1, l, l))
    }

    /// The mean and its directional derivative along `x_dot`: `(mu, J_mu(x) x_dot)`, exactly.
    pub fn jvp(&self, x: Tensor<4>, x_dot: Tensor<4>) -> (Tensor<2>, Tensor<2>) {
        let (mu, _, mu_dot) = self.forward_with_jvp(x, x_dot);
        (mu, mu_dot)
    }

    /// Mean, log-variance and the mean's directional derivative along `x_dot`, in one pass.
    pub fn forward_with_jvp(&self, x: Tensor<4>, x_dot: Tensor<4>) -> (Tensor<2>, Tensor<2>, Tensor<2>) {
        let mut h = x;
        let mut t = x_dot;
        for conv in &self.convs {
            let pre = conv.forward(h);
            let slope = pre
                .clone()
                .greater_elem(0.0)
                .float()
                .mul_scalar(1.0 - SLOPE)
                .add_scalar(SLOPE);
            t = conv.forward_tangent(t) * slope;
            h = leaky_relu(pre, SLOPE);
        }
        let l = self.latent_dim;
        let out = self.head.forward(h.flatten(1, 3));
        let w = self.head.weight.val().narrow(1, 0, l);
        let mu_dot = t.flatten(1, 3).matmul(w);
        (out.clone().narrow(1, 0, l), out.narrow(1, l, l), mu_dot)
    }
}

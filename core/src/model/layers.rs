//! Small building blocks shared by the encoder, decoders and dynamics.
//!
//! Parameters are stored in the layout the computation wants (dense weights `(in, out)` so
//! that `x @ W` needs no transpose; 1x1 convolutions `(out, in)` so that an NCHW feature map
//! flattened to `(B, in, H*W)` is multiplied from the left), and converted from PyTorch's
//! layout once, at construction.

use burn::module::Param;
use burn::prelude::*;
use burn::tensor::activation;

use super::ModelError;
use super::config::Activation;
use super::params::{Init, ParamSource, tensor, transpose};

/// LeakyReLU as `s x + (1 - s) relu(x)`: the same function, but burn's autodiff has a
/// dedicated ReLU backward, while its LeakyReLU is built from `mask_where`, whose backward
/// was 17 % of a VON training step (measured with perf; the step went from 1.8 s to 1.05 s).
pub fn leaky_relu<const D: usize>(x: Tensor<D>, slope: f64) -> Tensor<D> {
    x.clone().mul_scalar(slope) + activation::relu(x).mul_scalar(1.0 - slope)
}

/// Applies an activation.
pub fn activate<const D: usize>(x: Tensor<D>, a: Activation) -> Tensor<D> {
    match a {
        Activation::LeakyRelu { slope } => leaky_relu(x, slope),
        Activation::Gelu => activation::gelu(x),
        Activation::Relu => activation::relu(x),
        Activation::Tanh => activation::tanh(x),
    }
}

/// A fully connected layer `y = x W + b` with `W` stored `(in, out)`.
#[derive(Module, Debug)]
pub struct Dense {
    /// Weight `(in, out)`.
    pub weight: Param<Tensor<2>>,
    /// Bias `(out)`, if the layer has one.
    pub bias: Option<Param<Tensor<1>>>,
}

impl Dense {
    /// Builds from PyTorch `name.weight (out, in)` and (if `bias`) `name.bias (out)`.
    pub fn load(
        src: &mut dyn ParamSource,
        name: &str,
        inputs: usize,
        outputs: usize,
        bias: bool,
        init: (Init, Init),
        device: &Device,
    ) -> Result<Self, ModelError> {
        let w = src.take(&format!("{name}.weight"), &[outputs, inputs], init.0)?;
        let weight = Param::from_tensor(tensor(transpose(&w, outputs, inputs), [inputs, outputs], device));
        let bias = if bias {
            let b = src.take(&format!("{name}.bias"), &[outputs], init.1)?;
            Some(Param::from_tensor(tensor(b, [outputs], device)))
        } else {
            None
        };
        Ok(Self { weight, bias })
    }

    /// `x (B, in) -> (B, out)`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let y = x.matmul(self.weight.val());
        match &self.bias {
            Some(b) => y + b.val().unsqueeze_dim(0),
            None => y,
        }
    }
}

/// A multilayer perceptron whose PyTorch layers sit at `nn.Sequential` indices 0, 2, 4, ...
/// (activations in between).
#[derive(Module, Debug)]
pub struct Mlp {
    /// Dense layers, input first; the activation follows every layer but the last.
    pub layers: Vec<Dense>,
    /// Nonlinearity after every layer but the last.
    #[module(skip)]
    pub activation: Activation,
}

impl Mlp {
    /// Builds `inputs -> hidden... -> outputs` from `prefix.{0,2,4..}` with PyTorch's default init
    /// (or `init` if given, for every layer).
    #[allow(clippy::too_many_arguments)]
    pub fn load(
        src: &mut dyn ParamSource,
        prefix: &str,
        inputs: usize,
        hidden: &[usize],
        outputs: usize,
        activation: Activation,
        init: Option<(Init, Init)>,
        device: &Device,
    ) -> Result<Self, ModelError> {
        let mut sizes = vec![inputs];
        sizes.extend_from_slice(hidden);
        sizes.push(outputs);
        let layers = sizes
            .windows(2)
            .enumerate()
            .map(|(i, w)| {
                let fan_in = w[0];
                let init = init.unwrap_or((Init::TorchDefault { fan_in }, Init::TorchDefault { fan_in }));
                Dense::load(src, &format!("{prefix}.{}", 2 * i), w[0], w[1], true, init, device)
            })
            .collect::<Result<_, _>>()?;
        Ok(Self { layers, activation })
    }

    /// `x (B, in) -> (B, out)`.
    pub fn forward(&self, mut x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len().saturating_sub(1);
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                x = activate(x, self.activation);
            }
        }
        x
    }
}

/// A 1x1 convolution as a channel matrix product on flattened feature maps.
#[derive(Module, Debug)]
pub struct Pointwise {
    /// Weight `(out, in)` (PyTorch's `(out, in, 1, 1)` squeezed).
    pub weight: Param<Tensor<2>>,
    /// Bias `(out)`.
    pub bias: Param<Tensor<1>>,
}

impl Pointwise {
    /// Builds from PyTorch `name.weight (out, in, 1, 1)` and `name.bias (out)`, Xavier init.
    pub fn load(
        src: &mut dyn ParamSource,
        name: &str,
        inputs: usize,
        outputs: usize,
        device: &Device,
    ) -> Result<Self, ModelError> {
        let w = src.take(&format!("{name}.weight"), &[outputs, inputs, 1, 1], Init::XavierUniform)?;
        let b = src.take(&format!("{name}.bias"), &[outputs], Init::Constant(0.0))?;
        Ok(Self {
            weight: Param::from_tensor(tensor(w, [outputs, inputs], device)),
            bias: Param::from_tensor(tensor(b, [outputs], device)),
        })
    }

    /// Rows `x (N, in) -> (N, out)` (channels last: one row per pixel).
    pub fn forward_rows(&self, x: Tensor<2>) -> Tensor<2> {
        x.matmul(self.weight.val().transpose()) + self.bias.val().unsqueeze_dim(0)
    }

    /// `x (B, in, P) -> (B, out, P)`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let w = self.weight.val().unsqueeze_dim::<3>(0);
        w.matmul(x) + self.bias.val().reshape([1, -1, 1])
    }
}

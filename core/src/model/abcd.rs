//! The attention broadcast decoder (ABCD).
//!
//! Every latent is broadcast over the image with the pixel coordinates `(y, x)` in
//! `linspace(-1, 1)`; a 1x1-conv network turns them into one attention logit per map (one map
//! per latent, or per 2-D oscillator node), a constant background logit is appended and a
//! softmax over maps gives the attention. Each latent dimension `i` has a feature vector
//! `w_i z_i + b_i` (`Linear(1, F)`); a node's feature is the concatenation of its dimensions'.
//! The attention-weighted sum of node features (plus a learned per-pixel background feature
//! map) and the coordinates go through a 1x1-conv pixel decoder with a sigmoid.
//!
//! Hot path, written to be fast in any backend: 1x1 convolutions are channel matrix products
//! on `(B, C, H*W)`; the first attention layer is split into a per-sample latent term and a
//! per-pixel coordinate term; node features are constant over pixels, so the weighted sum is
//! one `(F_node, maps) x (maps, H*W)` product per sample. No `(B, maps, H, W, F)` tensor is
//! ever built.

use burn::module::Param;
use burn::prelude::*;
use burn::tensor::activation::{leaky_relu, sigmoid, softmax};

use super::config::{AbcdConfig, ModelConfig};
use super::layers::Pointwise;
use super::params::{tensor, Init, ParamSource};
use super::ModelError;

const SLOPE: f64 = 0.2;

/// Attention maps of a batch.
#[derive(Debug, Clone)]
pub struct Attention {
    /// Per-map weights `(B, maps, H, W)`.
    pub maps: Tensor<4>,
    /// Background weight `(B, 1, H, W)`.
    pub background: Tensor<4>,
}

/// The ABCD.
#[derive(Module, Debug)]
pub struct Abcd {
    /// Attention network (first layer takes `[z, y, x]`).
    pub attention_net: Vec<Pointwise>,
    /// Feature expander weights `(L, F)` (from `latent_expanders.i.weight (F, 1)`).
    pub expander_weight: Param<Tensor<2>>,
    /// Feature expander biases `(L, F)`.
    pub expander_bias: Param<Tensor<2>>,
    /// Background features `(F * dims_per_map, H * W)`.
    pub background_features: Param<Tensor<2>>,
    /// Pixel decoder; input `F * dims_per_map + 2` channels.
    pub pixel_decoder: Vec<Pointwise>,
    /// 2-D nodes only: scale, rotation and bias mapping node latents to image coordinates.
    pub coord_scale: Option<Param<Tensor<1>>>,
    /// Rotation angle (1 element).
    pub coord_rotation: Option<Param<Tensor<1>>>,
    /// Bias (2 elements).
    pub coord_bias: Option<Param<Tensor<1>>>,
    #[module(skip)]
    cfg: AbcdConfig,
    #[module(skip)]
    latent_dim: usize,
    #[module(skip)]
    side: usize,
    #[module(skip)]
    channels: usize,
}

/// `(2, S*S)` coordinates: row 0 is `y` (down the image), row 1 is `x`, `linspace(-1, 1, S)`
/// with `ij` indexing, as the authors' decoder.
pub fn coordinate_grid(side: usize) -> Vec<f32> {
    let lin = |i: usize| if side == 1 { -1.0 } else { -1.0 + 2.0 * i as f32 / (side - 1) as f32 };
    let mut out = vec![0.0; 2 * side * side];
    for r in 0..side {
        for c in 0..side {
            out[r * side + c] = lin(r);
            out[side * side + r * side + c] = lin(c);
        }
    }
    out
}

impl Abcd {
    /// Builds from the authors' names `decoder.attention_net.{0,2,4,6}`,
    /// `decoder.latent_expanders.{i}`, `decoder.background_features`, `decoder.decoder.{0,2,4,6}`
    /// (and `decoder.coord_*` for 2-D nodes). Xavier weights and zero biases, background
    /// features `N(0, 1)`.
    pub fn load(cfg: &ModelConfig, a: &AbcdConfig, src: &mut dyn ParamSource, device: &Device) -> Result<Self, ModelError> {
        let l = cfg.latent_dim;
        let maps = l / a.dims_per_map;
        let f = a.feature_dim;
        let fd = f * a.dims_per_map;
        let side = cfg.resolution;
        let mut sizes = vec![l + 2];
        sizes.extend_from_slice(&a.attention_hidden);
        sizes.push(maps);
        let attention_net = sizes
            .windows(2)
            .enumerate()
            .map(|(i, w)| Pointwise::load(src, &format!("decoder.attention_net.{}", 2 * i), w[0], w[1], device))
            .collect::<Result<Vec<_>, _>>()?;
        let mut ew = Vec::with_capacity(l * f);
        let mut eb = Vec::with_capacity(l * f);
        for i in 0..l {
            ew.extend(src.take(&format!("decoder.latent_expanders.{i}.weight"), &[f, 1], Init::XavierUniform)?);
            eb.extend(src.take(&format!("decoder.latent_expanders.{i}.bias"), &[f], Init::Constant(0.0))?);
        }
        let bg = src.take("decoder.background_features", &[1, fd, side, side], Init::Normal { std: 1.0 })?;
        let mut sizes = vec![fd + 2];
        sizes.extend_from_slice(&a.decoder_hidden);
        sizes.push(cfg.channels);
        let pixel_decoder = sizes
            .windows(2)
            .enumerate()
            .map(|(i, w)| Pointwise::load(src, &format!("decoder.decoder.{}", 2 * i), w[0], w[1], device))
            .collect::<Result<Vec<_>, _>>()?;
        let (coord_scale, coord_rotation, coord_bias) = if a.dims_per_map == 2 {
            let s = src.take("decoder.coord_scale", &[2], Init::Constant(1.0))?;
            let r = src.take("decoder.coord_rotation", &[], Init::Constant(0.0))?;
            let b = src.take("decoder.coord_bias", &[1, 1, 2], Init::Constant(0.0))?;
            (
                Some(Param::from_tensor(tensor(s, [2], device))),
                Some(Param::from_tensor(tensor(r, [1], device))),
                Some(Param::from_tensor(tensor(b, [2], device))),
            )
        } else {
            (None, None, None)
        };
        Ok(Self {
            attention_net,
            expander_weight: Param::from_tensor(tensor(ew, [l, f], device)),
            expander_bias: Param::from_tensor(tensor(eb, [l, f], device)),
            background_features: Param::from_tensor(tensor(bg, [fd, side * side], device)),
            pixel_decoder,
            coord_scale,
            coord_rotation,
            coord_bias,
            cfg: a.clone(),
            latent_dim: l,
            side,
            channels: cfg.channels,
        })
    }

    /// Number of attention maps.
    pub fn maps(&self) -> usize {
        self.latent_dim / self.cfg.dims_per_map
    }

    fn coords(&self, device: &Device) -> Tensor<2> {
        tensor(coordinate_grid(self.side), [2, self.side * self.side], device)
    }

    /// Softmax weights `(B, maps + 1, P)` (background last).
    fn weights(&self, z: Tensor<2>, coords: Tensor<2>) -> Tensor<3> {
        let device = z.device();
        let [b, l] = z.dims();
        let p = self.side * self.side;
        let first = &self.attention_net[0];
        let w = first.weight.val(); // (H1, L + 2)
        let h1 = w.dims()[0];
        let latent_term = z.matmul(w.clone().narrow(1, 0, l).transpose()); // (B, H1)
        let coord_term = w.narrow(1, l, 2).matmul(coords); // (H1, P)
        let mut h: Tensor<3> = latent_term.reshape([b, h1, 1])
            + coord_term.reshape([1, h1, p])
            + first.bias.val().reshape([1, h1, 1]);
        h = leaky_relu(h, SLOPE);
        let last = self.attention_net.len() - 1;
        for (i, layer) in self.attention_net.iter().enumerate().skip(1) {
            h = layer.forward(h);
            if i < last {
                h = leaky_relu(h, SLOPE);
            }
        }
        let background = Tensor::full([b, 1, p], self.cfg.background_logit, &device);
        softmax(Tensor::cat(vec![h, background], 1), 1)
    }

    /// Attention maps and background weight for latents `(B, L)`.
    pub fn attention(&self, z: Tensor<2>) -> Attention {
        let [b, _] = z.dims();
        let m = self.maps();
        let s = self.side;
        let coords = self.coords(&z.device());
        let weights = self.weights(z, coords);
        Attention {
            maps: weights.clone().narrow(1, 0, m).reshape([b, m, s, s]),
            background: weights.narrow(1, m, 1).reshape([b, 1, s, s]),
        }
    }

    /// Images `(B, C, H, W)` in `[0, 1]` from latents `(B, L)`.
    pub fn forward(&self, z: Tensor<2>) -> Tensor<4> {
        let device = z.device();
        let [b, l] = z.dims();
        let m = self.maps();
        let p = self.side * self.side;
        let f = self.cfg.feature_dim;
        let fd = f * self.cfg.dims_per_map;
        // One coordinate grid per call, shared by the attention net and the pixel decoder.
        let coords = self.coords(&device);
        let weights = self.weights(z.clone(), coords.clone());
        // Node features (B, maps, F_node): w_i z_i + b_i, a node's dimensions concatenated.
        let features: Tensor<3> = z.reshape([b, l, 1]) * self.expander_weight.val().unsqueeze_dim(0)
            + self.expander_bias.val().unsqueeze_dim(0);
        let features = features.reshape([b, m, fd]);
        let attended = features.swap_dims(1, 2).matmul(weights.clone().narrow(1, 0, m)) // (B, Fd, P)
            + self.background_features.val().unsqueeze_dim::<3>(0) * weights.narrow(1, m, 1);
        let coords = coords.unsqueeze_dim::<3>(0).expand([b, 2, p]);
        let mut h = Tensor::cat(vec![attended, coords], 1);
        let last = self.pixel_decoder.len() - 1;
        for (i, layer) in self.pixel_decoder.iter().enumerate() {
            h = layer.forward(h);
            h = if i < last { leaky_relu(h, SLOPE) } else { sigmoid(h) };
        }
        h.reshape([b, self.channels, self.side, self.side])
    }
}

/// Centres of mass `(B, maps, 2)` as `(y, x)` in `[-1, 1]` of attention maps `(B, maps, H, W)`,
/// weighting pixels by the squared attention (as the authors).
pub fn attention_centres(maps: Tensor<4>) -> Tensor<3> {
    let [b, m, h, w] = maps.dims();
    let device = maps.device();
    let grid = tensor(coordinate_grid(h.max(w)), [2, h * w], &device); // square maps
    let sq = maps.powi_scalar(2).reshape([b * m, h * w]);
    let total = sq.clone().sum_dim(1).add_scalar(1e-8); // (B*M, 1)
    let moments = sq.matmul(grid.transpose()); // (B*M, 2)
    (moments / total).reshape([b, m, 2])
}

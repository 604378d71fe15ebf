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
use burn::tensor::activation::{sigmoid, softmax};

use super::ModelError;
use super::config::{AbcdConfig, ModelConfig};
use super::layers::{Pointwise, leaky_relu};
use super::params::{Init, ParamSource, tensor};

const SLOPE: f64 = 0.2;

/// Attention maps of a batch.
#[derive(Debug, Clone)]
pub struct Attention {
    /// Per-map weights `(B, maps, H, W)`.
    pub maps: Tensor<4>,
    /// Background weight `(B, 1, H, W)`.
    pub background: Tensor<4>,
}

/// The attention broadcast decoder: attention maps and a background map that broadcast per-map features to pixels.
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
    let lin = |i: usize| {
        if side == 1 {
            -1.0
        } else {
            -1.0 + 2.0 * i as f32 / (side - 1) as f32
        }
    };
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
    pub fn load(
        cfg: &ModelConfig,
        a: &AbcdConfig,
        src: &mut dyn ParamSource,
        device: &Device,
    ) -> Result<Self, ModelError> {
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
            ew.extend(src.take(
                &format!("decoder.latent_expanders.{i}.weight"),
                &[f, 1],
                Init::XavierUniform,
            )?);
            eb.extend(src.take(&format!("decoder.latent_expanders.{i}.bias"), &[f], Init::Constant(0.0))?);
        }
        let bg = src.take(
            "decoder.background_features",
            &[1, fd, side, side],
            Init::Normal { std: 1.0 },
        )?;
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

    /// The decoder's config.
    pub fn config(&self) -> &AbcdConfig {
        &self.cfg
    }

    /// Number of attention maps.
    pub fn maps(&self) -> usize {
        self.latent_dim / self.cfg.dims_per_map
    }

    /// Pixel coordinates as rows `(P, 2)`: `(y, x)` per pixel.
    fn coords(&self, device: &Device) -> Tensor<2> {
        tensor(coordinate_grid(self.side), [2, self.side * self.side], device).transpose()
    }

    /// Attention logits as rows `(B * P, maps)` (without the background), and their
    /// directional derivative along `z_dot` when given (forward mode through the 1x1 network;
    /// exact, the network is piecewise linear).
    ///
    /// Every 1x1 convolution runs on "rows" (one row per pixel of every sample, channels
    /// last) as one large matrix product `(B * P, in) x (in, out)`, forward and backward.
    fn logits(&self, z: Tensor<2>, z_dot: Option<Tensor<2>>, coords: Tensor<2>) -> (Tensor<2>, Option<Tensor<2>>) {
        let [b, l] = z.dims();
        let p = self.side * self.side;
        let first = &self.attention_net[0];
        let w = first.weight.val(); // (H1, L + 2)
        let h1 = w.dims()[0];
        let wz = w.clone().narrow(1, 0, l).transpose(); // (L, H1)
        let latent_term = z.matmul(wz.clone()); // (B, H1)
        let coord_term = coords.matmul(w.narrow(1, l, 2).transpose()); // (P, H1)
        let pre: Tensor<3> =
            latent_term.reshape([b, 1, h1]) + coord_term.reshape([1, p, h1]) + first.bias.val().reshape([1, 1, h1]);
        let slope = |pre: &Tensor<2>| {
            pre.clone()
                .greater_elem(0.0)
                .float()
                .mul_scalar(1.0 - SLOPE)
                .add_scalar(SLOPE)
        };
        let pre: Tensor<2> = pre.reshape([b * p, h1]);
        let mut t: Option<Tensor<2>> = z_dot.map(|zd| {
            let s: Tensor<3> = slope(&pre).reshape([b, p, h1]);
            (zd.matmul(wz).reshape([b, 1, h1]) * s).reshape([b * p, h1])
        });
        let mut h = leaky_relu(pre, SLOPE);
        let last = self.attention_net.len() - 1;
        for (i, layer) in self.attention_net.iter().enumerate().skip(1) {
            let pre = layer.forward_rows(h);
            let wt = layer.weight.val().transpose();
            if i < last {
                t = t.map(|t| t.matmul(wt) * slope(&pre));
                h = leaky_relu(pre, SLOPE);
            } else {
                t = t.map(|t| t.matmul(wt));
                h = pre;
            }
        }
        (h, t)
    }

    /// Softmax weights as rows `(B * P, maps + 1)` (background last), with optional additive
    /// noise `(B, P, maps + 1)` on the logits (Gumbel noise in training).
    fn weights(&self, z: Tensor<2>, coords: Tensor<2>, noise: Option<Tensor<3>>) -> Tensor<2> {
        let device = z.device();
        let [b, _] = z.dims();
        let p = self.side * self.side;
        let (h, _) = self.logits(z, None, coords);
        let background = Tensor::full([b * p, 1], self.cfg.background_logit, &device);
        let logits = Tensor::cat(vec![h, background], 1);
        let logits = match noise {
            Some(n) => {
                let [nb, np, nm] = n.dims();
                logits + n.reshape([nb * np, nm])
            }
            None => logits,
        };
        softmax(logits, 1)
    }

    /// Attention maps `(B, maps, H, W)` at `z` and their time derivative along `z_dot`
    /// (the softmax's Jacobian applied to the logits' directional derivative; the background
    /// logit is constant).
    pub fn attention_with_tangent(&self, z: Tensor<2>, z_dot: Tensor<2>) -> (Tensor<4>, Tensor<4>) {
        let device = z.device();
        let [b, _] = z.dims();
        let m = self.maps();
        let s = self.side;
        let p = s * s;
        let coords = self.coords(&device);
        let (h, t) = self.logits(z, Some(z_dot), coords);
        let t = t.expect("tangent requested");
        let background = Tensor::full([b * p, 1], self.cfg.background_logit, &device);
        let w = softmax(Tensor::cat(vec![h, background], 1), 1).narrow(1, 0, m); // (BP, M)
        let mean_t = (w.clone() * t.clone()).sum_dim(1); // (BP, 1)
        let w_dot = w.clone() * (t - mean_t);
        let maps = |x: Tensor<2>| x.reshape([b, p, m]).swap_dims(1, 2).reshape([b, m, s, s]);
        (maps(w), maps(w_dot))
    }

    /// Maps 2-D node latents `(B, nodes, 2)` to image coordinates with the learned scale,
    /// rotation and bias (`p = R(theta) (s * q) + b`, the bias only if `with_bias`, e.g. not
    /// for velocities); identity for 1-D nodes.
    pub fn node_positions(&self, q: Tensor<3>, with_bias: bool) -> Tensor<3> {
        match (&self.coord_scale, &self.coord_rotation, &self.coord_bias) {
            (Some(scale), Some(rot), Some(bias)) => {
                let [b, n, _] = q.dims();
                let sq = q * scale.val().reshape([1, 1, 2]);
                let th = rot.val();
                let (c, s) = (th.clone().cos(), th.sin());
                // Rows of R^T so that p = sq R^T: [[c, s], [-s, c]].
                let rt: Tensor<2> = Tensor::cat(vec![c.clone(), s.clone(), s.neg(), c], 0).reshape([2, 2]);
                let p = sq.reshape([b * n, 2]).matmul(rt).reshape([b, n, 2]);
                if with_bias {
                    p + bias.val().reshape([1, 1, 2])
                } else {
                    p
                }
            }
            _ => q,
        }
    }

    /// Attention maps and background weight for latents `(B, L)`.
    pub fn attention(&self, z: Tensor<2>) -> Attention {
        let [b, _] = z.dims();
        let m = self.maps();
        let s = self.side;
        let coords = self.coords(&z.device());
        let weights = self.weights(z, coords, None).reshape([b, s * s, m + 1]).swap_dims(1, 2); // (B, M + 1, P)
        Attention {
            maps: weights.clone().narrow(1, 0, m).reshape([b, m, s, s]),
            background: weights.narrow(1, m, 1).reshape([b, 1, s, s]),
        }
    }

    /// Images `(B, C, H, W)` in `[0, 1]` from latents `(B, L)`.
    pub fn forward(&self, z: Tensor<2>) -> Tensor<4> {
        self.forward_with_noise(z, None)
    }

    /// [`forward`](Self::forward) with additive noise `(B, H * W, maps + 1)` on the attention
    /// logits (the optional Gumbel noise of training).
    pub fn forward_with_noise(&self, z: Tensor<2>, noise: Option<Tensor<3>>) -> Tensor<4> {
        self.forward_parts(z, noise).0
    }

    /// Images and the attention maps `(B, maps, H, W)` they were composed with, from one pass
    /// (the live view draws the oscillators without a second attention evaluation).
    pub fn forward_with_attention(&self, z: Tensor<2>) -> (Tensor<4>, Tensor<4>) {
        let [b, _] = z.dims();
        let (m, s) = (self.maps(), self.side);
        let (img, weights) = self.forward_parts(z, None);
        let maps = weights.narrow(2, 0, m).swap_dims(1, 2).reshape([b, m, s, s]);
        (img, maps)
    }

    fn forward_parts(&self, z: Tensor<2>, noise: Option<Tensor<3>>) -> (Tensor<4>, Tensor<3>) {
        let device = z.device();
        let [b, l] = z.dims();
        let m = self.maps();
        let p = self.side * self.side;
        let f = self.cfg.feature_dim;
        let fd = f * self.cfg.dims_per_map;
        // One coordinate grid per call, shared by the attention net and the pixel decoder.
        let coords = self.coords(&device); // (P, 2)
        let weights = self.weights(z.clone(), coords.clone(), noise).reshape([b, p, m + 1]);
        // Node features (B, maps, F_node): w_i z_i + b_i, a node's dimensions concatenated.
        let features: Tensor<3> = z.reshape([b, l, 1]) * self.expander_weight.val().unsqueeze_dim(0)
            + self.expander_bias.val().unsqueeze_dim(0);
        let features = features.reshape([b, m, fd]);
        // Node features are constant over pixels: one (P, maps) x (maps, Fd) product per sample.
        let attended = weights.clone().narrow(2, 0, m).matmul(features) // (B, P, Fd)
            + self.background_features.val().transpose().unsqueeze_dim::<3>(0)
                * weights.clone().narrow(2, m, 1);
        // First pixel layer split like the attention net's: features through the weight's
        // feature columns, plus a per-pixel coordinate term shared by the batch (no concat).
        let first = &self.pixel_decoder[0];
        let w = first.weight.val(); // (D1, Fd + 2)
        let d1 = w.dims()[0];
        let feature_term = attended
            .reshape([b * p, fd])
            .matmul(w.clone().narrow(1, 0, fd).transpose()); // (BP, D1)
        let coord_term = coords.matmul(w.narrow(1, fd, 2).transpose()) + first.bias.val().unsqueeze_dim(0); // (P, D1)
        let pre: Tensor<3> = feature_term.reshape([b, p, d1]) + coord_term.unsqueeze_dim::<3>(0);
        let mut h: Tensor<2> = pre.reshape([b * p, d1]);
        let last = self.pixel_decoder.len() - 1;
        h = if last == 0 { sigmoid(h) } else { leaky_relu(h, SLOPE) };
        for (i, layer) in self.pixel_decoder.iter().enumerate().skip(1) {
            h = layer.forward_rows(h);
            h = if i < last { leaky_relu(h, SLOPE) } else { sigmoid(h) };
        }
        let out: Tensor<3> = h.reshape([b, p, self.channels]);
        let out = if self.channels == 1 {
            out.reshape([b, 1, p])
        } else {
            out.swap_dims(1, 2)
        };
        (out.reshape([b, self.channels, self.side, self.side]), weights)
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

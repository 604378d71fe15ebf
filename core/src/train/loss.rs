//! The training losses of the control paper (as in the authors' public code), each returned separately.
//!
//! `total = recon_static + beta KL + lam_o recon_dyn + lam_z dyn + lam_steady steady
//!  + lam_attn consistency + lam_attn_pos coupling`.

use burn::prelude::*;
use serde::{Deserialize, Serialize};

use super::config::LossWeights;
use super::data::Batch;
use crate::model::abcd::coordinate_grid;
use crate::model::params::tensor;
use crate::model::{Abcd, DynamicsConfig, LatentModel};

/// The value of every term (and the weighted total) for one batch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LossValues {
    /// Weighted sum.
    pub total: f64,
    /// `MSE(decode(z ~ q(z|o)), o)`.
    pub recon_static: f64,
    /// KL divergence to `N(z0, I)`.
    pub kl: f64,
    /// Multi-step image reconstruction.
    pub recon_dyn: f64,
    /// Multi-step latent consistency (positions and `dt`-scaled velocities).
    pub dynamics: f64,
    /// Rest-state loss.
    pub steady: f64,
    /// Attention consistency.
    pub attn_consistency: f64,
    /// Attention coupling.
    pub attn_coupling: f64,
}

impl LossValues {
    /// Names of the fields, in CSV order.
    pub const NAMES: [&'static str; 8] = [
        "total",
        "recon_static",
        "kl",
        "recon_dyn",
        "dynamics",
        "steady",
        "attn_consistency",
        "attn_coupling",
    ];

    /// The values in [`NAMES`](Self::NAMES) order.
    pub fn to_array(&self) -> [f64; 8] {
        [
            self.total,
            self.recon_static,
            self.kl,
            self.recon_dyn,
            self.dynamics,
            self.steady,
            self.attn_consistency,
            self.attn_coupling,
        ]
    }

    /// Element-wise `self + w * other` (for running means).
    pub fn add_scaled(&mut self, other: &LossValues, w: f64) {
        self.total += w * other.total;
        self.recon_static += w * other.recon_static;
        self.kl += w * other.kl;
        self.recon_dyn += w * other.recon_dyn;
        self.dynamics += w * other.dynamics;
        self.steady += w * other.steady;
        self.attn_consistency += w * other.attn_consistency;
        self.attn_coupling += w * other.attn_coupling;
    }
}

/// The loss terms as tensors (graph attached when the model is on an autodiff device).
pub struct LossTensors {
    /// Weighted sum, `(1)`.
    pub total: Tensor<1>,
    /// Terms in [`LossValues::NAMES`] order after `total`, `(1)` each.
    pub terms: [Tensor<1>; 7],
}

impl LossTensors {
    /// Reads every term.
    pub fn values(&self) -> LossValues {
        let v = |t: &Tensor<1>| t.clone().into_scalar::<f32>() as f64;
        LossValues {
            total: v(&self.total),
            recon_static: v(&self.terms[0]),
            kl: v(&self.terms[1]),
            recon_dyn: v(&self.terms[2]),
            dynamics: v(&self.terms[3]),
            steady: v(&self.terms[4]),
            attn_consistency: v(&self.terms[5]),
            attn_coupling: v(&self.terms[6]),
        }
    }
}

/// Random inputs of one loss evaluation, drawn by the caller (seeded) so that a run is
/// reproducible and resumable.
pub struct Noise {
    /// Standard normal `(B, L)` for the reparameterised sample.
    pub eps: Tensor<2>,
    /// Gumbel noise on the attention logits for the static decode `(B, P, maps + 1)` and for
    /// the multi-step decode `(n (B - n), P, maps + 1)`, if enabled.
    pub gumbel: Option<(Tensor<3>, Tensor<3>)>,
}

fn mse<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> Tensor<1> {
    (a - b).powi_scalar(2).mean()
}

/// `0.1 x + 0.9 x.detach()`: the value of `x` with a tenth of its gradient.
fn scale_grad<const D: usize>(x: Tensor<D>, s: f64) -> Tensor<D> {
    x.clone().mul_scalar(s) + x.detach().mul_scalar(1.0 - s)
}

/// Evaluates every loss term on a batch with multi-step horizon `horizon`. `rest` is a
/// batch of rest frames (images and inputs) for the rest-state loss.
pub fn losses(
    model: &LatentModel,
    batch: &Batch,
    rest: Option<&Batch>,
    horizon: usize,
    w: &LossWeights,
    noise: Noise,
) -> LossTensors {
    let l = model.config().latent_dim;
    let device = batch.images.device();
    let (mu, logvar, mu_dot) = model
        .encoder
        .forward_with_jvp(batch.images.clone(), batch.images_dot.clone());
    let z0 = model.rest_position(&device).reshape([1, l]);
    let kl = kl_to_rest(model, &mu, &logvar, &z0);
    // Static reconstruction from a sampled latent.
    let (g_static, g_dyn) = noise.gumbel.unzip();
    let z_sample = mu.clone() + logvar.mul_scalar(0.5).exp() * noise.eps;
    let recon_static = mse(
        model.decode_with_noise(z_sample, g_static),
        batch.images.clone(),
    );
    let rollout = roll_out(model, batch, &mu, &mu_dot, horizon);
    let dyn_loss = rollout.latent.clone();
    let recon_dyn = decode_rollout(model, rollout, g_dyn);
    let steady = match rest {
        Some(r) if w.lam_steady > 0.0 => steady_loss(model, r, &z0),
        _ => zero(&device),
    };
    let (consistency, coupling) = match model.decoder.abcd() {
        Some(abcd) if w.lam_attn > 0.0 || w.lam_attn_pos > 0.0 => {
            attention_losses(abcd, batch, &mu, &mu_dot, w)
        }
        _ => (zero(&device), zero(&device)),
    };

    let total = recon_static.clone()
        + kl.clone().mul_scalar(w.beta)
        + recon_dyn.clone().mul_scalar(w.lam_o)
        + dyn_loss.clone().mul_scalar(w.lam_z)
        + steady.clone().mul_scalar(w.lam_steady)
        + consistency.clone().mul_scalar(w.lam_attn)
        + coupling.clone().mul_scalar(w.lam_attn_pos);
    LossTensors {
        total,
        terms: [
            recon_static,
            kl,
            recon_dyn,
            dyn_loss,
            steady,
            consistency,
            coupling,
        ],
    }
}

fn zero(device: &Device) -> Tensor<1> {
    Tensor::zeros([1], device)
}

/// KL of the encoder's posterior to `N(z0, I)` with the VON's learned rest `z0` detached,
/// else to `N(0, I)`.
fn kl_to_rest(model: &LatentModel, mu: &Tensor<2>, logvar: &Tensor<2>, z0: &Tensor<2>) -> Tensor<1> {
    let learn_rest = matches!(
        model.config().dynamics,
        DynamicsConfig::Oscillator {
            learn_rest: true,
            ..
        }
    );
    let centre = if learn_rest {
        z0.clone().detach()
    } else {
        z0.zeros_like()
    };
    (logvar.clone().add_scalar(1.0) - (mu.clone() - centre).powi_scalar(2) - logvar.clone().exp())
        .mean()
        .mul_scalar(-0.5)
}

/// A multi-step rollout from every frame of a batch that has `n` successors.
struct Rollout {
    /// Latent loss: positions and `dt`-scaled velocities against the encoded successors,
    /// mean over the steps.
    latent: Tensor<1>,
    /// Predicted latents after each step, `(B - n, L)` each.
    predicted: Vec<Tensor<2>>,
    /// The observed successor frames, `(B - n, C, H, W)` each.
    observed: Vec<Tensor<4>>,
    /// Batch size `B`.
    batch: usize,
}

/// Rolls the dynamics out `min(horizon, B - 1)` steps from each start frame, driven by the
/// recorded inputs.
fn roll_out(model: &LatentModel, batch: &Batch, mu: &Tensor<2>, mu_dot: &Tensor<2>, horizon: usize) -> Rollout {
    let dt = model.config().dt;
    let [b, _, _, _] = batch.images.dims();
    let n = horizon.min(b - 1).max(1);
    let s = b - n;
    let (mut z, mut zd) = (mu.clone().narrow(0, 0, s), mu_dot.clone().narrow(0, 0, s));
    let mut latent = zero(&mu.device());
    let mut predicted = Vec::with_capacity(n);
    let mut observed = Vec::with_capacity(n);
    for k in 1..=n {
        let u = batch.inputs.clone().narrow(0, k - 1, s);
        let (zn, zdn) = model.dynamics.step(z, zd, u);
        latent = latent
            + mse(zn.clone(), mu.clone().narrow(0, k, s))
            + mse(
                zdn.clone().mul_scalar(dt),
                mu_dot.clone().narrow(0, k, s).mul_scalar(dt),
            );
        predicted.push(zn.clone());
        observed.push(batch.images.clone().narrow(0, k, s));
        z = zn;
        zd = zdn;
    }
    Rollout {
        latent: latent.div_scalar(n as f64),
        predicted,
        observed,
        batch: b,
    }
}

/// Image loss of the decoded rollout, mean over the steps. Decoded in chunks of about one
/// batch: a single decode of all n (B - n) latents builds intermediates of hundreds of MB,
/// which costs more in page faults than it saves.
fn decode_rollout(model: &LatentModel, r: Rollout, gumbel: Option<Tensor<3>>) -> Tensor<1> {
    let n = r.predicted.len();
    let s = r.batch - n;
    let chunk = (r.batch / s).max(1);
    let chunks = n.div_ceil(chunk);
    let noise: Vec<Option<Tensor<3>>> = match gumbel {
        Some(g) => (0..chunks)
            .map(|c| Some(g.clone().narrow(0, c * chunk * s, chunk.min(n - c * chunk) * s)))
            .collect(),
        None => vec![None; chunks],
    };
    let mut recon = zero(&r.latent.device());
    for (c, g) in (0..n).step_by(chunk).zip(noise) {
        let k = chunk.min(n - c);
        let z = Tensor::cat(r.predicted[c..c + k].to_vec(), 0);
        let o = Tensor::cat(r.observed[c..c + k].to_vec(), 0);
        recon = recon + mse(model.decode_with_noise(z, g), o).mul_scalar(k as f64);
    }
    recon.div_scalar(n as f64)
}

/// Rest state: the encoder maps rest frames to z0 and one step from (z0, 0) stays there.
fn steady_loss(model: &LatentModel, rest: &Batch, z0: &Tensor<2>) -> Tensor<1> {
    let dt = model.config().dt;
    let l = model.config().latent_dim;
    let [br, _, _, _] = rest.images.dims();
    let (mu_r, _) = model.encoder.forward(rest.images.clone());
    let z0b = z0.clone().expand([br, l]);
    let (z1, zd1) = model.dynamics.step(
        z0b.clone(),
        Tensor::zeros([br, l], &z0.device()),
        rest.inputs.clone(),
    );
    (mse(mu_r, z0b.clone()) + mse(z1, z0b) + zd1.mul_scalar(dt).powi_scalar(2).mean())
        .div_scalar(2.0)
}

/// The ABCD's attention terms: consistency (`|d attention/dt|` where the image does not
/// move) and, for 2-D nodes, the coupling of node and attention-centre radial velocities.
fn attention_losses(abcd: &Abcd, batch: &Batch, mu: &Tensor<2>, mu_dot: &Tensor<2>, w: &LossWeights) -> (Tensor<1>, Tensor<1>) {
    let device = mu.device();
    let (attn, attn_dot) = abcd.attention_with_tangent(mu.clone(), mu_dot.clone());
    let mut consistency = zero(&device);
    if w.lam_attn > 0.0 {
        let speed = batch.images_dot.clone().powi_scalar(2).sum_dim(1).sqrt(); // (B, 1, H, W)
        let max = speed.clone().max().add_scalar(1e-8).reshape([1, 1, 1, 1]);
        let weight = (speed / max).neg().add_scalar(1.0);
        consistency = (attn_dot.clone().abs() * weight).mean();
    }
    let mut coupling = zero(&device);
    if w.lam_attn_pos > 0.0 && abcd.config().dims_per_map == 2 {
        coupling = coupling_loss(abcd, mu.clone(), mu_dot.clone(), attn, attn_dot);
    }
    (consistency, coupling)
}

/// Relative radial velocity of every node pair, normalised by the pair's mean speed and
/// clamped to `[-1, 1]`. `p`, `v`: `(B, nodes, 2)`; returns `(B, pairs)`.
fn radial(p: Tensor<3>, v: Tensor<3>) -> Tensor<2> {
    let [b, nodes, _] = p.dims();
    let device = p.device();
    let pairs = nodes * (nodes - 1) / 2;
    let mut col = 0;
    let mut d = vec![0.0f32; nodes * pairs];
    let mut a = vec![0.0f32; nodes * pairs];
    for i in 0..nodes {
        for j in i + 1..nodes {
            d[i * pairs + col] = 1.0;
            d[j * pairs + col] = -1.0;
            a[i * pairs + col] = 0.5;
            a[j * pairs + col] = 0.5;
            col += 1;
        }
    }
    // Pair difference (+1, -1) and pair mean (1/2, 1/2) matrices `(nodes, pairs)`.
    let dmat = tensor(d, [nodes, pairs], &device).unsqueeze_dim::<3>(0);
    let amat = tensor(a, [nodes, pairs], &device).unsqueeze_dim::<3>(0);
    let r = p.swap_dims(1, 2).matmul(dmat.clone()); // (B, 2, pairs)
    let rv = v.clone().swap_dims(1, 2).matmul(dmat);
    let dist = r.clone().powi_scalar(2).sum_dim(1).add_scalar(1e-8).sqrt(); // (B, 1, pairs)
    let radial = (rv * r).sum_dim(1) / dist;
    let speed = v
        .powi_scalar(2)
        .sum_dim(2)
        .add_scalar(1e-8)
        .sqrt()
        .swap_dims(1, 2); // (B, 1, nodes)
    let pair_speed = speed.matmul(amat).add_scalar(1e-6); // (B, 1, pairs)
    (radial / pair_speed).clamp(-1.0, 1.0).reshape([b, pairs])
}

/// The VON's coupling between latent node motion and attention centre-of-mass motion.
fn coupling_loss(
    abcd: &crate::model::Abcd,
    mu: Tensor<2>,
    mu_dot: Tensor<2>,
    attn: Tensor<4>,
    attn_dot: Tensor<4>,
) -> Tensor<1> {
    let [b, m, h, wd] = attn.dims();
    let device = mu.device();
    let a = scale_grad(attn, 0.1).reshape([b * m, h * wd]);
    let ad = scale_grad(attn_dot, 0.1).reshape([b * m, h * wd]);
    let grid = tensor(coordinate_grid(h), [2, h * wd], &device).transpose(); // (P, 2)
    let sq = a.clone().powi_scalar(2);
    let dsq = (a * ad).mul_scalar(2.0);
    let total = sq.clone().sum_dim(1).add_scalar(1e-8); // (BM, 1)
    let com = sq.matmul(grid.clone()) / total.clone(); // (BM, 2)
    let com_dot = (dsq.clone().matmul(grid) - com.clone() * dsq.sum_dim(1)) / total;
    let q = abcd.node_positions(mu.reshape([b, m, 2]), true);
    let qd = abcd.node_positions(mu_dot.reshape([b, m, 2]), false);
    let latent = radial(q, qd);
    let visual = radial(com.reshape([b, m, 2]), com_dot.reshape([b, m, 2]));
    mse(latent, visual)
}

//! The training losses of the control paper (as in the authors' public code), each returned separately.
//!
//! `total = recon_static + beta KL + lam_o recon_dyn + lam_z dyn + lam_steady steady
//!  + lam_attn consistency + lam_attn_pos coupling`.
//!
//! The loss is built as a `Front` (encoder, KL, rollout: what everything else depends on)
//! and `Part`s that depend on the front only through a few latent tensors, so that the
//! training step can put the parts on graphs of their own (`train::lanes`); [`losses`]
//! evaluates all of it on one graph.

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
    let front = Front::new(model, batch, horizon, noise);
    let values: Vec<Vec<(Term, Tensor<1>)>> = front.parts.iter().map(|p| p.evaluate(model, batch, rest, w)).collect();
    front.assemble(values, w)
}

/// The front of the loss, on the caller's graph: the encoder (with its tangent), the KL, the
/// rollout of the dynamics and its latent loss, and the [`Part`]s that follow from them.
pub(crate) struct Front {
    /// KL to the rest prior.
    pub kl: Tensor<1>,
    /// Multi-step latent loss.
    pub dynamics: Tensor<1>,
    /// The rest of the loss, in a fixed order.
    pub parts: Vec<Part>,
    /// Rollout steps `n` (the image loss is a mean over them).
    pub steps: usize,
}

impl Front {
    /// Encodes the batch, rolls the dynamics out and cuts the rest of the loss into parts.
    pub fn new(model: &LatentModel, batch: &Batch, horizon: usize, noise: Noise) -> Self {
        let l = model.config().latent_dim;
        let device = batch.images.device();
        let (mu, logvar, mu_dot) = model
            .encoder
            .forward_with_jvp(batch.images.clone(), batch.images_dot.clone());
        let z0 = model.rest_position(&device).reshape([1, l]);
        let kl = kl_to_rest(model, &mu, &logvar, &z0);
        let (g_static, g_dyn) = noise.gumbel.unzip();
        // Static reconstruction from a sampled latent.
        let z_sample = mu.clone() + logvar.mul_scalar(0.5).exp() * noise.eps;
        let rollout = roll_out(model, batch, &mu, &mu_dot, horizon);
        let dynamics = rollout.latent.clone();
        let steps = rollout.predicted.len();
        let mut parts = vec![Part::Static {
            z: z_sample,
            gumbel: g_static,
        }];
        parts.extend(rollout_chunks(rollout, g_dyn));
        parts.push(Part::Steady);
        if model.decoder.abcd().is_some() {
            parts.push(Part::Attention { mu, mu_dot });
        }
        Self {
            kl,
            dynamics,
            parts,
            steps,
        }
    }

    /// The terms and the weighted total from every part's values (`values[i]`: part `i`'s),
    /// summed in part order so that the result does not depend on where a part ran.
    pub fn assemble(&self, values: Vec<Vec<(Term, Tensor<1>)>>, w: &LossWeights) -> LossTensors {
        let device = self.kl.device();
        let mut sums: [Option<Tensor<1>>; 5] = Default::default();
        for (term, v) in values.into_iter().flatten() {
            let slot = &mut sums[term as usize];
            *slot = Some(match slot.take() {
                Some(acc) => acc + v,
                None => v,
            });
        }
        let [recon_static, recon_sum, steady, consistency, coupling] = sums.map(|s| s.unwrap_or_else(|| zero(&device)));
        let recon_dyn = recon_sum.div_scalar(self.steps as f64);
        let (kl, dyn_loss) = (self.kl.clone(), self.dynamics.clone());
        let total = recon_static.clone()
            + kl.clone().mul_scalar(w.beta)
            + recon_dyn.clone().mul_scalar(w.lam_o)
            + dyn_loss.clone().mul_scalar(w.lam_z)
            + steady.clone().mul_scalar(w.lam_steady)
            + consistency.clone().mul_scalar(w.lam_attn)
            + coupling.clone().mul_scalar(w.lam_attn_pos);
        LossTensors {
            total,
            terms: [recon_static, kl, recon_dyn, dyn_loss, steady, consistency, coupling],
        }
    }
}

/// A term that [`Part`]s add to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Term {
    /// `recon_static`.
    ReconStatic = 0,
    /// `n recon_dyn` (the sum over the rollout's steps).
    ReconDynSum = 1,
    /// `steady`.
    Steady = 2,
    /// `attn_consistency`.
    Consistency = 3,
    /// `attn_coupling`.
    Coupling = 4,
}

impl Term {
    /// `d total / d term` for a rollout of `steps` steps.
    pub fn weight(self, w: &LossWeights, steps: usize) -> f64 {
        match self {
            Term::ReconStatic => 1.0,
            Term::ReconDynSum => w.lam_o / steps as f64,
            Term::Steady => w.lam_steady,
            Term::Consistency => w.lam_attn,
            Term::Coupling => w.lam_attn_pos,
        }
    }
}

/// A piece of the loss that depends on the encoder's outputs only through the tensors it
/// holds (and on the model's parameters), so it can be computed on a graph of its own
/// ([`super::lanes`]). Together with the [`Front`] they make up the whole loss.
pub(crate) enum Part {
    /// The static reconstruction of the sampled latents `z (B, L)`.
    Static {
        /// Sampled latents.
        z: Tensor<2>,
        /// Gumbel noise on the attention logits, if enabled.
        gumbel: Option<Tensor<3>>,
    },
    /// The image loss of consecutive rollout steps, decoded together.
    Rollout {
        /// Predicted latents of `steps` steps, stacked `(steps (B - n), L)`.
        latents: Tensor<2>,
        /// Observed frames `(steps (B - n), C, H, W)`.
        observed: Tensor<4>,
        /// Gumbel noise on the attention logits, if enabled.
        gumbel: Option<Tensor<3>>,
        /// Rollout steps in the chunk (its weight in the sum over steps).
        steps: usize,
    },
    /// The rest-state loss (depends on the parameters only).
    Steady,
    /// The ABCD's attention terms from the encoded means and their tangents `(B, L)`.
    Attention {
        /// Encoded means.
        mu: Tensor<2>,
        /// Their time derivatives.
        mu_dot: Tensor<2>,
    },
}

impl Part {
    /// The part's contributions to the terms, on whatever graph its tensors and `model` are.
    pub fn evaluate(
        &self,
        model: &LatentModel,
        batch: &Batch,
        rest: Option<&Batch>,
        w: &LossWeights,
    ) -> Vec<(Term, Tensor<1>)> {
        match self {
            Part::Static { z, gumbel } => {
                let decoded = model.decode_with_noise(z.clone(), gumbel.clone());
                vec![(Term::ReconStatic, mse(decoded, batch.images.clone()))]
            }
            Part::Rollout {
                latents,
                observed,
                gumbel,
                steps,
            } => {
                let decoded = model.decode_with_noise(latents.clone(), gumbel.clone());
                let sum = mse(decoded, observed.clone()).mul_scalar(*steps as f64);
                vec![(Term::ReconDynSum, sum)]
            }
            Part::Steady => match rest {
                Some(r) if w.lam_steady > 0.0 => vec![(Term::Steady, steady_loss(model, r))],
                _ => Vec::new(),
            },
            Part::Attention { mu, mu_dot } => match model.decoder.abcd() {
                Some(abcd) if w.lam_attn > 0.0 || w.lam_attn_pos > 0.0 => {
                    let (consistency, coupling) = attention_losses(abcd, batch, mu, mu_dot, w);
                    vec![(Term::Consistency, consistency), (Term::Coupling, coupling)]
                }
                _ => Vec::new(),
            },
        }
    }

    /// The tensors it takes from the front's graph.
    pub fn inputs(&self) -> Vec<&Tensor<2>> {
        match self {
            Part::Static { z, .. } => vec![z],
            Part::Rollout { latents, .. } => vec![latents],
            Part::Steady => Vec::new(),
            Part::Attention { mu, mu_dot } => vec![mu, mu_dot],
        }
    }

    /// The same part with its inputs cut from the front's graph: leaves of a new one.
    pub fn detached(&self) -> Part {
        let leaf = |t: &Tensor<2>| t.clone().detach().require_grad();
        match self {
            Part::Static { z, gumbel } => Part::Static {
                z: leaf(z),
                gumbel: gumbel.clone(),
            },
            Part::Rollout {
                latents,
                observed,
                gumbel,
                steps,
            } => Part::Rollout {
                latents: leaf(latents),
                observed: observed.clone(),
                gumbel: gumbel.clone(),
                steps: *steps,
            },
            Part::Steady => Part::Steady,
            Part::Attention { mu, mu_dot } => Part::Attention {
                mu: leaf(mu),
                mu_dot: leaf(mu_dot),
            },
        }
    }

    /// Relative cost, in decoded images, for sharing parts out evenly. Measured with the
    /// training benchmark's VON (lanes timed apart): the attention terms (the attention's
    /// tangent and the coupling) cost about 1.2 decodes per frame, one rest frame (an encode
    /// and a dynamics step) about a quarter of one.
    pub fn cost(&self, rest: Option<&Batch>) -> usize {
        match self {
            Part::Static { z, .. } => z.dims()[0],
            Part::Rollout { latents, .. } => latents.dims()[0],
            Part::Steady => rest.map_or(0, |r| r.images.dims()[0] / 4),
            Part::Attention { mu, .. } => mu.dims()[0] * 5 / 4,
        }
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
        DynamicsConfig::Oscillator { learn_rest: true, .. }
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

/// The rollout's image loss cut into parts of about one batch of images each: a single
/// decode of all n (B - n) latents builds intermediates of hundreds of MB, which costs more in
/// page faults than it saves.
fn rollout_chunks(r: Rollout, gumbel: Option<Tensor<3>>) -> Vec<Part> {
    let n = r.predicted.len();
    let s = r.batch - n;
    let chunk = (r.batch / s).max(1);
    (0..n)
        .step_by(chunk)
        .map(|c| {
            let k = chunk.min(n - c);
            Part::Rollout {
                latents: Tensor::cat(r.predicted[c..c + k].to_vec(), 0),
                observed: Tensor::cat(r.observed[c..c + k].to_vec(), 0),
                gumbel: gumbel.as_ref().map(|g| g.clone().narrow(0, c * s, k * s)),
                steps: k,
            }
        })
        .collect()
}

/// Rest state: the encoder maps rest frames to z0 and one step from (z0, 0) stays there.
fn steady_loss(model: &LatentModel, rest: &Batch) -> Tensor<1> {
    let dt = model.config().dt;
    let l = model.config().latent_dim;
    let z0 = &model.rest_position(&rest.images.device()).reshape([1, l]);
    let [br, _, _, _] = rest.images.dims();
    let (mu_r, _) = model.encoder.forward(rest.images.clone());
    let z0b = z0.clone().expand([br, l]);
    let (z1, zd1) = model
        .dynamics
        .step(z0b.clone(), Tensor::zeros([br, l], &z0.device()), rest.inputs.clone());
    (mse(mu_r, z0b.clone()) + mse(z1, z0b) + zd1.mul_scalar(dt).powi_scalar(2).mean()).div_scalar(2.0)
}

/// The ABCD's attention terms: consistency (`|d attention/dt|` where the image does not
/// move) and, for 2-D nodes, the coupling of node and attention-centre radial velocities.
fn attention_losses(
    abcd: &Abcd,
    batch: &Batch,
    mu: &Tensor<2>,
    mu_dot: &Tensor<2>,
    w: &LossWeights,
) -> (Tensor<1>, Tensor<1>) {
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
    let speed = v.powi_scalar(2).sum_dim(2).add_scalar(1e-8).sqrt().swap_dims(1, 2); // (B, 1, nodes)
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

//! The training loop: AdamW with the paper's parameter groups (no weight decay on the
//! oscillator's scale parameters, no warmup for the decoder), global gradient-norm clipping,
//! seeded noise per step, and checkpoints that resume bit-for-bit.

use std::ops::Range;

use burn::module::{ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use burn::tensor::Bytes;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::TrainError;
use super::config::TrainConfig;
use super::data::{Batch, Dataset};
use super::grads::move_grad;
use super::lanes::losses_in_lanes;
use super::loss::{LossValues, Noise, losses};
use crate::model::file::{load_model, save_model};
use crate::model::params::tensor;
use crate::model::{DecoderConfig, LatentModel, ModelConfig};

/// One epoch's record in the loss history.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// Epoch (0-based).
    pub epoch: usize,
    /// Multi-step horizon used.
    pub horizon: usize,
    /// Learning rate (non-decoder group).
    pub lr: f64,
    /// Mean training losses.
    pub train: LossValues,
    /// Mean validation losses (same terms, no noise).
    pub val: Option<LossValues>,
    /// Optimiser steps so far.
    pub steps: usize,
}

/// Progress of one optimiser step, for progress bars.
#[derive(Clone, Copy, Debug)]
pub struct StepInfo {
    /// Zero-based epoch.
    pub epoch: usize,
    /// Batch within the epoch.
    pub batch: usize,
    /// Batches in this epoch.
    pub batches: usize,
    /// This step's losses.
    pub loss: LossValues,
}

#[derive(Serialize, Deserialize)]
struct State {
    train: TrainConfig,
    epochs_done: usize,
    steps: usize,
    history: Vec<EpochRecord>,
}

const MAGIC: &[u8; 8] = b"SCRCKPT\0";
/// Version of the checkpoint container.
pub const CHECKPOINT_VERSION: u32 = 1;

/// A training run in memory.
pub struct Trainer {
    /// The settings.
    pub config: TrainConfig,
    model: LatentModel,
    decay: ModuleOptimizer,
    no_decay: ModuleOptimizer,
    decoder_ids: Vec<(ParamId, usize)>,
    scale_ids: Vec<(ParamId, usize)>,
    other_ids: Vec<(ParamId, usize)>,
    /// Every parameter with its rank (the lanes' gradients are added by id).
    all_ids: Vec<(ParamId, usize)>,
    epochs_done: usize,
    steps: usize,
    history: Vec<EpochRecord>,
}

/// Gives every parameter a stable id (its visiting order), so that an optimiser state saved
/// with a checkpoint finds its parameters again after the model is reloaded.
struct StableIds(u64);

impl ModuleMapper for StableIds {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        self.0 += 1;
        let (_, value, _) = param.consume();
        Param::initialized(ParamId::from(self.0), value.require_grad())
    }
}

#[derive(Default)]
struct Ids(Vec<(ParamId, usize)>);

impl ModuleVisitor for Ids {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push((param.id, D));
    }
}

fn ids<M: Module>(m: &M) -> Vec<(ParamId, usize)> {
    let mut v = Ids::default();
    m.visit(&mut v);
    v.0
}

/// The global L2 norm of `grads` over `module`'s parameters (torch's `clip_grad_norm_`).
pub(super) fn grad_norm<M: Module>(grads: &GradientsParams, module: &M) -> f64 {
    let mut norm = SquaredNorm { grads, sum: 0.0 };
    module.visit(&mut norm);
    norm.sum.sqrt()
}

struct SquaredNorm<'a> {
    grads: &'a GradientsParams,
    sum: f64,
}

impl ModuleVisitor for SquaredNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            self.sum += g.powi_scalar(2).sum().into_scalar::<f32>() as f64;
        }
    }
}

fn optimisers(cfg: &TrainConfig) -> (ModuleOptimizer, ModuleOptimizer) {
    let adamw = |wd: f64| {
        AdamWConfig::new()
            .with_weight_decay(wd as f32)
            .with_epsilon(1e-8)
            .init()
    };
    (adamw(cfg.weight_decay), adamw(0.0))
}

impl Trainer {
    /// A fresh run: the model initialised with `config.seed` on `device` (an autodiff device).
    pub fn new(config: TrainConfig, model: ModelConfig, device: &Device) -> Result<Self, TrainError> {
        config.validate()?;
        if !device.is_autodiff() {
            return Err(TrainError::Config(
                "training needs an autodiff device (`Device::flex().autodiff()`)".into(),
            ));
        }
        let model = LatentModel::new(model, config.seed, device)?;
        Ok(Self::assemble(config, model, 0, 0, Vec::new()))
    }

    fn assemble(
        config: TrainConfig,
        model: LatentModel,
        epochs_done: usize,
        steps: usize,
        history: Vec<EpochRecord>,
    ) -> Self {
        let model = model.map(&mut StableIds(0));
        let decoder_ids = ids(&model.decoder);
        // The oscillator's log scales get no weight decay (the authors' parameter groups).
        let scale_ids = match model.dynamics.oscillator() {
            Some(o) => [&o.m_scale, &o.k_scale]
                .into_iter()
                .chain(o.damping.scales())
                .map(|p| (p.id, 1))
                .collect(),
            None => Vec::new(),
        };
        let all_ids = ids(&model);
        let other_ids = all_ids
            .iter()
            .copied()
            .filter(|(id, _)| !decoder_ids.iter().any(|(d, _)| d == id) && !scale_ids.iter().any(|(d, _)| d == id))
            .collect();
        let (decay, no_decay) = optimisers(&config);
        Self {
            config,
            model,
            decay,
            no_decay,
            decoder_ids,
            scale_ids,
            other_ids,
            all_ids,
            epochs_done,
            steps,
            history,
        }
    }

    /// Epochs completed.
    pub fn epochs_done(&self) -> usize {
        self.epochs_done
    }

    /// Optimiser steps taken.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The loss history.
    pub fn history(&self) -> &[EpochRecord] {
        &self.history
    }

    /// Every parameter's id with its rank.
    #[cfg(test)]
    pub(super) fn all_ids(&self) -> &[(ParamId, usize)] {
        &self.all_ids
    }

    /// The model being trained (on the autodiff device).
    pub fn model(&self) -> &LatentModel {
        &self.model
    }

    /// Whether every epoch is done.
    pub fn finished(&self) -> bool {
        self.epochs_done >= self.config.epochs
    }

    /// The batches (first-frame indices) of `epoch` in `range`.
    pub fn epoch_batches(&self, data: &Dataset, range: Range<usize>, epoch: usize) -> Vec<usize> {
        let all = data.batch_starts(range, self.config.batch_size);
        let k = self.config.batch_stride;
        let mut chosen: Vec<usize> = all
            .into_iter()
            .enumerate()
            .filter(|(i, _)| i % k == epoch % k)
            .map(|(_, s)| s)
            .collect();
        if self.config.max_batches > 0 {
            chosen.truncate(self.config.max_batches);
        }
        chosen
    }

    /// Checks that `data` has enough frames for the configured batches, horizon and rest loss.
    pub fn check_data(&self, data: &Dataset, range: Range<usize>) -> Result<(), TrainError> {
        let b = self.config.batch_size;
        let batches = data.batch_starts(range.clone(), b).len();
        if batches < self.config.batch_stride.max(1) {
            return Err(TrainError::Data(format!(
                "the training part has {} frames: {batches} batches of {b}, the preset needs at least {} (horizon up to {})",
                range.len(),
                self.config.batch_stride.max(1),
                self.config.max_horizon()
            )));
        }
        Ok(())
    }

    fn rest_batch(&self, data: &Dataset, device: &Device, delays: usize) -> Option<Batch> {
        let n = data.rest_frames.min(self.config.rest_batch);
        (n >= 1).then(|| data.batch(0, n, delays, device))
    }

    /// The seeded noise of optimiser step `step`.
    pub(super) fn noise(&self, step: usize, b: usize, horizon: usize, device: &Device) -> Noise {
        let cfg = self.model.config();
        let l = cfg.latent_dim;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
            self.config.seed ^ (step as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let eps: Vec<f32> = (0..b * l).map(|_| StandardNormal.sample(&mut rng)).collect();
        let gumbel = match &cfg.decoder {
            DecoderConfig::Abcd(a) if a.gumbel_noise > 0.0 => {
                let maps = cfg.attention_maps().unwrap_or(l) + 1;
                let p = cfg.resolution * cfg.resolution;
                let n = horizon.min(b - 1).max(1);
                let mut draw = |rows: usize| {
                    let v: Vec<f32> = (0..rows * maps * p)
                        .map(|_| {
                            let u: f32 = rng.random_range(1e-6..1.0 - 1e-6);
                            (a.gumbel_noise as f32) * -(-u.ln()).ln()
                        })
                        .collect();
                    tensor(v, [rows, p, maps], device)
                };
                Some((draw(b), draw(n * (b - n))))
            }
            _ => None,
        };
        Noise {
            eps: tensor(eps, [b, l], device),
            gumbel,
        }
    }

    /// One optimiser step on the batch starting at `start`.
    pub fn step(
        &mut self,
        data: &Dataset,
        start: usize,
        epoch: usize,
        device: &Device,
    ) -> Result<LossValues, TrainError> {
        let delays = self.model.config().actuation_delays;
        let b = self.config.batch_size;
        let horizon = self.config.horizon(epoch);
        let batch = data.batch(start, b, delays, device);
        let rest = self.rest_batch(data, device, delays);
        let noise = self.noise(self.steps, b, horizon, device);
        let (values, mut all) = if self.config.lanes > 1 {
            let out = losses_in_lanes(
                &self.model,
                &self.all_ids,
                &batch,
                rest.as_ref(),
                horizon,
                &self.config.weights,
                noise,
                self.config.lanes,
            );
            (out.tensors.values(), out.grads)
        } else {
            let out = losses(&self.model, &batch, rest.as_ref(), horizon, &self.config.weights, noise);
            let values = out.values();
            (values, GradientsParams::from_grads(out.total.backward(), &self.model))
        };
        if !values.total.is_finite() {
            return Err(TrainError::Diverged {
                epoch,
                step: self.steps,
                loss: values.total,
            });
        }
        // Global gradient norm over every parameter, as torch's clip_grad_norm_.
        let norm = grad_norm(&all, &self.model);
        let scale = if norm > self.config.grad_clip {
            self.config.grad_clip / (norm + 1e-6)
        } else {
            1.0
        };
        let (mut dec, mut scales, mut other) = (GradientsParams::new(), GradientsParams::new(), GradientsParams::new());
        for &(id, r) in &self.decoder_ids {
            move_grad(&mut all, &mut dec, id, r, scale);
        }
        for &(id, r) in &self.scale_ids {
            move_grad(&mut all, &mut scales, id, r, scale);
        }
        for &(id, r) in &self.other_ids {
            move_grad(&mut all, &mut other, id, r, scale);
        }
        let (lr_dec, lr) = self.config.learning_rates(epoch);
        let model = self.model.clone();
        let model = self.decay.step(lr_dec, model, dec);
        let model = self.decay.step(lr, model, other);
        self.model = self.no_decay.step(lr, model, scales);
        self.steps += 1;
        Ok(values)
    }

    /// Mean losses over the batches of `range` without updating (no noise: `z = mu`).
    pub fn evaluate_losses(
        &self,
        data: &Dataset,
        range: Range<usize>,
        epoch: usize,
        max_batches: usize,
    ) -> Result<LossValues, TrainError> {
        let device = Device::flex();
        let model = self.inference_model(&device)?;
        let delays = model.config().actuation_delays;
        let b = self.config.batch_size;
        let horizon = self.config.horizon(epoch);
        let starts = data.batch_starts(range, b);
        let stride = (starts.len() / max_batches.max(1)).max(1);
        let rest = self.rest_batch(data, &device, delays);
        let mut mean = LossValues::default();
        let chosen: Vec<usize> = starts.into_iter().step_by(stride).take(max_batches.max(1)).collect();
        for &s in &chosen {
            let batch = data.batch(s, b, delays, &device);
            let noise = Noise {
                eps: Tensor::zeros([b, model.config().latent_dim], &device),
                gumbel: None,
            };
            let v = losses(&model, &batch, rest.as_ref(), horizon, &self.config.weights, noise).values();
            mean.add_scaled(&v, 1.0 / chosen.len() as f64);
        }
        Ok(mean)
    }

    /// Runs the next epoch over `train`, calling `progress` after each step; records the
    /// mean losses (and validation losses over `val` if given).
    pub fn run_epoch(
        &mut self,
        data: &Dataset,
        train: Range<usize>,
        val: Option<(&Dataset, Range<usize>)>,
        device: &Device,
        progress: &mut dyn FnMut(StepInfo),
    ) -> Result<EpochRecord, TrainError> {
        let epoch = self.epochs_done;
        let batches = self.epoch_batches(data, train, epoch);
        let mut mean = LossValues::default();
        for (i, &s) in batches.iter().enumerate() {
            let v = self.step(data, s, epoch, device)?;
            mean.add_scaled(&v, 1.0 / batches.len() as f64);
            progress(StepInfo {
                epoch,
                batch: i,
                batches: batches.len(),
                loss: v,
            });
        }
        let val = match val {
            Some((d, r)) => Some(self.evaluate_losses(d, r, epoch, 16)?),
            None => None,
        };
        let record = EpochRecord {
            epoch,
            horizon: self.config.horizon(epoch),
            lr: self.config.learning_rates(epoch).1,
            train: mean,
            val,
            steps: self.steps,
        };
        self.history.push(record.clone());
        self.epochs_done += 1;
        Ok(record)
    }

    /// The trained model on a plain (non-autodiff) device, with `trained` statistics if given.
    pub fn inference_model(&self, device: &Device) -> Result<LatentModel, TrainError> {
        Ok(load_model(&save_model(&self.model)?, device)?)
    }

    /// Serialises the whole run: settings, progress, history, model and optimiser states.
    pub fn checkpoint(&self) -> Result<Vec<u8>, TrainError> {
        let state = State {
            train: self.config.clone(),
            epochs_done: self.epochs_done,
            steps: self.steps,
            history: self.history.clone(),
        };
        let json = serde_json::to_vec(&state).map_err(|e| TrainError::Checkpoint(e.to_string()))?;
        let model = save_model(&self.model)?;
        let o1 = self
            .decay
            .into_bytes()
            .map_err(|e| TrainError::Checkpoint(format!("optimiser state: {e}")))?;
        let o2 = self
            .no_decay
            .into_bytes()
            .map_err(|e| TrainError::Checkpoint(format!("optimiser state: {e}")))?;
        let mut out = Vec::new();
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&CHECKPOINT_VERSION.to_le_bytes());
        for part in [&json[..], &model[..], &o1[..], &o2[..]] {
            out.extend_from_slice(&(part.len() as u64).to_le_bytes());
            out.extend_from_slice(part);
        }
        Ok(out)
    }

    /// Restores a run from [`checkpoint`](Self::checkpoint) bytes onto an autodiff `device`.
    /// `expected` is the preset the caller wants to continue: a checkpoint of another preset
    /// is an error.
    pub fn from_checkpoint(bytes: &[u8], expected: Option<&str>, device: &Device) -> Result<Self, TrainError> {
        let bad = |why: String| TrainError::Checkpoint(why);
        if bytes.len() < 12 || &bytes[..8] != MAGIC {
            return Err(bad("not a training checkpoint (no SCRCKPT header)".into()));
        }
        let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
        if version != CHECKPOINT_VERSION {
            return Err(bad(format!(
                "checkpoint version {version} is not supported (this build reads {CHECKPOINT_VERSION})"
            )));
        }
        let mut rest = &bytes[12..];
        let mut parts = Vec::new();
        for what in ["state", "model", "optimiser", "optimiser"] {
            if rest.len() < 8 {
                return Err(bad(format!("truncated before the {what} part")));
            }
            let n = u64::from_le_bytes(rest[..8].try_into().expect("8 bytes")) as usize;
            rest = &rest[8..];
            if rest.len() < n {
                return Err(bad(format!(
                    "truncated inside the {what} part ({n} bytes announced, {} left)",
                    rest.len()
                )));
            }
            parts.push(&rest[..n]);
            rest = &rest[n..];
        }
        let state: State = serde_json::from_slice(parts[0]).map_err(|e| bad(format!("state: {e}")))?;
        if let Some(want) = expected
            && state.train.name != want
        {
            return Err(bad(format!(
                "the checkpoint is from preset `{}`, not `{want}`; use another --out directory or the same preset",
                state.train.name
            )));
        }
        let model = load_model(parts[1], device)?;
        let mut t = Self::assemble(state.train, model, state.epochs_done, state.steps, state.history);
        t.decay = t
            .decay
            .from_bytes(Bytes::from_bytes_vec(parts[2].to_vec()))
            .map_err(|e| bad(format!("optimiser state: {e}")))?;
        t.no_decay = t
            .no_decay
            .from_bytes(Bytes::from_bytes_vec(parts[3].to_vec()))
            .map_err(|e| bad(format!("optimiser state: {e}")))?;
        Ok(t)
    }
}

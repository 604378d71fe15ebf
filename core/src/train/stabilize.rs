//! The stability fine-tune (not in the authors' code): a trained model whose
//! dynamics drift away from rest, or never come back after a slider excursion, gets its
//! dynamics (only) trained further on three things at once:
//!
//! * **the data**: multi-step latent rollouts against the frozen encoder's latents of the
//!   recording (the paper's `dyn` term), so that what the model predicts stays what it was
//!   trained to predict;
//! * **holding rest**: from the encoded rest frame with zero velocity, at the rest pressure,
//!   every step of a long rollout stays at rest;
//! * **returning to rest**: from recorded states, and after holding a random pressure of the
//!   live simulator's slider box ([`SLIDER_RANGE`]) for a while, the rest pressure brings the
//!   state back to rest. This is what the robot does (a damped elastic body at its rest
//!   pressure); the data only shows it for the motions that were recorded.
//!
//! The encoder and decoder are untouched, so images, the latent std and the targets encoded
//! for planning keep their meaning. Distances are in latent stds and the return terms are
//! `log(1 + d^2)`: an unstable model's rollouts grow fast, and a squared loss would let its
//! gradient swamp the data term. The rollouts lengthen over the first half of the run (a
//! curriculum), for the same reason. Ten seconds of rollout do not show a slow drift, so
//! rows go on from where they ended at the last step: over the fine-tune they see minutes of
//! rest, at the cost of one rollout per step.

use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use super::TrainError;
use super::data::Dataset;
use super::eval::to_vec;
use super::stability::SLIDER_RANGE;
use crate::control::REST_PRESSURE;
use crate::model::file::{load_model, save_model};
use crate::model::params::tensor;
use crate::model::{LatentModel, stack_delays};

/// Settings of the fine-tune.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StabilizeConfig {
    /// Optimiser steps (default: 1000).
    pub iterations: usize,
    /// Adam learning rate (no weight decay: the dynamics' scale parameters included) (default: 1e-3).
    pub lr: f64,
    /// Global gradient-norm clip (default: 1.0).
    pub grad_clip: f64,
    /// Recorded windows per step for the data term (default: 64).
    pub windows: usize,
    /// Steps of each data window (default: 25).
    pub horizon: usize,
    /// Rollout rows per step that start from a recorded state and are released to rest (default: 16).
    pub releases: usize,
    /// Rollout rows per step that hold a random slider pressure, then rest (default: 16).
    pub excursions: usize,
    /// Steps of the hold and return rollouts (at the end of the curriculum) (default: 500).
    pub rollout_steps: usize,
    /// `[min, max]` steps an excursion pressure is held (shortened where the rollout is too
    /// short to leave a tenth of it between the release and the scored tail) (default: `[25, 250]`).
    pub excursion_steps: [usize; 2],
    /// The returned rows are scored on the last this fraction of their rollout (default: 0.4).
    pub settled_fraction: f64,
    /// Chance that a row goes on from where it ended at the last step (at rest pressure,
    /// scored on every step) rather than start afresh (default: 0.5).
    pub continue_probability: f64,
    /// Weight of the hold and return terms against the data term (default: 1.0).
    pub stability_weight: f64,
    /// Seed of the sampled windows, states and pressures (default: 0).
    pub seed: u64,
}

impl Default for StabilizeConfig {
    fn default() -> Self {
        Self {
            iterations: 1000,
            lr: 1e-3,
            grad_clip: 1.0,
            windows: 64,
            horizon: 25,
            releases: 16,
            excursions: 16,
            rollout_steps: 500,
            excursion_steps: [25, 250],
            settled_fraction: 0.4,
            continue_probability: 0.5,
            stability_weight: 1.0,
            seed: 0,
        }
    }
}

impl StabilizeConfig {
    /// The long-horizon fine-tune (`scr stabilize --preset long-horizon`): the data term rolls
    /// the dynamics out over 50 steps (1 s) of the recording instead of 25, for 1500 steps,
    /// with holding and returning to rest at 0.3 of its weight. The CPU presets train the
    /// multi-step loss to 10 steps (0.2 s) while a plan runs 3-10 s through the model; on the
    /// twin this took the VON's 0.5 s image MSE from 2.57e-3 to 2.11e-3 and Koopman + ABCD's
    /// from 2.47e-3 to 1.41e-3, and their open-loop control error down by 7-22 % on five twins
    /// (`studies/long_horizon_study.sh`, docs/training.md). Chosen once, not tuned.
    pub fn long_horizon() -> Self {
        Self {
            iterations: 1500,
            horizon: 50,
            stability_weight: 0.3,
            ..Self::default()
        }
    }

    /// Checks the settings.
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |what: &str, why: String| Err(TrainError::Config(format!("stabilize.{what}: {why}")));
        if self.iterations == 0 {
            return bad("iterations", "must be at least 1".into());
        }
        if self.windows == 0 || self.horizon == 0 {
            return bad("windows", "the data term needs at least one window of one step".into());
        }
        if self.rollout_steps < 2 {
            return bad("rollout_steps", format!("{} must be at least 2", self.rollout_steps));
        }
        let [lo, hi] = self.excursion_steps;
        if lo == 0 || lo > hi || hi >= self.rollout_steps {
            return bad(
                "excursion_steps",
                format!(
                    "[{lo}, {hi}] must satisfy 1 <= min <= max < rollout_steps ({})",
                    self.rollout_steps
                ),
            );
        }
        if !(self.settled_fraction > 0.0 && self.settled_fraction <= 1.0) {
            return bad(
                "settled_fraction",
                format!("{} must be in (0, 1]", self.settled_fraction),
            );
        }
        if !(0.0..1.0).contains(&self.continue_probability) {
            return bad(
                "continue_probability",
                format!("{} must be in [0, 1)", self.continue_probability),
            );
        }
        let positive = |x: f64| x > 0.0 && x.is_finite();
        if !positive(self.lr)
            || !positive(self.grad_clip)
            || self.stability_weight.is_nan()
            || self.stability_weight < 0.0
        {
            return bad(
                "lr",
                "lr and grad_clip must be positive, stability_weight not negative".into(),
            );
        }
        Ok(())
    }
}

/// One step's losses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StabilizeRecord {
    /// Zero-based step.
    pub iteration: usize,
    /// Rollout steps of the hold and return rows at this step.
    pub rollout_steps: usize,
    /// Data term: mean squared latent error of the windows, in latent stds squared.
    pub data: f64,
    /// Hold term: mean `log(1 + d^2)` of the rest row over its rollout.
    pub hold: f64,
    /// Return term: mean `log(1 + d^2)` of the released and excursion rows once settled, and
    /// of the continued rows throughout.
    pub back: f64,
}

/// The frozen encoder's view of the training frames.
struct Latents {
    mu: Vec<f32>,
    mu_dot: Vec<f32>,
    /// Delay-stacked inputs, `(n, m * delays)`.
    inputs: Vec<f32>,
    n: usize,
}

/// A fine-tune in memory.
pub struct Stabilizer {
    /// The settings.
    pub config: StabilizeConfig,
    model: LatentModel,
    optim: ModuleOptimizer,
    latents: Latents,
    rest: Vec<f32>,
    std: f32,
    device: Device,
    done: usize,
    history: Vec<StabilizeRecord>,
    /// Every row's end state of the last step.
    carry: Vec<(Vec<f32>, Vec<f32>)>,
}

impl Stabilizer {
    /// Prepares the fine-tune of `model` (any device) on the frames `train` of `data`, whose
    /// first frame is at rest; training runs on `device` (an autodiff device).
    pub fn new(
        model: &LatentModel,
        data: &Dataset,
        train: std::ops::Range<usize>,
        config: StabilizeConfig,
        device: &Device,
    ) -> Result<Self, TrainError> {
        config.validate()?;
        if !device.is_autodiff() {
            return Err(TrainError::Config(
                "the fine-tune needs an autodiff device (`Device::flex().autodiff()`)".into(),
            ));
        }
        let std = model.config().trained.as_ref().map_or(f64::NAN, |t| t.latent_std);
        if !(std.is_finite() && std > 0.0) {
            return Err(TrainError::Data(format!(
                "model `{}` carries no latent std (train it first)",
                model.config().name
            )));
        }
        if data.rest_frames == 0 {
            return Err(TrainError::Data(
                "the recording has no rest frame (trajectory_time 0) to hold".into(),
            ));
        }
        if train.end > data.len || train.len() < config.horizon + 2 {
            return Err(TrainError::Data(format!(
                "{} training frames; the windows need more than {}",
                train.len(),
                config.horizon + 1
            )));
        }
        let plain = load_model(&save_model(model)?, &Device::flex())?;
        let latents = encode_all(&plain, data, train)?;
        let rest = encode_rest(&plain, data)?;
        let model = load_model(&save_model(model)?, device)?;
        let optim = AdamWConfig::new().with_weight_decay(0.0).with_epsilon(1e-8).init();
        Ok(Self {
            config,
            model,
            optim,
            latents,
            rest,
            std: std as f32,
            device: device.clone(),
            done: 0,
            history: Vec::new(),
            carry: Vec::new(),
        })
    }

    /// Whether every step is done.
    pub fn finished(&self) -> bool {
        self.done >= self.config.iterations
    }

    /// The losses so far, one record per step.
    pub fn history(&self) -> &[StabilizeRecord] {
        &self.history
    }

    /// The model with its current dynamics, on `device` (a plain device for inference).
    pub fn model(&self, device: &Device) -> Result<LatentModel, TrainError> {
        Ok(load_model(&save_model(&self.model)?, device)?)
    }

    /// Rollout length at step `i`: a quarter of the full length at first, the full length
    /// from half-way on.
    fn rollout_steps(&self, i: usize) -> usize {
        let full = self.config.rollout_steps as f64;
        let half = (self.config.iterations as f64 / 2.0).max(1.0);
        let f = (0.25 + 0.75 * i as f64 / half).min(1.0);
        ((full * f).round() as usize)
            .max(self.config.excursion_steps[1] + 2)
            .min(self.config.rollout_steps)
    }

    /// One optimiser step.
    pub fn step(&mut self) -> Result<StabilizeRecord, TrainError> {
        let i = self.done;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
            self.config.seed ^ (i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let data = self.data_loss(&mut rng);
        let steps = self.rollout_steps(i);
        let (hold, back) = self.return_losses(&mut rng, steps);
        let total = data.clone() + (hold.clone() + back.clone()).mul_scalar(self.config.stability_weight);
        let record = StabilizeRecord {
            iteration: i,
            rollout_steps: steps,
            data: scalar(&data),
            hold: scalar(&hold),
            back: scalar(&back),
        };
        if !(record.data + record.hold + record.back).is_finite() {
            return Err(TrainError::Diverged {
                epoch: 0,
                step: i,
                loss: record.data + record.hold + record.back,
            });
        }
        let grads = GradientsParams::from_grads(total.backward(), &self.model.dynamics);
        let grads = clip(grads, &self.model.dynamics, self.config.grad_clip);
        let dynamics = self.model.dynamics.clone();
        self.model.dynamics = self.optim.step(self.config.lr, dynamics, grads);
        self.done += 1;
        self.history.push(record);
        Ok(record)
    }

    /// The data term on `windows` random recorded windows.
    fn data_loss(&self, rng: &mut impl Rng) -> Tensor<1> {
        let cfg = self.model.config();
        let (l, w, h) = (cfg.latent_dim, cfg.input_width(), self.config.horizon);
        let lat = &self.latents;
        let starts: Vec<usize> = (0..self.config.windows)
            .map(|_| rng.random_range(0..lat.n - h))
            .collect();
        let gather = |v: &[f32], k: usize, width: usize| -> Tensor<2> {
            let rows: Vec<f32> = starts
                .iter()
                .flat_map(|&s| v[(s + k) * width..(s + k + 1) * width].iter().copied())
                .collect();
            tensor(rows, [starts.len(), width], &self.device)
        };
        let (mut z, mut zd) = (gather(&lat.mu, 0, l), gather(&lat.mu_dot, 0, l));
        let dt = cfg.dt;
        let mut loss = Tensor::zeros([1], &self.device);
        for k in 1..=h {
            (z, zd) = self.model.dynamics.step(z, zd, gather(&lat.inputs, k - 1, w));
            let ez = z.clone() - gather(&lat.mu, k, l);
            let ev = (zd.clone() - gather(&lat.mu_dot, k, l)).mul_scalar(dt);
            loss = loss + (ez.powi_scalar(2).mean() + ev.powi_scalar(2).mean());
        }
        loss.div_scalar((h as f32 * self.std * self.std) as f64)
    }

    /// The hold term (row 0 at rest from rest, every step) and the return term (every other
    /// row: released recorded states and slider excursions scored on their settled tail,
    /// continued rows on every step).
    fn return_losses(&mut self, rng: &mut impl Rng, steps: usize) -> (Tensor<1>, Tensor<1>) {
        let cfg = self.model.config().clone();
        let (l, m, d) = (cfg.latent_dim, cfg.actuation_dim, cfg.actuation_delays);
        let rows = self.rows();
        let starts: Vec<Start> = (0..rows).map(|row| self.start(row, steps, rng)).collect();
        let rest_p = vec![REST_PRESSURE; m];
        let pressure = |row: usize, t: usize| -> &[f32] {
            match &starts[row].excursion {
                Some((p, n)) if t < *n => p,
                _ => &rest_p,
            }
        };
        let settled_from = ((1.0 - self.config.settled_fraction) * steps as f64) as usize;
        let rest = tensor(self.rest.clone(), [1, l], &self.device).expand([rows, l]);
        let z0: Vec<f32> = starts.iter().flat_map(|s| s.z.iter().copied()).collect();
        let v0: Vec<f32> = starts.iter().flat_map(|s| s.z_dot.iter().copied()).collect();
        let mut z = tensor(z0, [rows, l], &self.device);
        let mut zd = tensor(v0, [rows, l], &self.device);
        // Which rows count at a step: row 0 and continued rows always, the others once settled.
        let mask = |settled: bool| -> Tensor<1> {
            let v: Vec<f32> = starts
                .iter()
                .enumerate()
                .skip(1)
                .map(|(_, s)| if settled || s.continued { 1.0 } else { 0.0 })
                .collect();
            tensor(v, [rows - 1], &self.device)
        };
        let (early, late) = (mask(false), mask(true));
        let counted = |settled: bool| starts[1..].iter().filter(|s| settled || s.continued).count() as f64;
        let total = counted(false) * settled_from as f64 + counted(true) * (steps - settled_from) as f64;
        let (mut hold, mut back) = (Tensor::zeros([1], &self.device), Tensor::zeros([1], &self.device));
        let scale = 1.0 / (self.std as f64 * self.std as f64);
        let dt = cfg.dt;
        for t in 0..steps {
            let u: Vec<f32> = (0..rows)
                .flat_map(|row| {
                    (0..d)
                        .rev()
                        .flat_map(move |k| pressure(row, t.saturating_sub(k)).iter().copied())
                })
                .collect();
            (z, zd) = self.model.dynamics.step(z, zd, tensor(u, [rows, m * d], &self.device));
            // log(1 + d^2) per row, d^2 the mean squared distance of (z, dt z_dot) from rest.
            let dist = ((z.clone() - rest.clone()).powi_scalar(2) + zd.clone().mul_scalar(dt).powi_scalar(2))
                .mean_dim(1)
                .mul_scalar(scale)
                .log1p()
                .reshape([rows]);
            hold = hold + dist.clone().narrow(0, 0, 1);
            let w = if t >= settled_from { late.clone() } else { early.clone() };
            back = back + (dist.narrow(0, 1, rows - 1) * w).sum();
        }
        // The end states carry over to the next step (detached): rows that go on from there
        // see the long run, minutes of it over the fine-tune, at the cost of one rollout.
        let (zv, vv) = (to_vec(z), to_vec(zd));
        self.carry = (0..rows)
            .map(|r| (zv[r * l..(r + 1) * l].to_vec(), vv[r * l..(r + 1) * l].to_vec()))
            .collect();
        (hold.div_scalar(steps as f64), back.div_scalar(total.max(1.0)))
    }

    /// Rollout rows: the fresh rest row, then releases, then excursions.
    fn rows(&self) -> usize {
        1 + self.config.releases + self.config.excursions
    }

    /// Where `row` starts: with probability `continue_probability` from its last end state
    /// (at rest pressure), unless that state is not finite; otherwise fresh (rest, a recorded
    /// state, or rest with an excursion).
    fn start(&self, row: usize, steps: usize, rng: &mut impl Rng) -> Start {
        let l = self.model.config().latent_dim;
        let m = self.model.config().actuation_dim;
        if row > 0
            && rng.random_bool(self.config.continue_probability)
            && let Some((z, z_dot)) = self
                .carry
                .get(row)
                .filter(|(z, v)| z.iter().chain(v).all(|x| x.is_finite()))
        {
            return Start {
                z: z.clone(),
                z_dot: z_dot.clone(),
                excursion: None,
                continued: true,
            };
        }
        let fresh_rest = Start {
            z: self.rest.clone(),
            z_dot: vec![0.0; l],
            excursion: None,
            continued: false,
        };
        if row == 0 {
            fresh_rest
        } else if row <= self.config.releases {
            let s = rng.random_range(0..self.latents.n);
            Start {
                z: self.latents.mu[s * l..(s + 1) * l].to_vec(),
                z_dot: self.latents.mu_dot[s * l..(s + 1) * l].to_vec(),
                excursion: None,
                continued: false,
            }
        } else {
            // Every channel at an end of the slider range, or anywhere in it.
            let [lo, hi] = SLIDER_RANGE;
            let p = (0..m)
                .map(|_| if rng.random_bool(0.5) { if rng.random_bool(0.5) { lo } else { hi } } else { rng.random_range(lo..hi) } as f32)
                .collect();
            // Released before the scored tail starts (at least a tenth of the rollout before
            // it, also while the curriculum's rollouts are short).
            let n = rng.random_range(self.config.excursion_steps[0]..=self.config.excursion_steps[1]);
            let latest = (steps as f64 * (0.9 - self.config.settled_fraction)).max(1.0) as usize;
            Start {
                excursion: Some((p, n.min(latest).max(1))),
                ..fresh_rest
            }
        }
    }
}

/// The start of one rollout row.
struct Start {
    z: Vec<f32>,
    z_dot: Vec<f32>,
    /// A pressure held for the first steps, then rest.
    excursion: Option<(Vec<f32>, usize)>,
    /// Goes on from the row's last end state.
    continued: bool,
}

fn scalar(t: &Tensor<1>) -> f64 {
    t.clone().into_scalar::<f32>() as f64
}

/// Scales `grads` so that their global norm is at most `max` (torch's `clip_grad_norm_`).
fn clip<M: Module>(mut grads: GradientsParams, module: &M, max: f64) -> GradientsParams {
    use burn::module::{ModuleVisitor, Param};
    struct Scale<'a>(&'a mut GradientsParams, f64);
    impl ModuleVisitor for Scale<'_> {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            if let Some(g) = self.0.remove::<D>(p.id) {
                self.0.register(p.id, g.mul_scalar(self.1));
            }
        }
    }
    let norm = super::trainer::grad_norm(&grads, module);
    if norm > max {
        module.visit(&mut Scale(&mut grads, max / (norm + 1e-6)));
    }
    grads
}

/// Encoder means and JVP velocities of the frames `range`, in chunks (plain device).
fn encode_all(model: &LatentModel, data: &Dataset, range: std::ops::Range<usize>) -> Result<Latents, TrainError> {
    let device = Device::flex();
    let [c, h, w] = data.shape;
    let cfg = model.config();
    let (m, d) = (cfg.actuation_dim, cfg.actuation_delays);
    let vel = data.velocities(range.start, range.len());
    let (mut mu, mut mu_dot) = (Vec::new(), Vec::new());
    let chunk = 512;
    for s in (0..range.len()).step_by(chunk) {
        let k = chunk.min(range.len() - s);
        let images = data.images(range.start + s, k, &device);
        let v = tensor(
            vel[s * data.frame_len..(s + k) * data.frame_len].to_vec(),
            [k, c, h, w],
            &device,
        );
        let (a, b) = model.encode_with_velocity(images, v)?;
        mu.extend(to_vec(a));
        mu_dot.extend(to_vec(b));
    }
    let inputs = stack_delays(&data.pressure[range.start * m..range.end * m], m, d);
    Ok(Latents {
        mu,
        mu_dot,
        inputs,
        n: range.len(),
    })
}

/// The mean encoding of the recording's leading rest frames.
fn encode_rest(model: &LatentModel, data: &Dataset) -> Result<Vec<f32>, TrainError> {
    let n = data.rest_frames.min(64);
    let (mu, _) = model.encode(data.images(0, n, &Device::flex()))?;
    Ok(to_vec(mu.mean_dim(0)))
}

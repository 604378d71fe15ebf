//! Training settings: the control paper's defaults (from the authors' public code), its seven ablations, and a
//! CPU profile that fits one model into well under an hour on a laptop.

use serde::{Deserialize, Serialize};

use super::TrainError;
use crate::model::{DecoderConfig, DynamicsConfig, ModelConfig, PRESETS};

/// Current version of [`TrainConfig`].
pub const TRAIN_CONFIG_VERSION: u32 = 1;

/// How much compute a preset spends.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Profile {
    /// The paper's protocol: 500 epochs (175 for ablations) over every batch.
    Paper,
    /// Sized for a 2-core CPU (see [`TrainConfig::preset`]).
    Cpu,
    /// A few steps, for tests and smoke runs.
    Tiny,
}

/// Weights of the loss terms.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossWeights {
    /// KL weight (`beta`).
    pub beta: f64,
    /// Multi-step image reconstruction (`lam_o`).
    pub lam_o: f64,
    /// Multi-step latent consistency (`lam_z`).
    pub lam_z: f64,
    /// Rest-state loss (`lam_steady`).
    pub lam_steady: f64,
    /// Attention consistency (ABCD models; `lam_attn`).
    pub lam_attn: f64,
    /// Attention coupling (VON; `lam_attn_pos`).
    pub lam_attn_pos: f64,
}

/// Everything a training run needs besides the data and the model config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Format version ([`TRAIN_CONFIG_VERSION`]).
    pub version: u32,
    /// Preset name, `model@profile` (e.g. `von@cpu`).
    pub name: String,
    /// The model preset trained.
    pub model_preset: String,
    /// Compute profile.
    pub profile: Profile,
    /// Passes of the schedule (each visits the batches picked by the stride).
    pub epochs: usize,
    /// Consecutive frames per batch (transitions exist only inside a batch).
    pub batch_size: usize,
    /// Use every `batch_stride`-th batch per epoch, starting at `epoch % batch_stride`, so
    /// that `batch_stride` consecutive epochs together cover the training data once.
    pub batch_stride: usize,
    /// At most this many batches per epoch (0: no limit); used by the tiny profile.
    pub max_batches: usize,
    /// Multi-step horizon by epoch: `[first_epoch, steps]`, ascending.
    pub horizon_schedule: Vec<[usize; 2]>,
    /// Loss weights.
    pub weights: LossWeights,
    /// Base learning rate (AdamW).
    pub lr: f64,
    /// AdamW weight decay (not on the oscillator's scale parameters).
    pub weight_decay: f64,
    /// Linear warmup epochs (`lr x (0.1 + 0.9 e / warmup)`; not for the decoder).
    pub warmup_epochs: usize,
    /// Multiply the learning rate by `decay_gamma` every this many epochs.
    pub decay_every: usize,
    /// Step decay factor.
    pub decay_gamma: f64,
    /// Global gradient-norm clip.
    pub grad_clip: f64,
    /// Fraction of frames (first part) used for training when no validation file is given.
    pub train_fraction: f64,
    /// Rest frames per rest-loss batch.
    pub rest_batch: usize,
    /// Checkpoint every this many epochs (and at the end).
    pub checkpoint_every: usize,
    /// Seed of the initialisation, the reparameterisation noise and Gumbel noise.
    pub seed: u64,
    /// Autodiff graphs a step's loss is spread over, run at once (`train::lanes`): 1 is one
    /// graph on one thread; the default 2 uses both cores of a 2-core CPU. The losses are the
    /// same; the gradients differ in rounding only. Older configs without it read as 1.
    #[serde(default = "one_lane")]
    pub lanes: usize,
}

/// What a config written before `lanes` existed was trained with.
fn one_lane() -> usize {
    1
}

/// Lanes of the presets (see [`TrainConfig::lanes`]).
pub const DEFAULT_LANES: usize = 2;

/// Training presets: every model preset at each profile.
pub fn train_presets() -> Vec<String> {
    let mut out = Vec::new();
    for m in PRESETS {
        for p in ["cpu", "paper", "tiny"] {
            out.push(format!("{m}@{p}"));
        }
    }
    out
}

impl TrainConfig {
    /// A preset by name: `<model>` (the CPU profile), `<model>@cpu`, `<model>@paper` or
    /// `<model>@tiny`, where `<model>` is one of [`PRESETS`].
    ///
    /// The **paper** profile is the authors' published run: 500 epochs (ablations 175) over every batch,
    /// horizon 1, 3, 5, 10 from epochs 0, 25, 50, 100, warmup 5 epochs, lr x 0.2 every 150.
    ///
    /// The **cpu** profile keeps every loss, weight and the optimiser, and compresses time:
    /// 20 epochs that each visit every 8th batch (plain decoders; 2.5 passes over the data)
    /// or every 12th batch (ABCD models; 1.7 passes), horizon 1, 3, 5, 10 from epochs 0, 2,
    /// 4, 6 (ABCD models: 0, 8, 10, 12, the autoencoder first), warmup 1 epoch, lr x 0.2 at
    /// epoch 12 (ABCD: 16). The ablation VONs get exactly the full VON's CPU schedule, so the
    /// ablation compares like with like (the paper's ablations also share the full model's
    /// protocol, at 175 epochs): a shorter one (12 epochs, the autoencoder phase 5) left the
    /// first ablation on the mean-image plateau (static reconstruction 1.15e-2 at epoch 7).
    pub fn preset(name: &str) -> Result<(Self, ModelConfig), TrainError> {
        let (model, profile) = name.split_once('@').unwrap_or((name, "cpu"));
        let model_cfg = ModelConfig::preset(model).map_err(|_| {
            TrainError::Config(format!(
                "unknown training preset `{name}`; use <model>[@cpu|@paper|@tiny] with <model> one of: {}",
                PRESETS.join(", ")
            ))
        })?;
        let profile = match profile {
            "cpu" => Profile::Cpu,
            "paper" => Profile::Paper,
            "tiny" => Profile::Tiny,
            other => {
                return Err(TrainError::Config(format!(
                    "unknown profile `{other}` in preset `{name}`; profiles are cpu, paper, tiny"
                )));
            }
        };
        let abcd = matches!(model_cfg.decoder, DecoderConfig::Abcd(_));
        let mut cfg = Self::paper(model, profile, loss_weights(model, &model_cfg));
        profile.compress(&mut cfg, abcd);
        if model == "von_ablation5" {
            // Ablation 5: single-step training only.
            cfg.horizon_schedule = vec![[0, 1]];
        }
        cfg.validate()?;
        Ok((cfg, model_cfg))
    }

    /// The paper's protocol for `model` (500 epochs, ablations 175).
    fn paper(model: &str, profile: Profile, weights: LossWeights) -> Self {
        let profile_name = match profile {
            Profile::Cpu => "cpu",
            Profile::Paper => "paper",
            Profile::Tiny => "tiny",
        };
        Self {
            version: TRAIN_CONFIG_VERSION,
            name: format!("{model}@{profile_name}"),
            model_preset: model.to_owned(),
            profile,
            epochs: if model.starts_with("von_ablation") { 175 } else { 500 },
            batch_size: 32,
            batch_stride: 1,
            max_batches: 0,
            horizon_schedule: vec![[0, 1], [25, 3], [50, 5], [100, 10]],
            weights,
            lr: 1e-3,
            weight_decay: 1e-2,
            warmup_epochs: 5,
            decay_every: 150,
            decay_gamma: 0.2,
            grad_clip: 1.0,
            train_fraction: 0.8,
            rest_batch: 32,
            checkpoint_every: 10,
            seed: 0,
            lanes: DEFAULT_LANES,
        }
    }

    /// The multi-step horizon at `epoch`.
    pub fn horizon(&self, epoch: usize) -> usize {
        self.horizon_schedule
            .iter()
            .take_while(|[e, _]| *e <= epoch)
            .last()
            .map_or(1, |[_, n]| *n)
    }

    /// The longest horizon of the schedule.
    pub fn max_horizon(&self) -> usize {
        self.horizon_schedule.iter().map(|[_, n]| *n).max().unwrap_or(1)
    }

    /// Learning rates `(decoder, everything else)` at `epoch`.
    pub fn learning_rates(&self, epoch: usize) -> (f64, f64) {
        let decay = self.decay_gamma.powi((epoch / self.decay_every.max(1)) as i32);
        let warm = if epoch < self.warmup_epochs {
            0.1 + 0.9 * epoch as f64 / self.warmup_epochs as f64
        } else {
            1.0
        };
        (self.lr * decay, self.lr * decay * warm)
    }

    /// Checks every field; errors name it.
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |field: &str, why: String| Err(TrainError::Config(format!("`{field}`: {why}")));
        if self.version != TRAIN_CONFIG_VERSION {
            return bad(
                "version",
                format!(
                    "{} is not supported (this build reads {TRAIN_CONFIG_VERSION})",
                    self.version
                ),
            );
        }
        if self.epochs == 0 {
            return bad("epochs", "must be > 0".into());
        }
        if self.batch_size < 2 {
            return bad("batch_size", format!("{} must be >= 2", self.batch_size));
        }
        if self.batch_stride == 0 {
            return bad("batch_stride", "must be > 0".into());
        }
        if self.horizon_schedule.is_empty() || self.horizon_schedule[0][0] != 0 {
            return bad("horizon_schedule", "must start at epoch 0".into());
        }
        if self.horizon_schedule.windows(2).any(|w| w[1][0] <= w[0][0]) {
            return bad("horizon_schedule", "epochs must increase".into());
        }
        if let Some([_, n]) = self
            .horizon_schedule
            .iter()
            .find(|[_, n]| *n == 0 || *n >= self.batch_size)
        {
            return bad(
                "horizon_schedule",
                format!("horizon {n} must be in 1..{}", self.batch_size),
            );
        }
        let w = &self.weights;
        for (name, v) in [
            ("weights.beta", w.beta),
            ("weights.lam_o", w.lam_o),
            ("weights.lam_z", w.lam_z),
            ("weights.lam_steady", w.lam_steady),
            ("weights.lam_attn", w.lam_attn),
            ("weights.lam_attn_pos", w.lam_attn_pos),
            ("weight_decay", self.weight_decay),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(name, format!("{v} must be a finite number >= 0"));
            }
        }
        for (name, v) in [
            ("lr", self.lr),
            ("decay_gamma", self.decay_gamma),
            ("grad_clip", self.grad_clip),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(name, format!("{v} must be a finite number > 0"));
            }
        }
        if !(self.train_fraction > 0.0 && self.train_fraction < 1.0) {
            return bad("train_fraction", format!("{} must be in (0, 1)", self.train_fraction));
        }
        if self.checkpoint_every == 0 {
            return bad("checkpoint_every", "must be > 0".into());
        }
        if !(1..=64).contains(&self.lanes) {
            return bad("lanes", format!("{} must be in 1..=64", self.lanes));
        }
        Ok(())
    }
}

/// The paper's loss weights for `model` (attention terms for ABCD models, the coupling term
/// for the VON), with the ablations' changes (ablations 1, 6 and 7 change the model, 5 the
/// horizon).
fn loss_weights(model: &str, cfg: &ModelConfig) -> LossWeights {
    let abcd = matches!(cfg.decoder, DecoderConfig::Abcd(_));
    let von = abcd && matches!(cfg.dynamics, DynamicsConfig::Oscillator { node_dim: 2, .. });
    let mut w = LossWeights {
        beta: 1e-4,
        lam_o: 1.0,
        lam_z: 1.0,
        lam_steady: 1.0,
        lam_attn: if von {
            0.005
        } else if abcd {
            0.01
        } else {
            0.0
        },
        lam_attn_pos: if von { 0.01 } else { 0.0 },
    };
    match model {
        "von_ablation2" => {
            w.lam_o = 10.0;
            w.lam_z = 0.1;
        }
        "von_ablation3" => w.beta = 0.01,
        "von_ablation4" => w.lam_steady = 0.0,
        _ => {}
    }
    w
}

impl Profile {
    /// Compresses the paper's protocol to this profile's budget (`@paper` keeps it).
    fn compress(self, cfg: &mut TrainConfig, abcd: bool) {
        match self {
            Profile::Paper => {}
            Profile::Cpu => {
                // Plain decoders step in ~0.2 s, ABCD models in ~1.0 s at horizon 10 (batch 32,
                // 2 cores): the ABCD models visit two thirds as many batches per epoch.
                cfg.batch_stride = if abcd { 12 } else { 8 };
                cfg.epochs = 20;
                // The ABCD models first learn the autoencoder at H = 1: measured on the twin,
                // the ABCD sits at the mean-image MSE (1.15e-2) for about 550 steps before its
                // attention localises the robot (PyTorch on the same losses does the same);
                // multi-step losses on still-poor predictions, started earlier, hold the
                // decoder on the mean image (a VON run stayed there for 1300 steps).
                cfg.horizon_schedule = if abcd {
                    vec![[0, 1], [8, 3], [10, 5], [12, 10]]
                } else {
                    vec![[0, 1], [2, 3], [4, 5], [6, 10]]
                };
                cfg.warmup_epochs = 1;
                cfg.decay_every = if abcd { 16 } else { 12 };
                cfg.checkpoint_every = 1;
            }
            Profile::Tiny => {
                cfg.epochs = 3;
                cfg.batch_stride = 1;
                cfg.max_batches = 2;
                cfg.horizon_schedule = vec![[0, 1], [1, 3], [2, 5]];
                cfg.warmup_epochs = 1;
                cfg.decay_every = 2;
                cfg.checkpoint_every = 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_follow_the_paper_and_the_ablations() {
        let (von, _) = TrainConfig::preset("von@paper").unwrap();
        assert_eq!(von.epochs, 500);
        assert_eq!((von.weights.lam_attn, von.weights.lam_attn_pos), (0.005, 0.01));
        assert_eq!(
            [
                von.horizon(0),
                von.horizon(24),
                von.horizon(25),
                von.horizon(99),
                von.horizon(100)
            ],
            [1, 1, 3, 5, 10]
        );
        let (k, _) = TrainConfig::preset("koopman_abcd@paper").unwrap();
        assert_eq!((k.weights.lam_attn, k.weights.lam_attn_pos), (0.01, 0.0));
        let (a2, _) = TrainConfig::preset("von_ablation2@paper").unwrap();
        assert_eq!((a2.weights.lam_o, a2.weights.lam_z, a2.epochs), (10.0, 0.1, 175));
        let (a5, _) = TrainConfig::preset("von_ablation5").unwrap();
        assert_eq!(a5.max_horizon(), 1);
        // On the CPU an ablation gets the full VON's schedule, so the comparison is like for like.
        let (vc, _) = TrainConfig::preset("von@cpu").unwrap();
        let (a1, _) = TrainConfig::preset("von_ablation1@cpu").unwrap();
        assert_eq!(
            (a1.epochs, &a1.horizon_schedule, a1.batch_stride, a1.decay_every),
            (vc.epochs, &vc.horizon_schedule, vc.batch_stride, vc.decay_every)
        );
        assert_eq!(a5.profile, Profile::Cpu);
        // Warmup from 0.1 lr; the decoder is not warmed up; step decay.
        let (dec, rest) = von.learning_rates(0);
        assert!((dec - 1e-3).abs() < 1e-12 && (rest - 1e-4).abs() < 1e-12);
        let (dec, rest) = von.learning_rates(150);
        assert!((dec - 2e-4).abs() < 1e-12 && (rest - 2e-4).abs() < 1e-12);
        let err = TrainConfig::preset("vonn@cpu").unwrap_err().to_string();
        assert!(err.contains("unknown training preset `vonn@cpu`"), "{err}");
        assert!(
            TrainConfig::preset("von@gpu")
                .unwrap_err()
                .to_string()
                .contains("unknown profile `gpu`")
        );
    }
}

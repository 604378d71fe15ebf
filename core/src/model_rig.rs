//! A rig made from a model: **a learned model of a robot, not the robot**.
//!
//! The plant is a model's own latent dynamics at the model's step, driven through the twin's
//! pressure loop (first-order lag, rate limit, saturation, sensor noise: [`PressureParams`]);
//! its camera is the model's decoder plus pixel noise, quantised to uint8. With the authors'
//! real-robot Koopman + ABCD checkpoint it is a second lab whose frames look like the real
//! robot's (RGB, 60 Hz), behind the same protocol and safety as the twin.
//!
//! Bias to keep in mind: data recorded here is, by construction, what that one model can
//! express. A model of the same family (an ABCD-decoded Koopman) fits it more easily than
//! another; rankings measured here say how models learn *this* plant.
//!
//! ```no_run
//! # fn get_model() -> scr_core::model::LatentModel { unimplemented!() }
//! use scr_core::model_rig::{ModelRig, ModelRigConfig};
//! let mut rig = ModelRig::new(get_model(), ModelRigConfig::default(), 7).unwrap();
//! rig.command([0.0, 0.4, 0.0, 0.0]).unwrap();
//! for _ in 0..60 { rig.advance().unwrap(); }   // one second at the model's 60 Hz
//! let obs = rig.observe().unwrap();
//! assert_eq!(obs.image.len(), 3 * 32 * 32);
//! ```

use burn::prelude::*;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

use crate::control::FlatDynamics;
use crate::data::DataFormat;
use crate::model::params::tensor;
use crate::model::{LatentModel, ModelError};
use crate::twin::{INPUTS, PressureController, PressureError, PressureParams};

/// What every description of a model rig says first.
pub const LABEL: &str = "a learned model of a robot, not the robot";

/// Longest pressure-loop substep, s: the lag's exact discretisation is fine at any step, the
/// rate limit is applied per substep.
const MAX_SUBSTEP: f64 = 0.002;

/// Settings of a model rig. As a file (TOML, like `--twin-config`): `[pressure]` with the
/// twin's keys and `pixel_noise`; a partial file overrides only what it names.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelRigConfig {
    /// The pressure loop between the commands and the model's inputs (default: the twin's,
    /// 80 ms lag, 1.5 bar/s).
    pub pressure: PressureParams,
    /// Standard deviation of the camera's pixel noise, in `[0, 1]` units (default: 0.01,
    /// about 2.5 grey levels, like the twin's camera).
    pub pixel_noise: f32,
}

impl Default for ModelRigConfig {
    fn default() -> Self {
        Self {
            pressure: PressureParams::default(),
            pixel_noise: 0.01,
        }
    }
}

impl ModelRigConfig {
    /// A config from a TOML file's text: unknown keys and bad values are errors naming the key.
    pub fn from_toml(text: &str) -> Result<Self, ModelRigError> {
        let c: Self = toml::from_str(text).map_err(|e| ModelRigError::Config(e.message().to_owned()))?;
        c.validate()?;
        Ok(c)
    }

    fn validate(&self) -> Result<(), ModelRigError> {
        self.pressure.validate()?;
        if !(self.pixel_noise.is_finite() && (0.0..=0.5).contains(&self.pixel_noise)) {
            return Err(ModelRigError::Config(format!(
                "pixel_noise = {} must be in 0..=0.5",
                self.pixel_noise
            )));
        }
        Ok(())
    }
}

/// Why a model rig cannot be built or driven.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ModelRigError {
    /// The model cannot be a rig (inputs, rest frame, dynamics).
    #[error("this model cannot be a rig: {0}")]
    Unusable(String),
    /// A bad setting.
    #[error("model rig config: {0}")]
    Config(String),
    /// A bad command or pressure parameter.
    #[error(transparent)]
    Pressure(#[from] PressureError),
    /// The model's state left the finite numbers: the plant is lost.
    #[error("the model diverged at step {step}: its latent state is not finite")]
    Diverged {
        /// Steps since the rig was made.
        step: u64,
    },
    /// The model failed.
    #[error(transparent)]
    Model(#[from] ModelError),
}

/// One sample of the model rig.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ModelObservation {
    /// Simulated time, s.
    pub time: f64,
    /// Commanded pressures, bar.
    pub commanded: [f64; INPUTS],
    /// Measured pressures (sensor, with noise), bar.
    pub measured: [f64; INPUTS],
    /// Camera frame `C * H * W` uint8, row 0 at the top.
    pub image: Vec<u8>,
}

/// A model as a plant: latent state, input delays, pressure loop and camera noise.
pub struct ModelRig {
    model: LatentModel,
    dynamics: FlatDynamics<f32>,
    device: Device,
    config: ModelRigConfig,
    valves: PressureController,
    rng: rand_pcg::Pcg64Mcg,
    noise: Option<Normal<f32>>,
    /// `[z, z_dot]` now, and at rest.
    state: Vec<f32>,
    rest: Vec<f32>,
    /// The last `delays` inputs, oldest first.
    history: Vec<[f32; INPUTS]>,
    substeps: usize,
    step: u64,
    scratch: (Vec<f32>, Vec<f32>, Vec<f32>),
}

impl ModelRig {
    /// A rig from `model` at rest (its encoded rest frame, zero latent velocity, vented),
    /// seeded (sensor and pixel noise). The model must take four pressures and carry a rest
    /// frame ([`crate::model::ModelConfig::rest_frame`]).
    pub fn new(model: LatentModel, config: ModelRigConfig, seed: u64) -> Result<Self, ModelRigError> {
        config.validate()?;
        let cfg = model.config().clone();
        if cfg.actuation_dim != INPUTS {
            return Err(ModelRigError::Unusable(format!(
                "it takes {} pressures; the rig's pressure loop drives {INPUTS} chambers",
                cfg.actuation_dim
            )));
        }
        let rest_frame = cfg.rest_frame_f32().ok_or_else(|| {
            ModelRigError::Unusable(
                "the model file carries no rest frame: add one with `scr import-torch --rest-from FRAMES.npz`".into(),
            )
        })?;
        let device = Device::flex();
        let model = model.to_device(&device);
        let x = tensor(rest_frame, [1, cfg.channels, cfg.resolution, cfg.resolution], &device);
        let (z, _) = model.encode(x)?;
        let z: Vec<f32> = z.into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default();
        let mut rest = z.clone();
        rest.extend(std::iter::repeat_n(0.0, z.len()));
        let dynamics = FlatDynamics::from_model(&model)?;
        let scratch = (
            vec![0.0; 2 * cfg.latent_dim],
            vec![0.0; dynamics.tape_per_step()],
            vec![0.0; dynamics.work_len()],
        );
        let noise = (config.pixel_noise > 0.0)
            .then(|| Normal::new(0.0, config.pixel_noise).ok())
            .flatten();
        let substeps = (cfg.dt / MAX_SUBSTEP).ceil().max(1.0) as usize;
        let mut rig = Self {
            valves: PressureController::new(config.pressure.clone())?,
            rng: rand_pcg::Pcg64Mcg::seed_from_u64(seed),
            noise,
            state: rest.clone(),
            rest,
            history: Vec::new(),
            substeps,
            step: 0,
            scratch,
            dynamics,
            device,
            model,
            config,
        };
        rig.history = vec![rig.inputs(); cfg.actuation_delays];
        Ok(rig)
    }

    /// The frames, step and inputs this rig delivers (the model's).
    pub fn format(&self) -> DataFormat {
        self.model.config().format()
    }

    /// The settings.
    pub fn config(&self) -> &ModelRigConfig {
        &self.config
    }

    /// The model that is the plant.
    pub fn model(&self) -> &LatentModel {
        &self.model
    }

    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.step as f64 * self.model.config().dt
    }

    /// Sends setpoints in bar (held until the next command; saturated by the valves).
    pub fn command(&mut self, p: [f64; INPUTS]) -> Result<(), ModelRigError> {
        Ok(self.valves.command(p)?)
    }

    /// Back to rest now: the rest state, vented (what waiting until the robot has settled
    /// gives a real robot).
    pub fn settle(&mut self) -> Result<(), ModelRigError> {
        self.valves = PressureController::new(self.config.pressure.clone())?;
        self.state.copy_from_slice(&self.rest);
        let u = self.inputs();
        self.history.iter_mut().for_each(|h| *h = u);
        Ok(())
    }

    /// What the model feels: the chamber pressures as the sensor reads them without noise
    /// (the recordings it was trained on are sensor readings).
    fn inputs(&self) -> [f32; INPUTS] {
        let offset = self.config.pressure.sensor_offset;
        self.valves.chamber().map(|c| (c + offset) as f32)
    }

    /// Advances one model step: the pressure loop over `dt`, then the dynamics under the
    /// delayed inputs. A non-finite state is [`ModelRigError::Diverged`].
    pub fn advance(&mut self) -> Result<(), ModelRigError> {
        let dt = self.model.config().dt;
        for _ in 0..self.substeps {
            self.valves.step(dt / self.substeps as f64);
        }
        self.history.remove(0);
        self.history.push(self.inputs());
        let u: Vec<f32> = self.history.iter().flatten().copied().collect();
        let (next, tape, work) = &mut self.scratch;
        self.dynamics.step(&self.state, &u, next, tape, work);
        self.state.copy_from_slice(next);
        self.step += 1;
        if self.state.iter().any(|v| !v.is_finite()) {
            return Err(ModelRigError::Diverged { step: self.step });
        }
        Ok(())
    }

    /// The latent state `[z, z_dot]`.
    pub fn state(&self) -> &[f32] {
        &self.state
    }

    /// The sensors and the camera now.
    pub fn observe(&mut self) -> Result<ModelObservation, ModelRigError> {
        let l = self.model.config().latent_dim;
        let z = tensor(self.state[..l].to_vec(), [1, l], &self.device);
        let clean: Vec<f32> = self
            .model
            .decode(z)
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .unwrap_or_default();
        let image = clean
            .iter()
            .map(|&v| {
                let n = self.noise.map_or(0.0, |d| d.sample(&mut self.rng));
                ((v + n).clamp(0.0, 1.0) * 255.0).round() as u8
            })
            .collect();
        Ok(ModelObservation {
            time: self.time(),
            commanded: self.valves.commanded(),
            measured: self.valves.measure(&mut self.rng),
            image,
        })
    }
}

/// Runs `rig` (from rest) through `commands`, one per model step, and films it, as the twin's
/// recorder does ([`crate::twin::recorder::film`]): frame `i` is the camera and the sensors
/// before command `i`. `trajectory_time` is stored as given; `progress(done, total)` is
/// called every 500 frames and at the end. The recording's dt is the model's.
pub fn film(
    rig: &mut ModelRig,
    commands: &[[f64; INPUTS]],
    trajectory_time: Vec<f64>,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<crate::data::Recording, ModelRigError> {
    use crate::data::{FrameData, Frames, Layout, Recording};
    let n = commands.len();
    if n < 2 || trajectory_time.len() != n {
        return Err(ModelRigError::Config(format!(
            "{n} commands and {} times: at least 2 of each, as many",
            trajectory_time.len()
        )));
    }
    let shape = rig.format().frame;
    let (mut images, mut measured, mut commanded) = (Vec::with_capacity(n * shape.len()), Vec::new(), Vec::new());
    rig.settle()?;
    for (i, cmd) in commands.iter().enumerate() {
        let obs = rig.observe()?;
        images.extend_from_slice(&obs.image);
        measured.extend_from_slice(&obs.measured);
        rig.command(*cmd)?;
        commanded.extend_from_slice(cmd);
        rig.advance()?;
        if (i + 1) % 500 == 0 || i + 1 == n {
            progress(i + 1, n);
        }
    }
    let rec = Recording {
        frames: Frames {
            count: n,
            channels: shape.channels,
            height: shape.height,
            width: shape.width,
            data: FrameData::U8(images),
        },
        actuation_dim: INPUTS,
        pressure: measured,
        trajectory_time: Some(trajectory_time),
        dt: rig.format().dt,
        layout: Layout::ScrMatch2,
        commanded: Some(commanded),
        backbone: None,
        tip: None,
        frame_ok: None,
        frame_time: None,
        scoring: None,
    };
    rec.validate().map_err(|e| ModelRigError::Config(e.to_string()))?;
    Ok(rec)
}

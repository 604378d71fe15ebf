//! A rig made from a model (`--rig model:FILE.scrmodel`): the model's latent dynamics behind
//! the twin's pressure loop, filmed by its decoder ([`scr_core::model_rig`]). A learned model
//! of a robot, not the robot: every description says so. Same protocol and safety as the
//! twin rig; its step and frames are the model's. Between runs it keeps running in simulated
//! time like the twin rig; a run from rest starts from the model's rest.

use std::time::{Duration, Instant};

use scr_core::model::LatentModel;
use scr_core::model_rig::{LABEL, ModelRig as Plant, ModelRigConfig, ModelRigError};

use super::{Rig, RigError, RigInfo, Sample, check_setpoint};

/// Idle time simulated at most before an observation (as the twin rig).
const MAX_IDLE: Duration = Duration::from_secs(15);

/// A model as the bridge's rig.
pub struct ModelRig {
    plant: Plant,
    info: RigInfo,
    clock: Instant,
}

impl ModelRig {
    /// The rig of `model` (named `name`), seeded; refused by name when the model cannot be a
    /// plant (no rest frame, another number of chambers).
    pub fn new(model: LatentModel, name: &str, config: ModelRigConfig, seed: u64) -> Result<Self, RigError> {
        let max = config.pressure.max_pressure;
        let plant = Plant::new(model, config, seed).map_err(|e| RigError::Lost(e.to_string()))?;
        let format = plant.format();
        Ok(Self {
            info: RigInfo {
                camera: Some(format!("the model's decoder, {}", format.frame)),
                frame: Some(format.frame),
                ..RigInfo::new("model", format!("model {name} ({LABEL})"), 4, max, format.dt)
            },
            plant,
            clock: Instant::now(),
        })
    }

    fn step(&mut self) -> Result<(), RigError> {
        self.plant.advance().map_err(lost)
    }

    /// Simulates the wall time since the last step (at most [`MAX_IDLE`]).
    fn catch_up(&mut self) -> Result<(), RigError> {
        let steps = (self.clock.elapsed().min(MAX_IDLE).as_secs_f64() / self.info.dt).floor() as usize;
        self.clock = Instant::now();
        (0..steps).try_for_each(|_| self.step())
    }

    fn sample(&mut self) -> Result<Sample, RigError> {
        let o = self.plant.observe().map_err(lost)?;
        Ok(Sample {
            measured: o.measured.to_vec(),
            frame: Some(o.image),
            frame_stamp: Some(Instant::now()),
            camera_error: None,
            tip: None,
        })
    }
}

/// A diverged model is a lost rig: the run stops, vents and is recorded.
fn lost(e: ModelRigError) -> RigError {
    RigError::Lost(format!("{e} ({LABEL})"))
}

impl Rig for ModelRig {
    fn info(&self) -> RigInfo {
        self.info.clone()
    }

    fn tick(&mut self, setpoint: &[f64]) -> Result<Sample, RigError> {
        check_setpoint(&self.info, setpoint)?;
        let cmd = [setpoint[0], setpoint[1], setpoint[2], setpoint[3]];
        self.plant.command(cmd).map_err(|e| RigError::Refused(e.to_string()))?;
        self.step()?;
        self.clock = Instant::now();
        self.sample()
    }

    /// Vents; a plant whose state is no longer finite is put back at rest (it cannot relax).
    fn vent(&mut self) -> Result<(), RigError> {
        if self.plant.state().iter().any(|v| !v.is_finite()) {
            self.plant.settle().map_err(lost)?;
        }
        self.plant
            .command([0.0; 4])
            .map_err(|e| RigError::Refused(e.to_string()))?;
        // A diverging model while idle is a lost rig too.
        self.catch_up()
    }

    fn observe(&mut self) -> Result<Sample, RigError> {
        self.catch_up()?;
        self.sample()
    }

    /// Vented and at the model's rest at once (the twin rig simulates the wait; a learned
    /// model need not relax to its own rest frame, so the rig puts it there, as waiting puts
    /// a robot).
    fn settle(&mut self) -> Result<(), RigError> {
        self.plant.settle().map_err(lost)?;
        self.clock = Instant::now();
        Ok(())
    }
}

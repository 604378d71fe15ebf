//! The physics twin as a rig, in-process: each tick commands the twin's pressure loop,
//! advances it 20 ms and films it.

use scr_core::twin::{Observation, Twin, TwinConfig};

use super::{Rig, RigError, RigInfo, Sample, check_setpoint};

/// The twin rig.
pub struct TwinRig {
    twin: Twin,
    obs: Observation,
    info: RigInfo,
}

impl TwinRig {
    /// A twin with the default robot, seeded.
    pub fn new(seed: u64) -> Result<Self, RigError> {
        Self::with_config(TwinConfig::default(), seed)
    }

    /// A twin variant (`--twin-config`), seeded.
    pub fn with_config(config: TwinConfig, seed: u64) -> Result<Self, RigError> {
        let max = config.pressure.max_pressure;
        let twin = Twin::new(config, seed).map_err(|e| RigError::Lost(e.to_string()))?;
        Ok(Self {
            twin,
            obs: Observation::default(),
            info: RigInfo {
                kind: "twin".into(),
                firmware: "twin-1".into(),
                channels: 4,
                max_pressure: max,
            },
        })
    }

    fn sample(&mut self) -> Sample {
        self.twin.observe_into(&mut self.obs);
        Sample {
            measured: self.obs.measured.to_vec(),
            frame: Some(self.obs.image.clone()),
            tip: Some(self.obs.tip),
        }
    }
}

impl Rig for TwinRig {
    fn info(&self) -> RigInfo {
        self.info.clone()
    }

    fn tick(&mut self, setpoint: &[f64]) -> Result<Sample, RigError> {
        check_setpoint(&self.info, setpoint)?;
        let cmd = [setpoint[0], setpoint[1], setpoint[2], setpoint[3]];
        self.twin
            .command(cmd)
            .map_err(|e| RigError::Refused(e.to_string()))?;
        self.twin.advance();
        Ok(self.sample())
    }

    fn vent(&mut self) -> Result<(), RigError> {
        self.twin
            .command([0.0; 4])
            .map_err(|e| RigError::Refused(e.to_string()))
    }

    fn observe(&mut self) -> Result<Sample, RigError> {
        Ok(self.sample())
    }
}

//! The physics twin as a rig, in-process: each tick commands the twin's pressure loop,
//! advances it 20 ms and films it. Between runs the twin keeps running, as a real robot does:
//! the idle time is simulated (under the last command, vented after a run) before the next
//! observation, so a run starts from a robot that has relaxed, not from a frozen one.

use std::time::{Duration, Instant};

use scr_core::twin::{FRAME_DT, Observation, Twin, TwinConfig};

use super::{Rig, RigError, RigInfo, Sample, check_setpoint};

/// Idle time simulated at most before an observation: after 15 s the robot is at rest (its
/// first mode decays in about 1.2 s), and 750 frames cost about 25 ms, before the run's clock
/// starts.
const MAX_IDLE: Duration = Duration::from_secs(15);

/// The physics twin in-process, keeping its state between runs like a real robot.
pub struct TwinRig {
    twin: Twin,
    obs: Observation,
    info: RigInfo,
    /// Wall time up to which the twin has been simulated.
    clock: Instant,
    /// Frames simulated since the last setpoint of a run (the robot's time to relax).
    idle_frames: usize,
}

impl TwinRig {
    /// A twin with the default robot, seeded.
    pub fn new(seed: u64) -> Result<Self, RigError> {
        Self::with_config(TwinConfig::default(), seed)
    }

    /// A twin variant (`--twin-config`), seeded.
    pub fn with_config(config: TwinConfig, seed: u64) -> Result<Self, RigError> {
        let max = config.pressure.max_pressure;
        let side = config.camera.resolution;
        let twin = Twin::new(config, seed).map_err(|e| RigError::Lost(e.to_string()))?;
        Ok(Self {
            twin,
            clock: Instant::now(),
            idle_frames: 0,
            obs: Observation::default(),
            info: RigInfo {
                camera: Some("twin camera 32x32".into()),
                frame: Some(scr_core::data::FrameShape::square(1, side)),
                ..RigInfo::new("twin", "twin-1".into(), 4, max, FRAME_DT)
            },
        })
    }

    /// Simulates the wall time since the last step (at most [`MAX_IDLE`]).
    fn catch_up(&mut self) {
        let idle = self.clock.elapsed().min(MAX_IDLE);
        let frames = (idle.as_secs_f64() / FRAME_DT).floor() as usize;
        for _ in 0..frames {
            self.twin.advance();
        }
        self.idle_frames += frames;
        self.clock = Instant::now();
    }

    fn sample(&mut self) -> Sample {
        self.twin.observe_into(&mut self.obs);
        Sample {
            measured: self.obs.measured.to_vec(),
            frame: Some(self.obs.image.clone()),
            frame_stamp: Some(Instant::now()),
            tip: Some(self.obs.tip),
            camera_error: None,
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
        self.twin.command(cmd).map_err(|e| RigError::Refused(e.to_string()))?;
        self.twin.advance();
        // A tick is one step of the run's own 50 Hz schedule, not idle time.
        self.clock = Instant::now();
        self.idle_frames = 0;
        Ok(self.sample())
    }

    fn vent(&mut self) -> Result<(), RigError> {
        self.catch_up();
        self.twin
            .command([0.0; 4])
            .map_err(|e| RigError::Refused(e.to_string()))
    }

    fn observe(&mut self) -> Result<Sample, RigError> {
        self.catch_up();
        Ok(self.sample())
    }

    /// Vented, the twin relaxes for the rest of `MAX_IDLE` (15 s) since the last run's last
    /// setpoint, simulated at once (a lab would wait that long; the twin need not).
    fn settle(&mut self) -> Result<(), RigError> {
        self.vent()?;
        let need = (MAX_IDLE.as_secs_f64() / FRAME_DT).round() as usize;
        while self.idle_frames < need {
            self.twin.advance();
            self.idle_frames += 1;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_from_rest_starts_from_the_rest_state_right_after_an_abort() {
        let mut rig = TwinRig::new(2).unwrap();
        let rest = rig.observe().unwrap();
        for _ in 0..100 {
            rig.tick(&[0.0, 0.0, 0.6, 0.3]).unwrap();
        }
        rig.vent().unwrap();
        // No wall time passes: settling is simulated.
        rig.settle().unwrap();
        let s = rig.observe().unwrap();
        assert!(s.measured.iter().all(|p| p.abs() < 0.01), "{:?}", s.measured);
        let (t, r) = (s.tip.unwrap(), rest.tip.unwrap());
        assert!((t[0] - r[0]).hypot(t[1] - r[1]) < 1e-3, "{t:?} vs rest {r:?}");
    }

    #[test]
    fn the_twin_relaxes_while_idle_instead_of_freezing() {
        let mut rig = TwinRig::new(1).unwrap();
        let rest_tip = rig.observe().unwrap().tip.unwrap();
        // Bend it for 2 s, then vent as the bridge does after a run.
        for _ in 0..100 {
            rig.tick(&[0.0, 0.7, 0.0, 0.0]).unwrap();
        }
        let bent = rig.observe().unwrap();
        assert!((bent.tip.unwrap()[0] - rest_tip[0]).abs() > 0.01, "the tip moved");
        assert!(bent.measured[1] > 0.5);
        rig.vent().unwrap();
        // While idle the twin runs on: after 5 s (the first mode decays with a 1.2 s time
        // constant) the chambers are empty and the robot hangs again (a frozen twin would
        // still read 0.7 bar and a bent tip).
        std::thread::sleep(Duration::from_secs(5));
        let later = rig.observe().unwrap();
        assert!(later.measured.iter().all(|p| p.abs() < 0.02), "{:?}", later.measured);
        let tip = later.tip.unwrap();
        let off = (tip[0] - rest_tip[0]).hypot(tip[1] - rest_tip[1]);
        let was = (bent.tip.unwrap()[0] - rest_tip[0]).hypot(bent.tip.unwrap()[1] - rest_tip[1]);
        assert!(off < 0.1 * was && off < 0.003, "{off} m from rest (bent: {was} m)");
    }
}

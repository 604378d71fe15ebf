//! Recording sessions on the twin: excite it, film it, and return a [`Recording`] in the
//! authors' layout with our ground-truth extras.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::excitation::{self, SmoothParams};
use super::{FRAME_DT, INPUTS, Observation, Twin, TwinConfig, TwinError};
use crate::data::{Backbone, Frames, Layout, Recording, SCR_MATCH2_DT};

/// What kind of excitation to record.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum RecordingKind {
    /// Smooth random excitation (training data).
    Smooth,
    /// Random steps held 18 s (validation data; the static set is derived from it).
    Steps,
}

/// Leading rest of a smooth recording: 5 s.
pub const SMOOTH_REST_FRAMES: usize = 250;
/// Leading rest of a step recording: 882 frames, so that the authors' static-set indices
/// `arange(1782, N, 900)` fall on the last frame of each hold.
pub const STEPS_REST_FRAMES: usize = 882;
/// Hold time of a step, in frames (18 s).
pub const STEP_HOLD_FRAMES: usize = 900;

/// A recording request.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordSpec {
    /// Excitation kind.
    pub kind: RecordingKind,
    /// Total number of frames, rest included.
    pub frames: usize,
    /// Frame interval, s (the twin's 0.02; a model rig's is its model's).
    pub dt: f64,
    /// Seed for the excitation and all noise.
    pub seed: u64,
    /// Smooth-excitation parameters.
    pub smooth: SmoothParams,
}

impl RecordSpec {
    /// A twin recording of `minutes` minutes (rounded to whole frames).
    pub fn minutes(kind: RecordingKind, minutes: f64, seed: u64) -> Result<Self, TwinError> {
        Self::minutes_at(kind, minutes, seed, FRAME_DT)
    }

    /// A recording of `minutes` minutes at frame interval `dt` (s): the rest, the holds and
    /// the excitation keep their seconds.
    pub fn minutes_at(kind: RecordingKind, minutes: f64, seed: u64, dt: f64) -> Result<Self, TwinError> {
        if !(minutes.is_finite() && minutes > 0.0 && dt.is_finite() && dt > 0.0) {
            return Err(TwinError::Duration(minutes));
        }
        let frames = (minutes * 60.0 / dt).round() as usize;
        if frames < 2 {
            return Err(TwinError::Duration(minutes));
        }
        Ok(Self {
            kind,
            frames,
            dt,
            seed,
            smooth: SmoothParams::default(),
        })
    }

    /// `n` frames at the twin's rate in frames at this spec's.
    fn scaled(&self, n: usize) -> usize {
        (n as f64 * FRAME_DT / self.dt).round() as usize
    }

    /// The commanded pressures per frame and the trajectory time per frame.
    pub fn commands(&self) -> (Vec<[f64; INPUTS]>, Vec<f64>) {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        // The excitation has its own generator, independent of the twin's sensor noise.
        rng.set_stream(1);
        let rest = self
            .scaled(match self.kind {
                RecordingKind::Smooth => SMOOTH_REST_FRAMES,
                RecordingKind::Steps => STEPS_REST_FRAMES,
            })
            .min(self.frames);
        let active = self.frames - rest;
        let excitation = match self.kind {
            RecordingKind::Smooth => excitation::smooth(active, self.dt, &self.smooth, &mut rng),
            RecordingKind::Steps => excitation::steps(
                active,
                self.scaled(STEP_HOLD_FRAMES),
                self.smooth.max_pressure,
                &mut rng,
            ),
        };
        let mut cmd = vec![[0.0; INPUTS]; rest];
        cmd.extend(excitation);
        let time = (0..self.frames)
            .map(|i| if i < rest { 0.0 } else { (i - rest + 1) as f64 * self.dt })
            .collect();
        (cmd, time)
    }
}

/// Runs the twin through the excitation and films it. `progress(done, total)` is called
/// every 500 frames and at the end.
pub fn record(
    config: &TwinConfig,
    spec: &RecordSpec,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Recording, TwinError> {
    if (spec.dt - FRAME_DT).abs() > 1e-12 {
        return Err(TwinError::Replay(format!(
            "the twin films at {FRAME_DT} s a frame, the spec asks for {} s",
            spec.dt
        )));
    }
    let (commands, trajectory_time) = spec.commands();
    film(config, spec.seed, &commands, trajectory_time, progress)
}

/// Runs the twin (seeded with `seed`, at rest) through `commands`, one per 50 Hz frame, and
/// films it; `trajectory_time` (one per command, 0 for leading rest frames) is stored as
/// given. The recorder behind [`record`], also for replaying the commands of other runs
/// (e.g. a bridge's recordings) on the twin.
pub fn film(
    config: &TwinConfig,
    seed: u64,
    commands: &[[f64; INPUTS]],
    trajectory_time: Vec<f64>,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Recording, TwinError> {
    let n = commands.len();
    if n < 2 {
        return Err(TwinError::Replay(format!("{n} commands: at least 2 frames are needed")));
    }
    if trajectory_time.len() != n {
        return Err(TwinError::Replay(format!(
            "{} trajectory times for {n} commands",
            trajectory_time.len()
        )));
    }
    if let Some(i) = commands.iter().position(|c| c.iter().any(|v| !v.is_finite())) {
        return Err(TwinError::Replay(format!(
            "the command of frame {i} is not finite: {:?}",
            commands[i]
        )));
    }
    let mut twin = Twin::new(config.clone(), seed)?;
    let res = config.camera.resolution;
    let points = config.rod.links() + 1;
    let mut images = Vec::with_capacity(n * res * res);
    let mut measured = Vec::with_capacity(n * INPUTS);
    let mut commanded = Vec::with_capacity(n * INPUTS);
    let mut backbone = Vec::with_capacity(n * points * 2);
    let mut tip = Vec::with_capacity(n * 2);
    let mut obs = Observation::default();
    for (i, cmd) in commands.iter().enumerate() {
        // Frame i: the camera and the sensors now; then the command for the next 20 ms.
        twin.observe_into(&mut obs);
        images.extend_from_slice(&obs.image);
        measured.extend_from_slice(&obs.measured);
        backbone.extend(obs.backbone.iter().flat_map(|p| [p[0] as f32, p[1] as f32]));
        tip.extend_from_slice(&obs.tip);
        twin.command(*cmd)?;
        commanded.extend_from_slice(cmd);
        twin.advance();
        if (i + 1) % 500 == 0 || i + 1 == n {
            progress(i + 1, n);
        }
    }
    Ok(Recording {
        frames: Frames::gray_u8(n, res, res, images),
        actuation_dim: INPUTS,
        pressure: measured,
        trajectory_time: Some(trajectory_time),
        dt: SCR_MATCH2_DT,
        layout: Layout::ScrMatch2,
        commanded: Some(commanded),
        backbone: Some(Backbone { points, xy: backbone }),
        tip: Some(tip),
        frame_ok: None,
        frame_time: None,
        scoring: None,
    })
}

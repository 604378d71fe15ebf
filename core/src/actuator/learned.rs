//! A rig's pressure controller learned from the runs of its plans: the commands sent and
//! the pressures the rig measured, kept for the most recent runs and identified together
//! ([`super::identify::identify_runs`]). The closed loop plans and re-plans through it from
//! the next run on, without an excitation run or a controller file.
//!
//! Why: a re-plan that takes the commands for the measured pressures cannot tell a valve
//! slower than the one the model was recorded through, and on the twin with a controller
//! twice as slow the camera-only loop gained nothing over open loop (0.96 / 1.01 of its image
//! MSE, report/closed_loop), where planning through the identified controller halved it.
//! Every rig reports its measured pressures with every frame, so the data is there after the
//! first run. Why not within a run: the paper's dynamic trajectories last 3-4 s, shorter
//! than a fit needs data ([`super::identify::MIN_FRAMES`], 5 s), and a plan made without
//! the controller is the wrong reference for re-plans through it (its path leaves each
//! waypoint early, which the valve's lag makes up for; measured on the twin: the long set
//! four times worse when the re-plans switched to a controller model mid-run).

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use super::identify::{IdentifyOptions, identify_runs};
use super::{ActuatorError, ActuatorModel};

/// The excitation ([`super::excitation::for_rig`]) a learner runs first on a rig it has no
/// runs of, s (the fit needs 5 s). Why not learn from the first plans alone: a study's or a
/// session's first run would then go without a controller model, and on the twin with a
/// controller twice as slow that first setpoint trajectory scored 1.7x what it does through
/// the learned model.
pub const WARM_UP_SECONDS: f64 = 10.0;

/// Frames of the most recent runs kept and fitted (30 s at 50 Hz): enough for the fit to
/// see fast and slow motions, little enough to refit after every run in about a second.
pub const KEPT_FRAMES: usize = 1500;

/// One run's commands and measured pressures, row-major `(N, channels)`, in the recordings'
/// convention (measured frame `k` with the command sent after it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct RunSeries {
    commanded: Vec<f64>,
    measured: Vec<f64>,
}

/// The recent runs of one rig, and the controller they show.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControllerLearner {
    channels: usize,
    dt: f64,
    runs: VecDeque<RunSeries>,
    /// Runs taken in all (older ones are dropped beyond [`KEPT_FRAMES`]).
    taken: usize,
}

impl ControllerLearner {
    /// A learner for a rig of `channels` channels at step `dt` (s), with no runs yet.
    pub fn new(channels: usize, dt: f64) -> Self {
        Self {
            channels,
            dt,
            runs: VecDeque::new(),
            taken: 0,
        }
    }

    /// The rig's step it learns at, s.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Frames kept.
    pub fn frames(&self) -> usize {
        self.runs.iter().map(|r| r.measured.len()).sum::<usize>() / self.channels.max(1)
    }

    /// Runs taken so far (kept or dropped).
    pub fn runs(&self) -> usize {
        self.taken
    }

    /// Takes a finished run (its commands and measured pressures, row-major, bar); the oldest
    /// runs beyond [`KEPT_FRAMES`] are dropped, the newest always kept. A run of another shape
    /// or with a value that is not a number is refused and nothing changes.
    pub fn add_run(&mut self, commanded: &[f64], measured: &[f64]) -> Result<(), ActuatorError> {
        let m = self.channels;
        if m == 0 || commanded.len() != measured.len() || !commanded.len().is_multiple_of(m) {
            return Err(ActuatorError::Recording(format!(
                "a run of {} commanded and {} measured values does not make frames of {m} channels",
                commanded.len(),
                measured.len()
            )));
        }
        if commanded.iter().chain(measured).any(|v| !v.is_finite()) {
            return Err(ActuatorError::Recording(
                "a run has a pressure that is not a number".into(),
            ));
        }
        self.runs.push_back(RunSeries {
            commanded: commanded.to_vec(),
            measured: measured.to_vec(),
        });
        self.taken += 1;
        while self.runs.len() > 1 && self.frames() - self.runs[0].measured.len() / m >= KEPT_FRAMES {
            self.runs.pop_front();
        }
        Ok(())
    }

    /// The controller the kept runs show: each channel fitted as `scr identify-actuator`
    /// fits a recording, a channel no plan moved given the parameters of the one moved most.
    /// Refused (the reason named) while the runs are shorter than 5 s in all or moved nothing.
    pub fn fit(&self) -> Result<ActuatorModel, ActuatorError> {
        let runs: Vec<(&[f64], &[f64])> = self
            .runs
            .iter()
            .map(|r| (r.commanded.as_slice(), r.measured.as_slice()))
            .collect();
        let options = IdentifyOptions {
            lend_to_still_channels: true,
            ..IdentifyOptions::default()
        };
        let mut model = identify_runs(&runs, self.channels, self.dt, &options)?;
        model.source = format!(
            "learned from the last {} runs ({} frames) of {}",
            self.runs.len(),
            self.frames(),
            self.taken
        );
        Ok(model)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::actuator::ChannelModel;

    /// Runs of plans on a rig with a known valve: moving commands with steps on channels 0
    /// and 2, channels 1 and 3 held.
    fn run(truth: &ChannelModel, frames: usize, phase: f64) -> (Vec<f64>, Vec<f64>) {
        let command = |k: usize, c: usize| match c {
            0 => 0.3 + 0.2 * (k as f64 * 0.11 + phase).sin() + if (k / 40).is_multiple_of(2) { 0.2 } else { 0.0 },
            2 => 0.2 + 0.1 * (k as f64 * 0.07 + phase).sin() + if (k / 60) % 2 == 1 { 0.3 } else { 0.0 },
            _ => 0.1,
        };
        let mut noise = 12345u64 + (phase * 1e3) as u64;
        let mut jitter = || {
            noise = noise
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((noise >> 33) as f64 / (1u64 << 31) as f64 - 0.5) * 0.006
        };
        let series: Vec<Vec<f64>> = (0..4)
            .map(|c| truth.simulate(&(0..frames).map(|k| command(k, c)).collect::<Vec<_>>(), 0.1, 0.02))
            .collect();
        let u = (0..frames).flat_map(|k| (0..4).map(move |c| command(k, c))).collect();
        let y = (0..frames)
            .flat_map(|k| series.iter().map(|s| s[k]).collect::<Vec<_>>())
            .map(|v| v + jitter())
            .collect();
        (u, y)
    }

    #[test]
    fn runs_of_plans_give_the_valve_back_and_lend_it_to_the_held_channels() {
        let truth = ChannelModel {
            dead_time_steps: 2,
            time_constant: 0.16,
            rise_rate: 0.75,
            fall_rate: 0.9,
            max_pressure: None,
            offset: 0.004,
        };
        let mut learner = ControllerLearner::new(4, 0.02);
        let (u, y) = run(&truth, 150, 0.0);
        learner.add_run(&u, &y).unwrap();
        let err = learner.fit().unwrap_err().to_string();
        assert!(err.contains("150 frames") && err.contains("too short"), "{err}");
        for i in 1..4 {
            let (u, y) = run(&truth, 150, i as f64);
            learner.add_run(&u, &y).unwrap();
        }
        let model = learner.fit().unwrap();
        for c in [0, 2] {
            let ch = &model.channels[c];
            assert_eq!(ch.dead_time_steps, truth.dead_time_steps, "channel {c}: {ch:?}");
            for (got, want) in [
                (ch.time_constant, truth.time_constant),
                (ch.rise_rate, truth.rise_rate),
                (ch.fall_rate, truth.fall_rate),
            ] {
                assert!((got / want - 1.0).abs() < 0.1, "channel {c}: {ch:?}");
            }
            assert!((ch.offset - truth.offset).abs() < 0.002, "channel {c}: {ch:?}");
        }
        for c in [1, 3] {
            assert_eq!(
                model.channels[c],
                ChannelModel {
                    offset: 0.0,
                    ..model.channels[0].clone()
                }
            );
        }
        assert!(
            model.source.contains("last 4 runs (600 frames) of 4"),
            "{}",
            model.source
        );
    }

    #[test]
    fn old_runs_are_dropped_beyond_the_kept_frames_and_bad_runs_refused() {
        let mut learner = ControllerLearner::new(2, 0.02);
        for _ in 0..20 {
            learner.add_run(&vec![0.1; 2 * 200], &vec![0.1; 2 * 200]).unwrap();
        }
        assert_eq!(
            (learner.runs(), learner.frames()),
            (20, 1600),
            "the newest runs of at least {KEPT_FRAMES} frames"
        );
        let before = learner.clone();
        assert!(
            learner
                .add_run(&[0.1; 3], &[0.1; 3])
                .unwrap_err()
                .to_string()
                .contains("frames of 2 channels")
        );
        assert!(
            learner
                .add_run(&[0.1, f64::NAN], &[0.1, 0.1])
                .unwrap_err()
                .to_string()
                .contains("not a number")
        );
        assert_eq!(learner, before);
        let err = learner.fit().unwrap_err().to_string();
        assert!(err.contains("nothing to identify"), "{err}");
        let back: ControllerLearner = serde_json::from_str(&serde_json::to_string(&learner).unwrap()).unwrap();
        assert_eq!(back, learner);
    }
}

//! The rig's pressure controller as a study's plans use it: the file given with
//! `--actuator`, or, for a closed loop without one, the controller learned from the runs
//! made so far (`scr_core::actuator::learned`: every run's commands and measured pressures;
//! a rig it has no runs of is first excited for `WARM_UP_SECONDS`, as `scr
//! identify-actuator --twin` excites it), or none.
//!
//! The learned state is kept in the output folder beside the cells, written after every
//! run, so that a resumed study goes on from the runs it has made, as the cells do.

use std::path::{Path, PathBuf};

use anyhow::Context;
use scr_core::actuator::ActuatorModel;
use scr_core::actuator::learned::ControllerLearner;
use serde::{Deserialize, Serialize};

use scr_core::actuator::learned::WARM_UP_SECONDS;

use super::runner::{PlanRunner, Run};
use crate::fsio;

/// The controller a learned model's runs came from, as a cell records it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Learned {
    /// Runs taken before this one, the warm-up excitation included (the fit is of the most
    /// recent of them).
    pub runs: usize,
    /// Mean time constant over the channels, s.
    pub time_constant: f64,
    /// Mean dead time over the channels, steps.
    pub dead_time: f64,
    /// Mean rise and fall rate limits over the channels, bar/s.
    #[serde(default)]
    pub rates: (f64, f64),
}

/// Where the plans' controller model comes from.
pub enum RigController {
    /// None: plans take the commands for the measured pressures (the paper's).
    None,
    /// `--actuator`.
    Given(ActuatorModel),
    /// Learned from the runs, saved at `file`.
    Learned {
        learner: ControllerLearner,
        fitted: Option<ActuatorModel>,
        file: PathBuf,
    },
}

impl RigController {
    /// The learner kept at `file`, or a new one for `channels` channels at step `dt` (s).
    pub fn learning(file: &Path, channels: usize, dt: f64) -> anyhow::Result<Self> {
        let learner: ControllerLearner = match std::fs::read_to_string(file) {
            Ok(text) => serde_json::from_str(&text).with_context(|| {
                format!(
                    "{} is not a learned controller: delete it to start again",
                    file.display()
                )
            })?,
            Err(_) => ControllerLearner::new(channels, dt),
        };
        if (learner.dt() - dt).abs() > 1e-12 {
            anyhow::bail!(
                "{} learned a rig of step {} s, this rig's is {dt} s: use another --out (or delete it to start again)",
                file.display(),
                learner.dt()
            );
        }
        let fitted = learner.fit().ok();
        Ok(Self::Learned {
            learner,
            fitted,
            file: file.to_owned(),
        })
    }

    /// The model the next plan goes through, if any.
    pub fn model(&self) -> Option<&ActuatorModel> {
        match self {
            Self::None => None,
            Self::Given(m) => Some(m),
            Self::Learned { fitted, .. } => fitted.as_ref(),
        }
    }

    /// What a cell records of a learned model (none for a given one).
    pub fn learned(&self) -> Option<Learned> {
        let Self::Learned {
            learner,
            fitted: Some(m),
            ..
        } = self
        else {
            return None;
        };
        Some(Learned {
            runs: learner.runs(),
            time_constant: m.mean(|c| c.time_constant),
            dead_time: m.mean(|c| c.dead_time_steps as f64),
            rates: (m.mean(|c| c.rise_rate), m.mean(|c| c.fall_rate)),
        })
    }

    /// A learner with less than 5 s of runs excites `rig` first (`WARM_UP_SECONDS`, within
    /// its limits, as `scr identify-actuator`) and learns from it; returns what it did, to
    /// say. Nothing for a given model, none, or a learner that has its runs.
    pub fn warm_up(&mut self, rig: &mut dyn PlanRunner) -> anyhow::Result<Option<String>> {
        let Self::Learned { learner, .. } = self else {
            return Ok(None);
        };
        if learner.frames() >= scr_core::actuator::identify::MIN_FRAMES {
            return Ok(None);
        }
        let (rows, _) = scr_core::actuator::excitation::for_rig(&rig.limits(), WARM_UP_SECONDS, 0);
        let run = rig
            .run("learn-controller", &rows)
            .context("the excitation run that learns the rig's pressure controller")?;
        self.after_run(&run)?;
        Ok(Some(match self.model() {
            Some(m) => format!(
                "learned the rig's pressure controller from a {WARM_UP_SECONDS:.0} s excitation: time constant {:.0} ms (refined after every run)",
                m.mean(|c| c.time_constant) * 1e3
            ),
            None => format!(
                "a {WARM_UP_SECONDS:.0} s excitation taught nothing of the rig's pressure controller: the first runs go without one"
            ),
        }))
    }

    /// Takes a finished run: a learner adds it, refits (0.7 s natively for the 30 s it keeps) and saves itself.
    /// A run the learner cannot take (no measured pressures) leaves it as it was.
    pub fn after_run(&mut self, run: &Run) -> anyhow::Result<()> {
        let Self::Learned { learner, fitted, file } = self else {
            return Ok(());
        };
        let (u, y) = run.controller_series();
        if let Err(e) = learner.add_run(&u, &y) {
            tracing::warn!("this run is not learned from: {e}");
            return Ok(());
        }
        *fitted = learner.fit().ok();
        fsio::write_atomic(file, serde_json::to_string(learner)?.as_bytes())
    }
}

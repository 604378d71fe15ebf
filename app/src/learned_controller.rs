//! The page learns the rig's pressure controller from its runs, as `scr evaluate control
//! --closed-loop` does (`scr_core::actuator::learned`): a 10 s excitation first ("excite"),
//! then every run's commanded and measured pressures from the telemetry. The learned model
//! becomes the page's controller model (the one a loaded file takes), so plans and the closed
//! loop go through it. Why in the page: a rig the bridge knows no controller model of would
//! otherwise close the loop from the camera alone, which on the twin gained nothing with a
//! slower valve and was worse than open loop on the dynamic sets (docs/studies/closed_loop.md).

use scr_core::actuator::ActuatorModel;
use scr_core::actuator::learned::{ControllerLearner, WARM_UP_SECONDS};
use scr_core::control::{CostTerms, PLAN_VERSION, Plan};
use scr_core::protocol::Limits;

use crate::execution::Session;

/// The plan id prefix of the excitation runs (their result is no score of the page's plan).
pub const EXCITATION_ID: &str = "excitation";

/// The runs the page has learned from, this page session.
#[derive(Clone, Debug)]
pub struct PageLearner {
    learner: ControllerLearner,
}

impl Default for PageLearner {
    fn default() -> Self {
        Self {
            learner: ControllerLearner::new(4, scr_core::control::DT),
        }
    }
}

impl PageLearner {
    /// The excitation run for a rig of `limits`, as a plan the session can execute.
    pub fn excitation(limits: &Limits) -> Plan {
        let (pressures, _) = scr_core::actuator::excitation::for_rig(limits, WARM_UP_SECONDS, 0);
        Plan {
            version: PLAN_VERSION,
            model: EXCITATION_ID.into(),
            preset: EXCITATION_ID.into(),
            dt: limits.dt,
            pressures,
            latent: vec![],
            cost: vec![],
            terms: CostTerms::default(),
            evaluation: vec![],
            rate_limited_steps: 0,
            measured: None,
        }
    }

    /// A finished run's telemetry in the recordings' convention: telemetry step `k` carries
    /// setpoint `k` and the pressure measured after it (frame `k + 1`), so setpoint `k` pairs
    /// with the measured pressure of step `k - 1` (frame `k`), as `Run::controller_series`
    /// pairs a run's. Rows with another channel count (none came) end the series.
    pub fn series(session: &Session) -> (Vec<f64>, Vec<f64>) {
        let n = session.commanded.len().min(session.measured.len());
        let whole = |r: &Vec<f64>| r.len() == 4;
        let len = (1..n)
            .take_while(|&k| whole(&session.commanded[k]) && whole(&session.measured[k - 1]))
            .count();
        let u = session.commanded[1..1 + len].iter().flatten().copied().collect();
        let y = session.measured[..len].iter().flatten().copied().collect();
        (u, y)
    }

    /// Takes the session's finished run and refits: the model, or why there is none yet
    /// (fewer than 5 s of runs: "excite" first).
    pub fn take(&mut self, session: &Session) -> Result<ActuatorModel, String> {
        // Runs of a rig of another step (a model rig at 60 Hz after the twin) start again.
        if let Some(l) = &session.limits
            && (l.dt - self.learner.dt()).abs() > 1e-12
        {
            self.learner = ControllerLearner::new(4, l.dt);
        }
        let (u, y) = Self::series(session);
        self.learner.add_run(&u, &y).map_err(|e| e.to_string())?;
        let mut model = self.learner.fit().map_err(|e| e.to_string())?;
        // The learner's own words say how many of the runs the fit kept.
        model.source = format!("learned in this page {}", model.source.trim_start_matches("learned "));
        Ok(model)
    }
}

/// The learned model in words: its time constant and dead time, means over the channels.
pub fn describe(model: &ActuatorModel) -> String {
    let (tau, dead) = (
        model.mean(|c| c.time_constant),
        model.mean(|c| c.dead_time_steps as f64),
    );
    format!(
        "controller {}: time constant {:.0} ms, dead time {:.0} ms",
        model.source.replace("learned in this page", "learned"),
        tau * 1e3,
        dead * model.dt * 1e3
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use scr_core::actuator::ChannelModel;
    use scr_core::protocol::ServerMessage;

    /// A rig with a valve twice as slow as the twin's (0.16 s, 0.75 bar/s, one step dead time):
    /// the page's excitation, streamed as telemetry (setpoint `k` with the pressure measured
    /// after it), gives the valve back within 10 %.
    #[test]
    fn the_excitation_streamed_as_telemetry_gives_the_valve_back() {
        let limits = Limits {
            max_pressure: vec![1.0; 4],
            max_step_change: 0.1,
            max_steps: 10_000,
            dt: 0.02,
        };
        let plan = PageLearner::excitation(&limits);
        assert!(plan.pressures.len() >= 500, "{} steps", plan.pressures.len());
        let valve = ChannelModel {
            dead_time_steps: 1,
            time_constant: 0.16,
            rise_rate: 0.75,
            fall_rate: 0.75,
            max_pressure: None,
            offset: 0.0,
        };
        let mut session = Session::new();
        session
            .execute(crate::execution::RunRecord {
                plan_id: "excitation-1".into(),
                plan: plan.clone(),
                targets: Vec::new(),
                rest: Vec::new(),
                preview: Vec::new(),
                scored: false,
                model_digest: String::new(),
            })
            .unwrap();
        let rest = scr_core::control::REST_PRESSURE as f64;
        let mut chamber = vec![rest; 4];
        for (k, row) in plan.pressures.iter().enumerate() {
            let sent: Vec<f64> = row.iter().map(|&p| p as f64).collect();
            // The step after setpoint k ends in the pressure telemetry step k reports: one
            // step of dead time in the recordings' convention, as the twin's.
            for c in 0..4 {
                chamber[c] = valve.step(chamber[c], sent[c], 0.02);
            }
            let msg = ServerMessage::Telemetry {
                t: k as f64 * 0.02,
                step: k,
                commanded: sent,
                measured: chamber.clone(),
                frame: None,
            };
            session.apply(msg).unwrap();
        }
        let mut learner = PageLearner::default();
        let model = learner.take(&session).unwrap();
        for ch in &model.channels {
            assert_eq!(ch.dead_time_steps, 1, "{ch:?}");
            assert!((ch.time_constant / 0.16 - 1.0).abs() < 0.1, "{ch:?}");
            assert!(
                (ch.rise_rate / 0.75 - 1.0).abs() < 0.1 && (ch.fall_rate / 0.75 - 1.0).abs() < 0.1,
                "{ch:?}"
            );
        }
        assert_eq!(
            model.source,
            format!(
                "learned in this page from the last 1 runs ({} frames) of 1",
                plan.pressures.len() - 1
            )
        );
        assert!(
            describe(&model).starts_with("controller learned from the last 1 runs")
                && describe(&model).contains("time constant 1"),
            "{}",
            describe(&model)
        );
    }

    #[test]
    fn a_run_too_short_to_learn_from_says_to_excite_first() {
        let mut session = Session::new();
        for k in 0..100 {
            let msg = ServerMessage::Telemetry {
                t: k as f64 * 0.02,
                step: k,
                commanded: vec![0.1 + 0.001 * k as f64; 4],
                measured: vec![0.1; 4],
                frame: None,
            };
            session.apply(msg).unwrap();
        }
        let err = PageLearner::default().take(&session).unwrap_err();
        assert!(err.contains("too short"), "{err}");
    }
}

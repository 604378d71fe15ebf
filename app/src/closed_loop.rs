//! Closed-loop execution in the page: while a plan streams, every telemetry frame is encoded
//! by the plan's model (its own CPU copy) and fed to `scr_core::control::mpc::Tracker`; each
//! re-plan goes to the bridge as an `amend` of the running plan. The page shows how many
//! re-plans it made, how long they took against the 20 ms step, how many amendments the
//! bridge took and how many came late. It runs on the page's thread, where the telemetry
//! arrives: in its own Web Worker the re-plans took twice as long on a 2-core machine
//! (docs/planning.md, "Closed loop from the camera"). Plain Rust, tested natively.

use burn::prelude::*;
use scr_core::control::lead::AmendAnswer;
use scr_core::control::mpc::{Tracker, TrackerConfig};
use scr_core::control::{LatentTarget, Plan};
use scr_core::model::LatentModel;
use scr_core::model::params::tensor;
use scr_core::protocol::{ClientMessage, ErrorCode, Limits, ServerMessage, encode_client};

/// What the closed loop of one run did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LoopStats {
    /// Re-plans made.
    pub replans: usize,
    /// Amendments the bridge took.
    pub taken: usize,
    /// Amendments that came when their first step was due or past (the plan ran on).
    pub late: usize,
    /// The last re-plan time (encode + estimate + optimise), ms.
    pub last_ms: f64,
    /// The mean re-plan time, ms.
    pub mean_ms: f64,
    /// The largest re-plan time, ms.
    pub max_ms: f64,
    /// Answered amendments: from the page's send to the bridge's answer (`amended` or
    /// `amend_late`), mean and largest, ms.
    pub round_trip_ms: (f64, f64),
    /// Amendments answered.
    pub answered: usize,
    /// The size of the estimated disturbance (latent units): what the camera sees beyond
    /// the model.
    pub disturbance: f32,
    /// The input gain of the robot against the model the re-plans use now (1: the model as
    /// learned; `TrackerConfig::input_gains`).
    pub input_gain: f64,
    /// The speed of the robot against the model as learned, as the re-plans use it now: the
    /// plan's speed (the rig's fit, `PlanJob::speed`) times the observers' choice
    /// (`TrackerConfig::time_scales`).
    pub time_scale: f64,
    /// The controller model the re-plans go through (its `source`), where the plan was made
    /// through one: the page says so, as the loop then optimises commands, not pressures.
    pub through: Option<String>,
    /// The lead the re-plans use now, steps (sized to the page's latency:
    /// `scr_core::control::lead::Lead`).
    pub lead: usize,
}

impl LoopStats {
    /// One line for the page.
    pub fn describe(&self) -> String {
        let through = match &self.through {
            Some(source) => format!(" through the controller model ({source})"),
            None => String::new(),
        };
        format!(
            "closed loop{through}: {} re-plans (mean {:.1} ms, largest {:.1} ms, against the 20 ms step; amend round trip mean {:.1} ms, largest {:.1} ms), {} amendments taken, {} late; lead {} steps; disturbance {:.3}; input gain {:.2}, speed {:.2}",
            self.replans,
            self.mean_ms,
            self.max_ms,
            self.round_trip_ms.0,
            self.round_trip_ms.1,
            self.taken,
            self.late,
            self.lead,
            self.disturbance,
            self.input_gain,
            self.time_scale
        )
    }
}

/// The closed loop of one running plan.
pub struct PageLoop {
    model: LatentModel,
    /// The plan's speed of the model (the tracker's speeds are relative to it).
    speed: f64,
    tracker: Tracker,
    plan_id: String,
    /// When each unanswered amendment was sent (the bridge answers them in order).
    sent_at: std::collections::VecDeque<f64>,
    /// What it did so far.
    pub stats: LoopStats,
}

impl PageLoop {
    /// Tracks `plan` (uploaded as `plan_id`) made on `model` (a CPU copy) run at `speed`
    /// times its learned speed (the plan's, `PlanJob::speed`), from the encoded
    /// `rest_image`, within the rig's `limits`; `aim`: the plan's latent targets and rest,
    /// which the loop aims at where the plan is scored (`Tracker::aim_at`).
    // Eight inputs, each from another part of the page; a struct for them would only be
    // filled and emptied at the one call site.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        model: LatentModel,
        speed: f64,
        plan: &Plan,
        plan_id: &str,
        rest_image: &[f32],
        limits: &Limits,
        config: TrackerConfig,
        aim: Option<(&[LatentTarget], &LatentTarget)>,
    ) -> Result<Self, String> {
        let dynamics = scr_core::control::FlatDynamics::<f32>::from_model(&model)
            .map_err(|e| e.to_string())?
            .time_scaled(speed);
        let rest = encode(&model, rest_image)?;
        let start: Vec<f32> = rest
            .iter()
            .copied()
            .chain(std::iter::repeat_n(0.0, rest.len()))
            .collect();
        let latent_std = model.config().trained.as_ref().map_or(1.0, |t| t.latent_std as f32);
        let u_max = limits
            .max_pressure
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min)
            .min(0.9);
        let mut tracker = Tracker::new(
            dynamics,
            plan,
            &start,
            latent_std,
            u_max,
            Some(limits.max_step_change),
            config,
        )
        .map_err(|e| e.to_string())?;
        if let Some((targets, rest)) = aim {
            tracker
                .aim_at(&plan.evaluation, targets, rest)
                .map_err(|e| e.to_string())?;
        }
        // The page's first frames come while it is still busy with the run's start, and its
        // first re-plan pays for growing the wasm memory: in the page bench the late
        // amendments were among the first of a run (the 1st, 2nd or 7th of 39, four runs of
        // four). So one re-plan on a copy, thrown away, before the plan streams, and the first
        // re-plans 2 steps further ahead, coming down to the configured lead as the bridge
        // takes them early enough.
        let _ = tracker.clone().replan();
        tracker.start_ahead(2);
        let (lead, input_gain, time_scale) = (tracker.lead(), tracker.input_gain(), speed * tracker.time_scale());
        let stats = LoopStats {
            lead,
            input_gain,
            time_scale,
            ..LoopStats::default()
        };
        Ok(Self {
            model,
            speed,
            tracker,
            plan_id: plan_id.to_owned(),
            sent_at: Default::default(),
            stats,
        })
    }

    /// Re-plans through the rig's pressure controller (the `actuator.json` the plan was made
    /// through), as `Tracker::through_actuator`.
    pub fn through_actuator(&mut self, actuator: scr_core::actuator::ActuatorModel) -> Result<(), String> {
        let source = if actuator.source.is_empty() {
            "a controller model".to_string()
        } else {
            actuator.source.clone()
        };
        self.tracker.through_actuator(actuator).map_err(|e| e.to_string())?;
        self.stats.through = Some(source);
        Ok(())
    }

    /// The telemetry frame after step `step` (uint8) and the measured pressures with it (bar):
    /// the estimate advances and, when a re-plan is due, the `amend` message to send.
    /// `now_ms` times the re-plan.
    pub fn on_frame(
        &mut self,
        step: usize,
        frame: &[u8],
        measured: &[f64],
        now_ms: &dyn Fn() -> f64,
    ) -> Result<Option<String>, String> {
        let t0 = now_ms();
        let px: Vec<f32> = frame.iter().map(|&v| v as f32 / 255.0).collect();
        let y = encode(&self.model, &px)?;
        // Telemetry of step `step` carries the state after it: the tracker's `step + 1`.
        let k = step + 1;
        if k > self.tracker.len() {
            return Ok(None);
        }
        let p: Vec<f32> = measured.iter().map(|&v| v as f32).collect();
        self.tracker.measured(k, &p).map_err(|e| e.to_string())?;
        self.tracker.observe(k, &y).map_err(|e| e.to_string())?;
        self.stats.disturbance = self.tracker.disturbance().iter().map(|d| d * d).sum::<f32>().sqrt();
        self.stats.input_gain = self.tracker.input_gain();
        self.stats.time_scale = self.speed * self.tracker.time_scale();
        if !self.tracker.due(k) {
            return Ok(None);
        }
        let Some(a) = self.tracker.replan().map_err(|e| e.to_string())? else {
            return Ok(None);
        };
        let now = now_ms();
        let ms = now - t0;
        let st = &mut self.stats;
        st.mean_ms = (st.mean_ms * st.replans as f64 + ms) / (st.replans + 1) as f64;
        st.replans += 1;
        st.last_ms = ms;
        st.max_ms = st.max_ms.max(ms);
        self.sent_at.push_back(now);
        Ok(Some(encode_client(&ClientMessage::Amend {
            plan_id: self.plan_id.clone(),
            from_step: a.from_step,
            pressures: a
                .pressures
                .iter()
                .map(|r| r.iter().map(|&p| p as f64).collect())
                .collect(),
        })))
    }

    /// One message from the bridge, as the page received it: a telemetry frame may give the
    /// `amend` message to send; the answers to amendments are counted. `Ok(true)` in the
    /// second place once the run has completed (the loop has nothing more to do). The tests'
    /// form: the page decodes each message once and calls [`PageLoop::feed_message`].
    #[cfg(test)]
    pub fn feed(&mut self, text: &str, now_ms: &dyn Fn() -> f64) -> Result<(Option<String>, bool), String> {
        // Not the loop's to judge: the page says what is wrong with a bad message.
        let Ok(msg) = scr_core::protocol::decode_server(text) else {
            return Ok((None, false));
        };
        self.feed_message(&msg, now_ms)
    }

    /// `PageLoop::feed` of a message the page has decoded already (a telemetry message is
    /// a few KB of JSON, decoded once per frame).
    pub fn feed_message(
        &mut self,
        msg: &ServerMessage,
        now_ms: &dyn Fn() -> f64,
    ) -> Result<(Option<String>, bool), String> {
        match msg {
            ServerMessage::Telemetry {
                step,
                frame: Some(f),
                measured,
                ..
            } => Ok((self.on_frame(*step, f, measured, now_ms)?, false)),
            ServerMessage::Completed { plan_id, .. } if *plan_id == self.plan_id => Ok((None, true)),
            other => {
                self.on_reply(other, now_ms);
                Ok((None, false))
            }
        }
    }

    /// Counts the bridge's answers to the amendments, times their round trips, and sizes
    /// the lead of the next re-plans to them (`scr_core::control::lead::Lead`).
    pub fn on_reply(&mut self, msg: &ServerMessage, now_ms: &dyn Fn() -> f64) {
        match msg {
            ServerMessage::Amended {
                plan_id,
                from_step,
                next_step,
                ..
            } if *plan_id == self.plan_id => {
                self.stats.taken += 1;
                self.tracker.answered(AmendAnswer::Taken {
                    spare: next_step.map(|next| from_step.saturating_sub(next)),
                });
            }
            ServerMessage::Error {
                code: ErrorCode::AmendLate,
                ..
            } => {
                self.stats.late += 1;
                self.tracker.answered(AmendAnswer::Late);
            }
            _ => return,
        }
        self.stats.lead = self.tracker.lead();
        if let Some(sent) = self.sent_at.pop_front() {
            let st = &mut self.stats;
            let rt = now_ms() - sent;
            let n = st.answered as f64;
            st.round_trip_ms = ((st.round_trip_ms.0 * n + rt) / (n + 1.0), st.round_trip_ms.1.max(rt));
            st.answered += 1;
        }
    }
}

/// The encoder mean of one image in `[0, 1]`.
fn encode(model: &LatentModel, image: &[f32]) -> Result<Vec<f32>, String> {
    let c = model.config();
    let want = c.channels * c.resolution * c.resolution;
    if image.len() != want {
        return Err(format!(
            "a camera frame of {} pixels, the model takes {want}",
            image.len()
        ));
    }
    let (mu, _) = model
        .encode(tensor(
            image.to_vec(),
            [1, c.channels, c.resolution, c.resolution],
            &Device::flex(),
        ))
        .map_err(|e| e.to_string())?;
    mu.into_data().try_to_vec::<f32>().map_err(|e| format!("{e:?}"))
}

/// A word for the execution panel when "closed loop" is ticked for a plan made without a
/// controller model: its re-plans then take the commands for the measured pressures and
/// chase the controller's lag. On the twin that loop scored 0.53-1.01 of open loop's image
/// MSE, the one through the identified controller 0.42-0.50 (eight twins, docs/studies/closed_loop.md),
/// so the page says so before the run, not after; it names where the numbers are rather than
/// quoting them, since they change with every shipped model. `None`: nothing to say.
pub fn advice(closed: bool, plan_through_actuator: Option<bool>) -> Option<&'static str> {
    match (closed, plan_through_actuator) {
        (true, Some(false)) => Some(
            "this plan was made without a controller model: the closed loop then ignores the pressure controller's lag, \
             and on the twin it corrects much less than a loop planned through the identified controller \
             (docs/studies/closed_loop.md has the numbers). Load the rig's model (scr identify-actuator) in the planning panel, or start the bridge with --actuator, and plan again.",
        ),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use scr_core::control::{CostTerms, PLAN_VERSION, Rollout};
    use scr_core::model::ModelConfig;
    use scr_core::protocol::{ClientMessage, decode_client};

    /// A `t`-step plan holding 0.2 bar from the encoded rest image, with the model's path.
    fn hold_plan(model: &LatentModel, rest_image: &[f32], t: usize) -> Plan {
        let z0 = encode(model, rest_image).unwrap();
        let l = z0.len();
        let start: Vec<f32> = z0.iter().copied().chain(vec![0.0; l]).collect();
        let f = scr_core::control::FlatDynamics::<f32>::from_model(model).unwrap();
        let u: Vec<f32> = (0..t).flat_map(|k| [if k == 0 { 0.001 } else { 0.2 }; 4]).collect();
        let states = Rollout::new(f, t, 4).forward(&start, &u).to_vec();
        Plan {
            version: PLAN_VERSION,
            model: "von".into(),
            preset: "setpoint_normal".into(),
            dt: 0.02,
            pressures: u.chunks(4).map(<[f32]>::to_vec).collect(),
            latent: states.chunks(2 * l).map(<[f32]>::to_vec).collect(),
            cost: vec![],
            terms: CostTerms::default(),
            evaluation: vec![],
            rate_limited_steps: 0,
            measured: None,
        }
    }

    #[test]
    fn frames_drive_re_plans_that_become_amend_messages() {
        let model = LatentModel::new(ModelConfig::preset("von").unwrap(), 2, &Device::flex()).unwrap();
        let rest_image = vec![0.1f32; 1024];
        let t = 40;
        let plan = hold_plan(&model, &rest_image, t);
        let limits = Limits {
            max_pressure: vec![0.9; 4],
            max_step_change: 0.1,
            max_steps: 30_000,
            dt: 0.02,
        };
        let mut lp = PageLoop::new(
            model,
            1.0,
            &plan,
            "p1",
            &rest_image,
            &limits,
            TrackerConfig::default(),
            None,
        )
        .unwrap();
        let clock = std::cell::Cell::new(0.0);
        let now = || {
            clock.set(clock.get() + 1.0);
            clock.get()
        };
        let mut sent = Vec::new();
        for step in 0..t {
            let frame = vec![30u8; 1024];
            if let Some(m) = lp.on_frame(step, &frame, &[0.2; 4], &now).unwrap() {
                sent.push(m);
            }
        }
        // Re-plans at frames 5, 10, ... while the lead still fits: 5 steps at the start, the
        // configured 3 and 2 more until the bridge has taken ten early enough.
        assert_eq!(lp.stats.lead, 5);
        assert_eq!(lp.stats.replans, sent.len());
        assert_eq!(sent.len(), (1..=t).filter(|k| k % 5 == 0 && k + 5 < t).count());
        match decode_client(&sent[0]).unwrap() {
            ClientMessage::Amend {
                plan_id,
                from_step,
                pressures,
            } => {
                assert_eq!((plan_id.as_str(), from_step), ("p1", 5 + 5));
                assert_eq!(pressures.len(), t - from_step, "the plan's new tail");
            }
            other => panic!("{other:?}"),
        }
        // The clock ticks once per call: each re-plan took 1 ms (its start and end).
        assert_eq!((lp.stats.mean_ms, lp.stats.max_ms), (1.0, 1.0));
        let sent_last = clock.get();
        lp.on_reply(
            &ServerMessage::Amended {
                plan_id: "p1".into(),
                from_step: 8,
                steps: t,
                next_step: Some(6),
            },
            &now,
        );
        lp.on_reply(
            &ServerMessage::Error {
                code: ErrorCode::AmendLate,
                message: "late".into(),
            },
            &now,
        );
        assert_eq!((lp.stats.taken, lp.stats.late, lp.stats.answered), (1, 1, 2));
        // Round trips from each amendment's own send time. The clock ticks once per frame and
        // once more per re-plan: the first amendment was sent at tick 6 (frames 0-4, then the
        // re-plan's end), the second at 12; 40 frames and 6 re-plans end at 46, and the two
        // answers come at 47 and 48: 41 and 36 ms.
        assert_eq!(sent_last, 46.0);
        assert_eq!(lp.stats.round_trip_ms, (38.5, 41.0));
        // Another plan's answers and other messages are not counted.
        lp.on_reply(
            &ServerMessage::Amended {
                plan_id: "p9".into(),
                from_step: 8,
                steps: t,
                next_step: Some(6),
            },
            &now,
        );
        assert_eq!(lp.stats.answered, 2);
        let line = lp.stats.describe();
        assert!(
            line.contains("1 amendments taken, 1 late")
                && line.contains("mean 1.0 ms")
                && line.contains("amend round trip"),
            "{line}"
        );
        assert!(
            lp.on_frame(0, &[0u8; 10], &[0.0; 4], &now)
                .unwrap_err()
                .contains("10 pixels")
        );
    }

    /// The bridge's answers size the lead (`scr_core::control::lead`'s tests hold the rule): a
    /// late one grows it, and the next amendment starts that much further ahead; the page
    /// shows it.
    #[test]
    fn the_lead_follows_the_bridges_answers() {
        let model = LatentModel::new(ModelConfig::preset("von").unwrap(), 2, &Device::flex()).unwrap();
        let rest_image = vec![0.1f32; 1024];
        let t = 120;
        let plan = hold_plan(&model, &rest_image, t);
        let limits = Limits {
            max_pressure: vec![0.9; 4],
            max_step_change: 0.1,
            max_steps: 30_000,
            dt: 0.02,
        };
        let mut lp = PageLoop::new(
            model,
            1.0,
            &plan,
            "p1",
            &rest_image,
            &limits,
            TrackerConfig::default(),
            None,
        )
        .unwrap();
        let now = || 0.0;
        assert_eq!(lp.stats.lead, 5, "the configured 3 steps and 2 while the page starts");
        lp.on_reply(
            &ServerMessage::Error {
                code: ErrorCode::AmendLate,
                message: "late".into(),
            },
            &now,
        );
        assert_eq!(lp.stats.lead, 7);
        assert!(lp.stats.describe().contains("lead 7 steps"), "{}", lp.stats.describe());
        let sent: Vec<String> = (0..10)
            .filter_map(|step| lp.on_frame(step, &[30u8; 1024], &[0.2; 4], &now).unwrap())
            .collect();
        match decode_client(&sent[0]).unwrap() {
            ClientMessage::Amend { from_step, .. } => {
                assert_eq!(from_step, 5 + 7, "the re-plan after frame 5 starts 7 steps ahead")
            }
            other => panic!("{other:?}"),
        }
        // Ten taken with room to spare: one step shorter.
        for _ in 0..10 {
            lp.on_reply(
                &ServerMessage::Amended {
                    plan_id: "p1".into(),
                    from_step: 50,
                    steps: t,
                    next_step: Some(44),
                },
                &now,
            );
        }
        assert_eq!(lp.stats.lead, 6);
        // Many more: down to the configured lead, and no further.
        for _ in 0..100 {
            lp.on_reply(
                &ServerMessage::Amended {
                    plan_id: "p1".into(),
                    from_step: 50,
                    steps: t,
                    next_step: Some(44),
                },
                &now,
            );
        }
        assert_eq!(lp.stats.lead, 3);
    }

    /// The page passes the loop every bridge message as text: telemetry frames drive the same
    /// re-plans as `on_frame` (to the value), the answers are counted, and the loop ends at its
    /// own plan's completion only.
    #[test]
    fn the_bridges_messages_as_text_drive_the_same_loop() {
        use scr_core::protocol::encode_server;
        let model = LatentModel::new(ModelConfig::preset("von").unwrap(), 2, &Device::flex()).unwrap();
        let rest_image: Vec<f32> = (0..1024).map(|i| (i % 7) as f32 / 9.0 + 0.013).collect();
        let t = 40;
        let plan = hold_plan(&model, &rest_image, t);
        let limits = Limits {
            max_pressure: vec![0.9; 4],
            max_step_change: 0.1,
            max_steps: 30_000,
            dt: 0.02,
        };
        let config = TrackerConfig {
            iterations: 7,
            ..TrackerConfig::default()
        };
        let mut direct = PageLoop::new(
            model.clone(),
            1.0,
            &plan,
            "p1",
            &rest_image,
            &limits,
            config.clone(),
            None,
        )
        .unwrap();
        let mut fed = PageLoop::new(model, 1.0, &plan, "p1", &rest_image, &limits, config, None).unwrap();
        let now = || 0.0;
        let mut amendments = 0;
        for step in 0..t {
            let frame: Vec<u8> = (0..1024).map(|i| ((i * 3 + step) % 200) as u8).collect();
            let measured = vec![0.2 - 0.001 * step as f64; 4];
            let text = encode_server(&ServerMessage::Telemetry {
                t: step as f64 * 0.02,
                step,
                commanded: vec![0.2; 4],
                measured: measured.clone(),
                frame: Some(frame.clone()),
            });
            let (amend, done) = fed.feed(&text, &now).unwrap();
            assert_eq!(
                amend,
                direct.on_frame(step, &frame, &measured, &now).unwrap(),
                "step {step}"
            );
            assert!(!done);
            amendments += amend.is_some() as usize;
        }
        assert!(
            amendments > 0 && fed.stats == direct.stats,
            "{:?} against {:?}",
            fed.stats,
            direct.stats
        );
        let answer = encode_server(&ServerMessage::Error {
            code: ErrorCode::AmendLate,
            message: "late".into(),
        });
        assert_eq!(fed.feed(&answer, &now).unwrap(), (None, false));
        assert_eq!((fed.stats.late, fed.stats.answered), (1, 1), "answers are counted");
        let completed = |id: &str| {
            encode_server(&ServerMessage::Completed {
                plan_id: id.into(),
                recording_id: "r".into(),
                steps: t,
                aborted: false,
                reason: None,
                timing: None,
                camera_lost: None,
                recording_error: None,
            })
        };
        assert_eq!(
            fed.feed(&completed("p9"), &now).unwrap(),
            (None, false),
            "another plan's completion"
        );
        assert_eq!(fed.feed(&completed("p1"), &now).unwrap(), (None, true));
        assert_eq!(
            fed.feed("not json", &now).unwrap(),
            (None, false),
            "a bad message is the page's to report"
        );
    }

    #[test]
    fn the_targets_and_the_controller_model_it_is_given_are_checked() {
        let model = LatentModel::new(ModelConfig::preset("von").unwrap(), 2, &Device::flex()).unwrap();
        let rest_image = vec![0.1f32; 1024];
        let mut plan = hold_plan(&model, &rest_image, 40);
        plan.evaluation = (2..=40).map(|j| (j, Some(0))).collect();
        let limits = Limits {
            max_pressure: vec![0.9; 4],
            max_step_change: 0.1,
            max_steps: 30_000,
            dt: 0.02,
        };
        let l = plan.latent[0].len() / 2;
        let rest = LatentTarget {
            z: vec![0.0; l],
            z_dot: vec![0.0; l],
        };
        // The plan scores target 0: aiming with none is refused by name.
        let e = PageLoop::new(
            model.clone(),
            1.0,
            &plan,
            "p1",
            &rest_image,
            &limits,
            TrackerConfig::default(),
            Some((&[], &rest)),
        )
        .err()
        .unwrap();
        assert!(e.contains("targets"), "{e}");
        let targets = [rest.clone()];
        let mut lp = PageLoop::new(
            model,
            1.0,
            &plan,
            "p1",
            &rest_image,
            &limits,
            TrackerConfig::default(),
            Some((&targets, &rest)),
        )
        .unwrap();
        let e = lp
            .through_actuator(scr_core::actuator::ActuatorModel::ideal(3, 0.02))
            .unwrap_err();
        assert!(e.contains("actuator"), "{e}");
        assert!(lp.stats.through.is_none(), "a refused controller model is not used");
        assert!(!lp.stats.describe().contains("through"));
        lp.through_actuator(scr_core::actuator::ActuatorModel::ideal(4, 0.02))
            .unwrap();
        assert!(
            lp.stats
                .describe()
                .starts_with("closed loop through the controller model (ideal): "),
            "{}",
            lp.stats.describe()
        );
        let now = || 0.0;
        let sent = (0..40)
            .filter_map(|step| lp.on_frame(step, &[30u8; 1024], &[0.2; 4], &now).unwrap())
            .count();
        assert_eq!(sent, lp.stats.replans);
        assert!(sent > 0, "re-plans through the controller model become amendments");
    }

    #[test]
    fn a_closed_loop_without_a_controller_model_is_advised_against_before_the_run() {
        assert!(super::advice(true, Some(false)).is_some_and(|a| a.contains("controller model")));
        // Through a controller model, open loop, or no plan yet: nothing to say.
        assert_eq!(super::advice(true, Some(true)), None);
        assert_eq!(super::advice(false, Some(false)), None);
        assert_eq!(super::advice(true, None), None);
    }

    #[test]
    fn the_loop_says_the_robots_speed_against_the_model_as_learned() {
        let model = LatentModel::new(ModelConfig::preset("von").unwrap(), 2, &Device::flex()).unwrap();
        let rest_image = vec![0.1f32; 1024];
        let plan = hold_plan(&model, &rest_image, 40);
        let limits = Limits {
            max_pressure: vec![0.9; 4],
            max_step_change: 0.1,
            max_steps: 30_000,
            dt: 0.02,
        };
        let own = PageLoop::new(
            model.clone(),
            1.0,
            &plan,
            "p1",
            &rest_image,
            &limits,
            TrackerConfig::default(),
            None,
        )
        .unwrap();
        let mut slow = PageLoop::new(
            model,
            0.9,
            &plan,
            "p1",
            &rest_image,
            &limits,
            TrackerConfig::default(),
            None,
        )
        .unwrap();
        assert!(
            (slow.stats.time_scale - 0.9 * own.stats.time_scale).abs() < 1e-12,
            "{} {}",
            slow.stats.time_scale,
            own.stats.time_scale
        );
        // After frames, the observers' choice is one of the candidates, times the plan's 0.9.
        let now = || 0.0;
        for step in 0..40 {
            slow.on_frame(step, &[30u8; 1024], &[0.2; 4], &now).unwrap();
        }
        let r = slow.stats.time_scale / 0.9;
        assert!(
            TrackerConfig::default()
                .time_scales
                .iter()
                .any(|c| (c - r).abs() < 1e-9),
            "{r}"
        );
    }
}

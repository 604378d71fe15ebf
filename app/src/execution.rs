//! Execution through the bridge: what the page knows of the rig and of the plan being streamed,
//! updated from the bridge's messages (`scr_core::protocol`), and the result of a run (image
//! MSE of the camera frames to the targets at the plan's evaluation steps). The WebSocket
//! itself lives in `browser.rs`; this is plain Rust, tested natively.

use scr_core::control::{Plan, evaluation_mse};
use scr_core::protocol::{
    CameraLoss, ClientMessage, ErrorCode, Limits, RigStatus, Role, RunStart, ServerMessage, Timing, encode_client,
};

/// Where the connection stands.
#[derive(Clone, Debug, PartialEq)]
pub enum Link {
    /// Not connected.
    Closed,
    /// Socket open, waiting for `welcome`.
    Connecting,
    /// Welcomed in a role.
    Ready(Role),
}

/// What the execution is doing. Each control of the panel is enabled only where its action
/// is valid in the phase ([`Phase::can_execute`], [`Phase::can_abort`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Nothing sent, or the last upload was refused.
    Idle,
    /// The plan is sent; the bridge has not streamed a step of it yet.
    Uploading,
    /// The bridge is streaming the plan.
    Running,
    /// A run (or an opened recording) is there to review.
    Reviewing,
}

impl Phase {
    /// Whether a new plan may be sent: never while one is on its way or running (the bridge
    /// would refuse it as busy, and the running run's frames must stay its own).
    pub fn can_execute(self) -> bool {
        matches!(self, Phase::Idle | Phase::Reviewing)
    }

    /// Whether there is a run to abort.
    pub fn can_abort(self) -> bool {
        matches!(self, Phase::Uploading | Phase::Running)
    }
}

/// A run and all it is scored and reviewed against, kept together from the moment it is
/// sent: the plan that ran, its target images, the rest image and the plan's preview. A
/// review after a re-plan shows this plan, never the page's newer one.
#[derive(Clone, Debug, PartialEq)]
pub struct RunRecord {
    /// The id the plan was uploaded under.
    pub plan_id: String,
    /// The plan.
    pub plan: Plan,
    /// Target images in `[0, 1]`, as the plan's evaluation pairs index them.
    pub targets: Vec<Vec<f32>>,
    /// The rest image in `[0, 1]` (what a pair without a target is scored against).
    pub rest: Vec<f32>,
    /// The plan's predicted frames, uint8, one per step (empty: none).
    pub preview: Vec<u8>,
    /// Whether the run is scored (an excitation run is not).
    pub scored: bool,
    /// The plan's model file's digest (sent with a scored plan: the recording names the
    /// weights that made it).
    pub model_digest: String,
}

impl RunRecord {
    /// What the run is scored against, as the bridge writes it into the recording (`None`
    /// for an unscored run).
    pub fn scoring(&self) -> Option<scr_core::data::PlanScoring> {
        self.scored.then(|| scr_core::data::PlanScoring {
            model: self.plan.model.clone(),
            model_digest: self.model_digest.clone(),
            rule: scr_core::data::SCORING_RULE.into(),
            pairs: self.plan.evaluation.clone(),
            targets: self.targets.clone(),
            rest: self.rest.clone(),
        })
    }

    /// The telemetry steps at which each target of the plan is first scored (a setpoint's
    /// hold, a dynamic plan's waypoint; the return to rest too): the review's target-time
    /// marks. State `j` is the frame after telemetry step `j - 1`.
    pub fn target_steps(&self) -> Vec<usize> {
        let mut out = Vec::new();
        let mut last = None;
        for &(j, t) in &self.plan.evaluation {
            if last != Some(t) {
                out.extend(j.checked_sub(1));
            }
            last = Some(t);
        }
        out
    }

    /// The predicted frame after step `k`, if the preview has it.
    pub fn predicted(&self, k: usize) -> Option<&[u8]> {
        let px = self.rest.len();
        (px > 0).then(|| self.preview.get(k * px..(k + 1) * px)).flatten()
    }
}

/// How a run ended.
#[derive(Clone, Debug, PartialEq)]
pub struct RunResult {
    /// The id the plan was uploaded under (the page uses one per plan).
    pub plan_id: String,
    /// Recording id (download link `/recordings/<id>.npz`).
    pub recording_id: String,
    /// Steps streamed.
    pub steps: usize,
    /// Stopped early, and why.
    pub aborted: Option<String>,
    /// Schedule error.
    pub timing: Option<Timing>,
    /// Mean image MSE of the camera frames to the targets over the plan's evaluation steps
    /// that were streamed (None without camera frames).
    pub mse: Option<f64>,
    /// The camera failed mid-run: from which step the run went on without frames.
    pub camera_lost: Option<CameraLoss>,
    /// What holding the rest observation would score at the same evaluation pairs: the
    /// baseline the MSE is judged by.
    pub baseline_mse: Option<f64>,
    /// The plan's length, when the page knows the plan (a run shorter than it is partial).
    pub planned: Option<usize>,
}

impl RunResult {
    /// The run in one line: steps (marked partial when it stopped before the plan's end),
    /// why it stopped, the camera, and the MSE next to the holding-rest baseline.
    pub fn summary(&self) -> String {
        let mut s = format!("{} steps streamed", self.steps);
        if let Some(p) = self.planned.filter(|&p| self.steps < p) {
            s.push_str(&format!(" (partial: {} of {p} steps)", self.steps));
        }
        if let Some(a) = &self.aborted {
            s.push_str(&format!(" — stopped early: {a}"));
        }
        if let Some(c) = self.camera_note() {
            s.push_str(&format!(" — {c}"));
        }
        match self.mse {
            Some(m) => {
                s.push_str(&format!("; image MSE to the targets {m:.3e}"));
                if let Some(b) = self.baseline_mse {
                    s.push_str(&format!(" (holding rest would score {b:.3e})"));
                }
                if self.planned.is_some_and(|p| self.steps < p) {
                    s.push_str(", over the steps reached only");
                }
            }
            None => s.push_str("; no camera frames to score"),
        }
        if self.worse_than_rest() {
            s.push_str(
                " — WORSE THAN HOLDING REST: the run did not bring the robot nearer the targets than staying still",
            );
        }
        s
    }

    /// Whether the run scored worse than holding the rest observation would have.
    pub fn worse_than_rest(&self) -> bool {
        matches!((self.mse, self.baseline_mse), (Some(m), Some(b)) if m > b)
    }

    /// What the camera did, for the run summary: nothing to say when it kept up.
    pub fn camera_note(&self) -> Option<String> {
        self.camera_lost.as_ref().map(|c| {
            format!(
                "camera lost at step {} ({}, {}): the rest ran open loop without frames, and the MSE covers only the frames before",
                c.step, c.code, c.message
            )
        })
    }
}

/// The difference of a camera frame and the prediction, `|a - b|` doubled (a 50 % error is
/// white): where the robot is not where the model said. `None` for frames of other sizes.
pub fn difference(a: &[u8], b: &[u8]) -> Option<Vec<u8>> {
    (a.len() == b.len()).then(|| {
        a.iter()
            .zip(b)
            .map(|(&x, &y)| (2 * x.abs_diff(y) as u16).min(255) as u8)
            .collect()
    })
}

/// One step of a finished run in the review.
#[derive(Clone, Debug, PartialEq)]
pub struct ReviewStep {
    /// Telemetry step (the state after it is shown).
    pub step: usize,
    /// The camera frame, if one came.
    pub camera: Option<Vec<u8>>,
    /// The target image scored at this step, or the next one the plan approaches (`None`
    /// past the last).
    pub target: Option<Vec<f32>>,
    /// Which target: `target N`, `rest` or `none`.
    pub target_label: String,
    /// Whether the plan scores this very step (else the target is the next waypoint).
    pub scored: bool,
    /// This frame's image MSE to that target.
    pub mse: Option<f64>,
}

impl ReviewStep {
    /// One line for the page.
    pub fn describe(&self, dt: f64) -> String {
        let how = if self.scored { "scored here" } else { "next waypoint" };
        let mse = self
            .mse
            .map(|m| format!("; frame MSE to it {m:.3e}"))
            .unwrap_or_else(|| "; no frame to score".into());
        format!(
            "step {} (t = {:.2} s): camera, prediction and {} ({how}){mse}",
            self.step,
            (self.step + 1) as f64 * dt,
            self.target_label
        )
    }
}

/// The page's view of the bridge.
#[derive(Clone, Debug)]
pub struct Session {
    /// The WebSocket state: connecting, connected or closed, and why.
    pub link: Link,
    /// The rig, once welcomed.
    pub rig: Option<RigStatus>,
    /// The rig's limits from the welcome (pressure, step change, length, dt).
    pub limits: Option<Limits>,
    /// The shape of the rig's camera frames from the welcome (an older bridge: gray 32x32).
    pub frame: Option<scr_core::data::FrameShape>,
    /// Its pressure controller model, if the bridge has one (plans go through it unless
    /// the user loaded another).
    pub actuator: Option<scr_core::actuator::ActuatorModel>,
    /// Each model's speed against the rig and the model file it was fitted for, if the
    /// bridge has them (`--model-speeds`; only the usable ones).
    pub model_speeds: crate::rig_speeds::RigSpeeds,
    /// What the execution is doing.
    pub phase: Phase,
    /// The run being (or last) streamed, with its plan and targets.
    pub run: Option<RunRecord>,
    /// Commanded pressures per streamed step, bar.
    pub commanded: Vec<Vec<f64>>,
    /// Measured pressures per streamed step, bar.
    pub measured: Vec<Vec<f64>>,
    /// Camera frame after each streamed step (twin rig), uint8.
    pub frames: Vec<Option<Vec<u8>>>,
    /// The last result.
    pub result: Option<RunResult>,
    /// The last refusal or failure, for the page.
    pub error: Option<String>,
    /// Heartbeat sequence.
    pub seq: u64,
    /// The run before this one (its plan id and per-step errors), to set beside it in the
    /// review.
    pub previous: Option<(String, Vec<Option<f64>>)>,
}

impl Default for Session {
    fn default() -> Self {
        Self::new()
    }
}

/// The `token` query parameter of a page URL's search string (`?token=...&...`).
pub fn token_from_search(search: &str) -> Option<String> {
    scr_core::query::param(search, "token").filter(|v| !v.is_empty())
}

impl Session {
    /// Not connected.
    pub fn new() -> Self {
        Self {
            link: Link::Closed,
            rig: None,
            limits: None,
            frame: None,
            actuator: None,
            model_speeds: Default::default(),
            phase: Phase::Idle,
            run: None,
            commanded: Vec::new(),
            measured: Vec::new(),
            frames: Vec::new(),
            result: None,
            error: None,
            seq: 0,
            previous: None,
        }
    }

    /// The first message on a fresh socket.
    pub fn hello(&mut self, token: &str) -> String {
        self.link = Link::Connecting;
        encode_client(&ClientMessage::Hello {
            token: token.to_owned(),
            role: Role::Control,
        })
    }

    /// The next heartbeat.
    pub fn heartbeat(&mut self) -> String {
        self.seq += 1;
        encode_client(&ClientMessage::Heartbeat { seq: self.seq })
    }

    /// The rig's frames, step and chambers, once welcomed.
    pub fn rig_format(&self) -> Option<scr_core::data::DataFormat> {
        let l = self.limits.as_ref()?;
        Some(scr_core::data::DataFormat {
            frame: self.frame?,
            dt: l.dt,
            inputs: l.max_pressure.len(),
        })
    }

    /// Opens a recording (the bridge's npz, or `scr record`'s) for the review as if it had
    /// just run: frame `k + 1` is the state after step `k` (the recordings' convention), the
    /// commands are `commanded_p*` where recorded (else the measured pressures), and the
    /// result names the file. Scored against `record` (the page's current plan) only where
    /// it has as many steps (a recording of another plan would be scored wrongly). Refused
    /// while a run is on its way or streaming: its frames must stay its own.
    pub fn open_recording(&mut self, bytes: &[u8], name: &str, record: Option<RunRecord>) -> Result<usize, String> {
        if !self.phase.can_execute() {
            return Err(format!(
                "{name} not opened: a run is in progress; wait for it to end or abort it, then open the recording"
            ));
        }
        let rec = scr_core::data::Recording::from_npz(bytes).map_err(|e| format!("{name} is not a recording: {e}"))?;
        if rec.len() < 2 {
            return Err(format!("{name} has {} frames: nothing ran", rec.len()));
        }
        let f = &rec.frames;
        let scr_core::data::FrameData::U8(px) = &f.data else {
            return Err(format!(
                "{name} has float frames; the review shows uint8 camera frames (the bridge's and scr record's)"
            ));
        };
        let m = rec.actuation_dim;
        let steps = rec.len() - 1;
        let row = |v: &[f64], i: usize| v[i * m..(i + 1) * m].to_vec();
        self.frames = (1..=steps)
            .map(|i| {
                let ok = rec.frame_ok.as_ref().is_none_or(|o| o[i] == 1);
                ok.then(|| px[i * f.frame_len()..(i + 1) * f.frame_len()].to_vec())
            })
            .collect();
        let commanded = rec.commanded.as_deref().unwrap_or(&rec.pressure);
        self.commanded = (0..steps).map(|k| row(commanded, k)).collect();
        self.measured = (1..=steps).map(|i| row(&rec.pressure, i)).collect();
        // The recording's own scoring first (a bridge recording of a page's plan carries
        // it); else the page's plan, where the recording is of its length (and the ramp to
        // rest after it).
        let own = rec.scoring.as_ref().map(|sc| RunRecord {
            plan_id: sc.plan_id.clone(),
            plan: Plan {
                version: scr_core::control::PLAN_VERSION,
                model: sc.scoring.model.clone(),
                preset: String::new(),
                dt: rec.dt,
                pressures: sc
                    .planned
                    .chunks(m.max(1))
                    .map(|r| r.iter().map(|&p| p as f32).collect())
                    .collect(),
                latent: Vec::new(),
                cost: Vec::new(),
                terms: Default::default(),
                evaluation: sc.scoring.pairs.clone(),
                rate_limited_steps: 0,
                measured: None,
            },
            targets: sc.scoring.targets.clone(),
            rest: sc.scoring.rest.clone(),
            preview: Vec::new(),
            scored: true,
            model_digest: sc.scoring.model_digest.clone(),
        });
        let ramp = 16;
        self.run = own.or(record.filter(|r| (r.plan.pressures.len()..=r.plan.pressures.len() + ramp).contains(&steps)));
        self.error = None;
        self.phase = Phase::Reviewing;
        self.result = Some(RunResult {
            plan_id: name.to_owned(),
            // A bridge recording's id is its file stem (the link then points at it).
            recording_id: name.trim_end_matches(".npz").to_owned(),
            steps,
            aborted: None,
            timing: None,
            mse: self.image_mse(),
            camera_lost: None,
            baseline_mse: self.rest_mse(),
            planned: self.run.as_ref().map(|r| r.plan.pressures.len()),
        });
        Ok(steps)
    }

    /// The messages that upload `record`'s plan under its id and start it; clears the last
    /// run. Refused (with the sentence to show) while a run is on its way or streaming.
    pub fn execute(&mut self, record: RunRecord) -> Result<Vec<String>, String> {
        if !self.phase.can_execute() {
            return Err(format!(
                "a run is in progress (step {}): wait for it to end or abort it",
                self.commanded.len()
            ));
        }
        let msgs = vec![
            encode_client(&ClientMessage::UploadPlan {
                plan_id: record.plan_id.clone(),
                dt: record.plan.dt,
                pressures: record
                    .plan
                    .pressures
                    .iter()
                    .map(|r| r.iter().map(|&p| p as f64).collect())
                    .collect(),
                scoring: record.scoring().map(Box::new),
            }),
            encode_client(&ClientMessage::Execute {
                plan_id: record.plan_id.clone(),
                start: RunStart::Rest,
            }),
        ];
        // The last scored run stays beside the next one in the review.
        if self.phase == Phase::Reviewing
            && let Some(r) = self.run.as_ref().filter(|r| r.scored)
        {
            self.previous = Some((r.plan_id.clone(), self.step_errors()));
        }
        self.commanded.clear();
        self.measured.clear();
        self.frames.clear();
        self.result = None;
        self.error = None;
        self.run = Some(record);
        self.phase = Phase::Uploading;
        Ok(msgs)
    }

    /// The abort message.
    pub fn abort(&self) -> String {
        encode_client(&ClientMessage::Abort {})
    }

    /// The socket closed (bridge gone or refused the connection). A run in progress ends
    /// there: the panel says at which step, and the bridge's recording holds what it ran.
    pub fn closed(&mut self, why: &str) {
        if self.phase.can_abort() {
            let steps = self.commanded.len();
            self.result = Some(RunResult {
                plan_id: self.run.as_ref().map(|r| r.plan_id.clone()).unwrap_or_default(),
                recording_id: String::new(),
                steps,
                aborted: Some(format!(
                    "the connection to the bridge closed ({why}) at step {steps}; the bridge vents the rig and keeps the run's recording"
                )),
                timing: None,
                mse: self.image_mse(),
                camera_lost: None,
                baseline_mse: self.rest_mse(),
                planned: self.run.as_ref().map(|r| r.plan.pressures.len()),
            });
            self.phase = if steps > 0 { Phase::Reviewing } else { Phase::Idle };
        }
        if self.link == Link::Connecting && self.error.is_none() {
            self.error = Some(format!(
                "the connection to the bridge failed ({why}); asking the bridge why…"
            ));
        } else if self.link != Link::Closed && self.error.is_none() {
            self.error = Some(format!("connection to the bridge lost ({why})"));
        }
        self.link = Link::Closed;
    }

    /// Applies one bridge message as text ([`Session::apply`] after decoding it); a message
    /// that is not one of the protocol's is the error. The tests' form: the page decodes each
    /// message once and calls [`Session::apply`].
    #[cfg(test)]
    pub fn handle(&mut self, text: &str) -> Result<(), String> {
        self.apply(scr_core::protocol::decode_server(text).map_err(|e| e.message)?)
    }

    /// Applies one decoded bridge message: the phase moves on, and a completed run is scored
    /// against its own record. The page decodes each message once and gives it to the closed
    /// loop too (`closed_loop::PageLoop::feed_message`).
    pub fn apply(&mut self, msg: ServerMessage) -> Result<(), String> {
        match msg {
            ServerMessage::Welcome {
                role,
                rig,
                limits,
                actuator,
                model_speeds,
                model_speed_digests,
                frame,
            } => {
                self.link = Link::Ready(role);
                self.frame = Some(frame.unwrap_or_else(scr_core::model::rest::twin_frame_shape));
                self.rig = Some(*rig);
                self.limits = Some(limits);
                self.actuator = actuator.map(|a| *a);
                (self.model_speeds, self.error) =
                    crate::rig_speeds::RigSpeeds::from_welcome(model_speeds, model_speed_digests);
            }
            ServerMessage::RigStatus { rig } => self.rig = Some(rig),
            // Closed-loop amendments taken (counted in `closed_loop.rs`).
            ServerMessage::Amended { .. } => {}
            ServerMessage::Validation {
                ok,
                violations,
                plan_id,
            } => {
                if !ok {
                    if self.phase == Phase::Uploading {
                        self.phase = Phase::Idle;
                    }
                    let first: Vec<String> = violations.iter().take(3).map(|v| v.message.clone()).collect();
                    self.error = Some(format!(
                        "the bridge rejected plan {plan_id}: {} violation(s), e.g. {}",
                        violations.len(),
                        first.join("; ")
                    ));
                }
            }
            ServerMessage::Telemetry {
                step,
                commanded,
                measured,
                frame,
                ..
            } => {
                if self.phase == Phase::Uploading {
                    self.phase = Phase::Running;
                }
                if self.commanded.len() <= step {
                    self.commanded.resize(step + 1, Vec::new());
                    self.measured.resize(step + 1, Vec::new());
                    self.frames.resize(step + 1, None);
                }
                self.commanded[step] = commanded;
                self.measured[step] = measured;
                self.frames[step] = frame;
            }
            // The ramp to rest after the run: not part of the plan's steps.
            ServerMessage::Ramp { .. } => {}
            ServerMessage::Completed {
                plan_id,
                recording_id,
                steps,
                aborted,
                reason,
                timing,
                camera_lost,
                recording_error,
            } => {
                if let Some(e) = recording_error {
                    self.error = Some(format!("the bridge could not save the run's recording: {e}"));
                }
                let planned = self.run.as_ref().map(|r| r.plan.pressures.len());
                self.phase = Phase::Reviewing;
                let (mse, baseline_mse) = (self.image_mse(), self.rest_mse());
                self.result = Some(RunResult {
                    plan_id,
                    recording_id,
                    steps,
                    aborted: aborted.then(|| reason.unwrap_or_else(|| "aborted".into())),
                    timing: timing.map(|t| *t),
                    mse,
                    camera_lost: camera_lost.map(|c| *c),
                    baseline_mse,
                    planned,
                });
            }
            // A closed-loop amendment that came late: the plan ran on unchanged, and the
            // closed loop counts it (`closed_loop.rs`); not an error of the run.
            ServerMessage::Error {
                code: ErrorCode::AmendLate,
                ..
            } => {}
            ServerMessage::Error { code, message } => {
                // Refused before it streamed a step: nothing runs (a refusal during a run,
                // e.g. of an amendment, leaves the run as it is).
                if self.phase == Phase::Uploading {
                    self.phase = Phase::Idle;
                }
                self.error = Some(format!("the bridge refused: {message} ({code:?})"));
            }
        }
        Ok(())
    }

    /// Mean image MSE of the received frames to the run's targets at its plan's evaluation
    /// pairs (state `j` is the frame after step `j`, i.e. telemetry step `j - 1`), over the
    /// pairs that were streamed (`scr_core::control::evaluation_mse`, as `scr plan
    /// --execute-twin`). `None` for an unscored run or one without frames.
    pub fn image_mse(&self) -> Option<f64> {
        let r = self.run.as_ref().filter(|r| r.scored)?;
        let frame = |j: usize| {
            j.checked_sub(1)
                .and_then(|s| self.frames.get(s))
                .and_then(|f| f.as_deref())
        };
        evaluation_mse(&r.plan, &r.targets, &r.rest, frame).ok().flatten()
    }

    /// Step `k` of the last run, for the review: its camera frame (the state after step `k`,
    /// telemetry step `k`), the target the run's plan scores there or approaches next, and
    /// that frame's MSE to it. `None` when step `k` was not streamed or the run has no plan
    /// (an opened recording of another plan: camera only).
    pub fn review(&self, k: usize) -> Option<ReviewStep> {
        let run = self.run.as_ref().filter(|r| r.scored)?;
        let (plan, targets, rest) = (&run.plan, &run.targets, &run.rest);
        let frame = self.frames.get(k)?.clone();
        let state = k + 1;
        let pair = plan
            .evaluation
            .iter()
            .filter(|&&(j, _)| j >= state)
            .min_by_key(|&&(j, _)| j)
            .copied();
        let (target, scored) = match pair {
            Some((j, t)) => (
                Some(t.and_then(|t| targets.get(t).cloned()).unwrap_or_else(|| rest.to_vec())),
                j == state,
            ),
            None => (None, false),
        };
        let target_label = match pair {
            Some((_, Some(t))) => format!("target {}", t + 1),
            Some((_, None)) => "rest".into(),
            None => "none".into(),
        };
        let mse = match (&frame, &target) {
            (Some(f), Some(t)) if f.len() == t.len() => Some(
                f.iter()
                    .zip(t)
                    .map(|(&a, &b)| (a as f64 / 255.0 - b as f64).powi(2))
                    .sum::<f64>()
                    / f.len() as f64,
            ),
            _ => None,
        };
        Some(ReviewStep {
            step: k,
            camera: frame,
            target,
            target_label,
            scored,
            mse,
        })
    }

    /// Per streamed step, its frame's image MSE to the target the run's plan scores there or
    /// approaches next (`None`: no frame, or no plan): the review's error curve.
    pub fn step_errors(&self) -> Vec<Option<f64>> {
        (0..self.frames.len())
            .map(|k| self.review(k).and_then(|r| r.mse))
            .collect()
    }

    /// The review as CSV, one row per streamed step: time, commanded and measured pressures
    /// (bar), the target of that step, whether it is scored, and its frame's image MSE.
    pub fn review_csv(&self) -> String {
        let m = self
            .commanded
            .iter()
            .chain(&self.measured)
            .map(Vec::len)
            .max()
            .unwrap_or(0);
        let dt = self.limits.as_ref().map_or(scr_core::control::DT, |l| l.dt);
        let mut out = String::from("step,t_s");
        for c in 1..=m {
            out.push_str(&format!(",commanded_p{c}_bar"));
        }
        for c in 1..=m {
            out.push_str(&format!(",measured_p{c}_bar"));
        }
        out.push_str(",target,scored,frame_mse\n");
        let cell = |rows: &[Vec<f64>], k: usize, c: usize| {
            rows.get(k)
                .and_then(|r| r.get(c))
                .map_or(String::new(), |v| format!("{v}"))
        };
        for k in 0..self.frames.len().max(self.commanded.len()) {
            out.push_str(&format!("{k},{:.4}", (k + 1) as f64 * dt));
            for c in 0..m {
                out.push_str(&format!(",{}", cell(&self.commanded, k, c)));
            }
            for c in 0..m {
                out.push_str(&format!(",{}", cell(&self.measured, k, c)));
            }
            match self.review(k) {
                Some(r) => out.push_str(&format!(
                    ",{},{},{}\n",
                    r.target_label,
                    r.scored as u8,
                    r.mse.map_or(String::new(), |v| format!("{v:.6e}"))
                )),
                None => out.push_str(",,,\n"),
            }
        }
        out
    }

    /// What the rest observation scores at the pairs [`Self::image_mse`] scored (those with a
    /// received frame): the run's baseline.
    pub fn rest_mse(&self) -> Option<f64> {
        let r = self.run.as_ref().filter(|r| r.scored)?;
        let still: Vec<u8> = r
            .rest
            .iter()
            .map(|&v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
            .collect();
        let received = |j: usize| {
            j.checked_sub(1)
                .and_then(|s| self.frames.get(s))
                .is_some_and(Option::is_some)
        };
        evaluation_mse(&r.plan, &r.targets, &r.rest, |j| {
            received(j).then_some(still.as_slice())
        })
        .ok()
        .flatten()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use scr_core::control::PLAN_VERSION;
    use scr_core::control::optimize::CostTerms;

    fn plan() -> Plan {
        Plan {
            version: PLAN_VERSION,
            model: "von".into(),
            preset: "setpoint_normal".into(),
            dt: 0.02,
            pressures: vec![vec![0.001; 4], vec![0.1; 4], vec![0.2; 4]],
            latent: vec![vec![0.0; 4]; 3],
            cost: vec![1.0],
            terms: CostTerms::default(),
            evaluation: vec![(2, Some(0)), (3, None)],
            rate_limited_steps: 0,
            measured: None,
        }
    }

    #[test]
    fn urls_and_tokens() {
        assert_eq!(token_from_search("?model=von&token=3f9c"), Some("3f9c".into()));
        assert_eq!(token_from_search("?token="), None);
        assert_eq!(token_from_search(""), None);
    }

    #[test]
    fn a_run_from_welcome_to_result() {
        let mut s = Session::new();
        let hello: serde_json::Value = serde_json::from_str(&s.hello("tok")).unwrap();
        assert_eq!(hello["type"], "hello");
        assert_eq!(hello["token"], "tok");
        assert_eq!(s.link, Link::Connecting);
        s.handle(r#"{"v":1,"type":"welcome","role":"control","rig":{"kind":"twin","firmware":"twin-1","state":"idle"},"limits":{"max_pressure":[0.9,0.9,0.9,0.9],"max_step_change":0.1,"max_steps":30000,"dt":0.02}}"#).unwrap();
        assert_eq!(s.link, Link::Ready(Role::Control));
        assert_eq!(s.limits.as_ref().unwrap().max_step_change, 0.1);
        let p = plan();
        let targets = vec![vec![0.5f32; 4]];
        let rest = vec![0.0f32; 4];
        let record = |id: &str, plan: &Plan| RunRecord {
            plan_id: id.into(),
            plan: plan.clone(),
            targets: targets.clone(),
            rest: rest.clone(),
            preview: Vec::new(),
            scored: true,
            model_digest: "4 bytes, crc32 00000000".into(),
        };
        let msgs = s.execute(record("p1", &p)).unwrap();
        assert_eq!(s.phase, Phase::Uploading);
        let up: serde_json::Value = serde_json::from_str(&msgs[0]).unwrap();
        assert_eq!(up["type"], "upload_plan");
        assert_eq!(up["pressures"].as_array().unwrap().len(), 3);
        assert!((up["pressures"][1][0].as_f64().unwrap() - 0.1).abs() < 1e-7);
        assert_eq!(
            serde_json::from_str::<serde_json::Value>(&msgs[1]).unwrap()["type"],
            "execute"
        );
        // Telemetry: frames after steps 0, 1, 2; targets: target 0 is all 0.5, rest all 0.
        let frame = |v: u8| format!("[{}]", vec![v.to_string(); 4].join(","));
        for (k, v) in [(0usize, 0u8), (1, 255), (2, 0)] {
            s.handle(&format!(r#"{{"v":1,"type":"telemetry","t":{},"step":{k},"commanded":[0.1,0.1,0.1,0.1],"measured":[0.05,0.05,0.05,0.05],"frame":{}}}"#, k as f64 * 0.02, frame(v))).unwrap();
        }
        assert_eq!(s.commanded.len(), 3);
        assert_eq!(s.measured[2], vec![0.05; 4]);
        assert_eq!(s.phase, Phase::Running);
        s.handle(r#"{"v":1,"type":"completed","plan_id":"p1","recording_id":"r1","steps":3,"aborted":false,"timing":{"p50_ms":0.01,"p99_ms":0.1,"max_ms":1.0}}"#).unwrap();
        assert_eq!(s.phase, Phase::Reviewing);
        let r = s.result.clone().unwrap();
        assert_eq!(r.recording_id, "r1");
        assert_eq!(r.aborted, None);
        // Pair (2, target 0): the frame after step 2 = telemetry step 1 (255 vs 0.5): 0.25;
        // pair (3, rest): telemetry step 2 (0 vs 0): 0. Mean 0.125.
        assert!((r.mse.unwrap() - 0.125).abs() < 1e-12, "{:?}", r.mse);
        // The review: telemetry step 0 is state 1, before the first scored pair (2, target 0):
        // its next waypoint; step 1 is scored against target 0; step 2 against rest.
        let r0 = s.review(0).unwrap();
        assert_eq!(
            (r0.target_label.as_str(), r0.scored, r0.mse),
            ("target 1", false, Some(0.25))
        );
        let r1 = s.review(1).unwrap();
        assert_eq!((r1.target_label.as_str(), r1.scored), ("target 1", true));
        assert!((r1.mse.unwrap() - 0.25).abs() < 1e-12, "255 against 0.5");
        let r2 = s.review(2).unwrap();
        assert_eq!((r2.target_label.as_str(), r2.scored, r2.mse), ("rest", true, Some(0.0)));
        assert_eq!(
            r2.describe(0.02),
            "step 2 (t = 0.06 s): camera, prediction and rest (scored here); frame MSE to it 0.000e0"
        );
        assert_eq!(s.review(3), None, "not streamed");
        // A recording opened from disk reviews the same way: 4 frames = the rest frame and
        // the states after steps 0-2; commands as sent, measured after each step.
        let rec = scr_core::data::Recording {
            commanded: Some((0..16).map(|i| (i / 4) as f64 * 0.1).collect()),
            ..scr_core::data::Recording::new(
                scr_core::data::Frames::gray_u8(4, 2, 2, [9u8, 0, 255, 0].iter().flat_map(|&v| [v; 4]).collect()),
                4,
                (0..16).map(|i| (i / 4) as f64 * 0.01).collect(),
            )
            .unwrap()
        };
        let mut o = Session::new();
        assert_eq!(
            o.open_recording(&rec.to_npz().unwrap(), "run.npz", Some(record("run", &p)))
                .unwrap(),
            3
        );
        assert_eq!(o.frames, s.frames, "the same frames as the streamed run");
        assert_eq!(
            (o.commanded[1][0], o.measured[1][0]),
            (0.1, 0.02),
            "command k, measured after step k"
        );
        let r = o.result.clone().unwrap();
        assert!(
            (r.mse.unwrap() - 0.125).abs() < 1e-12,
            "scored like the streamed run: {:?}",
            r.mse
        );
        assert_eq!(o.review(1).unwrap().mse, r1.mse);
        // Another plan's length: reviewed, not scored; garbage and empty runs are named.
        let longer = Plan {
            pressures: vec![vec![0.0; 4]; 9],
            ..p.clone()
        };
        o.open_recording(&rec.to_npz().unwrap(), "run.npz", Some(record("run", &longer)))
            .unwrap();
        assert_eq!(o.result.as_ref().unwrap().mse, None);
        assert!(
            o.open_recording(b"junk", "junk.npz", None)
                .unwrap_err()
                .contains("junk.npz is not a recording")
        );
        // Holding rest (all 0) at the same pairs: (0 vs 0.5)^2 = 0.25 and 0: mean 0.125 too.
        assert!((r.baseline_mse.unwrap() - 0.125).abs() < 1e-12, "{:?}", r.baseline_mse);
        assert_eq!(
            r.summary(),
            "3 steps streamed; image MSE to the targets 1.250e-1 (holding rest would score 1.250e-1)"
        );
        // Refusals become a message for the page.
        s.handle(r#"{"v":1,"type":"validation","plan_id":"p2","ok":false,"violations":[{"step":3,"channel":2,"code":"above_max","message":"1.2 bar > 0.9 bar"}]}"#).unwrap();
        assert!(
            s.error
                .as_ref()
                .unwrap()
                .contains("rejected plan p2: 1 violation(s), e.g. 1.2 bar > 0.9 bar")
        );
        s.handle(r#"{"v":1,"type":"error","code":"busy","message":"a plan is streaming"}"#)
            .unwrap();
        assert!(s.error.as_ref().unwrap().contains("a plan is streaming"));
        assert!(s.handle("not json").unwrap_err().contains("not JSON"));
        s.closed("1006");
        assert_eq!(s.link, Link::Closed);
        // A refused connection (never welcomed) says so while the page asks the bridge why
        // (`address::diagnose`).
        let mut t = Session::new();
        t.hello("wrong");
        t.closed("1006");
        assert!(t.error.unwrap().contains("the connection to the bridge failed (1006)"));
        // An aborted run reports why.
        let mut a = Session::new();
        a.handle(r#"{"v":1,"type":"completed","plan_id":"p2","recording_id":"r2","steps":31,"aborted":true,"reason":"controlling client lost"}"#).unwrap();
        let r = a.result.unwrap();
        assert_eq!(r.aborted.as_deref(), Some("controlling client lost"));
        // Without the plan the page cannot say it was partial; with it, it does.
        assert!(!r.summary().contains("partial"));
        let partial = RunResult {
            planned: Some(200),
            mse: Some(1e-3),
            baseline_mse: Some(2e-2),
            ..r.clone()
        };
        assert_eq!(
            partial.summary(),
            "31 steps streamed (partial: 31 of 200 steps) — stopped early: controlling client lost; image MSE to the targets 1.000e-3 (holding rest would score 2.000e-2), over the steps reached only"
        );
        assert_eq!(r.camera_note(), None, "the camera kept up: nothing to say");
        // A run whose camera failed says from which step it went on without frames.
        let mut c = Session::new();
        c.handle(r#"{"v":1,"type":"completed","plan_id":"p3","recording_id":"r3","steps":500,"aborted":false,"camera_lost":{"step":212,"code":"camera_lost","message":"camera lost: no frame for 512ms"}}"#).unwrap();
        let note = c.result.unwrap().camera_note().unwrap();
        assert!(
            note.starts_with("camera lost at step 212 (camera_lost, camera lost: no frame for 512ms)"),
            "{note}"
        );
        assert!(
            note.contains("open loop") && note.contains("only the frames before"),
            "{note}"
        );
    }

    #[test]
    fn the_rigs_model_speeds_come_with_welcome_and_bad_ones_are_left_out() {
        let welcome = |speeds: &str| {
            format!(
                r#"{{"v":1,"type":"welcome","role":"observe","rig":{{"kind":"twin","firmware":"twin-1","state":"idle"}},"limits":{{"max_pressure":[0.9,0.9,0.9,0.9],"max_step_change":0.1,"max_steps":30000,"dt":0.02}}{speeds}}}"#
            )
        };
        let mut s = Session::new();
        s.handle(&welcome("")).unwrap();
        assert!(s.model_speeds.is_empty(), "a bridge without --model-speeds");
        s.handle(&welcome(r#","model_speeds":{"von":0.942,"koopman_abcd":0.968},"model_speed_digests":{"von":"3 bytes, crc32 00000001"}"#)).unwrap();
        assert_eq!(s.model_speeds.speeds.get("von"), Some(&0.942));
        assert_eq!(s.model_speeds.speeds.len(), 2);
        assert_eq!(
            s.model_speeds.digests.get("von").map(String::as_str),
            Some("3 bytes, crc32 00000001"),
            "the file the fit was made for"
        );
        assert!(s.error.is_none());
        // A speed the planner cannot use is dropped and said; the others stay.
        s.handle(&welcome(r#","model_speeds":{"von":0.942,"mlp":0.0,"osc":9.5}"#))
            .unwrap();
        assert_eq!(s.model_speeds.speeds.keys().collect::<Vec<_>>(), ["von"]);
        let e = s.error.clone().unwrap();
        assert!(
            e.contains("mlp 0") && e.contains("osc 9.5") && e.contains("[0.25, 4]"),
            "{e}"
        );
        // A welcome without speeds (reconnected to another bridge) forgets them.
        s.handle(&welcome("")).unwrap();
        assert!(s.model_speeds.is_empty() && s.model_speeds.digests.is_empty());
    }

    fn telemetry(k: usize, v: u8) -> String {
        format!(
            r#"{{"v":1,"type":"telemetry","t":{},"step":{k},"commanded":[0.1,0.1,0.1,0.1],"measured":[0.05,0.05,0.05,0.05],"frame":[{v},{v},{v},{v}]}}"#,
            k as f64 * 0.02
        )
    }

    fn welcomed() -> Session {
        let mut s = Session::new();
        s.hello("tok");
        s.handle(r#"{"v":1,"type":"welcome","role":"control","rig":{"kind":"twin","firmware":"twin-1","state":"idle"},"limits":{"max_pressure":[0.9,0.9,0.9,0.9],"max_step_change":0.1,"max_steps":30000,"dt":0.02}}"#).unwrap();
        s
    }

    fn record(id: &str, plan: Plan, target: f32) -> RunRecord {
        RunRecord {
            plan_id: id.into(),
            plan,
            targets: vec![vec![target; 4]],
            rest: vec![0.0; 4],
            preview: Vec::new(),
            scored: true,
            model_digest: "4 bytes, crc32 00000000".into(),
        }
    }

    /// A second "execute" during a run is refused by the page itself and leaves the run's
    /// frames and score alone (the bridge would refuse it as busy; the page used to clear the
    /// running run's frames first and score nothing).
    #[test]
    fn a_second_execute_during_a_run_is_refused_and_the_run_keeps_its_frames() {
        let mut s = welcomed();
        s.execute(record("p1", plan(), 0.5)).unwrap();
        assert!(!s.phase.can_execute() && s.phase.can_abort());
        let refused = s.execute(record("p2", plan(), 0.5)).unwrap_err();
        assert!(
            refused.contains("a run is in progress") && refused.contains("abort"),
            "{refused}"
        );
        for (k, v) in [(0, 0u8), (1, 255), (2, 0)] {
            s.handle(&telemetry(k, v)).unwrap();
            assert!(s.execute(record("p3", plan(), 0.5)).is_err(), "refused while running");
        }
        // A busy refusal arriving now (another window's execute) changes nothing of the run.
        s.handle(r#"{"v":1,"type":"error","code":"busy","message":"a plan is streaming"}"#)
            .unwrap();
        assert_eq!((s.phase, s.frames.len()), (Phase::Running, 3));
        s.handle(r#"{"v":1,"type":"completed","plan_id":"p1","recording_id":"r1","steps":3,"aborted":false}"#)
            .unwrap();
        let r = s.result.clone().unwrap();
        assert!((r.mse.unwrap() - 0.125).abs() < 1e-12, "{:?}", r.mse);
        assert!(s.phase.can_execute(), "after the run, the next may go");
        // Refused before a step streamed: nothing runs, and the next may go.
        s.execute(record("p4", plan(), 0.5)).unwrap();
        s.handle(r#"{"v":1,"type":"error","code":"busy","message":"a plan is streaming"}"#)
            .unwrap();
        assert_eq!(s.phase, Phase::Idle);
        assert!(s.error.as_deref().unwrap().contains("a plan is streaming"));
    }

    /// The review shows the plan that ran: a newer plan made after it (another length, other
    /// targets) changes neither its score nor its review.
    #[test]
    fn a_review_after_a_new_plan_shows_the_plan_that_ran() {
        let mut s = welcomed();
        s.execute(record("p1", plan(), 0.5)).unwrap();
        for (k, v) in [(0, 0u8), (1, 255), (2, 0)] {
            s.handle(&telemetry(k, v)).unwrap();
        }
        s.handle(r#"{"v":1,"type":"completed","plan_id":"p1","recording_id":"r1","steps":3,"aborted":false}"#)
            .unwrap();
        let before = (s.result.clone(), s.review(1));
        // The page re-plans (15 steps, a target of 1.0): the session's run is untouched.
        let newer = Plan {
            pressures: vec![vec![0.0; 4]; 15],
            evaluation: vec![(5, Some(0))],
            ..plan()
        };
        let _newer_record = record("p2", newer, 1.0);
        assert_eq!((s.result.clone(), s.review(1)), before);
        assert_eq!(s.run.as_ref().unwrap().plan.pressures.len(), 3);
        assert_eq!(s.review(1).unwrap().target, Some(vec![0.5; 4]));
    }

    /// A connection lost mid-run ends the run on the panel: it says at which step, and the
    /// progress is not left at the last step as if it still ran.
    #[test]
    fn a_connection_lost_mid_run_ends_the_run() {
        let mut s = welcomed();
        s.execute(record("p1", plan(), 0.5)).unwrap();
        s.handle(&telemetry(0, 0)).unwrap();
        s.closed("code 1006");
        assert_eq!(s.phase, Phase::Reviewing);
        let r = s.result.clone().unwrap();
        assert_eq!((r.steps, r.planned), (1, Some(3)));
        let why = r.aborted.unwrap();
        assert!(
            why.contains("connection to the bridge closed (code 1006) at step 1"),
            "{why}"
        );
        assert!(!s.phase.can_abort());
        // Lost before a step: nothing to review.
        let mut t = welcomed();
        t.execute(record("p1", plan(), 0.5)).unwrap();
        t.closed("code 1006");
        assert_eq!(t.phase, Phase::Idle);
    }

    /// A run that scores worse than holding rest is flagged; the review exports as CSV with
    /// the per-step error curve's values.
    #[test]
    fn a_run_worse_than_rest_is_flagged_and_the_review_exports_as_csv() {
        let mut s = welcomed();
        // Target 0.0 everywhere and rest 0.5: bright frames miss the target.
        let mut r = record("p1", plan(), 0.0);
        r.rest = vec![0.5; 4];
        s.execute(r).unwrap();
        for (k, v) in [(0, 255u8), (1, 255), (2, 255)] {
            s.handle(&telemetry(k, v)).unwrap();
        }
        s.handle(r#"{"v":1,"type":"completed","plan_id":"p1","recording_id":"r1","steps":3,"aborted":false}"#)
            .unwrap();
        let res = s.result.clone().unwrap();
        // State 2 against target 0 (1.0 vs 0.0: 1), state 3 against rest (1.0 vs 0.5: 0.25).
        assert!((res.mse.unwrap() - 0.625).abs() < 1e-12, "{:?}", res.mse);
        assert!(
            res.worse_than_rest() && res.summary().contains("WORSE THAN HOLDING REST"),
            "{}",
            res.summary()
        );
        assert_eq!(s.step_errors(), vec![Some(1.0), Some(1.0), Some(0.25)]);
        let csv = s.review_csv();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(
            lines[0],
            "step,t_s,commanded_p1_bar,commanded_p2_bar,commanded_p3_bar,commanded_p4_bar,measured_p1_bar,measured_p2_bar,measured_p3_bar,measured_p4_bar,target,scored,frame_mse"
        );
        assert_eq!(lines.len(), 4);
        assert_eq!(
            lines[2],
            "1,0.0400,0.1,0.1,0.1,0.1,0.05,0.05,0.05,0.05,target 1,1,1.000000e0"
        );
        assert!(lines[3].ends_with(",rest,1,2.500000e-1"), "{}", lines[3]);
    }

    /// The review marks when each target is due, and keeps the run before beside the next.
    #[test]
    fn the_review_marks_target_times_and_keeps_the_run_before() {
        let r = record("p1", plan(), 0.5);
        // Pairs (2, target 0), (3, rest): target 0 due at telemetry step 1, rest at step 2.
        assert_eq!(r.target_steps(), vec![1, 2]);
        let mut s = welcomed();
        s.execute(r.clone()).unwrap();
        for (k, v) in [(0, 0u8), (1, 255), (2, 0)] {
            s.handle(&telemetry(k, v)).unwrap();
        }
        s.handle(r#"{"v":1,"type":"completed","plan_id":"p1","recording_id":"r1","steps":3,"aborted":false}"#)
            .unwrap();
        let first = s.step_errors();
        assert_eq!(s.previous, None);
        s.execute(record("p2", plan(), 0.5)).unwrap();
        assert_eq!(s.previous, Some(("p1".to_string(), first)));
    }

    #[test]
    fn the_difference_image_doubles_the_error_and_refuses_other_sizes() {
        assert_eq!(
            difference(&[0, 100, 255, 10], &[0, 50, 0, 20]),
            Some(vec![0, 100, 255, 20])
        );
        assert_eq!(difference(&[0; 4], &[0; 3]), None);
    }
}

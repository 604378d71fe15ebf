//! The 50 Hz executor: a dedicated thread owns the rig and streams a plan on absolute
//! deadlines (`start + k dt`, never sleep-after-work, so the schedule cannot drift). Before
//! every step it checks that the run may go on: no abort, vent or shutdown was asked for,
//! the run's controller is still connected and in control, and its heartbeats are fresh.
//! Every early stop ramps to rest within the rate limit and vents; every run is recorded.

use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::broadcast;

use crate::control::{Control, lock};
use crate::protocol::{
    CameraLoss, Limits, RigState, RigStatus, RunStart, ServerMessage, Timing, Violation, encode_server,
};
use crate::recordings::{RecordingStore, RunLog};
use crate::rig::{Rig, RigInfo};
use crate::safety::{check_plan, ramp_to_rest};

/// What the executor needs to know of the bridge's settings.
#[derive(Clone, Debug)]
pub struct StreamConfig {
    /// Step, s.
    pub dt: f64,
    /// Rest pressure per channel, bar (the ramp's end).
    pub rest: Vec<f64>,
    /// The rate limit plans respect, bar per step; the ramp to rest respects it too.
    pub max_step_change: f64,
    /// A run stops when its controller's heartbeats are older than this.
    pub heartbeat_timeout: Duration,
    /// A run stops when its controller's socket has not answered the session's pings for
    /// this long: it stopped reading (heartbeats alone do not show that).
    pub pong_timeout: Duration,
    /// The limits an amendment is checked against (as a plan is).
    pub limits: Limits,
}

/// Why an amendment was refused.
#[derive(Debug, Clone, PartialEq)]
pub enum AmendRefusal {
    /// No run is streaming, or another plan is.
    NotRunning,
    /// `from_step` is due or past: the stream is at `next`.
    Late {
        /// The step the stream sends next.
        next: usize,
    },
    /// The new tail violates the limits (the first violations, steps of the new tail).
    Rejected(Vec<Violation>),
}

/// An amendment on its way to the streaming thread, with the channel its answer goes back on.
#[derive(Debug)]
pub struct Amendment {
    /// The running plan's id.
    pub plan_id: String,
    /// First replaced step.
    pub from_step: usize,
    /// The new tail, and who decided its fate first: the streaming thread taking it, or the
    /// session giving up waiting (and answering "not running"). Exactly one wins, so an
    /// amendment is either applied and answered `amended`, or refused and never applied (one
    /// that waited in the queue through a settle would otherwise be applied after its
    /// refusal); the session that gives up drops the tail at once, so amendments queued
    /// behind a settle hold no memory.
    pub claim: Arc<Mutex<Claim>>,
    /// The plan's new length and the step the stream sends next, or why not.
    pub reply: Sender<Result<(usize, usize), AmendRefusal>>,
}

/// [`Amendment::claim`].
#[derive(Debug)]
pub enum Claim {
    /// Nobody has decided yet: the new tail.
    Pending(Vec<Vec<f64>>),
    /// The streaming thread took it (its answer follows).
    Taken,
    /// The session gave up waiting: never applied.
    Abandoned,
}

/// Decides an amendment's fate for one side (`to`: [`Claim::Taken`] or [`Claim::Abandoned`]):
/// the tail if this side won, `None` if the other side had decided first.
fn decide(claim: &Mutex<Claim>, to: Claim) -> Option<Vec<Vec<f64>>> {
    let mut c = lock(claim);
    match std::mem::replace(&mut *c, to) {
        Claim::Pending(tail) => Some(tail),
        other => {
            *c = other;
            None
        }
    }
}

/// A run to stream: a checked plan and the session that started it.
#[derive(Clone, Debug)]
pub struct Run {
    /// The plan's id as the client uploaded it.
    pub plan_id: String,
    /// Pressures per step, bar (already checked against the limits).
    pub pressures: Arc<Vec<Vec<f64>>>,
    /// What the run is scored against, when the client said (written into its recording).
    pub scoring: Option<Arc<scr_core::data::PlanScoring>>,
    /// Session id of the controller that started it: the run stops the step after that
    /// session is no longer in control.
    pub owner: u64,
    /// From rest (settle first) or from the current state.
    pub start: RunStart,
}

/// Commands to the executor thread.
#[derive(Debug)]
pub enum Command {
    /// Stream a run (sent by [`Executor::execute`] only).
    Execute(Run),
    /// Replace the running plan's tail between two steps (answered on its channel).
    Amend(Amendment),
    /// Stop now (ramp to rest and vent); the reason goes into the completion message.
    Abort(String),
    /// Vent now.
    Vent,
    /// Ramp to rest, vent, record, and end the thread.
    Shutdown,
}

/// Handle to the executor thread.
#[derive(Clone)]
pub struct Executor {
    tx: Sender<Command>,
    state: Arc<Mutex<RigState>>,
    info: RigInfo,
    events: Events,
}

/// Broadcast of encoded server messages (telemetry, rig status, completion) to every client.
pub type Events = broadcast::Sender<Arc<str>>;

impl Executor {
    /// Starts the thread that owns `rig`.
    pub fn start(
        rig: Box<dyn Rig>,
        config: StreamConfig,
        control: Arc<Control>,
        events: Events,
        store: Arc<RecordingStore>,
    ) -> std::io::Result<(Self, std::thread::JoinHandle<()>)> {
        let (tx, rx) = std::sync::mpsc::channel();
        let state = Arc::new(Mutex::new(RigState::Idle));
        let info = rig.info();
        let streamer = Streamer {
            rig,
            rx,
            config,
            control,
            events: events.clone(),
            store,
            state: state.clone(),
            info: info.clone(),
        };
        let handle = std::thread::Builder::new()
            .name("scr-stream".into())
            .spawn(move || streamer.serve())?;
        Ok((
            Self {
                tx,
                state,
                info,
                events,
            },
            handle,
        ))
    }

    /// Starts `run` if the rig is idle, else returns the state it is in. The state becomes
    /// `streaming` here, at once, not when the thread picks the run up: a client that
    /// leaves right after `execute` finds a run to abort, and a second `execute` is busy.
    pub fn execute(&self, run: Run) -> Result<(), RigState> {
        {
            let mut s = lock(&self.state);
            if *s != RigState::Idle {
                return Err(*s);
            }
            *s = RigState::Streaming;
        }
        broadcast_status(&self.events, &self.info, RigState::Streaming);
        self.send(Command::Execute(run));
        Ok(())
    }

    /// Hands an amendment to the streaming thread and waits for its answer, which comes
    /// before the next step (within one 20 ms step; at most 200 ms, else "not running").
    /// `Ok((steps, next))`: the plan's new length, and the step the stream sends next.
    pub fn amend(
        &self,
        plan_id: String,
        from_step: usize,
        pressures: Vec<Vec<f64>>,
    ) -> Result<(usize, usize), AmendRefusal> {
        let (reply, answer) = std::sync::mpsc::channel();
        let claim = Arc::new(Mutex::new(Claim::Pending(pressures)));
        self.send(Command::Amend(Amendment {
            plan_id,
            from_step,
            claim: claim.clone(),
            reply,
        }));
        match answer.recv_timeout(Duration::from_millis(200)) {
            Ok(a) => a,
            // Not taken in time: refused, and never applied later.
            Err(_) if decide(&claim, Claim::Abandoned).is_some() => Err(AmendRefusal::NotRunning),
            // Taken just now: its answer is on its way (before the next step).
            Err(_) => answer.recv().unwrap_or(Err(AmendRefusal::NotRunning)),
        }
    }

    /// Sends a command (ignored if the thread has ended).
    pub fn send(&self, c: Command) {
        let _ = self.tx.send(c);
    }

    /// The rig's state.
    pub fn state(&self) -> RigState {
        *lock(&self.state)
    }

    /// The rig's description and state.
    pub fn status(&self) -> RigStatus {
        status(&self.info, self.state())
    }

    /// The rig's description.
    pub fn info(&self) -> &RigInfo {
        &self.info
    }
}

fn status(info: &RigInfo, state: RigState) -> RigStatus {
    RigStatus {
        kind: info.kind.clone(),
        firmware: info.firmware.clone(),
        state,
        camera: info.camera.clone(),
    }
}

fn broadcast_status(events: &Events, info: &RigInfo, state: RigState) {
    let msg = ServerMessage::RigStatus {
        rig: status(info, state),
    };
    let _ = events.send(encode_server(&msg).into());
}

/// How often an idle rig is asked whether it still answers ([`Rig::check`]).
pub const IDLE_CHECK: Duration = Duration::from_millis(500);

/// Sleeps to just before the deadline, then spins: OS sleeps overshoot by up to ~1 ms.
fn sleep_until(deadline: Instant) {
    loop {
        let now = Instant::now();
        if now >= deadline {
            return;
        }
        let left = deadline - now;
        if left > Duration::from_micros(1500) {
            std::thread::sleep(left - Duration::from_micros(1000));
        } else {
            std::hint::spin_loop();
        }
    }
}

/// Why a run stopped before its end.
#[derive(Debug)]
enum Stop {
    /// Abort or vent asked for: ramp to rest at the rate limit, vent.
    Early(String),
    /// The controller left or went silent: ramp to rest at the rig's hardware-safe rate
    /// ([`RigInfo::max_fall_step`]), vent.
    ControllerLost(String),
    /// The bridge shuts down: ramp to rest, vent, and end the thread.
    Shutdown,
    /// The rig failed: no ramp is possible, vent is tried.
    RigLost(String),
}

/// What playing a plan left behind.
struct Played {
    lateness_ms: Vec<f64>,
    stop: Option<Stop>,
    /// The last setpoint sent (the ramp starts there).
    last: Vec<f64>,
    /// The first step without a camera frame, on a rig with a camera.
    camera_lost: Option<CameraLoss>,
}

/// The thread's side: owns the rig.
struct Streamer {
    rig: Box<dyn Rig>,
    rx: Receiver<Command>,
    config: StreamConfig,
    control: Arc<Control>,
    events: Events,
    store: Arc<RecordingStore>,
    state: Arc<Mutex<RigState>>,
    info: RigInfo,
}

impl Streamer {
    /// The thread's loop: start vented, then serve commands until shutdown.
    fn serve(mut self) {
        if let Err(e) = self.rig.vent() {
            tracing::error!("initial vent failed: {e}");
        }
        let mut checked = Instant::now();
        loop {
            if checked.elapsed() >= IDLE_CHECK {
                self.check_idle_rig();
                checked = Instant::now();
            }
            let cmd = match self.rx.recv_timeout(IDLE_CHECK) {
                Ok(c) => c,
                Err(RecvTimeoutError::Timeout) => continue,
                Err(RecvTimeoutError::Disconnected) => Command::Shutdown,
            };
            match cmd {
                Command::Execute(run) => {
                    if self.stream(run) {
                        return;
                    }
                }
                Command::Abort(_) | Command::Vent => self.vent(),
                Command::Amend(a) => {
                    let _ = a.reply.send(Err(AmendRefusal::NotRunning));
                }
                Command::Shutdown => {
                    let _ = self.rig.vent();
                    tracing::info!("rig vented; streaming thread ends");
                    return;
                }
            }
        }
    }

    /// Asks an idle rig whether it still answers ([`Rig::check`]): a lost one is
    /// `disconnected` (every client told, `execute` refused) until it answers again.
    fn check_idle_rig(&mut self) {
        let state = *lock(&self.state);
        match (self.rig.check(), state) {
            (Err(e), RigState::Idle) => {
                tracing::error!("the idle rig does not answer: {e}");
                self.set_state(RigState::Disconnected);
            }
            (Ok(()), RigState::Disconnected) => {
                tracing::info!("the rig answers again");
                self.set_state(RigState::Idle);
            }
            _ => {}
        }
    }

    fn set_state(&self, s: RigState) {
        *lock(&self.state) = s;
        broadcast_status(&self.events, &self.info, s);
    }

    fn vent(&mut self) {
        if let Err(e) = self.rig.vent() {
            tracing::error!("vent failed: {e}");
            self.set_state(RigState::Disconnected);
        }
    }

    /// Streams one run, then ramps, vents, records and reports; returns whether the bridge
    /// is shutting down.
    fn stream(&mut self, run: Run) -> bool {
        let (mut log, unjournaled) =
            self.store
                .begin(&run.plan_id, self.info.channels, self.config.dt, self.info.frame);
        if let Some(why) = &unjournaled {
            tracing::error!("{why}: the run is recorded in memory only");
        }
        log.scoring = run.scoring.as_ref().map(|s| scr_core::data::RunScoring {
            plan_id: run.plan_id.clone(),
            planned: run.pressures.iter().flatten().copied().collect(),
            scoring: (**s).clone(),
        });
        if run.start == RunStart::Rest
            && let Err(e) = self.rig.settle()
        {
            tracing::warn!("the rig did not settle before the run: {e}");
        }
        match self.rig.observe() {
            Ok(s) => log.push(&self.config.rest, &s),
            Err(e) => tracing::warn!("no initial observation: {e}"),
        }
        let mut played = self.play(&run, &mut log);
        let mut lost = matches!(played.stop, Some(Stop::RigLost(_)));
        let reason = played.stop.as_ref().map(|s| match s {
            Stop::Early(why) | Stop::ControllerLost(why) | Stop::RigLost(why) => why.clone(),
            Stop::Shutdown => "bridge shutting down".to_owned(),
        });
        // A plan that ends away from rest (more than one step's change) ramps down too: the
        // vent after it would otherwise drop every chamber at once.
        let high = played
            .last
            .iter()
            .zip(&self.config.rest)
            .any(|(p, r)| (p - r).abs() > self.config.max_step_change);
        if (played.stop.is_some() || high) && !lost {
            self.set_state(RigState::Venting);
            // Without its controller nobody watches the robot: down at the fastest safe rate.
            let step = match played.stop {
                Some(Stop::ControllerLost(_)) => self.info.max_fall_step.max(self.config.max_step_change),
                _ => self.config.max_step_change,
            };
            let why = reason.clone().unwrap_or_else(|| "plan ended away from rest".into());
            lost = !self.ramp_down(&played.last, step, played.lateness_ms.len(), &why, &mut log);
        }
        if let Err(e) = self.rig.vent() {
            tracing::error!("vent failed: {e}");
            lost = true;
        }
        if let Some(why) = log.journal_error() {
            tracing::error!("the run's write-ahead file stopped taking frames: {why}");
        }
        let (recording_id, recording_error) = match self.store.save(&mut log) {
            Ok(id) => (id, None),
            Err(e) => {
                tracing::error!("cannot save the recording of {}: {e:#}", run.plan_id);
                (String::new(), Some(format!("{e:#}")))
            }
        };
        let shutdown = matches!(played.stop, Some(Stop::Shutdown));
        let msg = ServerMessage::Completed {
            plan_id: run.plan_id.clone(),
            recording_id,
            steps: played.lateness_ms.len(),
            aborted: reason.is_some(),
            reason,
            timing: timing(&mut played.lateness_ms).map(Box::new),
            camera_lost: played.camera_lost.take().map(Box::new),
            recording_error,
        };
        // The rig is ready again before anyone hears that the plan is done.
        self.set_state(if lost { RigState::Disconnected } else { RigState::Idle });
        let _ = self.events.send(encode_server(&msg).into());
        shutdown
    }

    /// Sends the plan's setpoints on their deadlines until its end or a stop; amendments
    /// replace the plan's tail between two steps.
    fn play(&mut self, run: &Run, log: &mut RunLog) -> Played {
        let period = Duration::from_secs_f64(self.config.dt);
        let mut plan: Vec<Vec<f64>> = run.pressures.to_vec();
        let mut played = Played {
            lateness_ms: Vec::with_capacity(plan.len()),
            stop: None,
            last: self.config.rest.clone(),
            camera_lost: None,
        };
        let start = Instant::now();
        let mut k = 0;
        while k < plan.len() {
            let deadline = start + period * k as u32;
            sleep_until(deadline);
            if let Some(stop) = self.poll(run, k, &mut plan) {
                played.stop = Some(stop);
                break;
            }
            if k >= plan.len() {
                break;
            }
            played.lateness_ms.push(deadline.elapsed().as_secs_f64() * 1e3);
            let sp = plan[k].clone();
            match self.rig.tick(&sp) {
                Ok(sample) => {
                    if let (None, Some(e)) = (&played.camera_lost, &sample.camera_error) {
                        tracing::warn!("camera lost at step {k}: the run goes on open loop");
                        played.camera_lost = Some(CameraLoss {
                            step: k,
                            code: e.code().into(),
                            message: e.to_string(),
                        });
                    }
                    let msg = ServerMessage::Telemetry {
                        t: k as f64 * self.config.dt,
                        step: k,
                        commanded: sp.clone(),
                        measured: sample.measured.clone(),
                        frame: sample.frame.clone(),
                    };
                    let _ = self.events.send(encode_server(&msg).into());
                    log.push(&sp, &sample);
                    played.last = sp;
                }
                Err(e) => {
                    tracing::error!("rig failed at step {k}: {e}");
                    played.stop = Some(Stop::RigLost(format!("rig lost at step {k}: {e}")));
                    break;
                }
            }
            k += 1;
        }
        played
    }

    /// Everything the run must heed before step `k`: the commands that arrived (amendments
    /// applied to `plan`), its controller, its heartbeats. `Some` when it must stop.
    fn poll(&self, run: &Run, k: usize, plan: &mut Vec<Vec<f64>>) -> Option<Stop> {
        while let Ok(cmd) = self.rx.try_recv() {
            match cmd {
                Command::Abort(why) => return Some(Stop::Early(why)),
                Command::Vent => return Some(Stop::Early("vent requested".into())),
                Command::Shutdown => return Some(Stop::Shutdown),
                Command::Amend(a) => {
                    // An amendment its session stopped waiting for is never applied.
                    if let Some(tail) = decide(&a.claim, Claim::Taken) {
                        let answer = self.amend(run, k, plan, &a, tail);
                        let _ = a.reply.send(answer);
                    }
                }
                // `Executor::execute` refuses a second run while one streams.
                Command::Execute(_) => tracing::error!("a second run was queued; ignored"),
            }
        }
        self.must_stop(run.owner)
    }

    /// Applies an amendment before step `next` is sent, or says why not.
    fn amend(
        &self,
        run: &Run,
        next: usize,
        plan: &mut Vec<Vec<f64>>,
        a: &Amendment,
        tail: Vec<Vec<f64>>,
    ) -> Result<(usize, usize), AmendRefusal> {
        if a.plan_id != run.plan_id {
            return Err(AmendRefusal::NotRunning);
        }
        if a.from_step <= next || a.from_step > plan.len() {
            return Err(if a.from_step <= next {
                AmendRefusal::Late { next }
            } else {
                AmendRefusal::Rejected(vec![Violation {
                    step: None,
                    channel: None,
                    code: crate::protocol::ViolationCode::TooLong,
                    message: format!("from_step {} is beyond the plan's {} steps", a.from_step, plan.len()),
                }])
            });
        }
        // The tail is a plan of its own, starting from the step before it.
        let mut limits = self.config.limits.clone();
        limits.max_steps = limits.max_steps.saturating_sub(a.from_step);
        let violations = check_plan(&tail, self.config.dt, &limits, &plan[a.from_step - 1]);
        if !violations.is_empty() {
            return Err(AmendRefusal::Rejected(violations));
        }
        plan.truncate(a.from_step);
        plan.extend(tail);
        Ok((plan.len(), next))
    }

    /// Whether the run of `owner` must stop before its next step, and why: its controller
    /// is gone or silent.
    fn must_stop(&self, owner: u64) -> Option<Stop> {
        if !self.control.is(owner) {
            tracing::warn!("the controlling client is gone: ramping to rest and venting");
            return Some(Stop::ControllerLost("controlling client lost".into()));
        }
        if self.control.since_beat() > self.config.heartbeat_timeout {
            // A frozen client loses control as well as its run: it must reconnect.
            self.control.release(owner);
            tracing::warn!(
                "heartbeats missed for {:?}: ramping to rest, venting, control revoked",
                self.config.heartbeat_timeout
            );
            return Some(Stop::ControllerLost("heartbeats missed".into()));
        }
        if self.control.since_pong() > self.config.pong_timeout {
            self.control.release(owner);
            tracing::warn!(
                "the controlling client has not answered pings for {:?}: it does not read; ramping to rest, venting, control revoked",
                self.config.pong_timeout
            );
            return Some(Stop::ControllerLost(format!(
                "the controlling client stopped reading (no answer to pings for {:.1} s)",
                self.config.pong_timeout.as_secs_f64()
            )));
        }
        None
    }

    /// Ramps from `last` to rest at most `step` bar per step on the rig's schedule, each
    /// setpoint sent to every client as `ramp` (numbered on from `first_step`); returns false
    /// if the rig failed.
    fn ramp_down(&mut self, last: &[f64], step: f64, first_step: usize, why: &str, log: &mut RunLog) -> bool {
        let period = Duration::from_secs_f64(self.config.dt);
        let t0 = Instant::now();
        let ramp = ramp_to_rest(last, &self.config.rest, step);
        for (r, sp) in ramp.iter().enumerate() {
            sleep_until(t0 + period * r as u32);
            match self.rig.tick(sp) {
                Ok(s) => {
                    let k = first_step + r;
                    let msg = ServerMessage::Ramp {
                        t: k as f64 * self.config.dt,
                        step: k,
                        commanded: sp.clone(),
                        measured: s.measured.clone(),
                        reason: why.to_owned(),
                    };
                    let _ = self.events.send(encode_server(&msg).into());
                    log.push(sp, &s);
                }
                Err(e) => {
                    tracing::error!("rig failed while ramping to rest: {e}");
                    return false;
                }
            }
        }
        true
    }
}

fn timing(lateness: &mut [f64]) -> Option<Timing> {
    if lateness.is_empty() {
        return None;
    }
    lateness.sort_by(f64::total_cmp);
    let at = |q: f64| lateness[((lateness.len() - 1) as f64 * q).round() as usize];
    Some(Timing {
        p50_ms: at(0.5),
        p99_ms: at(0.99),
        max_ms: lateness[lateness.len() - 1],
    })
}

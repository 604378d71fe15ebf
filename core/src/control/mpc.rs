//! Closed-loop tracking of a plan from camera frames: a receding-horizon controller on top of
//! the open-loop planner, for a robot that is not quite the one the model learned (a payload,
//! a softer tube, a slower valve).
//!
//! The open-loop plan is the model's best path to the targets: its commands and the latent
//! path it predicts. While it runs, every frame is encoded (the encoder mean) and fed to an
//! observer of the model's state with an output disturbance, the textbook offset-free form:
//!
//! * `x` is the model's own state `[z, z_dot]`, predicted each step from the measured pressure the
//!   rig reported with the frame ([`Tracker::measured`], as the model was trained), or from
//!   the command sent where none was;
//! * `d` is what the camera sees beyond it (`y = z + d`): a payload or a softer tube shows as a
//!   lasting offset in the latent (a slow valve does not: the measured pressures carry it);
//! * with the innovation `e = y - (z + d)`, the state takes `state_gain * e`, its velocity the
//!   change that moves the next position by `velocity_gain * e` (the innovation read as motion
//!   the model missed; a Koopman state, whose second half is no velocity, takes that share in
//!   its position), and the disturbance `disturbance_gain * e`.
//!
//! Every [`TrackerConfig::every`] steps the controller re-plans the commands of the next
//! [`TrackerConfig::horizon`] steps from the estimate, so that the model's path plus `d`
//! follows the reference (Adam on the same sigmoid parameterisation as the planner,
//! warm-started from the commands it replaces, a fixed iteration budget). The reference is
//! the plan's predicted path, except at the steps the run is scored on, where it is the
//! targets themselves ([`Tracker::aim_at`]): the plan is the model's guess of how to reach
//! them, and a robot that is not the model needs other commands to get there. The new
//! commands start [`TrackerConfig::lead`] steps after the frame they answer, so the compute
//! and the network never leave the rig without a setpoint; they are projected onto the rig's
//! rate limit, across the splice too, and sent as the plan's new tail (`amend`).
//!
//! The robot may also respond more or less strongly than the model (an input gain) or move
//! slower (a payload): one observer runs per pair of a candidate gain and a candidate speed
//! ([`TrackerConfig::input_gains`], [`TrackerConfig::time_scales`], the speeds only through
//! a controller model), each scored on its
//! uncorrected predictions over [`TrackerConfig::score_horizon`] steps, and re-plans use
//! the best. With a
//! model that matches the robot and a plan that reaches its targets, `e` stays near zero and
//! the plan runs as planned.

use super::ControlError;
use super::adam::{BoundedAdam, logit};
use super::flat::FlatDynamics;
use super::lead::{AmendAnswer, Lead};
use super::plan::{Plan, rate_limit};
use super::rollout::Rollout;
use crate::actuator::ActuatorModel;
use crate::actuator::drive::{Driven, adjoint, drive};
use crate::linalg::SpdSolver;

/// How the tracker estimates and re-plans.
///
/// The defaults were chosen on the twin and its variants; the measurements behind each are in
/// `docs/studies/closed_loop.md`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    /// Re-plan every this many steps (default: 5). At 50 Hz, ten re-plans a second keep the
    /// commands fresh without queueing amendments.
    pub every: usize,
    /// Steps between the frame a re-plan answers and its first new command (default: 3).
    /// The latency budget: at 50 Hz, 3 steps are 60 ms for encoding, optimising and the
    /// amend's round trip.
    pub lead: usize,
    /// Steps re-optimised per re-plan (default: 50); after them the plan's own commands follow.
    /// One second reaches past the pressure loop's lag and the slowest swing of the tube.
    pub horizon: usize,
    /// Adam iterations per re-plan (default: 40). Twice as many gained 1-2 % of open loop for
    /// twice the time, over the 20 ms step in the page on the slowest model.
    pub iterations: usize,
    /// Adam learning rate on the raw (pre-sigmoid) commands (default: 0.05).
    pub learning_rate: f64,
    /// Share of the innovation taken into the model state (default: 0.03; 0: the model runs on
    /// its own). Larger shares (0.1-1) made every case worse: the output disturbance does most
    /// of the correcting, the state only a little.
    pub state_gain: f64,
    /// Share of the innovation read as motion the model missed (default: 0.3; 0 keeps the
    /// model's velocity): the latent velocity changes so that the model's next position moves
    /// by `velocity_gain * e` (through the model's own velocity-to-position Jacobian). A robot
    /// that swings on after the model has settled (a payload) shows as a growing innovation
    /// that only this follows in time. Applied only where the state's second half is a
    /// velocity by construction (the oscillator and MLP dynamics,
    /// [`FlatDynamics::integrates_velocity`]): a Koopman operator maps both halves freely, and
    /// there the correction made most twins worse; the position takes this share instead
    /// ([`TrackerConfig::position_gain`]), so that every model follows the frames as fast.
    pub velocity_gain: f64,
    /// Share of the innovation taken into the disturbance per frame (default: 0.03; its time
    /// constant is about `1 / disturbance_gain` steps, 0.7 s at 50 Hz).
    pub disturbance_gain: f64,
    /// Planned latent speed above which the disturbance stops learning (default: infinity,
    /// learns always; in JSON, which has no infinity, `null`): its gain is scaled by
    /// `1 - v / still_speed` (0 beyond), `v` the planned latent speed (RMS over the latent, in
    /// latent standard deviations per second). Gating helps where the innovation during motion
    /// is the valve's lag; with the observer driven by the measured pressures it is not, and
    /// gating was worse on every dynamic set.
    #[serde(deserialize_with = "null_is_infinity")]
    pub still_speed: f64,
    /// Weight of the latent velocity error against the position error (default: 0.1).
    pub velocity_weight: f64,
    /// Weight of squared command changes (bar per step) against the tracking error
    /// (default: 10): smooth amendments, which the pressure loop can follow.
    pub increment_weight: f64,
    /// How far the reference at the scored steps moves from the plan's predicted path to the
    /// targets themselves ([`Tracker::aim_at`]; 0: follow the plan, 1: the targets)
    /// (default: 1). The run is scored at the targets, and the plan's path is the model's
    /// guess of how to reach them.
    pub aim: f64,
    /// Candidate input gains of the robot against the model (default: 0.7, 0.8, 0.9, 1, 1.12,
    /// 1.25, 1.4; `[1.0]`: the model as learned): the robot is taken to respond to a pressure
    /// `p` as the model does to `p_0 + g (p - p_0)`, `p_0` the plan's first (rest) pressure. A
    /// softer tube bends more per bar, a stiffer one or a weaker actuator less: a lasting
    /// offset (`d`) cannot say that, because the error it makes grows and shrinks with every
    /// motion. One observer runs per candidate on the same frames and pressures; re-plans use
    /// the one whose recent prediction error is smallest ([`TrackerConfig::score_horizon`],
    /// [`TrackerConfig::gain_memory`]). The default range spans a tube 20 % softer to one
    /// stiffer with a weaker actuator.
    pub input_gains: Vec<f64>,
    /// Candidate speeds of the robot against the model (default: 0.7, 0.85, 1; `[1.0]`: the
    /// model's own speed); every pair of a gain and a speed is one observer. The robot is
    /// taken to move as the model run at `r` times its learned speed
    /// ([`FlatDynamics::time_scaled`]: frequencies and decay rates scaled by `r`, equilibria
    /// kept). A payload makes the tube swing slower and longer than the model, which neither a
    /// lasting offset nor an input gain can say. Observed only where re-plans go through the
    /// controller model ([`Tracker::through_actuator`] says why). A faster candidate was worse
    /// on every twin tried.
    pub time_scales: Vec<f64>,
    /// Frames over which a candidate's prediction error is averaged (exponential memory) to
    /// choose among the candidates (default: 50, one second).
    pub gain_memory: f64,
    /// Candidates are scored on predictions this many steps long (default: 10, a fifth of a
    /// re-plan's horizon): each runs a copy of its estimate forward without the camera's
    /// corrections, restarted from the estimate every `score_horizon` frames, and its error to
    /// the frames (with the disturbance) is the score. A re-plan trusts the model over many
    /// steps; a one-step innovation (1) says little about that, since the observer's
    /// corrections hide a model that runs at the wrong speed.
    pub score_horizon: usize,
    /// How much smaller (relative) a candidate's recent prediction error must be than the
    /// active one's before re-plans switch to it (default: 0.05), so that near-equal candidates
    /// do not alternate.
    pub gain_margin: f64,
    /// A prior for the model's own speed (default: 1; 0: speeds compete on their errors
    /// alone): a candidate at another speed ([`TrackerConfig::time_scales`]) is chosen as if
    /// its prediction error were `1 + speed_margin` times what it is. In fast motion a slower
    /// candidate can predict ten steps better by chance, and re-plans on it do worse.
    pub speed_margin: f64,
    /// Candidates are scored only while the commands move at least this much (default: 0.02
    /// bar, well above the twin's 0.3 kPa sensor noise and well below a plan's moves of tens of
    /// kPa; 0: always scored). The measure is the range a channel's commands span over a
    /// prediction window ([`TrackerConfig::score_horizon`]), not the summed changes, so that a
    /// closed loop's own small corrections during a hold, which zigzag about it, do not count
    /// as motion; and scoring waits while the disturbance takes up what the motion left
    /// (`Tracker::scored_after_motion`, 100 frames at the defaults). Where the plan holds, each
    /// candidate's disturbance takes up its offset and nothing tells them apart but the
    /// pressure sensor's noise, which a low gain or a slow speed damps, so those would win on
    /// it (test `held_at_rest_the_candidates_keep_the_models_gain_and_speed`).
    pub excitation: f64,
}

/// Reads a number where JSON's `null` (serde_json's writing of an infinite `f64`) is infinity.
fn null_is_infinity<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(<Option<f64> as serde::Deserialize>::deserialize(d)?.unwrap_or(f64::INFINITY))
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            every: 5,
            lead: 3,
            horizon: 50,
            iterations: 40,
            learning_rate: 0.05,
            state_gain: 0.03,
            velocity_gain: 0.3,
            disturbance_gain: 0.03,
            still_speed: f64::INFINITY,
            velocity_weight: 0.1,
            increment_weight: 10.0,
            aim: 1.0,
            input_gains: vec![0.7, 0.8, 0.9, 1.0, 1.12, 1.25, 1.4],
            time_scales: vec![0.7, 0.85, 1.0],
            gain_memory: 50.0,
            score_horizon: 10,
            gain_margin: 0.05,
            speed_margin: 1.0,
            excitation: 0.02,
        }
    }
}

impl TrackerConfig {
    /// The share of the innovation the model's position takes per frame: `state_gain` where
    /// the velocity correction applies (`kinematic`: the state's second half is a velocity),
    /// `state_gain + velocity_gain` where it does not (Koopman), the share the velocity
    /// correction would have moved the next position by. With `state_gain` alone a Koopman
    /// state took up 3 % of each frame's innovation, where the VON's next position moves by
    /// 33 %, and it followed a robot that is not the model that much later
    /// (docs/studies/closed_loop.md, "How the settings were chosen").
    pub fn position_gain(&self, kinematic: bool) -> f64 {
        if kinematic {
            self.state_gain
        } else {
            self.state_gain + self.velocity_gain
        }
    }

    /// Checks the settings; names the first wrong one.
    pub fn validate(&self) -> Result<(), ControlError> {
        let bad = |field: &str, why: String| {
            Err(ControlError::Invalid {
                field: format!("tracker.{field}"),
                why,
            })
        };
        if self.every == 0 {
            return bad("every", "must be at least 1 step".into());
        }
        if self.lead == 0 {
            return bad(
                "lead",
                "must be at least 1 step (a command due now cannot be replaced)".into(),
            );
        }
        if self.score_horizon == 0 {
            return bad("score_horizon", "must be at least 1 step".into());
        }
        if self.horizon == 0 {
            return bad("horizon", "must be at least 1 step".into());
        }
        for (f, v) in [
            ("state_gain", self.state_gain),
            ("velocity_gain", self.velocity_gain),
            ("disturbance_gain", self.disturbance_gain),
            ("aim", self.aim),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(f, format!("{v} must be in [0, 1]"));
            }
        }
        if self.input_gains.is_empty() {
            return bad(
                "input_gains",
                "needs at least one gain ([1.0]: the model as learned)".into(),
            );
        }
        if let Some(g) = self
            .input_gains
            .iter()
            .find(|g| !(g.is_finite() && (0.25..=4.0).contains(*g)))
        {
            return bad("input_gains", format!("{g} must be a gain in [0.25, 4]"));
        }
        if self.time_scales.is_empty() {
            return bad(
                "time_scales",
                "needs at least one speed ([1.0]: the model's own)".into(),
            );
        }
        if let Some(r) = self
            .time_scales
            .iter()
            .find(|r| !(r.is_finite() && (0.25..=2.0).contains(*r)))
        {
            return bad("time_scales", format!("{r} must be a speed in [0.25, 2]"));
        }
        if !(self.gain_memory.is_finite() && self.gain_memory >= 1.0) {
            return bad("gain_memory", format!("{} must be at least 1 frame", self.gain_memory));
        }
        if !(0.0..1.0).contains(&self.gain_margin) {
            return bad("gain_margin", format!("{} must be in [0, 1)", self.gain_margin));
        }
        if !(self.speed_margin.is_finite() && (0.0..=10.0).contains(&self.speed_margin)) {
            return bad("speed_margin", format!("{} must be in [0, 10]", self.speed_margin));
        }
        if !(self.excitation.is_finite() && self.excitation >= 0.0) {
            return bad(
                "excitation",
                format!("{} must be finite and >= 0 (bar)", self.excitation),
            );
        }
        if self.still_speed.is_nan() || self.still_speed <= 0.0 {
            return bad(
                "still_speed",
                format!("{} must be > 0 (inf: always learn the disturbance)", self.still_speed),
            );
        }
        for (f, v) in [
            ("learning_rate", self.learning_rate),
            ("velocity_weight", self.velocity_weight),
            ("increment_weight", self.increment_weight),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(f, format!("{v} must be finite and >= 0"));
            }
        }
        Ok(())
    }
}

/// A new tail for the running plan: commands from `from_step` on (one row per step, bar).
#[derive(Clone, Debug, PartialEq)]
pub struct Amendment {
    /// The first replaced step.
    pub from_step: usize,
    /// The plan's new commands from `from_step` to its end.
    pub pressures: Vec<Vec<f32>>,
    /// The frame (step) it answers.
    pub at_step: usize,
    /// The tracking cost of the re-planned window before and after optimising.
    pub cost: (f64, f64),
}

/// One hypothesis of how the robot responds to pressure, with its own observer.
#[derive(Clone, Debug)]
struct Candidate {
    /// Input gain about the pivot pressure.
    gain: f32,
    /// Which of the tracker's time-scaled models it runs (`Tracker::speeds`).
    model: usize,
    /// The model state after the last observed step.
    x: Vec<f32>,
    /// The prediction it is scored on: `x` as it was some frames ago, run forward since
    /// without corrections ([`TrackerConfig::score_horizon`]).
    branch: Vec<f32>,
    /// The output disturbance.
    d: Vec<f32>,
    /// Recent mean squared error of its scored prediction (in latent standard deviations),
    /// exponentially weighted.
    score: f64,
}

impl Candidate {
    /// `u` (rows of `m`) as this candidate's model sees it: `p_0 + g (u - p_0)`.
    fn scale(&self, u: &mut [f32], pivot: &[f32]) {
        if self.gain == 1.0 {
            return;
        }
        for row in u.chunks_mut(pivot.len()) {
            for (v, p) in row.iter_mut().zip(pivot) {
                *v = p + self.gain * (*v - p);
            }
        }
    }
}

/// The change of the latent velocity in state `x` that moves the model's next position by
/// `want` (L values) under input `u`: the least-squares solution through the model's
/// velocity-to-next-position Jacobian `J` (finite differences, one model step per latent).
/// Why not `want / dt`: the oscillator's `J` is about `dt` times one step's damping, the MLP's
/// `dt` times its learned velocity map: near `dt I`, not equal. `J^T J` is damped by 10 % of its mean
/// diagonal, so a direction the model hardly moves cannot take a large kick. `None` where `J`
/// is zero or not finite.
fn velocity_correction(one: &mut Rollout<f32>, x: &[f32], u: &[f32], want: &[f32]) -> Option<Vec<f32>> {
    let l = want.len();
    // A small velocity step (latent units per second): at dt = 0.02 s it moves a position
    // by 2e-4, well above f32's resolution of a latent of order one.
    let h = 0.01f32;
    let base: Vec<f32> = one.forward(x, u)[..l].to_vec();
    let mut j = vec![0.0f64; l * l]; // row-major J[i][c] = d z'_i / d v_c
    let mut xp = x.to_vec();
    for col in 0..l {
        xp[l + col] += h;
        let moved = one.forward(&xp, u);
        for i in 0..l {
            j[i * l + col] = (moved[i] - base[i]) as f64 / h as f64;
        }
        xp[l + col] = x[l + col];
    }
    let mut solver = SpdSolver::new(l);
    let a = solver.matrix_mut();
    for r in 0..l {
        for c in 0..l {
            a[r * l + c] = (0..l).map(|i| j[i * l + r] * j[i * l + c]).sum();
        }
    }
    let trace = (0..l).map(|i| a[i * l + i]).sum::<f64>() / l as f64;
    if !(trace.is_finite() && trace > 0.0) {
        return None;
    }
    for i in 0..l {
        a[i * l + i] += 0.1 * trace;
    }
    solver.factor().ok()?;
    let mut b: Vec<f64> = (0..l)
        .map(|c| (0..l).map(|i| j[i * l + c] * want[i] as f64).sum())
        .collect();
    solver.solve(&mut b);
    b.iter()
        .all(|v| v.is_finite())
        .then(|| b.iter().map(|v| *v as f32).collect())
}

/// The closed-loop tracker of one running plan.
#[derive(Clone, Debug)]
pub struct Tracker {
    config: TrackerConfig,
    dynamics: FlatDynamics<f32>,
    /// The commands as they stand (the plan, then every amendment spliced in), `(T, m)`.
    commands: Vec<f32>,
    /// The plan's predicted states after each step, `(T, 2L)`: the reference.
    reference: Vec<f32>,
    m: usize,
    l: usize,
    u_max: f32,
    max_step_change: Option<f64>,
    latent_std: f32,
    /// The rig's measured pressures per frame, where given ([`Tracker::measured`]), `(T, m)`.
    measured: Vec<f32>,
    /// Which rows of `measured` were given.
    known: Vec<bool>,
    /// The rig's pressure controller ([`Tracker::through_actuator`]): re-plans drive the model
    /// with the measured pressures it predicts for the commands.
    actuator: Option<ActuatorModel>,
    /// One observer per candidate input gain ([`TrackerConfig::input_gains`]).
    candidates: Vec<Candidate>,
    /// The candidate re-plans use.
    active: usize,
    /// The pressure the input gains pivot on (the plan's first row), `m` values.
    pivot: Vec<f32>,
    /// The step the observers' states belong to.
    step: usize,
    /// The candidate speeds observed: [`TrackerConfig::time_scales`] through the controller
    /// ([`Tracker::through_actuator`]), the model's own otherwise.
    speeds: Vec<f64>,
    /// One-step rollouts of the model at each of `speeds`.
    ones: Vec<Rollout<f32>>,
    /// The lead of the re-plans, following the rig's answers.
    lead: Lead,
    /// The candidates are scored up to this step ([`TrackerConfig::excitation`]).
    excited_until: usize,
}

impl Tracker {
    /// Tracks `plan` (made on `dynamics`) starting from `start` (the plan's initial state, as
    /// planned); `u_max` bounds the re-planned commands, `max_step_change` is the rig's rate
    /// limit.
    pub fn new(
        dynamics: FlatDynamics<f32>,
        plan: &Plan,
        start: &[f32],
        latent_std: f32,
        u_max: f64,
        max_step_change: Option<f64>,
        config: TrackerConfig,
    ) -> Result<Self, ControlError> {
        config.validate()?;
        let l = dynamics.latent_dim;
        let m = plan.pressures.first().map_or(0, Vec::len);
        let bad = |field: &str, why: String| {
            Err(ControlError::Invalid {
                field: field.into(),
                why,
            })
        };
        if m == 0 || !dynamics.input_width.is_multiple_of(m) {
            return bad(
                "plan.pressures",
                format!(
                    "{m} channels do not fit the model's input width {}",
                    dynamics.input_width
                ),
            );
        }
        if plan.latent.len() != plan.pressures.len() || plan.latent.iter().any(|s| s.len() != 2 * l) {
            return bad(
                "plan.latent",
                format!(
                    "needs one state of {} values per step (the plan was made on another model?)",
                    2 * l
                ),
            );
        }
        if start.len() != 2 * l {
            return bad(
                "start",
                format!("{} values, the model's state has {}", start.len(), 2 * l),
            );
        }
        if !(latent_std.is_finite() && latent_std > 0.0) {
            return bad("latent_std", format!("{latent_std} must be > 0"));
        }
        let mut tracker = Self {
            ones: vec![],
            speeds: vec![],
            candidates: vec![],
            active: 0,
            commands: plan.pressures.iter().flatten().copied().collect(),
            reference: plan.latent.iter().flatten().copied().collect(),
            measured: vec![0.0; plan.pressures.len() * m],
            known: vec![false; plan.pressures.len()],
            actuator: None,
            lead: Lead::new(config.lead),
            excited_until: 0,
            pivot: plan.pressures[0].clone(),
            step: 0,
            u_max: u_max as f32,
            max_step_change,
            latent_std,
            m,
            l,
            config,
            dynamics,
        };
        // The model's own speed until the loop re-plans through the controller.
        tracker.observers(vec![1.0], start);
        Ok(tracker)
    }

    /// One observer per pair of a candidate input gain and a speed, all from `start`; re-plans
    /// begin with the model as learned where it is a candidate (the first otherwise).
    fn observers(&mut self, speeds: Vec<f64>, start: &[f32]) {
        let (gains, l, m) = (&self.config.input_gains, self.l, self.m);
        self.ones = speeds
            .iter()
            .map(|&r| Rollout::new(self.dynamics.time_scaled(r), 1, m))
            .collect();
        self.candidates = (0..speeds.len())
            .flat_map(|model| gains.iter().map(move |&g| (model, g)))
            .map(|(model, g)| Candidate {
                gain: g as f32,
                model,
                x: start.to_vec(),
                branch: start.to_vec(),
                d: vec![0.0; l],
                score: 0.0,
            })
            .collect();
        let g = gains.iter().position(|&g| g == 1.0).unwrap_or(0);
        self.active = speeds.iter().position(|&r| r == 1.0).unwrap_or(0) * gains.len() + g;
        self.speeds = speeds;
    }

    /// Re-plans through the rig's pressure controller (`scr identify-actuator`): the commands
    /// are optimised so that the measured pressures the actuator model predicts for them, which
    /// is what the model needs, follow the reference. Without it a re-plan treats the commands
    /// as the measured pressures, and a slow valve makes the loop push too late and too hard.
    ///
    /// Only then are the candidate speeds ([`TrackerConfig::time_scales`]) observed: on the
    /// twin the plain loop did worse with them (VON with the payload: 0.99 of open loop with
    /// them, 0.72 without), probably because a re-plan that takes the commands for the
    /// measured pressures, driving a slower model, pushes harder and earlier than the valve
    /// it does not model lets through. Call before the first frame.
    pub fn through_actuator(&mut self, actuator: ActuatorModel) -> Result<(), ControlError> {
        actuator.validate(self.m).map_err(|e| ControlError::Invalid {
            field: "actuator".into(),
            why: e.to_string(),
        })?;
        self.actuator = Some(actuator);
        if self.step == 0 {
            let start = self.candidates[0].x.clone();
            self.observers(self.config.time_scales.clone(), &start);
        }
        Ok(())
    }

    /// Aims the reference at what the run is scored on: at each scored step `j` of the plan
    /// (`evaluation`, `(j, k)`: the frame after step `j` against target `k`, `None` the rest),
    /// the reference moves [`TrackerConfig::aim`] of the way from the plan's predicted state to
    /// the target's latent. The plan is the model's best path; where the robot is not the
    /// model, following it reproduces the model's error, while the targets are what the camera
    /// should see (through the disturbance `d`, the loop then drives the encoded frames to them).
    pub fn aim_at(
        &mut self,
        evaluation: &[(usize, Option<usize>)],
        targets: &[super::LatentTarget],
        rest: &super::LatentTarget,
    ) -> Result<(), ControlError> {
        let (l, n) = (self.l, 2 * self.l);
        let bad = |why: String| ControlError::Invalid {
            field: "targets".into(),
            why,
        };
        // All checked before any is applied, so a refusal leaves the reference as it was.
        let chosen = evaluation
            .iter()
            .map(|&(j, k)| {
                let target = match k {
                    Some(k) => targets
                        .get(k)
                        .ok_or_else(|| bad(format!("the plan scores target {k}, {} given", targets.len())))?,
                    None => rest,
                };
                if target.z.len() != l || target.z_dot.len() != l {
                    return Err(bad(format!(
                        "a target latent of {} values, the model has {l}",
                        target.z.len()
                    )));
                }
                Ok((j, target))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let w = self.config.aim as f32;
        for (j, target) in chosen {
            // The state after step j is the plan's latent[j - 1]; frame 0 is never re-planned.
            let Some(r) = j
                .checked_sub(1)
                .and_then(|i| self.reference.get_mut(i * n..(i + 1) * n))
            else {
                continue;
            };
            for i in 0..l {
                r[i] += w * (target.z[i] - r[i]);
                r[l + i] += w * (target.z_dot[i] - r[l + i]);
            }
        }
        Ok(())
    }

    /// Steps between the frame a re-plan answers and its first new command: starts at
    /// [`TrackerConfig::lead`] and follows the rig's answers ([`Tracker::answered`]).
    pub fn lead(&self) -> usize {
        self.lead.steps()
    }

    /// Starts the re-plans `extra` steps further ahead than [`TrackerConfig::lead`], coming
    /// down to it as the rig takes them early enough ([`Lead::starting_at`]): for a
    /// controller whose first frames are slower than the rest. Before the first re-plan.
    pub fn start_ahead(&mut self, extra: usize) {
        self.lead = Lead::starting_at(self.config.lead, self.config.lead + extra);
    }

    /// The rig's answer to an amendment: a late one makes the next re-plans start further
    /// ahead, many taken with steps to spare bring them closer ([`Lead`]).
    pub fn answered(&mut self, answer: AmendAnswer) {
        self.lead.answered(answer);
    }

    /// The plan's length, steps.
    pub fn len(&self) -> usize {
        self.commands.len() / self.m
    }

    /// Whether the plan has no steps.
    pub fn is_empty(&self) -> bool {
        self.commands.is_empty()
    }

    /// The commands as they stand, `(T, m)` row-major.
    pub fn commands(&self) -> &[f32] {
        &self.commands
    }

    /// What the camera should see now by the estimate: the model's latent plus the
    /// disturbance (`z + d`, L values).
    pub fn estimate(&self) -> Vec<f32> {
        let c = &self.candidates[self.active];
        c.x[..self.l].iter().zip(&c.d).map(|(z, d)| z + d).collect()
    }

    /// The current output disturbance estimate (latent units).
    pub fn disturbance(&self) -> &[f32] {
        &self.candidates[self.active].d
    }

    /// The input gain re-plans use now ([`TrackerConfig::input_gains`]).
    pub fn input_gain(&self) -> f64 {
        self.candidates[self.active].gain as f64
    }

    /// The robot's speed against the model that re-plans use now ([`TrackerConfig::time_scales`]).
    pub fn time_scale(&self) -> f64 {
        self.speeds[self.candidates[self.active].model]
    }

    /// The rig's measured pressure at frame `k` (bar, one per channel): the observer drives the
    /// model's step from `k` with it rather than with the command, as the model was trained
    /// (row `i` of a recording, its measured pressure, drives the step from frame `i`). The
    /// pressure controller's lag then shows in the model state, not as an innovation.
    pub fn measured(&mut self, k: usize, p: &[f32]) -> Result<(), ControlError> {
        if p.len() != self.m || p.iter().any(|v| !v.is_finite()) {
            return Err(ControlError::Invalid {
                field: "measured pressure".into(),
                why: format!("needs {} finite values", self.m),
            });
        }
        if k < self.known.len() {
            self.measured[k * self.m..(k + 1) * self.m].copy_from_slice(p);
            self.known[k] = true;
        }
        Ok(())
    }

    /// Takes the encoded frame after step `k` (`y`: the encoder mean, L values): the state
    /// estimate advances to `k` under the measured pressures (or, where the rig did not report
    /// them, the commands sent) and is corrected by the camera.
    /// Frames must come in order; a skipped frame is predicted through.
    pub fn observe(&mut self, k: usize, y: &[f32]) -> Result<(), ControlError> {
        if y.len() != self.l || y.iter().any(|v| !v.is_finite()) {
            return Err(ControlError::Invalid {
                field: "frame latent".into(),
                why: format!("needs {} finite values", self.l),
            });
        }
        if k < self.step || k > self.len() {
            return Err(ControlError::Invalid {
                field: "step".into(),
                why: format!("frame of step {k} after step {} (plan of {})", self.step, self.len()),
            });
        }
        let m = self.m;
        // One input buffer for all candidates and steps: this runs for every frame.
        let mut v = vec![0.0; m];
        while self.step < k {
            let t = self.step;
            if self.moved(t) > self.config.excitation {
                self.excited_until = (t + 1).saturating_add(self.scored_after_motion());
            }
            let inputs = if self.known[t] { &self.measured } else { &self.commands };
            let u = &inputs[t * m..(t + 1) * m];
            for c in self.candidates.iter_mut() {
                v.copy_from_slice(u);
                c.scale(&mut v, &self.pivot);
                let next = self.ones[c.model].forward(&c.x, &v);
                c.x.copy_from_slice(next);
                let next = self.ones[c.model].forward(&c.branch, &v);
                c.branch.copy_from_slice(next);
            }
            self.step += 1;
        }
        let l = self.l;
        // The next step's command: the velocity correction is read through it. Only where
        // the model's velocity is one (`FlatDynamics::integrates_velocity`; TrackerConfig's
        // velocity_gain says why); elsewhere its share goes into the position directly.
        let kinematic = self.dynamics.integrates_velocity();
        let (a, av) = (
            self.config.position_gain(kinematic) as f32,
            self.config.velocity_gain as f32,
        );
        let b = (self.config.disturbance_gain * self.stillness(k)) as f32;
        let forget = 1.0 / self.config.gain_memory;
        let inv = 1.0 / (self.latent_std as f64).powi(2);
        let next = (av > 0.0 && kinematic && k < self.len()).then(|| self.commands[k * m..(k + 1) * m].to_vec());
        let restart = k.is_multiple_of(self.config.score_horizon);
        let scored = self.config.excitation == 0.0 || k <= self.excited_until;
        for c in self.candidates.iter_mut() {
            let e: Vec<f32> = y
                .iter()
                .zip(c.x.iter().zip(&c.d))
                .map(|(yi, (z, d))| yi - (z + d))
                .collect();
            // Scored on its uncorrected prediction (TrackerConfig::score_horizon says why).
            let e2: f64 = y
                .iter()
                .zip(c.branch.iter().zip(&c.d))
                .map(|(yi, (z, d))| ((yi - (z + d)) as f64).powi(2) * inv / l as f64)
                .sum();
            if let Some(u) = &next {
                let mut u = u.clone();
                c.scale(&mut u, &self.pivot);
                let want: Vec<f32> = e.iter().map(|e| av * e).collect();
                // A model whose velocity does not move its position (nothing to invert)
                // keeps its velocity.
                let dv = velocity_correction(&mut self.ones[c.model], &c.x, &u, &want).unwrap_or_default();
                for (v, dv) in c.x[l..].iter_mut().zip(dv) {
                    *v += dv;
                }
            }
            for ((x, d), e) in c.x[..l].iter_mut().zip(c.d.iter_mut()).zip(&e) {
                *x += a * e;
                *d += b * e;
            }
            if scored {
                c.score += forget * (e2 - c.score);
            }
            if restart {
                c.branch.copy_from_slice(&c.x);
            }
        }
        self.choose();
        Ok(())
    }

    /// Re-plans follow the candidate with the smallest recent prediction error, once it is
    /// clearly smaller ([`TrackerConfig::gain_margin`]: near-equal candidates do not
    /// alternate), and not before three prediction windows have been scored
    /// ([`TrackerConfig::score_horizon`]): over the first frames every candidate predicts the
    /// robot at rest alike, the errors are the camera's offset before the disturbance has
    /// learned it, and the smallest is chance. On the twin the first choice was then an extreme
    /// gain and speed in most runs, five steps in, and the plan's first motion was re-planned
    /// on it (waiting two windows or 50 frames measured about the same on the default twin;
    /// 50 gave away most of the payload's gain).
    fn choose(&mut self) {
        if self.step < 3 * self.config.score_horizon {
            return;
        }
        let weighed = |i: usize| {
            let c = &self.candidates[i];
            let prior = if self.speeds[c.model] == 1.0 {
                1.0
            } else {
                1.0 + self.config.speed_margin
            };
            prior * c.score
        };
        let best = (0..self.candidates.len())
            .min_by(|&i, &j| weighed(i).total_cmp(&weighed(j)))
            .unwrap_or(0);
        if weighed(best) < (1.0 - self.config.gain_margin) * weighed(self.active) {
            self.active = best;
        }
    }

    /// Frames the candidates stay scored after the commands last moved
    /// ([`TrackerConfig::excitation`]): three prediction windows, and three of the
    /// disturbance's time constants (`1 / disturbance_gain` frames), while it takes up the
    /// offset the motion left. Until then the candidates' errors differ by their steady gains;
    /// after it, by the noise they damp only.
    fn scored_after_motion(&self) -> usize {
        let settle = if self.config.disturbance_gain > 0.0 {
            (3.0 / self.config.disturbance_gain).ceil() as usize
        } else {
            0
        };
        (3 * self.config.score_horizon).max(settle)
    }

    /// How far the commands moved over the prediction window up to step `t`: the largest
    /// channel's range over the window and the command before it (bar; before the first step,
    /// the pivot). A plan that holds, at rest or anywhere, moves nothing, and there the
    /// candidates differ by the noise they damp only: each one's disturbance has taken up its
    /// offset. The range, since the re-plans of a closed loop in a hold correct the camera's
    /// noise and zigzag: their summed changes over 10 steps came to 1.4-1.7 kPa on the twin
    /// (six models), their range to 0.5-0.7 kPa, and a ramp's two are the same.
    fn moved(&self, t: usize) -> f64 {
        let m = self.m;
        let from = t.saturating_sub(self.config.score_horizon - 1);
        (0..m)
            .map(|c| {
                let before = if from == 0 {
                    self.pivot[c]
                } else {
                    self.commands[(from - 1) * m + c]
                };
                let (lo, hi) = (from..=t)
                    .map(|s| self.commands[s * m + c])
                    .fold((before, before), |(lo, hi), v| (lo.min(v), hi.max(v)));
                (hi - lo) as f64
            })
            .fold(0.0, f64::max)
    }

    /// How still the plan holds at step `k`: 1 at rest, 0 at [`TrackerConfig::still_speed`]
    /// and beyond.
    fn stillness(&self, k: usize) -> f64 {
        if k == 0 || self.config.still_speed.is_infinite() {
            return 1.0;
        }
        let n = 2 * self.l;
        let s = &self.reference[(k - 1) * n..k * n];
        let v = (s[self.l..].iter().map(|v| (*v as f64).powi(2)).sum::<f64>() / self.l as f64).sqrt()
            / self.latent_std as f64;
        (1.0 - v / self.config.still_speed).clamp(0.0, 1.0)
    }

    /// Whether a re-plan is due after the frame of step `k`.
    pub fn due(&self, k: usize) -> bool {
        k.is_multiple_of(self.config.every) && k + self.lead.steps() < self.len()
    }

    /// Re-plans from the estimate at the last observed step: the commands of the next
    /// [`TrackerConfig::horizon`] steps from `step + lead` on, spliced into the plan; returns
    /// the plan's new tail from there, or `None` when nothing is left to change.
    pub fn replan(&mut self) -> Result<Option<Amendment>, ControlError> {
        let k = self.step;
        let a = k + self.lead.steps();
        let t_len = self.len();
        if a >= t_len {
            return Ok(None);
        }
        let free = self.config.horizon.min(t_len - a);
        let window = a + free - k;
        let m = self.m;
        let speed = self.speeds[self.candidates[self.active].model];
        let mut rollout = Rollout::new(self.dynamics.time_scaled(speed), window, m);
        let mut u: Vec<f32> = self.commands[k * m..(a + free) * m].to_vec();
        let fixed = (a - k) * m;
        let u_max = self.u_max as f64;
        let mut adam = BoundedAdam::new(u[fixed..].iter().map(|&v| logit(v as f64, u_max)).collect(), u_max);
        let prev = if a > 0 {
            self.commands[(a - 1) * m..a * m].to_vec()
        } else {
            u[..m].to_vec()
        };
        let mut first = f64::NAN;
        let mut cost = f64::NAN;
        for it in 0..=self.config.iterations {
            adam.pressures(&mut u[fixed..]);
            let last = it == self.config.iterations;
            let (c, g) = self.window_cost_and_gradient(&mut rollout, k, &u, fixed, &prev, !last);
            if !c.is_finite() {
                return Err(ControlError::Diverged { iteration: it });
            }
            if it == 0 {
                first = c;
            }
            cost = c;
            if last {
                break;
            }
            adam.step(self.config.learning_rate, |i| g[i]);
        }
        self.commands[a * m..(a + free) * m].copy_from_slice(&u[fixed..]);
        if let Some(limit) = self.max_step_change {
            // The new tail from the step before the splice: its first change, and the one
            // back into the plan's own commands after the window, within the rig's limit.
            // (`a >= lead >= 1`, so the step before exists; it is already sent and stays.)
            rate_limit(&mut self.commands[(a - 1) * m..], m, limit);
        }
        let pressures = self.commands[a * m..].chunks(m).map(<[f32]>::to_vec).collect();
        Ok(Some(Amendment {
            from_step: a,
            pressures,
            at_step: k,
            cost: (first, cost),
        }))
    }

    /// The re-plan's cost of the window's commands `u` (`(window, m)` from step `k`, the first
    /// `fixed` values already due; `prev` the command before the free ones) and, if asked, its
    /// gradient with respect to the free commands: back through the model, the active
    /// candidate's input gain and, with one, the actuator model (the smooth pass).
    fn window_cost_and_gradient(
        &self,
        rollout: &mut Rollout<f32>,
        k: usize,
        u: &[f32],
        fixed: usize,
        prev: &[f32],
        gradient: bool,
    ) -> (f64, Vec<f64>) {
        let (m, n) = (self.m, 2 * self.l);
        let window = u.len() / m;
        let (mut inputs, driven) = self.window_inputs(k, u);
        let c = &self.candidates[self.active];
        c.scale(&mut inputs, &self.pivot);
        let states = rollout.forward(&c.x, &inputs).to_vec();
        let mut g_s = vec![0.0f32; window * n];
        let (cost, mut g) = self.window_cost(&states, u, k, fixed, prev, &mut g_s);
        if !gradient || !cost.is_finite() {
            return (cost, g);
        }
        let mut g_in = vec![0.0f32; window * m];
        rollout.backward(&g_s, &mut g_in);
        // Through the candidate's input gain: d(p_0 + g (u - p_0)) / du = g.
        g_in.iter_mut().for_each(|v| *v *= c.gain);
        let mut g_u = vec![0.0f32; window * m];
        self.input_gradient(k, &driven, &mut g_in, &mut g_u);
        for (gi, gu) in g.iter_mut().zip(&g_u[fixed..]) {
            *gi += *gu as f64;
        }
        (cost, g)
    }

    /// The model's inputs over a window of commands `u` from step `k` (`(window, m)`): the
    /// measured pressure where the rig told it (the first row), then the commands, or with an
    /// actuator model the measured pressures it predicts for them. The controller's dead time
    /// reaches back before `k`, so the actuator model runs from `dead` steps earlier, from the
    /// measured pressure there, over the commands sent since; returns that pass (smooth, for
    /// the gradient) and where it starts.
    fn window_inputs(&self, k: usize, u: &[f32]) -> (Vec<f32>, Option<(Driven, usize)>) {
        let m = self.m;
        let known = |t: usize| self.known.get(t).copied().unwrap_or(false);
        let mut driven = None;
        let mut inputs = match &self.actuator {
            None => u.to_vec(),
            Some(act) => {
                let dead = act.channels.iter().map(|c| c.dead_time_steps).max().unwrap_or(0);
                let s0 = k.saturating_sub(dead);
                let mut ext = self.commands[s0 * m..k * m].to_vec();
                ext.extend_from_slice(u);
                let source = if known(s0) { &self.measured } else { &self.commands };
                let d = drive(act, &ext, &source[s0 * m..(s0 + 1) * m], true);
                let inputs = d.measured[(k - s0) * m..].to_vec();
                driven = Some((d, s0));
                inputs
            }
        };
        if known(k) {
            inputs[..m].copy_from_slice(&self.measured[k * m..(k + 1) * m]);
        }
        (inputs, driven)
    }

    /// The gradient with respect to the window's commands (`g_u`) from the one with respect
    /// to the model's inputs (`g_in`, [`Tracker::window_inputs`]): the same without an
    /// actuator model, else through its adjoint. The first row is fixed either way.
    fn input_gradient(&self, k: usize, driven: &Option<(Driven, usize)>, g_in: &mut [f32], g_u: &mut [f32]) {
        let m = self.m;
        g_in[..m].fill(0.0);
        match (&self.actuator, driven) {
            (Some(act), Some((d, s0))) => {
                let pad = (k - s0) * m;
                let mut g_meas = vec![0.0f32; pad + g_in.len()];
                g_meas[pad..].copy_from_slice(g_in);
                let mut g_ext = vec![0.0f32; g_meas.len()];
                adjoint(act, d, &g_meas, m, &mut g_ext);
                g_u.copy_from_slice(&g_ext[pad..]);
            }
            _ => g_u.copy_from_slice(g_in),
        }
    }

    /// The tracking cost of a window's states (after steps `k+1..`) against the reference
    /// shifted by the disturbance, plus the command increments of its free part; the state
    /// gradient goes into `g_s`, the increments' gradient per free command is returned.
    fn window_cost(
        &self,
        states: &[f32],
        u: &[f32],
        k: usize,
        fixed: usize,
        prev: &[f32],
        g_s: &mut [f32],
    ) -> (f64, Vec<f64>) {
        let (m, l) = (self.m, self.l);
        let n = 2 * l;
        let window = states.len() / n;
        let inv = 1.0 / self.latent_std as f64;
        let dt = self.dynamics.dt_seconds;
        let wv = self.config.velocity_weight;
        let norm = 1.0 / (window * l) as f64;
        let d = &self.candidates[self.active].d;
        let mut c = 0.0;
        for t in 0..window {
            // State after step k + t + 1 is the plan's latent[k + t].
            let r = &self.reference[(k + t) * n..(k + t + 1) * n];
            for i in 0..l {
                let ez = (states[t * n + i] as f64 + d[i] as f64 - r[i] as f64) * inv;
                let ev = (states[t * n + l + i] - r[l + i]) as f64 * inv * dt;
                c += norm * (ez * ez + wv * ev * ev);
                g_s[t * n + i] = (2.0 * norm * ez * inv) as f32;
                g_s[t * n + l + i] = (2.0 * norm * wv * ev * inv * dt) as f32;
            }
        }
        let w = self.config.increment_weight * norm * window as f64;
        let free = &u[fixed..];
        let mut g = vec![0.0f64; free.len()];
        let before = |i: usize| if i < m { prev[i] } else { free[i - m] };
        for i in 0..free.len() {
            let du = (free[i] - before(i)) as f64;
            c += w * du * du;
            g[i] += 2.0 * w * du;
            if i >= m {
                g[i - m] -= 2.0 * w * du;
            }
        }
        (c, g)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::actuator::ChannelModel;
    use crate::control::plan::PLAN_VERSION;
    use burn::prelude::*;

    #[test]
    fn the_settings_survive_json_infinite_still_speed_included() {
        // The settings are `Serialize`: JSON (a report, a job for another thread) writes an
        // infinite `f64` as null, which must read back as infinity.
        let d = TrackerConfig::default();
        assert!(d.still_speed.is_infinite());
        let text = serde_json::to_string(&d).unwrap();
        assert!(text.contains("\"still_speed\":null"), "{text}");
        assert_eq!(serde_json::from_str::<TrackerConfig>(&text).unwrap(), d);
        let finite = TrackerConfig { still_speed: 1.5, ..d };
        assert_eq!(
            serde_json::from_str::<TrackerConfig>(&serde_json::to_string(&finite).unwrap()).unwrap(),
            finite
        );
    }

    /// A tracker of a varying plan on the shipped Koopman + ABCD with the one candidate gain `gain`,
    /// through a slow valve's model if `valve`, after 12 frames off the plan (so the estimate,
    /// its disturbance and the measured pressures all differ from the plan).
    fn tracker(gain: f64, valve: bool, increment_weight: f64) -> Tracker {
        // A shipped model: an untrained one's inputs move its states too little for f32 finite
        // differences to resolve the gradient. Koopman + ABCD: its input map is smooth (GELU),
        // where the VON's leaky ReLUs put kinks that a difference step may straddle.
        let bytes = std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../static/models/koopman_abcd.scrmodel"
        ))
        .unwrap();
        let model = crate::model::file::load_model(&bytes, &Device::flex()).unwrap();
        let f = FlatDynamics::from_model(&model).unwrap();
        let (l, t) = (f.latent_dim, 60);
        let pressures: Vec<Vec<f32>> = (0..t)
            .map(|k| {
                (0..4)
                    .map(|c| 0.2 + 0.15 * ((k as f32) * 0.11 + c as f32).sin())
                    .collect()
            })
            .collect();
        let start = vec![0.0; 2 * l];
        let latent = Rollout::new(f.clone(), t, 4)
            .forward(&start, &pressures.concat())
            .chunks(2 * l)
            .map(<[f32]>::to_vec)
            .collect();
        let plan = Plan {
            version: PLAN_VERSION,
            model: "test".into(),
            preset: "dynamic_normal".into(),
            dt: 0.02,
            pressures,
            latent,
            cost: vec![],
            terms: Default::default(),
            evaluation: vec![],
            rate_limited_steps: 0,
            measured: None,
        };
        let config = TrackerConfig {
            input_gains: vec![gain],
            increment_weight,
            ..TrackerConfig::default()
        };
        let mut tr = Tracker::new(f, &plan, &start, 0.1, 0.9, None, config).unwrap();
        if valve {
            let slow = ChannelModel {
                dead_time_steps: 2,
                time_constant: 0.12,
                rise_rate: 1.5,
                fall_rate: 1.2,
                max_pressure: None,
                offset: 0.0,
            };
            let mut act = ActuatorModel::ideal(4, 0.02);
            act.channels = vec![slow; 4];
            tr.through_actuator(act).unwrap();
        }
        for k in 1..=12 {
            let p: Vec<f32> = plan.pressures[k].iter().map(|p| 0.9 * p).collect();
            tr.measured(k, &p).unwrap();
            let y: Vec<f32> = plan.latent[k - 1][..l]
                .iter()
                .enumerate()
                .map(|(i, z)| z + 0.05 * (i as f32 - 1.5))
                .collect();
            tr.observe(k, &y).unwrap();
        }
        tr
    }

    #[test]
    fn the_replan_gradient_matches_finite_differences_through_the_gain_and_the_valve() {
        // Without the increment term the gradient is the model's alone (the increments'
        // would otherwise hide a wrong factor on it); then everything at the defaults.
        for (gain, valve, increments) in [
            (1.4, false, 0.0),
            (0.7, true, 0.0),
            (1.0, false, 10.0),
            (0.8, true, 10.0),
        ] {
            let tr = tracker(gain, valve, increments);
            let (m, k, window, fixed) = (4, 12, 20, 3 * 4);
            let u: Vec<f32> = tr.commands[k * m..(k + window) * m]
                .iter()
                .enumerate()
                .map(|(i, v)| v + 0.03 * ((i as f32) * 0.7).cos())
                .collect();
            let prev = tr.commands[(k + 2) * m..(k + 3) * m].to_vec();
            let mut rollout = Rollout::new(tr.dynamics.clone(), window, m);
            let (_, g) = tr.window_cost_and_gradient(&mut rollout, k, &u, fixed, &prev, true);
            // Central differences on every free command. The model is f32: steps of 1e-3 bar
            // resolve the gradient to 0.5-5e-4 of its largest entry (measured); a lost factor
            // (the gain, the valve's adjoint) would be 0.2 or more.
            let h = 1e-3f32;
            let fd: Vec<f64> = (0..u.len() - fixed)
                .map(|i| {
                    let mut up = u.clone();
                    up[fixed + i] += h;
                    let cp = tr.window_cost_and_gradient(&mut rollout, k, &up, fixed, &prev, false).0;
                    up[fixed + i] -= 2.0 * h;
                    let cm = tr.window_cost_and_gradient(&mut rollout, k, &up, fixed, &prev, false).0;
                    (cp - cm) / (2.0 * h as f64)
                })
                .collect();
            let scale = fd.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            let err = g.iter().zip(&fd).fold(0.0f64, |a, (x, y)| a.max((x - y).abs())) / scale;
            assert!(
                scale > 1e-4,
                "gain {gain}, valve {valve}: degenerate test, gradient scale {scale}"
            );
            assert!(
                err < 1e-3,
                "gain {gain}, valve {valve}: re-plan gradient vs finite differences, relative error {err:e}"
            );
        }
    }
}

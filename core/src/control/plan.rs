//! Plans: what the optimiser produces and the bridge executes.
//!
//! A plan is versioned JSON: `version`, `model`, `preset`, `dt`, `pressures` (T x 4, bar, 50 Hz,
//! the first row is the initial static pressure), the predicted latent path (T x 2L, states
//! after each step), the cost per iteration, and which steps track which target (for
//! evaluation: setpoints all frames of a segment after its first, dynamic plans the waypoints
//! after the initial one).

use serde::{Deserialize, Serialize};

use super::optimize::{CostTerms, Segment, SegmentResult, optimise_segment};
use super::problem::{ControlSettings, LatentTarget};
use super::rollout::Rollout;
use super::{ControlError, FlatDynamics};

/// Current plan format version.
pub const PLAN_VERSION: u32 = 1;

/// A plan: what the optimiser produces and the bridge executes (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// Format version ([`PLAN_VERSION`]).
    pub version: u32,
    /// Model name.
    pub model: String,
    /// Control preset.
    pub preset: String,
    /// Step, in s.
    pub dt: f64,
    /// Pressures per step, bar.
    pub pressures: Vec<Vec<f32>>,
    /// Predicted latent states `[z, z_dot]` after each step.
    pub latent: Vec<Vec<f32>>,
    /// Total cost per iteration (segments one after another).
    pub cost: Vec<f64>,
    /// Final cost terms, summed over segments.
    pub terms: CostTerms,
    /// `(state index 1..=T, target index)` pairs to evaluate against; target `None` is rest.
    pub evaluation: Vec<(usize, Option<usize>)>,
    /// Steps whose pressure change was clipped to the rig's rate limit after optimising
    /// (the predicted path is that of the clipped pressures).
    #[serde(default)]
    pub rate_limited_steps: usize,
    /// Planned through an actuator model: the measured pressures it predicts for
    /// `pressures` (the commands), one row per step, bar; the latent path is theirs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub measured: Option<Vec<Vec<f32>>>,
}

/// Everything a plan needs besides the dynamics.
#[derive(Clone, Debug)]
pub struct PlanRequest {
    /// Settings (usually a preset).
    pub settings: ControlSettings,
    /// User targets.
    pub targets: Vec<LatentTarget>,
    /// The rest state (first frame, zero velocity).
    pub rest: LatentTarget,
    /// Rest pressure (the initial static pressure), bar.
    pub rest_pressure: Vec<f32>,
    /// Scalar latent standard deviation of the model.
    pub latent_std: f32,
    /// Model name for the plan.
    pub model: String,
    /// The rig's maximum pressure (limits `u_max`), bar.
    pub rig_max_pressure: f64,
    /// The rig's largest change per step, bar (the bridge refuses plans beyond it). The
    /// optimiser's increment penalty is soft; with a limit the optimised pressures are then
    /// projected onto it (each step's change clipped, in order from the fixed first input)
    /// and the predicted path is recomputed from them, so prediction and execution agree.
    pub rig_max_step_change: Option<f64>,
    /// The rig's pressure controller (`scr identify-actuator`): plan the commands through it.
    pub actuator: Option<crate::actuator::ActuatorModel>,
}

/// Clips each row's change from the previous row to `limit` (in place, in order; row 0 is
/// fixed). Returns how many rows changed. The check is exact in f64 (as the bridge's), so a
/// clipped f32 value never exceeds the limit by a rounding error.
pub fn rate_limit(pressures: &mut [f32], m: usize, limit: f64) -> usize {
    let mut changed = 0;
    for t in 1..pressures.len() / m.max(1) {
        let mut row_changed = false;
        for c in 0..m {
            let prev = pressures[(t - 1) * m + c];
            let v = &mut pressures[t * m + c];
            let d = *v as f64 - prev as f64;
            if d.abs() <= limit {
                continue;
            }
            let mut clipped = (prev as f64 + limit.copysign(d)) as f32;
            while (clipped as f64 - prev as f64).abs() > limit {
                clipped = if d > 0.0 {
                    clipped.next_down()
                } else {
                    clipped.next_up()
                };
            }
            *v = clipped;
            row_changed = true;
        }
        changed += row_changed as usize;
    }
    changed
}

/// Mean image MSE (images in `[0, 1]`) of observed camera frames to the targets at the plan's
/// evaluation pairs. `frame(j)` is the uint8 frame after step `j` (state `j`), `None` when it
/// was not observed (e.g. a run aborted early): such pairs are skipped. `Ok(None)` when no pair
/// was observed. A target index or frame size that does not fit is an error.
pub fn evaluation_mse<'a>(
    plan: &Plan,
    targets: &[Vec<f32>],
    rest: &[f32],
    frame: impl Fn(usize) -> Option<&'a [u8]>,
) -> Result<Option<f64>, ControlError> {
    pairs_mse(&plan.evaluation, targets, rest, frame)
}

/// [`evaluation_mse`] at the pairs `(state, target)` themselves (`None`: the rest image): the
/// one scoring rule of the page, the CLI and a recording's `scr score`
/// (`scr_core::data::SCORING_RULE`).
pub fn pairs_mse<'a>(
    pairs: &[(usize, Option<usize>)],
    targets: &[Vec<f32>],
    rest: &[f32],
    frame: impl Fn(usize) -> Option<&'a [u8]>,
) -> Result<Option<f64>, ControlError> {
    let mut total = 0.0;
    let mut n = 0usize;
    for &(j, k) in pairs {
        let Some(frame) = frame(j) else { continue };
        let target: &[f32] = match k {
            Some(k) => targets.get(k).ok_or_else(|| ControlError::Invalid {
                field: "targets".into(),
                why: format!("the plan scores target {k}, only {} given", targets.len()),
            })?,
            None => rest,
        };
        if frame.len() != target.len() {
            return Err(ControlError::Invalid {
                field: "frame".into(),
                why: format!(
                    "the camera frame has {} pixels, the target {}",
                    frame.len(),
                    target.len()
                ),
            });
        }
        total += frame
            .iter()
            .zip(target)
            .map(|(&a, &b)| (a as f64 / 255.0 - b as f64).powi(2))
            .sum::<f64>()
            / frame.len() as f64;
        n += 1;
    }
    Ok((n > 0).then(|| total / n as f64))
}

fn check_target(t: &LatentTarget, l: usize, field: &str) -> Result<(), ControlError> {
    let bad = |why: String| {
        Err(ControlError::Invalid {
            field: field.into(),
            why,
        })
    };
    if t.z.len() != l || t.z_dot.len() != l {
        return bad(format!(
            "latent size {} / {} does not match the model's {l}",
            t.z.len(),
            t.z_dot.len()
        ));
    }
    if let Some(v) = t.z.iter().chain(&t.z_dot).find(|v| !v.is_finite()) {
        return bad(format!("contains a non-finite value ({v})"));
    }
    Ok(())
}

fn invalid(field: &str, why: String) -> ControlError {
    ControlError::Invalid {
        field: field.into(),
        why,
    }
}

impl PlanRequest {
    /// Checks everything a plan on `dynamics` needs, before anything is allocated: the
    /// settings against the rig, targets and rest of the model's latent size, the latent
    /// std, the rest pressure, the rig's rate limit, the actuator model and, for dynamic
    /// presets, that the waypoints fit the horizon.
    pub fn validate(&self, dynamics: &FlatDynamics<f32>) -> Result<(), ControlError> {
        let s = &self.settings;
        s.validate(self.rig_max_pressure)?;
        let l = dynamics.latent_dim;
        if self.targets.is_empty() {
            return Err(invalid("targets", "no targets".into()));
        }
        for (i, t) in self.targets.iter().enumerate() {
            check_target(t, l, &format!("targets[{i}]"))?;
        }
        check_target(&self.rest, l, "rest")?;
        if !(self.latent_std.is_finite() && self.latent_std > 0.0) {
            return Err(invalid("latent_std", format!("{} must be > 0", self.latent_std)));
        }
        self.validate_pressures(dynamics)?;
        if !s.setpoint {
            self.validate_waypoints()?;
        }
        Ok(())
    }

    /// The rest pressure fits the model's inputs and `0..=u_max`; the rig's rate limit is
    /// positive; the actuator model has the channels.
    fn validate_pressures(&self, dynamics: &FlatDynamics<f32>) -> Result<(), ControlError> {
        let m = self.rest_pressure.len();
        if m == 0 || !dynamics.input_width.is_multiple_of(m) {
            return Err(invalid(
                "rest_pressure",
                format!(
                    "{m} channels do not fit the model's input width {}",
                    dynamics.input_width
                ),
            ));
        }
        let u_max = self.settings.optimiser.u_max;
        if let Some(p) = self
            .rest_pressure
            .iter()
            .find(|p| !p.is_finite() || **p < 0.0 || **p as f64 > u_max)
        {
            return Err(invalid("rest_pressure", format!("{p} bar is outside 0..=u_max")));
        }
        if let Some(limit) = self.rig_max_step_change
            && !(limit.is_finite() && limit > 0.0)
        {
            return Err(invalid("rig_max_step_change", format!("{limit} bar must be > 0")));
        }
        if let Some(a) = &self.actuator {
            a.validate(m).map_err(|e| invalid("actuator", e.to_string()))?;
        }
        Ok(())
    }

    /// A dynamic plan's waypoints (rest, targets, rest) fit its horizon and its times.
    fn validate_waypoints(&self) -> Result<(), ControlError> {
        let s = &self.settings;
        let n = self.targets.len() + 2;
        if n > s.horizon {
            return Err(invalid(
                "targets",
                format!("{n} waypoints do not fit a horizon of {} steps", s.horizon),
            ));
        }
        if let Some(steps) = &s.waypoint_steps
            && steps.len() != n
        {
            return Err(invalid(
                "waypoint_steps",
                format!(
                    "{} times for {n} waypoints (rest, {} targets, rest)",
                    steps.len(),
                    self.targets.len()
                ),
            ));
        }
        Ok(())
    }

    /// The optimisation problems: setpoints chain one `[target, target]` segment per target
    /// and return to rest; a dynamic plan is one segment through `[rest, targets..., rest]`.
    /// Indices refer to the targets, `targets.len()` to rest.
    fn segments(&self) -> Vec<(Vec<usize>, ControlSettings)> {
        let s = &self.settings;
        let rest = self.targets.len();
        if s.setpoint {
            return (0..=rest).map(|i| (vec![i, i], s.clone())).collect();
        }
        let mut refs = vec![rest];
        refs.extend(0..rest);
        refs.push(rest);
        let mut seg = s.clone();
        seg.waypoints = refs.len();
        vec![(refs, seg)]
    }
}

/// Where the next segment starts: the previous one's predicted end at rest.
struct Chain {
    /// State `[z, z_dot]`.
    start: Vec<f32>,
    /// The last command, bar.
    u0: Vec<f32>,
    /// The last measured pressure (the command without an actuator model), bar.
    measured0: Vec<f32>,
}

/// Plans on `dynamics`. `progress(done, total)` (iterations over all segments) returns false
/// to cancel.
pub fn make_plan(
    dynamics: &FlatDynamics<f32>,
    request: &PlanRequest,
    progress: &mut dyn FnMut(usize, usize) -> bool,
) -> Result<Plan, ControlError> {
    request.validate(dynamics)?;
    let s = &request.settings;
    let m = request.rest_pressure.len();
    let segments = request.segments();
    let total_iters = segments.len() * s.optimiser.iterations;
    let mut rollout = Rollout::new(dynamics.clone(), s.horizon, m);
    let rest = &request.rest;
    let mut chain = Chain {
        start: rest.z.iter().chain(&rest.z_dot).copied().collect(),
        u0: request.rest_pressure.clone(),
        measured0: request.rest_pressure.clone(),
    };
    let mut plan = Plan::empty(request, dynamics.dt_seconds);
    for (k, (refs, seg)) in segments.iter().enumerate() {
        let done = k * s.optimiser.iterations;
        let mut report = |it: usize, _: f64| progress(done + it + 1, total_iters);
        let result = plan_segment(&mut rollout, request, refs, seg, &chain, &mut report)?;
        plan.rate_limited_steps += result.1;
        chain = plan.append(request, refs, seg, &result.0, dynamics.latent_dim);
    }
    Ok(plan)
}

/// Optimises one segment from `chain`, then projects it onto the rig's rate limit (and
/// recomputes its prediction when that changed it). Returns it with the clipped step count.
fn plan_segment(
    rollout: &mut Rollout<f32>,
    request: &PlanRequest,
    refs: &[usize],
    seg: &ControlSettings,
    chain: &Chain,
    progress: &mut dyn FnMut(usize, f64) -> bool,
) -> Result<(SegmentResult, usize), ControlError> {
    let targets: Vec<LatentTarget> = refs
        .iter()
        .map(|&i| request.targets.get(i).unwrap_or(&request.rest).clone())
        .collect();
    let segment = Segment {
        start: chain.start.clone(),
        u0: chain.u0.clone(),
        measured0: chain.measured0.clone(),
        targets: &targets,
    };
    let actuator = request.actuator.as_ref();
    let mut result = optimise_segment(rollout, seg, &segment, request.latent_std, actuator, progress)?;
    if result.pressures.iter().chain(&result.states).any(|v| !v.is_finite()) {
        return Err(ControlError::Diverged {
            iteration: seg.optimiser.iterations,
        });
    }
    let Some(limit) = request.rig_max_step_change else {
        return Ok((result, 0));
    };
    let m = chain.u0.len();
    let clipped = rate_limit(&mut result.pressures, m, limit);
    if clipped > 0 {
        if let Some(a) = actuator {
            let drive = crate::actuator::drive::drive(a, &result.pressures, &chain.measured0, false);
            result.measured = Some(drive.measured);
        }
        let inputs = result.measured.as_deref().unwrap_or(&result.pressures);
        result.states = rollout.forward(&chain.start, inputs).to_vec();
    }
    Ok((result, clipped))
}

impl Plan {
    /// A plan with no steps yet.
    fn empty(request: &PlanRequest, dt: f64) -> Self {
        Plan {
            version: PLAN_VERSION,
            model: request.model.clone(),
            preset: request.settings.name.clone(),
            dt,
            pressures: Vec::new(),
            latent: Vec::new(),
            cost: Vec::new(),
            terms: CostTerms::default(),
            evaluation: Vec::new(),
            rate_limited_steps: 0,
            measured: request.actuator.as_ref().map(|_| Vec::new()),
        }
    }

    /// Appends an optimised segment (its steps, which of them are scored against which target,
    /// its costs) and returns where the next segment starts.
    fn append(
        &mut self,
        request: &PlanRequest,
        refs: &[usize],
        seg: &ControlSettings,
        result: &SegmentResult,
        l: usize,
    ) -> Chain {
        let m = request.rest_pressure.len();
        let offset = self.pressures.len();
        let rest = request.targets.len();
        let label = |i: usize| (i != rest).then_some(i);
        if request.settings.setpoint {
            self.evaluation
                .extend((2..=seg.horizon).map(|j| (offset + j, label(refs[0]))));
        } else {
            // Every waypoint but the initial one (the paper's rule, Sec. V-B): the plan starts
            // there, so scoring it would only dilute the error.
            for (j, &t) in seg.steps_of_waypoints(refs.len()).iter().enumerate().skip(1) {
                self.evaluation.push((offset + t + 1, label(refs[j])));
            }
        }
        self.pressures.extend(result.pressures.chunks(m).map(|c| c.to_vec()));
        if let (Some(all), Some(seg)) = (&mut self.measured, &result.measured) {
            all.extend(seg.chunks(m).map(|c| c.to_vec()));
        }
        self.latent.extend(result.states.chunks(2 * l).map(|c| c.to_vec()));
        self.cost.extend(&result.cost_history);
        let t = &result.terms;
        self.terms.path += t.path;
        self.terms.waypoint += t.waypoint;
        self.terms.terminal += t.terminal;
        self.terms.increment += t.increment;
        self.terms.increment_bound += t.increment_bound;
        // The next segment starts from this one's predicted end at rest (zero velocity).
        let last = seg.horizon - 1;
        let end = &result.states[last * 2 * l..];
        let u0 = result.pressures[last * m..].to_vec();
        let measured0 = result
            .measured
            .as_ref()
            .map_or_else(|| u0.clone(), |p| p[last * m..].to_vec());
        Chain {
            start: end[..l].iter().copied().chain(std::iter::repeat_n(0.0, l)).collect(),
            u0,
            measured0,
        }
    }
}

//! Plans: what the optimiser produces and the bridge executes.
//!
//! A plan is versioned JSON: `version`, `model`, `preset`, `dt`, `pressures` (T x 4, bar, 50 Hz,
//! the first row is the initial static pressure), the predicted latent path (T x 2L, states
//! after each step), the cost per iteration, and which steps track which target (for
//! evaluation: setpoints all frames of a segment after its first, dynamic plans the waypoints
//! after the initial one).

use serde::{Deserialize, Serialize};

use super::optimize::{CostTerms, Segment, optimise_segment};
use super::problem::{ControlSettings, LatentTarget};
use super::rollout::Rollout;
use super::{ControlError, FlatDynamics};

/// Current plan format version.
pub const PLAN_VERSION: u32 = 1;

/// A plan.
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
                clipped = if d > 0.0 { clipped.next_down() } else { clipped.next_up() };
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
    let mut total = 0.0;
    let mut n = 0usize;
    for &(j, k) in &plan.evaluation {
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

/// Plans on `dynamics`. `progress(done, total)` (iterations over all segments) returns false
/// to cancel.
pub fn make_plan(
    dynamics: &FlatDynamics<f32>,
    request: &PlanRequest,
    progress: &mut dyn FnMut(usize, usize) -> bool,
) -> Result<Plan, ControlError> {
    let s = &request.settings;
    s.validate(request.rig_max_pressure)?;
    let l = dynamics.latent_dim;
    if request.targets.is_empty() {
        return Err(ControlError::Invalid {
            field: "targets".into(),
            why: "no targets".into(),
        });
    }
    for (i, t) in request.targets.iter().enumerate() {
        check_target(t, l, &format!("targets[{i}]"))?;
    }
    check_target(&request.rest, l, "rest")?;
    if !(request.latent_std.is_finite() && request.latent_std > 0.0) {
        return Err(ControlError::Invalid {
            field: "latent_std".into(),
            why: format!("{} must be > 0", request.latent_std),
        });
    }
    let m = request.rest_pressure.len();
    if m == 0 || dynamics.input_width % m != 0 {
        return Err(ControlError::Invalid {
            field: "rest_pressure".into(),
            why: format!(
                "{m} channels do not fit the model's input width {}",
                dynamics.input_width
            ),
        });
    }
    if let Some(p) = request
        .rest_pressure
        .iter()
        .find(|p| !p.is_finite() || **p < 0.0 || **p as f64 > s.optimiser.u_max)
    {
        return Err(ControlError::Invalid {
            field: "rest_pressure".into(),
            why: format!("{p} bar is outside 0..=u_max"),
        });
    }
    // Segments: setpoints chain [target, target] segments and return to rest; dynamic plans
    // are one segment through [rest, targets..., rest].
    let rest_idx = request.targets.len();
    let all: Vec<LatentTarget> = request
        .targets
        .iter()
        .cloned()
        .chain(std::iter::once(request.rest.clone()))
        .collect();
    let segments: Vec<(Vec<usize>, ControlSettings)> = if s.setpoint {
        (0..=rest_idx).map(|i| (vec![i, i], s.clone())).collect()
    } else {
        let mut refs = vec![rest_idx];
        refs.extend(0..rest_idx);
        refs.push(rest_idx);
        if refs.len() > s.horizon {
            return Err(ControlError::Invalid {
                field: "targets".into(),
                why: format!(
                    "{} waypoints do not fit a horizon of {} steps",
                    refs.len(),
                    s.horizon
                ),
            });
        }
        if let Some(steps) = &s.waypoint_steps
            && steps.len() != refs.len()
        {
            return Err(ControlError::Invalid {
                field: "waypoint_steps".into(),
                why: format!(
                    "{} times for {} waypoints (rest, {} targets, rest)",
                    steps.len(),
                    refs.len(),
                    request.targets.len()
                ),
            });
        }
        let mut seg = s.clone();
        seg.waypoints = refs.len();
        vec![(refs, seg)]
    };
    let total_iters = segments.len() * s.optimiser.iterations;
    let mut rollout = Rollout::new(dynamics.clone(), s.horizon, m);
    let mut start: Vec<f32> = request
        .rest
        .z
        .iter()
        .chain(&request.rest.z_dot)
        .copied()
        .collect();
    if let Some(a) = &request.actuator {
        a.validate(m).map_err(|e| ControlError::Invalid { field: "actuator".into(), why: e.to_string() })?;
    }
    let mut u0 = request.rest_pressure.clone();
    let mut measured0 = request.rest_pressure.clone();
    let mut plan = Plan {
        version: PLAN_VERSION,
        model: request.model.clone(),
        preset: s.name.clone(),
        dt: dynamics.dt_seconds,
        pressures: Vec::new(),
        latent: Vec::new(),
        cost: Vec::new(),
        terms: CostTerms::default(),
        evaluation: Vec::new(),
        rate_limited_steps: 0,
        measured: request.actuator.as_ref().map(|_| Vec::new()),
    };
    if let Some(limit) = request.rig_max_step_change
        && !(limit.is_finite() && limit > 0.0)
    {
        return Err(ControlError::Invalid {
            field: "rig_max_step_change".into(),
            why: format!("{limit} bar must be > 0"),
        });
    }
    for (k, (refs, seg)) in segments.iter().enumerate() {
        let targets: Vec<LatentTarget> = refs.iter().map(|&i| all[i].clone()).collect();
        let offset = plan.pressures.len();
        let done = k * s.optimiser.iterations;
        let mut result = optimise_segment(
            &mut rollout,
            seg,
            &Segment {
                start: start.clone(),
                u0: u0.clone(),
                measured0: measured0.clone(),
                targets: &targets,
            },
            request.latent_std,
            request.actuator.as_ref(),
            &mut |it, _| progress(done + it + 1, total_iters),
        )?;
        if result
            .pressures
            .iter()
            .chain(&result.states)
            .any(|v| !v.is_finite())
        {
            return Err(ControlError::Diverged {
                iteration: s.optimiser.iterations,
            });
        }
        if let Some(limit) = request.rig_max_step_change {
            let n = rate_limit(&mut result.pressures, m, limit);
            if n > 0 {
                if let Some(a) = &request.actuator {
                    result.measured = Some(crate::actuator::drive::drive(a, &result.pressures, &measured0, false).measured);
                }
                let inputs = result.measured.as_deref().unwrap_or(&result.pressures);
                result.states = rollout.forward(&start, inputs).to_vec();
                plan.rate_limited_steps += n;
            }
        }
        let label = |i: usize| if i == rest_idx { None } else { Some(i) };
        if s.setpoint {
            plan.evaluation
                .extend((2..=seg.horizon).map(|j| (offset + j, label(refs[0]))));
        } else {
            // Every waypoint but the initial one (the paper's rule, Sec. V-B): the plan starts
            // there, so scoring it would only dilute the error.
            for (j, &t) in seg.steps_of_waypoints(refs.len()).iter().enumerate().skip(1) {
                plan.evaluation.push((offset + t + 1, label(refs[j])));
            }
        }
        plan.pressures
            .extend(result.pressures.chunks(m).map(|c| c.to_vec()));
        if let (Some(all), Some(seg)) = (&mut plan.measured, &result.measured) {
            all.extend(seg.chunks(m).map(|c| c.to_vec()));
        }
        plan.latent
            .extend(result.states.chunks(2 * l).map(|c| c.to_vec()));
        plan.cost.extend(&result.cost_history);
        let t = &result.terms;
        plan.terms.path += t.path;
        plan.terms.waypoint += t.waypoint;
        plan.terms.terminal += t.terminal;
        plan.terms.increment += t.increment;
        plan.terms.increment_bound += t.increment_bound;
        // The next segment starts from this one's predicted end at rest (zero velocity).
        let end = &result.states[(seg.horizon - 1) * 2 * l..];
        start = end[..l]
            .iter()
            .copied()
            .chain(std::iter::repeat_n(0.0, l))
            .collect();
        u0 = result.pressures[(seg.horizon - 1) * m..].to_vec();
        measured0 = result.measured.as_ref().map_or_else(|| u0.clone(), |p| p[(seg.horizon - 1) * m..].to_vec());
    }
    Ok(plan)
}

//! Single-shooting optimisation of the pressure sequence: the paper's cost, its exact
//! gradient (adjoint of the rollout plus the control terms), Adam with step decay.

use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

use super::ControlError;
use super::adam::{BoundedAdam, logit};
use super::problem::{ControlSettings, LatentTarget, assign};
use super::rollout::Rollout;
use crate::actuator::ActuatorModel;
use crate::actuator::drive::{adjoint, drive};

/// The terms of the cost at one iterate.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CostTerms {
    /// Path tracking (position and velocity).
    pub path: f64,
    /// Waypoint-exact.
    pub waypoint: f64,
    /// Weighted error of the final state.
    pub terminal: f64,
    /// Control increments.
    pub increment: f64,
    /// Increment-bound penalty.
    pub increment_bound: f64,
}

impl CostTerms {
    /// The total cost.
    pub fn total(&self) -> f64 {
        self.path + self.waypoint + self.terminal + self.increment + self.increment_bound
    }
}

/// One segment to optimise.
#[derive(Clone, Debug)]
pub struct Segment<'a> {
    /// Initial state `[z0, z_dot0]`.
    pub start: Vec<f32>,
    /// Fixed first input `u_0` (the pressure of the initial static configuration), bar: the
    /// first command.
    pub u0: Vec<f32>,
    /// The measured pressure at the start, bar (equal to `u0` without an actuator model).
    pub measured0: Vec<f32>,
    /// Waypoint targets of this segment (`K` of them).
    pub targets: &'a [LatentTarget],
}

/// The optimised segment.
#[derive(Clone, Debug)]
pub struct SegmentResult {
    /// Pressures `u_0..u_{T-1}`, `(T, m)` row-major, bar: the commands.
    pub pressures: Vec<f32>,
    /// With an actuator model, the measured pressures it predicts for the commands (exact
    /// limits), `(T, m)`: what the latent model was driven with.
    pub measured: Option<Vec<f32>>,
    /// Predicted states `s_1..s_T`, `(T, 2L)`.
    pub states: Vec<f32>,
    /// Total cost per iteration.
    pub cost_history: Vec<f64>,
    /// Final cost terms.
    pub terms: CostTerms,
}

/// Evaluates the cost of `states` / `u` and writes its gradient w.r.t. the states into `g_s`
/// and w.r.t. the inputs (control terms only) into `g_u`.
#[allow(clippy::too_many_arguments)]
pub fn cost_and_gradient(
    settings: &ControlSettings,
    targets: &[LatentTarget],
    latent_std: f32,
    dt: f32,
    states: &[f32],
    u: &[f32],
    m: usize,
    g_s: &mut [f32],
    g_u: &mut [f32],
) -> CostTerms {
    let t_len = settings.horizon;
    let l = targets[0].z.len();
    let n = 2 * l;
    let w = &settings.weights;
    let steps = settings.steps_of_waypoints(targets.len());
    // The path's waypoint per state (delayed when planned through an actuator model).
    let which = assign(&settings.path_steps(&steps), t_len, settings.assignment);
    let inv_s = 1.0 / latent_std as f64;
    let dt = dt as f64;
    let mut terms = CostTerms::default();
    g_s.iter_mut().for_each(|v| *v = 0.0);
    g_u.iter_mut().for_each(|v| *v = 0.0);
    // Adds weight * sum(e^2) over one state, e = scale (x - target) / s; with the gradient.
    let add = |t: usize, target: &LatentTarget, wz: f64, wv: f64, acc: &mut f64, g_s: &mut [f32]| {
        for i in 0..l {
            let ez = (states[t * n + i] - target.z[i]) as f64 * inv_s;
            let ev = (states[t * n + l + i] - target.z_dot[i]) as f64 * inv_s * dt;
            *acc += wz * ez * ez + wv * ev * ev;
            g_s[t * n + i] += (2.0 * wz * ez * inv_s) as f32;
            g_s[t * n + l + i] += (2.0 * wv * ev * inv_s * dt) as f32;
        }
    };
    // Path: mean over steps and dimensions.
    let path_norm = 1.0 / (t_len * l) as f64;
    if w.path > 0.0 || w.path_velocity > 0.0 {
        for t in 0..t_len {
            add(
                t,
                &targets[which[t]],
                w.path * path_norm,
                w.path_velocity * path_norm,
                &mut terms.path,
                g_s,
            );
        }
    }
    // Waypoint-exact: mean over waypoints of the squared error norms.
    if w.waypoint > 0.0 || w.waypoint_velocity > 0.0 {
        let k = targets.len() as f64;
        for (j, &t) in steps.iter().enumerate() {
            add(
                t,
                &targets[j],
                w.waypoint / k,
                w.waypoint_velocity / k,
                &mut terms.waypoint,
                g_s,
            );
        }
    }
    // Terminal.
    if w.terminal > 0.0 || w.terminal_velocity > 0.0 {
        add(
            t_len - 1,
            &targets[which[t_len - 1]],
            w.terminal,
            w.terminal_velocity,
            &mut terms.terminal,
            g_s,
        );
    }
    // Increments u_i - u_{i-1}, i = 1..T-1 (including the step from the fixed u_0).
    let inc_norm = 1.0 / ((t_len - 1) * m) as f64;
    for i in 1..t_len {
        for c in 0..m {
            let du = (u[i * m + c] - u[(i - 1) * m + c]) as f64;
            let excess = (du.abs() - w.max_increment).max(0.0);
            terms.increment += w.increment * inc_norm * du * du;
            terms.increment_bound += w.increment_bound * inc_norm * excess * excess;
            let g = 2.0 * w.increment * inc_norm * du + 2.0 * w.increment_bound * inc_norm * excess * du.signum();
            g_u[i * m + c] += g as f32;
            g_u[(i - 1) * m + c] -= g as f32;
        }
    }
    terms
}

/// Optimises one segment. `progress(iteration, cost)` returns false to cancel. With an
/// `actuator`, the decision is the commanded pressure and the latent model is driven by the
/// measured pressure the actuator model predicts (smooth limits while optimising, exact
/// ones for the result); the increment terms apply to the commands, which the rig streams.
pub fn optimise_segment(
    rollout: &mut Rollout<f32>,
    settings: &ControlSettings,
    segment: &Segment,
    latent_std: f32,
    actuator: Option<&ActuatorModel>,
    progress: &mut dyn FnMut(usize, f64) -> bool,
) -> Result<SegmentResult, ControlError> {
    let t_len = settings.horizon;
    let l = rollout.dynamics().latent_dim;
    let m = segment.u0.len();
    let o = &settings.optimiser;
    let u_max = o.u_max;
    let dt = rollout.dynamics().dt;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(o.seed);
    let normal = Normal::new(0.0, 1.0).map_err(|_| ControlError::Invalid {
        field: "optimiser.init_noise".into(),
        why: "bad".into(),
    })?;
    // Raw parameters for u_1..u_{T-1}; u_0 fixed.
    let raw: Vec<f64> = (1..t_len)
        .flat_map(|_| segment.u0.iter().map(|&u| logit(u as f64, u_max)).collect::<Vec<_>>())
        .map(|r| r + o.init_noise * normal.sample(&mut rng))
        .collect();
    let mut adam = BoundedAdam::new(raw, u_max);
    let mut u = vec![0.0f32; t_len * m];
    u[..m].copy_from_slice(&segment.u0);
    let mut g_s = vec![0.0f32; t_len * 2 * l];
    let mut g_u = vec![0.0f32; t_len * m];
    let mut g_dyn = vec![0.0f32; t_len * m];
    let mut g_cmd = vec![0.0f32; t_len * m];
    let mut history = Vec::with_capacity(o.iterations);
    let mut terms = CostTerms::default();
    for it in 0..=o.iterations {
        adam.pressures(&mut u[m..]);
        let driven = actuator.map(|a| drive(a, &u, &segment.measured0, true));
        let inputs: &[f32] = driven.as_ref().map_or(&u, |d| &d.measured);
        let states = rollout.forward(&segment.start, inputs);
        terms = cost_and_gradient(
            settings,
            segment.targets,
            latent_std,
            dt,
            states,
            &u,
            m,
            &mut g_s,
            &mut g_u,
        );
        let total = terms.total();
        if !total.is_finite() {
            return Err(ControlError::Diverged { iteration: it });
        }
        if it == o.iterations {
            break;
        }
        history.push(total);
        if !progress(it, total) {
            return Err(ControlError::Cancelled);
        }
        rollout.backward(&g_s, &mut g_dyn);
        if let (Some(a), Some(d)) = (actuator, &driven) {
            // `g_dyn` is the gradient w.r.t. the measured pressures: carry it to the commands.
            g_cmd.iter_mut().for_each(|v| *v = 0.0);
            adjoint(a, d, &g_dyn, m, &mut g_cmd);
            std::mem::swap(&mut g_dyn, &mut g_cmd);
        }
        let lr = o.learning_rate * o.lr_gamma.powi((it / o.lr_step) as i32);
        adam.step(lr, |k| (g_u[m + k] + g_dyn[m + k]) as f64);
    }
    let measured = actuator.map(|a| drive(a, &u, &segment.measured0, false).measured);
    let states = rollout
        .forward(&segment.start, measured.as_deref().unwrap_or(&u))
        .to_vec();
    Ok(SegmentResult {
        pressures: u,
        measured,
        states,
        cost_history: history,
        terms,
    })
}

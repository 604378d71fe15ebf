//! The optimal control problem: latent targets, waypoints, weights and the paper's presets
//! (Table I of the control paper; values from the authors' published runs).

use serde::{Deserialize, Serialize};

/// A latent target: position and velocity.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LatentTarget {
    /// Latent position `z*` (L).
    pub z: Vec<f32>,
    /// Latent velocity `z_dot*` (L); zero for static targets.
    pub z_dot: Vec<f32>,
}

/// Which waypoint each step tracks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Assignment {
    /// The next waypoint at or after the step.
    Next,
    /// The closest waypoint (ties to the earlier one).
    Closest,
}

/// Cost weights. Velocity errors enter scaled by `dt` (as in training), all errors divided by
/// the model's latent standard deviation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Weights {
    /// Path position error `w_Q`.
    pub path: f64,
    /// Path velocity error `w_dQ`.
    pub path_velocity: f64,
    /// Waypoint-exact position error `w_Qk`.
    pub waypoint: f64,
    /// Waypoint-exact velocity error `w_dQk`.
    pub waypoint_velocity: f64,
    /// Terminal position error `w_Qf`.
    pub terminal: f64,
    /// Terminal velocity error `w_dQf`.
    pub terminal_velocity: f64,
    /// Control increment `w_R`.
    pub increment: f64,
    /// Increment-bound penalty `w_du`.
    pub increment_bound: f64,
    /// Increment bound `du_max`, in bar per step.
    pub max_increment: f64,
}

/// Adam with StepLR on `u = u_max sigmoid(raw)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimiserSettings {
    /// Adam iterations.
    pub iterations: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// StepLR: decay every this many iterations.
    pub lr_step: usize,
    /// StepLR factor.
    pub lr_gamma: f64,
    /// Upper pressure bound `u_max` in `u = u_max sigmoid(raw)`, in bar.
    pub u_max: f64,
    /// Std of the noise added to the initial raw controls.
    pub init_noise: f64,
    /// Seed of that noise.
    pub seed: u64,
}

/// A complete problem setup (everything but the targets and the model).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlSettings {
    /// Preset name.
    pub name: String,
    /// Horizon `T` (steps, 50 Hz).
    pub horizon: usize,
    /// Number of waypoints `K` of one segment (2 for setpoints).
    pub waypoints: usize,
    /// Waypoint assignment.
    pub assignment: Assignment,
    /// Dynamic plans: the path keeps tracking each waypoint for this many steps after it is
    /// due before it moves on (0, the paper's cost, unless planned through an actuator
    /// model: [`ControlSettings::through_actuator`]).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub path_delay_steps: usize,
    /// Weights of the cost terms.
    pub weights: Weights,
    /// Adam, its learning-rate schedule and the pressure bound.
    pub optimiser: OptimiserSettings,
    /// Setpoint presets: targets are chained segments, each `horizon` long, ending at rest.
    pub setpoint: bool,
    /// Dynamic plans: the state index (`0..horizon`) at which each waypoint of the segment
    /// (rest, the targets in order, rest) is due, strictly increasing from 0 to
    /// `horizon - 1`. `None` spaces them evenly ([`waypoint_steps`]), as the paper does.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub waypoint_steps: Option<Vec<usize>>,
}

/// How long a plan through an actuator model keeps tracking a waypoint after its time,
/// steps (0.1 s; [`ControlSettings::through_actuator`] says why).
pub const ACTUATOR_PATH_DELAY_STEPS: usize = 5;

/// The paper's six presets.
pub const CONTROL_PRESETS: [&str; 6] = [
    "setpoint_normal",
    "setpoint_extrapolated",
    "dynamic_normal",
    "dynamic_fast",
    "upswing",
    "long",
];

/// One row of the presets (the control paper's Table I and the authors' settings).
struct PresetRow {
    names: &'static [&'static str],
    horizon: usize,
    waypoints: usize,
    /// path, path velocity, waypoint, waypoint velocity, terminal velocity, increment,
    /// max increment (bar per step), increment bound.
    weights: [f64; 8],
    iterations: usize,
    /// StepLR: the learning rate falls tenfold every this many iterations.
    lr_step: usize,
    setpoint: bool,
}

const PRESET_TABLE: [PresetRow; 5] = [
    PresetRow {
        names: &["setpoint_normal", "setpoint_extrapolated"],
        horizon: 100,
        waypoints: 2,
        weights: [1.0, 0.1, 0.0, 0.0, 0.0, 1e2, 0.02, 1e3],
        iterations: 300,
        lr_step: 500,
        setpoint: true,
    },
    PresetRow {
        names: &["dynamic_normal"],
        horizon: 200,
        waypoints: 8,
        weights: [1.0, 0.0, 0.0, 0.0, 0.1, 1e2, 0.02, 1e3],
        iterations: 300,
        lr_step: 500,
        setpoint: false,
    },
    PresetRow {
        names: &["dynamic_fast"],
        horizon: 150,
        waypoints: 8,
        weights: [1.0, 0.0, 0.0, 0.0, 0.1, 1e2, 0.03, 1e3],
        iterations: 300,
        lr_step: 500,
        setpoint: false,
    },
    PresetRow {
        names: &["upswing"],
        horizon: 150,
        waypoints: 3,
        weights: [0.0, 0.0, 1.0, 0.1, 0.0, 1e3, 0.02, 1e4],
        iterations: 500,
        lr_step: 400,
        setpoint: false,
    },
    PresetRow {
        names: &["long"],
        horizon: 1000,
        waypoints: 22,
        weights: [1.0, 0.0, 0.0, 0.0, 0.1, 1e2, 0.04, 1e3],
        iterations: 200,
        lr_step: 500,
        setpoint: false,
    },
];

impl ControlSettings {
    /// One of [`CONTROL_PRESETS`] at the twin's 50 Hz ([`super::DT`]).
    pub fn preset(name: &str) -> Result<Self, super::ControlError> {
        Self::preset_at(name, super::DT)
    }

    /// One of [`CONTROL_PRESETS`] for a model of step `dt` (s): the paper's settings are
    /// written at 50 Hz, and what is a duration or a rate in them stays one: the horizon
    /// (2 s for a setpoint) and the path delay through a controller keep their seconds, the
    /// largest increment per step its bar per second. Iterations and weights are unchanged.
    pub fn preset_at(name: &str, dt: f64) -> Result<Self, super::ControlError> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(super::ControlError::Invalid {
                field: "dt".into(),
                why: format!("{dt} s must be > 0"),
            });
        }
        let mut s = Self::preset_table(name)?;
        let r = super::DT / dt;
        s.horizon = ((s.horizon as f64 * r).round() as usize).max(2);
        s.weights.max_increment /= r;
        Ok(s)
    }

    fn preset_table(name: &str) -> Result<Self, super::ControlError> {
        let Some(row) = PRESET_TABLE.iter().find(|r| r.names.contains(&name)) else {
            return Err(super::ControlError::Invalid {
                field: "preset".into(),
                why: format!("unknown preset `{name}`; presets are: {}", CONTROL_PRESETS.join(", ")),
            });
        };
        let [
            path,
            path_velocity,
            waypoint,
            waypoint_velocity,
            terminal_velocity,
            increment,
            max_increment,
            increment_bound,
        ] = row.weights;
        Ok(Self {
            name: name.into(),
            horizon: row.horizon,
            waypoints: row.waypoints,
            assignment: Assignment::Next,
            path_delay_steps: 0,
            weights: Weights {
                path,
                path_velocity,
                waypoint,
                waypoint_velocity,
                terminal: 0.0,
                terminal_velocity,
                increment,
                increment_bound,
                max_increment,
            },
            optimiser: OptimiserSettings {
                iterations: row.iterations,
                learning_rate: 0.1,
                lr_step: row.lr_step,
                lr_gamma: 0.1,
                u_max: 0.9,
                init_noise: 0.01,
                seed: 0,
            },
            setpoint: row.setpoint,
            waypoint_steps: None,
        })
    }

    /// Checks every field.
    pub fn validate(&self, rig_max_pressure: f64) -> Result<(), super::ControlError> {
        let w = &self.weights;
        for (name, v) in [
            ("weights.path", w.path),
            ("weights.path_velocity", w.path_velocity),
            ("weights.waypoint", w.waypoint),
            ("weights.waypoint_velocity", w.waypoint_velocity),
            ("weights.terminal", w.terminal),
            ("weights.terminal_velocity", w.terminal_velocity),
            ("weights.increment", w.increment),
            ("weights.increment_bound", w.increment_bound),
            ("weights.max_increment", w.max_increment),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return invalid(name, format!("{v} must be a finite number >= 0"));
            }
        }
        self.validate_horizon()?;
        self.optimiser.validate(rig_max_pressure)
    }

    /// Horizon, waypoint count and the user's waypoint times.
    fn validate_horizon(&self) -> Result<(), super::ControlError> {
        if self.horizon < 2 {
            return invalid("horizon", format!("{} must be at least 2", self.horizon));
        }
        if self.path_delay_steps >= self.horizon {
            let why = format!(
                "{} steps must be less than the horizon ({})",
                self.path_delay_steps, self.horizon
            );
            return invalid("path_delay_steps", why);
        }
        if self.waypoints < 2 || self.waypoints > self.horizon {
            let why = format!("{} must be in 2..={} (the horizon)", self.waypoints, self.horizon);
            return invalid("waypoints", why);
        }
        let Some(steps) = &self.waypoint_steps else {
            return Ok(());
        };
        if self.setpoint {
            return invalid(
                "waypoint_steps",
                "setpoint plans hold each target for the horizon; waypoint times apply to dynamic plans".into(),
            );
        }
        let increasing = steps.windows(2).all(|w| w[0] < w[1]);
        if steps.len() < 2 || steps[0] != 0 || steps[steps.len() - 1] != self.horizon - 1 || !increasing {
            let why = format!(
                "{steps:?} must increase strictly from 0 to {} (the last state of the horizon)",
                self.horizon - 1
            );
            return invalid("waypoint_steps", why);
        }
        Ok(())
    }
}

impl OptimiserSettings {
    /// The pressure bound within the rig's limit, a positive learning rate and StepLR, a
    /// non-negative initial noise.
    fn validate(&self, rig_max_pressure: f64) -> Result<(), super::ControlError> {
        if !(self.u_max.is_finite() && self.u_max > 0.0 && self.u_max <= rig_max_pressure) {
            let why = format!(
                "{} bar must be in (0, {rig_max_pressure}] (the rig's limit)",
                self.u_max
            );
            return invalid("optimiser.u_max", why);
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return invalid("optimiser.learning_rate", format!("{} must be > 0", self.learning_rate));
        }
        if !(self.lr_gamma.is_finite() && self.lr_gamma > 0.0) || self.lr_step == 0 {
            return invalid(
                "optimiser.lr_step",
                "StepLR needs a step > 0 and a finite gamma > 0".into(),
            );
        }
        if !(self.init_noise.is_finite() && self.init_noise >= 0.0) {
            return invalid("optimiser.init_noise", format!("{} must be >= 0", self.init_noise));
        }
        Ok(())
    }
}

fn is_zero(v: &usize) -> bool {
    *v == 0
}

fn invalid(field: &str, why: String) -> Result<(), super::ControlError> {
    Err(super::ControlError::Invalid {
        field: field.into(),
        why,
    })
}

impl ControlSettings {
    /// The settings for a plan optimised through an actuator model: a dynamic plan's path
    /// keeps tracking each waypoint for [`ACTUATOR_PATH_DELAY_STEPS`] after its time. Why:
    /// the paper's path cost pulls each state towards the next waypoint as soon as the
    /// previous one is due, so the model's optimal path leaves every waypoint a few steps
    /// early. Without an actuator model the pressure controller's lag (on the twin 20 ms dead
    /// time and an 80 ms time constant: 5 steps) delays the run by about as much, and the
    /// paper's numbers are measured with that delay. A plan through the controller runs as
    /// planned and showed the bias (on the twin its executed frames matched the targets best
    /// 4-5 steps before the waypoint times, and image MSE doubled); delaying the path's
    /// assignment by the same 5 steps restores the timing. Setpoint plans and waypoint-exact
    /// plans (path weight 0: upswing) are unchanged.
    pub fn through_actuator(self) -> Self {
        self.through_actuator_at(super::DT)
    }

    /// [`Self::through_actuator`] for a model of step `dt`: the delay keeps its 0.1 s.
    pub fn through_actuator_at(mut self, dt: f64) -> Self {
        if !self.setpoint && self.weights.path > 0.0 {
            let steps = ACTUATOR_PATH_DELAY_STEPS as f64 * super::DT / dt;
            self.path_delay_steps = (steps.round() as usize).min(self.horizon.saturating_sub(1));
        }
        self
    }

    /// How many steps a plan of these settings for `targets` targets has: a setpoint plan
    /// holds each target and then rest for one horizon each, a dynamic plan is one horizon.
    /// Known before optimising, so a plan too long for the rig is refused first.
    pub fn plan_steps(&self, targets: usize) -> usize {
        if self.setpoint {
            (targets + 1) * self.horizon
        } else {
            self.horizon
        }
    }

    /// These settings for a plan with or without an actuator model: through one, the path
    /// delay of [`Self::through_actuator`]; the one place every planner (CLI, evaluation,
    /// page) decides it, for a model of step `dt` (s).
    pub fn for_actuator(self, has_actuator: bool, dt: f64) -> Self {
        if has_actuator {
            self.through_actuator_at(dt)
        } else {
            self
        }
    }

    /// The state indices at which the path moves on from each waypoint: the waypoint steps
    /// delayed by [`Self::path_delay_steps`] (within the horizon).
    pub fn path_steps(&self, steps: &[usize]) -> Vec<usize> {
        steps
            .iter()
            .map(|&s| (s + self.path_delay_steps).min(self.horizon - 1))
            .collect()
    }

    /// The state indices of `k` waypoints: the user's [`Self::waypoint_steps`] when they are
    /// `k`, else evenly spaced.
    pub fn steps_of_waypoints(&self, k: usize) -> Vec<usize> {
        match &self.waypoint_steps {
            Some(s) if s.len() == k => s.clone(),
            _ => waypoint_steps(k, self.horizon),
        }
    }
}

/// State indices (0-based over states `1..T`) of `k` waypoints over a horizon `t`:
/// `round(j (T - 1) / (K - 1))`.
pub fn waypoint_steps(k: usize, t: usize) -> Vec<usize> {
    (0..k)
        .map(|j| ((j as f64) * (t - 1) as f64 / (k - 1).max(1) as f64).round() as usize)
        .collect()
}

/// For each state index `0..t`, the waypoint it tracks.
pub fn assign(steps: &[usize], t: usize, how: Assignment) -> Vec<usize> {
    (0..t)
        .map(|i| match how {
            Assignment::Next => steps.iter().position(|&s| s >= i).unwrap_or(steps.len() - 1),
            Assignment::Closest => {
                let mut best = 0;
                for (k, &s) in steps.iter().enumerate() {
                    if i.abs_diff(s) < i.abs_diff(steps[best]) {
                        best = k;
                    }
                }
                best
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::DT;

    #[test]
    fn presets_keep_their_seconds_and_rates_at_another_step() {
        for name in CONTROL_PRESETS {
            let twin = ControlSettings::preset(name).unwrap();
            let ral = ControlSettings::preset_at(name, 1.0 / 60.0).unwrap();
            // Durations: T dt in s; rates: bar per step / dt in bar/s.
            assert!(
                (ral.horizon as f64 / 60.0 - twin.horizon as f64 * DT).abs() < 0.5 / 60.0,
                "{name}"
            );
            assert!(
                (ral.weights.max_increment * 60.0 - twin.weights.max_increment / DT).abs() < 1e-9,
                "{name}"
            );
            assert_eq!(
                (ral.optimiser.iterations, ral.waypoints),
                (twin.optimiser.iterations, twin.waypoints)
            );
            ral.validate(2.0).unwrap();
            let delayed = ral.clone().for_actuator(true, 1.0 / 60.0);
            if delayed.path_delay_steps > 0 {
                assert_eq!(delayed.path_delay_steps, 6, "{name}: 0.1 s at 60 Hz");
            }
        }
        assert!(ControlSettings::preset_at("long", 0.0).is_err());
    }

    #[test]
    fn waypoints_span_the_horizon_and_assignment_follows_the_paper() {
        assert_eq!(waypoint_steps(3, 101), vec![0, 50, 100]);
        assert_eq!(waypoint_steps(8, 200), vec![0, 28, 57, 85, 114, 142, 171, 199]);
        let steps = waypoint_steps(3, 11);
        assert_eq!(
            assign(&steps, 11, Assignment::Next),
            vec![0, 1, 1, 1, 1, 1, 2, 2, 2, 2, 2]
        );
        assert_eq!(
            assign(&steps, 11, Assignment::Closest),
            vec![0, 0, 0, 1, 1, 1, 1, 1, 2, 2, 2]
        );
        for name in CONTROL_PRESETS {
            let s = ControlSettings::preset(name).unwrap();
            s.validate(2.0).unwrap();
        }
        assert!(ControlSettings::preset("wobble").is_err());
    }

    #[test]
    fn through_an_actuator_only_path_tracking_plans_delay_their_assignment() {
        for name in CONTROL_PRESETS {
            let s = ControlSettings::preset(name).unwrap();
            let a = s.clone().for_actuator(true, DT);
            assert_eq!(
                s.clone().for_actuator(false, DT),
                s,
                "{name}: without an actuator nothing changes"
            );
            // Path-tracking dynamic presets: dynamic_normal, dynamic_fast, long (Table I).
            let path_tracking = matches!(name, "dynamic_normal" | "dynamic_fast" | "long");
            let want = if path_tracking { ACTUATOR_PATH_DELAY_STEPS } else { 0 };
            assert_eq!(a.path_delay_steps, want, "{name}");
            assert_eq!(
                ControlSettings {
                    path_delay_steps: 0,
                    ..a.clone()
                },
                s,
                "{name}: nothing else changes"
            );
            // The delayed path steps stay inside the horizon.
            let steps = waypoint_steps(s.waypoints, s.horizon);
            let delayed = a.path_steps(&steps);
            assert_eq!(delayed[0], want.min(s.horizon - 1));
            assert_eq!(*delayed.last().unwrap(), s.horizon - 1);
        }
        // Assignment through the delayed steps: each waypoint is tracked 2 steps longer.
        let s = ControlSettings {
            path_delay_steps: 2,
            horizon: 9,
            ..ControlSettings::preset("dynamic_normal").unwrap()
        };
        let steps = vec![0, 4, 8];
        assert_eq!(s.path_steps(&steps), vec![2, 6, 8]);
        assert_eq!(
            assign(&s.path_steps(&steps), 9, Assignment::Next),
            vec![0, 0, 0, 1, 1, 1, 1, 2, 2]
        );
        // A delay as long as the horizon is refused by name.
        let long = ControlSettings {
            path_delay_steps: 200,
            ..ControlSettings::preset("dynamic_normal").unwrap()
        };
        let err = long.validate(2.0).unwrap_err().to_string();
        assert!(
            err.contains("path_delay_steps") && err.contains("horizon (200)"),
            "{err}"
        );
    }
}

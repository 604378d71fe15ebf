//! Driving a latent model through the actuator model, for planning: the optimiser's
//! decision is the commanded pressure, the model sees the predicted measured pressure.
//! [`drive`] runs the controller over a plan (with smooth rate limits and saturation while
//! optimising, so the gradient is useful where the exact limits are flat; with the exact
//! ones for the final plan), and [`adjoint`] carries the gradient with respect to the
//! measured pressures back to the commands (checked against finite differences).
//!
//! Indexing follows the recordings: row `k` of a plan is the command sent after state `k`,
//! `p_k = F(p_{k-1}, c_{k-d})` with `d` the dead time (at least 1 for a real controller:
//! the sampling); row 0 and the commands before it are the fixed first command, `p_0` the
//! measured pressure at the start. With the identity (`d = 0`, no lag) `p = c`, so a plan
//! through it is the plan without an actuator model.

use super::{ActuatorModel, ChannelModel, SUBSTEPS};

/// How sharp the smooth limits are: a soft clamp at `h` deviates from the exact one by at
/// most `ln 2 / SHARPNESS` of `h`, and only near the corner.
pub const SHARPNESS: f64 = 20.0;
/// Width of the smooth saturation corner, bar.
const SATURATION_WIDTH: f64 = 0.01;

/// Beyond this argument a softplus is its asymptote and a sigmoid 0 or 1 to within
/// `exp(-15)` = 3e-7: most substeps are far inside or far beyond a limit, and skipping the
/// exponentials there is most of the actuator model's cost in planning.
const FAR: f64 = 15.0;

fn softplus(x: f64) -> f64 {
    if x > FAR {
        x
    } else if x < -FAR {
        0.0
    } else {
        x.exp().ln_1p()
    }
}

fn sigmoid(x: f64) -> f64 {
    if x > FAR {
        1.0
    } else if x < -FAR {
        0.0
    } else {
        1.0 / (1.0 + (-x).exp())
    }
}

/// A channel's constants for one step length, computed once per plan pass (not per step).
#[derive(Clone, Copy, Debug)]
struct Prepared {
    gain: f64,
    up: f64,
    down: f64,
    ku: f64,
    kd: f64,
    max: Option<f64>,
}

impl Prepared {
    fn new(ch: &ChannelModel, dt: f64) -> Self {
        let h = dt / SUBSTEPS as f64;
        let (up, down) = (ch.rise_rate * h, ch.fall_rate * h);
        Self {
            gain: 1.0 - (-h / ch.time_constant).exp(),
            up,
            down,
            ku: SHARPNESS / up,
            kd: SHARPNESS / down,
            max: ch.max_pressure,
        }
    }

    /// `x` clamped smoothly to `[-down, up]`, and its derivative.
    fn soft_clamp(&self, x: f64) -> (f64, f64) {
        let (a, b) = (self.ku * (x - self.up), self.kd * (-self.down - x));
        let v = x - softplus(a) / self.ku + softplus(b) / self.kd;
        (v, 1.0 - sigmoid(a) - sigmoid(b))
    }

    /// One smooth step: the chamber after it, and its derivatives with respect to the
    /// chamber before and to the command.
    fn step(&self, chamber: f64, command: f64) -> (f64, f64, f64) {
        let (target, dtarget) = match self.max {
            Some(max) => soft_min(command, max),
            None => (command, 1.0),
        };
        let (mut c, mut dc_dc0, mut dc_dt) = (chamber, 1.0, 0.0);
        for _ in 0..SUBSTEPS {
            let (change, s) = self.soft_clamp(self.gain * (target - c));
            c += change;
            // d c'/d c = 1 - gain s, d c'/d target = gain s.
            let keep = 1.0 - self.gain * s;
            dc_dc0 *= keep;
            dc_dt = dc_dt * keep + self.gain * s;
        }
        (c, dc_dc0, dc_dt * dtarget)
    }
}

/// `x` with a smooth upper bound at `max`, and its derivative.
fn soft_min(x: f64, max: f64) -> (f64, f64) {
    let k = SHARPNESS / SATURATION_WIDTH;
    (x - softplus(k * (x - max)) / k, 1.0 - sigmoid(k * (x - max)))
}

impl ChannelModel {
    /// One smooth step: the chamber after `dt`, and its derivatives with respect to the
    /// chamber before and to the command.
    pub fn step_smooth(&self, chamber: f64, command: f64, dt: f64) -> (f64, f64, f64) {
        Prepared::new(self, dt).step(chamber, command)
    }
}

/// The measured pressures of a plan and, when smooth, the derivatives its adjoint needs.
#[derive(Clone, Debug, Default)]
pub struct Driven {
    /// Predicted measured pressures `p_0..p_{T-1}`, `(T, m)` row-major, bar.
    pub measured: Vec<f32>,
    /// `dp_k / dp_{k-1}` per step and channel.
    pub d_prev: Vec<f64>,
    /// `dp_k / dc_{k-d}` per step and channel.
    pub d_command: Vec<f64>,
}

/// Runs the controller over `commands` (`(T, m)`, bar) from the measured pressure `start`
/// (`m` values); `smooth` uses the smooth limits and records the derivatives.
pub fn drive(model: &ActuatorModel, commands: &[f32], start: &[f32], smooth: bool) -> Driven {
    let c64: Vec<f64> = commands.iter().map(|&v| v as f64).collect();
    let s64: Vec<f64> = start.iter().map(|&v| v as f64).collect();
    let (measured, d_prev, d_command) = drive_f64(model, &c64, &s64, smooth);
    Driven {
        measured: measured.iter().map(|&v| v as f32).collect(),
        d_prev,
        d_command,
    }
}

/// [`drive`] in f64 throughout: measured pressures and the two derivative arrays.
pub fn drive_f64(
    model: &ActuatorModel,
    commands: &[f64],
    start: &[f64],
    smooth: bool,
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let m = start.len();
    let t_len = commands.len() / m.max(1);
    let mut out = Driven {
        measured: Vec::new(),
        d_prev: if smooth { vec![0.0; t_len * m] } else { Vec::new() },
        d_command: if smooth { vec![0.0; t_len * m] } else { Vec::new() },
    };
    let mut measured = vec![0.0f64; t_len * m];
    for (c, ch) in model.channels.iter().enumerate().take(m) {
        let prepared = Prepared::new(ch, model.dt);
        let mut chamber = start[c] - ch.offset;
        measured[c] = start[c];
        for k in 1..t_len {
            let j = k.saturating_sub(ch.dead_time_steps);
            let u = commands[j * m + c];
            if smooth {
                let (next, a, b) = prepared.step(chamber, u);
                chamber = next;
                out.d_prev[k * m + c] = a;
                out.d_command[k * m + c] = if k >= ch.dead_time_steps { b } else { 0.0 };
            } else {
                chamber = ch.step(chamber, u, model.dt);
            }
            measured[k * m + c] = chamber + ch.offset;
        }
    }
    (measured, out.d_prev, out.d_command)
}

/// Adds to `g_commands` the gradient of a loss whose gradient with respect to the measured
/// pressures is `g_measured` (both `(T, m)`), through the smooth pass `driven`. Row 0 of the
/// commands is fixed and gets nothing.
pub fn adjoint(model: &ActuatorModel, driven: &Driven, g_measured: &[f32], m: usize, g_commands: &mut [f32]) {
    let t_len = g_measured.len() / m.max(1);
    for (c, ch) in model.channels.iter().enumerate().take(m) {
        let d = ch.dead_time_steps;
        // lambda_k = dL/dp_k, all paths: directly and through p_{k+1}.
        let mut lambda = 0.0f64;
        for k in (1..t_len).rev() {
            let next = if k + 1 < t_len {
                driven.d_prev[(k + 1) * m + c]
            } else {
                0.0
            };
            lambda = g_measured[k * m + c] as f64 + next * lambda;
            if k >= d && k - d >= 1 {
                g_commands[(k - d) * m + c] += (driven.d_command[k * m + c] * lambda) as f32;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::actuator::ActuatorModel;

    fn model() -> ActuatorModel {
        let mut a = ActuatorModel::ideal(4, 0.02);
        a.channels = vec![
            ChannelModel {
                dead_time_steps: 0,
                time_constant: 0.08,
                rise_rate: 1.5,
                fall_rate: 1.5,
                max_pressure: None,
                offset: 0.001,
            },
            ChannelModel {
                dead_time_steps: 2,
                time_constant: 0.12,
                rise_rate: 1.0,
                fall_rate: 0.7,
                max_pressure: Some(0.5),
                offset: 0.0,
            },
            ChannelModel {
                dead_time_steps: 1,
                time_constant: 0.05,
                rise_rate: 3.0,
                fall_rate: 2.0,
                max_pressure: None,
                offset: -0.002,
            },
            ChannelModel {
                dead_time_steps: 0,
                time_constant: 0.2,
                rise_rate: 0.5,
                fall_rate: 0.5,
                max_pressure: Some(0.6),
                offset: 0.0,
            },
        ];
        a
    }

    fn commands(t_len: usize) -> Vec<f32> {
        (0..t_len * 4)
            .map(|i| (0.35 + 0.3 * ((i as f32) * 0.37).sin()).max(0.0))
            .collect()
    }

    #[test]
    fn the_adjoint_matches_finite_differences_for_every_channel() {
        let a = model();
        let t_len = 40;
        let cmd = commands(t_len);
        let start = [0.05f32, 0.0, 0.2, 0.1];
        let w: Vec<f32> = (0..t_len * 4).map(|i| ((i * 7919) % 13) as f32 / 13.0 - 0.4).collect();
        let s64: Vec<f64> = start.iter().map(|&v| v as f64).collect();
        let loss = |c: &[f64]| -> f64 {
            let (p, _, _) = drive_f64(&a, c, &s64, true);
            p.iter().zip(&w).map(|(p, w)| p * (*w as f64)).sum()
        };
        let driven = drive(&a, &cmd, &start, true);
        let mut g = vec![0.0f32; cmd.len()];
        adjoint(&a, &driven, &w, 4, &mut g);
        // Central differences in f64, steps of 1e-6 bar (the smooth corners are ~1e-4 wide).
        let c64: Vec<f64> = cmd.iter().map(|&v| v as f64).collect();
        let h = 1e-6;
        let mut worst = 0.0f64;
        for i in 0..cmd.len() {
            let (mut up, mut dn) = (c64.clone(), c64.clone());
            up[i] += h;
            dn[i] -= h;
            let fd = (loss(&up) - loss(&dn)) / (2.0 * h);
            let err = (fd - g[i] as f64).abs() / (1.0 + fd.abs());
            worst = worst.max(err);
            assert!(
                err < 1e-4,
                "command {i} (step {}, p{}): adjoint {} vs finite differences {fd}",
                i / 4,
                i % 4 + 1,
                g[i]
            );
        }
        assert!(g[..4].iter().all(|v| *v == 0.0), "row 0 is fixed");
        assert!(g.iter().any(|v| v.abs() > 1e-3), "a gradient that is not zero");
    }

    #[test]
    fn the_smooth_pass_stays_close_to_the_exact_one() {
        let a = model();
        let cmd = commands(200);
        let start = [0.0f32; 4];
        let (s, e) = (drive(&a, &cmd, &start, true), drive(&a, &cmd, &start, false));
        let worst = s
            .measured
            .iter()
            .zip(&e.measured)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        // ln 2 / 20 of a 3 mbar substep limit per substep, and the 10 mbar saturation corner.
        assert!(worst < 0.01, "smooth and exact differ by {worst} bar");
    }
}

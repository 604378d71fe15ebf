//! Adam on box-bounded pressures: the decision variables of the planner and of the
//! closed-loop tracker are raw values with `u = u_max sigmoid(raw)` (the control paper's
//! parameterisation, so every pressure stays in `(0, u_max)`), updated by Adam with
//! PyTorch's defaults (beta 0.9 and 0.999, epsilon 1e-8). Hand-written rather than burn's
//! optimiser because the gradient comes from the hand-written adjoint as plain slices.

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

/// `1 / (1 + e^-x)`.
pub fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// The raw value of pressure `u` in `(0, u_max)`, clamped 1e-3 inside the box so that a
/// pressure at a bound keeps a usable gradient.
pub fn logit(u: f64, u_max: f64) -> f64 {
    let p = (u / u_max).clamp(1e-3, 1.0 - 1e-3);
    (p / (1.0 - p)).ln()
}

/// Raw parameters and Adam's moments.
#[derive(Clone, Debug)]
pub struct BoundedAdam {
    raw: Vec<f64>,
    m1: Vec<f64>,
    m2: Vec<f64>,
    u_max: f64,
    steps: i32,
}

impl BoundedAdam {
    /// Starts from raw values (e.g. [`logit`] of an initial guess, plus noise).
    pub fn new(raw: Vec<f64>, u_max: f64) -> Self {
        let n = raw.len();
        Self {
            raw,
            m1: vec![0.0; n],
            m2: vec![0.0; n],
            u_max,
            steps: 0,
        }
    }

    /// Writes the pressures `u_max sigmoid(raw)` into `out` (one per parameter).
    pub fn pressures(&self, out: &mut [f32]) {
        for (o, r) in out.iter_mut().zip(&self.raw) {
            *o = (self.u_max * sigmoid(*r)) as f32;
        }
    }

    /// One Adam step at learning rate `lr`; `grad(k)` is the cost's gradient with respect to
    /// pressure `k` (carried through the sigmoid here).
    pub fn step(&mut self, lr: f64, grad: impl Fn(usize) -> f64) {
        self.steps += 1;
        let (c1, c2) = (1.0 - BETA1.powi(self.steps), 1.0 - BETA2.powi(self.steps));
        for (k, r) in self.raw.iter_mut().enumerate() {
            let s = sigmoid(*r);
            let g = grad(k) * self.u_max * s * (1.0 - s);
            self.m1[k] = BETA1 * self.m1[k] + (1.0 - BETA1) * g;
            self.m2[k] = BETA2 * self.m2[k] + (1.0 - BETA2) * g * g;
            *r -= lr * (self.m1[k] / c1) / ((self.m2[k] / c2).sqrt() + EPS);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pressures_stay_in_the_box_and_logit_inverts_sigmoid() {
        for u in [0.1, 0.45, 0.8] {
            let mut out = [0.0f32];
            BoundedAdam::new(vec![logit(u, 0.9)], 0.9).pressures(&mut out);
            assert!((out[0] as f64 - u).abs() < 1e-6, "{u} -> {}", out[0]);
        }
        let mut out = [0.0f32];
        BoundedAdam::new(vec![logit(5.0, 0.9)], 0.9).pressures(&mut out);
        assert!(out[0] < 0.9 && out[0] > 0.89);
    }

    #[test]
    fn adam_minimises_a_quadratic_in_pressure_space() {
        // Cost (u - 0.3)^2 with u in (0, 0.9): Adam on the raw value reaches u = 0.3.
        let mut opt = BoundedAdam::new(vec![logit(0.8, 0.9)], 0.9);
        let mut u = [0.0f32];
        for _ in 0..2000 {
            opt.pressures(&mut u);
            let g = 2.0 * (u[0] as f64 - 0.3);
            opt.step(0.01, |_| g);
        }
        opt.pressures(&mut u);
        assert!((u[0] - 0.3).abs() < 1e-3, "{}", u[0]);
    }

    #[test]
    fn first_step_moves_each_raw_value_by_the_learning_rate() {
        // Adam's bias-corrected first step is lr * sign(g) (up to epsilon).
        let mut opt = BoundedAdam::new(vec![0.0, 0.0], 0.9);
        opt.step(0.05, |k| if k == 0 { 3.0 } else { -0.001 });
        assert!(
            (opt.raw[0] + 0.05).abs() < 1e-6 && (opt.raw[1] - 0.05).abs() < 1e-4,
            "{:?}",
            opt.raw
        );
    }
}

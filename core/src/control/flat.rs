//! The trained dynamics as plain arrays, with a hand-derived adjoint.
//!
//! Optimising a plan means thousands of rollouts of tiny tensors; through an autodiff graph
//! the cost is all per-operation overhead. Here the dynamics' weights are exported once to
//! flat arrays, a rollout is a few small loops per step, and the gradient of any cost of the
//! states is the exact vector-Jacobian product (adjoint) of the rollout, run backwards over a
//! tape preallocated for the horizon: no allocation in the inner loop.
//!
//! Generic over the float type: `f32` for planning, `f64` for finite-difference tests.

use burn::prelude::*;
use num_traits::Float;

use crate::model::config::{Activation, Integrator};
use crate::model::dynamics::{Dynamics, InputMapModule};
use crate::model::layers::Mlp;
use crate::model::{LatentModel, ModelError};

/// A float type for the flat dynamics.
pub trait Real: Float + Default + std::fmt::Debug + Send + Sync + 'static {
    /// The error function.
    fn erf(self) -> Self;
    /// Conversion from f64.
    fn of(v: f64) -> Self;
}

impl Real for f32 {
    fn erf(self) -> Self {
        libm::erff(self)
    }
    fn of(v: f64) -> Self {
        v as f32
    }
}

impl Real for f64 {
    fn erf(self) -> Self {
        libm::erf(self)
    }
    fn of(v: f64) -> Self {
        v
    }
}

fn act<T: Real>(a: Activation, x: T) -> T {
    match a {
        Activation::LeakyRelu { slope } => {
            if x > T::zero() {
                x
            } else {
                T::of(slope) * x
            }
        }
        Activation::Gelu => T::of(0.5) * x * (T::one() + (x / T::of(std::f64::consts::SQRT_2)).erf()),
        Activation::Relu => x.max(T::zero()),
        Activation::Tanh => x.tanh(),
    }
}

fn act_grad<T: Real>(a: Activation, x: T) -> T {
    match a {
        Activation::LeakyRelu { slope } => {
            if x > T::zero() {
                T::one()
            } else {
                T::of(slope)
            }
        }
        Activation::Gelu => {
            let cdf = T::of(0.5) * (T::one() + (x / T::of(std::f64::consts::SQRT_2)).erf());
            let pdf = (-(x * x) / T::of(2.0)).exp() / T::of((2.0 * std::f64::consts::PI).sqrt());
            cdf + x * pdf
        }
        Activation::Relu => {
            if x > T::zero() {
                T::one()
            } else {
                T::zero()
            }
        }
        Activation::Tanh => T::one() - x.tanh() * x.tanh(),
    }
}

/// A dense layer `y = x W + b`, `W` row-major `(inputs, outputs)`.
#[derive(Clone, Debug)]
pub struct FlatDense<T> {
    /// Input width (columns of the weight).
    pub inputs: usize,
    /// Output width (rows of the weight).
    pub outputs: usize,
    /// `(inputs, outputs)` row-major.
    pub weight: Vec<T>,
    /// `(outputs)`; zeros if the layer has no bias.
    pub bias: Vec<T>,
}

impl<T: Real> FlatDense<T> {
    fn forward(&self, x: &[T], y: &mut [T]) {
        y.copy_from_slice(&self.bias);
        for (i, &xi) in x.iter().enumerate() {
            let row = &self.weight[i * self.outputs..(i + 1) * self.outputs];
            for (yo, w) in y.iter_mut().zip(row) {
                *yo = *yo + xi * *w;
            }
        }
    }

    /// Like [`FlatDense::forward`] on `act(x)`, without materialising `act(x)`.
    fn forward_activated(&self, x: &[T], a: Activation, y: &mut [T]) {
        y.copy_from_slice(&self.bias);
        for (i, &xi) in x.iter().enumerate() {
            let xi = act(a, xi);
            let row = &self.weight[i * self.outputs..(i + 1) * self.outputs];
            for (yo, w) in y.iter_mut().zip(row) {
                *yo = *yo + xi * *w;
            }
        }
    }

    /// `gx = W gy` (the input gradient).
    fn backward(&self, gy: &[T], gx: &mut [T]) {
        for (i, g) in gx.iter_mut().enumerate() {
            let row = &self.weight[i * self.outputs..(i + 1) * self.outputs];
            *g = row.iter().zip(gy).fold(T::zero(), |s, (w, d)| s + *w * *d);
        }
    }
}

/// An MLP with a tape of pre-activations for its backward pass.
#[derive(Clone, Debug)]
pub struct FlatMlp<T> {
    /// Dense layers, input first.
    pub layers: Vec<FlatDense<T>>,
    /// Activation between layers.
    pub activation: Activation,
}

impl<T: Real> FlatMlp<T> {
    /// Size of the tape one forward pass needs (all layer outputs).
    pub fn tape_len(&self) -> usize {
        self.layers.iter().map(|l| l.outputs).sum()
    }

    fn width(&self) -> usize {
        self.layers.iter().map(|l| l.outputs.max(l.inputs)).max().unwrap_or(0)
    }

    /// Forward; `tape` receives every layer's pre-activation; `out` the result.
    fn forward(&self, x: &[T], tape: &mut [T], out: &mut [T]) {
        let mut offset = 0;
        let last = self.layers.len() - 1;
        for (k, layer) in self.layers.iter().enumerate() {
            let (done, rest) = tape.split_at_mut(offset);
            let pre = &mut rest[..layer.outputs];
            if k == 0 {
                layer.forward(x, pre);
            } else {
                // Input: activation of the previous layer's pre-activation.
                let prev_len = self.layers[k - 1].outputs;
                layer.forward_activated(&done[offset - prev_len..offset], self.activation, pre);
            }
            if k == last {
                out.copy_from_slice(pre);
            }
            offset += layer.outputs;
        }
    }

    /// Input gradient `gx` from output gradient `gy`, using the forward tape. `work` needs two
    /// buffers of the MLP's largest width.
    fn backward(&self, tape: &[T], gy: &[T], gx: &mut [T], work: &mut [T]) {
        let w = self.width();
        let (a, b) = work.split_at_mut(w);
        let mut g = &mut a[..];
        let mut h = &mut b[..w];
        let last = self.layers.len() - 1;
        g[..gy.len()].copy_from_slice(gy);
        let mut offset = self.tape_len();
        for k in (0..self.layers.len()).rev() {
            let layer = &self.layers[k];
            offset -= layer.outputs;
            if k < last {
                // Through the activation applied to this layer's pre-activation.
                for (i, gi) in g[..layer.outputs].iter_mut().enumerate() {
                    *gi = *gi * act_grad(self.activation, tape[offset + i]);
                }
            }
            if k == 0 {
                layer.backward(&g[..layer.outputs], gx);
            } else {
                layer.backward(&g[..layer.outputs], &mut h[..layer.inputs]);
                std::mem::swap(&mut g, &mut h);
            }
        }
    }
}

/// The input map `B`.
#[derive(Clone, Debug)]
pub enum FlatInputMap<T> {
    /// An MLP (`control_to_state`).
    Mlp(FlatMlp<T>),
    /// Linear, `B^T` as a dense layer without bias.
    Linear(FlatDense<T>),
}

impl<T: Real> FlatInputMap<T> {
    fn tape_len(&self) -> usize {
        match self {
            Self::Mlp(m) => m.tape_len(),
            Self::Linear(_) => 0,
        }
    }
    fn work_len(&self) -> usize {
        match self {
            Self::Mlp(m) => 2 * m.width(),
            Self::Linear(_) => 0,
        }
    }
    fn forward(&self, u: &[T], tape: &mut [T], out: &mut [T]) {
        match self {
            Self::Mlp(m) => m.forward(u, tape, out),
            Self::Linear(d) => d.forward(u, out),
        }
    }
    fn backward(&self, tape: &[T], gy: &[T], gu: &mut [T], work: &mut [T]) {
        match self {
            Self::Mlp(m) => m.backward(tape, gy, gu, work),
            Self::Linear(d) => d.backward(gy, gu),
        }
    }
}

/// Which dynamics, with its matrices.
#[derive(Clone, Debug)]
pub enum FlatKind<T> {
    /// `s' = K s + B(u)`; `k` row-major `(2L, 2L)`.
    Koopman {
        /// The operator.
        k: Vec<T>,
    },
    /// `z_dot' = f([z, z_dot]) + B(u)`, `z' = z + dt z_dot'`.
    Mlp {
        /// `f([z, z_dot])`, the new velocity before the input force.
        f: FlatMlp<T>,
    },
    /// The oscillator network.
    Oscillator {
        /// Inverse masses `(L)`.
        minv: Vec<T>,
        /// Stiffness row-major `(L, L)`.
        k: Vec<T>,
        /// Damping row-major `(L, L)`.
        d: Vec<T>,
        /// `K z0` `(L)`.
        kz0: Vec<T>,
        /// How the oscillator network is integrated over one step.
        integrator: Integrator,
    },
}

/// Exported dynamics of a trained model.
#[derive(Clone, Debug)]
pub struct FlatDynamics<T> {
    /// Latent size `L`.
    pub latent_dim: usize,
    /// Width of one (delay-stacked) input.
    pub input_width: usize,
    /// Time step, in s.
    pub dt: T,
    /// Time step, in s, at full precision (for plans).
    pub dt_seconds: f64,
    /// Inputs (delay-stacked pressures) to force or state increment.
    pub input_map: FlatInputMap<T>,
    /// The dynamics.
    pub kind: FlatKind<T>,
    /// How fast the model runs against the robot as learned (1): a step moves the state by
    /// `time_scale` of the learned step, `s' = s + r (F(s, u) - s)`, which for small steps is
    /// the same dynamics with `dt` scaled by `r` (a second-order system's frequencies and
    /// decay rates scaled by `r`, its equilibria unchanged). The closed-loop tracker uses it
    /// for hypotheses of a slower or faster robot (a payload, a stiffer tube;
    /// [`FlatDynamics::time_scaled`]).
    pub time_scale: T,
}

fn data<const D: usize, T: Real>(t: Tensor<D>) -> Vec<T> {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .unwrap_or_default()
        .into_iter()
        .map(|v| T::of(v as f64))
        .collect()
}

fn export_mlp<T: Real>(m: &Mlp) -> FlatMlp<T> {
    FlatMlp {
        layers: m
            .layers
            .iter()
            .map(|l| {
                let [i, o] = l.weight.val().dims();
                FlatDense {
                    inputs: i,
                    outputs: o,
                    weight: data(l.weight.val()),
                    bias: l.bias.as_ref().map(|b| data(b.val())).unwrap_or(vec![T::zero(); o]),
                }
            })
            .collect(),
        activation: m.activation,
    }
}

fn export_input_map<T: Real>(m: &InputMapModule) -> FlatInputMap<T> {
    match m {
        InputMapModule::Mlp(mlp) => FlatInputMap::Mlp(export_mlp(mlp)),
        InputMapModule::Linear(b) => {
            let [i, o] = b.val().dims();
            FlatInputMap::Linear(FlatDense {
                inputs: i,
                outputs: o,
                weight: data(b.val()),
                bias: vec![T::zero(); o],
            })
        }
    }
}

impl<T: Real> FlatDynamics<T> {
    /// Exports a model's dynamics.
    pub fn from_model(model: &LatentModel) -> Result<Self, ModelError> {
        let cfg = model.config();
        let l = cfg.latent_dim;
        let (input_map, kind) = match &model.dynamics {
            Dynamics::Koopman(k) => (export_input_map(&k.input_map), FlatKind::Koopman { k: data(k.k.val()) }),
            Dynamics::Mlp(m) => (export_input_map(&m.input_map), FlatKind::Mlp { f: export_mlp(&m.f) }),
            Dynamics::Oscillator(o) => {
                let (minv, k, d) = o.matrices();
                let device = k.device();
                let kz0: Tensor<2> = o.rest(&device).reshape([1, l]).matmul(k.clone().transpose());
                (
                    export_input_map(&o.input_map),
                    FlatKind::Oscillator {
                        minv: data(minv),
                        k: data(k),
                        d: data(d),
                        kz0: data(kz0),
                        integrator: o.integrator(),
                    },
                )
            }
        };
        let flat = Self {
            latent_dim: l,
            input_width: cfg.input_width(),
            dt: T::of(cfg.dt),
            dt_seconds: cfg.dt,
            input_map,
            kind,
            time_scale: T::one(),
        };
        Ok(flat)
    }

    /// The same dynamics running at `r` times the learned speed ([`FlatDynamics::time_scale`];
    /// scales compose).
    pub fn time_scaled(&self, r: f64) -> Self {
        Self {
            time_scale: self.time_scale * T::of(r),
            ..self.clone()
        }
    }

    /// Whether the state's second half is the rate of its first, by construction: the MLP
    /// and oscillator dynamics integrate `z' = z + dt z_dot'`; a Koopman operator maps both
    /// halves freely, so its "velocity" is only what training made of it.
    pub fn integrates_velocity(&self) -> bool {
        !matches!(self.kind, FlatKind::Koopman { .. })
    }

    /// Tape entries per step.
    pub fn tape_per_step(&self) -> usize {
        let f = match &self.kind {
            FlatKind::Mlp { f } => f.tape_len(),
            _ => 0,
        };
        self.input_map.tape_len() + f
    }

    /// Work buffer size for [`FlatDynamics::step_backward`].
    pub fn work_len(&self) -> usize {
        let f = match &self.kind {
            FlatKind::Mlp { f } => 2 * f.width(),
            _ => 0,
        };
        2 * self.latent_dim * 4 + self.input_map.work_len().max(f) + 4 * self.latent_dim
    }

    /// One step: `s = [z, z_dot]` (2L) and input `u` -> `next` (2L). `tape` (of
    /// [`FlatDynamics::tape_per_step`]) records what the backward pass needs; `work` is scratch
    /// of at least `2L`.
    pub fn step(&self, s: &[T], u: &[T], next: &mut [T], tape: &mut [T], work: &mut [T]) {
        let l = self.latent_dim;
        let dt = self.dt;
        let (tape_b, tape_f) = tape.split_at_mut(self.input_map.tape_len());
        let force = &mut work[..2 * l];
        let force = match &self.kind {
            FlatKind::Koopman { .. } => &mut force[..2 * l],
            _ => &mut force[..l],
        };
        self.input_map.forward(u, tape_b, force);
        match &self.kind {
            FlatKind::Koopman { k } => {
                let n = 2 * l;
                for i in 0..n {
                    next[i] = force[i]
                        + k[i * n..(i + 1) * n]
                            .iter()
                            .zip(s)
                            .fold(T::zero(), |a, (kk, x)| a + *kk * *x);
                }
            }
            FlatKind::Mlp { f } => {
                let (z, zd) = next.split_at_mut(l);
                f.forward(s, tape_f, zd);
                for i in 0..l {
                    zd[i] = zd[i] + force[i];
                    z[i] = s[i] + dt * zd[i];
                }
            }
            FlatKind::Oscillator {
                minv,
                k,
                d,
                kz0,
                integrator,
            } => {
                for i in 0..l {
                    let kzi = k[i * l..(i + 1) * l]
                        .iter()
                        .zip(&s[..l])
                        .fold(T::zero(), |a, (kk, x)| a + *kk * *x);
                    let spring = force[i] + kz0[i] - kzi;
                    let v = match integrator {
                        Integrator::ExplicitSymplectic => {
                            let dv = d[i * l..(i + 1) * l]
                                .iter()
                                .zip(&s[l..])
                                .fold(T::zero(), |a, (dd, x)| a + *dd * *x);
                            s[l + i] + dt * minv[i] * (spring - dv)
                        }
                        Integrator::ImplicitDamping => {
                            (s[l + i] + dt * minv[i] * spring) / (T::one() + dt * minv[i] * d[i * l + i])
                        }
                    };
                    next[l + i] = v;
                    next[i] = s[i] + dt * v;
                }
            }
        }
        let r = self.time_scale;
        if r != T::one() {
            for (x, s) in next.iter_mut().zip(s) {
                *x = *s + r * (*x - *s);
            }
        }
    }

    /// Adjoint of [`FlatDynamics::step`]: from `g_next = dC/d next` (2L), writes `g_s = dC/ds`
    /// (2L) and adds `dC/du` into `g_u`. Needs the step's `s`, `u` and `tape`.
    #[allow(clippy::too_many_arguments)]
    pub fn step_backward(&self, s: &[T], tape: &[T], g_next: &[T], g_s: &mut [T], g_u: &mut [T], work: &mut [T]) {
        let l = self.latent_dim;
        let dt = self.dt;
        let _ = s;
        let (tape_b, tape_f) = tape.split_at(self.input_map.tape_len());
        let (g_force, rest) = work.split_at_mut(2 * l);
        let (gu_tmp, rest) = rest.split_at_mut(self.input_width.max(2 * l));
        let (g_mid, scratch) = rest.split_at_mut(2 * l);
        let g_force: &mut [T] = match &self.kind {
            FlatKind::Koopman { k } => {
                let n = 2 * l;
                for j in 0..n {
                    g_s[j] = (0..n).fold(T::zero(), |a, i| a + k[i * n + j] * g_next[i]);
                }
                g_force[..n].copy_from_slice(&g_next[..n]);
                &mut g_force[..n]
            }
            FlatKind::Mlp { f } => {
                // Total gradient on z_dot' (it also feeds z' = z + dt z_dot').
                let gv = &mut g_mid[..l];
                for i in 0..l {
                    gv[i] = g_next[l + i] + dt * g_next[i];
                }
                f.backward(tape_f, gv, &mut g_s[..2 * l], scratch);
                for i in 0..l {
                    g_s[i] = g_s[i] + g_next[i];
                }
                g_force[..l].copy_from_slice(gv);
                &mut g_force[..l]
            }
            FlatKind::Oscillator {
                minv, k, d, integrator, ..
            } => {
                // gv: total gradient on the new velocity; gs: on the spring force sum.
                let (gv, gsp) = g_mid.split_at_mut(l);
                for i in 0..l {
                    gv[i] = g_next[l + i] + dt * g_next[i];
                }
                match integrator {
                    Integrator::ExplicitSymplectic => {
                        for i in 0..l {
                            gsp[i] = dt * minv[i] * gv[i];
                        }
                        for j in 0..l {
                            // z_dot' = z_dot + dt minv (spring - D z_dot)
                            g_s[l + j] = gv[j] - (0..l).fold(T::zero(), |a, i| a + d[i * l + j] * gsp[i]);
                        }
                    }
                    Integrator::ImplicitDamping => {
                        for i in 0..l {
                            let decay = T::one() / (T::one() + dt * minv[i] * d[i * l + i]);
                            g_s[l + i] = decay * gv[i];
                            gsp[i] = decay * dt * minv[i] * gv[i];
                        }
                    }
                }
                for j in 0..l {
                    // spring = B(u) + K z0 - K z
                    g_s[j] = g_next[j] - (0..l).fold(T::zero(), |a, i| a + k[i * l + j] * gsp[i]);
                }
                g_force[..l].copy_from_slice(gsp);
                &mut g_force[..l]
            }
        };
        let gu = &mut gu_tmp[..self.input_width];
        self.input_map.backward(tape_b, g_force, gu, scratch);
        // Through the time scale, `s' = (1 - r) s + r F(s, u)`: everything above is linear
        // in `g_next`, so it is scaled by `r` after the fact.
        let r = self.time_scale;
        for (a, b) in g_u.iter_mut().zip(gu.iter()) {
            *a = *a + r * *b;
        }
        if r != T::one() {
            for (g, gn) in g_s.iter_mut().zip(g_next) {
                *g = r * *g + (T::one() - r) * *gn;
            }
        }
    }
}

//! A rollout of the flat dynamics over a fixed horizon with its exact gradient.
//!
//! Buffers for states, the per-step tape and the delay-stacked inputs are allocated once for
//! the horizon; [`Rollout::forward`] and [`Rollout::backward`] then run without allocating.

use super::flat::{FlatDynamics, Real};

/// Rollout buffers for one horizon.
#[derive(Clone, Debug)]
pub struct Rollout<T> {
    dynamics: FlatDynamics<T>,
    horizon: usize,
    /// Pressures per step `m`.
    actuation_dim: usize,
    delays: usize,
    /// States `s_0..s_T`, `(T + 1, 2L)`.
    states: Vec<T>,
    tape: Vec<T>,
    stacked: Vec<T>,
    work: Vec<T>,
    g_state: Vec<T>,
    g_prev: Vec<T>,
    g_stacked: Vec<T>,
}

impl<T: Real> Rollout<T> {
    /// Buffers for `horizon` steps of inputs with `actuation_dim` pressures each.
    pub fn new(dynamics: FlatDynamics<T>, horizon: usize, actuation_dim: usize) -> Self {
        let n = 2 * dynamics.latent_dim;
        let delays = (dynamics.input_width / actuation_dim.max(1)).max(1);
        Self {
            tape: vec![T::zero(); horizon * dynamics.tape_per_step()],
            stacked: vec![T::zero(); horizon * dynamics.input_width],
            work: vec![T::zero(); dynamics.work_len() + 2 * n + dynamics.input_width],
            states: vec![T::zero(); (horizon + 1) * n],
            g_state: vec![T::zero(); n],
            g_prev: vec![T::zero(); n],
            g_stacked: vec![T::zero(); dynamics.input_width],
            horizon,
            actuation_dim,
            delays,
            dynamics,
        }
    }

    /// The horizon `T`.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// The exported dynamics it rolls out.
    pub fn dynamics(&self) -> &FlatDynamics<T> {
        &self.dynamics
    }

    /// Rolls out from `s0 = [z0, z_dot0]` under pressures `u (T, m)`; step `t` sees
    /// `[u_{t-d+1}, ..., u_t]` (oldest first, `u_0` repeated before the start). Returns the
    /// states `s_1..s_T` as `(T, 2L)`.
    pub fn forward(&mut self, s0: &[T], u: &[T]) -> &[T] {
        let n = 2 * self.dynamics.latent_dim;
        let (m, d, w) = (self.actuation_dim, self.delays, self.dynamics.input_width);
        let tp = self.dynamics.tape_per_step();
        self.states[..n].copy_from_slice(s0);
        for t in 0..self.horizon {
            let v = &mut self.stacked[t * w..(t + 1) * w];
            for k in 0..d {
                let j = (t + k + 1).saturating_sub(d);
                v[k * m..(k + 1) * m].copy_from_slice(&u[j * m..(j + 1) * m]);
            }
            let (prev, next) = self.states.split_at_mut((t + 1) * n);
            self.dynamics.step(
                &prev[t * n..],
                &self.stacked[t * w..(t + 1) * w],
                &mut next[..n],
                &mut self.tape[t * tp..(t + 1) * tp],
                &mut self.work,
            );
        }
        &self.states[n..]
    }

    /// Given `g (T, 2L)` = dC/ds_t for the states of the last [`Rollout::forward`], writes
    /// dC/du into `g_u (T, m)` (overwritten).
    pub fn backward(&mut self, g: &[T], g_u: &mut [T]) {
        let n = 2 * self.dynamics.latent_dim;
        let (m, d, w) = (self.actuation_dim, self.delays, self.dynamics.input_width);
        let tp = self.dynamics.tape_per_step();
        g_u.iter_mut().for_each(|v| *v = T::zero());
        self.g_state.iter_mut().for_each(|v| *v = T::zero());
        for t in (0..self.horizon).rev() {
            // Total gradient on s_{t+1}: its own cost plus what flows back from later steps.
            for i in 0..n {
                self.g_state[i] = self.g_state[i] + g[t * n + i];
            }
            self.g_stacked.iter_mut().for_each(|v| *v = T::zero());
            self.dynamics.step_backward(
                &self.states[t * n..(t + 1) * n],
                &self.tape[t * tp..(t + 1) * tp],
                &self.g_state,
                &mut self.g_prev,
                &mut self.g_stacked,
                &mut self.work,
            );
            for k in 0..d {
                let j = (t + k + 1).saturating_sub(d);
                for c in 0..m {
                    g_u[j * m + c] = g_u[j * m + c] + self.g_stacked[k * m + c];
                }
            }
            std::mem::swap(&mut self.g_state, &mut self.g_prev);
        }
        let _ = w;
    }
}

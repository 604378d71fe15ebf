//! Latent dynamics: one step `(z, z_dot, u) -> (z', z_dot')` for the Koopman model, the MLP
//! model and the oscillator network, exactly as the authors' code.
//!
//! `u` is the delay-stacked input `[u(t - d + 1), ..., u(t)]` (oldest first), see
//! [`stack_delays`].

use burn::module::Param;
use burn::prelude::*;
use burn::tensor::activation::softplus;

use super::ModelError;
use super::config::{Damping, DynamicsConfig, InputMap, Integrator, ModelConfig};
use super::layers::Mlp;
use super::params::{Init, ParamSource, tensor, transpose};

/// Stacks `delays` consecutive inputs per step, oldest first, repeating the first input
/// before the start (the authors' `num_actuation_delays`). `u` is `(T, m)` row-major; the
/// result is `(T, m * delays)`.
pub fn stack_delays(u: &[f32], m: usize, delays: usize) -> Vec<f32> {
    if delays <= 1 || m == 0 {
        return u.to_vec();
    }
    let t = u.len() / m;
    let mut out = Vec::with_capacity(t * m * delays);
    for i in 0..t {
        for d in (0..delays).rev() {
            let j = i.saturating_sub(d);
            out.extend_from_slice(&u[j * m..(j + 1) * m]);
        }
    }
    out
}

/// The map from (stacked) inputs to a force or state increment (the config's [`InputMap`]).
#[derive(Module, Debug)]
pub enum InputMapModule {
    /// An MLP (the authors' `control_to_state`).
    Mlp(Mlp),
    /// A linear map `B^T`, stored `(inputs, outputs)`.
    Linear(Param<Tensor<2>>),
}

impl InputMapModule {
    /// Builds from `{prefix}control_to_state.{0,2,..}` or `{prefix}B (outputs, inputs)`.
    pub fn load(
        map: &InputMap,
        src: &mut dyn ParamSource,
        prefix: &str,
        inputs: usize,
        outputs: usize,
        device: &Device,
    ) -> Result<Self, ModelError> {
        Ok(match map {
            InputMap::Mlp { hidden, activation } => Self::Mlp(Mlp::load(
                src,
                &format!("{prefix}control_to_state"),
                inputs,
                hidden,
                outputs,
                *activation,
                None,
                device,
            )?),
            InputMap::Linear => {
                let b = src.take(&format!("{prefix}B"), &[outputs, inputs], Init::Normal { std: 0.01 })?;
                Self::Linear(Param::from_tensor(tensor(
                    transpose(&b, outputs, inputs),
                    [inputs, outputs],
                    device,
                )))
            }
        })
    }

    /// `(B, inputs) -> (B, outputs)`.
    pub fn forward(&self, u: Tensor<2>) -> Tensor<2> {
        match self {
            Self::Mlp(mlp) => mlp.forward(u),
            Self::Linear(b) => u.matmul(b.val()),
        }
    }
}

/// Koopman dynamics on `x = [z, z_dot]`: `x' = x K^T + B(u)`.
#[derive(Module, Debug)]
pub struct Koopman {
    /// The operator `K (2L, 2L)` in PyTorch's orientation.
    pub k: Param<Tensor<2>>,
    /// `B`, output `2L`.
    pub input_map: InputMapModule,
}

/// MLP dynamics: `z_dot' = f([z, z_dot]) + B(u)`, `z' = z + dt z_dot'`.
#[derive(Module, Debug)]
pub struct MlpDynamics {
    /// `f`, from `[z, z_dot]` (2L) to the new velocity (L).
    pub f: Mlp,
    /// `B`, output `L`.
    pub input_map: InputMapModule,
    /// Step, s.
    #[module(skip)]
    dt: f64,
}

/// The oscillator network `M z'' + D z' + K (z - z0) = B(u)`.
#[derive(Module, Debug)]
pub struct Oscillator {
    /// Raw inverse masses, one per node.
    pub minv_raw: Param<Tensor<1>>,
    /// Log scale of the inverse masses (1 element).
    pub m_scale: Param<Tensor<1>>,
    /// Raw pairwise stiffness `(L, L)`.
    pub k_raw: Param<Tensor<2>>,
    /// Raw ground stiffness `(L)`.
    pub k_ground: Param<Tensor<1>>,
    /// Log scale of the stiffness (1 element).
    pub k_scale: Param<Tensor<1>>,
    /// The damping matrix's parameters (full or Rayleigh).
    pub damping: DampingParams,
    /// Learnable rest position `(L)` (else zero).
    pub z0: Option<Param<Tensor<1>>>,
    /// `B`, output `L`.
    pub input_map: InputMapModule,
    #[module(skip)]
    node_dim: usize,
    #[module(skip)]
    integrator: Integrator,
    /// Step, s.
    #[module(skip)]
    dt: f64,
}

/// The oscillator's damping parameters (the config's [`Damping`]).
#[derive(Module, Debug)]
pub enum DampingParams {
    /// A full coupling matrix, built like the stiffness.
    Full(FullDamping),
    /// `D = alpha M + beta K`.
    Rayleigh(RayleighDamping),
}

/// Full damping: `D` from raw pairwise couplings, like `K`.
#[derive(Module, Debug)]
pub struct FullDamping {
    /// Raw pairwise `(L, L)`.
    pub raw: Param<Tensor<2>>,
    /// Raw ground `(L)`.
    pub ground: Param<Tensor<1>>,
    /// Log scale (1 element).
    pub scale: Param<Tensor<1>>,
}

/// Rayleigh damping `D = exp(alpha) M + exp(beta) K`.
#[derive(Module, Debug)]
pub struct RayleighDamping {
    /// Log mass coefficient (1 element).
    pub alpha: Param<Tensor<1>>,
    /// Log stiffness coefficient (1 element).
    pub beta: Param<Tensor<1>>,
}

/// One of the dynamics models (the config's [`DynamicsConfig`]).
#[derive(Module, Debug)]
pub enum Dynamics {
    /// Koopman: linear on `[z, z_dot]`.
    Koopman(Koopman),
    /// MLP on `[z, z_dot]`.
    Mlp(MlpDynamics),
    /// The oscillator network (the VON's dynamics).
    Oscillator(Oscillator),
}

fn scalar(src: &mut dyn ParamSource, name: &str, init: f32, device: &Device) -> Result<Param<Tensor<1>>, ModelError> {
    // PyTorch stores these as `()` or `(1,)`; both are accepted.
    let v = src.take(name, &[1], Init::Constant(init))?;
    Ok(Param::from_tensor(tensor(v, [1], device)))
}

fn vector(
    src: &mut dyn ParamSource,
    name: &str,
    n: usize,
    init: Init,
    device: &Device,
) -> Result<Param<Tensor<1>>, ModelError> {
    Ok(Param::from_tensor(tensor(src.take(name, &[n], init)?, [n], device)))
}

fn matrix(
    src: &mut dyn ParamSource,
    name: &str,
    n: usize,
    init: Init,
    device: &Device,
) -> Result<Param<Tensor<2>>, ModelError> {
    Ok(Param::from_tensor(tensor(
        src.take(name, &[n, n], init)?,
        [n, n],
        device,
    )))
}

impl Dynamics {
    /// Builds the configured dynamics from the authors' parameter names.
    pub fn load(cfg: &ModelConfig, src: &mut dyn ParamSource, device: &Device) -> Result<Self, ModelError> {
        let l = cfg.latent_dim;
        let m = cfg.input_width();
        Ok(match &cfg.dynamics {
            DynamicsConfig::Koopman { input_map } => Self::Koopman(Koopman {
                k: matrix(src, "K", 2 * l, Init::NoisyIdentity { diag: 0.9, noise: 0.01 }, device)?,
                input_map: InputMapModule::load(input_map, src, "", m, 2 * l, device)?,
            }),
            DynamicsConfig::Mlp {
                hidden,
                activation,
                input_map,
            } => Self::Mlp(MlpDynamics {
                f: Mlp::load(src, "mlp", 2 * l, hidden, l, *activation, None, device)?,
                input_map: InputMapModule::load(input_map, src, "", m, l, device)?,
                dt: cfg.dt,
            }),
            DynamicsConfig::Oscillator {
                node_dim,
                damping,
                integrator,
                learn_rest,
                input_map,
            } => Self::Oscillator(Oscillator {
                minv_raw: vector(src, "osc_net.minv_diag_raw", l / node_dim, Init::Constant(1.0), device)?,
                m_scale: scalar(src, "osc_net.m_scale", 1.0, device)?,
                k_raw: matrix(src, "osc_net.k_raw", l, Init::XavierUniform, device)?,
                k_ground: vector(src, "osc_net.k_ground_raw", l, Init::Constant(0.0), device)?,
                k_scale: scalar(src, "osc_net.k_scale", 1.0, device)?,
                damping: DampingParams::load(*damping, src, l, device)?,
                z0: if *learn_rest {
                    Some(vector(src, "osc_net.x0", l, Init::Constant(0.0), device)?)
                } else {
                    None
                },
                input_map: InputMapModule::load(input_map, src, "osc_net.", m, l, device)?,
                node_dim: *node_dim,
                integrator: *integrator,
                dt: cfg.dt,
            }),
        })
    }

    /// One step. `z`, `z_dot`: `(B, L)`; `u`: `(B, inputs)` delay-stacked.
    pub fn step(&self, z: Tensor<2>, z_dot: Tensor<2>, u: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        match self {
            Self::Koopman(k) => {
                let l = z.dims()[1];
                let x = Tensor::cat(vec![z, z_dot], 1);
                let next = x.matmul(k.k.val().transpose()) + k.input_map.forward(u);
                (next.clone().narrow(1, 0, l), next.narrow(1, l, l))
            }
            Self::Mlp(m) => {
                let x = Tensor::cat(vec![z.clone(), z_dot], 1);
                let v = m.f.forward(x) + m.input_map.forward(u);
                (z + v.clone().mul_scalar(m.dt), v)
            }
            Self::Oscillator(o) => o.step(z, z_dot, u),
        }
    }

    /// The oscillator network, if this is one.
    pub fn oscillator(&self) -> Option<&Oscillator> {
        match self {
            Self::Oscillator(o) => Some(o),
            _ => None,
        }
    }
}

impl DampingParams {
    /// Builds from the authors' names: `osc_net.d_raw`, `d_ground_raw`, `d_scale` (full) or
    /// `osc_net.alpha_raw`, `beta_raw` (Rayleigh).
    fn load(damping: Damping, src: &mut dyn ParamSource, l: usize, device: &Device) -> Result<Self, ModelError> {
        Ok(match damping {
            Damping::Full => Self::Full(FullDamping {
                raw: matrix(src, "osc_net.d_raw", l, Init::XavierUniform, device)?,
                ground: vector(src, "osc_net.d_ground_raw", l, Init::Constant(0.0), device)?,
                scale: scalar(src, "osc_net.d_scale", 1.0, device)?,
            }),
            Damping::Rayleigh => Self::Rayleigh(RayleighDamping {
                alpha: scalar(src, "osc_net.alpha_raw", 2.0, device)?,
                beta: scalar(src, "osc_net.beta_raw", -2.0, device)?,
            }),
        })
    }

    /// The log-scale parameters (no weight decay in training, as the authors' groups).
    pub fn scales(&self) -> Vec<&Param<Tensor<1>>> {
        match self {
            Self::Full(f) => vec![&f.scale],
            Self::Rayleigh(r) => vec![&r.alpha, &r.beta],
        }
    }
}

/// PyTorch's `build_physical_coupling_matrix`: symmetric positive couplings with zero
/// diagonal, as a Laplacian plus positive grounding.
fn coupling(raw: Tensor<2>, ground: Tensor<1>, scale: Tensor<1>) -> Tensor<2> {
    let n = raw.dims()[0];
    let device = raw.device();
    let eye: Tensor<2> = Tensor::eye(n, &device);
    let p = softplus(raw, 1.0);
    let p = (p.clone() + p.transpose()).mul_scalar(0.5) * (eye.clone().neg().add_scalar(1.0));
    let row_sum = p.clone().sum_dim(1).reshape([1, n]);
    let diag = row_sum + softplus(ground, 1.0).reshape([1, n]);
    (p.neg() + eye * diag) * scale.exp().reshape([1, 1])
}

impl Oscillator {
    /// `(M^-1 diagonal (L), K (L, L), D (L, L))`.
    pub fn matrices(&self) -> (Tensor<1>, Tensor<2>, Tensor<2>) {
        let nodes = self.minv_raw.dims()[0];
        let l = nodes * self.node_dim;
        let minv_nodes = softplus(self.minv_raw.val(), 1.0) * self.m_scale.val().exp();
        // Repeat each node's value for its dimensions (repeat_interleave).
        let minv: Tensor<1> = minv_nodes
            .reshape([nodes, 1])
            .expand([nodes, self.node_dim])
            .reshape([l]);
        let k = coupling(self.k_raw.val(), self.k_ground.val(), self.k_scale.val());
        let d = match &self.damping {
            DampingParams::Full(f) => coupling(f.raw.val(), f.ground.val(), f.scale.val()),
            DampingParams::Rayleigh(r) => {
                let device = k.device();
                let m_diag: Tensor<2> = Tensor::eye(l, &device) * minv.clone().recip().reshape([1, l]);
                m_diag * r.alpha.val().exp().reshape([1, 1]) + k.clone() * r.beta.val().exp().reshape([1, 1])
            }
        };
        (minv, k, d)
    }

    /// How a step is integrated (explicit symplectic or implicit damping).
    pub fn integrator(&self) -> Integrator {
        self.integrator
    }

    /// The rest position `(L)` (zero if not learned).
    pub fn rest(&self, device: &Device) -> Tensor<1> {
        match &self.z0 {
            Some(z0) => z0.val(),
            None => Tensor::zeros([self.minv_raw.dims()[0] * self.node_dim], device),
        }
    }

    fn step(&self, z: Tensor<2>, z_dot: Tensor<2>, u: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let dt = self.dt;
        let device = z.device();
        let (minv, k, d) = self.matrices();
        let l = minv.dims()[0];
        let minv_row = minv.clone().reshape([1, l]);
        let kz0 = self.rest(&device).reshape([1, l]).matmul(k.clone().transpose());
        let spring = self.input_map.forward(u) + kz0 - z.clone().matmul(k.transpose());
        let v_next = match self.integrator {
            Integrator::ExplicitSymplectic => {
                let force = spring - z_dot.clone().matmul(d.transpose());
                z_dot + (force * minv_row).mul_scalar(dt)
            }
            Integrator::ImplicitDamping => {
                let eye: Tensor<2> = Tensor::eye(l, &device);
                let d_diag = (d * eye).sum_dim(1).reshape([1, l]);
                let decay = (minv_row.clone() * d_diag).mul_scalar(dt).add_scalar(1.0).recip();
                (z_dot + (spring * minv_row).mul_scalar(dt)) * decay
            }
        };
        (z + v_next.clone().mul_scalar(dt), v_next)
    }
}

#[cfg(test)]
mod tests {
    use super::stack_delays;

    #[test]
    fn delays_stack_oldest_first_and_repeat_the_first_input() {
        let u = [1.0, 10.0, 2.0, 20.0, 3.0, 30.0];
        let s = stack_delays(&u, 2, 3);
        assert_eq!(&s[..6], &[1.0, 10.0, 1.0, 10.0, 1.0, 10.0]);
        assert_eq!(&s[6..12], &[1.0, 10.0, 1.0, 10.0, 2.0, 20.0]);
        assert_eq!(&s[12..], &[1.0, 10.0, 2.0, 20.0, 3.0, 30.0]);
    }
}

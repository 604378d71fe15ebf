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

/// The map from (stacked) inputs to a force or state increment.
#[derive(Module, Debug)]
pub struct InputMapModule {
    /// MLP variant.
    pub mlp: Option<Mlp>,
    /// Linear variant: `B^T`, stored `(inputs, outputs)`.
    pub linear: Option<Param<Tensor<2>>>,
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
            InputMap::Mlp { hidden, activation } => Self {
                mlp: Some(Mlp::load(
                    src,
                    &format!("{prefix}control_to_state"),
                    inputs,
                    hidden,
                    outputs,
                    *activation,
                    None,
                    device,
                )?),
                linear: None,
            },
            InputMap::Linear => {
                let b = src.take(
                    &format!("{prefix}B"),
                    &[outputs, inputs],
                    Init::Normal { std: 0.01 },
                )?;
                Self {
                    mlp: None,
                    linear: Some(Param::from_tensor(tensor(
                        transpose(&b, outputs, inputs),
                        [inputs, outputs],
                        device,
                    ))),
                }
            }
        })
    }

    /// `(B, inputs) -> (B, outputs)`.
    pub fn forward(&self, u: Tensor<2>) -> Tensor<2> {
        match (&self.mlp, &self.linear) {
            (Some(mlp), _) => mlp.forward(u),
            (None, Some(b)) => u.matmul(b.val()),
            (None, None) => unreachable!("an input map has one of its two variants"),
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
    /// `f`.
    pub f: Mlp,
    /// `B`, output `L`.
    pub input_map: InputMapModule,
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
    /// Full damping: raw pairwise `(L, L)`.
    pub d_raw: Option<Param<Tensor<2>>>,
    /// Full damping: raw ground `(L)`.
    pub d_ground: Option<Param<Tensor<1>>>,
    /// Full damping: log scale (1 element).
    pub d_scale: Option<Param<Tensor<1>>>,
    /// Rayleigh: log mass coefficient (1 element).
    pub alpha: Option<Param<Tensor<1>>>,
    /// Rayleigh: log stiffness coefficient (1 element).
    pub beta: Option<Param<Tensor<1>>>,
    /// Learnable rest position `(L)` (else zero).
    pub z0: Option<Param<Tensor<1>>>,
    /// `B`, output `L`.
    pub input_map: InputMapModule,
    #[module(skip)]
    node_dim: usize,
    #[module(skip)]
    integrator: Integrator,
}

/// One of the dynamics models.
#[derive(Module, Debug)]
pub struct Dynamics {
    /// Koopman.
    pub koopman: Option<Koopman>,
    /// MLP.
    pub mlp: Option<MlpDynamics>,
    /// Oscillator network.
    pub oscillator: Option<Oscillator>,
    #[module(skip)]
    latent_dim: usize,
    #[module(skip)]
    dt: f64,
}

fn scalar(
    src: &mut dyn ParamSource,
    name: &str,
    init: f32,
    device: &Device,
) -> Result<Param<Tensor<1>>, ModelError> {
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
    Ok(Param::from_tensor(tensor(
        src.take(name, &[n], init)?,
        [n],
        device,
    )))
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
    pub fn load(
        cfg: &ModelConfig,
        src: &mut dyn ParamSource,
        device: &Device,
    ) -> Result<Self, ModelError> {
        let l = cfg.latent_dim;
        let m = cfg.input_width();
        let mut out = Self {
            koopman: None,
            mlp: None,
            oscillator: None,
            latent_dim: l,
            dt: cfg.dt,
        };
        match &cfg.dynamics {
            DynamicsConfig::Koopman { input_map } => {
                out.koopman = Some(Koopman {
                    k: matrix(
                        src,
                        "K",
                        2 * l,
                        Init::NoisyIdentity {
                            diag: 0.9,
                            noise: 0.01,
                        },
                        device,
                    )?,
                    input_map: InputMapModule::load(input_map, src, "", m, 2 * l, device)?,
                });
            }
            DynamicsConfig::Mlp {
                hidden,
                activation,
                input_map,
            } => {
                out.mlp = Some(MlpDynamics {
                    f: Mlp::load(src, "mlp", 2 * l, hidden, l, *activation, None, device)?,
                    input_map: InputMapModule::load(input_map, src, "", m, l, device)?,
                });
            }
            DynamicsConfig::Oscillator {
                node_dim,
                damping,
                integrator,
                learn_rest,
                input_map,
            } => {
                let p = "osc_net.";
                let (d_raw, d_ground, d_scale, alpha, beta) = match damping {
                    Damping::Full => (
                        Some(matrix(
                            src,
                            "osc_net.d_raw",
                            l,
                            Init::XavierUniform,
                            device,
                        )?),
                        Some(vector(
                            src,
                            "osc_net.d_ground_raw",
                            l,
                            Init::Constant(0.0),
                            device,
                        )?),
                        Some(scalar(src, "osc_net.d_scale", 1.0, device)?),
                        None,
                        None,
                    ),
                    Damping::Rayleigh => (
                        None,
                        None,
                        None,
                        Some(scalar(src, "osc_net.alpha_raw", 2.0, device)?),
                        Some(scalar(src, "osc_net.beta_raw", -2.0, device)?),
                    ),
                };
                out.oscillator = Some(Oscillator {
                    minv_raw: vector(
                        src,
                        "osc_net.minv_diag_raw",
                        l / node_dim,
                        Init::Constant(1.0),
                        device,
                    )?,
                    m_scale: scalar(src, "osc_net.m_scale", 1.0, device)?,
                    k_raw: matrix(src, "osc_net.k_raw", l, Init::XavierUniform, device)?,
                    k_ground: vector(src, "osc_net.k_ground_raw", l, Init::Constant(0.0), device)?,
                    k_scale: scalar(src, "osc_net.k_scale", 1.0, device)?,
                    d_raw,
                    d_ground,
                    d_scale,
                    alpha,
                    beta,
                    z0: if *learn_rest {
                        Some(vector(src, "osc_net.x0", l, Init::Constant(0.0), device)?)
                    } else {
                        None
                    },
                    input_map: InputMapModule::load(input_map, src, p, m, l, device)?,
                    node_dim: *node_dim,
                    integrator: *integrator,
                });
            }
        }
        Ok(out)
    }

    /// One step. `z`, `z_dot`: `(B, L)`; `u`: `(B, inputs)` delay-stacked.
    pub fn step(&self, z: Tensor<2>, z_dot: Tensor<2>, u: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let l = self.latent_dim;
        let dt = self.dt;
        if let Some(k) = &self.koopman {
            let x = Tensor::cat(vec![z, z_dot], 1);
            let next = x.matmul(k.k.val().transpose()) + k.input_map.forward(u);
            return (next.clone().narrow(1, 0, l), next.narrow(1, l, l));
        }
        if let Some(m) = &self.mlp {
            let x = Tensor::cat(vec![z.clone(), z_dot], 1);
            let v = m.f.forward(x) + m.input_map.forward(u);
            return (z + v.clone().mul_scalar(dt), v);
        }
        let o = self
            .oscillator
            .as_ref()
            .expect("a dynamics model has one of its three variants");
        o.step(z, z_dot, u, dt)
    }

    /// The oscillator network, if this is one.
    pub fn oscillator(&self) -> Option<&Oscillator> {
        self.oscillator.as_ref()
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
        let d = match (
            &self.d_raw,
            &self.d_ground,
            &self.d_scale,
            &self.alpha,
            &self.beta,
        ) {
            (Some(raw), Some(g), Some(s), _, _) => coupling(raw.val(), g.val(), s.val()),
            (_, _, _, Some(a), Some(b)) => {
                let device = k.device();
                let m_diag: Tensor<2> =
                    Tensor::eye(l, &device) * minv.clone().recip().reshape([1, l]);
                m_diag * a.val().exp().reshape([1, 1]) + k.clone() * b.val().exp().reshape([1, 1])
            }
            _ => unreachable!("an oscillator has full or Rayleigh damping"),
        };
        (minv, k, d)
    }

    /// The integrator.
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

    fn step(
        &self,
        z: Tensor<2>,
        z_dot: Tensor<2>,
        u: Tensor<2>,
        dt: f64,
    ) -> (Tensor<2>, Tensor<2>) {
        let device = z.device();
        let (minv, k, d) = self.matrices();
        let l = minv.dims()[0];
        let minv_row = minv.clone().reshape([1, l]);
        let kz0 = self
            .rest(&device)
            .reshape([1, l])
            .matmul(k.clone().transpose());
        let spring = self.input_map.forward(u) + kz0 - z.clone().matmul(k.transpose());
        let v_next = match self.integrator {
            Integrator::ExplicitSymplectic => {
                let force = spring - z_dot.clone().matmul(d.transpose());
                z_dot + (force * minv_row).mul_scalar(dt)
            }
            Integrator::ImplicitDamping => {
                let eye: Tensor<2> = Tensor::eye(l, &device);
                let d_diag = (d * eye).sum_dim(1).reshape([1, l]);
                let decay = (minv_row.clone() * d_diag)
                    .mul_scalar(dt)
                    .add_scalar(1.0)
                    .recip();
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

//! Planar dynamics of the two-segment soft rod.
//!
//! The rod is a chain of rigid links joined by rotational springs and dampers (a discrete
//! elastic rod). It hangs under gravity from a clamped base at the world origin; `y` points
//! down (the image's row direction) and `x` to the right. Generalised coordinates are the
//! absolute link angles `phi_j` measured from the downward vertical, positive towards `+x`.
//!
//! Discretisation: every segment is cut into `elements_per_segment` equal links. Joint `k`
//! sits at the start of link `k` (joint 0 is the clamped base). Each joint lumps the bending
//! flexibility of half a link on either side (its *dual length* `lambda_k`; the base joint has
//! half a link), so the curvature at joint `k` is `kappa_k = theta_k / lambda_k` with the
//! relative angle `theta_k = phi_k - phi_{k-1}`. With this lumping a tip moment gives exactly
//! the continuum tip deflection `M L^2 / (2 EI)`, and a tip force `F L^3 / (3 EI)` up to a
//! factor `1 + 1/(2 N^2)`.
//!
//! Material law: bending moment `EI (kappa + alpha kappa^3)`, i.e. the material stiffens with
//! strain, which makes the pressure-to-shape map clearly nonlinear.
//!
//! Actuation: each segment carries an internal bending moment `moment_per_bar * (p_B - p_A)`
//! (two chambers at +-120 degrees against one at 0 degrees give a moment proportional to
//! `p_B - p_A` in the bending plane) and extends by `extension_per_bar * mean chamber pressure`,
//! where the mean over the three chambers is `(2 p_A + p_B) / 3`. Extension is quasi-static:
//! link lengths follow the (already lagged) chamber pressures, and the small `dl/dt` terms of
//! the Lagrangian are neglected.
//!
//! Integration: linearly implicit (Rosenbrock) Euler. Springs, gravity and both dampers are
//! treated implicitly through their Jacobians, the velocity-squared (centripetal) terms
//! explicitly. This is unconditionally stable for the stiff high-frequency bending modes of a
//! finely discretised rod, which explicit schemes are not at a 2 ms step.

use crate::linalg::SpdSolver;

/// Physical parameters of the rod. Units: SI (m, kg, s, N), pressures in bar.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
// A twin-config file names only what it changes; anything else keeps today's value.
#[serde(default, deny_unknown_fields)]
pub struct RodParams {
    /// Unpressurised length of each segment (base segment first), in m (default: `[0.12, 0.12]`).
    pub segment_length: [f64; 2],
    /// Rigid links per segment (at least 8 for a smooth bend) (default: 10).
    pub elements_per_segment: usize,
    /// Mass per unit length of the tube, in kg/m (default: 0.35).
    pub mass_per_length: f64,
    /// Point mass of the connector ring between the segments, in kg (default: 0.012).
    pub junction_mass: f64,
    /// Point mass of the tip cap, in kg (default: 0.006).
    pub tip_mass: f64,
    /// Bending stiffness EI, in N m^2 (default: 5.0e-3).
    pub bending_stiffness: f64,
    /// Strain-stiffening coefficient `alpha` of the moment `EI (kappa + alpha kappa^3)`, in m^2 (default: 0.25).
    pub stiffening: f64,
    /// Bending moment per bar of `p_B - p_A`, in N m / bar (default: 0.08).
    pub moment_per_bar: f64,
    /// Axial strain per bar of mean chamber pressure, in 1/bar (default: 0.05).
    pub extension_per_bar: f64,
    /// Stiffness-proportional (material) damping: joint damper = this times joint stiffness, in s (default: 2.0e-3).
    pub material_damping: f64,
    /// Mass-proportional (air drag) damping rate, in 1/s (default: 1.4).
    pub air_damping: f64,
    /// Gravitational acceleration along +y, in m/s^2 (default: 9.81).
    pub gravity: f64,
}

impl Default for RodParams {
    fn default() -> Self {
        Self {
            segment_length: [0.12, 0.12],
            elements_per_segment: 10,
            mass_per_length: 0.35,
            junction_mass: 0.012,
            tip_mass: 0.006,
            bending_stiffness: 5.0e-3,
            stiffening: 0.25,
            moment_per_bar: 0.08,
            extension_per_bar: 0.05,
            material_damping: 2.0e-3,
            air_damping: 1.4,
            gravity: 9.81,
        }
    }
}

/// Problems with rod parameters.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RodError {
    /// A parameter is out of its physical range.
    #[error("rod parameter `{name}` = {value} is invalid: {why}")]
    InvalidParameter {
        /// Field name in [`RodParams`].
        name: &'static str,
        /// The offending value.
        value: f64,
        /// What the valid range is.
        why: &'static str,
    },
}

impl RodParams {
    /// Checks every parameter for a physically meaningful value.
    pub fn validate(&self) -> Result<(), RodError> {
        let positive = |name: &'static str, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(RodError::InvalidParameter {
                    name,
                    value,
                    why: "must be finite and > 0",
                })
            }
        };
        let non_negative = |name: &'static str, value: f64| {
            if value.is_finite() && value >= 0.0 {
                Ok(())
            } else {
                Err(RodError::InvalidParameter {
                    name,
                    value,
                    why: "must be finite and >= 0",
                })
            }
        };
        positive("segment_length[0]", self.segment_length[0])?;
        positive("segment_length[1]", self.segment_length[1])?;
        if self.elements_per_segment < 2 || self.elements_per_segment > 64 {
            return Err(RodError::InvalidParameter {
                name: "elements_per_segment",
                value: self.elements_per_segment as f64,
                why: "must be in 2..=64",
            });
        }
        positive("mass_per_length", self.mass_per_length)?;
        non_negative("junction_mass", self.junction_mass)?;
        non_negative("tip_mass", self.tip_mass)?;
        positive("bending_stiffness", self.bending_stiffness)?;
        non_negative("stiffening", self.stiffening)?;
        if !self.moment_per_bar.is_finite() {
            return Err(RodError::InvalidParameter {
                name: "moment_per_bar",
                value: self.moment_per_bar,
                why: "must be finite",
            });
        }
        if !(self.extension_per_bar.is_finite() && self.extension_per_bar > -0.2) {
            return Err(RodError::InvalidParameter {
                name: "extension_per_bar",
                value: self.extension_per_bar,
                why: "must be finite and > -0.2",
            });
        }
        non_negative("material_damping", self.material_damping)?;
        non_negative("air_damping", self.air_damping)?;
        non_negative("gravity", self.gravity)?;
        Ok(())
    }

    /// Total number of links (= degrees of freedom).
    pub fn links(&self) -> usize {
        2 * self.elements_per_segment
    }

    /// Total unpressurised length in m.
    pub fn total_length(&self) -> f64 {
        self.segment_length[0] + self.segment_length[1]
    }
}

/// The rod's state and its preallocated work space.
#[derive(Clone, Debug)]
pub struct Rod {
    params: RodParams,
    /// Absolute link angles (rad).
    phi: Vec<f64>,
    /// Angular velocities (rad/s).
    omega: Vec<f64>,
    /// Current link lengths (m).
    len: Vec<f64>,
    /// Distributed mass of each link (kg).
    mass: Vec<f64>,
    /// Point mass at the end of each link (kg).
    end_mass: Vec<f64>,
    /// Chamber pressures the actuation is computed from: [p1A, p1B, p2A, p2B] in bar.
    pressure: [f64; 4],
    /// External force at the tip (N), for tests and disturbances.
    tip_force: [f64; 2],
    // Work space (allocated once).
    h: Vec<f64>,
    grav: Vec<f64>,
    below: Vec<f64>,
    sin: Vec<f64>,
    cos: Vec<f64>,
    force: Vec<f64>,
    stiff_diag: Vec<f64>,
    damp_diag: Vec<f64>,
    rhs: Vec<f64>,
    solver: SpdSolver,
}

impl Rod {
    /// A straight rod hanging at rest with unpressurised chambers.
    pub fn new(params: RodParams) -> Result<Self, RodError> {
        params.validate()?;
        let n = params.links();
        let mut rod = Self {
            phi: vec![0.0; n],
            omega: vec![0.0; n],
            len: vec![0.0; n],
            mass: vec![0.0; n],
            end_mass: vec![0.0; n],
            pressure: [0.0; 4],
            tip_force: [0.0; 2],
            h: vec![0.0; n * n],
            grav: vec![0.0; n],
            below: vec![0.0; n],
            sin: vec![0.0; n],
            cos: vec![0.0; n],
            force: vec![0.0; n],
            stiff_diag: vec![0.0; n + 1],
            damp_diag: vec![0.0; n + 1],
            rhs: vec![0.0; n],
            solver: SpdSolver::new(n),
            params,
        };
        rod.update_geometry();
        Ok(rod)
    }

    /// The parameters this rod was built with.
    pub fn params(&self) -> &RodParams {
        &self.params
    }

    /// Number of links.
    pub fn links(&self) -> usize {
        self.phi.len()
    }

    /// Absolute link angles (rad).
    pub fn angles(&self) -> &[f64] {
        &self.phi
    }

    /// Angular velocities (rad/s).
    pub fn angular_velocities(&self) -> &[f64] {
        &self.omega
    }

    /// Current link lengths (m).
    pub fn link_lengths(&self) -> &[f64] {
        &self.len
    }

    /// Sets the state directly (e.g. an initial deflection for a free-decay test).
    /// Both slices must have one entry per link; non-finite values are rejected.
    pub fn set_state(&mut self, phi: &[f64], omega: &[f64]) -> Result<(), RodError> {
        let n = self.links();
        if phi.len() != n || omega.len() != n {
            return Err(RodError::InvalidParameter {
                name: "state length",
                value: phi.len().min(omega.len()) as f64,
                why: "must equal the number of links",
            });
        }
        if let Some(v) = phi.iter().chain(omega).find(|v| !v.is_finite()) {
            return Err(RodError::InvalidParameter {
                name: "state",
                value: *v,
                why: "must be finite",
            });
        }
        self.phi.copy_from_slice(phi);
        self.omega.copy_from_slice(omega);
        Ok(())
    }

    /// Sets the chamber pressures [p1A, p1B, p2A, p2B] (bar) that load the rod from now on.
    /// The caller (the pressure controller) guarantees finite values.
    pub fn set_pressures(&mut self, p: [f64; 4]) {
        self.pressure = p;
        self.update_geometry();
    }

    /// Applies a constant external force (N, world frame) at the tip.
    pub fn set_tip_force(&mut self, f: [f64; 2]) {
        self.tip_force = f;
    }

    /// Index of the first link of segment 2 (= index of the junction joint).
    pub fn junction_link(&self) -> usize {
        self.params.elements_per_segment
    }

    fn segment_of(&self, link: usize) -> usize {
        usize::from(link >= self.params.elements_per_segment)
    }

    /// Mean chamber pressure of a segment: two A chambers and one B chamber.
    fn mean_pressure(&self, seg: usize) -> f64 {
        (2.0 * self.pressure[2 * seg] + self.pressure[2 * seg + 1]) / 3.0
    }

    fn actuation_moment(&self, seg: usize) -> f64 {
        self.params.moment_per_bar * (self.pressure[2 * seg + 1] - self.pressure[2 * seg])
    }

    /// Recomputes link lengths, masses and the configuration-independent inertia terms.
    fn update_geometry(&mut self) {
        let n = self.links();
        let ne = self.params.elements_per_segment;
        for i in 0..n {
            let seg = self.segment_of(i);
            let l0 = self.params.segment_length[seg] / ne as f64;
            self.len[i] = l0 * (1.0 + self.params.extension_per_bar * self.mean_pressure(seg));
            // Mass is conserved under extension.
            self.mass[i] = self.params.mass_per_length * l0;
            self.end_mass[i] = 0.0;
        }
        self.end_mass[ne - 1] = self.params.junction_mass;
        self.end_mass[n - 1] = self.params.tip_mass;
        // below[k] = sum_{i>k} m_i + sum_{i>=k} e_i: everything hanging below link k's start,
        // except link k's own distributed mass.
        let mut acc = 0.0;
        for k in (0..n).rev() {
            acc += self.end_mass[k];
            self.below[k] = acc;
            acc += self.mass[k];
        }
        for j in 0..n {
            let (m, l) = (self.mass[j], self.len[j]);
            // Link j's own centre at l/2 plus everything hanging below its end.
            self.grav[j] = l * (m / 2.0 + self.below[j]);
            self.h[j * n + j] = l * l * (m / 3.0 + self.below[j]);
            for k in (j + 1)..n {
                // For j < k the coupling is set by link k's centre and what hangs below it.
                let v = l * self.len[k] * (self.mass[k] / 2.0 + self.below[k]);
                self.h[j * n + k] = v;
                self.h[k * n + j] = v;
            }
        }
    }

    /// Dual length of joint `k` and the fraction of it lying in segment 1 (base segment).
    fn joint_dual(&self, k: usize) -> (f64, f64) {
        if k == 0 {
            (self.len[0] / 2.0, 1.0)
        } else {
            let a = self.len[k - 1] / 2.0;
            let b = self.len[k] / 2.0;
            let in_seg1 =
                if self.segment_of(k - 1) == 0 { a } else { 0.0 } + if self.segment_of(k) == 0 { b } else { 0.0 };
            (a + b, in_seg1 / (a + b))
        }
    }

    /// Relative angle at joint `k`.
    fn theta(&self, k: usize) -> f64 {
        if k == 0 {
            self.phi[0]
        } else {
            self.phi[k] - self.phi[k - 1]
        }
    }

    fn theta_dot(&self, k: usize) -> f64 {
        if k == 0 {
            self.omega[0]
        } else {
            self.omega[k] - self.omega[k - 1]
        }
    }

    /// Advances the rod by `dt` seconds (one implicit step; use at most a few ms).
    pub fn step(&mut self, dt: f64) {
        if dt.is_nan() || dt <= 0.0 || !self.solve_increment(dt) {
            // A non-positive step, or a singular system (impossible for a positive mass
            // matrix): keep the state rather than produce NaN.
            return;
        }
        for j in 0..self.links() {
            self.omega[j] += self.rhs[j];
            self.phi[j] += dt * self.omega[j];
        }
    }

    /// The exact (continuous-time) angular accelerations `M^-1 f(phi, omega)` of the current
    /// state, in rad/s^2. The integrator does not use this; it is the ODE's right-hand side,
    /// for checks such as energy balance along the flow.
    pub fn acceleration(&mut self) -> Vec<f64> {
        if self.solve_increment(0.0) {
            self.rhs.clone()
        } else {
            vec![f64::NAN; self.links()]
        }
    }

    /// Assembles and solves the linearly implicit system for the velocity increment, leaving
    /// it in `rhs`: `(M (1 + dt a) + dt D + dt^2 K) dw = dt f - dt^2 K w`. With `dt == 0` the
    /// system is `M a = f` and `rhs` receives the acceleration.
    fn solve_increment(&mut self, dt: f64) -> bool {
        let n = self.links();
        let p = &self.params;
        let (ei, alpha, beta, air, g) = (
            p.bending_stiffness,
            p.stiffening,
            p.material_damping,
            p.air_damping,
            p.gravity,
        );
        for j in 0..n {
            let (s, c) = self.phi[j].sin_cos();
            self.sin[j] = s;
            self.cos[j] = c;
        }
        let m_seg = [self.actuation_moment(0), self.actuation_moment(1)];
        // Joint torques T_k (generalised forces on theta_k), tangent stiffness and damping.
        // stiff_diag[k] / damp_diag[k] hold the joint's tangent stiffness / damper; index n is 0.
        let mut torque_next = 0.0;
        for k in (0..n).rev() {
            let (lambda, frac1) = self.joint_dual(k);
            let kappa = self.theta(k) / lambda;
            let elastic = ei * (kappa + alpha * kappa * kappa * kappa);
            let k_joint = ei / lambda;
            let c_joint = beta * k_joint;
            let actuation = m_seg[0] * frac1 + m_seg[1] * (1.0 - frac1);
            let torque = actuation - elastic - c_joint * self.theta_dot(k);
            self.stiff_diag[k] = k_joint * (1.0 + 3.0 * alpha * kappa * kappa);
            self.damp_diag[k] = c_joint;
            // Generalised force on phi_k: T_k - T_{k+1}.
            self.force[k] = torque - torque_next;
            torque_next = torque;
        }
        self.stiff_diag[n] = 0.0;
        self.damp_diag[n] = 0.0;
        let [fx, fy] = self.tip_force;
        // One pass over (j, k): the mass matrix M_jk = H_jk cos(phi_j - phi_k) goes straight
        // into the system matrix, and M omega and the centripetal terms are accumulated.
        let a = self.solver.matrix_mut();
        for j in 0..n {
            let (s, c) = (self.sin[j], self.cos[j]);
            let mut centripetal = 0.0;
            let mut m_omega = 0.0;
            for k in 0..n {
                let hjk = self.h[j * n + k];
                let sdiff = s * self.cos[k] - c * self.sin[k];
                let cdiff = c * self.cos[k] + s * self.sin[k];
                let m = hjk * cdiff;
                a[j * n + k] = (1.0 + dt * air) * m;
                centripetal += hjk * sdiff * self.omega[k] * self.omega[k];
                m_omega += m * self.omega[k];
            }
            // Gravity, centripetal terms, air drag, tip force.
            self.force[j] += -g * self.grav[j] * s - centripetal - air * m_omega + self.len[j] * (fx * c - fy * s);
        }
        // Add dt D_joint + dt^2 K_s and form rhs = dt f - dt^2 K_s omega.
        for j in 0..n {
            // Joint-space tridiagonal: joints j and j+1 both involve phi_j.
            let kd = self.stiff_diag[j] + self.stiff_diag[j + 1];
            let cd = self.damp_diag[j] + self.damp_diag[j + 1];
            let grav_stiff = (g * self.grav[j] * self.cos[j]).max(0.0);
            a[j * n + j] += dt * cd + dt * dt * (kd + grav_stiff);
            let mut ks_omega = (kd + grav_stiff) * self.omega[j];
            if j + 1 < n {
                let koff = -self.stiff_diag[j + 1];
                let coff = -self.damp_diag[j + 1];
                a[j * n + j + 1] += dt * coff + dt * dt * koff;
                a[(j + 1) * n + j] += dt * coff + dt * dt * koff;
                ks_omega += koff * self.omega[j + 1];
            }
            if j > 0 {
                ks_omega += -self.stiff_diag[j] * self.omega[j - 1];
            }
            self.rhs[j] = if dt > 0.0 {
                dt * self.force[j] - dt * dt * ks_omega
            } else {
                self.force[j]
            };
        }
        if self.solver.factor().is_err() {
            return false;
        }
        self.solver.solve(&mut self.rhs);
        true
    }

    /// Backbone points from the base (index 0) to the tip (index `links()`), in m.
    pub fn backbone(&self) -> Vec<[f64; 2]> {
        let mut pts = Vec::with_capacity(self.links() + 1);
        self.backbone_into(&mut pts);
        pts
    }

    /// Like [`Rod::backbone`] but reuses `out`.
    pub fn backbone_into(&self, out: &mut Vec<[f64; 2]>) {
        out.clear();
        let (mut x, mut y) = (0.0, 0.0);
        out.push([x, y]);
        for (phi, l) in self.phi.iter().zip(&self.len) {
            x += l * phi.sin();
            y += l * phi.cos();
            out.push([x, y]);
        }
    }

    /// Tip position in m.
    pub fn tip(&self) -> [f64; 2] {
        let (mut x, mut y) = (0.0, 0.0);
        for (phi, l) in self.phi.iter().zip(&self.len) {
            x += l * phi.sin();
            y += l * phi.cos();
        }
        [x, y]
    }

    /// Arc length of the segment junction from the base (m), at the current extension.
    pub fn junction_arc_length(&self) -> f64 {
        self.len[..self.junction_link()].iter().sum()
    }

    /// Total mechanical energy (kinetic + gravity + elastic - work potential of the actuation
    /// moments and the tip force), in J. Conserved by the exact dynamics at constant pressure
    /// and without damping.
    pub fn energy(&self) -> f64 {
        let n = self.links();
        let p = &self.params;
        let mut kinetic = 0.0;
        for j in 0..n {
            for k in 0..n {
                let cdiff = (self.phi[j] - self.phi[k]).cos();
                kinetic += 0.5 * self.h[j * n + k] * cdiff * self.omega[j] * self.omega[k];
            }
        }
        let mut potential = 0.0;
        for j in 0..n {
            potential -= p.gravity * self.grav[j] * self.phi[j].cos();
        }
        let m_seg = [self.actuation_moment(0), self.actuation_moment(1)];
        for k in 0..n {
            let (lambda, frac1) = self.joint_dual(k);
            let kappa = self.theta(k) / lambda;
            potential += lambda * p.bending_stiffness * (0.5 * kappa * kappa + 0.25 * p.stiffening * kappa.powi(4));
            potential -= (m_seg[0] * frac1 + m_seg[1] * (1.0 - frac1)) * self.theta(k);
        }
        let tip = self.tip();
        potential -= self.tip_force[0] * tip[0] + self.tip_force[1] * tip[1];
        kinetic + potential
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_rod_is_an_equilibrium() {
        let mut rod = Rod::new(RodParams::default()).unwrap();
        for _ in 0..500 {
            rod.step(0.002);
        }
        assert!(rod.angles().iter().all(|a| a.abs() < 1e-12));
        let tip = rod.tip();
        assert!((tip[1] - 0.24).abs() < 1e-12 && tip[0].abs() < 1e-12);
    }

    #[test]
    fn inertia_matrix_matches_direct_sum() {
        // H_jk = sum_i m_i a_ij a_ik (+ point masses, + rod inertia on the diagonal),
        // evaluated naively from the definition.
        let rod = Rod::new(RodParams {
            elements_per_segment: 3,
            ..RodParams::default()
        })
        .unwrap();
        let n = rod.links();
        for j in 0..n {
            for k in 0..n {
                let mut v = 0.0;
                for i in 0..n {
                    let a = |q: usize| {
                        if q < i {
                            rod.len[q]
                        } else if q == i {
                            rod.len[i] / 2.0
                        } else {
                            0.0
                        }
                    };
                    let b = |q: usize| if q <= i { rod.len[q] } else { 0.0 };
                    v += rod.mass[i] * a(j) * a(k) + rod.end_mass[i] * b(j) * b(k);
                }
                if j == k {
                    v += rod.mass[j] * rod.len[j] * rod.len[j] / 12.0;
                }
                assert!((v - rod.h[j * n + k]).abs() < 1e-15, "H[{j},{k}]");
            }
        }
    }

    #[test]
    fn rejects_bad_parameters() {
        let err = Rod::new(RodParams {
            bending_stiffness: f64::NAN,
            ..RodParams::default()
        })
        .unwrap_err();
        assert!(err.to_string().contains("bending_stiffness"));
        let err = Rod::new(RodParams {
            elements_per_segment: 1,
            ..RodParams::default()
        })
        .unwrap_err();
        assert!(err.to_string().contains("elements_per_segment"));
    }
}

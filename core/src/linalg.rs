//! A tiny dense symmetric-positive-definite solver: the twin rod's implicit step and the
//! closed-loop tracker's velocity correction (a damped least-squares solve per frame).
//!
//! Hand-written on purpose: the rod solves one n x n system (n = 20 by default) every 2 ms of
//! simulated time, and this must be allocation-free and fast in wasm as well as natively.
//! General linear-algebra crates allocate per factorisation for runtime-sized matrices.

/// Error from [`SpdSolver::factor`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NotPositiveDefinite;

/// In-place Cholesky factorisation `A = L L^T` with reusable storage.
#[derive(Clone, Debug)]
pub struct SpdSolver {
    n: usize,
    a: Vec<f64>,
}

impl SpdSolver {
    /// A solver for `n x n` systems.
    pub fn new(n: usize) -> Self {
        Self { n, a: vec![0.0; n * n] }
    }

    /// Row-major storage of the matrix to factor; fill it before [`SpdSolver::factor`].
    pub fn matrix_mut(&mut self) -> &mut [f64] {
        &mut self.a
    }

    /// Factors the matrix in place (the lower triangle receives `L`).
    pub fn factor(&mut self) -> Result<(), NotPositiveDefinite> {
        let n = self.n;
        let a = &mut self.a;
        for j in 0..n {
            let mut d = a[j * n + j];
            for k in 0..j {
                d -= a[j * n + k] * a[j * n + k];
            }
            if d <= 0.0 || !d.is_finite() {
                return Err(NotPositiveDefinite);
            }
            let d = d.sqrt();
            a[j * n + j] = d;
            for i in (j + 1)..n {
                let mut s = a[i * n + j];
                for k in 0..j {
                    s -= a[i * n + k] * a[j * n + k];
                }
                a[i * n + j] = s / d;
            }
        }
        Ok(())
    }

    /// Solves `A x = b` in place using the factor from [`SpdSolver::factor`].
    pub fn solve(&self, b: &mut [f64]) {
        let n = self.n;
        let a = &self.a;
        for i in 0..n {
            let mut s = b[i];
            for k in 0..i {
                s -= a[i * n + k] * b[k];
            }
            b[i] = s / a[i * n + i];
        }
        for i in (0..n).rev() {
            let mut s = b[i];
            for k in (i + 1)..n {
                s -= a[k * n + i] * b[k];
            }
            b[i] = s / a[i * n + i];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_a_known_system() {
        // A = B B^T + I for a fixed B; check A x = b by multiplying back.
        let n = 7;
        let b_mat: Vec<f64> = (0..n * n).map(|i| ((i * 37 % 11) as f64 - 5.0) / 3.0).collect();
        let mut a = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                let mut s = if i == j { 1.0 } else { 0.0 };
                for k in 0..n {
                    s += b_mat[i * n + k] * b_mat[j * n + k];
                }
                a[i * n + j] = s;
            }
        }
        let rhs: Vec<f64> = (0..n).map(|i| i as f64 - 2.5).collect();
        let mut solver = SpdSolver::new(n);
        solver.matrix_mut().copy_from_slice(&a);
        solver.factor().unwrap();
        let mut x = rhs.clone();
        solver.solve(&mut x);
        for i in 0..n {
            let ax: f64 = (0..n).map(|j| a[i * n + j] * x[j]).sum();
            assert!((ax - rhs[i]).abs() < 1e-10);
        }
    }

    #[test]
    fn rejects_indefinite() {
        let mut solver = SpdSolver::new(2);
        solver.matrix_mut().copy_from_slice(&[1.0, 2.0, 2.0, 1.0]);
        assert_eq!(solver.factor(), Err(NotPositiveDefinite));
    }
}

//! Control allocation: u → rotor thrusts f ∈ [0, K]. The pseudo-inverse with clipping of
//! seed eq. 2 (default), or a box-constrained weighted least-squares QP solved by clarabel.

use hil_harness::MAX_ROTORS;
use monitor::Mode;
use nalgebra::{SMatrix, SVector, Vector4};

pub type Thrusts = SVector<f64, MAX_ROTORS>;

/// Pseudo-inverses per mode, precomputed from the nominal B_f.
#[derive(Debug, Clone)]
pub struct Allocator {
    b: SMatrix<f64, 4, MAX_ROTORS>,
    k: Thrusts,
    m: usize,
    /// Bᵀ(BBᵀ)⁻¹ of rows 1–4 (M1), 1–3 (M2) and 2–3 (M3).
    pinv4: SMatrix<f64, MAX_ROTORS, 4>,
    pinv3: SMatrix<f64, MAX_ROTORS, 3>,
    pinv2: SMatrix<f64, MAX_ROTORS, 2>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AllocationError {
    #[error("B_f rows {0} are linearly dependent: the airframe cannot be allocated in this mode")]
    Singular(&'static str),
}

fn pinv<const N: usize>(h: &SMatrix<f64, N, MAX_ROTORS>) -> Option<SMatrix<f64, MAX_ROTORS, N>> {
    let hht = h * h.transpose();
    let inv = hht.try_inverse()?;
    Some(h.transpose() * inv)
}

/// One allocation: the commanded thrusts and whether clipping changed them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Allocated {
    pub f: Thrusts,
    pub saturated: bool,
}

impl Allocator {
    pub fn new(b: &SMatrix<f64, 4, MAX_ROTORS>, k: &[f64; MAX_ROTORS], m: usize) -> Result<Self, AllocationError> {
        let rows3 = b.fixed_rows::<3>(0).into_owned();
        let rows2 = b.fixed_rows::<2>(1).into_owned();
        Ok(Allocator {
            b: *b,
            k: Thrusts::from(*k),
            m,
            pinv4: pinv(b).ok_or(AllocationError::Singular("1–4 (M1)"))?,
            pinv3: pinv(&rows3).ok_or(AllocationError::Singular("1–3 (M2)"))?,
            pinv2: pinv(&rows2).ok_or(AllocationError::Singular("2–3 (M3)"))?,
        })
    }

    pub fn effectiveness(&self) -> &SMatrix<f64, 4, MAX_ROTORS> {
        &self.b
    }

    /// u = B_f f.
    pub fn wrench(&self, f: &Thrusts) -> Vector4<f64> {
        self.b * f
    }

    fn clip(&self, mut f: Thrusts) -> Allocated {
        let mut saturated = false;
        for i in 0..MAX_ROTORS {
            let hi = if i < self.m { self.k[i] } else { 0.0 };
            let c = f[i].clamp(0.0, hi);
            saturated |= c != f[i];
            f[i] = c;
        }
        Allocated { f, saturated }
    }

    /// Seed eq. 2 for the mode's rows, then clipping to [0, K].
    /// M3 puts the torques first and spreads the collective evenly on top.
    pub fn pseudo_inverse(&self, mode: Mode, u: &Vector4<f64>) -> Allocated {
        let f = match mode {
            Mode::M1 => self.pinv4 * u,
            Mode::M2 => self.pinv3 * u.fixed_rows::<3>(0),
            Mode::M3 | Mode::Land => {
                let ft = self.pinv2 * u.fixed_rows::<2>(1);
                let c = (u[0] - ft.sum()) / self.m as f64;
                let mut f = ft;
                for i in 0..self.m {
                    f[i] += c;
                }
                f
            }
        };
        self.clip(f)
    }

    /// min Σ w_a (B f − u)_a² + ε‖f‖² over 0 ≤ f ≤ K, with clarabel. Yaw is weighted last
    /// and dropped in M2/M3. Allocates: the optional, slower path.
    pub fn qp(&self, mode: Mode, u: &Vector4<f64>) -> Allocated {
        use clarabel::algebra::CscMatrix;
        use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus};
        let w: [f64; 4] = match mode {
            Mode::M1 => [100.0, 100.0, 100.0, 1.0],
            Mode::M2 => [100.0, 100.0, 100.0, 0.0],
            Mode::M3 | Mode::Land => [1.0, 100.0, 100.0, 0.0],
        };
        let m = self.m;
        let eps = 1e-6;
        // ½ fᵀ P f + qᵀ f with P = 2 Bᵀ W B + 2ε I, q = −2 Bᵀ W u (upper triangle for clarabel).
        let mut p = vec![vec![0.0; m]; m];
        let mut q = vec![0.0; m];
        for i in 0..m {
            for j in i..m {
                let mut v = 0.0;
                for a in 0..4 {
                    v += 2.0 * w[a] * self.b[(a, i)] * self.b[(a, j)];
                }
                if i == j {
                    v += 2.0 * eps;
                }
                p[i][j] = v;
            }
            q[i] = -(0..4).map(|a| 2.0 * w[a] * self.b[(a, i)] * u[a]).sum::<f64>();
        }
        let mut a = vec![vec![0.0; m]; 2 * m];
        let mut bvec = vec![0.0; 2 * m];
        for i in 0..m {
            a[i][i] = -1.0;
            a[m + i][i] = 1.0;
            bvec[m + i] = self.k[i];
        }
        let fallback = || self.pseudo_inverse(mode, u);
        let Ok(settings) = DefaultSettingsBuilder::default().verbose(false).build() else {
            return fallback();
        };
        let cones = [NonnegativeConeT(2 * m)];
        let Ok(mut solver) =
            DefaultSolver::new(&CscMatrix::from(&p), &q, &CscMatrix::from(&a), &bvec, &cones, settings)
        else {
            return fallback();
        };
        solver.solve();
        if !matches!(solver.solution.status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
            return fallback();
        }
        let mut f = Thrusts::zeros();
        for i in 0..m {
            f[i] = solver.solution.x[i];
        }
        let mut out = self.clip(f);
        // Saturated means a demand axis is not met, as for the pseudo-inverse.
        let achieved = self.wrench(&out.f);
        out.saturated = (0..4).any(|a| w[a] > 0.0 && (achieved[a] - u[a]).abs() > 1e-3 * (1.0 + u[a].abs()));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hexa() -> Allocator {
        let mut b = SMatrix::<f64, 4, MAX_ROTORS>::zeros();
        for j in 0..6 {
            let phi = (60.0 * j as f64).to_radians();
            let w = if j % 2 == 0 { 0.1 } else { -0.1 };
            b.set_column(j, &Vector4::new(1.0, -0.275 * phi.sin(), 0.275 * phi.cos(), w));
        }
        let mut k = [0.0; MAX_ROTORS];
        k[..6].fill(6.125);
        Allocator::new(&b, &k, 6).expect("allocator")
    }

    #[test]
    fn pinv_reproduces_a_feasible_wrench() {
        let a = hexa();
        let u = Vector4::new(15.0, 0.1, -0.05, 0.02);
        for mode in [Mode::M1, Mode::M2] {
            let out = a.pseudo_inverse(mode, &u);
            assert!(!out.saturated);
            let w = a.wrench(&out.f);
            let rows = if mode == Mode::M1 { 4 } else { 3 };
            for r in 0..rows {
                assert!((w[r] - u[r]).abs() < 1e-9, "{mode}: row {r}");
            }
        }
        let out = a.pseudo_inverse(Mode::M3, &u);
        let w = a.wrench(&out.f);
        assert!((w[1] - u[1]).abs() < 1e-9 && (w[2] - u[2]).abs() < 1e-9 && (w[0] - u[0]).abs() < 1e-9);
    }

    #[test]
    fn clipping_keeps_the_box() {
        let a = hexa();
        let out = a.pseudo_inverse(Mode::M1, &Vector4::new(60.0, 3.0, 0.0, 0.0));
        assert!(out.saturated);
        assert!(out.f.iter().take(6).all(|&f| (0.0..=6.125).contains(&f)));
        assert!(out.f.iter().skip(6).all(|&f| f == 0.0));
    }

    #[test]
    fn qp_matches_pinv_inside_and_respects_the_box() {
        let a = hexa();
        let u = Vector4::new(15.0, 0.1, -0.05, 0.02);
        let p = a.pseudo_inverse(Mode::M1, &u);
        let q = a.qp(Mode::M1, &u);
        assert!((a.wrench(&p.f) - a.wrench(&q.f)).norm() < 1e-4);
        let big = a.qp(Mode::M1, &Vector4::new(36.0, 1.0, 0.0, 0.5));
        assert!(big.f.iter().take(6).all(|&f| (-1e-9..=6.125 + 1e-9).contains(&f)));
    }
}

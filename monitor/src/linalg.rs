//! Small fixed-size linear algebra that nalgebra's const-generic API does not reach
//! without heavy trait bounds, and the one angle wrap every crate uses.

use nalgebra::{SMatrix, SVector};

/// An angle wrapped into [−π, π): yaw errors and innovations take the short way round.
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    a - two_pi * ((a + std::f64::consts::PI) / two_pi).floor()
}

/// Eigen-decomposition of a symmetric N×N matrix by cyclic Jacobi rotations.
/// Returns (eigenvalues, eigenvectors as columns). No allocation; N ≤ 4 converges in a
/// handful of sweeps.
pub fn symmetric_eigen<const N: usize>(a: &SMatrix<f64, N, N>) -> (SVector<f64, N>, SMatrix<f64, N, N>) {
    let mut a = (a + a.transpose()) * 0.5;
    let mut v = SMatrix::<f64, N, N>::identity();
    for _sweep in 0..50 {
        let mut off = 0.0;
        for p in 0..N {
            for q in p + 1..N {
                off += a[(p, q)] * a[(p, q)];
            }
        }
        let scale: f64 = (0..N).map(|i| a[(i, i)] * a[(i, i)]).sum();
        if off <= 1e-30 * scale || off == 0.0 {
            break;
        }
        for p in 0..N {
            for q in p + 1..N {
                let apq = a[(p, q)];
                if apq == 0.0 {
                    continue;
                }
                let theta = (a[(q, q)] - a[(p, p)]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..N {
                    let (akp, akq) = (a[(k, p)], a[(k, q)]);
                    a[(k, p)] = c * akp - s * akq;
                    a[(k, q)] = s * akp + c * akq;
                }
                for k in 0..N {
                    let (apk, aqk) = (a[(p, k)], a[(q, k)]);
                    a[(p, k)] = c * apk - s * aqk;
                    a[(q, k)] = s * apk + c * aqk;
                }
                for k in 0..N {
                    let (vkp, vkq) = (v[(k, p)], v[(k, q)]);
                    v[(k, p)] = c * vkp - s * vkq;
                    v[(k, q)] = s * vkp + c * vkq;
                }
            }
        }
    }
    (SVector::from_fn(|i, _| a[(i, i)]), v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix4;

    #[test]
    fn jacobi_reconstructs() {
        let m = Matrix4::new(4.0, 1.0, 0.5, 0.0, 1.0, 3.0, 0.2, 0.1, 0.5, 0.2, 2.0, 0.3, 0.0, 0.1, 0.3, 1.0);
        let (l, v) = symmetric_eigen(&m);
        let back = v * Matrix4::from_diagonal(&l) * v.transpose();
        assert!((back - m).norm() < 1e-12, "{back} vs {m}");
        let mut sorted: Vec<f64> = l.iter().copied().collect();
        sorted.sort_by(f64::total_cmp);
        let reference = m.symmetric_eigenvalues();
        let mut r: Vec<f64> = reference.iter().copied().collect();
        r.sort_by(f64::total_cmp);
        for (a, b) in sorted.iter().zip(&r) {
            assert!((a - b).abs() < 1e-12);
        }
    }

    #[test]
    fn diagonal_and_zero() {
        let (l, _) = symmetric_eigen(&SMatrix::<f64, 2, 2>::zeros());
        assert_eq!(l, SVector::<f64, 2>::zeros());
        let (l, _) = symmetric_eigen(&SMatrix::<f64, 3, 3>::from_diagonal(&SVector::from([3.0, 1.0, 2.0])));
        assert_eq!(l, SVector::from([3.0, 1.0, 2.0]));
    }
}

//! Small dense linear solves: the complex Hermitian positive definite system of the joint
//! amplitudes (Cholesky with a relative ridge) and the real 3 × 3 Gauss–Newton system.

use super::C64;
use glam::{DMat3, DVec3};

/// Solves the Hermitian positive definite system `G x = b` (row-major `n × n`) by Cholesky,
/// with a relative ridge; `None` when it is not positive definite.
pub(super) fn solve_hermitian(g: &[C64], n: usize, b: &[C64]) -> Option<Vec<C64>> {
    let ridge = 1e-10 * (0..n).map(|i| g[i * n + i].re).fold(0.0, f64::max);
    // Lower factor L (row-major), G = L Lᴴ.
    let mut l = vec![C64::new(0.0, 0.0); n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = g[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k].conj();
            }
            if i == j {
                let d = s.re + ridge;
                if d.is_nan() || d <= 0.0 {
                    return None;
                }
                l[i * n + i] = C64::new(d.sqrt(), 0.0);
            } else {
                l[i * n + j] = s / l[j * n + j].re;
            }
        }
    }
    let mut y = vec![C64::new(0.0, 0.0); n];
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * y[k];
        }
        y[i] = s / l[i * n + i].re;
    }
    let mut x = vec![C64::new(0.0, 0.0); n];
    for i in (0..n).rev() {
        let mut s = y[i];
        for k in i + 1..n {
            s -= l[k * n + i].conj() * x[k];
        }
        x[i] = s / l[i * n + i].re;
    }
    Some(x)
}

/// Solves the real symmetric 3 × 3 system `m x = g`; `None` when singular.
pub(super) fn solve3(m: &[[f64; 3]; 3], g: [f64; 3]) -> Option<[f64; 3]> {
    let mat = DMat3::from_cols_array_2d(m);
    let scale = m[0][0].abs().max(m[1][1].abs()).max(m[2][2].abs());
    let det = mat.determinant();
    if det.is_nan() || det.abs() <= 1e-14 * scale * scale * scale {
        return None;
    }
    let x = mat.inverse() * DVec3::from(g);
    x.is_finite().then(|| x.to_array())
}

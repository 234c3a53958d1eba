//! Refinement of one component on the exact wideband model: Levenberg–Marquardt (Gauss–Newton
//! by variable projection) on the concentrated likelihood `|s(θ)ᴴ r|² / S0`, in the distance
//! and two tangent-plane coordinates of the direction.

use super::phasor::Phasors;
use super::solve::solve3;
use super::sphere::tangent_basis;
use super::{C64, Extractor};
use glam::DVec3;

/// Convergence of the refinement: squared step length in CRLB standard deviations.
pub(super) const STEP_TOLERANCE: f64 = 1e-2;

/// Result of a refinement: distance, direction, `sᴴ r`.
pub(super) struct Refined {
    pub(super) d: f64,
    pub(super) u: DVec3,
    pub(super) z: C64,
}

impl Extractor {
    /// The damped Gauss–Newton step from `sᴴ r = z` and the correlations `w`, and its squared
    /// length in CRLB standard deviations `2 δᵀ M δ / σ²`.
    pub(super) fn gn_step(
        &self,
        z: C64,
        w: [C64; 3],
        e1: DVec3,
        e2: DVec3,
        lambda: f64,
        sigma2: f64,
    ) -> Option<([f64; 3], f64)> {
        let alpha = z / self.s0;
        let a2 = alpha.norm_sqr();
        if a2.is_nan() || a2 <= 0.0 {
            return None;
        }
        // g_i = Re(−j conj(α) W_i).
        let g = w.map(|wi| (C64::new(0.0, -1.0) * alpha.conj() * wi).re);
        let q = self.q_matrix(e1, e2);
        let mut m = [[0.0; 3]; 3];
        let dmax = (0..3).map(|i| q[i][i]).fold(0.0, f64::max);
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] = a2 * q[i][j];
            }
            m[i][i] += a2 * lambda * (q[i][i] + 1e-9 * dmax);
        }
        let step = solve3(&m, g)?;
        let mut quad = 0.0;
        for i in 0..3 {
            for j in 0..3 {
                quad += step[i] * a2 * q[i][j] * step[j];
            }
        }
        Some((step, 2.0 * quad / sigma2))
    }

    /// Levenberg–Marquardt on the concentrated likelihood `|s(θ)ᴴ r|² / S0` from `(d, u)`.
    pub(super) fn refine(
        &self,
        ph: &mut Phasors,
        r: (&[f64], &[f64]),
        d: f64,
        u: DVec3,
        sigma2: f64,
    ) -> Refined {
        let u = u.normalize();
        let (e1, e2) = tangent_basis(u);
        let start = self.evaluate(ph, r, d, u, e1, e2);
        self.refine_from(ph, r, d, u, start, sigma2)
    }

    /// [`Self::refine`] given the evaluation `(z, w)` at the start `(d, u)` (`u` unit).
    pub(super) fn refine_from(
        &self,
        ph: &mut Phasors,
        r: (&[f64], &[f64]),
        d: f64,
        u: DVec3,
        start: (C64, [C64; 3]),
        sigma2: f64,
    ) -> Refined {
        let (mut d, mut u) = (d, u);
        let (mut e1, mut e2) = tangent_basis(u);
        let (mut z, mut w) = start;
        let mut lambda = 1e-3;
        let mut evals = 1;
        while evals < self.params.max_iterations {
            let Some((step, quad)) = self.gn_step(z, w, e1, e2, lambda, sigma2) else {
                break;
            };
            if quad < STEP_TOLERANCE {
                break;
            }
            let nd = d + step[0];
            let nu = (u + step[1] * e1 + step[2] * e2).normalize();
            let (ne1, ne2) = tangent_basis(nu);
            let (nz, nw) = self.evaluate(ph, r, nd, nu, ne1, ne2);
            evals += 1;
            if nz.norm_sqr() > z.norm_sqr() {
                (d, u, e1, e2, z, w) = (nd, nu, ne1, ne2, nz, nw);
                lambda = (lambda * 0.1).max(1e-9);
            } else {
                lambda *= 10.0;
                if lambda > 1e6 {
                    break;
                }
            }
        }
        Refined { d, u, z }
    }
}

//! The Cramér–Rao bound of one path: the matrix `Q = Σ (φ_i − φ̄_i)(φ_k − φ̄_k)` of the phase
//! derivatives (closed form, separable over antennas and subcarriers), shared by the bound, the
//! Gauss–Newton step and the threshold's metric, and the variances of distance, azimuth and
//! elevation from its inverse.

use super::Extractor;
use super::sphere::tangent_basis;
use glam::{DMat3, DVec3};
use std::f64::consts::{PI, TAU};

impl Extractor {
    /// The CRLB variances `(distance, az, el)` of a single path with amplitude `alpha` from
    /// direction `u` (unit, body frame) in noise of variance `noise_variance`.
    pub fn crlb(&self, u: DVec3, alpha: [f64; 2], noise_variance: f64) -> (f64, f64, f64) {
        let a2 = alpha[0] * alpha[0] + alpha[1] * alpha[1];
        let (e1, e2) = tangent_basis(u);
        let q = self.q_matrix(e1, e2);
        let max_az = PI * PI / 3.0;
        let max_el = PI * PI / 12.0;
        let scale = noise_variance / (2.0 * a2);
        let m = DMat3::from_cols_array_2d(&q);
        let det = m.determinant();
        let tiny = 1e-12 * q[0][0] * q[1][1].max(q[2][2]).powi(2);
        if a2.is_nan() || a2 <= 0.0 || det.is_nan() || det.abs() <= tiny {
            // Angles not identifiable: delay from its own block (the Schur complement is
            // not available).
            return (scale / q[0][0], max_az, max_el);
        }
        let cov = m.inverse() * scale;
        let var_d = cov.x_axis.x;
        let ce = [[cov.y_axis.y, cov.z_axis.y], [cov.y_axis.z, cov.z_axis.z]];
        let quad = |g: DVec3| {
            let j = [g.dot(e1), g.dot(e2)];
            j[0] * (ce[0][0] * j[0] + ce[0][1] * j[1]) + j[1] * (ce[1][0] * j[0] + ce[1][1] * j[1])
        };
        let h2 = u.x * u.x + u.z * u.z;
        let var_az = if h2 > 1e-12 {
            quad(DVec3::new(u.z, 0.0, -u.x) / h2).min(max_az)
        } else {
            max_az
        };
        let var_el = if h2 > 1e-12 {
            quad(DVec3::new(0.0, -1.0 / h2.sqrt(), 0.0)).min(max_el)
        } else {
            max_el
        };
        (var_d, var_az, var_el)
    }

    /// `Σ_{a,n} (φ_i − φ̄_i)(φ_k − φ̄_k)` for θ = (d, ε1, ε2) (see the module doc).
    pub(super) fn q_matrix(&self, e1: DVec3, e2: DVec3) -> [[f64; 3]; 3] {
        let a_n = self.antennas as f64;
        let h: Vec<[f64; 3]> = self
            .array
            .positions_body
            .iter()
            .map(|r| [-1.0, e1.dot(*r), e2.dot(*r)])
            .collect();
        let mut mean = [0.0; 3];
        for v in &h {
            for i in 0..3 {
                mean[i] += v[i] / a_n;
            }
        }
        let n = self.subcarriers as f64;
        let k = (TAU / self.c).powi(2);
        let mut q = [[0.0; 3]; 3];
        for v in &h {
            for i in 0..3 {
                for j in 0..3 {
                    q[i][j] += k
                        * (n * self.fbar * self.fbar * (v[i] - mean[i]) * (v[j] - mean[j])
                            + self.d2 * v[i] * v[j]);
                }
            }
        }
        q
    }
}

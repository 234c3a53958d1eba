//! Planar per-pixel depth ([`super::RasterParams::planar_depth`]): each Gaussian's depth at a
//! pixel is taken on the plane of its highest density along the pixel's ray, linearised about
//! the centre ray, instead of its centre's depth at every pixel it covers.
//!
//! Along the ray d = (x, y, 1) of normalised image coordinates, a Gaussian with camera-frame
//! mean μ and covariance Σ (precision P = Σ⁻¹) is densest at t*(d) = dᵀPμ / dᵀPd, whose
//! z-depth is t* itself. At the centre ray d₀ = μ / μ_z, t* = μ_z and ∂t*/∂d = −(μ_z² / q) Pμ
//! with q = μᵀPμ, so per pixel
//!
//! z(u, v) = μ_z + s · (u − u₀, v − v₀),  s = (σ_x μ_z / f_x, σ_y μ_z / f_y),
//! σ = −(μ_z / q) (Pμ)_{x,y} = ∂ ln z / ∂(x, y).
//!
//! For a Gaussian flattened on a surface with normal n, σ = −n_xy / (n · d₀), the surface's own
//! depth gradient, so overlapping blobs on a slanted wall all render, to first order, the wall's
//! depth at a pixel, and compositing order no longer biases it. σ is saturated smoothly,
//! σ' = σ / √(1 + |σ|² / K²) with K = [`SLOPE_LIMIT`] (on the optical axis, a surface inclined
//! by about 76°), so that a blob seen edge-on cannot throw its depth far across its footprint.
//!
//! The depth is linear in the offset: on a flat Gaussian the exact plane depth is
//! μ_z / (1 − σ·Δ) (Δ the offset in normalised coordinates), so the linear form lies in front
//! of it by about μ_z (σ·Δ)², negligible across a small footprint and a few per cent at the
//! edge of a large, steep one. It is not clamped: far out in a large Gaussian's footprint it
//! can fall below the near plane.
//!
//! [`DepthSlope`] takes P, which callers build from the Gaussian's axes and scales (P = A S⁻² Aᵀ,
//! A = W R its axes in the camera frame) rather than by inverting Σ, and holds what the
//! derivatives need: the reverse mode for the backward pass (∂L/∂μ and ∂L/∂P), and the forward
//! mode for the pose Jacobian (a camera rotation ω changes P by [ω]×P − P[ω]×). Both are checked
//! against finite differences in the tests below and end to end in `splat/tests/raster_cpu.rs`.

use nalgebra::{Matrix3, Vector3};

/// K: the saturation of the normalised slope (tan 76°).
pub const SLOPE_LIMIT: f64 = 4.0;

/// One Gaussian's depth slope and the intermediates of its derivatives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthSlope {
    /// ∂z/∂u and ∂z/∂v, metres per pixel.
    pub slope: [f64; 2],
    mu: Vector3<f64>,
    p: Matrix3<f64>,
    v: Vector3<f64>,
    q: f64,
    h: f64,
    sigma: [f64; 2],
    r: f64,
    sat: [f64; 2],
    f: [f64; 2],
}

/// The precision matrix A S⁻² Aᵀ of a Gaussian with axes `a` (columns, orthonormal) and
/// scales `scale`.
pub fn precision(a: &Matrix3<f64>, scale: &[f64; 3]) -> Matrix3<f64> {
    let d = Matrix3::from_diagonal(&Vector3::from(scale.map(|s| 1.0 / (s * s))));
    let p = a * d * a.transpose();
    0.5 * (p + p.transpose())
}

impl DepthSlope {
    /// The slope of a Gaussian with camera-frame mean `mu` and precision matrix `p` (symmetric)
    /// under focal lengths `fx`, `fy`; `None` (a flat depth, no derivatives) where the result
    /// is not finite.
    pub fn new(mu: &Vector3<f64>, p: &Matrix3<f64>, fx: f64, fy: f64) -> Option<Self> {
        let v = p * mu;
        let q = mu.dot(&v);
        if !(q > 0.0 && q.is_finite()) {
            return None;
        }
        let h = -mu.z / q;
        let sigma = [h * v.x, h * v.y];
        let r = (1.0 + (sigma[0] * sigma[0] + sigma[1] * sigma[1]) / (SLOPE_LIMIT * SLOPE_LIMIT))
            .sqrt();
        let sat = [sigma[0] / r, sigma[1] / r];
        let slope = [sat[0] * mu.z / fx, sat[1] * mu.z / fy];
        if !(slope.iter().all(|s| s.is_finite())) {
            return None;
        }
        Some(Self {
            slope,
            mu: *mu,
            p: *p,
            v,
            q,
            h,
            sigma,
            r,
            sat,
            f: [fx, fy],
        })
    }

    /// The precision matrix P.
    pub fn precision(&self) -> &Matrix3<f64> {
        &self.p
    }

    /// ∂σ'/∂σ applied to `x` (symmetric).
    fn saturation_derivative(&self, x: [f64; 2]) -> [f64; 2] {
        let [sx, sy] = self.sigma;
        let k2r3 = SLOPE_LIMIT * SLOPE_LIMIT * self.r * self.r * self.r;
        let dot = sx * x[0] + sy * x[1];
        [
            x[0] / self.r - sx * dot / k2r3,
            x[1] / self.r - sy * dot / k2r3,
        ]
    }

    /// Reverse mode: ∂L/∂μ and ∂L/∂P (symmetric) from ∂L/∂slope.
    pub fn backward(&self, g_slope: [f64; 2]) -> (Vector3<f64>, Matrix3<f64>) {
        let mu = &self.mu;
        let mz = mu.z;
        let g_sat = [g_slope[0] * mz / self.f[0], g_slope[1] * mz / self.f[1]];
        let g_mz_direct =
            g_slope[0] * self.sat[0] / self.f[0] + g_slope[1] * self.sat[1] / self.f[1];
        let g_sigma = self.saturation_derivative(g_sat);
        let a = Vector3::new(g_sigma[0], g_sigma[1], 0.0);
        let av = a.dot(&self.v);
        let q2 = self.q * self.q;
        let mut g_mu = self.h * (self.p * a) + (2.0 * av * mz / q2) * self.v;
        g_mu.z += g_mz_direct - av / self.q;
        let g_p = self.h * a * mu.transpose() + (av * mz / q2) * mu * mu.transpose();
        (g_mu, 0.5 * (g_p + g_p.transpose()))
    }

    /// Forward mode: the slope's differential for a change `d_mu` of the mean and `dp` of the
    /// precision matrix.
    pub fn differential(&self, d_mu: &Vector3<f64>, dp: &Matrix3<f64>) -> [f64; 2] {
        let mu = &self.mu;
        let mz = mu.z;
        let dv = dp * mu + self.p * d_mu;
        let dq = 2.0 * self.v.dot(d_mu) + mu.dot(&(dp * mu));
        let dh = -d_mu.z / self.q + mz * dq / (self.q * self.q);
        let d_sigma = [dh * self.v.x + self.h * dv.x, dh * self.v.y + self.h * dv.y];
        let d_sat = self.saturation_derivative(d_sigma);
        [
            (d_sat[0] * mz + self.sat[0] * d_mu.z) / self.f[0],
            (d_sat[1] * mz + self.sat[1] * d_mu.z) / self.f[1],
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sym(m: Matrix3<f64>) -> Matrix3<f64> {
        0.5 * (m + m.transpose())
    }

    /// Orthonormal axes whose third is `n`.
    fn frame(n: Vector3<f64>) -> Matrix3<f64> {
        let n = n.normalize();
        let t1 = n.cross(&Vector3::x()).normalize();
        let t2 = n.cross(&t1);
        Matrix3::from_columns(&[t1, t2, n])
    }

    /// A Gaussian flattened on the plane n·X = c renders that plane's depth gradient.
    #[test]
    fn a_flat_gaussian_on_a_slanted_plane_has_the_planes_depth_gradient() {
        let n = Vector3::new(0.3, -0.2, -1.0).normalize();
        let mu = Vector3::new(0.1, 0.05, 2.0);
        // 5 cm across the surface, 0.5 mm along its normal.
        let p = precision(&frame(n), &[0.05, 0.05, 0.0005]);
        let (fx, fy) = (80.0, 80.0);
        let s = DepthSlope::new(&mu, &p, fx, fy).unwrap();
        // The plane's depth along the ray of pixel offset (du, dv) from the centre.
        let c = n.dot(&mu);
        let depth = |du: f64, dv: f64| {
            let d = Vector3::new(mu.x / mu.z + du / fx, mu.y / mu.z + dv / fy, 1.0);
            c / n.dot(&d)
        };
        let e = 1e-4;
        let gx = (depth(e, 0.0) - depth(-e, 0.0)) / (2.0 * e);
        let gy = (depth(0.0, e) - depth(0.0, -e)) / (2.0 * e);
        // The saturation is below 1 % at this inclination.
        assert!(
            (s.slope[0] - gx).abs() < 0.01 * gx.abs().max(1e-4),
            "{:?} {gx}",
            s.slope
        );
        assert!(
            (s.slope[1] - gy).abs() < 0.01 * gy.abs().max(1e-4),
            "{:?} {gy}",
            s.slope
        );
    }

    /// A mean and a precision matrix of a general Gaussian.
    fn case() -> (Vector3<f64>, Matrix3<f64>) {
        let mu = Vector3::new(0.3, -0.2, 1.7);
        let a = Matrix3::new(0.04, 0.01, -0.02, 0.0, 0.03, 0.015, 0.01, -0.005, 0.012);
        let sigma = a * a.transpose() + Matrix3::identity() * 1e-5;
        (mu, sym(sigma.try_inverse().unwrap()))
    }

    #[test]
    fn the_reverse_mode_matches_finite_differences() {
        let (mu, p) = case();
        let (fx, fy) = (90.0, 70.0);
        let w = [0.7, -1.3];
        let loss = |m: &Vector3<f64>, p: &Matrix3<f64>| {
            let d = DepthSlope::new(m, p, fx, fy).unwrap();
            w[0] * d.slope[0] + w[1] * d.slope[1]
        };
        let (g_mu, g_p) = DepthSlope::new(&mu, &p, fx, fy).unwrap().backward(w);
        let e = 1e-7;
        for i in 0..3 {
            let mut a = mu;
            let mut b = mu;
            a[i] += e;
            b[i] -= e;
            let fd = (loss(&a, &p) - loss(&b, &p)) / (2.0 * e);
            assert!(
                (fd - g_mu[i]).abs() < 1e-6 * (1.0 + fd.abs()),
                "mu {i}: {fd} {}",
                g_mu[i]
            );
        }
        // P's entries are of the order of 10³: steps of 10⁻³.
        let e = 1e-3;
        for i in 0..3 {
            for j in 0..3 {
                let mut d = Matrix3::zeros();
                d[(i, j)] = e;
                let d = sym(d) * 2.0;
                let fd = (loss(&mu, &(p + d)) - loss(&mu, &(p - d))) / (2.0 * e);
                // dL = Σ G_ij dP_ij over the symmetric perturbation.
                let an = (g_p.component_mul(&(d / e))).sum();
                assert!(
                    (fd - an).abs() < 1e-6 * (1.0 + fd.abs()),
                    "P {i}{j}: {fd} {an}"
                );
            }
        }
    }

    #[test]
    fn the_forward_mode_matches_finite_differences() {
        let (mu, p) = case();
        let (fx, fy) = (90.0, 70.0);
        let d_mu = Vector3::new(0.2, -0.4, 0.3);
        let dp = sym(Matrix3::new(1.0, 0.3, -0.2, 0.1, 0.5, 0.4, -0.3, 0.2, 0.8)) * 100.0;
        let s0 = DepthSlope::new(&mu, &p, fx, fy).unwrap();
        let an = s0.differential(&d_mu, &dp);
        let e = 1e-6;
        let a = DepthSlope::new(&(mu + e * d_mu), &(p + e * dp), fx, fy).unwrap();
        let b = DepthSlope::new(&(mu - e * d_mu), &(p - e * dp), fx, fy).unwrap();
        for k in 0..2 {
            let fd = (a.slope[k] - b.slope[k]) / (2.0 * e);
            assert!(
                (fd - an[k]).abs() < 1e-6 * (1.0 + fd.abs()),
                "{k}: {fd} {}",
                an[k]
            );
        }
    }

    /// A camera rotation ω turns P into exp(ω×) P exp(ω×)ᵀ: the differential [ω]×P − P[ω]×.
    #[test]
    fn a_rotation_changes_the_precision_by_the_commutator() {
        let (_, p) = case();
        let w = Vector3::new(0.3, -0.1, 0.2);
        let wx = crate::lie::skew(&w);
        let e = 1e-6;
        let rot = |t: f64| nalgebra::Rotation3::from_scaled_axis(w * t).into_inner();
        let fd = (rot(e) * p * rot(e).transpose() - rot(-e) * p * rot(-e).transpose()) / (2.0 * e);
        let an = wx * p - p * wx;
        assert!((fd - an).norm() < 1e-6 * an.norm(), "{fd} {an}");
    }

    #[test]
    fn a_blob_seen_edge_on_saturates() {
        // A disc whose normal is nearly perpendicular to the view ray.
        let n = Vector3::new(1.0, 0.0, -0.02);
        let mu = Vector3::new(0.0, 0.0, 2.0);
        let p = precision(&frame(n), &[0.05, 0.05, 1e-4]);
        let s = DepthSlope::new(&mu, &p, 80.0, 80.0).unwrap();
        // |σ'| < K, so |slope| < K μ_z / f.
        let limit = SLOPE_LIMIT * mu.z / 80.0;
        assert!(
            s.slope[0].abs() < limit && s.slope[0].abs() > 0.9 * limit,
            "{:?}",
            s.slope
        );
    }
}

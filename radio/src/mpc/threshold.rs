//! The detection threshold: the Lipschitz–Killing curvatures of the search domain (delay window
//! × sphere) in the metric of the noise field, the expected Euler characteristic of its
//! excursion sets (Worsley 1994, χ² field with 2 degrees of freedom) as the false-alarm
//! probability, and the threshold that makes it equal `pfa` (bisection).

use super::Extractor;
use super::sphere::tangent_basis;
use glam::DMat3;
use std::f64::consts::{PI, TAU};

impl Extractor {
    /// Sets the curvatures of the search window (`window` metres × the sphere) and the
    /// threshold that makes [`Self::false_alarm_probability`] equal `pfa`.
    pub(super) fn with_threshold(mut self, window: f64) -> Self {
        // Λ = Q / S0: the covariance of the derivatives of the unit-variance field.
        let (mut area, mut volume) = (0.0, 0.0);
        for &u in &self.grid {
            let (e1, e2) = tangent_basis(u);
            let q = self.q_matrix(e1, e2).map(|row| row.map(|v| v / self.s0));
            area += (q[1][1] * q[2][2] - q[1][2] * q[2][1]).max(0.0).sqrt();
            volume += DMat3::from_cols_array_2d(&q).determinant().max(0.0).sqrt();
        }
        let sphere = 4.0 * PI / self.grid.len() as f64;
        let length = window * TAU * (self.d2 / self.subcarriers as f64).sqrt() / self.c;
        // Interval × sphere: L_0 = χ = 2, L_1 = 2 · length, L_2 = area, L_3 = volume.
        self.curvatures = [2.0, 2.0 * length, area * sphere, window * volume * sphere];
        let (mut lo, mut hi) = (0.0, 1e3);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if self.false_alarm_probability(mid) > self.params.pfa {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        self.threshold = hi;
        self
    }

    /// The expected Euler characteristic of the excursion set `{T > eta}` of the noise-only
    /// statistic over the search domain: `e^−η [L_0 + L_1 √(t/2π) + L_2 (t − 1)/2π +
    /// L_3 t^−½ (t² − 3t)/(2π)^{3/2}]`, `t = 2η` (χ²₂ field, Worsley 1994), an approximation
    /// of the probability that noise alone exceeds `eta` anywhere (accurate for small values).
    pub fn false_alarm_probability(&self, eta: f64) -> f64 {
        let t = 2.0 * eta;
        let l = &self.curvatures;
        let rho = [
            1.0,
            (t / TAU).sqrt(),
            (t - 1.0) / TAU,
            if t > 0.0 {
                (t * t - 3.0 * t) / (t.sqrt() * TAU.powf(1.5))
            } else {
                0.0
            },
        ];
        (-eta).exp() * l.iter().zip(rho).map(|(l, r)| l * r).sum::<f64>()
    }

    /// The Lipschitz–Killing curvatures `[L_0, L_1, L_2, L_3]` of the search domain (window ×
    /// sphere) in the metric of the noise field (see the module doc).
    pub fn curvatures(&self) -> [f64; 4] {
        self.curvatures
    }
}

//! Directions on the unit sphere: the tangent basis of a direction (the refinement's
//! coordinates) and the Fibonacci grid of the coarse direction search.

use glam::DVec3;
use std::f64::consts::PI;

/// Two unit vectors completing `u` to an orthonormal basis.
pub(super) fn tangent_basis(u: DVec3) -> (DVec3, DVec3) {
    let a = if u.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    let e1 = (a - a.dot(u) * u).normalize();
    (e1, u.cross(e1))
}

/// `n` roughly uniform unit vectors (Fibonacci sphere).
pub(super) fn fibonacci_sphere(n: usize) -> Vec<DVec3> {
    let golden = PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let (s, c) = (golden * i as f64).sin_cos();
            DVec3::new(r * c, r * s, z)
        })
        .collect()
}

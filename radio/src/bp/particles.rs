//! Particle-cloud helpers of the filter: predicted measurements and their moments, the
//! new-PVA constant, kernel regularisation, the spread floor, shuffles and weighted moments.

use super::{MeasModel, wrap};
use crate::measurement::aoa_of;
use crate::rng::Rng;
use glam::{DMat3, DVec3};
use std::f64::consts::TAU;

/// ∫ f(z | x, a) da over the VA position: the Jacobian of the measurement coordinates (a ring
/// 2πd in 2D, d² cos(el) for range + angles, a sphere 4πd² for a 3D range).
pub(super) fn new_pva_constant(dim: usize, mm: &MeasModel) -> f64 {
    let d = mm.z[0].max(1e-3);
    match (dim, mm.n) {
        (2, _) => TAU * d,
        (_, 3) => d * d * mm.z[2].cos().max(1e-6),
        _ => 2.0 * TAU * d * d,
    }
}

/// The measurement (distance, az, el) of a VA at offset `d` from the agent; `rt` is the
/// world-to-body rotation.
#[inline]
pub(super) fn measure(d: DVec3, angles: bool, rt: &DMat3) -> [f64; 3] {
    if angles {
        let (az, el) = aoa_of(*rt * d);
        [d.length(), az, el]
    } else {
        [d.length(), 0.0, 0.0]
    }
}

/// Weighted mean and variance of predicted measurements (azimuth as a circular quantity);
/// `w` sums to one (a single weight: all particles equal).
pub(super) fn moments(h: &[[f64; 3]], w: &[f64], angles: bool) -> ([f64; 3], [f64; 3]) {
    let uniform = 1.0 / h.len().max(1) as f64;
    let wt = |i: usize| if w.len() == h.len() { w[i] } else { uniform };
    let mut mean = [0.0; 3];
    let (mut s, mut c) = (0.0, 0.0);
    for (i, v) in h.iter().enumerate() {
        let wi = wt(i);
        mean[0] += wi * v[0];
        mean[2] += wi * v[2];
        if angles {
            s += wi * v[1].sin();
            c += wi * v[1].cos();
        }
    }
    mean[1] = if angles { s.atan2(c) } else { 0.0 };
    let mut var = [0.0; 3];
    for (i, v) in h.iter().enumerate() {
        let wi = wt(i);
        var[0] += wi * (v[0] - mean[0]).powi(2);
        var[1] += wi * wrap(v[1] - mean[1]).powi(2);
        var[2] += wi * (v[2] - mean[2]).powi(2);
    }
    (mean, var)
}

/// Regularised-particle-filter jitter: Gaussian noise with `factor` × Silverman's bandwidth
/// times the cloud's covariance (Cholesky factor of the sample covariance).
pub(super) fn jitter(particles: &mut [DVec3], dim: usize, factor: f64, rng: &mut Rng) {
    let n = particles.len();
    if n < 2 {
        return;
    }
    let (_, c) = mean_cov(particles);
    let h = factor * (4.0 / ((dim as f64 + 2.0) * n as f64)).powf(1.0 / (dim as f64 + 4.0));
    // Cholesky of the 3×3 (2×2 in 2D) covariance with a tiny ridge.
    let m = |r: usize, k: usize| c[r * 3 + k] + if r == k { 1e-12 } else { 0.0 };
    let mut l = [[0.0f64; 3]; 3];
    for r in 0..dim {
        for k in 0..=r {
            let mut s = m(r, k);
            for q in 0..k {
                s -= l[r][q] * l[k][q];
            }
            l[r][k] = if r == k {
                s.max(0.0).sqrt()
            } else {
                s / l[k][k].max(1e-300)
            };
        }
    }
    for a in particles.iter_mut() {
        let z = [
            rng.normal(),
            rng.normal(),
            if dim == 3 { rng.normal() } else { 0.0 },
        ];
        let mut d = [0.0; 3];
        for r in 0..dim {
            for k in 0..=r {
                d[r] += l[r][k] * z[k];
            }
        }
        *a += DVec3::from(d) * h;
    }
}

/// Adds isotropic Gaussian noise to `particles` so that their per-axis variance (trace / dim)
/// reaches `floor`²; a cloud already that wide is left alone.
pub(super) fn raise_spread(particles: &mut [DVec3], dim: usize, floor: f64, rng: &mut Rng) {
    let (_, c) = mean_cov(particles);
    let var = (c[0] + c[4] + c[8]) / dim as f64;
    let add = floor * floor - var;
    if add <= 0.0 {
        return;
    }
    let sd = add.sqrt();
    for a in particles.iter_mut() {
        *a += DVec3::new(
            rng.normal(),
            rng.normal(),
            if dim == 3 { rng.normal() } else { 0.0 },
        ) * sd;
    }
}

/// Fisher–Yates shuffle.
pub(super) fn shuffle<T>(v: &mut [T], rng: &mut Rng) {
    for i in (1..v.len()).rev() {
        let k = ((rng.uniform() * (i + 1) as f64) as usize).min(i);
        v.swap(i, k);
    }
}

/// The same permutation applied to two slices.
pub(super) fn shuffle2<T, U>(a: &mut [T], b: &mut [U], rng: &mut Rng) {
    for i in (1..a.len()).rev() {
        let k = ((rng.uniform() * (i + 1) as f64) as usize).min(i);
        a.swap(i, k);
        b.swap(i, k);
    }
}

/// Weighted mean and row-major covariance (`w` sums to one).
pub fn weighted_mean_cov(p: &[DVec3], w: &[f64]) -> (DVec3, [f64; 9]) {
    if w.len() != p.len() {
        return mean_cov(p);
    }
    let m = p.iter().zip(w).map(|(x, wi)| *x * *wi).sum::<DVec3>();
    let mut c = [0.0; 9];
    for (x, wi) in p.iter().zip(w) {
        let d = (*x - m).to_array();
        for r in 0..3 {
            for k in 0..3 {
                c[r * 3 + k] += wi * d[r] * d[k];
            }
        }
    }
    (m, c)
}

/// Mean and row-major covariance of a particle cloud.
pub fn mean_cov(p: &[DVec3]) -> (DVec3, [f64; 9]) {
    let n = p.len().max(1) as f64;
    let m = p.iter().copied().sum::<DVec3>() / n;
    let mut c = [0.0; 9];
    for x in p {
        let d = (*x - m).to_array();
        for r in 0..3 {
            for k in 0..3 {
                c[r * 3 + k] += d[r] * d[k];
            }
        }
    }
    for v in &mut c {
        *v /= n;
    }
    (m, c)
}

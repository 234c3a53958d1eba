//! Spectral-aware pose-graph reasoning (SA-PGO, after MipSLAM):
//!
//! - the **spectral signature** of keyframe i: its 6-D pose signal (translation and rotation
//!   vector relative to the window's first pose) over a sliding window of N_w keyframes (default
//!   25, warm-up 8), smoothed by a 3-tap moving average, mean removed, Hann-windowed, zero-padded
//!   to 64 and transformed (rustfft); per channel the power-spectrum centroid in cycles/keyframe;
//! - **spectral coherence** C_ij = exp(−‖s_i − s_j‖² / 2σ_c²) and the **edge weight**
//!   S_ij = β_c C_ij + β_g G_ij, with G_ij = exp(−½(d_ij/d₀)²) · exp(−½(θ_ij/θ₀)²) the geometric
//!   regularity of the relative motion (distance d, rotation angle θ);
//! - the **graph spectrum**: the normalised Laplacian L = I − D^{-1/2} A D^{-1/2} of the weighted
//!   adjacency, its Fiedler value λ₂ (algebraic connectivity) and vector, dense (faer
//!   self-adjoint eigensolver) for small graphs and shift-invert Lanczos on L + σI (faer sparse
//!   Cholesky, full reorthogonalisation, explicit restarts, the null vector D^{1/2}1 deflated) for
//!   large ones;
//! - the **connectivity check**: optimise only when the *relative* connectivity
//!   κ = λ₂ / λ₂(Pₙ) ≥ τ, where λ₂(Pₙ) = 1 − cos(π/(n − 1)) is the normalised-Laplacian Fiedler
//!   value of an evenly weighted chain of the same n vertices (an odometry chain with every link
//!   fully trusted has κ = 1 at any size; a loop raises κ towards 4; a link whose confidence
//!   collapses lowers it). An absolute τ on λ₂ would mean a different thing at every graph size
//!   (λ₂ of a chain falls as 1/n²). Below τ, propose edges across the Fiedler cut (nearest vertex
//!   pairs first) to a verifier supplied by the front end, add those it confirms, until κ ≥ τ or
//!   no candidate is left, logging every decision.

mod connectivity;
mod laplacian;

pub use connectivity::{ConnectivityReport, SaPgoParams, Verifier, check_connectivity, sa_pgo};
pub use laplacian::{
    Fiedler, LanczosParams, SpectralError, WeightedGraph, fiedler, fiedler_dense, fiedler_lanczos,
    path_fiedler,
};

use crate::lie::Pose;
use rustfft::FftPlanner;
use rustfft::num_complex::Complex;

/// Parameters of signatures and edge weights.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpectralParams {
    /// Sliding-window length in keyframes.
    pub window: usize,
    /// Keyframes needed before a signature exists.
    pub warmup: usize,
    /// Zero-padded DFT length.
    pub fft_len: usize,
    /// Moving-average width of the smoothing.
    pub smooth: usize,
    /// Scale of the coherence kernel (cycles/keyframe).
    pub sigma_c: f64,
    /// Weight of spectral coherence.
    pub beta_c: f64,
    /// Weight of geometric regularity.
    pub beta_g: f64,
    /// Distance scale of geometric regularity, metres.
    pub d0: f64,
    /// Angle scale of geometric regularity, radians.
    pub theta0: f64,
    /// Coherence assumed while a keyframe has no signature yet (warm-up).
    pub neutral_coherence: f64,
    /// Weight of the edge that a unary position prior puts between its vertex and the ground
    /// node of the Laplacian, for a prior of standard deviation 0 (it falls as
    /// w / (1 + σ²/σ₀²), σ² the mean variance per axis).
    pub prior_weight: f64,
    /// σ₀ of that fall-off, metres.
    pub prior_sigma: f64,
}

impl Default for SpectralParams {
    fn default() -> Self {
        Self {
            window: 25,
            warmup: 8,
            fft_len: 64,
            smooth: 3,
            sigma_c: 0.05,
            beta_c: 0.5,
            beta_g: 0.5,
            d0: 1.0,
            theta0: 0.5,
            neutral_coherence: 1.0,
            prior_weight: 0.5,
            prior_sigma: 0.05,
        }
    }
}

/// Per-channel power-spectrum centroids of a window of poses (cycles per keyframe, in [0, ½]).
pub fn signature(window: &[Pose], params: &SpectralParams) -> [f64; 6] {
    let n = window.len();
    let mut out = [0.0; 6];
    if n < 2 {
        return out;
    }
    let base = window[0].inverse();
    let signal: Vec<[f64; 6]> = window
        .iter()
        .map(|p| {
            let rel = base * p;
            let t = rel.translation.vector;
            let r = rel.rotation.scaled_axis();
            [t.x, t.y, t.z, r.x, r.y, r.z]
        })
        .collect();
    let len = params.fft_len.max(n).next_power_of_two();
    let fft = FftPlanner::<f64>::new().plan_fft_forward(len);
    let half = params.smooth / 2;
    for (ch, slot) in out.iter_mut().enumerate() {
        // Moving-average smoothing with clamped ends.
        let smooth: Vec<f64> = (0..n)
            .map(|k| {
                let (a, b) = (k.saturating_sub(half), (k + half).min(n - 1));
                (a..=b).map(|m| signal[m][ch]).sum::<f64>() / (b - a + 1) as f64
            })
            .collect();
        let mean = smooth.iter().sum::<f64>() / n as f64;
        let mut buf: Vec<Complex<f64>> = vec![Complex::new(0.0, 0.0); len];
        for (k, v) in smooth.iter().enumerate() {
            let hann = 0.5 - 0.5 * (std::f64::consts::TAU * k as f64 / (n - 1) as f64).cos();
            buf[k] = Complex::new((v - mean) * hann, 0.0);
        }
        fft.process(&mut buf);
        let (mut num, mut den) = (0.0, 0.0);
        for (k, c) in buf.iter().enumerate().take(len / 2 + 1) {
            let p = c.norm_sqr();
            num += k as f64 / len as f64 * p;
            den += p;
        }
        *slot = if den > 1e-30 { num / den } else { 0.0 };
    }
    out
}

/// Signatures of every keyframe of a sequence (None during the warm-up).
pub fn signatures(poses: &[Pose], params: &SpectralParams) -> Vec<Option<[f64; 6]>> {
    (0..poses.len())
        .map(|i| {
            let len = (i + 1).min(params.window);
            (len >= params.warmup).then(|| signature(&poses[i + 1 - len..=i], params))
        })
        .collect()
}

/// Spectral coherence of two keyframes.
pub fn coherence(a: Option<&[f64; 6]>, b: Option<&[f64; 6]>, params: &SpectralParams) -> f64 {
    match (a, b) {
        (Some(a), Some(b)) => {
            let d2: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
            (-d2 / (2.0 * params.sigma_c * params.sigma_c)).exp()
        }
        _ => params.neutral_coherence,
    }
}

/// Geometric regularity of the relative motion between two poses.
pub fn regularity(a: &Pose, b: &Pose, params: &SpectralParams) -> f64 {
    let rel = a.inverse() * b;
    let d = rel.translation.vector.norm() / params.d0;
    let t = rel.rotation.angle() / params.theta0;
    (-0.5 * d * d).exp() * (-0.5 * t * t).exp()
}

/// Edge weight S_ij = β_c C_ij + β_g G_ij.
pub fn edge_weight(
    sig: &[Option<[f64; 6]>],
    poses: &[Pose],
    i: usize,
    j: usize,
    params: &SpectralParams,
) -> f64 {
    params.beta_c * coherence(sig[i].as_ref(), sig[j].as_ref(), params)
        + params.beta_g * regularity(&poses[i], &poses[j], params)
}

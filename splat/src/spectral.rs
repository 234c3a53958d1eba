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

use crate::lie::Pose;
use crate::pgo::{LmParams, LmReport, PgoError, PoseGraph, Robust, optimize};
use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Mat, Side};
use nalgebra::Matrix6;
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

/// An undirected graph with positive edge weights (parallel edges add up).
#[derive(Debug, Clone, PartialEq)]
pub struct WeightedGraph {
    /// Number of vertices.
    pub n: usize,
    /// Edges (i, j, w), i ≠ j, w > 0.
    pub edges: Vec<(usize, usize, f64)>,
}

/// Fiedler value and vector.
#[derive(Debug, Clone, PartialEq)]
pub struct Fiedler {
    /// λ₂ of the normalised Laplacian.
    pub value: f64,
    /// Unit eigenvector of λ₂.
    pub vector: Vec<f64>,
    /// `dense` or `lanczos`.
    pub method: &'static str,
    /// Lanczos steps taken (0 for dense).
    pub iterations: usize,
}

/// Errors of the spectral computations.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpectralError {
    /// Fewer than two vertices.
    #[error("a Fiedler value needs at least two vertices, the graph has {0}")]
    TooSmall(usize),
    /// An edge is out of range or has a bad weight.
    #[error("edge ({0}, {1}) with weight {2} is invalid for {3} vertices")]
    BadEdge(usize, usize, f64, usize),
    /// A linear-algebra kernel failed.
    #[error("{0}")]
    Numeric(String),
}

impl WeightedGraph {
    fn check(&self) -> Result<(), SpectralError> {
        if self.n < 2 {
            return Err(SpectralError::TooSmall(self.n));
        }
        for &(i, j, w) in &self.edges {
            if i >= self.n || j >= self.n || i == j || !(w.is_finite() && w > 0.0) {
                return Err(SpectralError::BadEdge(i, j, w, self.n));
            }
        }
        Ok(())
    }

    /// Weighted degrees.
    pub fn degrees(&self) -> Vec<f64> {
        let mut d = vec![0.0; self.n];
        for &(i, j, w) in &self.edges {
            d[i] += w;
            d[j] += w;
        }
        d
    }

    /// The normalised Laplacian as a dense matrix (Chung's convention: isolated vertices get a
    /// zero row).
    pub fn normalized_laplacian(&self) -> Mat<f64> {
        let d = self.degrees();
        let mut l = Mat::<f64>::zeros(self.n, self.n);
        for (i, &di) in d.iter().enumerate() {
            if di > 0.0 {
                l[(i, i)] = 1.0;
            }
        }
        for &(i, j, w) in &self.edges {
            let v = w / (d[i] * d[j]).sqrt();
            l[(i, j)] -= v;
            l[(j, i)] -= v;
        }
        l
    }

    /// y = L x without forming L.
    pub fn laplacian_apply(&self, x: &[f64]) -> Vec<f64> {
        let d = self.degrees();
        let mut y: Vec<f64> = x
            .iter()
            .zip(&d)
            .map(|(xi, di)| if *di > 0.0 { *xi } else { 0.0 })
            .collect();
        for &(i, j, w) in &self.edges {
            let v = w / (d[i] * d[j]).sqrt();
            y[i] -= v * x[j];
            y[j] -= v * x[i];
        }
        y
    }
}

/// λ₂ and its vector by the dense self-adjoint eigensolver (O(n³): small graphs).
pub fn fiedler_dense(g: &WeightedGraph) -> Result<Fiedler, SpectralError> {
    g.check()?;
    let l = g.normalized_laplacian();
    let evd = l
        .self_adjoint_eigen(Side::Lower)
        .map_err(|e| SpectralError::Numeric(format!("eigensolver: {e:?}")))?;
    let value = evd.S().column_vector()[1];
    let u = evd.U();
    let vector = (0..g.n).map(|i| u[(i, 1)]).collect();
    Ok(Fiedler {
        value,
        vector,
        method: "dense",
        iterations: 0,
    })
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn axpy(y: &mut [f64], a: f64, x: &[f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

fn normalize(x: &mut [f64]) -> f64 {
    let n = dot(x, x).sqrt();
    if n > 0.0 {
        x.iter_mut().for_each(|v| *v /= n);
    }
    n
}

/// Options of the sparse eigensolver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LanczosParams {
    /// Shift σ of L + σI.
    pub shift: f64,
    /// Krylov dimension per restart.
    pub krylov: usize,
    /// Restarts before giving up.
    pub restarts: usize,
    /// Residual tolerance ‖L v − λ v‖.
    pub tolerance: f64,
}

impl Default for LanczosParams {
    fn default() -> Self {
        Self {
            shift: 1e-6,
            krylov: 40,
            restarts: 50,
            tolerance: 1e-10,
        }
    }
}

/// λ₂ and its vector by shift-invert Lanczos on L + σI (sparse Cholesky), with D^{1/2}1 deflated.
pub fn fiedler_lanczos(
    g: &WeightedGraph,
    params: &LanczosParams,
) -> Result<Fiedler, SpectralError> {
    g.check()?;
    let n = g.n;
    let d = g.degrees();
    // Upper triangle of L + σI in CSC, duplicates summed.
    let mut cols: Vec<Vec<(usize, f64)>> = (0..n)
        .map(|i| vec![(i, if d[i] > 0.0 { 1.0 } else { 0.0 } + params.shift)])
        .collect();
    for &(i, j, w) in &g.edges {
        let (r, c) = (i.min(j), i.max(j));
        cols[c].push((r, -w / (d[i] * d[j]).sqrt()));
    }
    let mut col_ptr = vec![0usize];
    let mut row_idx = Vec::new();
    let mut vals = Vec::new();
    for col in &mut cols {
        col.sort_by_key(|e| e.0);
        let mut k = 0;
        while k < col.len() {
            let (r, mut v) = col[k];
            k += 1;
            while k < col.len() && col[k].0 == r {
                v += col[k].1;
                k += 1;
            }
            row_idx.push(r);
            vals.push(v);
        }
        col_ptr.push(row_idx.len());
    }
    let sym = SymbolicSparseColMatRef::new_checked(n, n, &col_ptr, None, &row_idx);
    let symbolic = SymbolicLlt::try_new(sym, Side::Upper)
        .map_err(|e| SpectralError::Numeric(format!("symbolic Cholesky: {e:?}")))?;
    let llt = Llt::try_new_with_symbolic(symbolic, SparseColMatRef::new(sym, &vals), Side::Upper)
        .map_err(|e| SpectralError::Numeric(format!("Cholesky of L + sigma I: {e:?}")))?;
    let solve = |x: &[f64]| -> Vec<f64> {
        let mut m = Mat::from_fn(n, 1, |i, _| x[i]);
        llt.solve_in_place(m.as_mut());
        (0..n).map(|i| m[(i, 0)]).collect()
    };
    let mut null: Vec<f64> = d.iter().map(|v| v.sqrt()).collect();
    normalize(&mut null);
    let deflate = |x: &mut Vec<f64>| {
        let a = dot(x, &null);
        axpy(x, -a, &null);
    };

    // Start: a deterministic pseudo-random vector.
    let mut start: Vec<f64> = (0..n)
        .map(|i| ((i as f64 * 12.9898).sin() * 43758.5453).fract() - 0.5)
        .collect();
    deflate(&mut start);
    normalize(&mut start);
    let m = params.krylov.min(n - 1).max(1);
    let mut steps = 0;
    let mut best: Option<(f64, Vec<f64>, f64)> = None;
    for _restart in 0..params.restarts.max(1) {
        let mut q: Vec<Vec<f64>> = vec![start.clone()];
        let (mut alpha, mut beta) = (Vec::new(), Vec::new());
        for k in 0..m {
            let mut z = solve(&q[k]);
            steps += 1;
            deflate(&mut z);
            let a = dot(&q[k], &z);
            alpha.push(a);
            // Full reorthogonalisation, twice (Kahan's "twice is enough").
            for _ in 0..2 {
                for qi in &q {
                    let c = dot(qi, &z);
                    axpy(&mut z, -c, qi);
                }
                deflate(&mut z);
            }
            let b = normalize(&mut z);
            if k + 1 == m || b < 1e-12 {
                break;
            }
            beta.push(b);
            q.push(z);
        }
        let kdim = alpha.len();
        let t = Mat::from_fn(kdim, kdim, |i, j| {
            if i == j {
                alpha[i]
            } else if i + 1 == j || j + 1 == i {
                beta[i.min(j)]
            } else {
                0.0
            }
        });
        let evd = t
            .self_adjoint_eigen(Side::Lower)
            .map_err(|e| SpectralError::Numeric(format!("tridiagonal eigensolver: {e:?}")))?;
        let s = evd.U();
        // Largest eigenvalue of (L + σI)^{-1} on the deflated space ↔ λ₂.
        let top = kdim - 1;
        let mut y = vec![0.0; n];
        for (i, qi) in q.iter().enumerate().take(kdim) {
            axpy(&mut y, s[(i, top)], qi);
        }
        deflate(&mut y);
        normalize(&mut y);
        let ly = g.laplacian_apply(&y);
        let lambda = dot(&y, &ly);
        let mut r = ly;
        axpy(&mut r, -lambda, &y);
        let res = dot(&r, &r).sqrt();
        if best.as_ref().is_none_or(|b| res < b.2) {
            best = Some((lambda, y.clone(), res));
        }
        if res < params.tolerance {
            break;
        }
        start = y;
    }
    let (value, vector, res) =
        best.ok_or_else(|| SpectralError::Numeric("Lanczos did not run".into()))?;
    if res > 1e3 * params.tolerance {
        return Err(SpectralError::Numeric(format!(
            "Lanczos did not converge: residual {res:.2e} after {steps} steps"
        )));
    }
    Ok(Fiedler {
        value,
        vector,
        method: "lanczos",
        iterations: steps,
    })
}

/// λ₂ with the dense solver up to 400 vertices and Lanczos beyond.
pub fn fiedler(g: &WeightedGraph) -> Result<Fiedler, SpectralError> {
    if g.n <= 400 {
        fiedler_dense(g)
    } else {
        fiedler_lanczos(g, &LanczosParams::default())
    }
}

/// λ₂ of the normalised Laplacian of an evenly weighted path of `n` vertices, 1 − cos(π/(n−1)):
/// the scale that makes the connectivity threshold mean the same at every graph size.
pub fn path_fiedler(n: usize) -> f64 {
    if n < 2 {
        return 1.0;
    }
    1.0 - (std::f64::consts::PI / (n as f64 - 1.0)).cos()
}

/// Parameters of the connectivity check and SA-PGO.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SaPgoParams {
    /// Threshold on the relative connectivity κ = λ₂ / λ₂(Pₙ) (1: as connected as an evenly
    /// trusted chain of the same size).
    pub tau: f64,
    /// Signature and weight parameters.
    pub spectral: SpectralParams,
    /// Most edges added across cuts.
    pub max_added: usize,
    /// Candidates proposed to the verifier per cut before λ₂ is recomputed.
    pub candidates_per_round: usize,
    /// Floor of the spectral confidence that scales each edge's information.
    pub min_confidence: f64,
    /// Robust kernel of the added edges.
    pub robust: Robust,
}

impl Default for SaPgoParams {
    fn default() -> Self {
        Self {
            tau: 0.8,
            spectral: SpectralParams::default(),
            max_added: 50,
            candidates_per_round: 3,
            min_confidence: 0.1,
            robust: Robust::None,
        }
    }
}

/// What the connectivity check decided.
#[derive(Debug, Clone, PartialEq)]
pub struct ConnectivityReport {
    /// λ₂ of the graph as given (its position priors counted through the ground node).
    pub lambda_before: f64,
    /// λ₂ of the same graph without its unary position priors (None: it has none).
    pub lambda_without_priors: Option<f64>,
    /// λ₂ after the added edges.
    pub lambda_after: f64,
    /// Edges added (vertex indices, weight S_ij).
    pub added: Vec<(usize, usize, f64)>,
    /// Candidates the verifier refused.
    pub rejected: Vec<(usize, usize)>,
    /// Final weight S_ij of every edge of the graph (same order as `graph.edges`).
    pub weights: Vec<f64>,
    /// λ₂(Pₙ) of the weighted graph's size: κ = λ₂ / this.
    pub reference: f64,
    /// Whether κ = λ₂ / λ₂(Pₙ) ≥ τ at the end.
    pub passed: bool,
    /// One line per decision.
    pub log: Vec<String>,
}

/// A verifier of candidate loop closures: given vertex indices (i, j) and the graph, return the
/// measured relative pose Tᵢ⁻¹Tⱼ and its information, or None to refuse.
pub type Verifier<'a> = dyn FnMut(usize, usize, &PoseGraph) -> Option<(Pose, Matrix6<f64>)> + 'a;

/// The weighted graph of the relative factors; with `with_priors`, one more vertex (the ground
/// node, index n) joined to every vertex that carries unary position priors, so that the
/// Fiedler value counts the anchoring that the priors give. The weights returned are the
/// relative factors' only.
fn weighted(
    graph: &PoseGraph,
    params: &SpectralParams,
    with_priors: bool,
) -> (WeightedGraph, Vec<f64>) {
    let poses: Vec<Pose> = graph.vertices.iter().map(|v| v.pose).collect();
    let sig = signatures(&poses, params);
    let weights: Vec<f64> = graph
        .edges
        .iter()
        .map(|e| edge_weight(&sig, &poses, e.from, e.to, params).max(1e-12))
        .collect();
    let mut edges: Vec<(usize, usize, f64)> = graph
        .edges
        .iter()
        .zip(&weights)
        .filter(|(e, _)| e.from != e.to)
        .map(|(e, w)| (e.from, e.to, *w))
        .collect();
    let n = graph.vertices.len();
    let grounded = with_priors && !graph.position_priors.is_empty();
    if grounded {
        for p in &graph.position_priors {
            let var = p
                .information
                .try_inverse()
                .map_or(f64::INFINITY, |c| c.trace() / 3.0);
            let s0 = params.prior_sigma * params.prior_sigma;
            let w = params.prior_weight / (1.0 + var / s0);
            edges.push((p.vertex, n, w.max(1e-12)));
        }
    }
    (
        WeightedGraph {
            n: n + usize::from(grounded),
            edges,
        },
        weights,
    )
}

/// Runs the connectivity check, adding verified edges across Fiedler cuts while λ₂ < τ.
pub fn check_connectivity(
    graph: &mut PoseGraph,
    params: &SaPgoParams,
    verify: &mut Verifier<'_>,
) -> Result<ConnectivityReport, SpectralError> {
    let (wg, _) = weighted(graph, &params.spectral, true);
    let mut f = fiedler(&wg)?;
    let lambda_before = f.value;
    let lambda_without_priors = if graph.position_priors.is_empty() {
        None
    } else {
        let (bare, _) = weighted(graph, &params.spectral, false);
        Some(fiedler(&bare)?.value)
    };
    let nv = graph.vertices.len();
    let reference = path_fiedler(wg.n);
    let mut log = vec![format!(
        "lambda2 = {:.6e} ({}, {} vertices, {} edges): kappa = lambda2 / lambda2(chain of {}) = {:.3}, tau = {}",
        f.value,
        f.method,
        wg.n,
        wg.edges.len(),
        wg.n,
        f.value / reference,
        params.tau
    )];
    let mut added = Vec::new();
    let mut rejected: Vec<(usize, usize)> = Vec::new();
    let mut connected: std::collections::HashSet<(usize, usize)> = graph
        .edges
        .iter()
        .map(|e| (e.from.min(e.to), e.from.max(e.to)))
        .collect();
    while f.value < params.tau * reference && added.len() < params.max_added {
        // The Fiedler cut: the sign of the Fiedler vector.
        let side: Vec<bool> = f.vector.iter().map(|v| *v >= 0.0).collect();
        let mut candidates: Vec<(f64, usize, usize)> = Vec::new();
        for a in (0..nv).filter(|&a| side[a]) {
            let pa = graph.vertices[a].pose.translation.vector;
            for b in (0..nv).filter(|&b| !side[b]) {
                let key = (a.min(b), a.max(b));
                if connected.contains(&key) || rejected.contains(&key) {
                    continue;
                }
                let dist = (graph.vertices[b].pose.translation.vector - pa).norm();
                candidates.push((dist, key.0, key.1));
            }
        }
        if candidates.is_empty() {
            log.push("no candidate edge left across the cut".into());
            break;
        }
        candidates.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
        let mut accepted_this_round = 0;
        for &(dist, i, j) in &candidates {
            if accepted_this_round >= params.candidates_per_round || added.len() >= params.max_added
            {
                break;
            }
            match verify(i, j, graph) {
                Some((z, info)) => match graph.add_edge(i, j, z, info, params.robust) {
                    Ok(_) => {
                        connected.insert((i, j));
                        accepted_this_round += 1;
                        added.push((i, j, 0.0));
                        log.push(format!(
                            "added edge {i}-{j} across the cut ({dist:.2} m apart)"
                        ));
                    }
                    Err(e) => {
                        rejected.push((i, j));
                        log.push(format!("verifier's edge {i}-{j} refused: {e}"));
                    }
                },
                None => {
                    rejected.push((i, j));
                    log.push(format!("candidate {i}-{j} ({dist:.2} m) not verified"));
                }
            }
        }
        if accepted_this_round == 0 && candidates.len() <= rejected.len() {
            // Every candidate of this cut has been refused.
            let left = candidates.iter().any(|c| !rejected.contains(&(c.1, c.2)));
            if !left {
                log.push("every candidate across the cut was refused".into());
                break;
            }
        }
        let (wg_new, _) = weighted(graph, &params.spectral, true);
        f = fiedler(&wg_new)?;
        log.push(format!(
            "lambda2 = {:.6e} (kappa {:.3}) after {} added edges",
            f.value,
            f.value / reference,
            added.len()
        ));
    }
    let (_, weights) = weighted(graph, &params.spectral, true);
    let n_old = graph.edges.len() - added.len();
    for (k, a) in added.iter_mut().enumerate() {
        a.2 = weights[n_old + k];
    }
    let kappa = f.value / reference;
    let passed = kappa >= params.tau;
    log.push(if passed {
        format!(
            "connectivity check passed: kappa {kappa:.3} >= tau {} (lambda2 {:.6e})",
            params.tau, f.value
        )
    } else {
        format!(
            "connectivity check failed: kappa {kappa:.3} < tau {} (lambda2 {:.6e})",
            params.tau, f.value
        )
    });
    Ok(ConnectivityReport {
        lambda_before,
        lambda_without_priors,
        lambda_after: f.value,
        added,
        rejected,
        weights,
        reference,
        passed,
        log,
    })
}

/// SA-PGO: the connectivity check, then (only when it passes) Levenberg–Marquardt with every
/// edge's information scaled by its spectral confidence max(S_ij, floor). The graph keeps its
/// original information; its poses are updated.
pub fn sa_pgo(
    graph: &mut PoseGraph,
    params: &SaPgoParams,
    lm: &LmParams,
    verify: &mut Verifier<'_>,
) -> Result<(Option<LmReport>, ConnectivityReport), PgoError> {
    let report =
        check_connectivity(graph, params, verify).map_err(|e| PgoError::Cholesky(e.to_string()))?;
    if !report.passed {
        return Ok((None, report));
    }
    let mut scaled = graph.clone();
    for (e, w) in scaled.edges.iter_mut().zip(&report.weights) {
        e.information *= w.max(params.min_confidence);
    }
    let lm_report = optimize(&mut scaled, lm)?;
    for (v, s) in graph.vertices.iter_mut().zip(&scaled.vertices) {
        v.pose = s.pose;
    }
    Ok((Some(lm_report), report))
}

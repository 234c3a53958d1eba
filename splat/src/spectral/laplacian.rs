//! The graph spectrum: the normalised Laplacian L = I − D^{-1/2} A D^{-1/2} of a weighted
//! graph and its Fiedler value λ₂ (algebraic connectivity) and vector, by the dense
//! self-adjoint eigensolver for small graphs and by shift-invert Lanczos on L + σI (sparse
//! Cholesky, full reorthogonalisation, explicit restarts, the null vector D^{1/2}1 deflated) for
//! large ones; and λ₂ of an evenly weighted path, the scale of the connectivity threshold.

use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Mat, Side};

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

/// The upper triangle of L + σI in CSC (column pointers, row indices, values), duplicates
/// summed.
fn shifted_laplacian_upper(
    g: &WeightedGraph,
    d: &[f64],
    shift: f64,
) -> (Vec<usize>, Vec<usize>, Vec<f64>) {
    let n = g.n;
    let mut cols: Vec<Vec<(usize, f64)>> = (0..n)
        .map(|i| vec![(i, if d[i] > 0.0 { 1.0 } else { 0.0 } + shift)])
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
    (col_ptr, row_idx, vals)
}

/// The sparse Cholesky factor of L + σI.
fn shifted_cholesky(
    g: &WeightedGraph,
    d: &[f64],
    shift: f64,
) -> Result<Llt<usize, f64>, SpectralError> {
    let n = g.n;
    let (col_ptr, row_idx, vals) = shifted_laplacian_upper(g, d, shift);
    let sym = SymbolicSparseColMatRef::new_checked(n, n, &col_ptr, None, &row_idx);
    let symbolic = SymbolicLlt::try_new(sym, Side::Upper)
        .map_err(|e| SpectralError::Numeric(format!("symbolic Cholesky: {e:?}")))?;
    Llt::try_new_with_symbolic(symbolic, SparseColMatRef::new(sym, &vals), Side::Upper)
        .map_err(|e| SpectralError::Numeric(format!("Cholesky of L + sigma I: {e:?}")))
}

/// One Lanczos run of at most `m` steps from the unit vector `start` on the deflated operator
/// `solve`: the orthonormal basis and the tridiagonal's diagonal (α) and off-diagonal (β).
/// `steps` counts the operator applications.
fn krylov_basis(
    solve: &impl Fn(&[f64]) -> Vec<f64>,
    deflate: &impl Fn(&mut Vec<f64>),
    start: &[f64],
    m: usize,
    steps: &mut usize,
) -> (Vec<Vec<f64>>, Vec<f64>, Vec<f64>) {
    let mut q: Vec<Vec<f64>> = vec![start.to_vec()];
    let (mut alpha, mut beta) = (Vec::new(), Vec::new());
    for k in 0..m {
        let mut z = solve(&q[k]);
        *steps += 1;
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
    (q, alpha, beta)
}

/// The unit Ritz vector of the tridiagonal's largest eigenvalue (of (L + σI)^{-1} on the
/// deflated space, which is λ₂'s), deflated.
fn top_ritz_vector(
    q: &[Vec<f64>],
    alpha: &[f64],
    beta: &[f64],
    n: usize,
    deflate: &impl Fn(&mut Vec<f64>),
) -> Result<Vec<f64>, SpectralError> {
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
    let top = kdim - 1;
    let mut y = vec![0.0; n];
    for (i, qi) in q.iter().enumerate().take(kdim) {
        axpy(&mut y, s[(i, top)], qi);
    }
    deflate(&mut y);
    normalize(&mut y);
    Ok(y)
}

/// The Rayleigh quotient yᵀLy of the unit vector y and its residual ‖L y − λ y‖.
fn rayleigh_residual(g: &WeightedGraph, y: &[f64]) -> (f64, f64) {
    let ly = g.laplacian_apply(y);
    let lambda = dot(y, &ly);
    let mut r = ly;
    axpy(&mut r, -lambda, y);
    let res = dot(&r, &r).sqrt();
    (lambda, res)
}

/// λ₂ and its vector by shift-invert Lanczos on L + σI (sparse Cholesky), with D^{1/2}1 deflated.
pub fn fiedler_lanczos(
    g: &WeightedGraph,
    params: &LanczosParams,
) -> Result<Fiedler, SpectralError> {
    g.check()?;
    let n = g.n;
    let d = g.degrees();
    let llt = shifted_cholesky(g, &d, params.shift)?;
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
        let (q, alpha, beta) = krylov_basis(&solve, &deflate, &start, m, &mut steps);
        let y = top_ritz_vector(&q, &alpha, &beta, n, &deflate)?;
        let (lambda, res) = rayleigh_residual(g, &y);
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

//! SE(3) pose-graph optimisation: vertices are poses (camera-to-world), factors are relative
//! poses with 6×6 information (g2o's error convention: [t, q_xyz] of Z⁻¹ Tᵢ⁻¹ Tⱼ), unary pose
//! priors, and unary *position* priors with full 3×3 covariance (the radio factors of `fusion`
//! arrive through [`PoseGraph::add_position_prior`]). Robust kernels (Huber, Cauchy) act on the
//! squared Mahalanobis error by iteratively reweighted least squares.
//!
//! Every factor reaches the solver through the [`factor::Factor`] trait (the three kinds above
//! implement it; new kinds join with [`PoseGraph::add_factor`]).
//!
//! Solver: Levenberg–Marquardt on the manifold (right perturbations, [`crate::lie`]; steps are
//! taken along the SE(3) exponential, [`crate::lie::retract_exp`], which halved the iterations
//! on sphere2500 against the R³ × SO(3) step: 15 → 8) with
//! Marquardt's diagonal damping and Nielsen's damping update; the normal equations are solved by
//! faer's sparse Cholesky whose symbolic analysis (AMD ordering, elimination tree) is done once
//! per graph structure and reused for every iteration. The gauge of each connected component is
//! fixed by its vertices marked fixed, or by unary pose priors (or three position priors), or
//! else by holding its first vertex.

pub mod factor;
pub mod g2o;
pub mod init;
pub mod plane;

use factor::Factor;
use std::sync::Arc;

use crate::lie::{Pose, d_vector_log, d_vector_mqt, to_vector_log, to_vector_mqt};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::perm::PermRef;
use faer::sparse::linalg::SupernodalThreshold;
use faer::sparse::linalg::amd;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, SymbolicCholesky, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Mat, Side};
use nalgebra::{Matrix3, Matrix6, SMatrix, Vector3, Vector6};
use rayon::prelude::*;
use std::collections::HashMap;
use std::time::Instant;

/// A robust kernel ρ(s) on the squared Mahalanobis error s = rᵀ Ω r.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Robust {
    /// Plain least squares, ρ(s) = s.
    None,
    /// Huber with threshold δ (on the error's Mahalanobis norm).
    Huber(f64),
    /// Cauchy with scale c.
    Cauchy(f64),
}

impl Robust {
    /// ρ(s) and its derivative ρ'(s) (the IRLS weight).
    pub fn eval(self, s: f64) -> (f64, f64) {
        match self {
            Robust::None => (s, 1.0),
            Robust::Huber(d) => {
                if s <= d * d {
                    (s, 1.0)
                } else {
                    let r = s.sqrt();
                    (2.0 * d * r - d * d, d / r)
                }
            }
            Robust::Cauchy(c) => {
                let c2 = c * c;
                (c2 * (s / c2).ln_1p(), 1.0 / (1.0 + s / c2))
            }
        }
    }
}

/// Which rotation error the optimiser minimises (the information matrix is the file's either
/// way).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Objective {
    /// g2o's: the quaternion vector q_xyz of the error (sin(θ/2) n). What g2o files mean and what
    /// [`PoseGraph::chi2`] reports.
    #[default]
    G2o,
    /// GTSAM's: the rotation vector Log(R) = θ n under the file's information (GTSAM's reported
    /// error is half this χ²). Rotation errors weigh about 4× g2o's (θ vs sin(θ/2)).
    LogMap,
}

impl Objective {
    /// The residual vector of an error pose and its derivative for right perturbations.
    fn residual(self, e: &Pose) -> (Vector6<f64>, Matrix6<f64>) {
        match self {
            Objective::G2o => (to_vector_mqt(e), d_vector_mqt(e)),
            Objective::LogMap => (to_vector_log(e), d_vector_log(e)),
        }
    }

    fn vector(self, e: &Pose) -> Vector6<f64> {
        match self {
            Objective::G2o => to_vector_mqt(e),
            Objective::LogMap => to_vector_log(e),
        }
    }
}

impl std::str::FromStr for Objective {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "g2o" => Ok(Self::G2o),
            "logmap" => Ok(Self::LogMap),
            o => Err(format!("objective {o}: expected g2o or logmap")),
        }
    }
}

/// A vertex: one pose.
#[derive(Debug, Clone, PartialEq)]
pub struct Vertex {
    /// External id (g2o id, keyframe index).
    pub id: usize,
    /// Current estimate, camera-to-world (or body-to-world).
    pub pose: Pose,
    /// Held constant by the optimiser.
    pub fixed: bool,
}

/// A relative-pose factor: measurement Z ≈ Tᵢ⁻¹ Tⱼ.
#[derive(Debug, Clone, PartialEq)]
pub struct RelativeFactor {
    /// Index of the first vertex (in `PoseGraph::vertices`).
    pub from: usize,
    /// Index of the second vertex.
    pub to: usize,
    /// Measured relative pose.
    pub measurement: Pose,
    /// Information (inverse covariance) in [translation, rotation] order.
    pub information: Matrix6<f64>,
    /// Robust kernel.
    pub robust: Robust,
}

/// A unary pose prior: Tᵢ ≈ P.
#[derive(Debug, Clone, PartialEq)]
pub struct PosePrior {
    /// Vertex index.
    pub vertex: usize,
    /// Prior pose.
    pub pose: Pose,
    /// Information in [translation, rotation] order.
    pub information: Matrix6<f64>,
    /// Robust kernel.
    pub robust: Robust,
}

/// A unary position prior: tᵢ ≈ p with a full covariance (e.g. a radio position fix).
#[derive(Debug, Clone, PartialEq)]
pub struct PositionPrior {
    /// Vertex index.
    pub vertex: usize,
    /// Prior position, world frame.
    pub position: Vector3<f64>,
    /// Information (inverse covariance).
    pub information: Matrix3<f64>,
    /// Robust kernel.
    pub robust: Robust,
}

/// Errors of graph construction and optimisation.
#[derive(Debug, thiserror::Error)]
pub enum PgoError {
    /// A factor refers to a vertex that does not exist.
    #[error("factor refers to vertex index {0}, but the graph has {1} vertices")]
    NoVertex(usize, usize),
    /// Two vertices share an id.
    #[error("duplicate vertex id {0}")]
    DuplicateId(usize),
    /// A covariance or information matrix is not symmetric positive definite.
    #[error("{0} is not symmetric positive definite")]
    NotPositiveDefinite(String),
    /// A value is NaN or infinite.
    #[error("non-finite value in {0}")]
    NonFinite(String),
    /// The sparse Cholesky analysis failed.
    #[error("sparse Cholesky: {0}")]
    Cholesky(String),
}

/// A pose graph.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PoseGraph {
    /// Vertices.
    pub vertices: Vec<Vertex>,
    /// Relative-pose factors.
    pub edges: Vec<RelativeFactor>,
    /// Unary pose priors.
    pub pose_priors: Vec<PosePrior>,
    /// Unary position priors.
    pub position_priors: Vec<PositionPrior>,
    /// Factors of other kinds, through the [`Factor`] seam.
    pub extra: ExtraFactors,
    index: HashMap<usize, usize>,
}

/// Factors of kinds the graph's core does not know, shared (cloning a graph shares them).
#[derive(Debug, Clone, Default)]
pub struct ExtraFactors(pub Vec<Arc<dyn Factor>>);

impl PartialEq for ExtraFactors {
    /// The same factor objects in the same order.
    fn eq(&self, other: &Self) -> bool {
        self.0.len() == other.0.len() && self.0.iter().zip(&other.0).all(|(a, b)| Arc::ptr_eq(a, b))
    }
}

pub(crate) fn is_spd<const N: usize>(m: &SMatrix<f64, N, N>) -> bool {
    m.iter().all(|x| x.is_finite())
        && (m - m.transpose()).abs().max() <= 1e-9 * m.abs().max().max(1.0)
        && m.cholesky().is_some()
}

impl PoseGraph {
    /// An empty graph.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a vertex with external `id`; returns its index.
    pub fn add_vertex(&mut self, id: usize, pose: Pose) -> Result<usize, PgoError> {
        if self.index.contains_key(&id) {
            return Err(PgoError::DuplicateId(id));
        }
        if !pose.translation.vector.iter().all(|x| x.is_finite())
            || !pose.rotation.coords.iter().all(|x| x.is_finite())
        {
            return Err(PgoError::NonFinite(format!("vertex {id}")));
        }
        let i = self.vertices.len();
        self.vertices.push(Vertex {
            id,
            pose,
            fixed: false,
        });
        self.index.insert(id, i);
        Ok(i)
    }

    /// Index of the vertex with external `id`.
    pub fn index_of(&self, id: usize) -> Option<usize> {
        self.index.get(&id).copied()
    }

    fn check_vertex(&self, v: usize) -> Result<(), PgoError> {
        if v < self.vertices.len() {
            Ok(())
        } else {
            Err(PgoError::NoVertex(v, self.vertices.len()))
        }
    }

    /// Adds a relative-pose factor between vertex indices `from` and `to`.
    pub fn add_edge(
        &mut self,
        from: usize,
        to: usize,
        measurement: Pose,
        information: Matrix6<f64>,
        robust: Robust,
    ) -> Result<usize, PgoError> {
        self.check_vertex(from)?;
        self.check_vertex(to)?;
        if !is_spd(&information) {
            return Err(PgoError::NotPositiveDefinite(format!(
                "information of edge {from}-{to}"
            )));
        }
        self.edges.push(RelativeFactor {
            from,
            to,
            measurement,
            information,
            robust,
        });
        Ok(self.edges.len() - 1)
    }

    /// Adds a unary pose prior on vertex index `vertex`.
    pub fn add_pose_prior(
        &mut self,
        vertex: usize,
        pose: Pose,
        information: Matrix6<f64>,
        robust: Robust,
    ) -> Result<(), PgoError> {
        self.check_vertex(vertex)?;
        if !is_spd(&information) {
            return Err(PgoError::NotPositiveDefinite(format!(
                "pose prior on vertex {vertex}"
            )));
        }
        self.pose_priors.push(PosePrior {
            vertex,
            pose,
            information,
            robust,
        });
        Ok(())
    }

    /// Adds a unary position prior with covariance `covariance` (metres²) on vertex `vertex`.
    pub fn add_position_prior(
        &mut self,
        vertex: usize,
        position: Vector3<f64>,
        covariance: Matrix3<f64>,
        robust: Robust,
    ) -> Result<(), PgoError> {
        self.check_vertex(vertex)?;
        if !position.iter().all(|x| x.is_finite()) {
            return Err(PgoError::NonFinite(format!(
                "position prior on vertex {vertex}"
            )));
        }
        let information = covariance
            .cholesky()
            .filter(|_| is_spd(&covariance))
            .map(|c| c.inverse())
            .ok_or_else(|| {
                PgoError::NotPositiveDefinite(format!(
                    "covariance of the position prior on vertex {vertex}"
                ))
            })?;
        self.position_priors.push(PositionPrior {
            vertex,
            position,
            information,
            robust,
        });
        Ok(())
    }

    /// Adds a factor of any kind (see [`factor`]); returns its index in `extra`.
    pub fn add_factor(&mut self, f: Arc<dyn Factor>) -> Result<usize, PgoError> {
        let (a, b) = f.vertices();
        self.check_vertex(a)?;
        if let Some(b) = b {
            self.check_vertex(b)?;
        }
        let (poses, n) = self.poses_of(f.as_ref());
        let l = f.linearize(&poses[..n], Objective::G2o);
        if !l
            .information
            .iter()
            .chain(l.residual.iter())
            .all(|x| x.is_finite())
        {
            return Err(PgoError::NonFinite(format!("factor on vertex {a}")));
        }
        self.extra.0.push(f);
        Ok(self.extra.0.len() - 1)
    }

    /// Every factor: relative poses, pose priors, position priors, then the extra kinds.
    pub fn factors(&self) -> impl Iterator<Item = &dyn Factor> + '_ {
        self.edges
            .iter()
            .map(|f| f as &dyn Factor)
            .chain(self.pose_priors.iter().map(|f| f as &dyn Factor))
            .chain(self.position_priors.iter().map(|f| f as &dyn Factor))
            .chain(self.extra.0.iter().map(|f| f.as_ref()))
    }

    /// The current poses of a factor's vertices (no allocation: a pair and its length).
    fn poses_of(&self, f: &dyn Factor) -> ([Pose; 2], usize) {
        let (a, b) = f.vertices();
        match b {
            Some(b) => ([self.vertices[a].pose, self.vertices[b].pose], 2),
            None => ([self.vertices[a].pose, Pose::identity()], 1),
        }
    }

    /// The residual of edge `e` at the current estimate.
    pub fn edge_error(&self, e: &RelativeFactor) -> Vector6<f64> {
        let poses = [self.vertices[e.from].pose, self.vertices[e.to].pose];
        e.residual(&poses, Objective::G2o).0
    }

    /// χ² = Σ rᵀ Ω r over all factors (no robust kernel), as g2o reports it.
    pub fn chi2(&self) -> f64 {
        self.chi2_with(Objective::G2o)
    }

    /// χ² in `objective`'s rotation error.
    pub fn chi2_with(&self, objective: Objective) -> f64 {
        self.cost_terms(objective).map(|(s, _)| s).sum()
    }

    /// Robust cost Σ ρ(rᵀ Ω r).
    pub fn robust_cost(&self) -> f64 {
        self.robust_cost_with(Objective::G2o)
    }

    /// Robust cost in `objective`'s rotation error.
    pub fn robust_cost_with(&self, objective: Objective) -> f64 {
        self.cost_terms(objective).map(|(s, k)| k.eval(s).0).sum()
    }

    fn cost_terms(&self, objective: Objective) -> impl Iterator<Item = (f64, Robust)> + '_ {
        self.factors().map(move |f| {
            let (poses, n) = self.poses_of(f);
            let (r, info) = f.residual(&poses[..n], objective);
            ((r.transpose() * info * r)[0], f.robust())
        })
    }
}

/// Parameters of Levenberg–Marquardt.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmParams {
    /// Iteration limit (accepted or rejected steps).
    pub max_iterations: usize,
    /// Stop when an accepted step lowers the cost by less than this fraction (1e-5: GTSAM's
    /// default relative error tolerance).
    pub relative_decrease: f64,
    /// Stop when the step is smaller than this (max-norm of the tangent update).
    pub step_tolerance: f64,
    /// Initial damping, relative to each diagonal entry of the normal matrix (Marquardt).
    pub initial_damping: f64,
    /// Reuse the symbolic Cholesky analysis across iterations (false only as a benchmark
    /// baseline).
    pub reuse_symbolic: bool,
    /// Let faer factorise on all threads (rayon). Off by default: on the 2-core machines here
    /// the sequential supernodal factorisation was twice as fast on sphere2500 (37 vs 70 ms per
    /// iteration), the parallel one pays its synchronisation on every small supernode.
    pub parallel: bool,
    /// The rotation error minimised.
    pub objective: Objective,
}

impl Default for LmParams {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            relative_decrease: 1e-5,
            step_tolerance: 1e-10,
            initial_damping: 1e-5,
            reuse_symbolic: true,
            parallel: false,
            objective: Objective::G2o,
        }
    }
}

/// What one optimisation did.
#[derive(Debug, Clone, PartialEq)]
pub struct LmReport {
    /// Iterations (accepted and rejected steps).
    pub iterations: usize,
    /// Accepted steps.
    pub accepted: usize,
    /// Robust cost before and after.
    pub initial_cost: f64,
    /// Robust cost after.
    pub final_cost: f64,
    /// χ² before.
    pub initial_chi2: f64,
    /// χ² after.
    pub final_chi2: f64,
    /// Cost after each accepted step (first entry: the initial cost).
    pub cost_history: Vec<f64>,
    /// Why it stopped.
    pub stop: String,
    /// Wall time, seconds.
    pub seconds: f64,
    /// Number of scalar unknowns.
    pub unknowns: usize,
    /// Non-zeros of the upper triangle of the normal matrix.
    pub nonzeros: usize,
    /// Whether the first vertex was held to fix the gauge.
    pub gauge_fixed_first: bool,
    /// Connected components of the edges (a graph with missing odometry edges has several).
    pub components: usize,
    /// Ids of the vertices held to fix the gauge: one per component that nothing else anchors
    /// (no fixed vertex, no pose prior, fewer than 3 position priors).
    pub gauge_held: Vec<usize>,
}

/// The sparsity structure of the normal equations, analysed once.
struct System {
    /// Variable block of each vertex (None when fixed).
    var: Vec<Option<usize>>,
    n: usize,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    /// Number of off-diagonal blocks in each block column.
    offdiag: Vec<usize>,
    symbolic: SymbolicCholesky<usize>,
    /// The fill-reducing order of the scalar unknowns (forward, inverse).
    order: (Vec<usize>, Vec<usize>),
    /// Where each factor (in [`PoseGraph::factors`] order) lands in the normal matrix.
    places: Vec<Place>,
    /// Per block column, the contributions that land in it, in factor order: (factor, part).
    by_column: Vec<Vec<(usize, Part)>>,
}

/// Which block of a factor's contribution lands in a block column.
#[derive(Debug, Clone, Copy)]
enum Part {
    /// JₐᵀΩJₐ and the gradient of the first vertex.
    A,
    /// J_bᵀΩJ_b and the gradient of the second vertex.
    B,
    /// JₐᵀΩJ_b in off-diagonal slot k, transposed when the first vertex is the later block.
    Off(usize, bool),
}

/// The symbolic Cholesky analysis of the normal matrix's pattern under `order`. The supernodal
/// factorisation always: faer's flop-ratio rule picks the simplicial one for graphs with little
/// fill (parking-garage), where the supernodal one, working on the dense 6×6 blocks, is twice
/// as fast (6.7 against 14.5 ms per factorisation; sphere2500 the same either way).
fn analyse(
    pattern: SymbolicSparseColMatRef<'_, usize>,
    order: &(Vec<usize>, Vec<usize>),
) -> Result<SymbolicCholesky<usize>, PgoError> {
    let n = pattern.nrows();
    let ord = SymmetricOrdering::Custom(PermRef::new_checked(&order.0, &order.1, n));
    let params = CholeskySymbolicParams {
        supernodal_flop_ratio_threshold: SupernodalThreshold::FORCE_SUPERNODAL,
        ..Default::default()
    };
    factorize_symbolic_cholesky(pattern, Side::Upper, ord, params)
        .map_err(|e| PgoError::Cholesky(format!("{e:?}")))
}

/// The variable blocks of one factor's vertices in the normal matrix (None when fixed).
#[derive(Debug, Clone, Copy)]
struct Place {
    a: Option<usize>,
    b: Option<usize>,
}

/// One factor's contribution to the normal equations: JᵀΩJ blocks and Jᵀ Ω r.
#[derive(Debug, Clone, Copy, Default)]
struct Contribution {
    haa: Matrix6<f64>,
    hbb: Matrix6<f64>,
    hab: Matrix6<f64>,
    ga: Vector6<f64>,
    gb: Vector6<f64>,
}

/// Approximate-minimum-degree order of the block pattern (`rows[c]`: the blocks r < c joined
/// to block c), expanded to the scalar unknowns (six per block): forward and inverse.
fn block_amd_order(rows: &[Vec<usize>]) -> Result<(Vec<usize>, Vec<usize>), PgoError> {
    let nb = rows.len();
    let mut col_ptr = Vec::with_capacity(nb + 1);
    let mut row_idx = Vec::new();
    col_ptr.push(0);
    for (c, rs) in rows.iter().enumerate() {
        row_idx.extend_from_slice(rs);
        row_idx.push(c);
        col_ptr.push(row_idx.len());
    }
    let pattern = SymbolicSparseColMatRef::new_checked(nb, nb, &col_ptr, None, &row_idx);
    let (mut perm, mut perm_inv) = (vec![0usize; nb], vec![0usize; nb]);
    let mut mem = MemBuffer::new(amd::order_scratch::<usize>(nb, row_idx.len()));
    amd::order(
        &mut perm,
        &mut perm_inv,
        pattern,
        Default::default(),
        MemStack::new(&mut mem),
    )
    .map_err(|e| PgoError::Cholesky(format!("ordering: {e:?}")))?;
    let fwd: Vec<usize> = (0..6 * nb).map(|i| 6 * perm[i / 6] + i % 6).collect();
    let mut inv = vec![0usize; 6 * nb];
    for (i, &f) in fwd.iter().enumerate() {
        inv[f] = i;
    }
    Ok((fwd, inv))
}

impl System {
    fn new(graph: &PoseGraph, held: &[bool]) -> Result<Self, PgoError> {
        let mut var = Vec::with_capacity(graph.vertices.len());
        let mut nb = 0;
        for (i, v) in graph.vertices.iter().enumerate() {
            if v.fixed || held[i] {
                var.push(None);
            } else {
                var.push(Some(nb));
                nb += 1;
            }
        }
        let mut rows: Vec<Vec<usize>> = vec![Vec::new(); nb];
        for f in graph.factors() {
            if let (a, Some(b)) = f.vertices()
                && let (Some(a), Some(b)) = (var[a], var[b])
                && a != b
            {
                rows[a.max(b)].push(a.min(b));
            }
        }
        let mut slot = HashMap::new();
        let mut offdiag = Vec::with_capacity(nb);
        for (c, rs) in rows.iter_mut().enumerate() {
            rs.sort_unstable();
            rs.dedup();
            for (k, &r) in rs.iter().enumerate() {
                slot.insert((r, c), k);
            }
            offdiag.push(rs.len());
        }
        let n = 6 * nb;
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::new();
        col_ptr.push(0);
        for (c, rs) in rows.iter().enumerate() {
            for jj in 0..6 {
                for &r in rs {
                    row_idx.extend(6 * r..6 * r + 6);
                }
                row_idx.extend(6 * c..=6 * c + jj);
                col_ptr.push(row_idx.len());
            }
        }
        let sym = SymbolicSparseColMatRef::new_checked(n, n, &col_ptr, None, &row_idx);
        // The fill-reducing order is computed on the block graph (one node per pose, 36× fewer
        // entries than the scalar pattern, the same fill: parking-garage's symbolic analysis
        // 14 -> 5 ms) and expanded to the six scalars of each block.
        let order = block_amd_order(&rows)?;
        let symbolic = analyse(sym, &order)?;
        let mut sys = Self {
            var,
            n,
            col_ptr,
            row_idx,
            offdiag,
            symbolic,
            order,
            places: Vec::new(),
            by_column: Vec::new(),
        };
        sys.places = graph
            .factors()
            .map(|f| {
                let (a, b) = f.vertices();
                Place {
                    a: sys.var[a],
                    b: b.and_then(|b| sys.var[b]),
                }
            })
            .collect();
        sys.by_column = vec![Vec::new(); nb];
        for (i, p) in sys.places.iter().enumerate() {
            if let Some(a) = p.a {
                sys.by_column[a].push((i, Part::A));
            }
            if let Some(b) = p.b {
                sys.by_column[b].push((i, Part::B));
            }
            // The off-diagonal block sits in the later block's column, at slot[(r, c)].
            if let (Some(a), Some(b)) = (p.a, p.b)
                && a != b
            {
                let k = slot[&(a.min(b), a.max(b))];
                sys.by_column[a.max(b)].push((i, Part::Off(k, a > b)));
            }
        }
        Ok(sys)
    }

    /// Adds a block to block column `c`, whose values are `col` (the six scalar columns of
    /// the block, contiguous in CSC order): the diagonal block's upper triangle (`k` None) or
    /// the off-diagonal block in slot `k`, transposed when the factor's first vertex is the
    /// later block.
    fn add_to_column(
        &self,
        col: &mut [f64],
        c: usize,
        k: Option<usize>,
        b: &Matrix6<f64>,
        t: bool,
    ) {
        let base = self.col_ptr[6 * c];
        for jj in 0..6 {
            let start = self.col_ptr[6 * c + jj] - base;
            match k {
                None => {
                    let start = start + 6 * self.offdiag[c];
                    for ii in 0..=jj {
                        col[start + ii] += b[(ii, jj)];
                    }
                }
                Some(k) => {
                    let start = start + 6 * k;
                    for ii in 0..6 {
                        col[start + ii] += if t { b[(jj, ii)] } else { b[(ii, jj)] };
                    }
                }
            }
        }
    }

    /// Index of the diagonal entry of scalar column j in `values`.
    fn diag_index(&self, j: usize) -> usize {
        self.col_ptr[j + 1] - 1
    }
}

/// Linearisation: normal matrix values (upper, CSC order) and gradient. Each factor's blocks
/// are computed on its own (in parallel, into `scratch`), then each block column sums its
/// blocks in factor order, so the result does not depend on the thread count.
fn linearize(
    graph: &PoseGraph,
    sys: &System,
    scratch: &mut Vec<Contribution>,
    values: &mut [f64],
    g: &mut [f64],
    objective: Objective,
) {
    let factors: Vec<&dyn Factor> = graph.factors().collect();
    scratch.resize(factors.len(), Contribution::default());
    scratch
        .par_iter_mut()
        .zip(factors.par_iter().zip(sys.places.par_iter()))
        .with_min_len(256)
        .for_each(|(out, (f, place))| {
            if place.a.is_none() && place.b.is_none() {
                return;
            }
            let (poses, np) = graph.poses_of(*f);
            let l = f.linearize(&poses[..np], objective);
            let r = l.residual;
            let s = (r.transpose() * l.information * r)[0];
            let (_, w) = f.robust().eval(s);
            let om = l.information * w;
            let (ja, jb) = (&l.jacobians[0], &l.jacobians[1]);
            let jao = ja.transpose() * om;
            out.haa = jao * ja;
            out.ga = jao * r;
            if place.b.is_some() {
                let jbo = jb.transpose() * om;
                out.hbb = jbo * jb;
                out.gb = jbo * r;
                out.hab = jao * jb;
            }
        });
    // Each block column's values are summed by one thread, in factor order.
    let mut columns: Vec<&mut [f64]> = Vec::with_capacity(sys.by_column.len());
    let mut rest = values;
    for c in 0..sys.by_column.len() {
        let (head, tail) = rest.split_at_mut(sys.col_ptr[6 * c + 6] - sys.col_ptr[6 * c]);
        columns.push(head);
        rest = tail;
    }
    columns
        .into_par_iter()
        .zip(g.par_chunks_mut(6))
        .zip(sys.by_column.par_iter())
        .enumerate()
        .with_min_len(64)
        .for_each(|(c, ((col, gc), parts))| {
            col.iter_mut().for_each(|v| *v = 0.0);
            gc.iter_mut().for_each(|v| *v = 0.0);
            for &(i, part) in parts {
                let x = &scratch[i];
                let (block, k, t, grad) = match part {
                    Part::A => (&x.haa, None, false, Some(&x.ga)),
                    Part::B => (&x.hbb, None, false, Some(&x.gb)),
                    Part::Off(k, t) => (&x.hab, Some(k), t, None),
                };
                sys.add_to_column(col, c, k, block, t);
                if let Some(grad) = grad {
                    gc.iter_mut().zip(grad.iter()).for_each(|(a, b)| *a += b);
                }
            }
        });
}

/// Optimises the graph in place with Levenberg–Marquardt.
pub fn optimize(graph: &mut PoseGraph, params: &LmParams) -> Result<LmReport, PgoError> {
    let start = Instant::now();
    let comps = init::components(graph);
    let mut held = vec![false; graph.vertices.len()];
    {
        let mut comp_of = vec![0usize; graph.vertices.len()];
        for (k, c) in comps.iter().enumerate() {
            for &v in c {
                comp_of[v] = k;
            }
        }
        let mut anchored = vec![false; comps.len()];
        let mut positions = vec![0usize; comps.len()];
        for (i, v) in graph.vertices.iter().enumerate() {
            anchored[comp_of[i]] |= v.fixed;
        }
        for f in graph.factors().filter(|f| f.anchors_gauge()) {
            anchored[comp_of[f.vertices().0]] = true;
        }
        for p in &graph.position_priors {
            positions[comp_of[p.vertex]] += 1;
        }
        for (k, c) in comps.iter().enumerate() {
            if !anchored[k] && positions[k] < 3 {
                held[c[0]] = true;
            }
        }
    }
    let gauge_first = held.first().copied().unwrap_or(false);
    let gauge_held: Vec<usize> = (0..held.len())
        .filter(|&i| held[i])
        .map(|i| graph.vertices[i].id)
        .collect();
    let sys = System::new(graph, &held)?;
    let mut values = vec![0.0; sys.row_idx.len()];
    let mut g = vec![0.0; sys.n];
    let initial_cost = graph.robust_cost_with(params.objective);
    let initial_chi2 = graph.chi2();
    let mut report = LmReport {
        iterations: 0,
        accepted: 0,
        initial_cost,
        final_cost: initial_cost,
        initial_chi2,
        final_chi2: initial_chi2,
        cost_history: vec![initial_cost],
        stop: String::from("iteration limit"),
        seconds: 0.0,
        unknowns: sys.n,
        nonzeros: sys.row_idx.len(),
        gauge_fixed_first: gauge_first,
        components: comps.len(),
        gauge_held,
    };
    if sys.n == 0 {
        report.stop = "nothing to optimise".into();
        return Ok(report);
    }
    let mut cost = initial_cost;
    let mut lambda = -1.0;
    let mut nu = 2.0;
    let mut relinearize = true;
    let mut diag = vec![0.0; sys.n];
    let mut scratch = Vec::new();
    // The numeric factor and the scratch of factorisation and solve, allocated once.
    let par = if params.parallel {
        faer::get_global_parallelism()
    } else {
        faer::Par::Seq
    };
    let mut l_values: Vec<f64> = Vec::with_capacity(sys.symbolic.len_val());
    let mut factor_mem = MemBuffer::new(
        sys.symbolic
            .factorize_numeric_llt_scratch::<f64>(par, Default::default()),
    );
    let mut solve_mem = MemBuffer::new(sys.symbolic.solve_in_place_scratch::<f64>(1, par));
    while report.iterations < params.max_iterations {
        report.iterations += 1;
        if relinearize {
            linearize(
                graph,
                &sys,
                &mut scratch,
                &mut values,
                &mut g,
                params.objective,
            );
            for (j, d) in diag.iter_mut().enumerate() {
                *d = values[sys.diag_index(j)];
            }
            relinearize = false;
            if g.iter().all(|x| x.abs() < 1e-14) {
                report.stop = "zero gradient".into();
                break;
            }
        }
        if lambda < 0.0 {
            // Marquardt scaling makes the damping relative to each diagonal entry already.
            lambda = params.initial_damping;
        }
        // Marquardt damping: H + λ diag(H) (floored so fixed-scale directions stay SPD).
        let mut damped = values.clone();
        for (j, d) in diag.iter().enumerate() {
            damped[sys.diag_index(j)] += lambda * d.max(1e-9);
        }
        let sym =
            SymbolicSparseColMatRef::new_checked(sys.n, sys.n, &sys.col_ptr, None, &sys.row_idx);
        let mat = SparseColMatRef::new(sym, &damped);
        let cold;
        let symbolic = if params.reuse_symbolic {
            &sys.symbolic
        } else {
            // The same analysis (order and factorisation kind) redone: the cost of not keeping it.
            cold = analyse(sym, &sys.order)?;
            &cold
        };
        l_values.resize(symbolic.len_val(), 0.0);
        let factor = symbolic.factorize_numeric_llt::<f64>(
            &mut l_values,
            mat,
            Side::Upper,
            Default::default(),
            par,
            MemStack::new(&mut factor_mem),
            Default::default(),
        );
        let llt = match factor {
            Ok(l) => l,
            Err(_) => {
                lambda *= nu;
                nu *= 2.0;
                continue;
            }
        };
        let mut delta = Mat::from_fn(sys.n, 1, |i, _| -g[i]);
        llt.solve_in_place_with_conj(
            faer::Conj::No,
            delta.as_mut(),
            par,
            MemStack::new(&mut solve_mem),
        );
        let dx: Vec<f64> = (0..sys.n).map(|i| delta[(i, 0)]).collect();
        if !dx.iter().all(|x| x.is_finite()) {
            lambda *= nu;
            nu *= 2.0;
            continue;
        }
        let step = dx.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        // Predicted decrease of the quadratic model: ½ δᵀ(λ D δ − g).
        let predicted: f64 = 0.5
            * dx.iter()
                .enumerate()
                .map(|(j, d)| d * (lambda * diag[j].max(1e-9) * d - g[j]))
                .sum::<f64>();
        let backup: Vec<Pose> = graph.vertices.iter().map(|v| v.pose).collect();
        for (i, v) in graph.vertices.iter_mut().enumerate() {
            if let Some(b) = sys.var[i] {
                let d = Vector6::from_column_slice(&dx[6 * b..6 * b + 6]);
                v.pose = crate::lie::retract_exp(&v.pose, &d);
            }
        }
        let new_cost = graph.robust_cost_with(params.objective);
        // The model's cost is ½ Σ ρ; compare like with like.
        let actual = 0.5 * (cost - new_cost);
        let rho = if predicted > 0.0 {
            actual / predicted
        } else {
            -1.0
        };
        if new_cost.is_finite() && new_cost <= cost && rho > 0.0 {
            let rel = (cost - new_cost) / cost.max(1e-300);
            cost = new_cost;
            report.accepted += 1;
            report.cost_history.push(cost);
            lambda *= (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3));
            nu = 2.0;
            relinearize = true;
            if rel < params.relative_decrease {
                report.stop = format!(
                    "relative decrease {rel:.2e} below {:.0e}",
                    params.relative_decrease
                );
                break;
            }
            if step < params.step_tolerance {
                report.stop = format!("step {step:.2e} below {:.0e}", params.step_tolerance);
                break;
            }
        } else {
            for (v, p) in graph.vertices.iter_mut().zip(backup) {
                v.pose = p;
            }
            lambda *= nu;
            nu *= 2.0;
            if step < params.step_tolerance {
                report.stop = format!("step {step:.2e} below {:.0e}", params.step_tolerance);
                break;
            }
            if lambda > 1e30 {
                report.stop = "damping diverged (no decrease possible)".into();
                break;
            }
        }
    }
    report.final_cost = cost;
    report.final_chi2 = graph.chi2();
    report.seconds = start.elapsed().as_secs_f64();
    Ok(report)
}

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
//! taken along the SE(3) exponential, [`crate::lie::retract_exp`], which needs about half the
//! iterations of an R³ × SO(3) step on sphere2500) with Marquardt's diagonal damping and
//! Nielsen's damping update; the normal equations are solved by faer's sparse Cholesky whose
//! symbolic analysis (AMD ordering, elimination tree) is done once per graph structure and
//! reused for every iteration. The gauge of each connected component is
//! fixed by its vertices marked fixed, or by unary pose priors (or three position priors), or
//! else by holding its first vertex.

pub mod factor;
pub mod g2o;
pub mod init;
mod lm;
pub mod plane;
mod system;

pub use lm::{LmParams, LmReport, optimize};

use factor::Factor;
use std::sync::Arc;

use crate::lie::{Pose, d_vector_log, d_vector_mqt, to_vector_log, to_vector_mqt};
use nalgebra::{Matrix3, Matrix6, SMatrix, Vector3, Vector6};
use std::collections::HashMap;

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

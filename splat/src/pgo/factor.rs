//! The seam for factor kinds: anything that gives a residual of at most 6 dimensions on one or
//! two vertices, with its Jacobians and information, is a [`Factor`]. The optimiser's
//! linearisation loop, the sparsity analysis and the cost see factors only through this trait;
//! the graph's own relative-pose, pose-prior and position-prior factors implement it, and new
//! kinds (a radio position in an unknown frame, a VA–plane constraint) are added with
//! [`super::PoseGraph::add_factor`] without touching the graph's core or the g2o writer.
//! [`check_jacobians`] is the finite-difference test every implementation should pass.

use super::{Objective, PosePrior, PositionPrior, RelativeFactor, Robust};
use crate::lie::{Pose, adjoint, retract};
use nalgebra::{Matrix6, SMatrix, Vector6};

/// A factor linearised at the current poses. Residuals of fewer than 6 dimensions leave the
/// trailing rows of `residual` and `jacobians`, and the trailing rows and columns of
/// `information`, zero.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Linearized {
    /// Residual r.
    pub residual: Vector6<f64>,
    /// ∂r/∂δ for each of the factor's vertices, δ the right perturbation [ρ, φ].
    pub jacobians: [Matrix6<f64>; 2],
    /// Information Ω (inverse covariance) of r.
    pub information: Matrix6<f64>,
}

/// A factor of the pose graph.
pub trait Factor: std::fmt::Debug + Send + Sync {
    /// The vertex indices it constrains: one, or two.
    fn vertices(&self) -> (usize, Option<usize>);
    /// Residual, Jacobians and information at `poses` (the poses of [`Factor::vertices`], in
    /// order: one or two).
    fn linearize(&self, poses: &[Pose], objective: Objective) -> Linearized;
    /// The residual alone (for costs; by default the linearisation's).
    fn residual(&self, poses: &[Pose], objective: Objective) -> (Vector6<f64>, Matrix6<f64>) {
        let l = self.linearize(poses, objective);
        (l.residual, l.information)
    }
    /// Its robust kernel.
    fn robust(&self) -> Robust {
        Robust::None
    }
    /// Whether it fixes the gauge of its vertex's component (absolute information on a whole
    /// pose).
    fn anchors_gauge(&self) -> bool {
        false
    }
}

impl Factor for RelativeFactor {
    fn vertices(&self) -> (usize, Option<usize>) {
        (self.from, Some(self.to))
    }
    fn linearize(&self, poses: &[Pose], objective: Objective) -> Linearized {
        let (ti, tj) = (&poses[0], &poses[1]);
        let err = self.measurement.inverse() * ti.inverse() * tj;
        let (r, d) = objective.residual(&err);
        Linearized {
            residual: r,
            jacobians: [-d * adjoint(&(tj.inverse() * ti)), d],
            information: self.information,
        }
    }
    fn residual(&self, poses: &[Pose], objective: Objective) -> (Vector6<f64>, Matrix6<f64>) {
        let err = self.measurement.inverse() * poses[0].inverse() * poses[1];
        (objective.vector(&err), self.information)
    }
    fn robust(&self) -> Robust {
        self.robust
    }
}

impl Factor for PosePrior {
    fn vertices(&self) -> (usize, Option<usize>) {
        (self.vertex, None)
    }
    fn linearize(&self, poses: &[Pose], objective: Objective) -> Linearized {
        let err = self.pose.inverse() * poses[0];
        let (r, j) = objective.residual(&err);
        Linearized {
            residual: r,
            jacobians: [j, Matrix6::zeros()],
            information: self.information,
        }
    }
    fn residual(&self, poses: &[Pose], objective: Objective) -> (Vector6<f64>, Matrix6<f64>) {
        (
            objective.vector(&(self.pose.inverse() * poses[0])),
            self.information,
        )
    }
    fn robust(&self) -> Robust {
        self.robust
    }
    fn anchors_gauge(&self) -> bool {
        true
    }
}

impl Factor for PositionPrior {
    fn vertices(&self) -> (usize, Option<usize>) {
        (self.vertex, None)
    }
    fn linearize(&self, poses: &[Pose], _: Objective) -> Linearized {
        let t = &poses[0];
        let mut residual = Vector6::zeros();
        residual
            .fixed_rows_mut::<3>(0)
            .copy_from(&(t.translation.vector - self.position));
        // d t / d[ρ, φ] = [R, 0].
        let mut j = Matrix6::zeros();
        j.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&t.rotation.to_rotation_matrix().into_inner());
        let mut information = Matrix6::zeros();
        information
            .fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&self.information);
        Linearized {
            residual,
            jacobians: [j, Matrix6::zeros()],
            information,
        }
    }
    fn residual(&self, poses: &[Pose], _: Objective) -> (Vector6<f64>, Matrix6<f64>) {
        let mut residual = Vector6::zeros();
        residual
            .fixed_rows_mut::<3>(0)
            .copy_from(&(poses[0].translation.vector - self.position));
        let mut information = Matrix6::zeros();
        information
            .fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&self.information);
        (residual, information)
    }
    fn robust(&self) -> Robust {
        self.robust
    }
}

/// The largest difference between `factor`'s analytic Jacobians at `poses` and central finite
/// differences of its residual (step `h` on each perturbation coordinate of each vertex).
pub fn check_jacobians(factor: &dyn Factor, poses: &[Pose], objective: Objective, h: f64) -> f64 {
    let lin = factor.linearize(poses, objective);
    let mut worst = 0.0f64;
    for v in 0..poses.len() {
        for k in 0..6 {
            let mut d = Vector6::zeros();
            d[k] = h;
            let shifted = |s: f64| {
                let mut p = poses.to_vec();
                p[v] = retract(&p[v], &(d * s));
                factor.residual(&p, objective).0
            };
            let num = (shifted(1.0) - shifted(-1.0)) / (2.0 * h);
            let col: SMatrix<f64, 6, 1> = lin.jacobians[v].column(k).into_owned();
            worst = worst.max((num - col).abs().max());
        }
    }
    worst
}

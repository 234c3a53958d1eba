//! A unary plane factor: a plane observed in a pose's own (camera) frame, n_c · x = d_c, against
//! a reference plane of the world (graph) frame, n_r · x = d_r.
//!
//! With the pose T = (R, t) (camera → world) the observed plane maps to the world plane with
//! normal m = R n_c and offset d_c + m · t. The residual is
//! - the direction part n_r × m (three rows of rank two: the sine of the angle between the
//!   normals, about the axis that would turn one into the other), and
//! - when the reference offset is known, the offset part d_c + m · t − d_r (metres).
//!
//! A factor without a reference offset constrains the direction only (e.g. a wall whose
//! direction is known, a building axis, but whose position is not).

use super::Robust;
use super::factor::{Factor, Linearized};
use crate::lie::{Pose, skew};
use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

/// A plane observed from one vertex, constrained against a reference plane.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaneFactor {
    /// Vertex index.
    pub vertex: usize,
    /// Unit normal of the observed plane in the vertex's frame, oriented like the reference.
    pub observed_normal: Vector3<f64>,
    /// Its offset in the vertex's frame: n_c · x = d_c.
    pub observed_offset: f64,
    /// Unit normal of the reference plane, graph frame.
    pub reference_normal: Vector3<f64>,
    /// Its offset (None: the direction alone is constrained).
    pub reference_offset: Option<f64>,
    /// Standard deviation of the normal, radians.
    pub normal_std: f64,
    /// Standard deviation of the offset, metres.
    pub offset_std: f64,
    /// Robust kernel.
    pub robust: Robust,
}

impl PlaneFactor {
    fn parts(&self, t: &Pose) -> (Vector6<f64>, Matrix6<f64>) {
        let r = t.rotation.to_rotation_matrix().into_inner();
        let m = r * self.observed_normal;
        let mut residual = Vector6::zeros();
        residual
            .fixed_rows_mut::<3>(0)
            .copy_from(&self.reference_normal.cross(&m));
        let mut information = Matrix6::zeros();
        information
            .fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(Matrix3::identity() / (self.normal_std * self.normal_std)));
        if let Some(d) = self.reference_offset {
            residual[3] = self.observed_offset + m.dot(&t.translation.vector) - d;
            information[(3, 3)] = 1.0 / (self.offset_std * self.offset_std);
        }
        (residual, information)
    }

    /// The angle between the observed plane's normal (under `t`) and the reference's, radians.
    pub fn angle(&self, t: &Pose) -> f64 {
        let m = t.rotation * self.observed_normal;
        m.dot(&self.reference_normal).clamp(-1.0, 1.0).acos()
    }
}

impl Factor for PlaneFactor {
    fn vertices(&self) -> (usize, Option<usize>) {
        (self.vertex, None)
    }

    fn linearize(&self, poses: &[Pose], _: super::Objective) -> Linearized {
        let t = &poses[0];
        let (residual, information) = self.parts(t);
        let r = t.rotation.to_rotation_matrix().into_inner();
        // Right perturbation: R' = R Exp(φ), t' = t + R ρ; δm = −R [n_c]× φ.
        let dm = -r * skew(&self.observed_normal);
        let mut j = Matrix6::zeros();
        j.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(skew(&self.reference_normal) * dm));
        if self.reference_offset.is_some() {
            // δr_d = δm · t + m · (R ρ) = tᵀ δm φ + n_cᵀ ρ.
            j.fixed_view_mut::<1, 3>(3, 0)
                .copy_from(&self.observed_normal.transpose());
            j.fixed_view_mut::<1, 3>(3, 3)
                .copy_from(&(t.translation.vector.transpose() * dm));
        }
        Linearized {
            residual,
            jacobians: [j, Matrix6::zeros()],
            information,
        }
    }

    fn residual(&self, poses: &[Pose], _: super::Objective) -> (Vector6<f64>, Matrix6<f64>) {
        self.parts(&poses[0])
    }

    fn robust(&self) -> Robust {
        self.robust
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pgo::factor::check_jacobians;
    use crate::pgo::{LmParams, Objective, PoseGraph};
    use nalgebra::{Translation3, UnitQuaternion};
    use std::sync::Arc;

    fn pose(t: [f64; 3], axis: [f64; 3]) -> Pose {
        Pose::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            UnitQuaternion::from_scaled_axis(Vector3::from(axis)),
        )
    }

    fn factor(vertex: usize, truth: &Pose, n_world: Vector3<f64>, d_world: f64) -> PlaneFactor {
        // The world plane seen from `truth`: n_c = Rᵀ n, d_c = d − n · t.
        let n_c = truth.rotation.inverse() * n_world;
        PlaneFactor {
            vertex,
            observed_normal: n_c,
            observed_offset: d_world - n_world.dot(&truth.translation.vector),
            reference_normal: n_world,
            reference_offset: Some(d_world),
            normal_std: 0.2f64.to_radians(),
            offset_std: 0.005,
            robust: Robust::None,
        }
    }

    #[test]
    fn jacobians_match_finite_differences() {
        let truth = pose([0.4, -1.2, 2.0], [0.3, -0.2, 0.5]);
        let n = Vector3::new(0.2, 0.9, -0.3).normalize();
        let mut f = factor(0, &truth, n, 1.7);
        let at = pose([0.5, -1.0, 1.9], [0.25, -0.1, 0.6]);
        for objective in [Objective::G2o, Objective::LogMap] {
            assert!(check_jacobians(&f, &[at], objective, 1e-6) < 1e-7);
        }
        f.reference_offset = None;
        assert!(check_jacobians(&f, &[at], Objective::G2o, 1e-6) < 1e-7);
    }

    #[test]
    fn a_plane_seen_from_its_pose_has_zero_residual_and_a_moved_pose_does_not() {
        let truth = pose([1.0, 2.0, 0.5], [0.1, 0.7, -0.2]);
        let n = Vector3::new(0.0, 0.0, 1.0);
        let f = factor(0, &truth, n, -0.3);
        assert!(f.residual(&[truth], Objective::G2o).0.norm() < 1e-12);
        // 2 cm along the normal: the offset row reads it exactly.
        let mut up = truth;
        up.translation.vector += n * 0.02;
        let r = f.residual(&[up], Objective::G2o).0;
        assert!((r[3] - 0.02).abs() < 1e-12 && r.fixed_rows::<3>(0).norm() < 1e-12);
        // Moving within the plane changes nothing; a tilt of 1° shows in the direction rows.
        let mut slide = truth;
        slide.translation.vector += Vector3::new(0.3, -0.4, 0.0);
        assert!(f.residual(&[slide], Objective::G2o).0.norm() < 1e-12);
        // (about an axis of the camera frame perpendicular to the plane's normal there).
        let axis = f.observed_normal.cross(&Vector3::x()).normalize() * 1f64.to_radians();
        let tilt = truth * pose([0.0; 3], axis.into());
        let d = f
            .residual(&[tilt], Objective::G2o)
            .0
            .fixed_rows::<3>(0)
            .norm();
        assert!((d - 1f64.to_radians().sin()).abs() < 1e-9, "{d}");
        assert!((f.angle(&tilt) - 1f64.to_radians()).abs() < 1e-9);
    }

    #[test]
    fn three_walls_pull_a_drifted_pose_back_through_the_graph() {
        // A two-vertex chain: vertex 0 fixed, vertex 1 drifted by 3 cm and 1° by a biased
        // odometry edge; three orthogonal planes seen from the true pose of vertex 1 bring it
        // back, against the edge.
        let truth1 = pose([1.0, 0.2, 0.0], [0.0, 0.0, 0.3]);
        let drift = pose([0.03, -0.02, 0.01], [0.0, 0.0, 1f64.to_radians()]);
        let mut g = PoseGraph::new();
        g.add_vertex(0, Pose::identity()).unwrap();
        g.add_vertex(1, truth1 * drift).unwrap();
        g.vertices[0].fixed = true;
        let info = Matrix6::from_diagonal(&Vector6::new(
            1e4, 1e4, 1e4, 1e5, 1e5, 1e5, // 1 cm, ~0.2°
        ));
        g.add_edge(0, 1, truth1 * drift, info, Robust::None)
            .unwrap();
        for (n, d) in [
            (Vector3::x(), 3.0),
            (Vector3::y(), -2.0),
            (Vector3::z(), -1.2),
        ] {
            let mut f = factor(1, &truth1, n, d);
            f.normal_std = 0.05f64.to_radians();
            f.offset_std = 0.001;
            g.add_factor(Arc::new(f)).unwrap();
        }
        crate::pgo::optimize(&mut g, &LmParams::default()).unwrap();
        let e = truth1.inverse() * g.vertices[1].pose;
        assert!(
            e.translation.vector.norm() < 0.003,
            "{}",
            e.translation.vector.norm()
        );
        assert!(
            e.rotation.angle().to_degrees() < 0.1,
            "{}",
            e.rotation.angle().to_degrees()
        );
    }
}

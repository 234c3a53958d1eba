//! SE(3) and SO(3) helpers on nalgebra's f64 isometries, with tangent vectors ordered
//! [translation ρ, rotation φ] as in g2o.
//!
//! Perturbations are on the right: T ⊞ δ = T · (exp(φ^), ρ), i.e. the translation step is taken
//! in the body frame and the rotation step about the body axes.

use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};

/// A rigid transform in 3D (f64).
pub type Pose = Isometry3<f64>;

/// The skew-symmetric matrix [v]× with [v]× w = v × w.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Applies the right perturbation δ = [ρ, φ] to a pose.
pub fn retract(t: &Pose, delta: &Vector6<f64>) -> Pose {
    let rho = delta.fixed_rows::<3>(0).into_owned();
    let phi = delta.fixed_rows::<3>(3).into_owned();
    let step = Pose::from_parts(
        Translation3::from(rho),
        UnitQuaternion::from_scaled_axis(phi),
    );
    t * step
}

/// The SE(3) exponential retraction T · Exp(δ), δ = [ρ, φ]: rotation exp(φ), translation
/// J_l(φ) ρ (a screw motion). It agrees with [`retract`] to first order, so the same Jacobians
/// hold; only large steps differ.
pub fn retract_exp(t: &Pose, delta: &Vector6<f64>) -> Pose {
    let rho = delta.fixed_rows::<3>(0).into_owned();
    let phi = delta.fixed_rows::<3>(3).into_owned();
    let a = phi.norm();
    let k = skew(&phi);
    let (b, c) = if a < 1e-5 {
        (0.5 - a * a / 24.0, 1.0 / 6.0 - a * a / 120.0)
    } else {
        ((1.0 - a.cos()) / (a * a), (a - a.sin()) / (a * a * a))
    };
    let jl = Matrix3::identity() + k * b + k * k * c;
    t * Pose::from_parts(
        Translation3::from(jl * rho),
        UnitQuaternion::from_scaled_axis(phi),
    )
}

/// The adjoint of T = (R, t) acting on [ρ, φ]: T · exp(δ) · T⁻¹ = exp(Ad_T δ),
/// Ad_T = [[R, [t]× R], [0, R]].
pub fn adjoint(t: &Pose) -> Matrix6<f64> {
    let r = t.rotation.to_rotation_matrix().into_inner();
    let mut ad = Matrix6::zeros();
    ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    ad.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(skew(&t.translation.vector) * r));
    ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
    ad
}

/// g2o's error vector of a pose: [t, q_xyz] with the quaternion sign chosen so that w ≥ 0.
pub fn to_vector_mqt(t: &Pose) -> Vector6<f64> {
    let q = t.rotation.quaternion();
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    let v = t.translation.vector;
    Vector6::new(v.x, v.y, v.z, s * q.i, s * q.j, s * q.k)
}

/// The derivative of [`to_vector_mqt`] of E · (exp(φ^), ρ) with respect to [ρ, φ] at zero:
/// [[R_E, 0], [0, ½ (w I + [q_xyz]×)]] (sign-adjusted quaternion).
pub fn d_vector_mqt(e: &Pose) -> Matrix6<f64> {
    let q = e.rotation.quaternion();
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    let (w, v) = (s * q.w, Vector3::new(s * q.i, s * q.j, s * q.k));
    let mut d = Matrix6::zeros();
    d.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&e.rotation.to_rotation_matrix().into_inner());
    d.fixed_view_mut::<3, 3>(3, 3)
        .copy_from(&((Matrix3::identity() * w + skew(&v)) * 0.5));
    d
}

/// The log-map vector of a pose: [t, Log(R)], the error GTSAM's between factors apply a g2o
/// file's information to (its χ² at GTSAM's solution is twice GTSAM's reported error).
pub fn to_vector_log(t: &Pose) -> Vector6<f64> {
    let v = t.translation.vector;
    let w = t.rotation.scaled_axis();
    Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

/// The inverse right Jacobian of SO(3) at θ: d Log(R exp(φ^)) / dφ at φ = 0.
pub fn right_jacobian_inverse(theta: &Vector3<f64>) -> Matrix3<f64> {
    let a = theta.norm();
    let k = skew(theta);
    let c = if a < 1e-5 {
        // Series of 1/θ² − (1 + cos θ) / (2 θ sin θ).
        1.0 / 12.0 + a * a / 720.0
    } else {
        1.0 / (a * a) - (1.0 + a.cos()) / (2.0 * a * a.sin())
    };
    Matrix3::identity() + k * 0.5 + k * k * c
}

/// The derivative of [`to_vector_log`] of E · (exp(φ^), ρ) with respect to [ρ, φ] at zero:
/// [[R_E, 0], [0, J_r⁻¹(Log R_E)]].
pub fn d_vector_log(e: &Pose) -> Matrix6<f64> {
    let mut d = Matrix6::zeros();
    d.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&e.rotation.to_rotation_matrix().into_inner());
    d.fixed_view_mut::<3, 3>(3, 3)
        .copy_from(&right_jacobian_inverse(&e.rotation.scaled_axis()));
    d
}

/// Rotation angle of a pose, radians.
pub fn angle(t: &Pose) -> f64 {
    t.rotation.angle()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(a: [f64; 6]) -> Pose {
        Pose::from_parts(
            Translation3::new(a[0], a[1], a[2]),
            UnitQuaternion::from_scaled_axis(Vector3::new(a[3], a[4], a[5])),
        )
    }

    /// Central differences of `f` under right perturbations of `e` against the analytic `d`.
    fn check(f: fn(&Pose) -> Vector6<f64>, d: &Matrix6<f64>, e: &Pose) {
        let h = 1e-6;
        for k in 0..6 {
            let mut dp = Vector6::zeros();
            dp[k] = h;
            let num = (f(&retract(e, &dp)) - f(&retract(e, &(-dp)))) / (2.0 * h);
            for r in 0..6 {
                assert!(
                    (num[r] - d[(r, k)]).abs() < 1e-7,
                    "{e:?} ({r},{k}): {} vs {}",
                    num[r],
                    d[(r, k)]
                );
            }
        }
    }

    #[test]
    fn mqt_derivative_matches_finite_differences() {
        let e = pose([0.3, -0.2, 0.5, 0.4, -0.7, 0.2]);
        check(to_vector_mqt, &d_vector_mqt(&e), &e);
    }

    #[test]
    fn log_derivative_matches_finite_differences() {
        // A general rotation, one near π, one near the identity (the series branch).
        for a in [
            [0.3, -0.2, 0.5, 0.4, -0.7, 0.2],
            [0.1, 0.0, -0.3, 2.5, 0.9, -1.1],
            [0.0, 0.2, 0.1, 1e-7, -2e-7, 0.0],
        ] {
            let e = pose(a);
            check(to_vector_log, &d_vector_log(&e), &e);
        }
    }

    #[test]
    fn exp_retraction_agrees_to_first_order_and_is_a_screw() {
        let t = pose([1.0, 2.0, -0.5, 0.3, 0.2, -0.4]);
        let small = Vector6::new(1e-4, -2e-4, 1e-4, 2e-4, 1e-4, -1e-4);
        let (a, b) = (retract(&t, &small), retract_exp(&t, &small));
        assert!((a.translation.vector - b.translation.vector).norm() < 1e-7);
        assert!(a.rotation.angle_to(&b.rotation) < 1e-12);
        // A quarter turn about z while moving 1 m along the body x: an arc of radius 2/π, ending
        // at (2/π, 2/π, 0).
        let d = Vector6::new(1.0, 0.0, 0.0, 0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let p = retract_exp(&Pose::identity(), &d).translation.vector;
        let k = 2.0 / std::f64::consts::PI;
        assert!((p - Vector3::new(k, k, 0.0)).norm() < 1e-12, "{p:?}");
    }

    #[test]
    fn adjoint_moves_perturbations_across() {
        let t = pose([1.0, 2.0, -0.5, 0.3, 0.2, -0.4]);
        let delta = Vector6::new(0.01, -0.02, 0.015, 0.005, 0.01, -0.008);
        // T · step(δ) vs step(Ad δ) · T, to first order.
        let lhs = retract(&t, &delta);
        let rhs = retract(&Pose::identity(), &(adjoint(&t) * delta)) * t;
        let diff = lhs.inverse() * rhs;
        assert!(diff.translation.vector.norm() < 1e-3 && diff.rotation.angle() < 1e-3);
    }
}

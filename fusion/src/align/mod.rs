//! The rigid transform T_world←visual between the visual SLAM frame (the first camera's) and the
//! radio world frame (the base stations'), with its covariance.
//!
//! Ingredients, any mix of:
//! - **point pairs** (a position in both frames with its covariance): time-synchronised camera
//!   positions (visual estimate ↔ radio estimate, covariance from the particle belief), the
//!   base station located in the visual frame from line-of-sight paths ↔ its known position,
//!   the visual start ↔ the known start position;
//! - **plane pairs**: a wall plane fitted to the Gaussian map ↔ the plane a first-order virtual
//!   anchor defines (normal (v − a)/‖v − a‖ through (a + v)/2, [`crate::planes`]);
//! - **direction pairs**: e.g. the floor normal of the map ↔ the world's z axis (up).
//!
//! Estimation: a closed-form weighted Umeyama/Kabsch start over the points and directions
//! (weights 1/σ²), then iteratively reweighted Gauss–Newton on SE(3) over every whitened
//! residual with a Huber kernel; pairs whose whitened residual stays beyond `outlier_sigma`
//! are dropped (outliers) and the fit repeated. The covariance is the inverse Gauss–Newton
//! Hessian at the optimum, in the left perturbation T ← exp([ρ, φ]) T (ρ metres, φ radians,
//! world frame), inflated by the reduced χ² when that exceeds 1.
//!
//! Units: metres, radians. Planes are n·x = d with unit n.

mod closed_form;
mod estimate;
#[cfg(test)]
mod tests;
mod translation;

pub use closed_form::wahba;
pub use estimate::estimate;
pub use translation::refine_translation;

use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};

/// A plane n·x = d.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    /// Unit normal.
    pub normal: Vector3<f64>,
    /// Offset along the normal, metres.
    pub offset: f64,
}

impl Plane {
    /// The plane through `point` with normal `normal` (normalised here).
    pub fn through(point: Vector3<f64>, normal: Vector3<f64>) -> Self {
        let n = normal.normalize();
        Self {
            normal: n,
            offset: n.dot(&point),
        }
    }

    /// Signed distance of `p` from the plane.
    pub fn distance(&self, p: &Vector3<f64>) -> f64 {
        self.normal.dot(p) - self.offset
    }

    /// The plane with the opposite normal (the same set of points).
    pub fn flipped(&self) -> Self {
        Self {
            normal: -self.normal,
            offset: -self.offset,
        }
    }

    /// The plane mapped by `t`.
    pub fn transformed(&self, t: &Isometry3<f64>) -> Self {
        let n = t.rotation * self.normal;
        Self {
            normal: n,
            offset: self.offset + n.dot(&t.translation.vector),
        }
    }

    /// Mirror image of `p` in the plane.
    pub fn mirror(&self, p: &Vector3<f64>) -> Vector3<f64> {
        p - 2.0 * self.distance(p) * self.normal
    }

    /// Angle between the planes' normals, radians, ignoring their sign.
    pub fn angle_to(&self, other: &Plane) -> f64 {
        self.normal.dot(&other.normal).abs().min(1.0).acos()
    }
}

/// A position seen in both frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointPair {
    /// In the visual frame.
    pub visual: Vector3<f64>,
    /// In the world frame.
    pub world: Vector3<f64>,
    /// Covariance of the residual world − T·visual (world frame), metres².
    pub covariance: Matrix3<f64>,
    /// What it is (for the report).
    pub label: PairKind,
}

/// What a point pair stands for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PairKind {
    /// A camera position (visual estimate ↔ radio estimate).
    Trajectory,
    /// A base station (located from line-of-sight paths ↔ known).
    BaseStation,
    /// The start position (visual origin ↔ known).
    Start,
}

/// A plane seen in both frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanePair {
    /// In the visual frame.
    pub visual: Plane,
    /// In the world frame (the normal's sign may differ; it is matched here).
    pub world: Plane,
    /// Standard deviation of the normal, radians.
    pub normal_std: f64,
    /// Standard deviation of the offset, metres.
    pub offset_std: f64,
}

/// A direction seen in both frames (unit vectors).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DirectionPair {
    /// In the visual frame.
    pub visual: Vector3<f64>,
    /// In the world frame.
    pub world: Vector3<f64>,
    /// Standard deviation, radians.
    pub std: f64,
}

/// Options of [`estimate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignOptions {
    /// Huber threshold on whitened residuals.
    pub huber: f64,
    /// Pairs whose whitened residual norm (per degree of freedom) exceeds this are outliers.
    pub outlier_sigma: f64,
    /// Gauss–Newton iterations per round.
    pub iterations: usize,
    /// Rounds of outlier rejection.
    pub rounds: usize,
}

impl Default for AlignOptions {
    fn default() -> Self {
        Self {
            huber: 2.0,
            outlier_sigma: 4.0,
            iterations: 20,
            rounds: 4,
        }
    }
}

/// The estimated alignment.
#[derive(Debug, Clone, PartialEq)]
pub struct Alignment {
    /// T_world←visual.
    pub transform: Isometry3<f64>,
    /// Covariance of the left perturbation [ρ (m), φ (rad)].
    pub covariance: Matrix6<f64>,
    /// Inlier flags of the point pairs, then the plane pairs, then the direction pairs.
    pub inliers: Vec<bool>,
    /// Reduced χ² of the inliers (whitened residual² per degree of freedom).
    pub reduced_chi2: f64,
    /// RMS of the inlier point residuals, metres.
    pub point_rms: f64,
    /// Inlier point pairs.
    pub point_inliers: usize,
    /// Inlier plane pairs.
    pub plane_inliers: usize,
}

impl Alignment {
    /// Standard deviations of translation (m) and rotation (rad) per axis.
    pub fn std(&self) -> ([f64; 3], [f64; 3]) {
        let d = |i: usize| self.covariance[(i, i)].max(0.0).sqrt();
        ([d(0), d(1), d(2)], [d(3), d(4), d(5)])
    }

    /// Error against a true transform: (rotation angle in degrees, translation in metres).
    pub fn error_to(&self, truth: &Isometry3<f64>) -> (f64, f64) {
        let d = truth.inverse() * self.transform;
        (
            d.rotation.angle().to_degrees(),
            (self.transform.translation.vector - truth.translation.vector).norm(),
        )
    }

    /// The 3×3 rotation covariance (radians²).
    pub fn rotation_covariance(&self) -> Matrix3<f64> {
        self.covariance.fixed_view::<3, 3>(3, 3).into_owned()
    }

    /// Covariance (world frame, metres²) of the image T·p of a visual-frame point p, from the
    /// alignment's own uncertainty.
    pub fn point_covariance(&self, p: &Vector3<f64>) -> Matrix3<f64> {
        // δ(T p) = ρ + φ × (T p) = ρ − [T p]× φ.
        let q = self.transform * nalgebra::Point3::from(*p);
        let mut j = nalgebra::Matrix3x6::<f64>::zeros();
        j.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&Matrix3::identity());
        j.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(-skew(&q.coords)));
        j * self.covariance * j.transpose()
    }
}

/// Why no alignment could be estimated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AlignError {
    /// The pairs do not fix all six degrees of freedom.
    #[error("the pairs do not determine the transform: {0}")]
    Degenerate(String),
    /// A pair is not finite or has a bad covariance.
    #[error("bad input: {0}")]
    Input(String),
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

fn exp_se3(xi: &Vector6<f64>) -> Isometry3<f64> {
    let rho = Vector3::new(xi[0], xi[1], xi[2]);
    let phi = Vector3::new(xi[3], xi[4], xi[5]);
    Isometry3::from_parts(
        Translation3::from(rho),
        UnitQuaternion::from_scaled_axis(phi),
    )
}

/// Whitening of a 3×3 covariance: L⁻¹ with C = L Lᵀ.
fn whitener(c: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    c.cholesky().and_then(|ch| ch.l().try_inverse())
}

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

use nalgebra::{
    Isometry3, Matrix3, Matrix6, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6,
};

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

/// Closed-form start: weighted Kabsch/Umeyama on the points and directions.
fn closed_form(
    points: &[(Vector3<f64>, Vector3<f64>, f64)],
    dirs: &[(Vector3<f64>, Vector3<f64>, f64)],
) -> Result<Isometry3<f64>, AlignError> {
    let wsum: f64 = points.iter().map(|p| p.2).sum();
    if wsum <= 0.0 {
        return Err(AlignError::Degenerate("no point pair".into()));
    }
    let mx = points.iter().map(|p| p.0 * p.2).sum::<Vector3<f64>>() / wsum;
    let my = points.iter().map(|p| p.1 * p.2).sum::<Vector3<f64>>() / wsum;
    let mut h = Matrix3::zeros();
    for (x, y, w) in points {
        h += (y - my) * (x - mx).transpose() * *w;
    }
    for (x, y, w) in dirs {
        h += y * x.transpose() * *w;
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return Err(AlignError::Degenerate("SVD failed".into()));
    };
    let s = &svd.singular_values;
    let smax = s.max();
    let mut sorted = [s[0], s[1], s[2]];
    sorted.sort_by(f64::total_cmp);
    if smax <= 0.0 || sorted[1] <= 1e-9 * smax {
        return Err(AlignError::Degenerate(
            "the points and directions span less than a plane (rotation about a line is free)"
                .into(),
        ));
    }
    let mut d = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = u * d * vt;
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = my - rot * mx;
    Ok(Isometry3::from_parts(Translation3::from(t), rot))
}

/// The rotation R that best maps each `body` direction onto its `world` direction (Wahba's
/// problem, by SVD), over (body, world, weight) triples; None when the directions do not span
/// a plane.
pub fn wahba(pairs: &[(Vector3<f64>, Vector3<f64>, f64)]) -> Option<UnitQuaternion<f64>> {
    let mut b = Matrix3::zeros();
    for (u, w, k) in pairs {
        b += w.normalize() * u.normalize().transpose() * *k;
    }
    let svd = b.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut s = [
        svd.singular_values[0],
        svd.singular_values[1],
        svd.singular_values[2],
    ];
    s.sort_by(f64::total_cmp);
    if s[2] <= 0.0 || s[1] < 1e-3 * s[2] {
        return None;
    }
    let mut d = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    Some(UnitQuaternion::from_rotation_matrix(
        &Rotation3::from_matrix_unchecked(u * d * vt),
    ))
}

/// One residual block: whitened residual of pair k at T.
enum Block<'a> {
    Point(&'a PointPair, Matrix3<f64>),
    Plane(&'a PlanePair),
    Dir(&'a DirectionPair),
}

impl Block<'_> {
    fn residual(&self, t: &Isometry3<f64>) -> Vec<f64> {
        match self {
            Block::Point(p, w) => {
                let r = p.world - (t.rotation * p.visual + t.translation.vector);
                let z = w * r;
                vec![z.x, z.y, z.z]
            }
            Block::Plane(p) => {
                let v = p.visual.transformed(t);
                // Match the sign of the world plane's normal.
                let wp = if v.normal.dot(&p.world.normal) < 0.0 {
                    p.world.flipped()
                } else {
                    p.world
                };
                let dn = (v.normal - wp.normal) / p.normal_std;
                vec![dn.x, dn.y, dn.z, (v.offset - wp.offset) / p.offset_std]
            }
            Block::Dir(d) => {
                let r = (t.rotation * d.visual - d.world) / d.std;
                vec![r.x, r.y, r.z]
            }
        }
    }

    /// Degrees of freedom the block constrains (for the outlier test).
    fn dof(&self) -> f64 {
        match self {
            Block::Point(..) => 3.0,
            Block::Plane(_) => 3.0,
            Block::Dir(_) => 2.0,
        }
    }
}

/// Estimates T_world←visual from the pairs (see the module documentation).
pub fn estimate(
    points: &[PointPair],
    planes: &[PlanePair],
    directions: &[DirectionPair],
    opts: &AlignOptions,
) -> Result<Alignment, AlignError> {
    let mut blocks: Vec<Block> = Vec::new();
    for (i, p) in points.iter().enumerate() {
        if !(p.visual.iter().chain(p.world.iter()).all(|v| v.is_finite())) {
            return Err(AlignError::Input(format!("point pair {i} is not finite")));
        }
        let w = whitener(&p.covariance).ok_or_else(|| {
            AlignError::Input(format!("point pair {i}: covariance not positive definite"))
        })?;
        blocks.push(Block::Point(p, w));
    }
    for (i, p) in planes.iter().enumerate() {
        if !(p.normal_std > 0.0 && p.offset_std > 0.0) {
            return Err(AlignError::Input(format!(
                "plane pair {i}: standard deviations must be > 0"
            )));
        }
        blocks.push(Block::Plane(p));
    }
    for (i, d) in directions.iter().enumerate() {
        if d.std <= 0.0 || d.visual.norm() < 0.5 || d.world.norm() < 0.5 {
            return Err(AlignError::Input(format!(
                "direction pair {i}: needs unit vectors and std > 0"
            )));
        }
        blocks.push(Block::Dir(d));
    }
    let mut inlier = vec![true; blocks.len()];
    // Closed-form start over the points and directions.
    let start_pts: Vec<_> = points
        .iter()
        .map(|p| (p.visual, p.world, 1.0 / (p.covariance.trace() / 3.0)))
        .collect();
    let start_dirs: Vec<_> = directions
        .iter()
        .map(|d| {
            // A direction weighs like a point pair one metre out.
            (
                d.visual.normalize(),
                d.world.normalize(),
                1.0 / (d.std * d.std),
            )
        })
        .collect();
    let mut t = closed_form(&start_pts, &start_dirs)?;
    let mut hessian = Matrix6::zeros();
    let mut chi2 = 0.0;
    let mut dof_used = 0.0;
    for round in 0..opts.rounds.max(1) {
        for _ in 0..opts.iterations.max(1) {
            let (h, g, c, m) = linearize(&blocks, &inlier, &t, opts.huber);
            hessian = h;
            chi2 = c;
            dof_used = m;
            let Some(step) = h.cholesky().map(|ch| ch.solve(&(-g))) else {
                return Err(AlignError::Degenerate(
                    "the pairs do not fix all six degrees of freedom (singular normal equations)"
                        .into(),
                ));
            };
            t = exp_se3(&step) * t;
            t.rotation.renormalize();
            if step.norm() < 1e-12 {
                break;
            }
        }
        // Outliers: whitened residual norm per dof beyond the gate.
        let mut changed = false;
        for (k, b) in blocks.iter().enumerate() {
            let r = b.residual(&t);
            let q = (r.iter().map(|v| v * v).sum::<f64>() / b.dof()).sqrt();
            let keep = q <= opts.outlier_sigma;
            if keep != inlier[k] {
                changed = true;
                inlier[k] = keep;
            }
        }
        if !changed && round > 0 {
            break;
        }
    }
    let (h, _, c, m) = linearize(&blocks, &inlier, &t, f64::INFINITY);
    if h.cholesky().is_some() {
        hessian = h;
        chi2 = c;
        dof_used = m;
    }
    let cov = hessian
        .try_inverse()
        .ok_or_else(|| AlignError::Degenerate("singular information at the optimum".into()))?;
    let dof = (dof_used - 6.0).max(1.0);
    let reduced = chi2 / dof;
    let cov = cov * reduced.max(1.0);
    let np = points.len();
    let (mut se, mut count) = (0.0, 0usize);
    for (k, p) in points.iter().enumerate() {
        if inlier[k] {
            se += (p.world - (t.rotation * p.visual + t.translation.vector)).norm_squared();
            count += 1;
        }
    }
    Ok(Alignment {
        transform: t,
        covariance: 0.5 * (cov + cov.transpose()),
        inliers: inlier.clone(),
        reduced_chi2: reduced,
        point_rms: (se / count.max(1) as f64).sqrt(),
        point_inliers: count,
        plane_inliers: inlier[np..np + planes.len()].iter().filter(|v| **v).count(),
    })
}

/// Re-estimates the translation of `a` with its rotation held: weighted least squares over the
/// point pairs (world − R·visual − t) and the plane offsets (d_w − d_v − n_w·t), Huber-weighted,
/// with outliers beyond `outlier_sigma` dropped. For pairs that cannot inform the rotation
/// (radio positions computed with an orientation input derived from this very alignment); the
/// rotation's covariance is kept and propagated to the translation at the points' centroid.
pub fn refine_translation(
    a: &Alignment,
    points: &[PointPair],
    planes: &[PlanePair],
    opts: &AlignOptions,
) -> Result<Alignment, AlignError> {
    let r = a.transform.rotation;
    let mut t = a.transform.translation.vector;
    let mut keep_p = vec![true; points.len()];
    let mut keep_l = vec![true; planes.len()];
    let whit: Vec<Matrix3<f64>> = points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            whitener(&p.covariance).ok_or_else(|| {
                AlignError::Input(format!("point pair {i}: covariance not positive definite"))
            })
        })
        .collect::<Result<_, _>>()?;
    let mut info = Matrix3::zeros();
    let mut chi2 = 0.0f64;
    let mut dof = 0.0f64;
    for _round in 0..opts.rounds.max(1) {
        for _ in 0..opts.iterations.max(1) {
            let mut h = Matrix3::zeros();
            let mut g = Vector3::zeros();
            chi2 = 0.0;
            dof = 0.0;
            for (k, p) in points.iter().enumerate().filter(|(k, _)| keep_p[*k]) {
                let w = whit[k];
                let z = w * (p.world - r * p.visual - t);
                let q = z.norm();
                let hw = if q <= opts.huber { 1.0 } else { opts.huber / q };
                let wtw = w.transpose() * w;
                h += wtw * hw;
                g += wtw * (p.world - r * p.visual - t) * hw;
                chi2 += q * q;
                dof += 3.0;
            }
            for (_, p) in planes.iter().enumerate().filter(|(k, _)| keep_l[*k]) {
                let nv = r * p.visual.normal;
                let wp = if nv.dot(&p.world.normal) < 0.0 {
                    p.world.flipped()
                } else {
                    p.world
                };
                let res = (wp.offset - p.visual.offset - nv.dot(&t)) / p.offset_std;
                let hw = if res.abs() <= opts.huber {
                    1.0
                } else {
                    opts.huber / res.abs()
                };
                let j = nv / p.offset_std;
                h += j * j.transpose() * hw;
                g += j * res * hw;
                chi2 += res * res;
                dof += 1.0;
            }
            let Some(step) = h.cholesky().map(|c| c.solve(&g)) else {
                return Err(AlignError::Degenerate(
                    "the pairs do not fix the translation".into(),
                ));
            };
            t += step;
            info = h;
            if step.norm() < 1e-12 {
                break;
            }
        }
        let mut changed = false;
        for (k, p) in points.iter().enumerate() {
            let q = (whit[k] * (p.world - r * p.visual - t)).norm() / 3f64.sqrt();
            let keep = q <= opts.outlier_sigma;
            changed |= keep != keep_p[k];
            keep_p[k] = keep;
        }
        for (k, p) in planes.iter().enumerate() {
            let nv = r * p.visual.normal;
            let wp = if nv.dot(&p.world.normal) < 0.0 {
                p.world.flipped()
            } else {
                p.world
            };
            let q = ((wp.offset - p.visual.offset - nv.dot(&t)) / p.offset_std).abs();
            let keep = q <= opts.outlier_sigma;
            changed |= keep != keep_l[k];
            keep_l[k] = keep;
        }
        if !changed {
            break;
        }
    }
    let reduced = chi2 / (dof - 3.0).max(1.0);
    let cov_t = info
        .try_inverse()
        .ok_or_else(|| AlignError::Degenerate("singular translation information".into()))?
        * reduced.max(1.0);
    // The rotation's uncertainty moves t as −[R c]× φ about the world image of the centroid.
    let n = keep_p.iter().filter(|k| **k).count().max(1) as f64;
    let c = points
        .iter()
        .zip(&keep_p)
        .filter(|(_, k)| **k)
        .map(|(p, _)| r * p.visual)
        .sum::<Vector3<f64>>()
        / n;
    let jr = -skew(&c);
    let cov_r = a.rotation_covariance();
    let mut cov = Matrix6::zeros();
    cov.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(cov_t + jr * cov_r * jr.transpose()));
    cov.fixed_view_mut::<3, 3>(3, 3).copy_from(&cov_r);
    let crt = jr * cov_r;
    cov.fixed_view_mut::<3, 3>(0, 3).copy_from(&crt);
    cov.fixed_view_mut::<3, 3>(3, 0).copy_from(&crt.transpose());
    let transform = Isometry3::from_parts(Translation3::from(t), r);
    let (mut se, mut count) = (0.0, 0usize);
    for (p, k) in points.iter().zip(&keep_p) {
        if *k {
            se += (p.world - (r * p.visual + t)).norm_squared();
            count += 1;
        }
    }
    let mut inliers = keep_p.clone();
    inliers.extend(&keep_l);
    Ok(Alignment {
        transform,
        covariance: cov,
        inliers,
        reduced_chi2: reduced,
        point_rms: (se / count.max(1) as f64).sqrt(),
        point_inliers: count,
        plane_inliers: keep_l.iter().filter(|k| **k).count(),
    })
}

/// Gauss–Newton normal equations by central differences on the left perturbation; Huber
/// weights per block. Returns (H, g, χ² of the inliers, residual components used).
fn linearize(
    blocks: &[Block],
    inlier: &[bool],
    t: &Isometry3<f64>,
    huber: f64,
) -> (Matrix6<f64>, Vector6<f64>, f64, f64) {
    let mut h = Matrix6::zeros();
    let mut g = Vector6::zeros();
    let mut chi2 = 0.0;
    let mut m = 0.0;
    let eps = 1e-6;
    for (b, _) in blocks.iter().zip(inlier).filter(|(_, k)| **k) {
        let r0 = b.residual(t);
        let n = r0.len();
        let mut j = vec![[0.0f64; 6]; n];
        for a in 0..6 {
            let mut xi = Vector6::zeros();
            xi[a] = eps;
            let rp = b.residual(&(exp_se3(&xi) * t));
            xi[a] = -eps;
            let rm = b.residual(&(exp_se3(&xi) * t));
            for c in 0..n {
                j[c][a] = (rp[c] - rm[c]) / (2.0 * eps);
            }
        }
        let q2: f64 = r0.iter().map(|v| v * v).sum();
        let q = q2.sqrt();
        let w = if q <= huber { 1.0 } else { huber / q };
        chi2 += q2;
        m += b.dof();
        for c in 0..n {
            for a in 0..6 {
                g[a] += w * j[c][a] * r0[c];
                for bb in 0..6 {
                    h[(a, bb)] += w * j[c][a] * j[c][bb];
                }
            }
        }
    }
    (h, g, chi2, m)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(2.5, -1.0, 1.4),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 1.9),
        )
    }

    /// Deterministic pseudo-random numbers in [-1, 1).
    fn noise(k: usize) -> f64 {
        let x = ((k as f64 + 1.0) * 12.9898).sin() * 43758.5453;
        2.0 * (x - x.floor()) - 1.0
    }

    fn trajectory(n: usize, sigma: f64, outliers: &[usize]) -> Vec<PointPair> {
        let t = truth();
        (0..n)
            .map(|i| {
                let s = i as f64 / n as f64;
                let v = Vector3::new(1.5 * (3.0 * s).sin(), 0.8 * s, 0.3 * (5.0 * s).cos());
                let mut w = t.rotation * v + t.translation.vector;
                w += Vector3::new(noise(3 * i), noise(3 * i + 1), noise(3 * i + 2)) * sigma;
                if outliers.contains(&i) {
                    w += Vector3::new(0.8, -0.5, 0.3);
                }
                PointPair {
                    visual: v,
                    world: w,
                    covariance: Matrix3::identity() * sigma * sigma,
                    label: PairKind::Trajectory,
                }
            })
            .collect()
    }

    #[test]
    fn recovers_a_known_transform_despite_outliers() {
        let outliers = [3, 17, 40, 41, 77];
        let pts = trajectory(100, 0.01, &outliers);
        let a = estimate(&pts, &[], &[], &AlignOptions::default()).expect("aligns");
        let (deg, m) = a.error_to(&truth());
        assert!(deg < 0.3 && m < 0.005, "error {deg}° {m} m");
        for (k, flag) in a.inliers.iter().enumerate() {
            assert_eq!(*flag, !outliers.contains(&k), "pair {k}");
        }
        // The covariance is of the right order: the 1-sigma rotation is a fraction of a degree.
        let (st, sr) = a.std();
        assert!(st.iter().all(|s| *s > 1e-4 && *s < 0.01), "{st:?}");
        assert!(sr.iter().all(|s| *s > 1e-5 && *s < 0.01), "{sr:?}");
        // Without rejection the outliers pull the estimate off.
        let plain = estimate(
            &pts,
            &[],
            &[],
            &AlignOptions {
                huber: f64::INFINITY,
                outlier_sigma: f64::INFINITY,
                ..Default::default()
            },
        )
        .expect("aligns");
        let (_, m_plain) = plain.error_to(&truth());
        assert!(m_plain > 2.0 * m, "{m_plain} vs {m}");
    }

    #[test]
    fn planes_fix_what_collinear_points_leave_free() {
        // Points on a line leave the rotation about it free; two walls and a floor fix it.
        let t = truth();
        let pts: Vec<PointPair> = (0..20)
            .map(|i| {
                let v = Vector3::new(0.1 * i as f64, 0.0, 0.0);
                PointPair {
                    visual: v,
                    world: t.rotation * v + t.translation.vector,
                    covariance: Matrix3::identity() * 1e-4,
                    label: PairKind::Trajectory,
                }
            })
            .collect();
        assert!(matches!(
            estimate(&pts, &[], &[], &AlignOptions::default()),
            Err(AlignError::Degenerate(_))
        ));
        let walls = [
            Plane::through(Vector3::new(0.0, 2.0, 0.0), Vector3::new(0.0, 1.0, 0.0)),
            Plane::through(Vector3::new(0.0, 0.0, -1.0), Vector3::new(0.2, 0.0, 1.0)),
        ];
        let planes: Vec<PlanePair> = walls
            .iter()
            .enumerate()
            .map(|(k, p)| PlanePair {
                visual: *p,
                // The world plane with its normal flipped for one of them: sign-free matching.
                world: if k == 0 {
                    p.transformed(&t).flipped()
                } else {
                    p.transformed(&t)
                },
                normal_std: 0.01,
                offset_std: 0.01,
            })
            .collect();
        // One plane of an outlier (a table top matched by mistake).
        let mut all = planes.clone();
        all.push(PlanePair {
            visual: Plane::through(Vector3::new(0.0, 0.0, 0.0), Vector3::new(1.0, 1.0, 0.0)),
            world: Plane::through(Vector3::new(5.0, 0.0, 0.0), Vector3::new(0.0, 0.0, 1.0)),
            normal_std: 0.01,
            offset_std: 0.01,
        });
        // Start the closed form with a direction (points alone are degenerate).
        let dir = DirectionPair {
            visual: walls[0].normal,
            world: t.rotation * walls[0].normal,
            std: 0.05,
        };
        let a = estimate(&pts, &all, &[dir], &AlignOptions::default()).expect("aligns");
        let (deg, m) = a.error_to(&t);
        assert!(deg < 0.01 && m < 1e-3, "{deg}° {m} m");
        assert_eq!(a.plane_inliers, 2);
    }

    #[test]
    fn wahba_recovers_a_rotation() {
        let r = truth().rotation;
        let body = [
            Vector3::new(1.0, 0.2, 0.1),
            Vector3::new(-0.3, 1.0, 0.5),
            Vector3::new(0.1, -0.4, 1.0),
        ];
        let pairs: Vec<_> = body.iter().map(|u| (*u, r * u, 1.0)).collect();
        let q = wahba(&pairs).expect("spans");
        assert!(q.angle_to(&r) < 1e-9);
        // Two directions suffice; one does not.
        assert!(wahba(&pairs[..2]).expect("spans").angle_to(&r) < 1e-9);
        assert!(wahba(&pairs[..1]).is_none());
    }

    #[test]
    fn plane_geometry() {
        let p = Plane::through(Vector3::new(0.0, 0.0, 3.0), Vector3::new(0.0, 0.0, 2.0));
        assert_eq!(p.offset, 3.0);
        assert_eq!(
            p.mirror(&Vector3::new(1.0, 2.0, 1.0)),
            Vector3::new(1.0, 2.0, 5.0)
        );
        let t = truth();
        let q = Vector3::new(0.3, 0.2, 3.0);
        let pt = p.transformed(&t);
        assert!(pt.distance(&(t.rotation * q + t.translation.vector)).abs() < 1e-12);
        assert!((p.flipped().distance(&q) + p.distance(&q)).abs() < 1e-15);
    }
}

//! The full SE(3) estimate: iteratively reweighted Gauss–Newton with a Huber kernel over the
//! whitened residual blocks of every pair, with outlier rounds, from the closed-form start.

use super::closed_form::closed_form;
use super::{
    AlignError, AlignOptions, Alignment, DirectionPair, PlanePair, PointPair, exp_se3, whitener,
};
use nalgebra::{Isometry3, Matrix3, Matrix6, Vector6};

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

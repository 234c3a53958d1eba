//! The translation-only refinement of an alignment: its rotation held, the translation
//! re-estimated from point pairs and plane offsets (for pairs that cannot inform the rotation).

use super::{AlignError, AlignOptions, Alignment, Plane, PlanePair, PointPair, skew, whitener};
use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3};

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
    let whit: Vec<Matrix3<f64>> = points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            whitener(&p.covariance).ok_or_else(|| {
                AlignError::Input(format!("point pair {i}: covariance not positive definite"))
            })
        })
        .collect::<Result<_, _>>()?;
    let mut fit = TranslationFit {
        points,
        planes,
        whit,
        r: a.transform.rotation,
        t: a.transform.translation.vector,
        keep_p: vec![true; points.len()],
        keep_l: vec![true; planes.len()],
        info: Matrix3::zeros(),
        chi2: 0.0,
        dof: 0.0,
    };
    for _round in 0..opts.rounds.max(1) {
        for _ in 0..opts.iterations.max(1) {
            if fit.gauss_newton_step(opts.huber)? {
                break;
            }
        }
        if !fit.reject_outliers(opts.outlier_sigma) {
            break;
        }
    }
    fit.alignment(a)
}

/// The state of the translation fit: the rotation held, the translation, the pairs kept, and
/// the information and χ² of the last Gauss–Newton step.
struct TranslationFit<'a> {
    points: &'a [PointPair],
    planes: &'a [PlanePair],
    /// Whitener of each point pair's covariance.
    whit: Vec<Matrix3<f64>>,
    r: UnitQuaternion<f64>,
    t: Vector3<f64>,
    keep_p: Vec<bool>,
    keep_l: Vec<bool>,
    info: Matrix3<f64>,
    chi2: f64,
    dof: f64,
}

/// A plane pair's world plane with its normal turned to the side of the rotated visual normal.
fn world_plane_facing(p: &PlanePair, nv: &Vector3<f64>) -> Plane {
    if nv.dot(&p.world.normal) < 0.0 {
        p.world.flipped()
    } else {
        p.world
    }
}

/// Huber weight of a whitened residual of size `q`.
fn huber_weight(q: f64, huber: f64) -> f64 {
    if q <= huber { 1.0 } else { huber / q }
}

impl TranslationFit<'_> {
    /// The rotated visual normal of plane pair `p` and its whitened offset residual at `t`.
    fn plane_residual(&self, p: &PlanePair) -> (Vector3<f64>, f64) {
        let nv = self.r * p.visual.normal;
        let wp = world_plane_facing(p, &nv);
        let res = (wp.offset - p.visual.offset - nv.dot(&self.t)) / p.offset_std;
        (nv, res)
    }

    /// One Huber-weighted Gauss–Newton step over the kept pairs; true once the step is
    /// negligible.
    fn gauss_newton_step(&mut self, huber: f64) -> Result<bool, AlignError> {
        let (r, t) = (self.r, self.t);
        let mut h = Matrix3::zeros();
        let mut g = Vector3::zeros();
        self.chi2 = 0.0;
        self.dof = 0.0;
        for (k, p) in self
            .points
            .iter()
            .enumerate()
            .filter(|(k, _)| self.keep_p[*k])
        {
            let w = self.whit[k];
            let z = w * (p.world - r * p.visual - t);
            let q = z.norm();
            let hw = huber_weight(q, huber);
            let wtw = w.transpose() * w;
            h += wtw * hw;
            g += wtw * (p.world - r * p.visual - t) * hw;
            self.chi2 += q * q;
            self.dof += 3.0;
        }
        for (_, p) in self
            .planes
            .iter()
            .enumerate()
            .filter(|(k, _)| self.keep_l[*k])
        {
            let (nv, res) = self.plane_residual(p);
            let hw = huber_weight(res.abs(), huber);
            let j = nv / p.offset_std;
            h += j * j.transpose() * hw;
            g += j * res * hw;
            self.chi2 += res * res;
            self.dof += 1.0;
        }
        let Some(step) = h.cholesky().map(|c| c.solve(&g)) else {
            return Err(AlignError::Degenerate(
                "the pairs do not fix the translation".into(),
            ));
        };
        self.t += step;
        self.info = h;
        Ok(step.norm() < 1e-12)
    }

    /// Marks the pairs beyond `outlier_sigma` as outliers (and the others as inliers); true
    /// when that changed any.
    fn reject_outliers(&mut self, outlier_sigma: f64) -> bool {
        let (r, t) = (self.r, self.t);
        let mut changed = false;
        for (k, p) in self.points.iter().enumerate() {
            let q = (self.whit[k] * (p.world - r * p.visual - t)).norm() / 3f64.sqrt();
            let keep = q <= outlier_sigma;
            changed |= keep != self.keep_p[k];
            self.keep_p[k] = keep;
        }
        for (k, p) in self.planes.iter().enumerate() {
            let q = self.plane_residual(p).1.abs();
            let keep = q <= outlier_sigma;
            changed |= keep != self.keep_l[k];
            self.keep_l[k] = keep;
        }
        changed
    }

    /// The covariance of [ρ, φ]: the translation's (inflated by the reduced χ²) plus the held
    /// rotation's, which moves t as −[R c]× φ about the world image of the kept points'
    /// centroid c. With the reduced χ².
    fn covariance(&self, a: &Alignment) -> Result<(Matrix6<f64>, f64), AlignError> {
        let r = self.r;
        let reduced = self.chi2 / (self.dof - 3.0).max(1.0);
        let cov_t = self
            .info
            .try_inverse()
            .ok_or_else(|| AlignError::Degenerate("singular translation information".into()))?
            * reduced.max(1.0);
        let n = self.keep_p.iter().filter(|k| **k).count().max(1) as f64;
        let c = self
            .points
            .iter()
            .zip(&self.keep_p)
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
        Ok((cov, reduced))
    }

    /// The refined alignment, with the point RMS and the inlier counts.
    fn alignment(&self, a: &Alignment) -> Result<Alignment, AlignError> {
        let (r, t) = (self.r, self.t);
        let (cov, reduced) = self.covariance(a)?;
        let transform = Isometry3::from_parts(Translation3::from(t), r);
        let (mut se, mut count) = (0.0, 0usize);
        for (p, k) in self.points.iter().zip(&self.keep_p) {
            if *k {
                se += (p.world - (r * p.visual + t)).norm_squared();
                count += 1;
            }
        }
        let mut inliers = self.keep_p.clone();
        inliers.extend(&self.keep_l);
        Ok(Alignment {
            transform,
            covariance: cov,
            inliers,
            reduced_chi2: reduced,
            point_rms: (se / count.max(1) as f64).sqrt(),
            point_inliers: count,
            plane_inliers: self.keep_l.iter().filter(|k| **k).count(),
        })
    }
}

//! Trajectory metrics as the field computes them (TUM/evo conventions): association by
//! timestamp (greedy closest-first within a tolerance) or by frame index; Umeyama alignment
//! (SE(3) or Sim(3), reflection-safe); ATE of positions (RMSE, mean, median, max, std) and RPE
//! (translation and rotation at a frame delta).

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use serde::Serialize;

/// A rigid pose (camera-to-world).
pub type Pose = nalgebra::Isometry3<f64>;

/// A timestamped trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// Timestamps, seconds (frame index / fps where a format has none).
    pub stamps: Vec<f64>,
    /// Camera-to-world poses.
    pub poses: Vec<Pose>,
}

/// How the estimate is aligned to the ground truth before ATE.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Alignment {
    /// Rotation and translation (RGB-D: metric scale is observed).
    Se3,
    /// Rotation, translation and scale (monocular or scale-free estimates).
    Sim3,
    /// No alignment: both in the same frame already.
    None,
}

impl std::str::FromStr for Alignment {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "se3" => Ok(Self::Se3),
            "sim3" => Ok(Self::Sim3),
            "none" => Ok(Self::None),
            _ => Err(format!("unknown alignment `{s}` (se3, sim3, none)")),
        }
    }
}

/// A similarity transform x ↦ s R x + t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    /// Rotation.
    pub rotation: Rotation3<f64>,
    /// Translation.
    pub translation: Vector3<f64>,
    /// Scale (1 for SE(3)).
    pub scale: f64,
}

impl Similarity {
    /// The identity.
    pub fn identity() -> Self {
        Self {
            rotation: Rotation3::identity(),
            translation: Vector3::zeros(),
            scale: 1.0,
        }
    }
    /// Applies to a point.
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p * self.scale + self.translation
    }
    /// Applies to a camera-to-world pose (position scaled, orientation rotated).
    pub fn apply_pose(&self, p: &Pose) -> Pose {
        let t = self.apply(&p.translation.vector);
        let r = UnitQuaternion::from_rotation_matrix(&self.rotation) * p.rotation;
        Pose::from_parts(t.into(), r)
    }
}

/// Errors of trajectory evaluation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrajectoryError {
    /// Too few associated poses for the alignment.
    #[error("only {0} associated poses; at least 3 are needed")]
    TooFew(usize),
    /// Lengths differ when associating by index.
    #[error(
        "association by frame index needs equal lengths: estimate has {0} poses, ground truth {1}"
    )]
    LengthMismatch(usize, usize),
    /// No common timestamps.
    #[error("no estimated timestamp is within {0} s of a ground-truth timestamp")]
    NoCommonStamps(f64),
}

/// Pairs (estimate index, ground-truth index) by timestamp: TUM's greedy closest-first rule.
pub fn associate_by_time(
    est: &[f64],
    gt: &[f64],
    max_diff: f64,
) -> Result<Vec<(usize, usize)>, TrajectoryError> {
    let mut cand: Vec<(f64, usize, usize)> = Vec::new();
    // Both sorted in practice: a two-pointer window keeps this linear-ish.
    let mut start = 0;
    for (i, &te) in est.iter().enumerate() {
        while start < gt.len() && gt[start] < te - max_diff {
            start += 1;
        }
        let mut j = start;
        while j < gt.len() && gt[j] <= te + max_diff {
            let d = (te - gt[j]).abs();
            if d < max_diff {
                cand.push((d, i, j));
            }
            j += 1;
        }
    }
    cand.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let (mut ue, mut ug) = (vec![false; est.len()], vec![false; gt.len()]);
    let mut pairs = Vec::new();
    for (_, i, j) in cand {
        if !ue[i] && !ug[j] {
            ue[i] = true;
            ug[j] = true;
            pairs.push((i, j));
        }
    }
    pairs.sort();
    if pairs.is_empty() {
        return Err(TrajectoryError::NoCommonStamps(max_diff));
    }
    Ok(pairs)
}

/// Umeyama (1991): the similarity minimising Σ‖s R xᵢ + t − yᵢ‖², with det R = +1 enforced.
pub fn umeyama(
    x: &[Vector3<f64>],
    y: &[Vector3<f64>],
    with_scale: bool,
) -> Result<Similarity, TrajectoryError> {
    let n = x.len();
    if n < 3 {
        return Err(TrajectoryError::TooFew(n));
    }
    let nf = n as f64;
    let mx = x.iter().sum::<Vector3<f64>>() / nf;
    let my = y.iter().sum::<Vector3<f64>>() / nf;
    let mut cov = Matrix3::zeros();
    let mut var_x = 0.0;
    for (a, b) in x.iter().zip(y) {
        let (da, db) = (a - mx, b - my);
        cov += db * da.transpose();
        var_x += da.norm_squared();
    }
    cov /= nf;
    var_x /= nf;
    let svd = cov.svd(true, true);
    let (u, vt) = (
        svd.u.unwrap_or_else(Matrix3::identity),
        svd.v_t.unwrap_or_else(Matrix3::identity),
    );
    let mut s = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        s[(2, 2)] = -1.0;
    }
    let r = u * s * vt;
    let scale = if with_scale && var_x > 0.0 {
        (Matrix3::from_diagonal(&svd.singular_values) * s).trace() / var_x
    } else {
        1.0
    };
    let t = my - r * mx * scale;
    Ok(Similarity {
        rotation: Rotation3::from_matrix_unchecked(r),
        translation: t,
        scale,
    })
}

/// Summary statistics of a set of errors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stats {
    /// Root mean square.
    pub rmse: f64,
    /// Mean.
    pub mean: f64,
    /// Median.
    pub median: f64,
    /// Maximum.
    pub max: f64,
    /// Standard deviation.
    pub std: f64,
    /// Number of values.
    pub count: usize,
}

impl Stats {
    /// Statistics of `v` (empty gives zeros).
    pub fn of(v: &[f64]) -> Self {
        let n = v.len();
        if n == 0 {
            return Self {
                rmse: 0.0,
                mean: 0.0,
                median: 0.0,
                max: 0.0,
                std: 0.0,
                count: 0,
            };
        }
        let mean = v.iter().sum::<f64>() / n as f64;
        let rmse = (v.iter().map(|x| x * x).sum::<f64>() / n as f64).sqrt();
        let std = (v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64).sqrt();
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        let median = if n % 2 == 1 {
            s[n / 2]
        } else {
            0.5 * (s[n / 2 - 1] + s[n / 2])
        };
        Self {
            rmse,
            mean,
            median,
            max: s[n - 1],
            std,
            count: n,
        }
    }
}

/// ATE of associated poses after alignment: per-pair position errors and the alignment used.
pub fn ate(
    est: &[Pose],
    gt: &[Pose],
    pairs: &[(usize, usize)],
    align: Alignment,
) -> Result<(Vec<f64>, Similarity), TrajectoryError> {
    let x: Vec<Vector3<f64>> = pairs
        .iter()
        .map(|&(i, _)| est[i].translation.vector)
        .collect();
    let y: Vec<Vector3<f64>> = pairs
        .iter()
        .map(|&(_, j)| gt[j].translation.vector)
        .collect();
    let sim = match align {
        Alignment::None => Similarity::identity(),
        Alignment::Se3 => umeyama(&x, &y, false)?,
        Alignment::Sim3 => umeyama(&x, &y, true)?,
    };
    let errors = x
        .iter()
        .zip(&y)
        .map(|(a, b)| (sim.apply(a) - b).norm())
        .collect();
    Ok((errors, sim))
}

/// RPE over associated pose pairs `delta` apart (in association order): translation errors
/// (metres) and rotation errors (degrees) of E = (Qᵢ⁻¹Qᵢ₊δ)⁻¹ (Pᵢ⁻¹Pᵢ₊δ).
pub fn rpe(
    est: &[Pose],
    gt: &[Pose],
    pairs: &[(usize, usize)],
    delta: usize,
) -> (Vec<f64>, Vec<f64>) {
    let (mut t, mut r) = (Vec::new(), Vec::new());
    if delta == 0 {
        return (t, r);
    }
    for w in 0..pairs.len().saturating_sub(delta) {
        let (a, b) = (pairs[w], pairs[w + delta]);
        let q = gt[a.1].inverse() * gt[b.1];
        let p = est[a.0].inverse() * est[b.0];
        let e = q.inverse() * p;
        t.push(e.translation.vector.norm());
        r.push(e.rotation.angle().to_degrees());
    }
    (t, r)
}

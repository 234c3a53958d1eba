//! Robust weighted location of a point cloud (the base stations located from line-of-sight
//! paths): the median rule drops the outliers, the rest is averaged with its covariance.

use nalgebra::{Matrix3, Vector3};

/// Robust location of points: the coordinate-wise median, then the mean of the points within
/// three median absolute deviations (at least 2 cm) of it; with its covariance (spread / n).
pub fn robust_mean(pts: &[Vector3<f64>]) -> Option<(Vector3<f64>, Matrix3<f64>, usize)> {
    let weighted: Vec<(Vector3<f64>, f64)> = pts.iter().map(|p| (*p, 1.0)).collect();
    weighted_robust_mean(&weighted)
}

/// [`robust_mean`] with a weight per point: the outliers go by the same median rule, the mean
/// of the rest is weighted, and its covariance is the weighted spread over the effective
/// number of points (Σw)²/Σw².
pub fn weighted_robust_mean(
    pts: &[(Vector3<f64>, f64)],
) -> Option<(Vector3<f64>, Matrix3<f64>, usize)> {
    if pts.is_empty() {
        return None;
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let m = Vector3::new(
        median(pts.iter().map(|p| p.0.x).collect()),
        median(pts.iter().map(|p| p.0.y).collect()),
        median(pts.iter().map(|p| p.0.z).collect()),
    );
    let mad = median(pts.iter().map(|p| (p.0 - m).norm()).collect()).max(0.02);
    let keep: Vec<&(Vector3<f64>, f64)> = pts
        .iter()
        .filter(|p| (p.0 - m).norm() <= 3.0 * mad && p.1 > 0.0 && p.1.is_finite())
        .collect();
    if keep.is_empty() {
        return None;
    }
    let sw: f64 = keep.iter().map(|p| p.1).sum();
    let sw2: f64 = keep.iter().map(|p| p.1 * p.1).sum();
    let mean = keep.iter().map(|p| p.0 * p.1).sum::<Vector3<f64>>() / sw;
    let mut c = Matrix3::zeros();
    for p in &keep {
        let d = p.0 - mean;
        c += d * d.transpose() * p.1;
    }
    let n_eff = sw * sw / sw2;
    let c = c / sw * (n_eff / (n_eff - 1.0).max(1.0)) / n_eff + Matrix3::identity() * 1e-6;
    Some((mean, c, keep.len()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robust_mean_ignores_outliers() {
        let mut pts: Vec<Vector3<f64>> = (0..20)
            .map(|i| {
                Vector3::new(
                    1.0 + 0.001 * (i % 5) as f64,
                    2.0,
                    3.0 - 0.001 * (i % 3) as f64,
                )
            })
            .collect();
        pts.push(Vector3::new(5.0, 5.0, 5.0));
        pts.push(Vector3::new(-4.0, 2.0, 3.0));
        let (m, c, n) = robust_mean(&pts).expect("points");
        assert_eq!(n, 20);
        assert!((m - Vector3::new(1.002, 2.0, 2.999)).norm() < 1e-3, "{m}");
        assert!(c.trace() < 1e-4);
    }

    #[test]
    fn weights_pull_the_robust_mean_and_outliers_still_go() {
        // Ten points at x = 0 of weight 9 and ten at x = 0.01 of weight 1: the mean sits at
        // 0.001; an outlier of any weight is dropped.
        let mut pts: Vec<(Vector3<f64>, f64)> = (0..10)
            .map(|_| (Vector3::zeros(), 9.0))
            .chain((0..10).map(|_| (Vector3::new(0.01, 0.0, 0.0), 1.0)))
            .collect();
        pts.push((Vector3::new(3.0, 0.0, 0.0), 1e6));
        let (m, c, n) = weighted_robust_mean(&pts).expect("points");
        assert_eq!(n, 20);
        assert!((m.x - 0.001).abs() < 1e-12, "{m}");
        assert!(c[(0, 0)] > 0.0 && c[(0, 0)] < 1e-5);
        // Equal weights give the plain robust mean.
        let plain: Vec<Vector3<f64>> = pts.iter().map(|p| p.0).collect();
        let (m1, _, n1) = robust_mean(&plain).expect("points");
        assert_eq!(n1, 20);
        assert!((m1.x - 0.005).abs() < 1e-12);
        assert!(weighted_robust_mean(&[]).is_none());
    }
}

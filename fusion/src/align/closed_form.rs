//! Closed-form rotations by SVD: the weighted Kabsch/Umeyama start of the alignment over point
//! and direction pairs, and Wahba's problem over weighted direction pairs.

use super::AlignError;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Closed-form start: weighted Kabsch/Umeyama on the points and directions.
pub(super) fn closed_form(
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

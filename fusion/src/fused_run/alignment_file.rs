//! The contents of `alignment.json`: the final T_world←visual with its covariance, its error
//! against the truth, and every re-estimation with the base stations it located.

use super::{Fusion, row_major};
use crate::align::Alignment;
use nalgebra::{Isometry3, Point3, Vector3};

/// `alignment.json` of the final alignment `a` (`truth_t`: the true T_world←visual, `err` the
/// error of `a` against it).
pub(super) fn alignment_json(
    fusion: &Fusion,
    a: &Alignment,
    truth_t: Option<Isometry3<f64>>,
    err: Option<(f64, f64)>,
) -> serde_json::Value {
    let t = a.transform;
    let (sd_t, sd_r) = a.std();
    let cov: Vec<Vec<f64>> = (0..6)
        .map(|i| (0..6).map(|j| a.covariance[(i, j)]).collect())
        .collect();
    let history: Vec<serde_json::Value> = fusion
        .alignment_history
        .iter()
        .map(|(f, h)| {
            let e = truth_t.map(|tt| h.error_to(&tt));
            let bs = fusion
                .bs_visual
                .iter()
                .find(|(g, _)| g == f)
                .map(|(_, b)| b.clone());
            let bs_err: Option<Vec<Option<f64>>> = truth_t.zip(bs.as_ref()).map(|(tt, b)| {
                b.iter()
                    .zip(fusion.pas())
                    .map(|(x, pa)| {
                        x.map(|(v, _)| {
                            let tv = tt.inverse() * Point3::from(*pa);
                            100.0 * (Vector3::from(v) - tv.coords).norm()
                        })
                    })
                    .collect()
            });
            serde_json::json!({
                "frame": f,
                "base_stations_visual": bs,
                "base_station_error_cm": bs_err,
                "transform": row_major(&h.transform),
                "std_translation_m": h.std().0,
                "std_rotation_rad": h.std().1,
                "error_vs_truth": e.map(|(r, m)| serde_json::json!({"rotation_deg": r, "translation_cm": 100.0 * m})),
            })
        })
        .collect();
    serde_json::json!({
        "what": "T_world<-visual: x_world = R x_visual + t",
        "transform": row_major(&t),
        "covariance": cov,
        "covariance_convention": "left perturbation T <- exp([rho, phi]) T, rho metres then phi radians, world frame; inflated by the reduced chi2 when above 1",
        "std_translation_m": sd_t,
        "std_rotation_rad": sd_r,
        "reduced_chi2": a.reduced_chi2,
        "trajectory_point_rms_m": a.point_rms,
        "point_inliers": a.point_inliers,
        "plane_inliers": a.plane_inliers,
        "error_vs_truth": err.map(|(r, m)| serde_json::json!({"rotation_deg": r, "translation_cm": 100.0 * m})),
        "truth": "the first ground-truth camera pose (the visual frame is the first camera's)",
        "history": history,
    })
}

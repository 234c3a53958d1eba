//! The fused run's maps against the truth: OSPA of the VA maps, the first-order VAs' errors,
//! each true wall against the map planes and the radio VAs, the radio RMSE; the summary and
//! `radio_metrics.json`.

use super::{FusedSummary, Fusion, Truth, WallCheck, mean, plane_error};
use crate::align::Plane;
use crate::planes;
use crate::radio_run::TrueVa;
use crate::va_map::{self, MapVa, VaMap};
use nalgebra::Vector3;
use radio::VaEstimate;

/// Each VA's position as a glam vector.
fn as_glam(v: &[f64; 3]) -> glam::DVec3 {
    glam::DVec3::from(*v)
}

/// The truth comparisons of a fused run's maps.
pub(super) struct TruthChecks<'t> {
    ospa_radio: Option<f64>,
    ospa_fused: Option<f64>,
    /// The true first-order VAs seen often enough, with the fused map's error (None beyond
    /// the OSPA cut-off).
    first_order: Vec<(&'t TrueVa, Option<f64>)>,
    /// Largest of those errors (None when one was not found).
    worst: Option<f64>,
    walls: Vec<WallCheck>,
    radio_rmse: Option<f64>,
}

impl<'t> TruthChecks<'t> {
    /// Compares the filter's VAs `radio_vas`, the fused map's VAs `refined`, the map planes
    /// (`world_planes`, with their depth geometry `depth_planes`) and the radio positions with
    /// `truth` (`pas` the PAs).
    pub(super) fn new(
        truth: &'t Truth,
        fusion: &Fusion,
        refined: &[MapVa],
        radio_vas: &[VaEstimate],
        world_planes: &[Plane],
        depth_planes: &[Option<Plane>],
        pas: &[[f64; 3]],
    ) -> Self {
        let (ospa_radio, ospa_fused) = ospa(truth, radio_vas, refined);
        let first_order = first_order(truth, refined);
        Self {
            ospa_radio,
            ospa_fused,
            worst: worst(&first_order),
            first_order,
            walls: wall_checks(truth, world_planes, depth_planes, pas, radio_vas),
            radio_rmse: radio_rmse(truth, fusion),
        }
    }

    /// The summary of the fused maps (`err`: the alignment's error against the truth,
    /// degrees and metres).
    pub(super) fn summary(&self, fusion: &Fusion, err: Option<(f64, f64)>) -> FusedSummary {
        let checks = self;
        let tm = &fusion.timings;
        let kf = fusion.slam.keyframes().len().max(1) as f64;
        FusedSummary {
            alignment_error: err.map(|(r, m)| (r, 100.0 * m)),
            radio_rmse: checks.radio_rmse,
            ospa_radio: checks.ospa_radio,
            ospa_fused: checks.ospa_fused,
            worst_first_order_fused: checks.worst,
            walls: checks.walls.clone(),
            held: fusion.held.len(),
            overhead_ms: [
                mean(&tm.radio_step_ms) + mean(&tm.plane_correction_ms),
                (tm.align_ms.iter().sum::<f64>() + tm.factor_ms.iter().sum::<f64>()) / kf,
                mean(&tm.visual_ms),
            ],
        }
    }

    /// `radio_metrics.json` (`va_map_ms`: the time the VA map took).
    pub(super) fn metrics_json(
        &self,
        summary: &FusedSummary,
        truth: &Truth,
        fusion: &Fusion,
        radio_vas: &[VaEstimate],
        va_map: &VaMap,
        va_map_ms: f64,
    ) -> serde_json::Value {
        let checks = self;
        let refined: &[MapVa] = &va_map.vas;
        let (c, p) = truth.ospa;
        let tm = &fusion.timings;
        let fo: Vec<serde_json::Value> = checks
        .first_order
        .iter()
        .map(|(v, e)| {
            serde_json::json!({"bs": v.bs, "ids": v.ids, "position": v.position, "visible_frames": v.visible_frames, "fused_error_m": e})
        })
        .collect();
        serde_json::json!({
            "summary": summary,
            "first_order": fo,
            "detected_radio": radio_vas.len(),
            "detected_fused": refined.len(),
            "refined": refined.iter().filter(|v| v.order.is_some()).count(),
            "true_vas": truth.vas.len(),
            "min_visible": truth.min_visible,
            "ospa_c": c,
            "ospa_p": p,
            "timings_ms": {
                "radio_step_mean": mean(&tm.radio_step_ms),
                "radio_step_max": tm.radio_step_ms.iter().copied().fold(0.0, f64::max),
                "alignment_mean": mean(&tm.align_ms),
                "plane_fit_mean": mean(&tm.plane_fit_ms),
                "factor_pgo_mean": mean(&tm.factor_ms),
                "plane_correction_per_frame_mean": mean(&tm.plane_correction_ms),
                "visual_per_frame_mean": mean(&tm.visual_ms),
                "alignments": tm.align_ms.len(),
                "va_map_total": va_map_ms,
            },
            "va_map": {
                "hypotheses": va_map.hypotheses.len(),
                "accepted": refined.len(),
                "walls_and_radio": refined.iter().filter(|v| v.source == "walls+radio").count(),
                "walls_only": refined.iter().filter(|v| v.source == "walls").count(),
                "radio_only": refined.iter().filter(|v| v.source == "radio").count(),
                "implied": refined.iter().filter(|v| v.implied).count(),
                "planes_found_in_the_channel": va_map.planes.iter().filter(|(_, s)| matches!(s, va_map::PlaneSource::Channel(_))).count(),
            },
        })
    }
}

/// OSPA of the filter's and of the fused VA map against the true VAs (None without any).
fn ospa(truth: &Truth, radio_vas: &[VaEstimate], refined: &[MapVa]) -> (Option<f64>, Option<f64>) {
    let (c, p) = truth.ospa;
    let truth_pts: Vec<glam::DVec3> = truth
        .vas
        .iter()
        .map(|v| glam::DVec3::from(v.position))
        .collect();
    if truth.vas.is_empty() {
        (None, None)
    } else {
        let r: Vec<glam::DVec3> = radio_vas.iter().map(|v| as_glam(&v.position)).collect();
        let f: Vec<glam::DVec3> = refined.iter().map(|v| as_glam(&v.position)).collect();
        (
            Some(radio::metrics::ospa(&r, &truth_pts, c, p)),
            Some(radio::metrics::ospa(&f, &truth_pts, c, p)),
        )
    }
}

/// The true first-order VAs seen in at least `min_visible` frames, with the fused map's error
/// for each (its nearest VA of the same PA, None beyond the OSPA cut-off).
fn first_order<'t>(truth: &'t Truth, refined: &[MapVa]) -> Vec<(&'t TrueVa, Option<f64>)> {
    let c = truth.ospa.0;
    truth
        .vas
        .iter()
        .filter(|v| v.order == 1 && v.visible_frames >= truth.min_visible)
        .map(|v| {
            let tp = glam::DVec3::from(v.position);
            let e = refined
                .iter()
                .filter(|r| r.pa == v.bs)
                .map(|r| as_glam(&r.position).distance(tp))
                .fold(f64::INFINITY, f64::min);
            (v, (e < c).then_some(e))
        })
        .collect()
}

/// The largest first-order error, when every first-order VA was found.
fn worst(first_order: &[(&TrueVa, Option<f64>)]) -> Option<f64> {
    if first_order.iter().all(|(_, e)| e.is_some()) && !first_order.is_empty() {
        first_order.iter().filter_map(|(_, e)| *e).reduce(f64::max)
    } else {
        None
    }
}

/// Each true wall against the nearest map plane, its depth geometry and the plane of the
/// filter's VA nearest the wall's true first-order VA.
fn wall_checks(
    truth: &Truth,
    world_planes: &[Plane],
    depth_planes: &[Option<Plane>],
    pas: &[[f64; 3]],
    radio_vas: &[VaEstimate],
) -> Vec<WallCheck> {
    truth
        .walls
        .iter()
        .map(|(name, tp)| {
            let map_plane = world_planes
                .iter()
                .enumerate()
                .map(|(i, w)| (i, plane_error(w, tp)))
                .filter(|(_, (ang, off))| *ang < 10.0 && *off < 20.0)
                .min_by(|x, y| x.1.1.total_cmp(&y.1.1))
                .map(|(i, (ang, off))| (i, ang, off));
            let depth_plane = map_plane.and_then(|(i, _, _)| {
                depth_planes[i].map(|d| {
                    let (ang, off) = plane_error(&d, tp);
                    (ang, off)
                })
            });
            // The true first-order VA of this wall: the PA's mirror in it.
            let radio_va_plane = pas.first().and_then(|pa0| {
                let pa = Vector3::from(*pa0);
                let tva = tp.mirror(&pa);
                radio_vas
                    .iter()
                    .filter(|v| v.pa == 0)
                    .map(|v| (Vector3::from(v.position), v))
                    .map(|(q, _)| ((q - tva).norm(), q))
                    .filter(|(d, _)| *d < 1.0)
                    .min_by(|x, y| x.0.total_cmp(&y.0))
                    .and_then(|(d, q)| {
                        planes::plane_of_va(&pa, &q).map(|pl| {
                            let (ang, off) = plane_error(&pl, tp);
                            (ang, off, d)
                        })
                    })
            });
            WallCheck {
                wall: name.clone(),
                map_plane,
                depth_plane,
                radio_va_plane,
            }
        })
        .collect()
}

/// RMSE of the radio filter's positions against the true positions, metres.
fn radio_rmse(truth: &Truth, fusion: &Fusion) -> Option<f64> {
    truth.poses.as_ref().map(|g| {
        let e: Vec<f64> = fusion
            .fixes
            .iter()
            .zip(g)
            .filter_map(|(f, gt)| {
                f.map(|f| (Vector3::from(f.position) - gt.translation.vector).norm_squared())
            })
            .collect();
        mean(&e).sqrt()
    })
}

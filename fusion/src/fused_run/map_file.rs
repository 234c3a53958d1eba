//! The contents of `fused_map.json` (the PAs, the VA map, its planes and every hypothesis
//! tested) and the VA map's lines of `fusion.log`.

use super::{Fusion, VaChannel};
use crate::align::Plane;
use crate::va_map::{self, MapVa, VaMap};
use nalgebra::{Isometry3, Point3, Vector3};
use splat::lie::Pose;

/// `fused_map.json`: `t` the alignment, `world` the fused poses, `world_planes` the Gaussian
/// map's planes in the world (`depth_planes` with the keyframes' depth geometry), `pas` the
/// PAs.
#[allow(clippy::too_many_arguments)]
pub(super) fn fused_map_json(
    fusion: &Fusion,
    channel: Option<&VaChannel<'_>>,
    t: Isometry3<f64>,
    world: &[Pose],
    world_planes: &[Plane],
    depth_planes: &[Option<Plane>],
    va_map: &VaMap,
    pas: &[[f64; 3]],
) -> serde_json::Value {
    let refined: &[MapVa] = &va_map.vas;
    let plane_json = planes_json(fusion, t, world, world_planes, depth_planes, va_map);
    let hypotheses = va_map.hypotheses_json();
    let va_rule = va_rule(channel);
    serde_json::json!({
        "format": "mipslam-fused-map-1",
        "frame": "radio world frame (the Gaussian map was moved into it by alignment.json)",
        "pas": pas,
        "vas": refined,
        "planes": plane_json,
        "va_rule": va_rule,
        "va_hypotheses": hypotheses,
    })
}

/// The planes of the map: the Gaussian map's (with their depth geometry and the VAs mirrored
/// in them), then the VA map's own (plane landmarks, walls found in the channel).
fn planes_json(
    fusion: &Fusion,
    t: Isometry3<f64>,
    world: &[Pose],
    world_planes: &[Plane],
    depth_planes: &[Option<Plane>],
    va_map: &VaMap,
) -> Vec<serde_json::Value> {
    let refined: &[MapVa] = &va_map.vas;
    let mut plane_json: Vec<serde_json::Value> = fusion
        .planes
        .iter()
        .zip(world_planes)
        .enumerate()
        .map(|(i, (fp, w))| {
            let support: Vec<u64> = refined
                .iter()
                .filter(|v| v.planes.contains(&i))
                .map(|v| v.id)
                .collect();
            let c = t * Point3::from(Vector3::from(fp.centroid));
            serde_json::json!({
                "index": i,
                "normal": [w.normal.x, w.normal.y, w.normal.z],
                "offset": w.offset,
                "centroid": [c.x, c.y, c.z],
                "gaussian_inliers": fp.inliers,
                "rms_m": fp.rms,
                "normal_std_rad": fp.normal_std,
                "offset_std_m": fp.offset_std,
                "depth_plane": depth_planes[i].map(|d| serde_json::json!({
                    "normal": [d.normal.x, d.normal.y, d.normal.z],
                    "offset": d.offset,
                })),
                "va_support": support,
            })
        })
        .collect();
    let n_map = plane_json.len();
    let room_mean: Vector3<f64> = world
        .iter()
        .map(|p| p.translation.vector)
        .sum::<Vector3<f64>>()
        / world.len().max(1) as f64;
    for (i, (p, src)) in va_map.planes.iter().enumerate().skip(n_map) {
        let support: Vec<u64> = refined
            .iter()
            .filter(|v| v.planes.contains(&i))
            .map(|v| v.id)
            .collect();
        let source = match src {
            va_map::PlaneSource::Channel(n) => format!(
                "found in the channel on a side of the room the visual map leaves open (first-order images detected in {n} frames)"
            ),
            va_map::PlaneSource::Landmark => {
                "plane landmark of the keyframes' measured depth (no Gaussian-map plane matches it)"
                    .into()
            }
            va_map::PlaneSource::Filter(n) => format!(
                "proposed by a radio filter VA and placed by the channel (first-order images detected in {n} frames)"
            ),
            va_map::PlaneSource::Visual => "visual".into(),
        };
        // A point of the plane: the trajectory's mean position projected onto it.
        let c = room_mean - p.distance(&room_mean) * p.normal;
        plane_json.push(serde_json::json!({
            "index": i,
            "normal": [p.normal.x, p.normal.y, p.normal.z],
            "offset": p.offset,
            "centroid": [c.x, c.y, c.z],
            "source": source,
            "va_support": support,
        }));
    }
    plane_json
}

/// The rule the map's VAs were chosen by.
fn va_rule(channel: Option<&VaChannel<'_>>) -> String {
    match channel.filter(|c| c.config.enabled) {
        Some(c) => format!(
            "every mirror image of a PA in one plane (order 1) or two in turn (up to order {}; the visual planes and the walls found in the channel), and every filter VA, predicts a path per frame from the fused pose; all are fitted jointly to the frame's channel response beside the extracted components; a VA is one detected (joint-amplitude statistic above {}) in at least {} frames, or a wall image that a two-component mixture over its statistics shows present in that many at SNR at least {}, at its mirror position (a filter VA within {} m of an accepted image is that VA; radio_position keeps the filter's estimate); an image of two confirmed walls that the channel cannot resolve is implied",
            c.config.max_order, c.config.threshold, c.config.min_frames, c.config.min_snr, c.config.merge_gate
        ),
        None => "a detected VA is moved to the nearest mirror image of its PA in one map plane (order 1) or in two in turn (order 2) within the gate; radio_position keeps the filter's estimate".into(),
    }
}

/// `fusion.log`: the fusion's decisions, then (with the channel tests) the VA map's outcome,
/// the wall search and every hypothesis (`n_radio`: the filter's detected VAs).
pub(super) fn fusion_log(
    fusion: &Fusion,
    channel: Option<&VaChannel<'_>>,
    va_map: &VaMap,
    n_radio: usize,
) -> Vec<String> {
    let refined: &[MapVa] = &va_map.vas;
    let mut log = fusion.log.clone();
    if channel.is_some_and(|c| c.config.enabled) {
        let count = |s: &str| refined.iter().filter(|v| v.source == s).count();
        log.push(format!(
            "VA map: {} hypotheses tested in the channel, {} accepted ({} wall images the filter also holds, {} wall images only, {} filter VAs no wall explains); {} filter VAs",
            va_map.hypotheses.len(),
            refined.len(),
            count("walls+radio"),
            count("walls"),
            count("radio"),
            n_radio
        ));
        for w in &va_map.searched {
            log.push(format!(
                "  wall search towards [{:.3}, {:.3}, {:.3}]: best plane at {:.3} m, mean statistic {:.1}, first-order images detected in {} frames{}",
                -w.plane.normal.x, -w.plane.normal.y, -w.plane.normal.z, -w.plane.offset, w.mean_statistic, w.detected,
                if w.wall { ", a wall" } else { "" }
            ));
        }
        for (h, e, acc) in &va_map.hypotheses {
            log.push(format!(
                "  VA hypothesis pa {} planes {:?} radio {:?} at [{:.3}, {:.3}, {:.3}]: detected in {}/{} frames ({} resolved), median statistic {:.1}, present in {:.1} frames at SNR {:.1}{}",
                h.pa, h.planes, h.radio, h.position.x, h.position.y, h.position.z, e.detected, e.tested, e.resolved, e.median_statistic, e.present, e.snr,
                if *acc { ", accepted" } else { "" }
            ));
        }
    }
    log
}

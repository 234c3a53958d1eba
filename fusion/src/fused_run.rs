//! The files of a fused run beside the visual run directory: the world-frame copy of the visual
//! state, `traj_fused_tum.txt`, `traj_visual_tum.txt`, `traj_radio_tum.txt`, `alignment.json`,
//! `fused_map.json`, `fusion.log` and `radio_metrics.json`, with the truth comparisons where
//! the sequence has ground truth.

use crate::align::{Alignment, Plane};
use crate::fused::Fusion;
use crate::planes::{self, RefinedVa};
use crate::radio_run::TrueVa;
use crate::va_map::{self, Evidence, FrameChannel, MapVa, VaMap, VaMapConfig};
use datasets_synth::files;
use datasets_synth::radio::RadioDataset;
use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use serde::Serialize;
use splat::lie::Pose;
use splat::slam::Slam;
use std::path::Path;

/// The visual state moved into the world frame by `t`: poses, keyframes and the map's
/// Gaussians (means and rotations); what `map.ply` and `traj_est*.txt` of a fused run hold.
pub fn to_world(slam: &Slam, t: &Isometry3<f64>) -> Slam {
    let mut s = slam.clone();
    for p in &mut s.poses {
        *p = t * *p;
    }
    for k in &mut s.keyframes {
        k.c2w = t * k.c2w;
    }
    s.origin = t * s.origin;
    let g = &mut s.map.gaussians;
    for m in &mut g.means {
        let p = t * Point3::new(f64::from(m[0]), f64::from(m[1]), f64::from(m[2]));
        *m = [p.x as f32, p.y as f32, p.z as f32];
    }
    for r in &mut g.rotations {
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            f64::from(r[0]),
            f64::from(r[1]),
            f64::from(r[2]),
            f64::from(r[3]),
        ));
        let q = t.rotation * q;
        *r = [q.w as f32, q.i as f32, q.j as f32, q.k as f32];
    }
    s
}

/// TUM text of poses at stamps.
pub fn tum_text(header: &str, stamps: &[f64], poses: &[Pose]) -> String {
    let mut out = format!("# {header}: timestamp tx ty tz qx qy qz qw (c2w)\n");
    for (s, p) in stamps.iter().zip(poses) {
        let t = p.translation.vector;
        let q = p.rotation.quaternion();
        out.push_str(&datasets_synth::dataset::tum_record(
            *s,
            [t.x, t.y, t.z],
            [q.i, q.j, q.k, q.w],
        ));
        out.push('\n');
    }
    out
}

fn row_major(t: &Isometry3<f64>) -> [f64; 16] {
    let m = t.to_homogeneous();
    std::array::from_fn(|k| m[(k / 4, k % 4)])
}

/// Plane error against a true plane: (normal angle in degrees, offset difference in cm,
/// sign-free).
pub fn plane_error(est: &Plane, truth: &Plane) -> (f64, f64) {
    let e = if est.normal.dot(&truth.normal) < 0.0 {
        est.flipped()
    } else {
        *est
    };
    (
        e.angle_to(truth).to_degrees(),
        100.0 * (e.offset - truth.offset).abs(),
    )
}

/// One true wall and how the two maps see it.
#[derive(Debug, Clone, Serialize)]
pub struct WallCheck {
    /// Surface name in scene.json.
    pub wall: String,
    /// The map plane nearest it (within 10° and 20 cm): index into `planes`, normal error
    /// (degrees), offset error (cm).
    pub map_plane: Option<(usize, f64, f64)>,
    /// That map plane with the geometry of the keyframes' measured depth (the plane the VAs
    /// are refined against): normal error (degrees), offset error (cm).
    pub depth_plane: Option<(f64, f64)>,
    /// The plane of the radio filter's VA nearest the true first-order VA of this wall (within
    /// 1 m): normal error (degrees), offset error (cm), the VA's distance from the truth (m).
    pub radio_va_plane: Option<(f64, f64, f64)>,
}

/// Everything written about the fused maps.
#[derive(Debug, Clone, Serialize)]
pub struct FusedSummary {
    /// Alignment error against the truth: rotation (degrees), translation (cm).
    pub alignment_error: Option<(f64, f64)>,
    /// Agent RMSE of the radio half over all frames filtered, metres.
    pub radio_rmse: Option<f64>,
    /// OSPA of the radio VA map and of the refined (fused) VA map against the true VAs.
    pub ospa_radio: Option<f64>,
    /// See `ospa_radio`.
    pub ospa_fused: Option<f64>,
    /// First-order VAs seen in ≥ `min_visible` frames: largest error of the fused map, metres
    /// (None when one was not found within the cut-off).
    pub worst_first_order_fused: Option<f64>,
    /// Walls.
    pub walls: Vec<WallCheck>,
    /// Frames held at the radio position.
    pub held: usize,
    /// Mean fusion overhead per frame (radio step and plane correction) and per keyframe
    /// (alignment with plane fit, factors), ms; the visual pipeline's mean per frame, ms.
    pub overhead_ms: [f64; 3],
}

/// The truth the summary compares with (from the sequence and its radio simulation).
#[derive(Debug, Clone, Default)]
pub struct Truth {
    /// True camera-to-world poses per frame.
    pub poses: Option<Vec<Pose>>,
    /// True VAs (every order) visible in at least `min_visible` frames.
    pub vas: Vec<TrueVa>,
    /// Room surfaces: (name, plane).
    pub walls: Vec<(String, Plane)>,
    /// Visibility threshold of `vas`.
    pub min_visible: usize,
    /// OSPA cut-off and order.
    pub ospa: (f64, f64),
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// The channel responses the fused VA map is tested on ([`crate::va_map`]).
#[derive(Debug)]
pub struct VaChannel<'a> {
    /// The sequence's radio simulation (CFRs and noise variance).
    pub dataset: &'a RadioDataset,
    /// The extractor built for its array.
    pub extractor: &'a radio::mpc::Extractor,
    /// Options.
    pub config: VaMapConfig,
}

/// A VA of the filter moved to its nearest mirror image (the map without channel tests).
fn map_va_of(v: &RefinedVa) -> MapVa {
    MapVa {
        pa: v.pa,
        id: v.id,
        source: if v.order.is_some() {
            "walls+radio"
        } else {
            "radio"
        },
        existence: Some(v.existence),
        radio_position: Some(v.radio_position),
        radio_covariance: Some(v.radio_covariance),
        position: v.position,
        order: v.order,
        planes: v.planes.clone(),
        correction: Some(v.correction),
        evidence: Evidence::default(),
        implied: false,
    }
}

/// The fused VA map: wall images and filter VAs confirmed in the channel where `channel` is
/// given and enabled, else the filter's VAs refined against the planes.
pub fn fused_va_map(fusion: &Fusion, channel: Option<&VaChannel<'_>>) -> anyhow::Result<VaMap> {
    let Some(ch) = channel.filter(|c| c.config.enabled) else {
        return Ok(VaMap {
            vas: fusion.refined_vas().iter().map(map_va_of).collect(),
            ..Default::default()
        });
    };
    let Some(world) = fusion.world_poses() else {
        return Ok(VaMap::default());
    };
    let planes = fusion.va_planes();
    let meas = fusion.measurements();
    let nb = fusion.pas().len();
    let frames: Vec<FrameChannel<'_>> = fusion
        .slam
        .frame_ids
        .iter()
        .zip(&world)
        .filter(|(f, _)| **f < ch.dataset.frames.len() && **f < meas.frames.len())
        .map(|(&f, pose)| FrameChannel {
            pose: *pose,
            per_pa: (0..nb)
                .map(|bs| {
                    let others = meas.frames[f]
                        .measurements
                        .iter()
                        .filter(|m| m.pa == bs)
                        .filter_map(|m| {
                            m.aoa.map(|a| radio::mpc::KnownPath {
                                distance: m.distance,
                                direction: radio::measurement::aoa_direction(a.az, a.el),
                            })
                        })
                        .collect();
                    (ch.dataset.cfr(f, bs), others)
                })
                .collect(),
        })
        .collect();
    let pas = fusion.pas();
    // The room: the start, then the fused trajectory.
    let room: Vec<Vector3<f64>> = std::iter::once(fusion.start())
        .chain(world.iter().map(|p| p.translation.vector))
        .collect();
    va_map::build(pas, &planes, &room, &fusion.radio_vas(), &ch.config, |h| {
        va_map::evidence(
            ch.extractor,
            ch.dataset.noise_variance,
            pas,
            h,
            &frames,
            ch.config.threshold,
            ch.config.min_snr,
        )
    })
    .map_err(|e| anyhow::anyhow!("testing the VA map in the channel: {e}"))
}

/// Writes the fused files into `dir` (see the module documentation) and returns the summary.
pub fn write_fused_files(
    dir: &Path,
    stamps: &[f64],
    fusion: &Fusion,
    truth: &Truth,
    channel: Option<&VaChannel<'_>>,
) -> anyhow::Result<FusedSummary> {
    let a: &Alignment = fusion
        .alignment
        .as_ref()
        .ok_or_else(|| anyhow::anyhow!("no alignment was estimated (too few frames?)"))?;
    let t = a.transform;
    let slam = &fusion.slam;
    let world: Vec<Pose> = slam.poses.iter().map(|p| t * p).collect();
    let st: Vec<f64> = slam.frame_ids.iter().map(|&f| stamps[f]).collect();
    files::write_atomic(
        &dir.join("traj_fused_tum.txt"),
        tum_text(
            "mipslam fuse, fused trajectory in the radio world frame",
            &st,
            &world,
        )
        .as_bytes(),
    )?;
    files::write_atomic(
        &dir.join("traj_visual_tum.txt"),
        tum_text(
            "mipslam fuse, visual trajectory in the visual frame",
            &st,
            &slam.poses,
        )
        .as_bytes(),
    )?;
    let (mut rs, mut rp) = (Vec::new(), Vec::new());
    for (k, fix) in fusion.fixes.iter().enumerate() {
        if let (Some(f), Some(q)) = (fix, fusion.orientations.get(k)) {
            rs.push(stamps[k]);
            rp.push(Pose::from_parts(
                Vector3::from(f.position).into(),
                UnitQuaternion::new_normalize(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2])),
            ));
        }
    }
    files::write_atomic(
        &dir.join("traj_radio_tum.txt"),
        tum_text(
            "mipslam fuse, radio filter positions (world frame) with the orientation it was given",
            &rs,
            &rp,
        )
        .as_bytes(),
    )?;
    // Alignment.
    let truth_t = truth
        .poses
        .as_ref()
        .and_then(|g| g.first())
        .map(|g0| g0 * slam.origin.inverse());
    let err = truth_t.map(|tt| a.error_to(&tt));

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
    write_json(
        &dir.join("alignment.json"),
        &serde_json::json!({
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
        }),
    )?;
    // The maps.
    let world_planes: Vec<Plane> = fusion
        .planes
        .iter()
        .map(|p| p.plane().transformed(&t))
        .collect();
    // The same planes with the geometry of the keyframes' measured depth (where one matches).
    let depth_planes: Vec<Option<Plane>> = fusion
        .wall_planes()
        .iter()
        .map(|(_, d)| d.map(|d| d.transformed(&t)))
        .collect();
    let tv = std::time::Instant::now();
    let va_map = fused_va_map(fusion, channel)?;
    let va_map_ms = tv.elapsed().as_secs_f64() * 1e3;
    let refined: &[MapVa] = &va_map.vas;
    let radio_vas = fusion.filter().map(|f| f.detected()).unwrap_or_default();
    let mut plane_json: Vec<serde_json::Value> = fusion
        .planes
        .iter()
        .zip(&world_planes)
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
    let hypotheses: Vec<serde_json::Value> = va_map
        .hypotheses
        .iter()
        .map(|(h, e, accepted)| {
            serde_json::json!({
                "pa": h.pa,
                "position": [h.position.x, h.position.y, h.position.z],
                "planes": h.planes,
                "radio_index": h.radio,
                "evidence": e,
                "accepted": accepted,
            })
        })
        .collect();
    let va_rule = match channel.filter(|c| c.config.enabled) {
        Some(c) => format!(
            "every mirror image of a PA in one plane (order 1) or two in turn (up to order {}; the visual planes and the walls found in the channel), and every filter VA, predicts a path per frame from the fused pose; all are fitted jointly to the frame's channel response beside the extracted components; a VA is one detected (joint-amplitude statistic above {}) in at least {} frames, or a wall image that a two-component mixture over its statistics shows present in that many at SNR at least {}, at its mirror position (a filter VA within {} m of an accepted image is that VA; radio_position keeps the filter's estimate); an image of two confirmed walls that the channel cannot resolve is implied",
            c.config.max_order, c.config.threshold, c.config.min_frames, c.config.min_snr, c.config.merge_gate
        ),
        None => "a detected VA is moved to the nearest mirror image of its PA in one map plane (order 1) or in two in turn (order 2) within the gate; radio_position keeps the filter's estimate".into(),
    };
    let pas: Vec<[f64; 3]> = fusion.pas().iter().map(|p| [p.x, p.y, p.z]).collect();
    write_json(
        &dir.join("fused_map.json"),
        &serde_json::json!({
            "format": "mipslam-fused-map-1",
            "frame": "radio world frame (the Gaussian map was moved into it by alignment.json)",
            "pas": pas,
            "vas": refined,
            "planes": plane_json,
            "va_rule": va_rule,
            "va_hypotheses": hypotheses,
        }),
    )?;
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
            radio_vas.len()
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
    files::write_atomic(&dir.join("fusion.log"), (log.join("\n") + "\n").as_bytes())?;
    // Truth comparisons.
    let (c, p) = truth.ospa;
    let truth_pts: Vec<glam::DVec3> = truth
        .vas
        .iter()
        .map(|v| glam::DVec3::from(v.position))
        .collect();
    let as_glam = |v: &[f64; 3]| glam::DVec3::from(*v);
    let (ospa_radio, ospa_fused) = if truth.vas.is_empty() {
        (None, None)
    } else {
        let r: Vec<glam::DVec3> = radio_vas.iter().map(|v| as_glam(&v.position)).collect();
        let f: Vec<glam::DVec3> = refined.iter().map(|v| as_glam(&v.position)).collect();
        (
            Some(radio::metrics::ospa(&r, &truth_pts, c, p)),
            Some(radio::metrics::ospa(&f, &truth_pts, c, p)),
        )
    };
    let first_order: Vec<(&TrueVa, Option<f64>)> = truth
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
        .collect();
    let worst = if first_order.iter().all(|(_, e)| e.is_some()) && !first_order.is_empty() {
        first_order.iter().filter_map(|(_, e)| *e).reduce(f64::max)
    } else {
        None
    };
    let walls: Vec<WallCheck> = truth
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
        .collect();
    let radio_rmse = truth.poses.as_ref().map(|g| {
        let e: Vec<f64> = fusion
            .fixes
            .iter()
            .zip(g)
            .filter_map(|(f, gt)| {
                f.map(|f| (Vector3::from(f.position) - gt.translation.vector).norm_squared())
            })
            .collect();
        mean(&e).sqrt()
    });
    let tm = &fusion.timings;
    let kf = slam.keyframes.len().max(1) as f64;
    let summary = FusedSummary {
        alignment_error: err.map(|(r, m)| (r, 100.0 * m)),
        radio_rmse,
        ospa_radio,
        ospa_fused,
        worst_first_order_fused: worst,
        walls: walls.clone(),
        held: fusion.held.len(),
        overhead_ms: [
            mean(&tm.radio_step_ms) + mean(&tm.plane_correction_ms),
            (tm.align_ms.iter().sum::<f64>() + tm.factor_ms.iter().sum::<f64>()) / kf,
            mean(&tm.visual_ms),
        ],
    };
    let fo: Vec<serde_json::Value> = first_order
        .iter()
        .map(|(v, e)| {
            serde_json::json!({"bs": v.bs, "ids": v.ids, "position": v.position, "visible_frames": v.visible_frames, "fused_error_m": e})
        })
        .collect();
    write_json(
        &dir.join("radio_metrics.json"),
        &serde_json::json!({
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
        }),
    )?;
    Ok(summary)
}

fn write_json(path: &Path, v: &impl Serialize) -> anyhow::Result<()> {
    files::write_atomic(path, serde_json::to_string_pretty(v)?.as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn world_copy_moves_poses_and_gaussians_together() {
        let cam = splat::raster::Camera {
            width: 8,
            height: 6,
            fx: 5.0,
            fy: 5.0,
            cx: 3.5,
            cy: 2.5,
            world_to_camera: Pose::identity(),
        };
        let mut s = Slam::new(splat::slam::SlamConfig::default(), cam).expect("slam");
        s.poses.push(Pose::translation(0.1, 0.2, 0.3));
        s.map.gaussians.means.push([1.0, 0.0, 2.0]);
        s.map.gaussians.rotations.push([1.0, 0.0, 0.0, 0.0]);
        let t = Isometry3::from_parts(
            nalgebra::Translation3::new(1.0, 2.0, 3.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2),
        );
        let w = to_world(&s, &t);
        // The Gaussian seen from the camera is where it was.
        let before = s.poses[0].inverse() * Point3::new(1.0, 0.0, 2.0);
        let m = w.map.gaussians.means[0];
        let after =
            w.poses[0].inverse() * Point3::new(f64::from(m[0]), f64::from(m[1]), f64::from(m[2]));
        assert!((before - after).norm() < 1e-6);
        let r = w.map.gaussians.rotations[0];
        assert!((f64::from(r[0]) - std::f64::consts::FRAC_PI_4.cos()).abs() < 1e-6);
    }
}

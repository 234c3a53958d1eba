//! The files of a fused run beside the visual run directory: the world-frame copy of the visual
//! state, `traj_fused_tum.txt`, `traj_visual_tum.txt`, `traj_radio_tum.txt`, `alignment.json`,
//! `fused_map.json`, `fusion.log` and `radio_metrics.json`, with the truth comparisons where
//! the sequence has ground truth.

mod alignment_file;
mod map_file;
mod trajectories;
mod truth_checks;

use crate::align::{Alignment, Plane};
use crate::eval::row_major;
use crate::fused::Fusion;
use crate::planes::RefinedVa;
use crate::radio_run::TrueVa;
use crate::va_map::{self, Evidence, FrameChannel, MapVa, VaMap, VaMapConfig};
use datasets_synth::files;
use datasets_synth::radio::RadioDataset;
use nalgebra::{Isometry3, Vector3};
use serde::Serialize;
use splat::lie::Pose;
use splat::slam::Slam;
use std::path::Path;

/// The visual state moved into the world frame by `t`: poses, keyframes and the map's
/// Gaussians (means and rotations); what `map.ply` and `traj_est*.txt` of a fused run hold.
pub fn to_world(slam: &Slam, t: &Isometry3<f64>) -> Slam {
    let mut s = slam.clone();
    s.transform_world(t);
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
        .frame_ids()
        .iter()
        .zip(&world)
        .filter(|(f, _)| **f < ch.dataset.frames.len() && **f < meas.frames.len())
        .map(|(&f, pose)| FrameChannel {
            pose: *pose,
            per_pa: (0..nb)
                .map(|bs| {
                    let others = va_map::extracted_paths(&meas.frames[f].measurements, bs);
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
    let world: Vec<Pose> = slam.poses().iter().map(|p| t * p).collect();
    trajectories::write_trajectories(dir, stamps, fusion, &world)?;
    // Alignment.
    let truth_t = truth
        .poses
        .as_ref()
        .and_then(|g| g.first())
        .map(|g0| g0 * slam.origin().inverse());
    let err = truth_t.map(|tt| a.error_to(&tt));
    write_json(
        &dir.join("alignment.json"),
        &alignment_file::alignment_json(fusion, a, truth_t, err),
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
    let radio_vas = fusion.filter().map(|f| f.detected()).unwrap_or_default();
    let pas: Vec<[f64; 3]> = fusion.pas().iter().map(|p| [p.x, p.y, p.z]).collect();
    write_json(
        &dir.join("fused_map.json"),
        &map_file::fused_map_json(
            fusion,
            channel,
            t,
            &world,
            &world_planes,
            &depth_planes,
            &va_map,
            &pas,
        ),
    )?;
    let log = map_file::fusion_log(fusion, channel, &va_map, radio_vas.len());
    files::write_atomic(&dir.join("fusion.log"), (log.join("\n") + "\n").as_bytes())?;
    // Truth comparisons.
    let checks = truth_checks::TruthChecks::new(
        truth,
        fusion,
        &va_map.vas,
        &radio_vas,
        &world_planes,
        &depth_planes,
        &pas,
    );
    let summary = checks.summary(fusion, err);
    write_json(
        &dir.join("radio_metrics.json"),
        &checks.metrics_json(&summary, truth, fusion, &radio_vas, &va_map, va_map_ms),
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
    use nalgebra::{Point3, UnitQuaternion};
    use splat::slam::pose_to_array;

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
        // One frame at (0.1, 0.2, 0.3) and one Gaussian (mean and rotation only).
        let s = Slam::new(splat::slam::SlamConfig::default(), cam).expect("slam");
        let mut c = s.checkpoint();
        c.poses
            .push(pose_to_array(&Pose::translation(0.1, 0.2, 0.3)));
        c.frame_ids.push(0);
        c.attach.push((0, pose_to_array(&Pose::identity())));
        c.anchors.push(0);
        let mut g = splat::gaussians::Gaussians::default();
        g.means.push([1.0, 0.0, 2.0]);
        g.rotations.push([1.0, 0.0, 0.0, 0.0]);
        let none =
            |_: usize| -> Result<splat::map::KeyframeImages, String> { Err("no keyframes".into()) };
        let s = Slam::restore(c, cam, g, std::sync::Arc::new(none)).expect("restore");
        let t = Isometry3::from_parts(
            nalgebra::Translation3::new(1.0, 2.0, 3.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2),
        );
        let w = to_world(&s, &t);
        // The Gaussian seen from the camera is where it was.
        let before = s.poses()[0].inverse() * Point3::new(1.0, 0.0, 2.0);
        let m = w.map().gaussians.means[0];
        let after =
            w.poses()[0].inverse() * Point3::new(f64::from(m[0]), f64::from(m[1]), f64::from(m[2]));
        assert!((before - after).norm() < 1e-6);
        let r = w.map().gaussians.rotations[0];
        assert!((f64::from(r[0]) - std::f64::consts::FRAC_PI_4.cos()).abs() < 1e-6);
    }
}

//! Plane factors: the room's walls, floor and ceiling hold the visual trajectory against drift.
//!
//! The visual SLAM frame is the first camera's, and the tracker's pose error against it grows
//! with the path (room0 160×91: 0.64° and 1.7 cm after 0.77 m). The planes that bound the room
//! do not drift: keyframe 0's depth sees them exactly in the SLAM frame.
//!
//! - Each keyframe's measured depth is fitted with planes in its own camera frame
//!   ([`keyframe_planes`]): sequential RANSAC, each plane refitted tightly (a painting or a rug
//!   on it tilts a wide fit) and kept only if it bounds the view (nothing behind it: a wall,
//!   the floor or the ceiling, not a cabinet front, a painting or a rug).
//! - A plane that matches no landmark becomes one ([`PlaneLandmark`]), frozen where its
//!   keyframe then is, with that keyframe's drift as its uncertainty (keyframe 0's are exact).
//! - Every later sighting of a landmark is a unary factor on the keyframe
//!   ([`splat::pgo::plane::PlaneFactor`]: normal and offset); a wall or floor that matches no
//!   landmark still holds the rotation to the building axes (direction only).
//! - Every tracked frame's pose is corrected by its planes ([`Corrector`], [`correct_pose`]),
//!   a keyframe before it is mapped, so that its Gaussians, and the frames tracked against
//!   them, follow; the pose graph then optimises all keyframes with the factors, beside the
//!   radio's position factors.

use crate::align::Plane;
use crate::planes::{self, FittedPlane, PlaneFitParams};
use nalgebra::{Matrix6, Vector3, Vector6};
use serde::{Deserialize, Serialize};
use splat::lie::Pose;
use splat::pgo::{LmParams, PoseGraph, Robust};
use splat::raster::Camera;
use splat::slam::KeyframePlane;
use std::sync::Arc;

/// A plane of the SLAM frame frozen where a keyframe first saw it: the reference of the plane
/// factors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlaneLandmark {
    /// Unit normal (SLAM frame).
    pub normal: [f64; 3],
    /// Offset: normal · x = offset.
    pub offset: f64,
    /// Standard deviation of the normal, radians: the fit's and the drift of the keyframe
    /// that first saw it.
    pub normal_std: f64,
    /// ... and of the offset, metres.
    pub offset_std: f64,
    /// The keyframe that first saw it.
    pub keyframe: usize,
}

impl PlaneLandmark {
    /// As a [`Plane`].
    pub fn plane(&self) -> Plane {
        Plane {
            normal: Vector3::from(self.normal),
            offset: self.offset,
        }
    }
}

/// Options of the plane factors (from [`crate::fused::FuseConfig`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneFactorParams {
    /// The RANSAC fit of a keyframe's depth (its threshold, fewest inliers as a share, seed).
    pub fit: PlaneFitParams,
    /// Inlier distance of the tight refit, metres; a plane with points more than twice this
    /// behind it does not bound the view.
    pub tight: f64,
    /// Largest angle between a sighting and its landmark (or building axis), radians.
    pub angle: f64,
    /// Largest offset difference between a sighting and its landmark, metres.
    pub offset: f64,
    /// Floors of a factor's normal (radians) and offset (metres) standard deviations.
    pub normal_std: f64,
    /// See `normal_std`.
    pub offset_std: f64,
    /// Depth points per keyframe at most.
    pub points: usize,
}

/// About `points` of a depth image of `cam` (0 where invalid), back-projected into the camera
/// frame on an even grid.
pub fn camera_points(cam: &Camera, depth: &[f32], points: usize) -> Vec<Vector3<f64>> {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let stride = ((w * h) as f64 / points.max(1) as f64)
        .sqrt()
        .ceil()
        .max(1.0) as usize;
    let mut pts = Vec::new();
    for v in (0..h).step_by(stride) {
        for u in (0..w).step_by(stride) {
            let z = f64::from(depth.get(v * w + u).copied().unwrap_or(0.0));
            if z.is_finite() && z > 0.0 {
                pts.push(cam.unproject(u as f64, v as f64, z));
            }
        }
    }
    pts
}

/// The planes bounding a keyframe's view, in its camera frame (see the module documentation).
pub fn keyframe_planes(
    cam: &Camera,
    depth: &[f32],
    params: &PlaneFactorParams,
) -> Vec<FittedPlane> {
    let pts = camera_points(cam, depth, params.points);
    planes::fit_planes(&pts, &params.fit)
        .iter()
        .filter_map(|fp| planes::tightened(fp, &pts, params.tight))
        .filter(|fp| planes::is_boundary(&fp.plane(), &pts, 2.0 * params.tight))
        .collect()
}

/// The landmark nearest in offset to the sighting `seen` (SLAM frame) within the gates, not
/// first seen by keyframe `own`, with its normal turned to agree with the sighting's.
pub fn nearest_landmark<'a>(
    landmarks: &'a [PlaneLandmark],
    seen: &Plane,
    own: Option<usize>,
    params: &PlaneFactorParams,
) -> Option<(Plane, &'a PlaneLandmark)> {
    let cos_gate = params.angle.cos();
    landmarks
        .iter()
        .filter(|l| Some(l.keyframe) != own)
        .filter_map(|l| {
            let lp = l.plane();
            let lp = if lp.normal.dot(&seen.normal) < 0.0 {
                lp.flipped()
            } else {
                lp
            };
            let d = (lp.offset - seen.offset).abs();
            (lp.normal.dot(&seen.normal) >= cos_gate && d <= params.offset).then_some((d, lp, l))
        })
        .min_by(|x, y| x.0.total_cmp(&y.0))
        .map(|(_, lp, l)| (lp, l))
}

/// The building axes (±x, ±y, ±z of the world) in the SLAM frame, with their uncertainty
/// (radians): the references of direction-only factors.
#[derive(Debug, Clone, PartialEq)]
pub struct Axes {
    /// Unit directions, SLAM frame.
    pub directions: Vec<Vector3<f64>>,
    /// Standard deviation, radians.
    pub std: f64,
}

/// The factors of keyframe `keyframe` at pose `c2w` from its planes `fitted` (camera frame):
/// each plane paired with its landmark (normal and offset), or else with a building axis
/// (direction only) when `axes` is given, or dropped.
pub fn factors_for(
    keyframe: usize,
    fitted: &[FittedPlane],
    c2w: &Pose,
    landmarks: &[PlaneLandmark],
    axes: Option<&Axes>,
    params: &PlaneFactorParams,
) -> Vec<KeyframePlane> {
    let mut out = Vec::new();
    for fp in fitted {
        let seen = fp.plane().transformed(c2w);
        let (normal, offset, ref_nstd, ref_ostd) =
            match nearest_landmark(landmarks, &seen, Some(keyframe), params) {
                Some((lp, l)) => (lp.normal, Some(lp.offset), l.normal_std, l.offset_std),
                None => {
                    let Some(ax) = axes.and_then(|a| {
                        a.directions
                            .iter()
                            .map(|d| (d.dot(&seen.normal), d))
                            .filter(|(c, _)| *c >= params.angle.cos())
                            .max_by(|x, y| x.0.total_cmp(&y.0))
                            .map(|(_, d)| (*d, a.std))
                    }) else {
                        continue;
                    };
                    (ax.0, None, ax.1, 0.0)
                }
            };
        // The observed plane oriented like its reference.
        let obs = if seen.normal.dot(&normal) < 0.0 {
            fp.plane().flipped()
        } else {
            fp.plane()
        };
        out.push(KeyframePlane {
            keyframe,
            observed_normal: obs.normal.into(),
            observed_offset: obs.offset,
            reference_normal: normal.into(),
            reference_offset: offset,
            normal_std: fp.normal_std.hypot(ref_nstd).max(params.normal_std),
            offset_std: fp.offset_std.hypot(ref_ostd).max(params.offset_std),
        });
    }
    out
}

/// New landmarks from keyframe `keyframe`'s planes `fitted` at pose `c2w`: each plane that
/// matches no landmark yet, with the fit's uncertainty and the drift (`normal_drift` radians,
/// `offset_drift` metres) of the keyframe that first saw it.
pub fn new_landmarks(
    keyframe: usize,
    fitted: &[FittedPlane],
    c2w: &Pose,
    landmarks: &mut Vec<PlaneLandmark>,
    normal_drift: f64,
    offset_drift: f64,
    params: &PlaneFactorParams,
) {
    for fp in fitted {
        let seen = fp.plane().transformed(c2w);
        if nearest_landmark(landmarks, &seen, None, params).is_none() {
            landmarks.push(PlaneLandmark {
                normal: seen.normal.into(),
                offset: seen.offset,
                normal_std: fp.normal_std.hypot(normal_drift),
                offset_std: fp.offset_std.hypot(offset_drift),
                keyframe,
            });
        }
    }
}

/// The pose that best agrees with the tracked pose `pose` (held with standard deviations
/// `sigma`: metres, degrees) and with the plane factors `planes` (Huber at `huber` standard
/// deviations); None without factors or when the optimisation fails.
pub fn correct_pose(
    pose: &Pose,
    planes: &[KeyframePlane],
    sigma: [f64; 2],
    huber: f64,
) -> Option<Pose> {
    if planes.is_empty() {
        return None;
    }
    let mut g = PoseGraph::new();
    g.add_vertex(0, *pose).ok()?;
    let (it, ir) = (sigma[0].powi(-2), sigma[1].to_radians().powi(-2));
    let info = Matrix6::from_diagonal(&Vector6::new(it, it, it, ir, ir, ir));
    g.add_pose_prior(0, *pose, info, Robust::None).ok()?;
    for p in planes {
        g.add_factor(Arc::new(p.factor(0, Robust::Huber(huber))))
            .ok()?;
    }
    splat::pgo::optimize(&mut g, &LmParams::default()).ok()?;
    Some(g.vertices[0].pose)
}

/// What [`Corrector::correct`] needs: a new keyframe's pose corrected by its planes before it
/// is mapped ([`splat::slam::Slam::process_corrected`]).
#[derive(Debug, Clone)]
pub struct Corrector {
    /// The camera.
    pub cam: Camera,
    /// The landmarks so far.
    pub landmarks: Vec<PlaneLandmark>,
    /// The building axes, if known.
    pub axes: Option<Axes>,
    /// Options.
    pub params: PlaneFactorParams,
    /// The tracked pose's standard deviations (metres, degrees).
    pub sigma: [f64; 2],
    /// Huber threshold of the factors, standard deviations.
    pub huber: f64,
    /// The index the new keyframe will have.
    pub keyframe: usize,
}

impl Corrector {
    /// The corrected pose of a frame tracked at `pose` with depth `depth`, and the planes
    /// fitted to its depth (its camera frame: a keyframe keeps them).
    pub fn correct(&self, pose: &Pose, depth: &[f32]) -> (Option<Pose>, Vec<FittedPlane>) {
        let fitted = keyframe_planes(&self.cam, depth, &self.params);
        let f = factors_for(
            self.keyframe,
            &fitted,
            pose,
            &self.landmarks,
            self.axes.as_ref(),
            &self.params,
        );
        (correct_pose(pose, &f, self.sigma, self.huber), fitted)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn params() -> PlaneFactorParams {
        PlaneFactorParams {
            fit: PlaneFitParams {
                threshold: 0.015,
                min_fraction: 0.05,
                ..Default::default()
            },
            tight: 0.004,
            angle: 3f64.to_radians(),
            offset: 0.04,
            normal_std: 0.2f64.to_radians(),
            offset_std: 0.005,
            points: 20_000,
        }
    }

    /// A camera 64×48 looking along +z from `c2w` into a box room 0 ≤ x ≤ 4, 0 ≤ y ≤ 3,
    /// 0 ≤ z ≤ 5 (world), with a cabinet face 0.5 m before the far wall over the left third:
    /// the depth of the first surface along each pixel's ray.
    fn room_depth(cam: &Camera, c2w: &Pose) -> Vec<f32> {
        let walls = [
            Plane::through(Vector3::zeros(), Vector3::x()),
            Plane::through(Vector3::new(4.0, 0.0, 0.0), Vector3::x()),
            Plane::through(Vector3::zeros(), Vector3::y()),
            Plane::through(Vector3::new(0.0, 3.0, 0.0), Vector3::y()),
            Plane::through(Vector3::new(0.0, 0.0, 5.0), Vector3::z()),
        ];
        let mut depth = Vec::new();
        for v in 0..cam.height {
            for u in 0..cam.width {
                let ray_c = cam.unproject(f64::from(u), f64::from(v), 1.0);
                let o = c2w.translation.vector;
                let d = c2w.rotation * ray_c;
                let mut best = f64::INFINITY;
                for w in &walls {
                    let den = w.normal.dot(&d);
                    if den.abs() > 1e-9 {
                        let s = (w.offset - w.normal.dot(&o)) / den;
                        if s > 0.0 {
                            best = best.min(s);
                        }
                    }
                }
                // The cabinet face z = 4.5 for x < 1.3.
                if d.z.abs() > 1e-9 {
                    let s = (4.5 - o.z) / d.z;
                    let p = o + d * s;
                    if s > 0.0 && p.x < 1.3 {
                        best = best.min(s);
                    }
                }
                depth.push(best as f32);
            }
        }
        depth
    }

    fn camera() -> Camera {
        Camera {
            width: 64,
            height: 48,
            fx: 40.0,
            fy: 40.0,
            cx: 31.5,
            cy: 23.5,
            world_to_camera: Pose::identity(),
        }
    }

    #[test]
    fn a_drifted_keyframe_is_pulled_back_by_the_first_keyframes_walls() {
        let cam = camera();
        let p = params();
        let start = Pose::from_parts(
            Translation3::new(2.0, 1.5, 1.0),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.05, 0.1, 0.0)),
        );
        // Keyframe 0 defines the landmarks: the far wall, the side walls, floor and ceiling;
        // not the cabinet face.
        let first = keyframe_planes(&cam, &room_depth(&cam, &start), &p);
        assert!(first.len() >= 3, "{first:?}");
        for fp in &first {
            let n = start.rotation * Vector3::from(fp.normal);
            let axis = n.iter().map(|v| v.abs()).fold(0.0, f64::max);
            assert!(axis > 1.0 - 1e-9, "not a wall: {n}");
        }
        let mut landmarks = Vec::new();
        new_landmarks(0, &first, &start, &mut landmarks, 0.0, 0.0, &p);
        assert_eq!(landmarks.len(), first.len());
        // (The landmarks are in the world here: keyframe 0's pose is `start`.)
        assert!(
            landmarks
                .iter()
                .all(|l| !(l.normal[2].abs() > 0.99 && (l.offset.abs() - 4.5).abs() < 0.05)),
            "the cabinet face became a landmark: {landmarks:?}"
        );
        // A later keyframe, truly 0.5 m on, tracked with 1° and 2 cm of drift.
        let truth = Pose::from_parts(
            Translation3::new(2.3, 1.4, 1.4),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.02, -0.15, 0.03)),
        );
        let drift = Pose::from_parts(
            Translation3::new(0.015, -0.01, 0.008),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 1f64.to_radians(), 0.0)),
        );
        let tracked = drift * truth;
        let fitted = keyframe_planes(&cam, &room_depth(&cam, &truth), &p);
        let f = factors_for(1, &fitted, &tracked, &landmarks, None, &p);
        assert!(f.len() >= 3, "{f:?}");
        let fixed = correct_pose(&tracked, &f, [0.3, 30.0], 3.0).unwrap();
        let e = truth.inverse() * fixed;
        let e0 = truth.inverse() * tracked;
        assert!(
            e.rotation.angle().to_degrees() < 0.1,
            "{}° (was {}°)",
            e.rotation.angle().to_degrees(),
            e0.rotation.angle().to_degrees()
        );
        assert!(
            e.translation.vector.norm() < 0.002,
            "{} m (was {} m)",
            e.translation.vector.norm(),
            e0.translation.vector.norm()
        );
        // Its own landmarks would hold it where it is: a keyframe is never paired with them.
        let mut own = landmarks.clone();
        new_landmarks(1, &fitted, &tracked, &mut own, 0.0, 0.0, &p);
        let lone: Vec<PlaneLandmark> = own.into_iter().filter(|l| l.keyframe == 1).collect();
        assert!(factors_for(1, &fitted, &tracked, &lone, None, &p).is_empty());
    }
}

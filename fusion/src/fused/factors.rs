//! The unary factors the fused run puts on the pose graph: each keyframe's radio fix mapped into
//! the visual frame, and the planes of each keyframe's own depth (see [`crate::plane_factors`]).

use super::{FuseError, Fusion, mat3, row9};
use crate::align::Alignment;
use crate::plane_factors::{self as pf, Axes, PlaneFactorParams};
use crate::planes::PlaneFitParams;
use nalgebra::{Matrix3, Point3, Vector3};
use splat::engine::Engine;
use std::time::Instant;

impl Fusion<'_> {
    /// Puts the radio fix of every keyframe (mapped into the visual frame) on the pose graph
    /// and optimises it.
    pub(super) fn update_factors(
        &mut self,
        engine: &Engine,
        frame: usize,
    ) -> Result<(), FuseError> {
        let Some(a) = self.alignment.clone() else {
            return Ok(());
        };
        let t0 = Instant::now();
        let inv = a.transform.inverse();
        let rinv = inv.rotation.to_rotation_matrix();
        let c = &self.config;
        let mut set = 0;
        if c.plane_factors {
            set += self.set_plane_factors(&a, frame)?;
        }
        let c = &self.config;
        let frames: Vec<usize> = self.slam.keyframes().frames().to_vec();
        for (k, &frame_k) in frames.iter().enumerate() {
            if !c.radio_factors {
                break;
            }
            let Some(Some(fix)) = self.fixes.get(frame_k) else {
                continue;
            };
            if frame_k < c.settle_frames || k == 0 || fix.std() > c.max_fix_std {
                continue;
            }
            let pw = Vector3::from(fix.position);
            let pv = inv * Point3::from(pw);
            // Covariance in the world: the radio's (scaled) plus the alignment's at that point;
            // rotated into the visual frame.
            let cw = mat3(&fix.covariance) * c.factor_scale
                + a.point_covariance(&pv.coords)
                + Matrix3::identity() * c.factor_min_std * c.factor_min_std;
            let cv = rinv.matrix() * cw * rinv.matrix().transpose();
            self.slam
                .set_keyframe_prior(k, [pv.x, pv.y, pv.z], row9(&cv))
                .map_err(|e| FuseError::Slam {
                    frame,
                    message: e.to_string(),
                })?;
            set += 1;
        }
        if set > 0 {
            let seen = self.slam.log().last().map_or(0, |l| l.notes.len());
            self.slam
                .optimise_with_priors(engine)
                .map_err(|e| FuseError::Slam {
                    frame,
                    message: e.to_string(),
                })?;
            let log = self.slam.log().last().expect("a frame was processed");
            for n in log.notes.iter().skip(seen) {
                self.log.push(format!("frame {frame}: {n}"));
            }
        }
        self.timings
            .factor_ms
            .push(t0.elapsed().as_secs_f64() * 1e3);
        Ok(())
    }

    /// The plane factors' options from the configuration.
    pub(super) fn plane_factor_params(&self) -> PlaneFactorParams {
        let c = &self.config;
        PlaneFactorParams {
            fit: PlaneFitParams {
                min_fraction: c.plane_factor_min_fraction,
                threshold: c.plane_factor_threshold,
                ..self.plane_params()
            },
            tight: c.plane_factor_tight,
            angle: c.plane_factor_angle_deg.to_radians(),
            offset: c.plane_factor_offset,
            normal_std: c.plane_factor_normal_std_deg.to_radians(),
            offset_std: c.plane_factor_offset_std,
            points: c.depth_plane_points / 4,
        }
    }

    /// The building axes in the visual frame under the alignment `a` (with `wall_axes`).
    pub(super) fn axes(&self, a: &Alignment) -> Option<Axes> {
        self.config.wall_axes.then(|| {
            let rinv = a.transform.rotation.inverse();
            Axes {
                directions: [Vector3::x(), Vector3::y(), Vector3::z()]
                    .iter()
                    .flat_map(|v| [rinv * v, -(rinv * v)])
                    .collect(),
                std: (a.rotation_covariance().trace() / 3.0).max(0.0).sqrt(),
            }
        })
    }

    /// Puts the planes of every keyframe's own depth on the pose graph (see
    /// [`crate::plane_factors`]); returns how many. A new keyframe's planes that match no
    /// landmark become landmarks where the keyframe now is.
    pub(super) fn set_plane_factors(
        &mut self,
        a: &Alignment,
        frame: usize,
    ) -> Result<usize, FuseError> {
        let p = self.plane_factor_params();
        while self.keyframe_planes.len() < self.slam.keyframes().len() {
            let kf = self
                .slam
                .keyframe(self.keyframe_planes.len())
                .map_err(|e| FuseError::Slam {
                    frame,
                    message: e.to_string(),
                })?;
            self.keyframe_planes
                .push(pf::keyframe_planes(self.slam.cam(), kf.depth(), &p));
        }
        let rot_drift = self.config.visual_rotation_drift_deg_per_m.to_radians();
        for k in self.landmarks_seen..self.slam.keyframes().len() {
            let (frame_k, c2w) = (
                self.slam.keyframes().frame(k),
                self.slam.keyframes().pose(k),
            );
            let s_path = self.path.get(frame_k).copied().unwrap_or(0.0);
            pf::new_landmarks(
                k,
                &self.keyframe_planes[k],
                &c2w,
                &mut self.plane_landmarks,
                rot_drift * s_path,
                self.config.visual_drift_rate * s_path,
                &p,
            );
        }
        self.landmarks_seen = self.slam.keyframes().len();
        let axes = self.axes(a);
        let (mut total, mut with_offset, mut worst_offset, mut worst_angle) =
            (0, 0, 0.0f64, 0.0f64);
        for k in 1..self.slam.keyframes().len() {
            let c2w = self.slam.keyframes().pose(k);
            let out = pf::factors_for(
                k,
                &self.keyframe_planes[k],
                &c2w,
                &self.plane_landmarks,
                axes.as_ref(),
                &p,
            );
            for f in &out {
                let n = c2w.rotation * Vector3::from(f.observed_normal);
                let r = Vector3::from(f.reference_normal);
                worst_angle = worst_angle.max(n.dot(&r).min(1.0).acos());
                if let Some(d) = f.reference_offset {
                    with_offset += 1;
                    let seen = f.observed_offset + n.dot(&c2w.translation.vector);
                    worst_offset = worst_offset.max((seen - d).abs());
                }
            }
            total += out.len();
            self.slam
                .set_keyframe_planes(k, out)
                .map_err(|e| FuseError::Slam {
                    frame,
                    message: e.to_string(),
                })?;
        }
        self.log.push(format!(
            "frame {frame}: {total} plane factors ({with_offset} on {} landmarks, the rest on the building axes); before the optimisation the largest offset error {:.2} mm, angle {:.3} deg",
            self.plane_landmarks.len(),
            1e3 * worst_offset,
            worst_angle.to_degrees()
        ));
        Ok(total)
    }
}

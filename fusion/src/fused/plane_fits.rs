//! The planes the fused run fits: the Gaussian map's, the early keyframes' measured depth's
//! (the alignment's up and wall directions), and the VA ↔ depth-plane pairs.

use super::{FuseError, Fusion, mat3};
use crate::align::{DirectionPair, PlanePair};
use crate::plane_factors as pf;
use crate::planes::{self, FittedPlane, PlaneFitParams};
use nalgebra::{Isometry3, Point3, Vector3};
use std::time::Instant;

impl Fusion<'_> {
    /// Visual-frame up: the normal of the largest map plane within `horizontal_deg` of the
    /// current up guess, with its standard deviation (radians).
    pub(super) fn map_up(&self, guess: &Vector3<f64>) -> Option<(Vector3<f64>, f64)> {
        let lim = self.config.horizontal_deg.to_radians().cos();
        self.depth_planes
            .iter()
            .filter(|p| Vector3::from(p.normal).dot(guess).abs() >= lim)
            .max_by_key(|p| p.inliers)
            .map(|p| {
                let n = Vector3::from(p.normal);
                let n = if n.dot(guess) < 0.0 { -n } else { n };
                (n, p.normal_std.hypot(self.config.up_std_deg.to_radians()))
            })
    }

    /// Every vertical depth plane with at least a tenth of the largest one's inliers, its
    /// normal paired with the world axis (±x or ±y) nearest its image under `t`, when that is
    /// within `wall_snap_deg` of yaw; with the mean yaw change.
    pub(super) fn wall_directions(
        &self,
        t: &Isometry3<f64>,
        up_v: &Vector3<f64>,
    ) -> Option<(Vec<DirectionPair>, f64)> {
        let vertical = 5f64.to_radians().sin();
        let walls: Vec<&FittedPlane> = self
            .depth_planes
            .iter()
            .filter(|p| Vector3::from(p.normal).dot(up_v).abs() <= vertical)
            .collect();
        let largest = walls.iter().map(|p| p.inliers).max()?;
        let quarter = std::f64::consts::FRAC_PI_2;
        let mut pairs = Vec::new();
        let mut changes = 0.0;
        for wall in walls.iter().filter(|p| p.inliers * 10 >= largest) {
            let nv = Vector3::from(wall.normal);
            let nw = t.rotation * nv;
            let yaw = nw.y.atan2(nw.x);
            let snap = (yaw / quarter).round() * quarter;
            let change = snap - yaw;
            if change.abs() > self.config.wall_snap_deg.to_radians() {
                continue;
            }
            let h = (nw.x * nw.x + nw.y * nw.y).sqrt();
            pairs.push(DirectionPair {
                visual: nv,
                world: Vector3::new(snap.cos() * h, snap.sin() * h, nw.z).normalize(),
                std: wall.normal_std.hypot(self.config.up_std_deg.to_radians()),
            });
            changes += change.to_degrees();
        }
        let n = pairs.len() as f64;
        (!pairs.is_empty()).then(|| (pairs, changes / n))
    }

    /// Fits planes to the measured depth of the keyframes within `window` metres of path from
    /// the start (visual frame, at the keyframes' current poses).
    pub fn fit_depth_planes(&self, window: f64) -> Result<Vec<FittedPlane>, FuseError> {
        let cam = self.slam.cam();
        let (w, h) = (cam.width as usize, cam.height as usize);
        let kfs: Vec<usize> = self.window_keyframes(window).collect();
        if kfs.is_empty() || w * h == 0 {
            return Ok(Vec::new());
        }
        let per = (self.config.depth_plane_points / kfs.len()).max(1);
        let mut pts = Vec::new();
        for &k in &kfs {
            let kf = self.slam.keyframe(k).map_err(|e| FuseError::Slam {
                frame: self.slam.keyframes().frame(k),
                message: e.to_string(),
            })?;
            pts.extend(
                pf::camera_points(cam, kf.depth(), per)
                    .into_iter()
                    .map(|p| (kf.c2w * Point3::from(p)).coords),
            );
        }
        Ok(planes::fit_planes(&pts, &self.plane_params()))
    }

    /// The keyframes (indices) within `window` metres of path from the start.
    pub(super) fn window_keyframes(&self, window: f64) -> impl Iterator<Item = usize> + '_ {
        let frames = self.slam.keyframes().frames();
        (0..frames.len()).filter(move |&k| self.path.get(frames[k]).is_some_and(|s| *s <= window))
    }

    /// The plane fit's options from the configuration.
    pub(super) fn plane_params(&self) -> PlaneFitParams {
        PlaneFitParams {
            threshold: self.config.plane_threshold,
            min_fraction: self.config.plane_min_fraction,
            seed: self.config.seed,
            ..Default::default()
        }
    }

    /// Fits the map's planes (visual frame).
    pub fn fit_map_planes(&mut self) {
        let t0 = Instant::now();
        let g = &self.slam.map().gaussians;
        let pts: Vec<Vector3<f64>> = (0..g.len())
            .filter(|&i| 1.0 / (1.0 + (-f64::from(g.opacity_logits[i])).exp()) >= 0.5)
            .map(|i| {
                let m = g.means[i];
                Vector3::new(f64::from(m[0]), f64::from(m[1]), f64::from(m[2]))
            })
            .collect();
        self.planes = planes::fit_planes(&pts, &self.plane_params());
        self.timings
            .plane_fit_ms
            .push(t0.elapsed().as_secs_f64() * 1e3);
    }

    /// The VA ↔ plane pairs under the alignment `a`: each detected VA's bisector plane (world)
    /// paired with the depth plane (mapped to the world) nearest in angle and offset.
    pub fn va_plane_pairs(&self, a: &Isometry3<f64>) -> Vec<PlanePair> {
        let Some(f) = &self.filter else {
            return Vec::new();
        };
        let mut out = Vec::new();
        for v in f.detected() {
            let pa = self.pas[v.pa];
            let p = Vector3::from(v.position);
            let Some(vp) = planes::plane_of_va(&pa, &p) else {
                continue;
            };
            let dist = (p - pa).norm();
            let c = mat3(&v.covariance);
            let sv = (c.trace() / 3.0).max(1e-8).sqrt();
            let best = self
                .depth_planes
                .iter()
                .map(|fp| fp.plane())
                .map(|pl| (pl, pl.transformed(a)))
                .filter(|(_, w)| w.angle_to(&vp) <= self.config.va_plane_angle_deg.to_radians())
                .map(|(pl, w)| {
                    let w = if w.normal.dot(&vp.normal) < 0.0 {
                        w.flipped()
                    } else {
                        w
                    };
                    ((w.offset - vp.offset).abs(), pl)
                })
                .filter(|(d, _)| *d <= self.config.va_plane_offset)
                .min_by(|x, y| x.0.total_cmp(&y.0));
            if let Some((_, pl)) = best {
                out.push(PlanePair {
                    visual: pl,
                    world: vp,
                    normal_std: (sv / dist.max(0.1))
                        .max(self.config.va_plane_normal_std_deg.to_radians()),
                    offset_std: (0.5 * sv).max(self.config.va_plane_offset_std),
                });
            }
        }
        out
    }
}

//! Covisibility of two views: the fraction of one view's measured surface that the other
//! keyframe sees at a consistent depth; it drives keyframe decisions, window selection and
//! loop candidates.

use super::{Keyframe, unproject};
use crate::lie::Pose;
use crate::raster::Camera;
use nalgebra::Point3;

/// Fraction of the valid pixels of a view (pose `a_c2w`, depth `a_depth`; sampled on a grid of
/// about 400) that land inside keyframe `b`'s image at a depth consistent with `b`'s measurement
/// (within 10 % or 5 cm): their covisibility.
pub fn overlap(a_c2w: &Pose, a_depth: &[f32], b: &Keyframe, cam: &Camera) -> f64 {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let step = ((w * h) as f64 / 400.0).sqrt().max(1.0) as usize;
    let b_w2c = b.c2w.inverse();
    let (mut n, mut hit) = (0usize, 0usize);
    for v in (step / 2..h).step_by(step) {
        for u in (step / 2..w).step_by(step) {
            let z = f64::from(a_depth[v * w + u]);
            if !(z.is_finite() && z > 0.0) {
                continue;
            }
            n += 1;
            let q = b_w2c * (a_c2w * Point3::from(unproject(cam, u, v, z)));
            if q.z <= 0.0 {
                continue;
            }
            let (x, y) = (cam.fx * q.x / q.z + cam.cx, cam.fy * q.y / q.z + cam.cy);
            if x < -0.5 || y < -0.5 || x >= w as f64 - 0.5 || y >= h as f64 - 0.5 {
                continue;
            }
            let zb = f64::from(
                b.depth()[(y.round() as usize).min(h - 1) * w + (x.round() as usize).min(w - 1)],
            );
            if zb > 0.0 && (zb - q.z).abs() < (0.1 * q.z).max(0.05) {
                hit += 1;
            }
        }
    }
    if n == 0 { 0.0 } else { hit as f64 / n as f64 }
}

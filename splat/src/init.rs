//! New Gaussians from an RGB-D frame: every `stride`-th pixel with valid depth is
//! back-projected to a small isotropic Gaussian whose scale is the pixel's footprint at that
//! depth (depth / f, so it covers about one pixel), with the pixel's colour and a high opacity.

use crate::gaussians::Gaussians;
use crate::lie::Pose;
use nalgebra::Point3;

/// Back-projects a frame (linear RGB, z-depth in metres) seen by a pinhole camera at `c2w`.
#[allow(clippy::too_many_arguments)]
pub fn from_rgbd(
    rgb: &[[f32; 3]],
    depth: &[f32],
    width: u32,
    height: u32,
    (fx, fy, cx, cy): (f64, f64, f64, f64),
    c2w: &Pose,
    stride: u32,
    out: &mut Gaussians,
) {
    let stride = stride.max(1);
    for v in (0..height).step_by(stride as usize) {
        for u in (0..width).step_by(stride as usize) {
            let i = (v * width + u) as usize;
            let z = f64::from(depth[i]);
            if !(z.is_finite() && z > 0.0) {
                continue;
            }
            let pc = crate::raster::back_project(fx, fy, cx, cy, f64::from(u), f64::from(v), z);
            let pw = c2w * Point3::from(pc);
            let s = (z / fx.min(fy) * f64::from(stride) * 0.5).ln() as f32;
            out.push(
                [pw.x as f32, pw.y as f32, pw.z as f32],
                [s; 3],
                [1.0, 0.0, 0.0, 0.0],
                4.0,
                rgb[i],
            );
        }
    }
}

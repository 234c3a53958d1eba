//! Helpers shared by the rasterizer tests: the lavapipe context, the posed test camera and the
//! error measures the comparisons use. Each test crate uses its own subset.
#![allow(dead_code)]

use nalgebra::{Translation3, UnitQuaternion};
use splat::gpu::GpuContext;
use splat::lie::Pose;
use splat::raster::Camera;

/// The shared CPU adapter (lavapipe); a test without one fails and names the package.
pub fn context() -> &'static GpuContext {
    GpuContext::shared_cpu().unwrap_or_else(|e| panic!("GPU test needs the lavapipe adapter: {e}"))
}

/// A `w` × `h` camera with focal length `f` pixels, centred, at a small fixed offset and tilt
/// from the origin (so no axis of the projection is exactly aligned).
pub fn camera(w: u32, h: u32, f: f64) -> Camera {
    Camera {
        width: w,
        height: h,
        fx: f,
        fy: f,
        cx: (f64::from(w) - 1.0) / 2.0,
        cy: (f64::from(h) - 1.0) / 2.0,
        world_to_camera: Pose::from_parts(
            Translation3::new(0.05, -0.1, 0.3),
            UnitQuaternion::from_euler_angles(0.04, -0.06, 0.02),
        ),
    }
}

/// max |a − b|.
pub fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max)
}

/// ‖a − b‖ / ‖b‖ (‖b‖ floored at 1e-12).
pub fn rel(a: &[f64], b: &[f64]) -> f64 {
    let num: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt();
    num / b.iter().map(|y| y * y).sum::<f64>().sqrt().max(1e-12)
}

//! Window optimisation at a keyframe: Adam over the Gaussians on the new keyframe and the
//! earlier keyframes that overlap it most, the poses fixed.

use super::objective::{learning_rates, view_step};
use super::{GaussianMap, Keyframe, MapParams};
use crate::engine::Engine;
use crate::optim::GaussianAdam;
use crate::raster::Camera;
use crate::raster::RasterParams;
use crate::raster::gpu::GpuRasterError;

/// Optimises the Gaussians on `window` (the new keyframe first) for `iterations` Adam steps,
/// alternating the new keyframe with the others.
pub fn optimize_window(
    engine: &Engine,
    map: &mut GaussianMap,
    window: &[&Keyframe],
    cam: &Camera,
    raster: &RasterParams,
    p: &MapParams,
    iterations: usize,
) -> Result<(f64, f64), GpuRasterError> {
    let mut adam = GaussianAdam::new(&map.gaussians, learning_rates(p));
    let (mut first, mut last) = (f64::NAN, f64::NAN);
    for it in 0..iterations {
        let kf = if it % 2 == 0 || window.len() == 1 {
            window[0]
        } else {
            window[1 + (it / 2) % (window.len() - 1)]
        };
        let (l, _) = view_step(engine, map, &mut adam, kf, cam, raster, p)?;
        if it == 0 {
            first = l;
        }
        last = l;
    }
    Ok((first, last))
}

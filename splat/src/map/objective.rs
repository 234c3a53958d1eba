//! The mapping objective of one keyframe view (colour L1 and SSIM, expected-depth L1, coverage,
//! optional frequency term) and one Adam step of the Gaussians on it, shared by the window
//! optimisation and the final refinement.

use super::{GaussianMap, Keyframe, MapParams, camera_at};
use crate::engine::{Engine, Upstream};
use crate::loss;
use crate::optim::{GaussianAdam, LearningRates};
use crate::raster::gpu::GpuRasterError;
use crate::raster::{Camera, RasterParams, RenderOutput};

/// The mapping loss of one keyframe view and its upstream gradients.
pub fn mapping_loss(out: &RenderOutput, kf: &Keyframe, p: &MapParams) -> Upstream {
    let (w, h) = (out.width as usize, out.height as usize);
    let (l1, g1) = loss::l1_rgb(&out.rgb, kf.rgb(), None);
    let ls = p.ssim_weight;
    let (mut total, mut d_rgb) = ((1.0 - ls) * l1, g1);
    for g in &mut d_rgb {
        for c in g.iter_mut() {
            *c *= (1.0 - ls) as f32;
        }
    }
    if ls > 0.0 && w >= 11 && h >= 11 {
        let (s, gs) = loss::ssim(&out.rgb, kf.rgb(), w, h);
        total += ls * s;
        for (g, s) in d_rgb.iter_mut().zip(&gs) {
            for c in 0..3 {
                g[c] += (ls as f32) * s[c];
            }
        }
    }
    let (ld, gd, ga) = loss::l1_expected_depth(&out.depth, &out.alpha, kf.depth(), 0.5);
    total += p.depth_weight * ld;
    let mut d_depth: Vec<f32> = gd.iter().map(|v| v * p.depth_weight as f32).collect();
    let mut d_alpha: Vec<f32> = ga.iter().map(|v| v * p.depth_weight as f32).collect();
    // Coverage: where the sensor saw a surface, the map should be opaque.
    if p.coverage_weight > 0.0 {
        let valid: Vec<usize> = (0..kf.depth().len())
            .filter(|&i| kf.depth()[i] > 0.0)
            .collect();
        let s = 1.0 / valid.len().max(1) as f64;
        for &i in &valid {
            total += p.coverage_weight * s * f64::from(1.0 - out.alpha[i]).max(0.0);
            d_alpha[i] -= (p.coverage_weight * s) as f32;
        }
    }
    if p.frequency_weight > 0.0 {
        let (lf, gf) = loss::frequency_depth(&out.depth, kf.depth(), w, h, &Default::default());
        total += p.frequency_weight * lf;
        for (d, g) in d_depth.iter_mut().zip(&gf) {
            *d += (p.frequency_weight as f32) * g;
        }
    }
    Upstream {
        d_rgb,
        d_depth,
        d_alpha,
        loss: total,
    }
}

/// One Adam step of the Gaussians on the mapping loss of view `kf`; returns the loss and its
/// gradient with respect to the view's pose (a left perturbation of world-to-camera).
pub(super) fn view_step(
    engine: &Engine,
    map: &mut GaussianMap,
    adam: &mut GaussianAdam,
    kf: &Keyframe,
    cam: &Camera,
    raster: &RasterParams,
    p: &MapParams,
) -> Result<(f64, [f64; 6]), GpuRasterError> {
    let (_, grads, l) =
        engine.render_backward(&map.gaussians, &camera_at(cam, &kf.c2w), raster, |out| {
            mapping_loss(out, kf, p)
        })?;
    adam.step(&mut map.gaussians, &grads);
    Ok((l, grads.pose))
}

/// The mapping learning rates of `p`.
pub(super) fn learning_rates(p: &MapParams) -> LearningRates {
    LearningRates {
        means: p.lr_means,
        log_scales: p.lr_log_scales,
        rotations: p.lr_rotations,
        opacity: p.lr_opacity,
        color: p.lr_color,
    }
}

//! The final refinement of a finished run: seeded epochs of Adam over every keyframe, with
//! decaying rates, detail densification rounds and (optionally) the keyframe poses.

use super::objective::{learning_rates, view_step};
use super::store::ImagesError;
use super::{GaussianMap, Keyframe, KeyframeStore, MapParams, camera_at, densify_detail, prune};
use crate::engine::Engine;
use crate::optim::{GaussianAdam, PoseAdam};
use crate::raster::gpu::GpuRasterError;
use crate::raster::{Camera, RasterParams};
use crate::rng::Lcg;
use serde::{Deserialize, Serialize};

/// The final refinement of a finished run: `iterations` Adam steps over every keyframe, each
/// epoch visiting all of them once in a fresh order (a seeded shuffle, so runs repeat), with the
/// learning rates decaying exponentially to `refine_lr_decay` of the mapping ones; a prune ends
/// the pass. During the run a keyframe's Gaussians are only optimised while the keyframe is in
/// a window; this pass lets every view pull on the whole map. `progress(step, loss)` follows
/// it.
///
/// - With `refine_pose_lr` non-zero, each keyframe's pose takes an Adam step (its own state) on
///   the same backward pass's pose gradient: photometric bundle adjustment, keyframe 0 fixed
///   for the gauge. The poses are composed without renormalising; [`crate::slam::Slam::refine`]
///   renormalises them and moves every frame with its keyframe.
/// - Every `refine_coarse_every`-th step is followed by one on the same keyframe at
///   1/`refine_coarse_factor` resolution ([`downsampled`]), without a pose step.
/// - At the starts of epochs `refine_detail_start` (1), then every second one
///   (`refine_detail_rounds` of them), every keyframe in turn is
///   rendered and [`densify_detail`]ed, each seeing the previous ones' additions. The new
///   Gaussians' Adam moments start at zero under the shared step count, so their first steps
///   are larger than the rate (up to about 6× for the first tens of steps), as in 3DGS.
///
/// Why these values: on room0 10 steps per keyframe with the decay to 0.1 beat both constant
/// rates and more steps (the late steps only add noise). No 3DGS-style split of high-gradient
/// Gaussians: the halves of a still isotropic Gaussian are offset along the surface normal too,
/// and a pass this short does not pull them back (lower PSNR, twice the depth error on room0).
#[allow(clippy::too_many_arguments)]
pub fn refine(
    engine: &Engine,
    map: &mut GaussianMap,
    keyframes: &mut KeyframeStore,
    cam: &Camera,
    raster: &RasterParams,
    p: &MapParams,
    iterations: usize,
    mut progress: impl FnMut(usize, f64),
) -> Result<RefineReport, MapError> {
    let mut report = RefineReport {
        steps: iterations,
        ..Default::default()
    };
    if keyframes.is_empty() || iterations == 0 {
        return Ok(report);
    }
    let n = keyframes.len();
    let mut rng = Lcg::new(0x9e37_79b9_7f4a_7c15);
    let mut order: Vec<usize> = Vec::with_capacity(iterations);
    while order.len() < iterations {
        let mut epoch: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            epoch.swap(i, (rng.next_u31() % (i as u64 + 1)) as usize);
        }
        order.extend(epoch);
    }
    let base = learning_rates(p);
    let mut adam = GaussianAdam::new(&map.gaussians, base);
    let [lr_t, lr_r] = p.refine_pose_lr;
    let mut pose_adam: Vec<PoseAdam> = (0..n).map(|_| PoseAdam::new(lr_t, lr_r)).collect();
    for it in 0..iterations {
        let epoch = it / n;
        let from_start = epoch.checked_sub(p.refine_detail_start);
        if it % n == 0 && from_start.is_some_and(|e| e % 2 == 0 && e / 2 < p.refine_detail_rounds) {
            for k in 0..n {
                let kf = keyframes.get(k)?;
                let out = engine.render(&map.gaussians, &camera_at(cam, &kf.c2w), raster)?;
                report.detail_added += densify_detail(map, k as u32, &kf, &out, cam, p);
            }
            adam.grow(&map.gaussians);
        }
        let f = p.refine_lr_decay.powf(it as f32 / iterations as f32);
        adam.lr = base.scaled(f);
        let k = order[it];
        let kf = keyframes.get(k)?;
        let (l, d_pose) = view_step(engine, map, &mut adam, &kf, cam, raster, p)?;
        if p.refine_coarse_every > 0
            && p.refine_coarse_factor >= 2
            && it % p.refine_coarse_every == p.refine_coarse_every - 1
        {
            let (small, small_cam) = downsampled(&kf, cam, p.refine_coarse_factor);
            view_step(engine, map, &mut adam, &small, &small_cam, raster, p)?;
        }
        if k > 0 && (lr_t > 0.0 || lr_r > 0.0) {
            // The backward pass's ∂L/∂ξ is for T_cw ← exp(ξ) T_cw.
            pose_adam[k].lr = [lr_t * f, lr_r * f];
            let xi = pose_adam[k].step(&d_pose);
            let step = crate::track::left_step(&nalgebra::Vector6::from(xi));
            let c2w = &mut keyframes.poses_mut()[k];
            *c2w = (step * c2w.inverse()).inverse();
        }
        if it == 0 {
            report.first_loss = l;
        }
        report.last_loss = l;
        progress(it + 1, l);
    }
    report.pruned = prune(map, p);
    Ok(report)
}

/// Keyframe `kf` seen by `cam` at 1/`factor` resolution: each `factor`×`factor` block of
/// pixels (the last partial row and column dropped) averaged in linear colour, its depth the
/// mean over the block's valid pixels (invalid, 0, where fewer than half are valid), and the
/// camera of those blocks ([`Camera::downscaled`]). (The tracker's pyramid,
/// [`crate::track::downsample`], halves with its own depth rule: any valid pixel counts.)
pub fn downsampled(kf: &Keyframe, cam: &Camera, factor: u32) -> (Keyframe, Camera) {
    let f = factor.max(1) as usize;
    let (w, h) = (cam.width as usize, cam.height as usize);
    let small_cam = cam.downscaled(factor);
    let (sw, sh) = (small_cam.width as usize, small_cam.height as usize);
    let mut rgb = vec![[0.0f32; 3]; sw * sh];
    let mut depth = vec![0.0f32; sw * sh];
    for v in 0..sh {
        for u in 0..sw {
            let (mut c, mut zs, mut nz) = ([0.0f64; 3], 0.0f64, 0usize);
            let mut n = 0usize;
            for y in v * f..((v + 1) * f).min(h) {
                for x in u * f..((u + 1) * f).min(w) {
                    let i = y * w + x;
                    for (a, b) in c.iter_mut().zip(kf.rgb()[i]) {
                        *a += f64::from(b);
                    }
                    let z = kf.depth()[i];
                    if z.is_finite() && z > 0.0 {
                        zs += f64::from(z);
                        nz += 1;
                    }
                    n += 1;
                }
            }
            let o = v * sw + u;
            rgb[o] = c.map(|a| (a / n.max(1) as f64) as f32);
            if 2 * nz >= n && nz > 0 {
                depth[o] = (zs / nz as f64) as f32;
            }
        }
    }
    (Keyframe::new(kf.frame, kf.c2w, rgb, depth), small_cam)
}

/// Why [`refine`] (or another pass over stored keyframes) stopped.
#[derive(Debug, thiserror::Error)]
pub enum MapError {
    /// The renderer failed.
    #[error(transparent)]
    Render(#[from] GpuRasterError),
    /// A keyframe's images could not be read again.
    #[error(transparent)]
    Images(#[from] ImagesError),
}

/// What [`refine`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RefineReport {
    /// Adam steps.
    pub steps: usize,
    /// Loss of the first and the last step (different views: a trace, not a comparison).
    pub first_loss: f64,
    /// Last loss.
    pub last_loss: f64,
    /// Gaussians added by detail densification ([`densify_detail`]).
    pub detail_added: usize,
    /// Gaussians pruned at the end.
    pub pruned: usize,
}

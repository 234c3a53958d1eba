//! Mapping: keyframes, densification from back-projected depth, window optimisation of the
//! Gaussians, pruning, and the keyframe anchors that let a pose-graph correction move the map.
//!
//! - **Densification** (at each keyframe, before optimising): render the map at the keyframe's
//!   pose; where the silhouette is below `densify_alpha`, or where the measured depth lies more
//!   than `densify_depth_error` (metres, or `densify_depth_median` × the frame's median depth
//!   error, whichever is larger) in front of the rendered expected depth, back-project every
//!   `densify_stride`-th pixel to an isotropic Gaussian with σ `init_scale` stride cells, with the pixel's
//!   colour and opacity `new_opacity`. Each new Gaussian is anchored to the keyframe.
//! - **Window optimisation**: Adam over every Gaussian parameter (poses fixed), alternating the
//!   new keyframe with the `window − 1` earlier keyframes that overlap it most; loss
//!   (1 − λ_s)·L1(colour) + λ_s·(1 − SSIM) + w_d·L1(expected depth D/α, valid pixels) +
//!   w_a·mean(1 − α) (coverage where depth was measured) + w_f·frequency loss on depth
//!   (DESIGN.md's mapping loss, with the frequency term of [`crate::loss::frequency_depth`]).
//! - **Pruning**: Gaussians with opacity below `prune_opacity`, a scale above `prune_max_scale`
//!   metres, or a non-finite parameter are removed.
//! - **Final refinement** ([`refine`], when the run ends): Adam over all keyframes, with
//!   `refine_detail_rounds` rounds of detail densification ([`densify_detail`]: one Gaussian per
//!   pixel where the colour is still off and no Gaussian lies on that pixel's surface).

use crate::engine::{Engine, Upstream};
use crate::gaussians::Gaussians;
use crate::lie::Pose;
use crate::loss;
use crate::optim::{GaussianAdam, LearningRates, PoseAdam};
use crate::raster::gpu::GpuRasterError;
use crate::raster::{Camera, RasterParams, RenderOutput};
use nalgebra::{Point3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Mapping parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MapParams {
    /// Optimisation steps per keyframe.
    pub iterations: usize,
    /// Steps for the first keyframe (the map starts from one view).
    pub first_iterations: usize,
    /// Keyframes optimised together (the new one and the most overlapping earlier ones).
    pub window: usize,
    /// λ_s: weight of 1 − SSIM in the colour loss.
    pub ssim_weight: f64,
    /// w_d: weight of the depth L1 (metres).
    pub depth_weight: f64,
    /// w_f: weight of the frequency-domain depth loss (0: off).
    pub frequency_weight: f64,
    /// w_a: weight of the coverage term mean(1 − α) over pixels with measured depth.
    pub coverage_weight: f64,
    /// Adam learning rates. SplaTAM's (means 1e-4, log-scales 1e-3, rotations 1e-3, opacity
    /// 0.05, colour 2.5e-3) are tuned for hundreds of steps per frame; with 20 steps per
    /// keyframe these larger ones reach 1.3 dB more on room0 (23.9 against 22.6 dB after the
    /// first keyframe at 300×170).
    pub lr_means: f32,
    /// Log-scales.
    pub lr_log_scales: f32,
    /// Quaternions.
    pub lr_rotations: f32,
    /// Opacity logits.
    pub lr_opacity: f32,
    /// Colour (SH dc).
    pub lr_color: f32,
    /// New Gaussians where the rendered silhouette is below this.
    pub densify_alpha: f32,
    /// New Gaussians where the measured depth is this much (metres) in front of the render.
    pub densify_depth_error: f32,
    /// ... or this many median depth errors, whichever is larger.
    pub densify_depth_median: f32,
    /// Pixel stride of the back-projection.
    pub densify_stride: u32,
    /// Opacity of new Gaussians.
    pub new_opacity: f32,
    /// σ of new Gaussians in strides of pixel footprint (σ = init_scale · stride · z / f).
    /// Compositing uses each Gaussian's centre depth, so overlapping blobs on a slanted surface
    /// pull the expected depth towards the camera by about the overlap: with σ of one stride the
    /// back-projected room0 frame renders 11 cm in front of its own depth (median 8 cm) at
    /// 160×91, with half a stride 2 cm; tracking follows the bias.
    pub init_scale: f32,
    /// Prune below this opacity.
    pub prune_opacity: f32,
    /// Prune above this scale, metres.
    pub prune_max_scale: f32,
    /// Final refinement when the run ends ([`refine`]): this many Adam steps per keyframe over
    /// all keyframes (0: none), with the keyframe poses (`refine_pose_lr`).
    pub refine_per_keyframe: usize,
    /// Learning-rate factor reached at the end of the refinement (exponential decay from 1).
    pub refine_lr_decay: f32,
    /// Final refinement: Adam rates (translation m, rotation rad per step) of the keyframe poses,
    /// refined with the map (photometric bundle adjustment; keyframe 0 holds the gauge; every
    /// frame follows its keyframe); `[0, 0]`: poses fixed. On room0 (300×170, 200 frames, the
    /// detail defaults) 5e-4 moved keyframes by up to 2.5 mm: ATE 0.286 → 0.268 cm, PSNR 34.45 →
    /// 34.58 dB, SSIM 0.902 → 0.904.
    pub refine_pose_lr: [f32; 2],
    /// Detail densification rounds in the final refinement ([`densify_detail`] over every
    /// keyframe), at the starts of its epochs 1, 3, 5, … (0: none).
    pub refine_detail_rounds: usize,
    /// Detail densification: new Gaussians where the render's colour is off by more than this
    /// (mean absolute error over the channels, linear RGB).
    pub detail_error: f32,
    /// ... or where the local SSIM (11×11 window, [`loss::ssim_map`]) is below this: a faint
    /// texture that the map blurs is a small colour error but a large SSIM one.
    pub detail_ssim: f32,
    /// Detail densification: σ across the surface in pixel footprints (σ = detail_scale · z / f).
    pub detail_scale: f32,
    /// Detail densification: σ along the surface normal (from the keyframe's depth) as a
    /// fraction of σ across it (1: isotropic).
    pub detail_flatten: f32,
    /// The map's size bound (0: none): densification, the mapper's and the refinement's
    /// detail rounds, adds at most up to this many Gaussians, spread evenly over the pixels
    /// that asked for one. About 250 bytes per Gaussian with its optimiser state and
    /// gradients, so 1M Gaussians hold about 250 MB.
    pub max_gaussians: usize,
}

/// At most `room` of `candidates`, evenly spread over them (all when they fit).
fn within_room<T: Copy>(candidates: Vec<T>, room: usize) -> Vec<T> {
    if candidates.len() <= room {
        return candidates;
    }
    (0..room)
        .map(|k| candidates[k * candidates.len() / room])
        .collect()
}

impl MapParams {
    /// How many Gaussians a map of `len` may still take.
    fn room(&self, len: usize) -> usize {
        match self.max_gaussians {
            0 => usize::MAX,
            cap => cap.saturating_sub(len),
        }
    }
}

impl Default for MapParams {
    fn default() -> Self {
        Self {
            iterations: 20,
            first_iterations: 60,
            window: 4,
            ssim_weight: 0.2,
            depth_weight: 1.0,
            frequency_weight: 0.0,
            coverage_weight: 0.1,
            lr_means: 5e-4,
            lr_log_scales: 1e-2,
            lr_rotations: 5e-3,
            lr_opacity: 0.05,
            lr_color: 1e-2,
            densify_alpha: 0.5,
            densify_depth_error: 0.1,
            densify_depth_median: 50.0,
            densify_stride: 2,
            new_opacity: 0.98,
            init_scale: 0.5,
            prune_opacity: 0.005,
            prune_max_scale: 0.5,
            refine_per_keyframe: 10,
            refine_lr_decay: 0.1,
            refine_pose_lr: [5e-4, 5e-4],
            refine_detail_rounds: 1,
            detail_error: 0.03,
            detail_ssim: 0.0,
            detail_scale: 0.35,
            detail_flatten: 0.2,
            max_gaussians: 0,
        }
    }
}

/// A keyframe: its frame, its current pose estimate and its observation.
#[derive(Debug, Clone, PartialEq)]
pub struct Keyframe {
    /// Frame index in the sequence.
    pub frame: usize,
    /// Camera-to-world estimate.
    pub c2w: Pose,
    /// Linear RGB.
    pub rgb: Vec<[f32; 3]>,
    /// Depth, metres (≤ 0: invalid).
    pub depth: Vec<f32>,
}

/// The Gaussians and the keyframe each is anchored to.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GaussianMap {
    /// The Gaussians.
    pub gaussians: Gaussians,
    /// Anchor keyframe (index into the keyframe list) of every Gaussian.
    pub anchors: Vec<u32>,
}

/// What one mapping round did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MapReport {
    /// Gaussians added by densification.
    pub added: usize,
    /// Gaussians pruned.
    pub pruned: usize,
    /// Optimisation steps.
    pub iterations: usize,
    /// Loss of the first and the last step.
    pub first_loss: f64,
    /// Last loss.
    pub last_loss: f64,
    /// Keyframes in the window.
    pub window: usize,
}

/// `cam`'s intrinsics at camera-to-world pose `c2w`.
pub fn camera_at(cam: &Camera, c2w: &Pose) -> Camera {
    Camera {
        world_to_camera: c2w.inverse(),
        ..*cam
    }
}

fn median(mut v: Vec<f32>) -> f32 {
    if v.is_empty() {
        return 0.0;
    }
    let m = v.len() / 2;
    let (_, x, _) = v.select_nth_unstable_by(m, f32::total_cmp);
    *x
}

/// The camera-frame point of pixel (u, v) at z-depth `z`.
fn unproject(cam: &Camera, u: usize, v: usize, z: f64) -> Vector3<f64> {
    cam.unproject(u as f64, v as f64, z)
}

/// Adds Gaussians where the map misses the keyframe (see the module notes); returns how many.
pub fn densify(
    map: &mut GaussianMap,
    anchor: u32,
    kf: &Keyframe,
    render: Option<&RenderOutput>,
    cam: &Camera,
    p: &MapParams,
) -> usize {
    let np = kf.depth.len();
    let valid = |i: usize| kf.depth[i].is_finite() && kf.depth[i] > 0.0;
    let mask: Vec<bool> = match render {
        None => (0..np).map(valid).collect(),
        Some(r) => {
            let expected = |i: usize| r.depth[i] / r.alpha[i].max(1e-6);
            let errors: Vec<f32> = (0..np)
                .filter(|&i| valid(i) && r.alpha[i] >= p.densify_alpha)
                .map(|i| (expected(i) - kf.depth[i]).abs())
                .collect();
            let thr = p
                .densify_depth_error
                .max(p.densify_depth_median * median(errors));
            (0..np)
                .map(|i| {
                    valid(i) && (r.alpha[i] < p.densify_alpha || expected(i) - kf.depth[i] > thr)
                })
                .collect()
        }
    };
    let w = cam.width as usize;
    let stride = p.densify_stride.max(1) as usize;
    let logit = (p.new_opacity / (1.0 - p.new_opacity)).ln();
    let before = map.gaussians.len();
    let candidates: Vec<usize> = mask
        .iter()
        .enumerate()
        .filter(|&(i, m)| *m && (i % w).is_multiple_of(stride) && (i / w).is_multiple_of(stride))
        .map(|(i, _)| i)
        .collect();
    for i in within_room(candidates, p.room(before)) {
        let (u, v) = (i % w, i / w);
        let z = f64::from(kf.depth[i]);
        let pw = kf.c2w * Point3::from(unproject(cam, u, v, z));
        let s = (z / cam.fx.min(cam.fy) * stride as f64 * f64::from(p.init_scale)).ln() as f32;
        map.gaussians.push(
            [pw.x as f32, pw.y as f32, pw.z as f32],
            [s; 3],
            [1.0, 0.0, 0.0, 0.0],
            logit,
            kf.rgb[i],
        );
    }
    let added = map.gaussians.len() - before;
    map.anchors.extend(std::iter::repeat_n(anchor, added));
    added
}

/// Detail densification (the final refinement's): one new Gaussian, anchored to `anchor`, on
/// each pixel of keyframe `kf` with measured depth where `render` (the map at the keyframe's
/// pose) is off the keyframe's colour by more than `detail_error` and no Gaussian centre
/// projects within 5 % of the measured depth (the map already spends a Gaussian there). It sits
/// at the measured depth with the pixel's colour, opacity `new_opacity` and σ `detail_scale`
/// pixel footprints across the surface, `detail_flatten` times that along the normal estimated from
/// the neighbouring depths (isotropic where they are missing or disagree). Returns how many.
///
/// The mapping back-projects every `densify_stride`-th pixel, so where a texture varies from
/// pixel to pixel the map can only blur it: room0's noise-textured walls cost SSIM there while
/// PSNR is already high. This adds the missing samples where, and only where, the error shows.
///
/// Measured on room0 (300×170, 200 frames, 40 keyframes, EAA; the same run's map before its
/// final refinement, 16.5k Gaussians, refined with one detail round at the start of epoch 1 of
/// 10): without the round 30.98 dB / SSIM 0.847; error 0.04, isotropic σ 0.5 px: +70k Gaussians,
/// 34.16 dB / 0.898; flattened to 0.2: 34.38 / 0.900; error 0.03: +80k, 34.44 / 0.901; σ 0.35 px
/// (the defaults): +77k, 34.45 / 0.902; with `detail_ssim` 0.8 as well: +95k, 34.48 / 0.902 (off
/// by default). At ¼ resolution the many small Gaussians cost 1.8 dB (31.79 → 30.01).
pub fn densify_detail(
    map: &mut GaussianMap,
    anchor: u32,
    kf: &Keyframe,
    render: &RenderOutput,
    cam: &Camera,
    p: &MapParams,
) -> usize {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let np = w * h;
    if kf.depth.len() != np || render.rgb.len() != np {
        return 0;
    }
    let z_at = |u: usize, v: usize| {
        let z = kf.depth[v * w + u];
        (z.is_finite() && z > 0.0).then_some(f64::from(z))
    };
    let back = |u: usize, v: usize, z: f64| unproject(cam, u, v, z);
    // Pixels some Gaussian centre already lands on, near the measured surface.
    let w2c = kf.c2w.inverse();
    let mut taken = vec![false; np];
    for m in &map.gaussians.means {
        let q = w2c * Point3::new(f64::from(m[0]), f64::from(m[1]), f64::from(m[2]));
        if q.z <= 0.0 {
            continue;
        }
        let (x, y) = (
            (cam.fx * q.x / q.z + cam.cx).round(),
            (cam.fy * q.y / q.z + cam.cy).round(),
        );
        if x < 0.0 || y < 0.0 || x >= w as f64 || y >= h as f64 {
            continue;
        }
        let (u, v) = (x as usize, y as usize);
        if z_at(u, v).is_some_and(|z| (q.z - z).abs() < 0.05 * z) {
            taken[v * w + u] = true;
        }
    }
    let local = (p.detail_ssim > 0.0 && w >= 11 && h >= 11)
        .then(|| loss::ssim_map(&render.rgb, &kf.rgb, w, h));
    let logit = (p.new_opacity / (1.0 - p.new_opacity)).ln();
    let rot = kf.c2w.rotation;
    let before = map.gaussians.len();
    // The pixels that ask for a Gaussian, with their measured depth.
    let wanted: Vec<(usize, f64)> = (0..np)
        .filter_map(|i| {
            let err = (0..3)
                .map(|c| (render.rgb[i][c] - kf.rgb[i][c]).abs())
                .sum::<f32>()
                / 3.0;
            let faint = local
                .as_ref()
                .is_some_and(|m| m[i] < f64::from(p.detail_ssim));
            let z = z_at(i % w, i / w)?;
            (!taken[i] && (err > p.detail_error || faint)).then_some((i, z))
        })
        .collect();
    for (i, z) in within_room(wanted, p.room(before)) {
        let (u, v) = (i % w, i / w);
        let pc = back(u, v, z);
        let pw = kf.c2w * Point3::from(pc);
        let s = z / cam.fx.min(cam.fy) * f64::from(p.detail_scale);
        let mut scales = [s.ln() as f32; 3];
        let mut q = [1.0f32, 0.0, 0.0, 0.0];
        if p.detail_flatten != 1.0 && u > 0 && v > 0 && u + 1 < w && v + 1 < h {
            let near = |a: Option<f64>| a.filter(|za| (za - z).abs() < 0.05 * z);
            if let (Some(zl), Some(zr), Some(zu), Some(zd)) = (
                near(z_at(u - 1, v)),
                near(z_at(u + 1, v)),
                near(z_at(u, v - 1)),
                near(z_at(u, v + 1)),
            ) {
                let dx = back(u + 1, v, zr) - back(u - 1, v, zl);
                let dy = back(u, v + 1, zd) - back(u, v - 1, zu);
                let n = rot * dx.cross(&dy);
                // The normal's sign does not matter; nalgebra finds no rotation onto −z.
                if let Some(r) = UnitQuaternion::rotation_between(&Vector3::z(), &n)
                    .or_else(|| UnitQuaternion::rotation_between(&Vector3::z(), &-n))
                {
                    scales[2] = (s * f64::from(p.detail_flatten)).ln() as f32;
                    q = [r.w as f32, r.i as f32, r.j as f32, r.k as f32];
                }
            }
        }
        map.gaussians.push(
            [pw.x as f32, pw.y as f32, pw.z as f32],
            scales,
            q,
            logit,
            kf.rgb[i],
        );
    }
    let added = map.gaussians.len() - before;
    map.anchors.extend(std::iter::repeat_n(anchor, added));
    added
}

/// Removes transparent, huge or broken Gaussians; returns how many.
pub fn prune(map: &mut GaussianMap, p: &MapParams) -> usize {
    let g = &map.gaussians;
    let logit_min = (p.prune_opacity / (1.0 - p.prune_opacity)).ln();
    let ls_max = p.prune_max_scale.ln();
    let keep: Vec<bool> = (0..g.len())
        .map(|i| {
            let finite = g.means[i].iter().all(|v| v.is_finite())
                && g.log_scales[i].iter().all(|v| v.is_finite())
                && g.rotations[i].iter().all(|v| v.is_finite())
                && g.opacity_logits[i].is_finite();
            finite
                && g.opacity_logits[i] >= logit_min
                && g.log_scales[i].iter().all(|v| *v <= ls_max)
        })
        .collect();
    let removed = keep.iter().filter(|k| !**k).count();
    if removed > 0 {
        map.gaussians.retain(&keep);
        map.anchors = map
            .anchors
            .iter()
            .zip(&keep)
            .filter(|(_, k)| **k)
            .map(|(a, _)| *a)
            .collect();
    }
    removed
}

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
                b.depth[(y.round() as usize).min(h - 1) * w + (x.round() as usize).min(w - 1)],
            );
            if zb > 0.0 && (zb - q.z).abs() < (0.1 * q.z).max(0.05) {
                hit += 1;
            }
        }
    }
    if n == 0 { 0.0 } else { hit as f64 / n as f64 }
}

/// The mapping loss of one keyframe view and its upstream gradients.
pub fn mapping_loss(out: &RenderOutput, kf: &Keyframe, p: &MapParams) -> Upstream {
    let (w, h) = (out.width as usize, out.height as usize);
    let (l1, g1) = loss::l1_rgb(&out.rgb, &kf.rgb, None);
    let ls = p.ssim_weight;
    let (mut total, mut d_rgb) = ((1.0 - ls) * l1, g1);
    for g in &mut d_rgb {
        for c in g.iter_mut() {
            *c *= (1.0 - ls) as f32;
        }
    }
    if ls > 0.0 && w >= 11 && h >= 11 {
        let (s, gs) = loss::ssim(&out.rgb, &kf.rgb, w, h);
        total += ls * s;
        for (g, s) in d_rgb.iter_mut().zip(&gs) {
            for c in 0..3 {
                g[c] += (ls as f32) * s[c];
            }
        }
    }
    let (ld, gd, ga) = loss::l1_expected_depth(&out.depth, &out.alpha, &kf.depth, 0.5);
    total += p.depth_weight * ld;
    let mut d_depth: Vec<f32> = gd.iter().map(|v| v * p.depth_weight as f32).collect();
    let mut d_alpha: Vec<f32> = ga.iter().map(|v| v * p.depth_weight as f32).collect();
    // Coverage: where the sensor saw a surface, the map should be opaque.
    if p.coverage_weight > 0.0 {
        let valid: Vec<usize> = (0..kf.depth.len()).filter(|&i| kf.depth[i] > 0.0).collect();
        let s = 1.0 / valid.len().max(1) as f64;
        for &i in &valid {
            total += p.coverage_weight * s * f64::from(1.0 - out.alpha[i]).max(0.0);
            d_alpha[i] -= (p.coverage_weight * s) as f32;
        }
    }
    if p.frequency_weight > 0.0 {
        let (lf, gf) = loss::frequency_depth(&out.depth, &kf.depth, w, h, &Default::default());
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
/// - At the starts of epochs 1, 3, … (`refine_detail_rounds` of them) every keyframe in turn is
///   rendered and [`densify_detail`]ed, each seeing the previous ones' additions. The new
///   Gaussians' Adam moments start at zero under the shared step count, so their first steps
///   are larger than the rate (up to about 6× for the first tens of steps), as in 3DGS.
///
/// Measured on room0 (300×170, 200 frames, 40 keyframes, 16.5k Gaussians, EAA): PSNR 29.14 →
/// 30.68 dB with 10 steps per keyframe at constant rates, 30.98 dB with the decay to 0.1, and
/// 30.39 dB with 25 steps per keyframe at constant rates (the late steps only add noise). A
/// 3DGS-style split of the half of the Gaussians with the largest mean gradients, twice during
/// the pass (16.5k → 37k Gaussians), lowered it to 29.94 dB and doubled the depth error: the
/// halves of a still isotropic Gaussian are offset along the surface normal too, and 130 steps
/// do not pull them back, so it is not done.
#[allow(clippy::too_many_arguments)]
pub fn refine(
    engine: &Engine,
    map: &mut GaussianMap,
    keyframes: &mut [Keyframe],
    cam: &Camera,
    raster: &RasterParams,
    p: &MapParams,
    iterations: usize,
    mut progress: impl FnMut(usize, f64),
) -> Result<RefineReport, GpuRasterError> {
    let mut report = RefineReport {
        steps: iterations,
        ..Default::default()
    };
    if keyframes.is_empty() || iterations == 0 {
        return Ok(report);
    }
    let n = keyframes.len();
    let mut rng = Lcg(0x9e37_79b9_7f4a_7c15);
    let mut order: Vec<usize> = Vec::with_capacity(iterations);
    while order.len() < iterations {
        let mut epoch: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            epoch.swap(i, (rng.next() % (i as u64 + 1)) as usize);
        }
        order.extend(epoch);
    }
    let base = learning_rates(p);
    let mut adam = GaussianAdam::new(&map.gaussians, base);
    let [lr_t, lr_r] = p.refine_pose_lr;
    let mut pose_adam: Vec<PoseAdam> = (0..n).map(|_| PoseAdam::new(lr_t, lr_r)).collect();
    for it in 0..iterations {
        if it % n == 0 && (it / n) % 2 == 1 && (it / n) / 2 < p.refine_detail_rounds {
            for (k, kf) in keyframes.iter().enumerate() {
                let out = engine.render(&map.gaussians, &camera_at(cam, &kf.c2w), raster)?;
                report.detail_added += densify_detail(map, k as u32, kf, &out, cam, p);
            }
            adam.grow(&map.gaussians);
        }
        let f = p.refine_lr_decay.powf(it as f32 / iterations as f32);
        adam.lr = base.scaled(f);
        let k = order[it];
        let (l, d_pose) = view_step(engine, map, &mut adam, &keyframes[k], cam, raster, p)?;
        if k > 0 && (lr_t > 0.0 || lr_r > 0.0) {
            // The backward pass's ∂L/∂ξ is for T_cw ← exp(ξ) T_cw.
            pose_adam[k].lr = [lr_t * f, lr_r * f];
            let xi = pose_adam[k].step(&d_pose);
            let step = crate::track::left_step(&nalgebra::Vector6::from(xi));
            keyframes[k].c2w = (step * keyframes[k].c2w.inverse()).inverse();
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

/// One Adam step of the Gaussians on the mapping loss of view `kf`; returns the loss and its
/// gradient with respect to the view's pose (a left perturbation of world-to-camera).
fn view_step(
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

/// A small seeded generator (PCG-style LCG, upper bits), so refinement runs repeat exactly.
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        self.0 >> 33
    }
}

fn learning_rates(p: &MapParams) -> LearningRates {
    LearningRates {
        means: p.lr_means,
        log_scales: p.lr_log_scales,
        rotations: p.lr_rotations,
        opacity: p.lr_opacity,
        color: p.lr_color,
    }
}

/// Moves every Gaussian with its anchor keyframe: the keyframe's pose went from `old[a]` to
/// `new[a]`, so its Gaussians move by new[a] · old[a]⁻¹ (means and orientations).
pub fn apply_corrections(map: &mut GaussianMap, old: &[Pose], new: &[Pose]) {
    let deltas: Vec<Pose> = old.iter().zip(new).map(|(o, n)| n * o.inverse()).collect();
    for (i, &a) in map.anchors.iter().enumerate() {
        let Some(d) = deltas.get(a as usize) else {
            continue;
        };
        if d.translation.vector.norm() == 0.0 && d.rotation.angle() == 0.0 {
            continue;
        }
        let m = map.gaussians.means[i];
        let q = d * Point3::new(f64::from(m[0]), f64::from(m[1]), f64::from(m[2]));
        map.gaussians.means[i] = [q.x as f32, q.y as f32, q.z as f32];
        let r = map.gaussians.rotations[i];
        let qr = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            f64::from(r[0]),
            f64::from(r[1]),
            f64::from(r[2]),
            f64::from(r[3]),
        ));
        let qn = d.rotation * qr;
        map.gaussians.rotations[i] = [qn.w as f32, qn.i as f32, qn.j as f32, qn.k as f32];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> Camera {
        Camera {
            width: 40,
            height: 30,
            fx: 40.0,
            fy: 40.0,
            cx: 20.0,
            cy: 15.0,
            world_to_camera: Pose::identity(),
        }
    }

    /// A grid of small Gaussians on the plane z = 2 with a checkered colour.
    fn wall(n: usize, jitter: f32) -> GaussianMap {
        let mut g = Gaussians::default();
        for i in 0..n {
            for j in 0..n {
                let (x, y) = (
                    (i as f32 / (n - 1) as f32 - 0.5) * 2.4,
                    (j as f32 / (n - 1) as f32 - 0.5) * 1.8,
                );
                let c = if (i + j) % 2 == 0 { 0.9 } else { 0.1 };
                g.push(
                    [x, y, 2.0],
                    [(0.06f32).ln(); 3],
                    [1.0, 0.0, 0.0, 0.0],
                    2.0,
                    [c, (c + jitter).min(1.0), 1.0 - c],
                );
            }
        }
        let anchors = (0..g.len() as u32).map(|i| i % 3).collect();
        GaussianMap {
            gaussians: g,
            anchors,
        }
    }

    /// Keyframes of `truth` rendered from cameras at x = `xs` (identity rotation), with the
    /// rendered expected depth as their measurement.
    fn views_along_x(
        truth: &GaussianMap,
        xs: &[f64],
        cam: &Camera,
        raster: &RasterParams,
    ) -> Vec<Keyframe> {
        xs.iter()
            .enumerate()
            .map(|(k, &x)| {
                let c2w = Pose::from_parts(
                    nalgebra::Translation3::new(x, 0.0, 0.0),
                    UnitQuaternion::identity(),
                );
                let out = Engine::Cpu
                    .render(&truth.gaussians, &camera_at(cam, &c2w), raster)
                    .unwrap();
                let depth = (0..out.alpha.len())
                    .map(|i| out.depth[i] / out.alpha[i].max(1e-6))
                    .collect();
                Keyframe {
                    frame: k,
                    c2w,
                    rgb: out.rgb,
                    depth,
                }
            })
            .collect()
    }

    #[test]
    fn refinement_lowers_the_loss_and_repeats_exactly() {
        let cam = camera();
        let raster = RasterParams::default();
        let truth = wall(9, 0.0);
        let views = views_along_x(&truth, &[-0.1, 0.1], &cam, &raster);
        let p = MapParams {
            refine_pose_lr: [0.0; 2],
            ..MapParams::default()
        };
        let loss_of = |m: &GaussianMap| -> f64 {
            views
                .iter()
                .map(|kf| {
                    let out = Engine::Cpu
                        .render(&m.gaussians, &camera_at(&cam, &kf.c2w), &raster)
                        .unwrap();
                    loss::l1_rgb(&out.rgb, &kf.rgb, None).0
                })
                .sum()
        };
        let start = wall(9, 0.08);
        let run = || {
            let mut m = start.clone();
            let mut trace = Vec::new();
            let mut kfs = views.clone();
            let r = refine(
                &Engine::Cpu,
                &mut m,
                &mut kfs,
                &cam,
                &raster,
                &p,
                100,
                |i, l| trace.push((i, l)),
            )
            .unwrap();
            assert_eq!(trace.len(), 100);
            assert_eq!(kfs, views, "poses fixed at zero rates");
            (m, r)
        };
        let (a, ra) = run();
        let (b, rb) = run();
        assert_eq!(a, b, "seeded: two refinements agree exactly");
        assert_eq!(ra, rb);
        assert_eq!(
            a.gaussians.len(),
            start.gaussians.len() + ra.detail_added - ra.pruned
        );
        assert_eq!(a.anchors.len(), a.gaussians.len());
        let (l0, l1) = (loss_of(&start), loss_of(&a));
        println!("colour L1 {l0:.4} -> {l1:.4}");
        assert!(l1 < 0.5 * l0, "colour L1 {l0:.4} -> {l1:.4}");
    }

    #[test]
    fn refinement_with_poses_pulls_a_displaced_keyframe_back() {
        let cam = camera();
        let raster = RasterParams::default();
        // A checkered wall at 2 m and a smaller one at 1 m: parallax, so that a sideways shift
        // of the camera is not a turn.
        let mut truth = wall(9, 0.0);
        let near = wall(5, 0.3);
        for (i, m) in near.gaussians.means.iter().enumerate() {
            truth.gaussians.push(
                [0.25 * m[0], 0.25 * m[1], 1.0],
                [(0.02f32).ln(); 3],
                [1.0, 0.0, 0.0, 0.0],
                3.0,
                [0.2, 0.8 * (i % 2) as f32, 0.5],
            );
        }
        truth.anchors.resize(truth.gaussians.len(), 0);
        let at = |x: f64| {
            Pose::from_parts(
                nalgebra::Translation3::new(x, 0.0, 0.0),
                UnitQuaternion::identity(),
            )
        };
        let mut views = views_along_x(&truth, &[-0.1, 0.1, 0.0], &cam, &raster);
        // Keyframe 1 estimated 1 cm off; the map is the truth.
        views[1].c2w = at(0.11);
        let p = MapParams {
            refine_pose_lr: [2e-3, 2e-3],
            refine_detail_rounds: 0,
            ..MapParams::default()
        };
        let mut m = truth.clone();
        refine(
            &Engine::Cpu,
            &mut m,
            &mut views,
            &cam,
            &raster,
            &p,
            150,
            |_, _| {},
        )
        .unwrap();
        let err = (views[1].c2w.translation.vector - at(0.1).translation.vector).norm();
        println!("keyframe 1: 10 mm -> {:.2} mm", 1000.0 * err);
        assert!(err < 0.004, "{:.2} mm", 1000.0 * err);
        assert_eq!(views[0].c2w, at(-0.1), "keyframe 0 holds the gauge");
    }

    #[test]
    fn detail_densification_fills_the_blurred_texture_once() {
        let cam = camera();
        let raster = RasterParams::default();
        // The truth: a fine checker of one-pixel Gaussians; the map: the same wall, coarse.
        let truth = wall(21, 0.0);
        let c2w = Pose::identity();
        let out = Engine::Cpu
            .render(&truth.gaussians, &camera_at(&cam, &c2w), &raster)
            .unwrap();
        let depth: Vec<f32> = (0..out.alpha.len())
            .map(|i| {
                if out.alpha[i] > 0.5 {
                    out.depth[i] / out.alpha[i]
                } else {
                    0.0
                }
            })
            .collect();
        let kf = Keyframe {
            frame: 0,
            c2w,
            rgb: out.rgb,
            depth,
        };
        // The map: the wall at half the sampling, blurred to its mean colour.
        let mut coarse = wall(11, 0.0);
        for l in &mut coarse.gaussians.log_scales {
            *l = [(0.12f32).ln(); 3];
        }
        coarse.gaussians.sh.fill(0.0);
        let p = MapParams {
            detail_flatten: 0.1,
            detail_scale: 0.5,
            detail_error: 0.04,
            ..MapParams::default()
        };
        let render = |m: &GaussianMap| {
            Engine::Cpu
                .render(&m.gaussians, &camera_at(&cam, &kf.c2w), &raster)
                .unwrap()
        };
        let before = render(&coarse);
        let mut m = coarse.clone();
        let added = densify_detail(&mut m, 5, &kf, &before, &cam, &p);
        let n0 = coarse.gaussians.len();
        assert!(added > 300, "{added} added");
        assert_eq!(m.gaussians.len(), n0 + added);
        assert_eq!(m.anchors.len(), m.gaussians.len());
        assert!(m.anchors[n0..].iter().all(|&a| a == 5));
        // Every new Gaussian sits on the wall (z = 2), its normal on the z axis; all but those
        // on the image border (no neighbouring depths) are flattened along it.
        let mut flat = 0;
        for i in n0..m.gaussians.len() {
            assert!((m.gaussians.means[i][2] - 2.0).abs() < 1e-3);
            let q = m.gaussians.rotations[i];
            let r = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                f64::from(q[0]),
                f64::from(q[1]),
                f64::from(q[2]),
                f64::from(q[3]),
            ));
            assert!((r * Vector3::z()).z.abs() > 0.999);
            let s = m.gaussians.log_scales[i];
            if (s[2] - s[0] - (0.1f32).ln()).abs() < 1e-4 {
                flat += 1;
            } else {
                assert_eq!(s[2], s[0]);
            }
        }
        assert!(flat + 2 * (40 + 30) >= added, "{flat} of {added} flattened");
        // A second round finds the pixels taken.
        let again = densify_detail(&mut m, 5, &kf, &before, &cam, &p);
        assert!(
            again * 10 < added,
            "second round added {again} after {added}"
        );
        // What it is for: the same refinement reaches a lower error with the detail round.
        let refined = |rounds: usize| {
            let mut m = coarse.clone();
            let q = MapParams {
                refine_detail_rounds: rounds,
                ..p.clone()
            };
            let mut kfs = vec![kf.clone()];
            let r = refine(
                &Engine::Cpu,
                &mut m,
                &mut kfs,
                &cam,
                &raster,
                &q,
                40,
                |_, _| {},
            )
            .unwrap();
            (
                loss::l1_rgb(&render(&m).rgb, &kf.rgb, None).0,
                r.detail_added,
            )
        };
        let ((plain, n_plain), (detail, n_detail)) = (refined(0), refined(1));
        println!(
            "colour L1 after 40 steps: {plain:.4} without, {detail:.4} with {n_detail} detail Gaussians"
        );
        assert_eq!(n_plain, 0);
        assert!(n_detail > 300);
        assert!(detail < 0.7 * plain, "{plain:.4} without, {detail:.4} with");
    }
}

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
//! - **Final refinement** ([`refine()`], when the run ends): Adam over all keyframes, with
//!   `refine_detail_rounds` rounds of detail densification ([`densify_detail`]: one Gaussian per
//!   pixel where the colour is still off and no Gaussian lies on that pixel's surface).
//!
//! One module per step (densify, detail, prune, covisibility, objective, window, refine,
//! anchors) and the keyframe store (`store`: poses always, images bounded), re-exported here.

mod anchors;
mod covisibility;
mod densify;
mod detail;
mod objective;
mod prune;
mod refine;
mod store;
mod window;

pub use anchors::apply_corrections;
pub use covisibility::overlap;
pub use densify::densify;
pub use detail::densify_detail;
pub use objective::mapping_loss;
pub use prune::prune;
pub use refine::downsampled;
pub use refine::{MapError, RefineReport, refine};
pub use store::{ImageSource, ImagesError, KeyframeImages, KeyframeStore};
pub use window::optimize_window;

use crate::gaussians::Gaussians;
use crate::lie::Pose;
use crate::raster::Camera;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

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
    /// Adam learning rates: means. Larger than SplaTAM's (means 1e-4, log-scales 1e-3,
    /// rotations 1e-3, opacity 0.05, colour 2.5e-3), which are tuned for hundreds of steps per
    /// frame; with 20 steps per keyframe these reach 1.3 dB more on room0 after the first
    /// keyframe.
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
    /// frame follows its keyframe); `[0, 0]`: poses fixed. 5e-4 moves room0's keyframes by a
    /// few millimetres and lowers both the trajectory error and the photometric error.
    pub refine_pose_lr: [f32; 2],
    /// Final refinement: every `refine_coarse_every`-th step (0: none, the default) is followed
    /// by one more on the same keyframe at 1/`refine_coarse_factor` resolution
    /// ([`downsampled`]: each block of pixels averaged, as a render at that scale sees it), so
    /// that the many small detail Gaussians also composite right where several share a pixel.
    /// It trades full-resolution fidelity for coarse: room0 s1, 40 frames at 300x170, every 2nd
    /// step: PSNR x1 34.61 -> 34.22 dB, x1/2 33.50 -> 33.61, x1/4 32.10 -> 32.93, depth L1 at
    /// x1/4 1.45 -> 1.26 cm (160x91: x1 33.68 -> 33.39, x1/4 32.01 -> 32.37 with every 4th
    /// step taken at x1/4 instead); hence off.
    pub refine_coarse_every: usize,
    /// See `refine_coarse_every` (≥ 2).
    pub refine_coarse_factor: u32,
    /// Detail densification rounds in the final refinement ([`densify_detail`] over every
    /// keyframe), at the starts of its epochs `refine_detail_start`, then every second one
    /// (0: none).
    pub refine_detail_rounds: usize,
    /// The refinement epoch of the first detail round (default 1). The epochs before it run on
    /// the map without the detail Gaussians, which cost several times more per step.
    pub refine_detail_start: usize,
    /// Detail densification: new Gaussians where the render's colour is off by more than this
    /// (mean absolute error over the channels, linear RGB).
    pub detail_error: f32,
    /// ... or where the local SSIM (11×11 window, [`crate::loss::ssim_map`]) is below this: a faint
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
    /// The keyframe images' bound (0: none): the images (16 bytes per pixel) of at most this
    /// many keyframes stay in memory, the least recently used others read again from the
    /// sequence when needed ([`KeyframeStore`]). The run's results do not change; each read
    /// costs a decode of the frame's files (the covisibility checks read every keyframe's).
    pub max_keyframe_images: usize,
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
            refine_coarse_every: 0,
            refine_coarse_factor: 4,
            refine_detail_rounds: 1,
            refine_detail_start: 1,
            detail_error: 0.03,
            detail_ssim: 0.0,
            detail_scale: 0.35,
            detail_flatten: 0.2,
            max_gaussians: 0,
            max_keyframe_images: 0,
        }
    }
}

/// A keyframe: its frame, its current pose estimate and its observation (shared with the
/// [`KeyframeStore`] that holds it).
#[derive(Debug, Clone, PartialEq)]
pub struct Keyframe {
    /// Frame index in the sequence.
    pub frame: usize,
    /// Camera-to-world estimate.
    pub c2w: Pose,
    /// Colour and depth.
    pub images: Arc<KeyframeImages>,
}

impl Keyframe {
    /// A keyframe of frame `frame` at `c2w` observing `rgb` (linear) and `depth` (metres, ≤ 0
    /// invalid).
    pub fn new(frame: usize, c2w: Pose, rgb: Vec<[f32; 3]>, depth: Vec<f32>) -> Self {
        Self {
            frame,
            c2w,
            images: Arc::new(KeyframeImages { rgb, depth }),
        }
    }

    /// Linear RGB.
    pub fn rgb(&self) -> &[[f32; 3]] {
        &self.images.rgb
    }

    /// Depth, metres (≤ 0: invalid).
    pub fn depth(&self) -> &[f32] {
        &self.images.depth
    }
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

/// The camera-frame point of pixel (u, v) at z-depth `z`.
fn unproject(cam: &Camera, u: usize, v: usize, z: f64) -> Vector3<f64> {
    cam.unproject(u as f64, v as f64, z)
}

#[cfg(test)]
pub(crate) mod tests;

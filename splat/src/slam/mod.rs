//! The RGB-D Gaussian-splatting SLAM pipeline: tracking ([`crate::track`]) of every frame,
//! mapping ([`crate::map`]) at keyframes, and the keyframe pose graph optimised by SA-PGO
//! ([`crate::spectral::sa_pgo`]) behind its Fiedler-value connectivity check when a loop closes.
//!
//! Frame by frame ([`Slam::process`]):
//! 1. frame 0 defines the SLAM frame (its camera-to-world pose is the identity), becomes keyframe
//!    0, and the map starts from its back-projected depth;
//! 2. every later frame starts from the constant-velocity prediction and is tracked against the
//!    map; a frame with too little valid depth keeps the prediction, one with too little map in
//!    view keeps the last pose, and the log says so (documented fallback: neither is tracked
//!    nor mapped);
//! 3. a frame becomes a keyframe every `keyframe_every` frames, or earlier when its covisibility
//!    with the last keyframe falls below `keyframe_min_overlap`; keyframes densify, optimise a
//!    window and prune the map;
//! 4. back end: consecutive keyframes are joined by odometry edges; an older keyframe close in
//!    pose and covisible with the new one (at least `loop_min_gap` keyframes back) is a loop
//!    candidate, verified by render-and-compare: the new keyframe's observation is tracked
//!    against the old map only (the Gaussians anchored up to `submap_lead` keyframes after the
//!    old keyframe). A verified loop triggers SA-PGO on the keyframe graph (Fiedler check,
//!    spectral weights); the corrected keyframe poses move their anchored Gaussians and the
//!    frames attached to them;
//! 5. when the sequence ends, [`Slam::refine`] optimises the map over all keyframes, with
//!    detail densification and (by default) the keyframe poses, which carry their frames.
//!
//! Determinism: the rasterizer's reductions have a fixed order and nothing here is random, so one
//! machine gives identical results run after run, and a run resumed from a checkpoint
//! ([`Checkpoint`]) ends where the uninterrupted run ends.
//!
//! Modules: `config` (the parameters), `frontend` (steps 1–3), `backend` (step 4), `external`
//! (outside fixes on keyframes and frames), `checkpoint` (saving and resuming); the state is
//! private to them, read through [`Slam`]'s accessors.

mod backend;
mod checkpoint;
mod config;
mod external;
mod frontend;
#[cfg(test)]
mod tests;

pub use checkpoint::Checkpoint;
pub use config::{BackendParams, SlamConfig};
pub use external::{KeyframePlane, KeyframePrior};

use crate::engine::Engine;
use crate::lie::Pose;
use crate::map::{self, GaussianMap, ImageSource, Keyframe, KeyframeStore};
use crate::pgo::PgoError;
use crate::raster::gpu::GpuRasterError;
use crate::raster::{Camera, RasterParams};
use crate::track;
use nalgebra::{Point3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Errors of the pipeline.
#[derive(Debug, thiserror::Error)]
pub enum SlamError {
    /// Bad configuration.
    #[error("configuration: {0}")]
    Config(String),
    /// Bad input frame.
    #[error("frame {frame}: {message}")]
    Frame {
        /// Frame index.
        frame: usize,
        /// What is wrong.
        message: String,
    },
    /// The renderer failed.
    #[error(transparent)]
    Render(#[from] GpuRasterError),
    /// The keyframe pose graph could not be built or optimised (a failure of the back end
    /// while running, not of the configuration).
    #[error("{stage}: {error}")]
    PoseGraph {
        /// What failed: `pose graph` (building it) or `SA-PGO` (optimising it).
        stage: &'static str,
        /// The pose graph's error.
        error: PgoError,
    },
    /// A checkpoint could not be used.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// A keyframe's images could not be read again (a bounded keyframe store).
    #[error(transparent)]
    Images(#[from] map::ImagesError),
}

impl From<map::MapError> for SlamError {
    fn from(e: map::MapError) -> Self {
        match e {
            map::MapError::Render(e) => Self::Render(e),
            map::MapError::Images(e) => Self::Images(e),
        }
    }
}

/// What happened to one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameLog {
    /// Frame index.
    pub frame: usize,
    /// Whether it became a keyframe.
    pub keyframe: bool,
    /// Tracking renders.
    pub track_iterations: usize,
    /// Mean robust cost before (coarsest level) and after (full resolution) tracking.
    pub track_cost: [f64; 2],
    /// Per pyramid level, coarsest first: [cost at start, cost at end, renders].
    pub track_levels: Vec<[f64; 3]>,
    /// Fraction of the image used by tracking.
    pub track_valid: f64,
    /// Whether tracking converged.
    pub converged: bool,
    /// Tracking's conditioning at the last step: the smallest eigenvalue of the scaled normal
    /// matrix over its largest (`track::TrackResult::conditioning`).
    #[serde(default)]
    pub track_conditioning: f64,
    /// Directions the last tracking step held at the prediction (`track.degenerate_ratio`).
    #[serde(default)]
    pub track_held_directions: usize,
    /// Tracking time, ms.
    pub track_ms: f64,
    /// Mapping time (keyframes), ms.
    pub map_ms: f64,
    /// Back-end time (keyframes that ran it), ms.
    pub backend_ms: f64,
    /// Gaussians after the frame.
    pub gaussians: usize,
    /// Mapping report (keyframes).
    pub mapping: Option<map::MapReport>,
    /// Fallbacks and back-end decisions.
    pub notes: Vec<String>,
    /// Whether tracking produced the pose (false: the pose was held or predicted).
    #[serde(default)]
    pub tracked: bool,
    /// Tracked, but with a final cost per used pixel far above the recent frames' (see
    /// `poor_track_factor`) or less than `poor_track_valid` of the image used: the pose is
    /// suspect and the frame is not mapped.
    #[serde(default)]
    pub poor: bool,
    /// Mean robust cost per used pixel at the final pose (tracked frames).
    #[serde(default)]
    pub track_cost_used: f64,
    /// Whether an outside estimate set the pose after tracking ([`Slam::hold_last_frame`]:
    /// the fused run's radio fix).
    #[serde(default)]
    pub held: bool,
}

impl FrameLog {
    /// Whether tracking fixed the frame's pose: tracked, not poor, not held by an outside fix.
    pub fn fixed_by_tracking(&self) -> bool {
        self.tracked && !self.poor && !self.held
    }
}

/// A correction of a frame's tracked pose before it is kept (and, for a keyframe, mapped)
/// ([`Slam::process_corrected`]): (tracked camera-to-world pose, depth) → the corrected pose,
/// or None to keep it.
pub type KeyframeCorrection<'a> = dyn FnMut(&Pose, &[f32]) -> Option<Pose> + 'a;

/// A pose-graph edge kept across back-end runs (keyframe indices).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Edge {
    /// From keyframe.
    pub from: usize,
    /// To keyframe.
    pub to: usize,
    /// Measured T_from⁻¹ T_to as [tx, ty, tz, qx, qy, qz, qw].
    pub measurement: [f64; 7],
    /// Loop (true) or odometry (false).
    pub is_loop: bool,
}

/// A pose as [tx, ty, tz, qx, qy, qz, qw].
pub fn pose_to_array(p: &Pose) -> [f64; 7] {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    [t.x, t.y, t.z, q.i, q.j, q.k, q.w]
}

/// The inverse of [`pose_to_array`], bit for bit (a quaternion already of unit norm is not
/// renormalised, so a checkpointed pose comes back identical).
pub fn pose_from_array(a: &[f64; 7]) -> Pose {
    let q = Quaternion::new(a[6], a[3], a[4], a[5]);
    let q = if (q.norm() - 1.0).abs() < 1e-12 {
        UnitQuaternion::new_unchecked(q)
    } else {
        UnitQuaternion::new_normalize(q)
    };
    Pose::from_parts(Translation3::new(a[0], a[1], a[2]), q)
}

/// Sets every invalid depth (non-finite or not positive) to 0, the one invalid value a frame's
/// depth keeps inside the pipeline.
fn zero_invalid_depth(depth: &mut [f32]) {
    for z in depth {
        if !crate::track::valid_depth(*z) {
            *z = 0.0;
        }
    }
}

/// An image source whose images are checked for the camera's size and whose invalid depth
/// (non-finite or not positive) reads 0, as [`Slam::process`] keeps a keyframe's.
struct CheckedSource {
    inner: Arc<dyn ImageSource>,
    np: usize,
}

impl ImageSource for CheckedSource {
    fn load(&self, frame: usize) -> Result<map::KeyframeImages, String> {
        let mut im = self.inner.load(frame)?;
        if im.rgb.len() != self.np || im.depth.len() != self.np {
            return Err(format!(
                "{} colour and {} depth pixels, the camera has {}",
                im.rgb.len(),
                im.depth.len(),
                self.np
            ));
        }
        zero_invalid_depth(&mut im.depth);
        Ok(im)
    }
}

/// The pipeline's state.
#[derive(Debug, Clone)]
pub struct Slam {
    /// Configuration.
    config: SlamConfig,
    /// Intrinsics (its pose is unused).
    cam: Camera,
    raster: RasterParams,
    /// The map.
    map: GaussianMap,
    /// Keyframes (poses, and images bounded by `map.max_keyframe_images`).
    keyframes: KeyframeStore,
    /// Camera-to-world estimate of every processed frame.
    poses: Vec<Pose>,
    /// Sequence index of every processed frame.
    frame_ids: Vec<usize>,
    /// Keyframe each processed frame hangs from, and its pose relative to it.
    attach: Vec<(usize, Pose)>,
    /// Pose-graph edges.
    edges: Vec<Edge>,
    /// Per-frame logs.
    log: Vec<FrameLog>,
    /// Back-end decisions (λ₂ checks, loop verifications).
    backend_log: Vec<String>,
    /// Camera-to-world pose given to the first frame (identity: the SLAM frame is the first
    /// camera's).
    origin: Pose,
    /// External position fixes on keyframes (unary factors of the pose graph).
    priors: Vec<KeyframePrior>,
    /// External plane observations on keyframes (unary factors of the pose graph).
    planes: Vec<KeyframePlane>,
    /// Keyframe maps kept for the next loop verifications.
    keyframe_maps: backend::KeyframeMaps,
}

impl Slam {
    /// A new pipeline for images of `cam`'s size.
    pub fn new(config: SlamConfig, cam: Camera) -> Result<Self, SlamError> {
        let raster = config.raster();
        cam.validate()
            .map_err(|e| SlamError::Config(e.to_string()))?;
        if config.keyframe_every == 0 {
            return Err(SlamError::Config(
                "keyframe_every must be at least 1".into(),
            ));
        }
        let keyframes = KeyframeStore::new(config.map.max_keyframe_images);
        Ok(Self {
            config,
            cam,
            raster,
            map: GaussianMap::default(),
            keyframes,
            poses: Vec::new(),
            frame_ids: Vec::new(),
            attach: Vec::new(),
            edges: Vec::new(),
            log: Vec::new(),
            backend_log: Vec::new(),
            origin: Pose::identity(),
            priors: Vec::new(),
            planes: Vec::new(),
            keyframe_maps: Default::default(),
        })
    }

    /// Rasterizer parameters in use.
    pub fn raster_params(&self) -> &RasterParams {
        &self.raster
    }

    /// Configuration.
    pub fn config(&self) -> &SlamConfig {
        &self.config
    }

    /// Intrinsics (its pose is unused).
    pub fn cam(&self) -> &Camera {
        &self.cam
    }

    /// The map.
    pub fn map(&self) -> &GaussianMap {
        &self.map
    }

    /// Keyframes: frames and poses ([`KeyframeStore::get`] gives one with its images).
    pub fn keyframes(&self) -> &KeyframeStore {
        &self.keyframes
    }

    /// Keyframe `k` with its images (read again from the image source if given up).
    pub fn keyframe(&self, k: usize) -> Result<Keyframe, SlamError> {
        Ok(self.keyframes.get(k)?)
    }

    /// Where the keyframe images given up under `map.max_keyframe_images` are read again:
    /// the sequence the frames come from, decoded as they were given to [`Slam::process`].
    /// Without it the bound is not applied (every keyframe's images stay).
    pub fn set_image_source(&mut self, source: Arc<dyn ImageSource>) {
        let np = (self.cam.width * self.cam.height) as usize;
        self.keyframes
            .set_source(Arc::new(CheckedSource { inner: source, np }));
    }

    /// Camera-to-world estimate of every processed frame.
    pub fn poses(&self) -> &[Pose] {
        &self.poses
    }

    /// Sequence index of every processed frame.
    pub fn frame_ids(&self) -> &[usize] {
        &self.frame_ids
    }

    /// Pose-graph edges.
    pub fn edges(&self) -> &[Edge] {
        &self.edges
    }

    /// Per-frame logs.
    pub fn log(&self) -> &[FrameLog] {
        &self.log
    }

    /// Back-end decisions (λ₂ checks, loop verifications).
    pub fn backend_log(&self) -> &[String] {
        &self.backend_log
    }

    /// Camera-to-world pose given to the first frame.
    pub fn origin(&self) -> &Pose {
        &self.origin
    }

    /// External position fixes on keyframes.
    pub fn priors(&self) -> &[KeyframePrior] {
        &self.priors
    }

    /// External plane observations on keyframes.
    pub fn planes(&self) -> &[KeyframePlane] {
        &self.planes
    }

    /// Sets the camera-to-world pose the first frame is given (e.g. its ground truth, so that
    /// the SLAM frame is the world's). Only the first frame reads it: set it before processing.
    pub fn set_origin(&mut self, origin: Pose) {
        self.origin = origin;
    }

    /// Moves the whole state into another frame by `t`: every frame and keyframe pose, the
    /// origin, and the map's Gaussians (means and rotations); frames stay attached to their
    /// keyframes as they were.
    pub fn transform_world(&mut self, t: &Pose) {
        for p in &mut self.poses {
            *p = t * *p;
        }
        for k in self.keyframes.poses_mut() {
            *k = t * *k;
        }
        self.origin = t * self.origin;
        let g = &mut self.map.gaussians;
        for m in &mut g.means {
            let p = t * Point3::new(f64::from(m[0]), f64::from(m[1]), f64::from(m[2]));
            *m = [p.x as f32, p.y as f32, p.z as f32];
        }
        for r in &mut g.rotations {
            let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                f64::from(r[0]),
                f64::from(r[1]),
                f64::from(r[2]),
                f64::from(r[3]),
            ));
            let q = t.rotation * q;
            *r = [q.w as f32, q.i as f32, q.j as f32, q.k as f32];
        }
    }

    /// Steps of the final refinement: `map.refine_per_keyframe` per keyframe.
    pub fn refine_steps(&self) -> usize {
        self.config.map.refine_per_keyframe * self.keyframes.len()
    }

    /// The final map refinement ([`map::refine`], `map.refine_per_keyframe` steps per
    /// keyframe) on the map as it stands; with `map.refine_pose_lr` non-zero it refines the
    /// keyframe poses too and moves every frame with its keyframe (the trajectory changes).
    /// Callers that checkpoint save the state before it, so
    /// that a resumed run that goes on with more frames continues from the unrefined map, as an
    /// uninterrupted run does.
    pub fn refine(
        &mut self,
        engine: &Engine,
        progress: impl FnMut(usize, f64),
    ) -> Result<map::RefineReport, SlamError> {
        let iterations = self.refine_steps();
        let before: Vec<Pose> = self.keyframes.poses().to_vec();
        let r = map::refine(
            engine,
            &mut self.map,
            &mut self.keyframes,
            &self.cam,
            &self.raster,
            &self.config.map,
            iterations,
            progress,
        )?;
        // Keyframe poses refined with the map carry their frames along.
        if self.config.map.refine_pose_lr.iter().any(|lr| *lr > 0.0) {
            let mut moved = 0.0f64;
            for (k, b) in self.keyframes.poses_mut().iter_mut().zip(&before) {
                *k = track::renormalized(k);
                moved = moved.max((k.translation.vector - b.translation.vector).norm());
            }
            for (f, (a, rel)) in self.attach.iter().enumerate() {
                self.poses[f] = track::renormalized(&(self.keyframes.pose(*a) * rel));
            }
            self.backend_log.push(format!(
                "final refinement: keyframe poses refined, moved up to {:.3} mm",
                1000.0 * moved
            ));
        }
        self.backend_log.push(format!(
            "final refinement: {iterations} steps over {} keyframes, loss {:.5} -> {:.5}, {} detail Gaussians added, {} pruned, {} Gaussians",
            self.keyframes.len(),
            r.first_loss,
            r.last_loss,
            r.detail_added,
            r.pruned,
            self.map.gaussians.len()
        ));
        Ok(r)
    }
}

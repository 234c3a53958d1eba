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

use crate::engine::Engine;
use crate::lie::Pose;
use crate::map::{self, GaussianMap, Keyframe, MapParams};
use crate::pgo::plane::PlaneFactor;
use crate::pgo::{LmParams, PoseGraph, Robust};
use crate::raster::gpu::GpuRasterError;
use crate::raster::{AntiAliasing, Camera, RasterParams};
use crate::spectral::{SaPgoParams, sa_pgo};
use crate::track::{self, Observation, TrackError, TrackParams};
use nalgebra::{Matrix6, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Back-end parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BackendParams {
    /// Run the back end at all (false: odometry + mapping only, the SA-PGO ablation).
    pub enabled: bool,
    /// Loop candidates must be at least this many keyframes older than the new one.
    pub loop_min_gap: usize,
    /// ... within this distance, metres,
    pub loop_max_distance: f64,
    /// ... and this rotation, degrees,
    pub loop_max_angle_deg: f64,
    /// ... and at least this covisible.
    pub loop_min_overlap: f64,
    /// The verification submap is the map as it stood this many keyframes after the old
    /// keyframe: every Gaussian anchored to a keyframe up to i + `submap_lead`. (Only the
    /// Gaussians anchored near i would be too few: a keyframe anchors only what it added, the
    /// parts of its view the map missed; at 300×170 on room0 such submaps covered 3–4% of the
    /// new view at 0.9 covisibility.)
    pub submap_lead: usize,
    /// Verification: the tracked fraction of the image must reach this,
    pub verify_min_valid: f64,
    /// ... and the final mean robust cost per used pixel must stay below this (a pixel's four
    /// residuals at 1σ cost 2; tracking against the full map ends near 2.5–3.5 on room0).
    pub verify_max_cost: f64,
    /// ... or below this many times keyframe j's own tracking cost against the map, whichever
    /// is larger: the cost per pixel grows with the sensor's noise (room0 160×91 with depth
    /// noise 0.006·z²: own costs 3.9–5.1, consistent loops 3.6–4.6, all refused by the
    /// absolute limit alone).
    pub verify_cost_ratio: f64,
    /// Odometry edge standard deviations: translation (m), rotation (degrees).
    pub odometry_sigma: [f64; 2],
    /// Loop edge standard deviations: translation (m), rotation (degrees).
    pub loop_sigma: [f64; 2],
    /// Threshold τ of the connectivity check on κ = λ₂ / λ₂(chain of the same size) (1: as
    /// connected as an evenly trusted odometry chain).
    pub tau: f64,
    /// Huber threshold of the external position priors, in standard deviations.
    pub prior_huber: f64,
}

impl Default for BackendParams {
    fn default() -> Self {
        Self {
            enabled: true,
            loop_min_gap: 8,
            loop_max_distance: 0.6,
            loop_max_angle_deg: 40.0,
            loop_min_overlap: 0.3,
            submap_lead: 2,
            verify_min_valid: 0.3,
            verify_max_cost: 4.0,
            verify_cost_ratio: 1.25,
            odometry_sigma: [0.003, 0.15],
            loop_sigma: [0.005, 0.25],
            tau: 0.8,
            prior_huber: 3.0,
        }
    }
}

/// Every parameter of a SLAM run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SlamConfig {
    /// Anti-aliasing mode of every render: `eaa`, `mip` or `point`.
    pub aa: String,
    /// A keyframe every this many frames.
    pub keyframe_every: usize,
    /// ... or sooner, when the covisibility with the last keyframe drops below this.
    pub keyframe_min_overlap: f64,
    /// Pixel stride of the first keyframe's back-projection.
    pub init_stride: u32,
    /// Frames with less valid depth than this fraction are neither tracked nor mapped.
    pub min_valid_depth: f64,
    /// A tracked frame whose final cost per used pixel exceeds this many times the median of
    /// the last ten good frames' (and at least `poor_track_min`) is poor: not made a keyframe
    /// (its pose is suspect, mapping it would spoil the map). Dark frames (room0 160×91) cost
    /// 39 against about 1.
    pub poor_track_factor: f64,
    /// See `poor_track_factor`.
    pub poor_track_min: f64,
    /// ... as is one that used less than this fraction of the image.
    pub poor_track_valid: f64,
    /// Tracking.
    pub track: TrackParams,
    /// Mapping.
    pub map: MapParams,
    /// Back end.
    pub backend: BackendParams,
}

impl Default for SlamConfig {
    fn default() -> Self {
        Self {
            aa: "eaa".into(),
            keyframe_every: 5,
            keyframe_min_overlap: 0.7,
            init_stride: 2,
            min_valid_depth: 0.05,
            poor_track_factor: 4.0,
            poor_track_min: 1.0,
            poor_track_valid: 0.2,
            track: TrackParams::default(),
            map: MapParams::default(),
            backend: BackendParams::default(),
        }
    }
}

impl SlamConfig {
    /// Rasterizer parameters for the configured mode.
    pub fn raster(&self) -> Result<RasterParams, SlamError> {
        let aa: AntiAliasing = self
            .aa
            .parse()
            .map_err(|e: String| SlamError::Config(format!("aa: {e}")))?;
        Ok(RasterParams {
            aa,
            ..Default::default()
        })
    }
}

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
    /// A checkpoint could not be used.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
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
}

/// An external position fix on a keyframe (e.g. from the radio filter through the map
/// alignment), in the SLAM frame: a unary factor of the pose graph.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyframePrior {
    /// Keyframe index.
    pub keyframe: usize,
    /// Position, metres (SLAM frame).
    pub position: [f64; 3],
    /// Covariance, row-major 3×3, metres².
    pub covariance: [f64; 9],
}

/// A plane seen in a keyframe's measured depth (its camera frame) and the reference plane of the
/// SLAM frame it belongs to: a unary factor of the pose graph ([`crate::pgo::plane`]). Without
/// a reference offset it constrains the keyframe's rotation alone (a known wall direction).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyframePlane {
    /// Keyframe index.
    pub keyframe: usize,
    /// Unit normal in the keyframe's camera frame, oriented like the reference.
    pub observed_normal: [f64; 3],
    /// Offset in the camera frame: n · x = d, metres.
    pub observed_offset: f64,
    /// Unit normal of the reference plane (SLAM frame).
    pub reference_normal: [f64; 3],
    /// Its offset, metres (None: direction only).
    pub reference_offset: Option<f64>,
    /// Standard deviation of the normal, radians.
    pub normal_std: f64,
    /// Standard deviation of the offset, metres.
    pub offset_std: f64,
}

impl KeyframePlane {
    /// Its factor on graph vertex `vertex`.
    pub fn factor(&self, vertex: usize, robust: Robust) -> PlaneFactor {
        PlaneFactor {
            vertex,
            observed_normal: Vector3::from(self.observed_normal),
            observed_offset: self.observed_offset,
            reference_normal: Vector3::from(self.reference_normal),
            reference_offset: self.reference_offset,
            normal_std: self.normal_std,
            offset_std: self.offset_std,
            robust,
        }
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

/// The pipeline's state.
#[derive(Debug, Clone)]
pub struct Slam {
    /// Configuration.
    pub config: SlamConfig,
    /// Intrinsics (its pose is unused).
    pub cam: Camera,
    raster: RasterParams,
    /// The map.
    pub map: GaussianMap,
    /// Keyframes.
    pub keyframes: Vec<Keyframe>,
    /// Camera-to-world estimate of every processed frame.
    pub poses: Vec<Pose>,
    /// Sequence index of every processed frame.
    pub frame_ids: Vec<usize>,
    /// Keyframe each processed frame hangs from, and its pose relative to it.
    attach: Vec<(usize, Pose)>,
    /// Pose-graph edges.
    pub edges: Vec<Edge>,
    /// Per-frame logs.
    pub log: Vec<FrameLog>,
    /// Back-end decisions (λ₂ checks, loop verifications).
    pub backend_log: Vec<String>,
    /// Camera-to-world pose given to the first frame (identity: the SLAM frame is the first
    /// camera's).
    pub origin: Pose,
    /// External position fixes on keyframes (unary factors of the pose graph).
    pub priors: Vec<KeyframePrior>,
    /// External plane observations on keyframes (unary factors of the pose graph).
    pub planes: Vec<KeyframePlane>,
}

/// Everything of a [`Slam`] but the keyframe images (re-read from the sequence on resume) and
/// the map (stored beside it as PLY).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Checkpoint {
    /// Format tag.
    pub format: String,
    /// Configuration.
    pub config: SlamConfig,
    /// Keyframes: frame index and pose.
    pub keyframes: Vec<(usize, [f64; 7])>,
    /// Frame poses.
    pub poses: Vec<[f64; 7]>,
    /// Frame indices.
    pub frame_ids: Vec<usize>,
    /// Attachments.
    pub attach: Vec<(usize, [f64; 7])>,
    /// Edges.
    pub edges: Vec<Edge>,
    /// Anchors of the map's Gaussians.
    pub anchors: Vec<u32>,
    /// Logs.
    pub log: Vec<FrameLog>,
    /// Back-end log.
    pub backend_log: Vec<String>,
    /// Origin.
    pub origin: [f64; 7],
    /// External position fixes.
    #[serde(default)]
    pub priors: Vec<KeyframePrior>,
    /// External plane observations.
    #[serde(default)]
    pub planes: Vec<KeyframePlane>,
}

const CHECKPOINT_FORMAT: &str = "mipslam-slam-checkpoint-1";

fn diag_information(sigma: [f64; 2]) -> Matrix6<f64> {
    let (it, ir) = (
        1.0 / (sigma[0] * sigma[0]),
        1.0 / sigma[1].to_radians().powi(2),
    );
    Matrix6::from_diagonal(&nalgebra::Vector6::new(it, it, it, ir, ir, ir))
}

impl Slam {
    /// A new pipeline for images of `cam`'s size.
    pub fn new(config: SlamConfig, cam: Camera) -> Result<Self, SlamError> {
        let raster = config.raster()?;
        cam.validate()
            .map_err(|e| SlamError::Config(e.to_string()))?;
        if config.keyframe_every == 0 {
            return Err(SlamError::Config(
                "keyframe_every must be at least 1".into(),
            ));
        }
        Ok(Self {
            config,
            cam,
            raster,
            map: GaussianMap::default(),
            keyframes: Vec::new(),
            poses: Vec::new(),
            frame_ids: Vec::new(),
            attach: Vec::new(),
            edges: Vec::new(),
            log: Vec::new(),
            backend_log: Vec::new(),
            origin: Pose::identity(),
            priors: Vec::new(),
            planes: Vec::new(),
        })
    }

    /// Rasterizer parameters in use.
    pub fn raster_params(&self) -> &RasterParams {
        &self.raster
    }

    /// Processes the next frame (sequence index `frame`).
    pub fn process(
        &mut self,
        engine: &Engine,
        frame: usize,
        rgb: &[[f32; 3]],
        depth: &[f32],
    ) -> Result<&FrameLog, SlamError> {
        self.process_corrected(engine, frame, rgb, depth, &mut |_, _| None)
    }

    /// [`Slam::process`], with `correct` asked for every tracked frame's pose before it is
    /// kept: given the tracked camera-to-world pose and the frame's depth (0 where invalid),
    /// an outside source (e.g. planes known in the SLAM frame) may return a better pose. A
    /// keyframe's Gaussians are then placed, and the window optimised, from that pose; a
    /// correction made only after mapping would leave the map where the tracker put it, and
    /// the frames tracked against the map would follow the map, not the keyframes. Frames
    /// that are not mapped (between keyframes, or poorly tracked, as in the dark) are held by
    /// it too.
    pub fn process_corrected(
        &mut self,
        engine: &Engine,
        frame: usize,
        rgb: &[[f32; 3]],
        depth: &[f32],
        correct: &mut KeyframeCorrection<'_>,
    ) -> Result<&FrameLog, SlamError> {
        let np = (self.cam.width * self.cam.height) as usize;
        let bad = |message: String| SlamError::Frame { frame, message };
        if rgb.len() != np || depth.len() != np {
            return Err(bad(format!(
                "{} colour and {} depth pixels, the camera has {np}",
                rgb.len(),
                depth.len()
            )));
        }
        if let Some(i) = rgb.iter().position(|c| !c.iter().all(|v| v.is_finite())) {
            return Err(bad(format!("non-finite colour at pixel {i}")));
        }
        let depth: Vec<f32> = depth
            .iter()
            .map(|z| if z.is_finite() && *z > 0.0 { *z } else { 0.0 })
            .collect();
        let valid_depth = depth.iter().filter(|z| **z > 0.0).count() as f64 / np as f64;
        let mut log = FrameLog {
            frame,
            keyframe: false,
            track_iterations: 0,
            track_cost: [0.0; 2],
            track_levels: Vec::new(),
            track_valid: 0.0,
            converged: false,
            track_ms: 0.0,
            map_ms: 0.0,
            backend_ms: 0.0,
            gaussians: 0,
            mapping: None,
            notes: Vec::new(),
            tracked: false,
            poor: false,
            track_cost_used: 0.0,
        };
        let obs_ok = valid_depth >= self.config.min_valid_depth;
        if self.poses.is_empty() {
            if !obs_ok {
                return Err(bad(format!(
                    "the first frame needs valid depth ({:.1}% valid)",
                    100.0 * valid_depth
                )));
            }
            self.poses.push(self.origin);
            self.frame_ids.push(frame);
            self.attach.push((0, Pose::identity()));
            self.add_keyframe(engine, frame, rgb, &depth, &mut log)?;
            log.gaussians = self.map.gaussians.len();
            log.tracked = true;
            self.log.push(log);
            return Ok(self.log.last().expect("just pushed"));
        }

        // Tracking from the constant-velocity prediction.
        let n = self.poses.len();
        let pred = if n >= 2 {
            track::predict_constant_velocity(&self.poses[n - 2], &self.poses[n - 1])
        } else {
            self.poses[n - 1]
        };
        let t0 = Instant::now();
        let mut pose = pred;
        let mut tracked = false;
        if obs_ok {
            let obs = Observation { rgb, depth: &depth };
            match track::track(
                engine,
                &self.map.gaussians,
                &self.cam,
                &self.raster,
                &obs,
                &pred.inverse(),
                &self.config.track,
            ) {
                Ok(r) => {
                    pose = track::renormalized(&r.world_to_camera.inverse());
                    if let Some(p) = correct(&pose, &depth).filter(|p| {
                        p.translation.vector.iter().all(|v| v.is_finite())
                            && p.rotation.coords.iter().all(|v| v.is_finite())
                    }) {
                        let p = track::renormalized(&p);
                        let d = pose.inverse() * p;
                        log.notes.push(format!(
                            "pose corrected by {:.2} mm, {:.3} deg",
                            1e3 * d.translation.vector.norm(),
                            d.rotation.angle().to_degrees()
                        ));
                        pose = p;
                    }
                    log.track_iterations = r.iterations;
                    log.track_cost = [r.initial_cost, r.final_cost];
                    log.track_levels = r.levels.iter().map(|l| [l.0, l.1, l.2 as f64]).collect();
                    log.track_valid = r.valid_fraction;
                    log.converged = r.converged;
                    tracked = true;
                    log.track_cost_used = r.final_cost_used;
                    let mut recent: Vec<f64> = self
                        .log
                        .iter()
                        .rev()
                        .filter(|l| l.tracked && !l.poor && l.track_cost_used > 0.0)
                        .take(10)
                        .map(|l| l.track_cost_used)
                        .collect();
                    recent.sort_by(f64::total_cmp);
                    let limit = recent.get(recent.len() / 2).map_or(f64::INFINITY, |m| {
                        (m * self.config.poor_track_factor).max(self.config.poor_track_min)
                    });
                    if r.final_cost_used > limit || r.valid_fraction < self.config.poor_track_valid
                    {
                        log.poor = true;
                        log.notes.push(format!(
                            "poor tracking (cost per used pixel {:.2}, limit {:.2}; {:.0}% of the image used): not mapped",
                            r.final_cost_used,
                            limit,
                            100.0 * r.valid_fraction
                        ));
                    }
                }
                Err(TrackError::Render(e)) => return Err(e.into()),
                Err(e) => {
                    // Hold the last pose: extrapolating a lost camera only takes it further.
                    pose = self.poses[n - 1];
                    log.notes
                        .push(format!("not tracked ({e}); kept the last pose"));
                }
            }
        } else {
            log.notes.push(format!(
                "only {:.1}% valid depth: kept the constant-velocity prediction, not mapped",
                100.0 * valid_depth
            ));
        }
        log.track_ms = t0.elapsed().as_secs_f64() * 1e3;
        self.poses.push(pose);
        self.frame_ids.push(frame);
        let last_kf = self.keyframes.len() - 1;
        self.attach.push((
            last_kf,
            track::renormalized(&(self.keyframes[last_kf].c2w.inverse() * pose)),
        ));

        log.tracked = tracked;
        // Keyframe decision.
        if tracked && !log.poor {
            let since = frame.saturating_sub(self.keyframes[last_kf].frame);
            let mut is_kf = since >= self.config.keyframe_every;
            if !is_kf && self.config.keyframe_min_overlap > 0.0 {
                let ov = map::overlap(&pose, &depth, &self.keyframes[last_kf], &self.cam);
                if ov < self.config.keyframe_min_overlap {
                    is_kf = true;
                    log.notes
                        .push(format!("keyframe by covisibility ({ov:.2} with the last)"));
                }
            }
            if is_kf {
                self.add_keyframe(engine, frame, rgb, &depth, &mut log)?;
                let kf = self.keyframes.len() - 1;
                *self.attach.last_mut().expect("pushed") = (kf, Pose::identity());
            }
        }
        log.gaussians = self.map.gaussians.len();
        self.log.push(log);
        Ok(self.log.last().expect("just pushed"))
    }

    fn add_keyframe(
        &mut self,
        engine: &Engine,
        frame: usize,
        rgb: &[[f32; 3]],
        depth: &[f32],
        log: &mut FrameLog,
    ) -> Result<(), SlamError> {
        let t0 = Instant::now();
        let c2w = *self.poses.last().expect("pose pushed first");
        let kf = Keyframe {
            frame,
            c2w,
            rgb: rgb.to_vec(),
            depth: depth.to_vec(),
        };
        let index = self.keyframes.len();
        let p = self.config.map.clone();
        let first = index == 0;
        let render = if first {
            None
        } else {
            Some(engine.render(
                &self.map.gaussians,
                &map::camera_at(&self.cam, &c2w),
                &self.raster,
            )?)
        };
        let mut dp = p.clone();
        if first {
            dp.densify_stride = self.config.init_stride;
        }
        let added = map::densify(
            &mut self.map,
            index as u32,
            &kf,
            render.as_ref(),
            &self.cam,
            &dp,
        );
        // The window: this keyframe and the earlier ones that overlap it most (ties: recent).
        let mut scored: Vec<(f64, usize)> = self
            .keyframes
            .iter()
            .enumerate()
            .map(|(i, k)| (map::overlap(&kf.c2w, &kf.depth, k, &self.cam), i))
            .collect();
        scored.sort_by(|a, b| b.0.total_cmp(&a.0).then(b.1.cmp(&a.1)));
        self.keyframes.push(kf);
        let mut window: Vec<&Keyframe> = vec![&self.keyframes[index]];
        window.extend(
            scored
                .iter()
                .take(p.window.saturating_sub(1))
                .map(|(_, i)| &self.keyframes[*i]),
        );
        let iterations = if first {
            p.first_iterations
        } else {
            p.iterations
        };
        let (first_loss, last_loss) = map::optimize_window(
            engine,
            &mut self.map,
            &window,
            &self.cam,
            &self.raster,
            &p,
            iterations,
        )?;
        let wlen = window.len();
        let pruned = map::prune(&mut self.map, &p);
        log.keyframe = true;
        log.mapping = Some(map::MapReport {
            added,
            pruned,
            iterations,
            first_loss,
            last_loss,
            window: wlen,
        });
        log.map_ms = t0.elapsed().as_secs_f64() * 1e3;
        if index > 0 {
            let z = self.keyframes[index - 1].c2w.inverse() * c2w;
            self.edges.push(Edge {
                from: index - 1,
                to: index,
                measurement: pose_to_array(&z),
                is_loop: false,
            });
            if self.config.backend.enabled {
                let t1 = Instant::now();
                self.backend(engine, index, log)?;
                log.backend_ms = t1.elapsed().as_secs_f64() * 1e3;
            }
        }
        Ok(())
    }

    /// Render-and-compare verification of a loop between keyframes `i` (old) and `j` (new):
    /// track `j`'s observation against the Gaussians anchored to keyframes up to
    /// i + `submap_lead` (the old map, without what was added since); `own` is `j`'s own
    /// tracking cost, the scale of the cost limit. Returns the measured T_i⁻¹ T_j.
    fn verify_loop(
        &self,
        engine: &Engine,
        i: usize,
        j: usize,
        poses: &[Pose],
        own: f64,
    ) -> Result<(Option<Pose>, String), SlamError> {
        let b = &self.config.backend;
        let hi = (i + b.submap_lead) as u32;
        let keep: Vec<bool> = self.map.anchors.iter().map(|a| *a <= hi).collect();
        let sub = self.map.gaussians.select(&keep);
        if sub.is_empty() {
            return Ok((None, format!("loop {i}-{j}: empty submap")));
        }
        let kf = &self.keyframes[j];
        let obs = Observation {
            rgb: &kf.rgb,
            depth: &kf.depth,
        };
        // The submap lives in keyframe i's frame as currently estimated: express j's current
        // estimate there through the stored poses.
        let init = poses[j].inverse();
        match track::track(
            engine,
            &sub,
            &self.cam,
            &self.raster,
            &obs,
            &init,
            &self.config.track,
        ) {
            Ok(r) => {
                let limit = b.verify_max_cost.max(b.verify_cost_ratio * own);
                let ok = r.valid_fraction >= b.verify_min_valid && r.final_cost_used <= limit;
                let msg = format!(
                    "loop {i}-{j}: submap of {} Gaussians, tracked {:.0}% of the image, cost per used pixel {:.3} (limit {:.2}): {}",
                    sub.len(),
                    100.0 * r.valid_fraction,
                    r.final_cost_used,
                    limit,
                    if ok { "verified" } else { "refused" }
                );
                if !ok {
                    return Ok((None, msg));
                }
                let j_in_i = r.world_to_camera.inverse();
                Ok((Some(poses[i].inverse() * j_in_i), msg))
            }
            Err(TrackError::Render(e)) => Err(e.into()),
            Err(e) => Ok((None, format!("loop {i}-{j}: not tracked ({e})"))),
        }
    }

    fn backend(&mut self, engine: &Engine, j: usize, log: &mut FrameLog) -> Result<(), SlamError> {
        let b = self.config.backend.clone();
        let poses: Vec<Pose> = self.keyframes.iter().map(|k| k.c2w).collect();
        // Loop candidates for the new keyframe.
        let mut found = Vec::new();
        for i in 0..j.saturating_sub(b.loop_min_gap.max(1) - 1) {
            if j - i < b.loop_min_gap {
                continue;
            }
            let rel = poses[i].inverse() * poses[j];
            if rel.translation.vector.norm() > b.loop_max_distance
                || rel.rotation.angle().to_degrees() > b.loop_max_angle_deg
            {
                continue;
            }
            let kj = &self.keyframes[j];
            let ov = map::overlap(&kj.c2w, &kj.depth, &self.keyframes[i], &self.cam);
            if ov < b.loop_min_overlap {
                continue;
            }
            found.push((ov, i));
        }
        found.sort_by(|a, c| c.0.total_cmp(&a.0).then(a.1.cmp(&c.1)));
        let mut closed = false;
        for &(ov, i) in found.iter().take(2) {
            let (verdict, msg) = self.verify_loop(engine, i, j, &poses, log.track_cost_used)?;
            let msg = format!("keyframe {j}: {msg} (covisibility {ov:.2})");
            self.backend_log.push(msg.clone());
            log.notes.push(msg);
            if let Some(z) = verdict {
                self.edges.push(Edge {
                    from: i,
                    to: j,
                    measurement: pose_to_array(&z),
                    is_loop: true,
                });
                closed = true;
            }
        }
        if !closed {
            return Ok(());
        }
        self.optimise(engine, j, log, &poses)
    }

    /// SA-PGO on the keyframe graph (odometry and loop edges, and the external position fixes
    /// as unary factors, which the connectivity check counts as edges to a ground node); the
    /// corrected keyframe poses move their Gaussians and frames.
    fn optimise(
        &mut self,
        engine: &Engine,
        j: usize,
        log: &mut FrameLog,
        poses: &[Pose],
    ) -> Result<(), SlamError> {
        let b = self.config.backend.clone();
        let mut graph = PoseGraph::new();
        for (k, p) in poses.iter().enumerate() {
            graph
                .add_vertex(k, *p)
                .map_err(|e| SlamError::Config(format!("pose graph: {e}")))?;
        }
        graph.vertices[0].fixed = true;
        for e in &self.edges {
            let info = diag_information(if e.is_loop {
                b.loop_sigma
            } else {
                b.odometry_sigma
            });
            graph
                .add_edge(
                    e.from,
                    e.to,
                    pose_from_array(&e.measurement),
                    info,
                    if e.is_loop {
                        Robust::Huber(1.0)
                    } else {
                        Robust::None
                    },
                )
                .map_err(|e| SlamError::Config(format!("pose graph: {e}")))?;
        }
        for p in self.priors.iter().filter(|p| p.keyframe < poses.len()) {
            let c = nalgebra::Matrix3::from_row_slice(&p.covariance);
            graph
                .add_position_prior(
                    p.keyframe,
                    nalgebra::Vector3::from_row_slice(&p.position),
                    c,
                    Robust::Huber(b.prior_huber),
                )
                .map_err(|e| SlamError::Config(format!("pose graph: {e}")))?;
        }
        for p in self.planes.iter().filter(|p| p.keyframe < poses.len()) {
            graph
                .add_factor(std::sync::Arc::new(
                    p.factor(p.keyframe, Robust::Huber(b.prior_huber)),
                ))
                .map_err(|e| SlamError::Config(format!("pose graph: {e}")))?;
        }
        let params = SaPgoParams {
            tau: b.tau,
            ..Default::default()
        };
        let current_cost = log.track_cost_used;
        let mut extra: Vec<(usize, usize, Pose)> = Vec::new();
        let mut verify = |i: usize, k: usize, _g: &PoseGraph| -> Option<(Pose, Matrix6<f64>)> {
            let (old, new) = (i.min(k), i.max(k));
            let own = if new == j {
                current_cost
            } else {
                self.tracking_cost(new)
            };
            match self.verify_loop(engine, old, new, poses, own) {
                Ok((Some(z), _)) => {
                    extra.push((old, new, z));
                    Some((
                        if old == i { z } else { z.inverse() },
                        diag_information(b.loop_sigma),
                    ))
                }
                _ => None,
            }
        };
        let (lm, report) = sa_pgo(&mut graph, &params, &LmParams::default(), &mut verify)
            .map_err(|e| SlamError::Config(format!("SA-PGO: {e}")))?;
        for (i, k, z) in extra {
            self.edges.push(Edge {
                from: i,
                to: k,
                measurement: pose_to_array(&z),
                is_loop: true,
            });
        }
        for l in &report.log {
            self.backend_log.push(format!("keyframe {j}: {l}"));
        }
        if let Some(l0) = report.lambda_without_priors {
            let msg = format!(
                "keyframe {j}: lambda2 without the {} position priors {l0:.6e}, with them {:.6e}",
                graph.position_priors.len(),
                report.lambda_before
            );
            self.backend_log.push(msg);
        }
        log.notes.push(format!(
            "SA-PGO: lambda2 {:.3e} -> {:.3e}, kappa {:.3} -> {:.3} (tau {}), {}",
            report.lambda_before,
            report.lambda_after,
            report.lambda_before / report.reference,
            report.lambda_after / report.reference,
            b.tau,
            if report.passed {
                "optimised"
            } else {
                "not optimised"
            }
        ));
        if lm.is_none() {
            return Ok(());
        }
        let new: Vec<Pose> = graph.vertices.iter().map(|v| v.pose).collect();
        map::apply_corrections(&mut self.map, poses, &new);
        for (k, p) in self.keyframes.iter_mut().zip(&new) {
            k.c2w = track::renormalized(p);
        }
        for (f, (a, rel)) in self.attach.iter().enumerate() {
            self.poses[f] = track::renormalized(&(new[*a] * rel));
        }
        Ok(())
    }

    /// Keyframe `k`'s own tracking cost per used pixel (0 when it was not tracked).
    fn tracking_cost(&self, k: usize) -> f64 {
        let frame = self.keyframes[k].frame;
        self.log
            .iter()
            .find(|l| l.frame == frame)
            .map_or(0.0, |l| l.track_cost_used)
    }

    /// Sets (or replaces) the external position fix of keyframe `keyframe` (SLAM frame).
    pub fn set_keyframe_prior(
        &mut self,
        keyframe: usize,
        position: [f64; 3],
        covariance: [f64; 9],
    ) -> Result<(), SlamError> {
        if keyframe >= self.keyframes.len() {
            return Err(SlamError::Config(format!(
                "position prior on keyframe {keyframe}, only {} keyframes",
                self.keyframes.len()
            )));
        }
        let c = nalgebra::Matrix3::from_row_slice(&covariance);
        if !position.iter().chain(&covariance).all(|v| v.is_finite()) || c.cholesky().is_none() {
            return Err(SlamError::Config(format!(
                "position prior on keyframe {keyframe}: not finite or covariance not positive definite"
            )));
        }
        let prior = KeyframePrior {
            keyframe,
            position,
            covariance,
        };
        match self.priors.iter_mut().find(|p| p.keyframe == keyframe) {
            Some(p) => *p = prior,
            None => self.priors.push(prior),
        }
        Ok(())
    }

    /// Sets (or replaces) the external plane observations of keyframe `keyframe`.
    pub fn set_keyframe_planes(
        &mut self,
        keyframe: usize,
        planes: Vec<KeyframePlane>,
    ) -> Result<(), SlamError> {
        if keyframe >= self.keyframes.len() {
            return Err(SlamError::Config(format!(
                "plane factors on keyframe {keyframe}, only {} keyframes",
                self.keyframes.len()
            )));
        }
        for p in &planes {
            let finite = p
                .observed_normal
                .iter()
                .chain(&p.reference_normal)
                .chain([&p.observed_offset, &p.normal_std, &p.offset_std])
                .chain(p.reference_offset.as_ref())
                .all(|v| v.is_finite());
            let unit = |n: &[f64; 3]| (Vector3::from(*n).norm() - 1.0).abs() < 1e-6;
            if p.keyframe != keyframe
                || !finite
                || !unit(&p.observed_normal)
                || !unit(&p.reference_normal)
                || p.normal_std <= 0.0
                || p.offset_std <= 0.0
            {
                return Err(SlamError::Config(format!(
                    "plane factor on keyframe {keyframe}: another keyframe, not finite, not unit normals or a standard deviation not positive"
                )));
            }
        }
        self.planes.retain(|p| p.keyframe != keyframe);
        self.planes.extend(planes);
        Ok(())
    }

    /// Optimises the keyframe graph with the external position fixes now (SA-PGO: the
    /// connectivity check counts the fixes as edges to a ground node), moving the Gaussians
    /// and frames with their keyframes; the decisions go to the back-end log and `log`.
    pub fn optimise_with_priors(
        &mut self,
        engine: &Engine,
        log: &mut FrameLog,
    ) -> Result<(), SlamError> {
        if self.keyframes.len() < 2 || (self.priors.is_empty() && self.planes.is_empty()) {
            return Ok(());
        }
        let j = self.keyframes.len() - 1;
        let poses: Vec<Pose> = self.keyframes.iter().map(|k| k.c2w).collect();
        let t0 = Instant::now();
        self.optimise(engine, j, log, &poses)?;
        log.backend_ms += t0.elapsed().as_secs_f64() * 1e3;
        Ok(())
    }

    /// Holds the last processed frame at `position` (SLAM frame) with `rotation` (x, y, z, w;
    /// None keeps its rotation): what
    /// a frame whose tracking was lost or poor gets from an outside fix instead of a frozen or
    /// extrapolated pose. Keyframes are not moved this way (returns false): their Gaussians
    /// were placed from that pose; the pose graph moves them.
    pub fn hold_last_frame(&mut self, position: [f64; 3], rotation: Option<[f64; 4]>) -> bool {
        let Some(f) = self.poses.len().checked_sub(1) else {
            return false;
        };
        if self.log.last().is_some_and(|l| l.keyframe) || !position.iter().all(|v| v.is_finite()) {
            return false;
        }
        let mut p = self.poses[f];
        p.translation.vector = nalgebra::Vector3::from_row_slice(&position);
        if let Some([x, y, z, w]) = rotation {
            let q = Quaternion::new(w, x, y, z);
            if q.norm() > 0.5 && [x, y, z, w].iter().all(|v| v.is_finite()) {
                p.rotation = UnitQuaternion::new_normalize(q);
            }
        }
        self.poses[f] = p;
        let a = self.attach[f].0;
        self.attach[f] = (
            a,
            track::renormalized(&(self.keyframes[a].c2w.inverse() * p)),
        );
        true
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
        let before: Vec<Pose> = self.keyframes.iter().map(|k| k.c2w).collect();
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
            for (k, b) in self.keyframes.iter_mut().zip(&before) {
                k.c2w = track::renormalized(&k.c2w);
                moved = moved.max((k.c2w.translation.vector - b.translation.vector).norm());
            }
            for (f, (a, rel)) in self.attach.iter().enumerate() {
                self.poses[f] = track::renormalized(&(self.keyframes[*a].c2w * rel));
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

    /// The state to save (the keyframe images are re-read on resume).
    pub fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            format: CHECKPOINT_FORMAT.into(),
            config: self.config.clone(),
            keyframes: self
                .keyframes
                .iter()
                .map(|k| (k.frame, pose_to_array(&k.c2w)))
                .collect(),
            poses: self.poses.iter().map(pose_to_array).collect(),
            frame_ids: self.frame_ids.clone(),
            attach: self
                .attach
                .iter()
                .map(|(a, p)| (*a, pose_to_array(p)))
                .collect(),
            edges: self.edges.clone(),
            anchors: self.map.anchors.clone(),
            log: self.log.clone(),
            backend_log: self.backend_log.clone(),
            origin: pose_to_array(&self.origin),
            priors: self.priors.clone(),
            planes: self.planes.clone(),
        }
    }

    /// Rebuilds the state from a checkpoint, its map, and a loader of keyframe observations
    /// (frame index → colour, depth).
    pub fn restore(
        c: Checkpoint,
        cam: Camera,
        gaussians: crate::gaussians::Gaussians,
        mut load: impl FnMut(usize) -> Result<(Vec<[f32; 3]>, Vec<f32>), String>,
    ) -> Result<Self, SlamError> {
        if c.format != CHECKPOINT_FORMAT {
            return Err(SlamError::Checkpoint(format!(
                "format `{}`, expected `{CHECKPOINT_FORMAT}`",
                c.format
            )));
        }
        if c.anchors.len() != gaussians.len() {
            return Err(SlamError::Checkpoint(format!(
                "{} anchors for {} Gaussians",
                c.anchors.len(),
                gaussians.len()
            )));
        }
        if c.poses.len() != c.frame_ids.len() || c.poses.len() != c.attach.len() {
            return Err(SlamError::Checkpoint(
                "pose lists disagree in length".into(),
            ));
        }
        let mut s = Slam::new(c.config, cam)?;
        for (frame, p) in &c.keyframes {
            let (rgb, depth) = load(*frame).map_err(SlamError::Checkpoint)?;
            let depth = depth
                .iter()
                .map(|z| if z.is_finite() && *z > 0.0 { *z } else { 0.0 })
                .collect();
            s.keyframes.push(Keyframe {
                frame: *frame,
                c2w: pose_from_array(p),
                rgb,
                depth,
            });
        }
        s.map = GaussianMap {
            gaussians,
            anchors: c.anchors,
        };
        s.poses = c.poses.iter().map(pose_from_array).collect();
        s.frame_ids = c.frame_ids;
        s.attach = c
            .attach
            .iter()
            .map(|(a, p)| (*a, pose_from_array(p)))
            .collect();
        s.edges = c.edges;
        s.log = c.log;
        s.backend_log = c.backend_log;
        s.origin = pose_from_array(&c.origin);
        s.priors = c.priors;
        s.planes = c.planes;
        Ok(s)
    }
}

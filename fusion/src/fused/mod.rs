//! The coupled pipeline: the visual SLAM ([`splat::slam`]) and the radio MP-SLAM filter
//! ([`radio::BpSlam`]) run frame by frame and exchange numbers both ways through the map
//! alignment ([`crate::align`]).
//!
//! Per frame t:
//! 1. the visual SLAM tracks (and maps) the frame in its own frame (the first camera's);
//! 2. the radio filter steps with the tracker's orientation mapped into the world,
//!    R_wc = R_wv·R_vc(t) (its uncertainty added to the filter's angle floor), and the visual
//!    odometry increment R_wv·(c_v(t) − c_v(t−1)) as its motion input (constant velocity where
//!    the tracker had no good pose);
//! 3. a frame whose tracking was lost or poor is held at the radio position (mapped into the
//!    visual frame) instead of a frozen pose, so the next frame's tracking starts where the
//!    camera is;
//! 4. at every keyframe the alignment is re-estimated from everything seen so far and, with
//!    radio factors on, every keyframe with a radio fix gets it as a unary position factor of
//!    the pose graph; SA-PGO's Fiedler check counts those factors as edges to a ground node
//!    (backend.log prints λ₂ with and without them), and the corrections move the anchored
//!    Gaussians as loop closures do.
//!
//! Bootstrapping the world orientation. With one base station the radio measurements cannot
//! fix the world's rotation about that station: rotating the agent, the VAs and the input
//! orientation together about the PA leaves every range and every body-frame angle unchanged.
//! What fixes it is the known start position (the centre of the filter's start prior; the
//! alignment treats it as surveyed, σ `start_std`) together with the base station located in
//! the visual frame, the world's up (z) matched to the up of the early keyframes' measured depth
//! (the normal of its largest horizontal plane; the first camera's −y when there is none yet)
//! and, with `wall_axes`, every vertical plane of that depth snapped to the nearest world axis.
//! So the filter is held back for at least `boot_frames` frames, and until the alignment's
//! rotation is known to `boot_rotation_std_deg`: the line-of-sight path (the shortest component
//! of each frame, with its angle of arrival rotated by the tracker's orientation) locates the
//! base station in the visual frame, the first alignment is solved from (start, PA, up, walls),
//! and the filter then catches up over the frames it skipped. Later alignments add the
//! time-synchronised radio positions (weights from the particle covariances) and the VA ↔
//! wall-plane correspondences. The visual frame drifts from the first camera as the camera
//! travels, so line-of-sight locations and radio positions weigh less the further it has come
//! (`visual_drift_rate`).

mod checkpoint;
mod config;
mod factors;
mod plane_fits;
mod radio_filter;
mod realign;
mod robust_mean;
mod va_output;

pub use checkpoint::{AlignmentState, FusionState};
pub use config::FuseConfig;
pub use robust_mean::{robust_mean, weighted_robust_mean};

use crate::align::Alignment;
use crate::plane_factors::{self as pf, PlaneLandmark};
use crate::planes::FittedPlane;
use nalgebra::{Matrix3, Vector3};
use radio::measurement::Measurements;
use radio::{BpParams, BpSlam, VaEstimate};
use serde::{Deserialize, Serialize};
use splat::engine::Engine;
use splat::lie::Pose;
use splat::slam::Slam;
use std::time::Instant;

/// A base station located in the visual frame: position and the frames it rests on.
pub type Located = ([f64; 3], usize);

/// A radio position fix of one frame (world frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RadioFix {
    /// Position, metres.
    pub position: [f64; 3],
    /// Covariance, row-major, metres².
    pub covariance: [f64; 9],
}

impl RadioFix {
    fn std(&self) -> f64 {
        ((self.covariance[0] + self.covariance[4] + self.covariance[8]) / 3.0)
            .max(0.0)
            .sqrt()
    }
}

/// Timings of the fusion's own work (beside the visual pipeline's).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct FusionTimings {
    /// Radio filter steps, milliseconds each.
    pub radio_step_ms: Vec<f64>,
    /// Alignment re-estimations (plane fit included), milliseconds each.
    pub align_ms: Vec<f64>,
    /// Plane fits, milliseconds each.
    pub plane_fit_ms: Vec<f64>,
    /// Radio-factor pose-graph optimisations, milliseconds each.
    pub factor_ms: Vec<f64>,
    /// Visual pipeline per frame (tracking, mapping, back end), milliseconds each (the plane
    /// correction not included).
    pub visual_ms: Vec<f64>,
    /// Plane corrections of the tracked poses (plane fit, factors, solve), milliseconds per
    /// frame.
    #[serde(default)]
    pub plane_correction_ms: Vec<f64>,
}

/// The state of a fused run.
#[derive(Debug)]
pub struct Fusion<'m> {
    /// Configuration.
    pub config: FuseConfig,
    /// The visual SLAM.
    pub slam: Slam,
    filter: Option<BpSlam>,
    params: BpParams,
    meas: &'m Measurements,
    pas: Vec<Vector3<f64>>,
    start: Vector3<f64>,
    truth_rotations: Option<Vec<nalgebra::UnitQuaternion<f64>>>,
    /// Current T_world←visual.
    pub alignment: Option<Alignment>,
    /// The alignment after each re-estimation: (frame, transform).
    pub alignment_history: Vec<(usize, Alignment)>,
    /// Radio fix of every frame filtered so far (None before the filter starts).
    pub fixes: Vec<Option<RadioFix>>,
    /// Orientation given to the filter per filtered frame.
    pub orientations: Vec<[f64; 4]>,
    /// Frames filtered so far.
    filtered: usize,
    /// Base-station locations in the visual frame from line-of-sight paths, per PA, with the
    /// path length travelled at that frame.
    los: Vec<Vec<(Vector3<f64>, f64)>>,
    /// Path length travelled by the tracked camera up to each frame (visual frame), metres.
    path: Vec<f64>,
    /// The base stations located in the visual frame at each alignment: (frame, per PA the
    /// location and the frames it rests on).
    pub bs_visual: Vec<(usize, Vec<Option<Located>>)>,
    /// The map's planes at the last fit (visual frame).
    pub planes: Vec<FittedPlane>,
    /// Planes of the early keyframes' measured depth (visual frame): the up and wall
    /// directions of the alignment.
    pub depth_planes: Vec<FittedPlane>,
    /// The keyframes (frame, pose) `depth_planes` were fitted to: once the window is closed
    /// the same fit is not redone at every keyframe.
    depth_planes_of: Vec<(usize, Pose)>,
    /// Planes of every keyframe's measured depth at the end (visual frame): the geometry the
    /// VAs are refined against, where they match a map plane.
    pub all_depth_planes: Vec<FittedPlane>,
    /// Planes of each keyframe's measured depth in its own camera frame (a pure function of
    /// the keyframe's depth: recomputed on resume).
    keyframe_planes: Vec<Vec<FittedPlane>>,
    /// The references of the plane factors, in the order they were first seen.
    pub plane_landmarks: Vec<PlaneLandmark>,
    /// Keyframes whose planes were checked for new landmarks.
    landmarks_seen: usize,
    /// Detected VAs after each filtered frame (for the map metrics over time).
    pub detected_over_time: Vec<Vec<VaEstimate>>,
    /// Frames held at the radio position.
    pub held: Vec<usize>,
    /// Decisions, one line each (fusion.log).
    pub log: Vec<String>,
    /// Timings.
    pub timings: FusionTimings,
    rng: radio::rng::Rng,
}

/// Why the fused pipeline stopped.
#[derive(Debug, thiserror::Error)]
pub enum FuseError {
    /// Visual SLAM failed.
    #[error("visual SLAM, frame {frame}: {message}")]
    Slam {
        /// Frame.
        frame: usize,
        /// What happened.
        message: String,
    },
    /// The radio filter failed.
    #[error("radio filter, frame {frame}: {message}")]
    Radio {
        /// Frame.
        frame: usize,
        /// What happened.
        message: String,
    },
    /// Bad input.
    #[error("{0}")]
    Input(String),
}

fn to_v(v: glam::DVec3) -> Vector3<f64> {
    Vector3::new(v.x, v.y, v.z)
}

fn mat3(c: &[f64; 9]) -> Matrix3<f64> {
    Matrix3::from_row_slice(c)
}

fn row9(m: &Matrix3<f64>) -> [f64; 9] {
    std::array::from_fn(|k| m[(k / 3, k % 3)])
}

impl<'m> Fusion<'m> {
    /// A fused run over `meas` (one measurement frame per sequence frame, the PAs known),
    /// starting at the known start position `start` (world frame). `truth_rotations` (true
    /// camera rotations per frame) is needed only with `visual_orientation` false.
    pub fn new(
        config: FuseConfig,
        slam: Slam,
        params: BpParams,
        meas: &'m Measurements,
        start: Vector3<f64>,
        truth_rotations: Option<Vec<nalgebra::UnitQuaternion<f64>>>,
    ) -> Result<Self, FuseError> {
        if meas.dimension != 3 {
            return Err(FuseError::Input(format!(
                "the fused pipeline takes 3D radio measurements, these are {}D",
                meas.dimension
            )));
        }
        if !config.visual_orientation && truth_rotations.is_none() {
            return Err(FuseError::Input(
                "visual_orientation off needs the true orientations".into(),
            ));
        }
        if config.boot_frames == 0 {
            return Err(FuseError::Input("boot_frames must be at least 1".into()));
        }
        let pas = meas.anchors.iter().map(|a| to_v(a.position)).collect();
        let n_pa = meas.anchors.len();
        let seed = config.seed;
        Ok(Self {
            config,
            slam,
            filter: None,
            params,
            meas,
            pas,
            start,
            truth_rotations,
            alignment: None,
            alignment_history: Vec::new(),
            fixes: Vec::new(),
            orientations: Vec::new(),
            filtered: 0,
            los: vec![Vec::new(); n_pa],
            path: Vec::new(),
            bs_visual: Vec::new(),
            planes: Vec::new(),
            depth_planes: Vec::new(),
            depth_planes_of: Vec::new(),
            all_depth_planes: Vec::new(),
            keyframe_planes: Vec::new(),
            plane_landmarks: Vec::new(),
            landmarks_seen: 0,
            detected_over_time: Vec::new(),
            held: Vec::new(),
            log: Vec::new(),
            timings: FusionTimings::default(),
            rng: radio::rng::Rng::new(seed, 0xF05E),
        })
    }

    /// The physical anchors (world frame).
    pub fn pas(&self) -> &[Vector3<f64>] {
        &self.pas
    }

    /// The radio filter, once started.
    pub fn filter(&self) -> Option<&BpSlam> {
        self.filter.as_ref()
    }

    /// Processes sequence frame `frame` (frames must come in order from 0).
    pub fn process(
        &mut self,
        engine: &Engine,
        frame: usize,
        rgb: &[[f32; 3]],
        depth: &[f32],
    ) -> Result<(), FuseError> {
        if frame != self.slam.poses().len() {
            return Err(FuseError::Input(format!(
                "frame {frame} out of order (expected {})",
                self.slam.poses().len()
            )));
        }
        if frame >= self.meas.frames.len() {
            return Err(FuseError::Input(format!(
                "frame {frame} has no radio measurements ({} frames)",
                self.meas.frames.len()
            )));
        }
        let t0 = Instant::now();
        let slam_err = |e: splat::slam::SlamError| FuseError::Slam {
            frame,
            message: e.to_string(),
        };
        // With plane landmarks, every tracked frame is corrected by its planes (a keyframe
        // before it is mapped).
        let corrector =
            (self.config.plane_factors && !self.plane_landmarks.is_empty()).then(|| {
                pf::Corrector {
                    cam: *self.slam.cam(),
                    landmarks: self.plane_landmarks.clone(),
                    axes: self.alignment.as_ref().and_then(|a| self.axes(a)),
                    params: self.plane_factor_params(),
                    sigma: self.config.plane_correction_std,
                    huber: self.slam.config().backend.prior_huber,
                    keyframe: self.slam.keyframes().len(),
                }
            });
        let mut correction_ms = 0.0;
        let mut fitted = None;
        let log = self
            .slam
            .process_corrected(engine, frame, rgb, depth, &mut |pose, d| {
                let t = Instant::now();
                let (p, f) = corrector
                    .as_ref()
                    .map_or((None, Vec::new()), |c| c.correct(pose, d));
                fitted = corrector.as_ref().map(|_| f);
                correction_ms += t.elapsed().as_secs_f64() * 1e3;
                p
            })
            .map_err(slam_err)?
            .clone();
        // A new keyframe keeps the planes the correction fitted to its depth (the same fit the
        // plane factors would redo), when the cache has reached it.
        if log.keyframe
            && let Some(f) = fitted
            && self.keyframe_planes.len() + 1 == self.slam.keyframes().len()
        {
            self.keyframe_planes.push(f);
        }
        self.timings
            .visual_ms
            .push(t0.elapsed().as_secs_f64() * 1e3 - correction_ms);
        self.timings.plane_correction_ms.push(correction_ms);
        let good = log.tracked && !log.poor;
        let step = match frame {
            0 => 0.0,
            _ => (self.slam.poses()[frame].translation.vector
                - self.slam.poses()[frame - 1].translation.vector)
                .norm(),
        };
        self.path
            .push(self.path.last().copied().unwrap_or(0.0) + step);
        if good {
            self.collect_los(frame);
        }
        // Start the filter: after the bootstrap alignment, or at once with true orientations.
        if self.filter.is_none() {
            if self.config.visual_orientation {
                if frame + 1 >= self.config.boot_frames {
                    self.realign(frame)?;
                }
            } else {
                self.start_filter()?;
            }
        }
        // Catch up (and step) the filter to this frame.
        if self.filter.is_some() {
            while self.filtered <= frame {
                self.radio_step(self.filtered)?;
            }
        }
        // A lost (or, with hold_poor, poor) frame is held by the radio: its position, and the
        // rotation that the frame's angles of arrival give against the PA and the VAs.
        let hold = !log.tracked || (log.poor && self.config.hold_poor);
        if hold && self.config.radio_factors {
            self.hold_by_radio(frame, log.tracked);
        }
        if log.keyframe && self.filter.is_some() && frame + 1 > self.config.boot_frames {
            self.realign(frame)?;
            if self.config.radio_factors || self.config.plane_factors {
                self.update_factors(engine, frame)?;
            }
        }
        Ok(())
    }

    /// The final alignment (after the map refinement): re-estimated once more over the final
    /// map and trajectory.
    pub fn finish(&mut self) -> Result<(), FuseError> {
        let last = self.slam.poses().len().saturating_sub(1);
        if self.filter.is_some() {
            self.realign(last)?;
        }
        self.all_depth_planes = self.fit_depth_planes(f64::INFINITY)?;
        Ok(())
    }

    /// The fused trajectory in the world frame (every processed frame).
    pub fn world_poses(&self) -> Option<Vec<Pose>> {
        let a = self.alignment.as_ref()?;
        Some(self.slam.poses().iter().map(|p| a.transform * p).collect())
    }

    /// The radio measurements the fusion runs on.
    pub fn measurements(&self) -> &Measurements {
        self.meas
    }

    /// The start position (world frame): a point of the room.
    pub fn start(&self) -> Vector3<f64> {
        self.start
    }

    /// The plane landmarks of the plane factors (visual frame).
    pub fn plane_landmarks(&self) -> &[PlaneLandmark] {
        &self.plane_landmarks
    }
}

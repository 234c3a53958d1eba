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

use crate::align::{
    self, AlignOptions, Alignment, DirectionPair, PairKind, Plane, PlanePair, PointPair,
};
use crate::plane_factors::{self as pf, Axes, PlaneFactorParams, PlaneLandmark};
use crate::planes::{self, FittedPlane, PlaneFitParams, RadioVa, RefineParams, RefinedVa};
use nalgebra::{Isometry3, Matrix3, Point3, Vector3};
use radio::measurement::{Measurements, aoa_direction};
use radio::{AgentPrior, BpParams, BpSlam, Displacement, StepInput, VaEstimate};
use serde::{Deserialize, Serialize};
use splat::engine::Engine;
use splat::lie::Pose;
use splat::slam::Slam;
use std::time::Instant;

/// Fusion parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FuseConfig {
    /// Radio positions become unary factors on the keyframes, and lost or poor frames are
    /// held at the radio position (false: the `--no-radio-factors` ablation).
    pub radio_factors: bool,
    /// The radio filter takes the tracker's orientation through the alignment (false: the
    /// ground-truth orientation plus `orientation_noise_deg`, the `--no-visual-orientation`
    /// ablation and the radio-only baseline's input).
    pub visual_orientation: bool,
    /// Frames used to locate the base station before the first alignment.
    pub boot_frames: usize,
    /// The filter starts once the alignment's rotation standard deviation (root of the trace)
    /// is at most this, degrees: its orientation input's uncertainty becomes the filter's
    /// angle floor for good (office0 160×91: no floor or ceiling in view at frame 9, 11°).
    pub boot_rotation_std_deg: f64,
    /// ... or, whatever the alignment, after this many frames.
    pub boot_max_frames: usize,
    /// Standard deviation of the known start position, metres.
    pub start_std: f64,
    /// Standard deviation of the up direction from a map plane, degrees (added to the fit's).
    pub up_std_deg: f64,
    /// ... and of the first camera's −y when the map has no horizontal plane yet.
    pub upright_std_deg: f64,
    /// A map plane is horizontal when its normal lies within this of the current up, degrees.
    pub horizontal_deg: f64,
    /// Standard deviation per axis of the visual odometry increment given to the filter, m.
    pub odometry_std: f64,
    /// Standard deviation of the tracker's orientation, degrees (added to the alignment's).
    pub orientation_std_deg: f64,
    /// With `visual_orientation` false: noise on the true orientation, degrees.
    pub orientation_noise_deg: f64,
    /// Radius of the filter's uniform start prior around the start position, metres.
    pub prior_radius: f64,
    /// Covariance scale of the radio factors (1: the particle covariance as it is).
    pub factor_scale: f64,
    /// Floor of a radio factor's standard deviation per axis, metres. The radio's error is a
    /// slowly varying bias of a few cm (plus the alignment's), so factors as tight as the
    /// particle covariance bend a visual trajectory that is better than that: room0 160×91
    /// clean, ATE 0.218 cm at a 3 cm floor, 0.147 cm at 10 cm (visual only 0.152 cm), with
    /// the radio filter of then (2.4 cm). With the filter at 0.4–1 cm inside the fused run, 2 cm
    /// was better than 10 cm on room0, room1 and office0 clean (no alignment 0.663 → 0.601,
    /// 0.783 → 0.751, 0.949 → 0.879 cm), lights-off and textureless (SE(3) 0.434 → 0.406,
    /// 0.521 → 0.461 cm).
    pub factor_min_std: f64,
    /// Radio fixes whose standard deviation (root of the mean variance) exceeds this are not
    /// used (neither as factors nor in the alignment), metres.
    pub max_fix_std: f64,
    /// Floor of the standard deviation per axis of a radio position in the alignment, metres
    /// (the particle covariance is far below the filter's real error: room0 160×91, 2.4 cm
    /// RMSE against 2–3 mm reported).
    pub trajectory_std: f64,
    /// Radio position errors are correlated over many frames (a slowly varying bias): the
    /// trajectory pairs weigh together as this many independent ones.
    pub trajectory_effective: f64,
    /// Frames skipped at the start for the radio factors and the alignment's trajectory
    /// pairs (the filter is converging).
    pub settle_frames: usize,
    /// Plane fit of the Gaussian map.
    pub plane_threshold: f64,
    /// Smallest share of the map's Gaussians on a plane.
    pub plane_min_fraction: f64,
    /// Largest angle between a VA's plane and a map plane to pair them, degrees.
    pub va_plane_angle_deg: f64,
    /// Largest offset difference to pair them, metres.
    pub va_plane_offset: f64,
    /// Floor of a VA plane's offset standard deviation in a VA ↔ plane pair, metres. The
    /// filter's VA covariance is far below its real error (room0 160×91: VA planes 0.1–3.7 cm
    /// off the true walls, against a few mm claimed).
    pub va_plane_offset_std: f64,
    /// ... and of its normal, degrees.
    pub va_plane_normal_std_deg: f64,
    /// VA refinement gate, metres.
    pub va_gate: f64,
    /// Also hold frames whose tracking was poor (tracked, but with a high cost) at the radio
    /// position. Off by default: in the dark the tracker still follows the depth (room0
    /// 160×91, 30 dark frames: visual ATE 0.39 cm), far better than a radio fix.
    pub hold_poor: bool,
    /// The world frame's x and y axes run along the room's walls (a building frame, as floor
    /// plans and surveyed base-station coordinates usually are): the largest vertical map plane
    /// then fixes the world yaw, snapped to the nearest axis within `wall_snap_deg`. Off, the
    /// yaw rests on the start position and the base station alone (with one base station 1 m
    /// from the start, as in room0, that is good to about 0.6°).
    pub wall_axes: bool,
    /// Largest yaw correction the wall snap may make, degrees.
    pub wall_snap_deg: f64,
    /// Growth of the visual pose error against the first camera per metre travelled (drift),
    /// as a standard deviation: line-of-sight base-station locations and trajectory pairs
    /// weigh less the further the camera has come. Measured at 160×91 over 100 frames
    /// (0.8 m): room0 1.6 cm, room1 1.3 cm, office0 1.9 cm of position error.
    pub visual_drift_rate: f64,
    /// The up and wall directions come from planes fitted to the measured depth of the
    /// keyframes within this path length of the start, metres: exact up to the keyframe poses,
    /// whose drift is smallest there (the Gaussian means sit up to 2 cm off grazing surfaces
    /// at 160×91, tilting a side wall's normal by 0.4°).
    pub plane_window: f64,
    /// Depth points of the direction planes at most.
    pub depth_plane_points: usize,
    /// Planes of each keyframe's own measured depth become unary factors of the pose graph
    /// (`--no-plane-factors`: off): a plane that matches one of the start window's depth planes
    /// (`depth_planes`) pins the keyframe's rotation and its offset along the normal; a wall or
    /// floor that matches none still pins the rotation to the building axes (with `wall_axes`).
    /// The visual frame's error against the first camera grows with the path (0.48° of yaw
    /// after 1.5 m on room0 300×170), and the start window's planes do not drift.
    pub plane_factors: bool,
    /// Floor of a plane factor's normal standard deviation, degrees.
    pub plane_factor_normal_std_deg: f64,
    /// Floor of a plane factor's offset standard deviation, metres.
    pub plane_factor_offset_std: f64,
    /// Largest angle between a keyframe's plane (at its current pose) and a start-window plane
    /// to pair them, degrees; also the largest angle to a building axis for a direction factor.
    pub plane_factor_angle_deg: f64,
    /// Largest offset difference to pair them, metres.
    pub plane_factor_offset: f64,
    /// Smallest share of a keyframe's depth points on a plane for it to become a factor.
    pub plane_factor_min_fraction: f64,
    /// Inlier distance of the keyframes' plane fits, metres.
    pub plane_factor_threshold: f64,
    /// ... and of their final refits ([`planes::tightened`]), metres.
    pub plane_factor_tight: f64,
    /// Standard deviations (metres, degrees) the tracked pose of a new keyframe keeps against
    /// its plane factors when it is corrected before mapping (room0 160×91 clean: 3 mm and
    /// 0.15°, ATE with no alignment 0.257 cm and 0.199 SE(3); 2 cm and 1°, 0.252 / 0.179).
    pub plane_correction_std: [f64; 2],
    /// Growth of the visual rotation error against the first camera per metre travelled,
    /// degrees (room0: 0.64° after 0.77 m at 160×91, 0.48° after 1.5 m at 300×170): a plane
    /// landmark first seen further along is that much less certain.
    pub visual_rotation_drift_deg_per_m: f64,
    /// Seed of the plane fit and of the orientation noise.
    pub seed: u64,
}

impl Default for FuseConfig {
    fn default() -> Self {
        Self {
            radio_factors: true,
            visual_orientation: true,
            boot_frames: 10,
            boot_rotation_std_deg: 1.0,
            boot_max_frames: 40,
            start_std: 0.01,
            up_std_deg: 0.1,
            upright_std_deg: 5.0,
            horizontal_deg: 20.0,
            odometry_std: 0.003,
            orientation_std_deg: 0.2,
            orientation_noise_deg: 0.5,
            prior_radius: 0.3,
            factor_scale: 1.0,
            factor_min_std: 0.02,
            max_fix_std: 0.1,
            settle_frames: 10,
            trajectory_std: 0.03,
            trajectory_effective: 5.0,
            plane_threshold: 0.015,
            plane_min_fraction: 0.03,
            va_plane_angle_deg: 5.0,
            va_plane_offset: 0.15,
            va_plane_offset_std: 0.02,
            va_plane_normal_std_deg: 1.0,
            va_gate: 0.5,
            hold_poor: false,
            wall_axes: true,
            wall_snap_deg: 10.0,
            visual_drift_rate: 0.02,
            plane_window: 0.3,
            depth_plane_points: 20_000,
            plane_factors: true,
            plane_factor_normal_std_deg: 0.2,
            plane_factor_offset_std: 0.005,
            plane_factor_angle_deg: 3.0,
            plane_factor_offset: 0.04,
            plane_factor_min_fraction: 0.1,
            plane_factor_threshold: 0.015,
            plane_factor_tight: 0.004,
            plane_correction_std: [0.02, 1.0],
            visual_rotation_drift_deg_per_m: 0.5,
            seed: 1,
        }
    }
}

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

/// An [`Alignment`] as plain numbers (a checkpoint's): the transform as [t, q_xyzw], the
/// covariance row-major.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlignmentState {
    transform: [f64; 7],
    covariance: Vec<f64>,
    inliers: Vec<bool>,
    reduced_chi2: f64,
    point_rms: f64,
    point_inliers: usize,
    plane_inliers: usize,
}

impl From<&Alignment> for AlignmentState {
    fn from(a: &Alignment) -> Self {
        Self {
            transform: splat::slam::pose_to_array(&a.transform),
            covariance: (0..36).map(|k| a.covariance[(k / 6, k % 6)]).collect(),
            inliers: a.inliers.clone(),
            reduced_chi2: a.reduced_chi2,
            point_rms: a.point_rms,
            point_inliers: a.point_inliers,
            plane_inliers: a.plane_inliers,
        }
    }
}

impl AlignmentState {
    fn alignment(&self) -> Result<Alignment, FuseError> {
        if self.covariance.len() != 36 {
            return Err(FuseError::Input(format!(
                "checkpoint: an alignment covariance of {} entries, expected 36",
                self.covariance.len()
            )));
        }
        Ok(Alignment {
            transform: splat::slam::pose_from_array(&self.transform),
            covariance: nalgebra::Matrix6::from_row_slice(&self.covariance),
            inliers: self.inliers.clone(),
            reduced_chi2: self.reduced_chi2,
            point_rms: self.point_rms,
            point_inliers: self.point_inliers,
            plane_inliers: self.plane_inliers,
        })
    }
}

/// Everything of a [`Fusion`] but its visual SLAM (checkpointed on its own) and its inputs (the
/// measurements, the PAs, the start position, the true rotations): what a resumed run needs to
/// go on exactly as the uninterrupted one would.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FusionState {
    config: FuseConfig,
    filter: Option<BpSlam>,
    params: BpParams,
    alignment: Option<AlignmentState>,
    alignment_history: Vec<(usize, AlignmentState)>,
    fixes: Vec<Option<RadioFix>>,
    orientations: Vec<[f64; 4]>,
    filtered: usize,
    los: Vec<Vec<([f64; 3], f64)>>,
    path: Vec<f64>,
    bs_visual: Vec<(usize, Vec<Option<Located>>)>,
    planes: Vec<FittedPlane>,
    depth_planes: Vec<FittedPlane>,
    depth_planes_of: Vec<(usize, [f64; 7])>,
    all_depth_planes: Vec<FittedPlane>,
    #[serde(default)]
    plane_landmarks: Vec<PlaneLandmark>,
    #[serde(default)]
    landmarks_seen: usize,
    detected_over_time: Vec<Vec<VaEstimate>>,
    held: Vec<usize>,
    log: Vec<String>,
    timings: FusionTimings,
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

/// Robust location of points: the coordinate-wise median, then the mean of the points within
/// three median absolute deviations (at least 2 cm) of it; with its covariance (spread / n).
pub fn robust_mean(pts: &[Vector3<f64>]) -> Option<(Vector3<f64>, Matrix3<f64>, usize)> {
    let weighted: Vec<(Vector3<f64>, f64)> = pts.iter().map(|p| (*p, 1.0)).collect();
    weighted_robust_mean(&weighted)
}

/// [`robust_mean`] with a weight per point: the outliers go by the same median rule, the mean
/// of the rest is weighted, and its covariance is the weighted spread over the effective
/// number of points (Σw)²/Σw².
pub fn weighted_robust_mean(
    pts: &[(Vector3<f64>, f64)],
) -> Option<(Vector3<f64>, Matrix3<f64>, usize)> {
    if pts.is_empty() {
        return None;
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let m = Vector3::new(
        median(pts.iter().map(|p| p.0.x).collect()),
        median(pts.iter().map(|p| p.0.y).collect()),
        median(pts.iter().map(|p| p.0.z).collect()),
    );
    let mad = median(pts.iter().map(|p| (p.0 - m).norm()).collect()).max(0.02);
    let keep: Vec<&(Vector3<f64>, f64)> = pts
        .iter()
        .filter(|p| (p.0 - m).norm() <= 3.0 * mad && p.1 > 0.0 && p.1.is_finite())
        .collect();
    if keep.is_empty() {
        return None;
    }
    let sw: f64 = keep.iter().map(|p| p.1).sum();
    let sw2: f64 = keep.iter().map(|p| p.1 * p.1).sum();
    let mean = keep.iter().map(|p| p.0 * p.1).sum::<Vector3<f64>>() / sw;
    let mut c = Matrix3::zeros();
    for p in &keep {
        let d = p.0 - mean;
        c += d * d.transpose() * p.1;
    }
    let n_eff = sw * sw / sw2;
    let c = c / sw * (n_eff / (n_eff - 1.0).max(1.0)) / n_eff + Matrix3::identity() * 1e-6;
    Some((mean, c, keep.len()))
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

    /// The state to checkpoint beside [`Slam::checkpoint`].
    pub fn state(&self) -> FusionState {
        FusionState {
            config: self.config.clone(),
            filter: self.filter.clone(),
            params: self.params.clone(),
            alignment: self.alignment.as_ref().map(AlignmentState::from),
            alignment_history: self
                .alignment_history
                .iter()
                .map(|(f, a)| (*f, AlignmentState::from(a)))
                .collect(),
            fixes: self.fixes.clone(),
            orientations: self.orientations.clone(),
            filtered: self.filtered,
            los: self
                .los
                .iter()
                .map(|l| l.iter().map(|(p, s)| ([p.x, p.y, p.z], *s)).collect())
                .collect(),
            path: self.path.clone(),
            bs_visual: self.bs_visual.clone(),
            planes: self.planes.clone(),
            depth_planes: self.depth_planes.clone(),
            depth_planes_of: self
                .depth_planes_of
                .iter()
                .map(|(f, p)| (*f, splat::slam::pose_to_array(p)))
                .collect(),
            all_depth_planes: self.all_depth_planes.clone(),
            plane_landmarks: self.plane_landmarks.clone(),
            landmarks_seen: self.landmarks_seen,
            detected_over_time: self.detected_over_time.clone(),
            held: self.held.clone(),
            log: self.log.clone(),
            timings: self.timings.clone(),
            rng: self.rng.clone(),
        }
    }

    /// A run resumed from a checkpoint: `state` from [`Fusion::state`], `slam` restored from
    /// its own checkpoint, and the same inputs as [`Fusion::new`] was given.
    pub fn resume(
        state: FusionState,
        slam: Slam,
        meas: &'m Measurements,
        start: Vector3<f64>,
        truth_rotations: Option<Vec<nalgebra::UnitQuaternion<f64>>>,
    ) -> Result<Self, FuseError> {
        let mut f = Self::new(
            state.config,
            slam,
            state.params,
            meas,
            start,
            truth_rotations,
        )?;
        if state.los.len() != f.pas.len() || state.filtered > f.slam.poses.len() {
            return Err(FuseError::Input(format!(
                "checkpoint: {} base stations and {} filtered frames, against {} base stations and {} frames",
                state.los.len(),
                state.filtered,
                f.pas.len(),
                f.slam.poses.len()
            )));
        }
        f.filter = state.filter;
        f.alignment = state
            .alignment
            .as_ref()
            .map(|a| a.alignment())
            .transpose()?;
        f.alignment_history = state
            .alignment_history
            .iter()
            .map(|(k, a)| Ok((*k, a.alignment()?)))
            .collect::<Result<_, FuseError>>()?;
        f.fixes = state.fixes;
        f.orientations = state.orientations;
        f.filtered = state.filtered;
        f.los = state
            .los
            .iter()
            .map(|l| l.iter().map(|(p, s)| (Vector3::from(*p), *s)).collect())
            .collect();
        f.path = state.path;
        f.bs_visual = state.bs_visual;
        f.planes = state.planes;
        f.depth_planes = state.depth_planes;
        f.depth_planes_of = state
            .depth_planes_of
            .iter()
            .map(|(k, p)| (*k, splat::slam::pose_from_array(p)))
            .collect();
        f.all_depth_planes = state.all_depth_planes;
        f.plane_landmarks = state.plane_landmarks;
        f.landmarks_seen = state.landmarks_seen;
        f.detected_over_time = state.detected_over_time;
        f.held = state.held;
        f.log = state.log;
        f.timings = state.timings;
        f.rng = state.rng;
        Ok(f)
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
        if frame != self.slam.poses.len() {
            return Err(FuseError::Input(format!(
                "frame {frame} out of order (expected {})",
                self.slam.poses.len()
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
                    cam: self.slam.cam,
                    landmarks: self.plane_landmarks.clone(),
                    axes: self.alignment.as_ref().and_then(|a| self.axes(a)),
                    params: self.plane_factor_params(),
                    sigma: self.config.plane_correction_std,
                    huber: self.slam.config.backend.prior_huber,
                    keyframe: self.slam.keyframes.len(),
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
            && self.keyframe_planes.len() + 1 == self.slam.keyframes.len()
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
            _ => (self.slam.poses[frame].translation.vector
                - self.slam.poses[frame - 1].translation.vector)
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

    fn hold_by_radio(&mut self, frame: usize, tracked: bool) {
        let (Some(a), Some(Some(fix))) = (&self.alignment, self.fixes.get(frame)) else {
            return;
        };
        if fix.std() > self.config.max_fix_std {
            return;
        }
        let a = a.transform;
        let pw = Vector3::from(fix.position);
        let p = a.inverse() * Point3::from(pw);
        let rot = self.radio_rotation(frame, &pw).map(|r_wc| {
            let q = a.rotation.inverse() * r_wc;
            [q.i, q.j, q.k, q.w]
        });
        if self.slam.hold_last_frame([p.x, p.y, p.z], rot) {
            self.held.push(frame);
            self.log.push(format!(
                "frame {frame}: tracking {}; held at the radio position ({:.1} cm std), rotation {}",
                if tracked { "poor" } else { "lost" },
                100.0 * fix.std(),
                if rot.is_some() {
                    "from the angles of arrival"
                } else {
                    "kept (too few paths)"
                }
            ));
        }
    }

    /// The camera rotation (body → world) from frame `frame`'s angles of arrival: each
    /// component is matched to the PA or detected VA whose distance from `p` best explains its
    /// range, and Wahba's problem is solved over the directions.
    pub fn radio_rotation(
        &self,
        frame: usize,
        p: &Vector3<f64>,
    ) -> Option<nalgebra::UnitQuaternion<f64>> {
        let f = self.filter.as_ref()?;
        let vas = f.detected();
        let mut pairs = Vec::new();
        for m in &self.meas.frames[frame].measurements {
            let Some(aoa) = m.aoa else { continue };
            let mut cands: Vec<Vector3<f64>> = vec![self.pas[m.pa]];
            cands.extend(
                vas.iter()
                    .filter(|v| v.pa == m.pa)
                    .map(|v| Vector3::from(v.position)),
            );
            let best = cands
                .iter()
                .map(|c| ((c - p).norm() - m.distance, c))
                .min_by(|x, y| x.0.abs().total_cmp(&y.0.abs()));
            if let Some((e, c)) = best {
                let tol = 3.0 * m.var_distance.sqrt() + 0.05;
                if e.abs() <= tol {
                    let u = to_v(aoa_direction(aoa.az, aoa.el));
                    let w = 1.0 / (aoa.var_az + aoa.var_el + 1e-6);
                    pairs.push((u, (c - p).normalize(), w));
                }
            }
        }
        align::wahba(&pairs)
    }

    /// The LOS path of each PA in this frame (its shortest component with an angle) locates
    /// the PA in the visual frame: a_v = c_v + d·R_vc·u.
    fn collect_los(&mut self, frame: usize) {
        let pose = self.slam.poses[frame];
        for (j, list) in self.los.iter_mut().enumerate() {
            let los = self.meas.frames[frame]
                .measurements
                .iter()
                .filter(|m| m.pa == j && m.aoa.is_some())
                .min_by(|a, b| a.distance.total_cmp(&b.distance));
            if let Some(m) = los {
                let a = m.aoa.expect("filtered");
                let u = to_v(aoa_direction(a.az, a.el));
                list.push((
                    pose.translation.vector + pose.rotation * u * m.distance,
                    self.path[frame],
                ));
            }
        }
    }

    fn start_filter(&mut self) -> Result<(), FuseError> {
        let s = self.start;
        let prior = AgentPrior {
            position: glam::DVec3::new(s.x, s.y, s.z),
            position_radius: self.config.prior_radius,
            velocity: glam::DVec3::ZERO,
            velocity_radius: 0.1,
        };
        let mut params = self.params.clone();
        // The orientation input's uncertainty goes into the angle floor.
        let o = if self.config.visual_orientation {
            let rot = self
                .alignment
                .as_ref()
                .map(|a| a.rotation_covariance().trace().max(0.0).sqrt())
                .unwrap_or(0.0);
            rot.hypot(self.config.orientation_std_deg.to_radians())
        } else {
            self.config.orientation_noise_deg.to_radians()
        };
        params.angle_std_floor = params.angle_std_floor.hypot(o);
        let pas: Vec<glam::DVec3> = self
            .pas
            .iter()
            .map(|p| glam::DVec3::new(p.x, p.y, p.z))
            .collect();
        let f = BpSlam::new(params, 3, &pas, prior).map_err(|e| FuseError::Radio {
            frame: 0,
            message: e.to_string(),
        })?;
        self.log.push(format!(
            "radio filter started ({} particles, angle floor {:.3} deg)",
            f.params().particles,
            f.params().angle_std_floor.to_degrees()
        ));
        self.filter = Some(f);
        Ok(())
    }

    fn radio_step(&mut self, k: usize) -> Result<(), FuseError> {
        let mf = &self.meas.frames[k];
        let dt = if k == 0 {
            0.0
        } else {
            mf.timestamp - self.meas.frames[k - 1].timestamp
        };
        let good = |i: usize| self.slam.log.get(i).is_some_and(|l| l.tracked && !l.poor);
        // A frame the tracker lost has no orientation to give: the filter takes its ranges only.
        let lost =
            self.config.visual_orientation && self.slam.log.get(k).is_some_and(|l| !l.tracked);
        let (orientation, displacement) = match &self.alignment {
            Some(a) => {
                let r = a.transform.rotation;
                let disp = (k > 0 && good(k) && good(k - 1)).then(|| {
                    let d = r
                        * (self.slam.poses[k].translation.vector
                            - self.slam.poses[k - 1].translation.vector);
                    Displacement {
                        delta: glam::DVec3::new(d.x, d.y, d.z),
                        std: self.config.odometry_std,
                    }
                });
                let q = if self.config.visual_orientation {
                    r * self.slam.poses[k].rotation
                } else {
                    self.noisy_truth(k)
                };
                (q, disp)
            }
            None => (self.noisy_truth(k), None),
        };
        let m = orientation.to_rotation_matrix();
        let m = m.matrix();
        let rot = glam::DMat3::from_cols_array(&[
            m[(0, 0)],
            m[(1, 0)],
            m[(2, 0)],
            m[(0, 1)],
            m[(1, 1)],
            m[(2, 1)],
            m[(0, 2)],
            m[(1, 2)],
            m[(2, 2)],
        ]);
        let ranges: Vec<radio::Measurement>;
        let measurements = if lost {
            ranges = mf
                .measurements
                .iter()
                .map(|m| radio::Measurement { aoa: None, ..*m })
                .collect();
            &ranges[..]
        } else {
            &mf.measurements[..]
        };
        let filter = self.filter.as_mut().expect("started");
        let t0 = Instant::now();
        let rep = filter
            .step(&StepInput {
                dt,
                orientation: (!lost).then_some(rot),
                measurements,
                displacement,
            })
            .map_err(|e| FuseError::Radio {
                frame: k,
                message: e.to_string(),
            })?;
        self.timings
            .radio_step_ms
            .push(t0.elapsed().as_secs_f64() * 1e3);
        let fix = RadioFix {
            position: rep.position,
            covariance: rep.covariance,
        };
        if self.fixes.len() <= k {
            self.fixes.resize(k + 1, None);
        }
        self.fixes[k] = Some(fix);
        let q = orientation.quaternion();
        self.orientations.push([q.i, q.j, q.k, q.w]);
        self.detected_over_time.push(filter.detected());
        self.filtered = k + 1;
        Ok(())
    }

    fn noisy_truth(&mut self, k: usize) -> nalgebra::UnitQuaternion<f64> {
        let q = self
            .truth_rotations
            .as_ref()
            .and_then(|t| t.get(k).copied())
            .unwrap_or_else(nalgebra::UnitQuaternion::identity);
        let s = self.config.orientation_noise_deg.to_radians();
        let v = Vector3::new(self.rng.normal(), self.rng.normal(), self.rng.normal()) * s;
        nalgebra::UnitQuaternion::from_scaled_axis(v) * q
    }

    /// Visual-frame up: the normal of the largest map plane within `horizontal_deg` of the
    /// current up guess, with its standard deviation (radians).
    fn map_up(&self, guess: &Vector3<f64>) -> Option<(Vector3<f64>, f64)> {
        let lim = self.config.horizontal_deg.to_radians().cos();
        self.depth_planes
            .iter()
            .filter(|p| Vector3::from(p.normal).dot(guess).abs() >= lim)
            .max_by_key(|p| p.inliers)
            .map(|p| {
                let n = Vector3::from(p.normal);
                let n = if n.dot(guess) < 0.0 { -n } else { n };
                (n, p.normal_std.hypot(self.config.up_std_deg.to_radians()))
            })
    }

    /// Every vertical depth plane with at least a tenth of the largest one's inliers, its
    /// normal paired with the world axis (±x or ±y) nearest its image under `t`, when that is
    /// within `wall_snap_deg` of yaw; with the mean yaw change.
    fn wall_directions(
        &self,
        t: &Isometry3<f64>,
        up_v: &Vector3<f64>,
    ) -> Option<(Vec<DirectionPair>, f64)> {
        let vertical = 5f64.to_radians().sin();
        let walls: Vec<&FittedPlane> = self
            .depth_planes
            .iter()
            .filter(|p| Vector3::from(p.normal).dot(up_v).abs() <= vertical)
            .collect();
        let largest = walls.iter().map(|p| p.inliers).max()?;
        let quarter = std::f64::consts::FRAC_PI_2;
        let mut pairs = Vec::new();
        let mut changes = 0.0;
        for wall in walls.iter().filter(|p| p.inliers * 10 >= largest) {
            let nv = Vector3::from(wall.normal);
            let nw = t.rotation * nv;
            let yaw = nw.y.atan2(nw.x);
            let snap = (yaw / quarter).round() * quarter;
            let change = snap - yaw;
            if change.abs() > self.config.wall_snap_deg.to_radians() {
                continue;
            }
            let h = (nw.x * nw.x + nw.y * nw.y).sqrt();
            pairs.push(DirectionPair {
                visual: nv,
                world: Vector3::new(snap.cos() * h, snap.sin() * h, nw.z).normalize(),
                std: wall.normal_std.hypot(self.config.up_std_deg.to_radians()),
            });
            changes += change.to_degrees();
        }
        let n = pairs.len() as f64;
        (!pairs.is_empty()).then(|| (pairs, changes / n))
    }

    /// Fits planes to the measured depth of the keyframes within `window` metres of path from
    /// the start (visual frame, at the keyframes' current poses).
    pub fn fit_depth_planes(&self, window: f64) -> Vec<FittedPlane> {
        let cam = &self.slam.cam;
        let (w, h) = (cam.width as usize, cam.height as usize);
        let kfs: Vec<&splat::map::Keyframe> = self.window_keyframes(window).collect();
        if kfs.is_empty() || w * h == 0 {
            return Vec::new();
        }
        let per = (self.config.depth_plane_points / kfs.len()).max(1);
        let mut pts = Vec::new();
        for kf in &kfs {
            pts.extend(
                pf::camera_points(cam, &kf.depth, per)
                    .into_iter()
                    .map(|p| (kf.c2w * Point3::from(p)).coords),
            );
        }
        planes::fit_planes(&pts, &self.plane_params())
    }

    /// The keyframes within `window` metres of path from the start.
    fn window_keyframes(&self, window: f64) -> impl Iterator<Item = &splat::map::Keyframe> {
        self.slam
            .keyframes
            .iter()
            .filter(move |kf| self.path.get(kf.frame).is_some_and(|s| *s <= window))
    }

    /// The plane fit's options from the configuration.
    fn plane_params(&self) -> PlaneFitParams {
        PlaneFitParams {
            threshold: self.config.plane_threshold,
            min_fraction: self.config.plane_min_fraction,
            seed: self.config.seed,
            ..Default::default()
        }
    }

    /// Fits the map's planes (visual frame).
    pub fn fit_map_planes(&mut self) {
        let t0 = Instant::now();
        let g = &self.slam.map.gaussians;
        let pts: Vec<Vector3<f64>> = (0..g.len())
            .filter(|&i| 1.0 / (1.0 + (-f64::from(g.opacity_logits[i])).exp()) >= 0.5)
            .map(|i| {
                let m = g.means[i];
                Vector3::new(f64::from(m[0]), f64::from(m[1]), f64::from(m[2]))
            })
            .collect();
        self.planes = planes::fit_planes(&pts, &self.plane_params());
        self.timings
            .plane_fit_ms
            .push(t0.elapsed().as_secs_f64() * 1e3);
    }

    /// The VA ↔ plane pairs under the alignment `a`: each detected VA's bisector plane (world)
    /// paired with the depth plane (mapped to the world) nearest in angle and offset.
    pub fn va_plane_pairs(&self, a: &Isometry3<f64>) -> Vec<PlanePair> {
        let Some(f) = &self.filter else {
            return Vec::new();
        };
        let mut out = Vec::new();
        for v in f.detected() {
            let pa = self.pas[v.pa];
            let p = Vector3::from(v.position);
            let Some(vp) = planes::plane_of_va(&pa, &p) else {
                continue;
            };
            let dist = (p - pa).norm();
            let c = mat3(&v.covariance);
            let sv = (c.trace() / 3.0).max(1e-8).sqrt();
            let best = self
                .depth_planes
                .iter()
                .map(|fp| fp.plane())
                .map(|pl| (pl, pl.transformed(a)))
                .filter(|(_, w)| w.angle_to(&vp) <= self.config.va_plane_angle_deg.to_radians())
                .map(|(pl, w)| {
                    let w = if w.normal.dot(&vp.normal) < 0.0 {
                        w.flipped()
                    } else {
                        w
                    };
                    ((w.offset - vp.offset).abs(), pl)
                })
                .filter(|(d, _)| *d <= self.config.va_plane_offset)
                .min_by(|x, y| x.0.total_cmp(&y.0));
            if let Some((_, pl)) = best {
                out.push(PlanePair {
                    visual: pl,
                    world: vp,
                    normal_std: (sv / dist.max(0.1))
                        .max(self.config.va_plane_normal_std_deg.to_radians()),
                    offset_std: (0.5 * sv).max(self.config.va_plane_offset_std),
                });
            }
        }
        out
    }

    /// Re-estimates the alignment from everything so far (the first call bootstraps it and
    /// starts the filter).
    fn realign(&mut self, frame: usize) -> Result<(), FuseError> {
        let t0 = Instant::now();
        self.fit_map_planes();
        let window: Vec<(usize, Pose)> = self
            .window_keyframes(self.config.plane_window)
            .map(|kf| (kf.frame, kf.c2w))
            .collect();
        if window != self.depth_planes_of {
            self.depth_planes = self.fit_depth_planes(self.config.plane_window);
            self.depth_planes_of = window;
        }
        let c = &self.config;
        let mut points = Vec::new();
        // The start: the visual origin of frame 0 is the known start position.
        points.push(PointPair {
            visual: self.slam.poses[0].translation.vector,
            world: self.start,
            covariance: Matrix3::identity() * c.start_std * c.start_std,
            label: PairKind::Start,
        });
        // The base stations located from line-of-sight paths.
        let mut located = Vec::new();
        // The visual frame is the first camera's: a pose's error against it grows with the path
        // travelled (drift), so later line-of-sight locations weigh less.
        let drift = |s: f64| (c.visual_drift_rate * s).powi(2);
        for (j, list) in self.los.iter().enumerate() {
            let weighted: Vec<(Vector3<f64>, f64)> = list
                .iter()
                .map(|(p, s)| (*p, 1.0 / (2.5e-5 + drift(*s))))
                .collect();
            let loc = weighted_robust_mean(&weighted);
            located.push(loc.map(|(m, _, n)| ([m.x, m.y, m.z], n)));
            if let Some((m, cov, n)) = loc
                && n >= 3
            {
                // The spread of a per-frame location is dominated by the angle error; a
                // floor of 5 mm keeps a short burst from claiming too much.
                let cov = cov + Matrix3::identity() * 2.5e-5;
                let w_cov = match &self.alignment {
                    Some(a) => {
                        let r = a.transform.rotation.to_rotation_matrix().into_inner();
                        r * cov * r.transpose()
                    }
                    None => cov,
                };
                points.push(PointPair {
                    visual: m,
                    world: self.pas[j],
                    covariance: w_cov,
                    label: PairKind::BaseStation,
                });
            }
        }
        self.bs_visual.push((frame, located));
        // Time-synchronised positions.
        let usable: Vec<(usize, RadioFix)> = self
            .fixes
            .iter()
            .enumerate()
            .filter_map(|(k, f)| f.map(|f| (k, f)))
            .filter(|(k, f)| {
                *k >= c.settle_frames
                    && f.std() <= c.max_fix_std
                    && self.slam.log.get(*k).is_some_and(|l| l.tracked && !l.poor)
            })
            .collect();
        let inflate = (usable.len() as f64 / c.trajectory_effective.max(1.0)).max(1.0);
        for (k, fix) in &usable {
            let cov = mat3(&fix.covariance);
            let floor = c.trajectory_std * c.trajectory_std;
            let cov = if cov.trace() / 3.0 < floor {
                Matrix3::identity() * floor
            } else {
                cov
            } + Matrix3::identity() * drift(self.path[*k]);
            points.push(PointPair {
                visual: self.slam.poses[*k].translation.vector,
                world: Vector3::from(fix.position),
                covariance: cov * inflate,
                label: PairKind::Trajectory,
            });
        }
        // Up.
        let up_guess = match &self.alignment {
            Some(a) => a.transform.rotation.inverse() * Vector3::z(),
            None => self.slam.poses[0].rotation * Vector3::new(0.0, -1.0, 0.0),
        };
        // Up from the depth planes.
        let (up, up_std, from_map) = match self.map_up(&up_guess) {
            Some((n, s)) => (n, s, true),
            None => (up_guess, c.upright_std_deg.to_radians(), false),
        };
        let mut dirs = vec![DirectionPair {
            visual: up,
            world: Vector3::z(),
            std: up_std,
        }];
        let plane_pairs = match &self.alignment {
            Some(a) => self.va_plane_pairs(&a.transform),
            None => Vec::new(),
        };
        // With the tracker's orientation in the filter, the radio positions and VAs inherit the
        // current alignment's rotation (with one PA, rotating everything about it changes no
        // measurement): they cannot inform the rotation, only the translation. The rotation
        // then comes from the start, the base station(s) and up alone.
        let opts = AlignOptions::default();
        let solve = |dirs: &[DirectionPair]| {
            if c.visual_orientation {
                let anchors: Vec<PointPair> = points
                    .iter()
                    .filter(|p| p.label != PairKind::Trajectory)
                    .copied()
                    .collect();
                align::estimate(&anchors, &[], dirs, &opts)
                    .and_then(|r| align::refine_translation(&r, &points, &plane_pairs, &opts))
            } else {
                align::estimate(&points, &plane_pairs, dirs, &opts)
            }
        };
        let mut est = solve(&dirs);
        let mut snapped = None;
        if c.wall_axes
            && let Ok(first) = &est
            && let Some(d) = self.wall_directions(&first.transform, &up)
        {
            snapped = Some((d.0.len(), d.1));
            dirs.extend(d.0);
            est = solve(&dirs);
        }
        self.timings.align_ms.push(t0.elapsed().as_secs_f64() * 1e3);
        match est {
            Ok(a) => {
                let (st, sr) = a.std();
                let counts = |k: PairKind| {
                    points
                        .iter()
                        .zip(&a.inliers)
                        .filter(|(p, i)| p.label == k && **i)
                        .count()
                };
                self.log.push(format!(
                    "frame {frame}: alignment from {} trajectory pairs, {} base station(s), start, up from {} ({:.2} deg), {}, {}/{} VA-plane pairs: std {:.2} mm / {:.3} deg, reduced chi2 {:.2}",
                    counts(PairKind::Trajectory),
                    counts(PairKind::BaseStation),
                    if from_map { "a depth plane" } else { "the first camera" },
                    up_std.to_degrees(),
                    match snapped {
                        Some((n, y)) => format!("yaw from {n} wall(s) on the axes ({y:+.2} deg)"),
                        None => "no wall axis".into(),
                    },
                    a.plane_inliers,
                    plane_pairs.len(),
                    1e3 * (st[0] * st[0] + st[1] * st[1] + st[2] * st[2]).sqrt(),
                    (sr[0] * sr[0] + sr[1] * sr[1] + sr[2] * sr[2]).sqrt().to_degrees(),
                    a.reduced_chi2
                ));
                let rot_std = a.rotation_covariance().trace().max(0.0).sqrt();
                self.alignment = Some(a.clone());
                self.alignment_history.push((frame, a));
                if self.filter.is_none()
                    && (rot_std <= c.boot_rotation_std_deg.to_radians()
                        || frame + 1 >= c.boot_max_frames)
                {
                    self.start_filter()?;
                }
                Ok(())
            }
            Err(e) => {
                self.log
                    .push(format!("frame {frame}: no alignment yet ({e})"));
                Ok(())
            }
        }
    }

    /// Puts the radio fix of every keyframe (mapped into the visual frame) on the pose graph
    /// and optimises it.
    fn update_factors(&mut self, engine: &Engine, frame: usize) -> Result<(), FuseError> {
        let Some(a) = self.alignment.clone() else {
            return Ok(());
        };
        let t0 = Instant::now();
        let inv = a.transform.inverse();
        let rinv = inv.rotation.to_rotation_matrix();
        let c = &self.config;
        let mut set = 0;
        if c.plane_factors {
            set += self.set_plane_factors(&a, frame)?;
        }
        let c = &self.config;
        // The keyframes' frame indices only: cloning the keyframes would copy their images.
        let frames: Vec<usize> = self.slam.keyframes.iter().map(|kf| kf.frame).collect();
        for (k, &frame_k) in frames.iter().enumerate() {
            if !c.radio_factors {
                break;
            }
            let Some(Some(fix)) = self.fixes.get(frame_k) else {
                continue;
            };
            if frame_k < c.settle_frames || k == 0 || fix.std() > c.max_fix_std {
                continue;
            }
            let pw = Vector3::from(fix.position);
            let pv = inv * Point3::from(pw);
            // Covariance in the world: the radio's (scaled) plus the alignment's at that point;
            // rotated into the visual frame.
            let cw = mat3(&fix.covariance) * c.factor_scale
                + a.point_covariance(&pv.coords)
                + Matrix3::identity() * c.factor_min_std * c.factor_min_std;
            let cv = rinv.matrix() * cw * rinv.matrix().transpose();
            self.slam
                .set_keyframe_prior(k, [pv.x, pv.y, pv.z], row9(&cv))
                .map_err(|e| FuseError::Slam {
                    frame,
                    message: e.to_string(),
                })?;
            set += 1;
        }
        if set > 0 {
            let mut log = self
                .slam
                .log
                .last()
                .cloned()
                .expect("a frame was processed");
            self.slam
                .optimise_with_priors(engine, &mut log)
                .map_err(|e| FuseError::Slam {
                    frame,
                    message: e.to_string(),
                })?;
            for n in log
                .notes
                .iter()
                .skip(self.slam.log.last().map_or(0, |l| l.notes.len()))
            {
                self.log.push(format!("frame {frame}: {n}"));
            }
            *self.slam.log.last_mut().expect("a frame was processed") = log;
        }
        self.timings
            .factor_ms
            .push(t0.elapsed().as_secs_f64() * 1e3);
        Ok(())
    }

    /// The plane factors' options from the configuration.
    fn plane_factor_params(&self) -> PlaneFactorParams {
        let c = &self.config;
        PlaneFactorParams {
            fit: PlaneFitParams {
                min_fraction: c.plane_factor_min_fraction,
                threshold: c.plane_factor_threshold,
                ..self.plane_params()
            },
            tight: c.plane_factor_tight,
            angle: c.plane_factor_angle_deg.to_radians(),
            offset: c.plane_factor_offset,
            normal_std: c.plane_factor_normal_std_deg.to_radians(),
            offset_std: c.plane_factor_offset_std,
            points: c.depth_plane_points / 4,
        }
    }

    /// The building axes in the visual frame under the alignment `a` (with `wall_axes`).
    fn axes(&self, a: &Alignment) -> Option<Axes> {
        self.config.wall_axes.then(|| {
            let rinv = a.transform.rotation.inverse();
            Axes {
                directions: [Vector3::x(), Vector3::y(), Vector3::z()]
                    .iter()
                    .flat_map(|v| [rinv * v, -(rinv * v)])
                    .collect(),
                std: (a.rotation_covariance().trace() / 3.0).max(0.0).sqrt(),
            }
        })
    }

    /// Puts the planes of every keyframe's own depth on the pose graph (see
    /// [`crate::plane_factors`]); returns how many. A new keyframe's planes that match no
    /// landmark become landmarks where the keyframe now is.
    fn set_plane_factors(&mut self, a: &Alignment, frame: usize) -> Result<usize, FuseError> {
        let p = self.plane_factor_params();
        while self.keyframe_planes.len() < self.slam.keyframes.len() {
            let kf = &self.slam.keyframes[self.keyframe_planes.len()];
            self.keyframe_planes
                .push(pf::keyframe_planes(&self.slam.cam, &kf.depth, &p));
        }
        let rot_drift = self.config.visual_rotation_drift_deg_per_m.to_radians();
        for k in self.landmarks_seen..self.slam.keyframes.len() {
            let kf = &self.slam.keyframes[k];
            let s_path = self.path.get(kf.frame).copied().unwrap_or(0.0);
            pf::new_landmarks(
                k,
                &self.keyframe_planes[k],
                &kf.c2w,
                &mut self.plane_landmarks,
                rot_drift * s_path,
                self.config.visual_drift_rate * s_path,
                &p,
            );
        }
        self.landmarks_seen = self.slam.keyframes.len();
        let axes = self.axes(a);
        let (mut total, mut with_offset, mut worst_offset, mut worst_angle) =
            (0, 0, 0.0f64, 0.0f64);
        for k in 1..self.slam.keyframes.len() {
            let kf = &self.slam.keyframes[k];
            let out = pf::factors_for(
                k,
                &self.keyframe_planes[k],
                &kf.c2w,
                &self.plane_landmarks,
                axes.as_ref(),
                &p,
            );
            for f in &out {
                let n = kf.c2w.rotation * Vector3::from(f.observed_normal);
                let r = Vector3::from(f.reference_normal);
                worst_angle = worst_angle.max(n.dot(&r).min(1.0).acos());
                if let Some(d) = f.reference_offset {
                    with_offset += 1;
                    let seen = f.observed_offset + n.dot(&kf.c2w.translation.vector);
                    worst_offset = worst_offset.max((seen - d).abs());
                }
            }
            total += out.len();
            self.slam
                .set_keyframe_planes(k, out)
                .map_err(|e| FuseError::Slam {
                    frame,
                    message: e.to_string(),
                })?;
        }
        self.log.push(format!(
            "frame {frame}: {total} plane factors ({with_offset} on {} landmarks, the rest on the building axes); before the optimisation the largest offset error {:.2} mm, angle {:.3} deg",
            self.plane_landmarks.len(),
            1e3 * worst_offset,
            worst_angle.to_degrees()
        ));
        Ok(total)
    }

    /// The final alignment (after the map refinement): re-estimated once more over the final
    /// map and trajectory.
    pub fn finish(&mut self) -> Result<(), FuseError> {
        let last = self.slam.poses.len().saturating_sub(1);
        if self.filter.is_some() {
            self.realign(last)?;
        }
        self.all_depth_planes = self.fit_depth_planes(f64::INFINITY);
        Ok(())
    }

    /// The fused trajectory in the world frame (every processed frame).
    pub fn world_poses(&self) -> Option<Vec<Pose>> {
        let a = self.alignment.as_ref()?;
        Some(self.slam.poses.iter().map(|p| a.transform * p).collect())
    }

    /// Each plane of the Gaussian map (visual frame), with the geometry of the matching plane
    /// of the keyframes' measured depth where there is one: the Gaussian means sit off grazing
    /// surfaces (office0 160×91: the far wall's Gaussian plane 7.5 cm off, doubled in its mirror
    /// image). Of the matching depth planes the outermost, seen from the first camera (inside
    /// the room): the wall rather than a rug or a painting on it.
    pub fn wall_planes(&self) -> Vec<(Plane, Option<Plane>)> {
        let depth: Vec<Plane> = self.all_depth_planes.iter().map(|d| d.plane()).collect();
        let origin = Vector3::zeros();
        self.planes
            .iter()
            .map(|p| {
                let g = p.plane();
                (g, planes::outermost_same_wall(&g, &depth, &origin))
            })
            .collect()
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

    /// The filter's detected VAs (world frame).
    pub fn radio_vas(&self) -> Vec<RadioVa> {
        self.filter
            .as_ref()
            .map(|f| {
                f.detected()
                    .iter()
                    .map(|v| RadioVa {
                        pa: v.pa,
                        id: v.id,
                        existence: v.existence,
                        position: Vector3::from(v.position),
                        covariance: v.covariance,
                    })
                    .collect()
            })
            .unwrap_or_default()
    }

    /// The planes the VA map mirrors in (world frame): each Gaussian-map plane with its
    /// keyframe-depth geometry where there is one (see [`Self::wall_planes`]), then each plane
    /// landmark that none of those is (a wall the Gaussian map's fit missed, e.g. a floor under
    /// furniture), with its source.
    pub fn va_planes(&self) -> Vec<(Plane, crate::va_map::PlaneSource)> {
        use crate::va_map::PlaneSource;
        let Some(a) = &self.alignment else {
            return Vec::new();
        };
        let mut out: Vec<(Plane, PlaneSource)> = self
            .wall_planes()
            .iter()
            .map(|(g, d)| {
                (
                    d.unwrap_or(*g).transformed(&a.transform),
                    PlaneSource::Visual,
                )
            })
            .collect();
        for l in &self.plane_landmarks {
            let p = l.plane().transformed(&a.transform);
            let known = out
                .iter()
                .any(|(q, _)| planes::same_plane(&p, q, 5f64.to_radians(), 0.1));
            if !known {
                out.push((p, PlaneSource::Landmark));
            }
        }
        out
    }

    /// The VA map refined against the map's planes (world frame).
    pub fn refined_vas(&self) -> Vec<RefinedVa> {
        let (Some(_), Some(a)) = (&self.filter, &self.alignment) else {
            return Vec::new();
        };
        let world_planes: Vec<Plane> = self
            .wall_planes()
            .iter()
            .map(|(g, d)| d.unwrap_or(*g).transformed(&a.transform))
            .collect();
        let vas = self.radio_vas();
        planes::refine_vas(
            &vas,
            &self.pas,
            &world_planes,
            &RefineParams {
                gate: self.config.va_gate,
                inside: Some(self.start),
                ..Default::default()
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robust_mean_ignores_outliers() {
        let mut pts: Vec<Vector3<f64>> = (0..20)
            .map(|i| {
                Vector3::new(
                    1.0 + 0.001 * (i % 5) as f64,
                    2.0,
                    3.0 - 0.001 * (i % 3) as f64,
                )
            })
            .collect();
        pts.push(Vector3::new(5.0, 5.0, 5.0));
        pts.push(Vector3::new(-4.0, 2.0, 3.0));
        let (m, c, n) = robust_mean(&pts).expect("points");
        assert_eq!(n, 20);
        assert!((m - Vector3::new(1.002, 2.0, 2.999)).norm() < 1e-3, "{m}");
        assert!(c.trace() < 1e-4);
    }

    #[test]
    fn weights_pull_the_robust_mean_and_outliers_still_go() {
        // Ten points at x = 0 of weight 9 and ten at x = 0.01 of weight 1: the mean sits at
        // 0.001; an outlier of any weight is dropped.
        let mut pts: Vec<(Vector3<f64>, f64)> = (0..10)
            .map(|_| (Vector3::zeros(), 9.0))
            .chain((0..10).map(|_| (Vector3::new(0.01, 0.0, 0.0), 1.0)))
            .collect();
        pts.push((Vector3::new(3.0, 0.0, 0.0), 1e6));
        let (m, c, n) = weighted_robust_mean(&pts).expect("points");
        assert_eq!(n, 20);
        assert!((m.x - 0.001).abs() < 1e-12, "{m}");
        assert!(c[(0, 0)] > 0.0 && c[(0, 0)] < 1e-5);
        // Equal weights give the plain robust mean.
        let plain: Vec<Vector3<f64>> = pts.iter().map(|p| p.0).collect();
        let (m1, _, n1) = robust_mean(&plain).expect("points");
        assert_eq!(n1, 20);
        assert!((m1.x - 0.005).abs() < 1e-12);
        assert!(weighted_robust_mean(&[]).is_none());
    }
}

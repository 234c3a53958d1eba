//! Checkpointing a fused run: its state as plain numbers ([`FusionState`]) and the resumed run
//! that goes on exactly as the uninterrupted one would.

use super::{FuseConfig, FuseError, Fusion, FusionTimings, Located, RadioFix};
use crate::align::Alignment;
use crate::plane_factors::PlaneLandmark;
use crate::planes::FittedPlane;
use nalgebra::Vector3;
use radio::measurement::Measurements;
use radio::{BpParams, BpSlam, VaEstimate};
use serde::{Deserialize, Serialize};
use splat::slam::Slam;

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

impl<'m> Fusion<'m> {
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
        if state.los.len() != f.pas.len() || state.filtered > f.slam.poses().len() {
            return Err(FuseError::Input(format!(
                "checkpoint: {} base stations and {} filtered frames, against {} base stations and {} frames",
                state.los.len(),
                state.filtered,
                f.pas.len(),
                f.slam.poses().len()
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
}

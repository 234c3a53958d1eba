//! External information on the pipeline's state: position fixes ([`KeyframePrior`]) and plane
//! observations ([`KeyframePlane`]) on keyframes, which the pose graph takes as unary factors,
//! and an outside fix of the last frame's pose when tracking could not give one.

use super::{Slam, SlamError};
use crate::pgo::Robust;
use crate::pgo::plane::PlaneFactor;
use crate::track;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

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

impl Slam {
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

    /// Holds the last processed frame at `position` (SLAM frame) with `rotation` (x, y, z, w;
    /// None keeps its rotation): what
    /// a frame whose tracking was lost or poor gets from an outside fix instead of a frozen or
    /// extrapolated pose. Keyframes are not moved this way (returns false): their Gaussians
    /// were placed from that pose; the pose graph moves them. The next frame is predicted at
    /// the held pose (no velocity is taken from a fix), and tracks without the motion prior.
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
        if let Some(l) = self.log.last_mut() {
            l.held = true;
        }
        let a = self.attach[f].0;
        self.attach[f] = (
            a,
            track::renormalized(&(self.keyframes.pose(a).inverse() * p)),
        );
        true
    }
}

//! Pinhole intrinsics, the rule that scales Replica's camera, and c2w pose helpers.
//!
//! Pixel convention (OpenCV): the centre of pixel (i, j) is at image coordinates (i, j); the pixel
//! covers [i − ½, i + ½] × [j − ½, j + ½]; camera frame x right, y down, z forward.

use glam::{DMat3, DMat4, DQuat, DVec3};
use serde::{Deserialize, Serialize};

/// Replica's camera: 1200×680, fx = fy = 600, cx = 599.5, cy = 339.5.
pub const REPLICA_WIDTH: u32 = 1200;
/// Replica image height.
pub const REPLICA_HEIGHT: u32 = 680;
/// Replica focal length in pixels.
pub const REPLICA_FOCAL: f64 = 600.0;
/// Replica's 16-bit depth PNG scale: metres = value / 6553.5.
pub const REPLICA_DEPTH_SCALE: f64 = 6553.5;
/// TUM RGB-D depth PNG scale: metres = value / 5000.
pub const TUM_DEPTH_SCALE: f64 = 5000.0;

/// The rule by which a synthetic sequence at scale `s` derives its camera from Replica's.
pub const SCALE_RULE: &str =
    "w = round(1200 s), h = round(680 s), fx = fy = 600 s, cx = (w - 1) / 2, cy = (h - 1) / 2";

/// Pinhole intrinsics in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (pixel-centre convention).
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
}

impl Intrinsics {
    /// Replica's camera scaled by `s` according to [`SCALE_RULE`].
    pub fn replica_scaled(s: f64) -> Self {
        let width = (f64::from(REPLICA_WIDTH) * s).round().max(1.0) as u32;
        let height = (f64::from(REPLICA_HEIGHT) * s).round().max(1.0) as u32;
        Self {
            width,
            height,
            fx: REPLICA_FOCAL * s,
            fy: REPLICA_FOCAL * s,
            cx: (f64::from(width) - 1.0) / 2.0,
            cy: (f64::from(height) - 1.0) / 2.0,
        }
    }

    /// Number of pixels.
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Direction (not normalised, z = 1) of the ray through image point (u, v), camera frame.
    pub fn ray(&self, u: f64, v: f64) -> DVec3 {
        DVec3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }

    /// Checks the values are usable.
    pub fn validate(&self) -> Result<(), String> {
        if self.width == 0 || self.height == 0 {
            return Err(format!(
                "image size {}x{} is empty",
                self.width, self.height
            ));
        }
        for (name, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} = {v} must be positive"));
            }
        }
        for (name, v) in [("cx", self.cx), ("cy", self.cy)] {
            if !v.is_finite() {
                return Err(format!("{name} = {v} must be finite"));
            }
        }
        Ok(())
    }
}

/// A c2w pose from the camera position, its optical axis target and the world up vector
/// (OpenCV camera: x = forward × up, y = forward × x, i.e. pointing down), rolled by `roll`
/// radians about the optical axis.
pub fn look_at(eye: DVec3, target: DVec3, up: DVec3, roll: f64) -> DMat4 {
    let z = (target - eye).normalize();
    let x = z.cross(up).normalize();
    let y = z.cross(x);
    let r = DMat3::from_cols(x, y, z) * DMat3::from_rotation_z(roll);
    DMat4::from_cols(
        r.x_axis.extend(0.0),
        r.y_axis.extend(0.0),
        r.z_axis.extend(0.0),
        eye.extend(1.0),
    )
}

/// Rotation part of a pose.
pub fn rotation(pose: &DMat4) -> DMat3 {
    DMat3::from_mat4(*pose)
}

/// Translation part of a pose.
pub fn translation(pose: &DMat4) -> DVec3 {
    pose.w_axis.truncate()
}

/// Unit quaternion of a pose's rotation, sign chosen with w ≥ 0.
pub fn quaternion(pose: &DMat4) -> DQuat {
    let q = DQuat::from_mat3(&rotation(pose)).normalize();
    if q.w < 0.0 { -q } else { q }
}

/// Pose from a translation and a (not necessarily unit) quaternion.
pub fn from_translation_quaternion(t: DVec3, q: DQuat) -> DMat4 {
    DMat4::from_rotation_translation(q.normalize(), t)
}

/// The 16 values of a pose, row-major (Replica `traj.txt` order).
pub fn row_major(pose: &DMat4) -> [f64; 16] {
    pose.transpose().to_cols_array()
}

/// A pose from 16 row-major values.
pub fn from_row_major(v: &[f64; 16]) -> DMat4 {
    DMat4::from_cols_array(v).transpose()
}

/// Angle in radians of the rotation between two poses.
pub fn rotation_angle_between(a: &DMat4, b: &DMat4) -> f64 {
    let r = rotation(a).transpose() * rotation(b);
    let c = ((r.x_axis.x + r.y_axis.y + r.z_axis.z - 1.0) / 2.0).clamp(-1.0, 1.0);
    c.acos()
}

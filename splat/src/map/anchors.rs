//! Anchors: every Gaussian hangs from the keyframe that added it, so a pose-graph correction of
//! the keyframes moves their Gaussians with them.

use super::GaussianMap;
use crate::lie::Pose;
use nalgebra::{Point3, UnitQuaternion};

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

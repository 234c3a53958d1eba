//! The fused run's trajectories as TUM text: fused (world frame), visual (visual frame) and the
//! radio filter's positions with the orientation it was given.

use super::{Fusion, tum_text};
use datasets_synth::files;
use nalgebra::{UnitQuaternion, Vector3};
use splat::lie::Pose;
use std::path::Path;

/// Writes `traj_fused_tum.txt` (`world`: the fused poses), `traj_visual_tum.txt` and
/// `traj_radio_tum.txt` into `dir`.
pub(super) fn write_trajectories(
    dir: &Path,
    stamps: &[f64],
    fusion: &Fusion,
    world: &[Pose],
) -> anyhow::Result<()> {
    let slam = &fusion.slam;
    let st: Vec<f64> = slam.frame_ids().iter().map(|&f| stamps[f]).collect();
    files::write_atomic(
        &dir.join("traj_fused_tum.txt"),
        tum_text(
            "mipslam fuse, fused trajectory in the radio world frame",
            &st,
            world,
        )
        .as_bytes(),
    )?;
    files::write_atomic(
        &dir.join("traj_visual_tum.txt"),
        tum_text(
            "mipslam fuse, visual trajectory in the visual frame",
            &st,
            slam.poses(),
        )
        .as_bytes(),
    )?;
    let (mut rs, mut rp) = (Vec::new(), Vec::new());
    for (k, fix) in fusion.fixes.iter().enumerate() {
        if let (Some(f), Some(q)) = (fix, fusion.orientations.get(k)) {
            rs.push(stamps[k]);
            rp.push(Pose::from_parts(
                Vector3::from(f.position).into(),
                UnitQuaternion::new_normalize(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2])),
            ));
        }
    }
    files::write_atomic(
        &dir.join("traj_radio_tum.txt"),
        tum_text(
            "mipslam fuse, radio filter positions (world frame) with the orientation it was given",
            &rs,
            &rp,
        )
        .as_bytes(),
    )?;
    Ok(())
}

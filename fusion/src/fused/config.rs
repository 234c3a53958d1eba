//! The fused pipeline's parameters ([`FuseConfig`], configuration section `fusion`) and their
//! defaults.

use serde::{Deserialize, Serialize};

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
    /// particle covariance bend a visual trajectory that is better than that; with the filter
    /// at 0.4–1 cm inside the fused run, 2 cm gave a lower ATE than 10 cm on room0, room1 and
    /// office0 (clean, lights-off and textureless).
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
    /// ... and of their final refits ([`crate::planes::tightened`]), metres.
    pub plane_factor_tight: f64,
    /// Standard deviations (metres, degrees) the tracked pose of a new keyframe keeps against
    /// its plane factors when it is corrected before mapping (2 cm and 1° gave a slightly lower
    /// ATE on room0 than 3 mm and 0.15°).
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

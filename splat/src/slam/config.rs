//! The parameters of a SLAM run ([`SlamConfig`], with the back end's [`BackendParams`]), as
//! read from and written to `config.json`.

use crate::map::MapParams;
use crate::raster::{AntiAliasing, RasterParams};
use crate::track::TrackParams;
use serde::{Deserialize, Serialize};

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
    /// Steps fitting keyframe i's own map to its images, the second verification of a loop
    /// the submap refuses (0: no second verification). On the 2000-frame room1 walk at 80x45
    /// (checkpoint at 2000 frames, loops 7-14 cm and 2-3 degrees off): 30 steps tracked 20% of
    /// the new view with the relative pose 3-8 cm off, 100 steps 34-52% and 0.4-5 cm, 200
    /// steps no better than 100.
    pub verify_keyframe_iterations: usize,
    /// Loop verification tracks on a deeper pyramid than frame tracking: half-resolution
    /// levels until the coarsest is at most this many pixels wide (at least one level), since
    /// its start is the pose graph's guess, centimetres and degrees off, not a prediction a
    /// frame's motion away. Room0 seed 1 at 160×91, keyframe 0's own map against keyframe 2
    /// (10 frames, 10 cm and 7° apart) from an estimate 8 cm and 3° off: frame tracking's
    /// pyramid (one level, 80 wide, 5 steps) ended 2.6 cm off at a cost of 1.41 per pixel;
    /// with 10 steps and from 12 cm and 4.5° off, 7.4 cm off at 3.56: both under the cost limit
    /// and so verified. Two levels (40 wide) with 10 steps each ended 0.46 cm off from both
    /// (cost 0.54).
    pub verify_coarse_max_width: u32,
    /// Renders per coarse level in loop verification (see `verify_coarse_max_width`).
    pub verify_coarse_iterations: usize,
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
            verify_keyframe_iterations: 100,
            verify_coarse_max_width: 40,
            verify_coarse_iterations: 10,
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
    /// Anti-aliasing mode of every render, written `eaa`, `mip` or `point`.
    #[serde(with = "aa_name")]
    pub aa: AntiAliasing,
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
    /// The motion prior of frame tracking (the tracker's `prior_sigma`: m, rad; 0: none)
    /// about the constant-velocity prediction, used when `track.prior_sigma` is left at 0.
    /// On by default: `[0.001, 0]`, σ = 1 mm on the camera centre, in the units of the image
    /// residuals, which count every pixel as an independent measurement, so far weaker than
    /// the millimetre suggests (`[0, 0]` turns it off). It holds the slide along a wall whose
    /// texture gives only aliases: room0 seed 2 at 160×91 (100 frames, the gliding-gaze walk,
    /// planar depths) sees a finely striped wall alone over frames 84–99, where tracking
    /// without it wandered 2–16 cm along the wall at the render limit; with it that run's ATE
    /// is 0.594 cm instead of 3.441, and the other eight seeds of issue 16's table move by at
    /// most 0.04 cm (room1 seed 4 0.274 → 0.310 cm); all but room0 seed 2 and room1 seed 2
    /// (0.580 cm) end under 0.5 cm. On `fusion`'s degraded test sequence the fused run's radio trajectory
    /// comes out 0.03 cm worse with it (0.687 → 0.717 cm, fused 0.509 → 0.527 cm). It holds a
    /// frame only when the prediction's velocity comes from two well tracked frames (not the
    /// second frame, not after a lost, poor or radio-held one); the back end's loop
    /// verification tracks without it.
    pub motion_prior: [f64; 2],
    /// Every render's depth planar per Gaussian ([`RasterParams::planar_depth`]): the depth
    /// of its densest point along each pixel's ray, not its centre's. On by default. Centre
    /// depths composited front to back lie in front of a slanted surface where blobs overlap,
    /// and the trajectory comes out short: room0 300×170 (200 frames, the gliding-gaze walk)
    /// 2.7 % short at ATE 1.329 cm with centre depths, 0.85 % short at 0.460 cm with planar
    /// ones (depth L1 ×1 0.348 → 0.253 cm), for 0.35 dB of PSNR at ×1 (36.21 → 35.86, SSIM
    /// 0.9491 → 0.9450); on issue 16's nine unseen 160×91 sequences it lowers the ATE on
    /// eight (room1 seed 2 0.464 → 0.578 cm is the exception) and seven end under 0.5 cm
    /// (two with centre depths). `{"planar_depth": false}` gives centre depths.
    pub planar_depth: bool,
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
            aa: AntiAliasing::Eaa,
            keyframe_every: 5,
            keyframe_min_overlap: 0.7,
            init_stride: 2,
            min_valid_depth: 0.05,
            poor_track_factor: 4.0,
            poor_track_min: 1.0,
            poor_track_valid: 0.2,
            motion_prior: [0.001, 0.0],
            planar_depth: true,
            track: TrackParams::default(),
            map: MapParams::default(),
            backend: BackendParams::default(),
        }
    }
}

impl SlamConfig {
    /// The motion prior frame tracking uses: `track.prior_sigma` when set, else
    /// `motion_prior`.
    pub fn tracking_prior(&self) -> [f64; 2] {
        if self.track.prior_sigma == [0.0, 0.0] {
            self.motion_prior
        } else {
            self.track.prior_sigma
        }
    }

    /// The tracker's parameters for a pose tracked from a motion prediction (`predicted`: with
    /// [`Self::tracking_prior`] and `track.degenerate_ratio`) or from a guess (neither: the
    /// directions the images leave open would stay at the guess).
    pub fn tracking_params(&self, predicted: bool) -> TrackParams {
        TrackParams {
            prior_sigma: if predicted {
                self.tracking_prior()
            } else {
                [0.0, 0.0]
            },
            degenerate_ratio: if predicted {
                self.track.degenerate_ratio
            } else {
                0.0
            },
            ..self.track.clone()
        }
    }

    /// Rasterizer parameters for the configured mode.
    pub fn raster(&self) -> RasterParams {
        RasterParams {
            aa: self.aa,
            planar_depth: self.planar_depth,
            ..Default::default()
        }
    }
}

/// The anti-aliasing mode as its lower-case name in configuration files (`eaa`, `mip`,
/// `point`); reading accepts what [`AntiAliasing`]'s `FromStr` accepts.
mod aa_name {
    use crate::raster::AntiAliasing;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(aa: &AntiAliasing, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(match aa {
            AntiAliasing::Eaa => "eaa",
            AntiAliasing::Mip => "mip",
            AntiAliasing::Point => "point",
        })
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<AntiAliasing, D::Error> {
        let name = String::deserialize(d)?;
        name.parse()
            .map_err(|e: String| serde::de::Error::custom(format!("aa: {e}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_tracking_takes_the_motion_prior_unless_the_tracker_sets_its_own() {
        // The tracker alone (loop verification, `fit`) starts from a guess: no prior. SLAM's
        // frame tracking has one by default, and a guess still gets none.
        assert_eq!(TrackParams::default().prior_sigma, [0.0, 0.0]);
        let on = SlamConfig::default();
        assert_eq!(on.tracking_prior(), [0.001, 0.0]);
        assert_eq!(on.tracking_params(true).prior_sigma, [0.001, 0.0]);
        assert_eq!(on.tracking_params(false).prior_sigma, [0.0, 0.0]);
        // ... and it can be turned off.
        let off: SlamConfig = serde_json::from_str(r#"{"motion_prior": [0.0, 0.0]}"#).unwrap();
        assert_eq!(off.tracking_prior(), [0.0, 0.0]);
        assert_eq!(off.tracking_params(true).prior_sigma, [0.0, 0.0]);
        let held: SlamConfig =
            serde_json::from_str(r#"{"track": {"degenerate_ratio": 1e-3}}"#).unwrap();
        assert_eq!(held.tracking_params(true).degenerate_ratio, 1e-3);
        assert_eq!(held.tracking_params(false).degenerate_ratio, 0.0);
        // A configuration that sets the tracker's prior keeps it ...
        let own: SlamConfig = serde_json::from_str(
            r#"{"motion_prior": [0.001, 0.0], "track": {"prior_sigma": [0.004, 0.01]}}"#,
        )
        .unwrap();
        assert_eq!(own.tracking_prior(), [0.004, 0.01]);
        // ... and one that sets some other tracking field keeps the motion prior.
        let other: SlamConfig = serde_json::from_str(
            r#"{"motion_prior": [0.001, 0.0], "track": {"rotation_iterations": 2}}"#,
        )
        .unwrap();
        assert_eq!(other.tracking_prior(), [0.001, 0.0]);
    }
}

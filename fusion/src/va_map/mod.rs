//! The fused VA map: virtual anchors proposed by the walls and confirmed in the channel.
//!
//! The radio filter finds a VA only after its path has been extracted, associated and tracked
//! for many frames; the extractor merges a weak second-order path with a strong first-order one
//! inside a resolution cell (`c / B` in delay), and a far VA that the filter never confirms is
//! missing from its map. The visual map knows where the walls are. Every mirror image of a PA
//! in one wall (order 1) or in two in turn (order 2) is a VA *hypothesis*; so is every VA of
//! the filter. Per frame, each hypothesis predicts a path (its distance and body-frame
//! direction from the fused pose), and all predictions are fitted jointly to the frame's
//! channel response beside the components the extractor found that no prediction explains
//! ([`radio::mpc::Extractor::test_paths`]); a prediction is *detected* when its joint
//! amplitude's statistic exceeds [`VaMapConfig::threshold`]. A hypothesis detected in at least
//! [`VaMapConfig::min_frames`] frames is a VA of the map, at its mirror position; so is a wall
//! image whose path the statistics over the frames show present in that many (a weak path,
//! below the per-frame threshold in most frames: [`present_frames`]). The filter's
//! VA nearest to it (within [`VaMapConfig::merge_gate`]) lends it its id and existence. A
//! filter VA that no accepted image explains stays, at its own estimate, when the channel
//! supports it.
//!
//! The walls: the visual planes given (the Gaussian map's, with the keyframes' depth geometry,
//! and the plane landmarks), and walls the camera never saw, searched in the channel along the
//! building axes ([`search_walls`]: a matched filter over the plane's offset, scored by its
//! first-order images).
//!
//! Dropped: hypotheses detected in fewer frames (a wall pair whose path furniture blocks, a
//! filter VA that the channel does not support). Kept without detection: a second-order image
//! of two confirmed walls whose path never separates from another hypothesis's (the image
//! method says it is there; the channel cannot say otherwise), unless an accepted one is the
//! same VA. The rule is the same for the filter's VAs and the walls' images: the channel
//! decides.

mod build;
mod evidence;
mod filter_walls;
mod hypotheses;
#[cfg(test)]
mod tests;
mod walls;

pub use build::build;
pub use evidence::{
    Evidence, FrameChannel, evidence, extracted_paths, predicted_path, present_frames,
};
pub use filter_walls::{Proposal, building_axes, proposals, walls_from_filter};
pub use hypotheses::mirror_hypotheses;
pub use walls::{WallSearch, search_walls};

use crate::align::Plane;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Options of the fused VA map (configuration section `va_map` of `mipslam fuse`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VaMapConfig {
    /// Build the map from wall hypotheses confirmed in the channel (false: the filter's VAs,
    /// each moved to the nearest mirror image within `fusion.va_gate`).
    pub enabled: bool,
    /// Highest reflection order of the wall hypotheses (1 or 2).
    pub max_order: usize,
    /// Frames in which a hypothesis must be detected to enter the map.
    pub min_frames: usize,
    /// Detection threshold of the joint-amplitude statistic (exponential with mean 1 under
    /// noise alone at a fixed path: 10 is a false-alarm probability of 4.5·10⁻⁵ per test).
    pub threshold: f64,
    /// Smallest SNR of a path counted by the mixture estimate (see [`present_frames`]).
    pub min_snr: f64,
    /// A filter VA this close (metres) to an accepted wall hypothesis is that VA.
    pub merge_gate: f64,
    /// Two hypotheses closer than this (metres) are one (e.g. the two orders of a corner's
    /// second-order image).
    pub same_va: f64,
    /// Search the channel for walls on the sides of the room that the visual map leaves open
    /// (walls the camera never saw; see [`search_walls`]).
    pub search: bool,
    /// How far beyond the trajectory the search looks, metres.
    pub search_range: f64,
}

impl Default for VaMapConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            max_order: 2,
            min_frames: 30,
            threshold: 10.0,
            min_snr: 3.0,
            merge_gate: 0.3,
            same_va: 0.15,
            search: true,
            search_range: 6.0,
        }
    }
}

/// A VA hypothesis.
#[derive(Debug, Clone, PartialEq)]
pub struct Hypothesis {
    /// Physical anchor.
    pub pa: usize,
    /// Position, world frame.
    pub position: Vector3<f64>,
    /// Planes mirrored in (reflection order: the PA → planes[0] → planes[1]); empty for a
    /// filter VA.
    pub planes: Vec<usize>,
    /// Index of the filter VA it comes from, or is merged with.
    pub radio: Option<usize>,
}

/// Ids of VAs that the filter does not hold start here (a filter id is far below).
pub const WALL_ID_BASE: u64 = 1 << 32;

/// One VA of the fused map.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapVa {
    /// Physical anchor.
    pub pa: usize,
    /// The filter's id of the merged filter VA, or [`WALL_ID_BASE`] + the hypothesis index for
    /// a VA that only the walls proposed.
    pub id: u64,
    /// Where it comes from: `"walls+radio"` (a wall image the filter also found), `"walls"`
    /// (a wall image the filter did not hold) or `"radio"` (a filter VA no wall image explains).
    pub source: &'static str,
    /// The filter's existence probability (None for `"walls"`).
    pub existence: Option<f64>,
    /// The filter's estimate, world frame.
    pub radio_position: Option<[f64; 3]>,
    /// The filter's covariance (row-major 3×3).
    pub radio_covariance: Option<[f64; 9]>,
    /// The fused position: the mirror image, or the filter's estimate for `"radio"`.
    pub position: [f64; 3],
    /// Reflection order of the mirror image (None for `"radio"`).
    pub order: Option<usize>,
    /// Planes mirrored in, in reflection order (indices into the fused map's planes).
    pub planes: Vec<usize>,
    /// Distance from the filter's estimate to the fused position, metres.
    pub correction: Option<f64>,
    /// The channel's evidence.
    pub evidence: Evidence,
    /// Accepted by the image method rather than detected: a second-order image of two
    /// confirmed walls whose path the channel cannot separate from another's.
    pub implied: bool,
}

/// Where a plane of the VA map comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PlaneSource {
    /// A plane of the Gaussian map (with the keyframes' depth geometry where one matches).
    Visual,
    /// A plane landmark of the keyframes' measured depth that no Gaussian-map plane matches.
    Landmark,
    /// Found in the channel on a side of the room the visual map leaves open (a wall the camera
    /// never saw; see [`search_walls`]), with the frames its first-order images were
    /// detected in.
    Channel(usize),
    /// Proposed by a VA of the radio filter and placed by the channel (a map without a camera;
    /// see [`walls_from_filter`]), with the frames its first-order images were detected in.
    Filter(usize),
}

/// The fused VA map and everything tested for it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct VaMap {
    /// The accepted VAs.
    pub vas: Vec<MapVa>,
    /// Every hypothesis with its evidence (accepted or not).
    pub hypotheses: Vec<(Hypothesis, Evidence, bool)>,
    /// The planes mirrored in: the visual planes given, then the walls found in the channel.
    pub planes: Vec<(Plane, PlaneSource)>,
    /// The channel's wall search, per side of the room.
    pub searched: Vec<WallSearch>,
}

impl VaMap {
    /// Every hypothesis tested, with its evidence and whether it was accepted (the
    /// `va_hypotheses` of `fused_map.json` and the `hypotheses` of `wall_map.json`).
    pub fn hypotheses_json(&self) -> Vec<serde_json::Value> {
        self.hypotheses
            .iter()
            .map(|(h, e, accepted)| {
                serde_json::json!({
                    "pa": h.pa,
                    "position": [h.position.x, h.position.y, h.position.z],
                    "planes": h.planes,
                    "radio_index": h.radio,
                    "evidence": e,
                    "accepted": accepted,
                })
            })
            .collect()
    }
}

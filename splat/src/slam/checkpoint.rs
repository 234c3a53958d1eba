//! Checkpoints: everything of a [`Slam`] but the keyframe images and the map, saved so that a
//! resumed run ends where the uninterrupted run ends (poses round-trip bit for bit through
//! [`pose_to_array`] and [`pose_from_array`]).

use super::{
    Edge, FrameLog, KeyframePlane, KeyframePrior, Slam, SlamConfig, SlamError, pose_from_array,
    pose_to_array,
};
use crate::map::{GaussianMap, ImageSource, Keyframe};
use crate::raster::Camera;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Everything of a [`Slam`] but the keyframe images (re-read from the sequence on resume) and
/// the map (stored beside it as PLY).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Checkpoint {
    /// Format tag.
    pub format: String,
    /// Configuration.
    pub config: SlamConfig,
    /// Keyframes: frame index and pose.
    pub keyframes: Vec<(usize, [f64; 7])>,
    /// Frame poses.
    pub poses: Vec<[f64; 7]>,
    /// Frame indices.
    pub frame_ids: Vec<usize>,
    /// Attachments.
    pub attach: Vec<(usize, [f64; 7])>,
    /// Edges.
    pub edges: Vec<Edge>,
    /// Anchors of the map's Gaussians.
    pub anchors: Vec<u32>,
    /// Logs.
    pub log: Vec<FrameLog>,
    /// Back-end log.
    pub backend_log: Vec<String>,
    /// Origin.
    pub origin: [f64; 7],
    /// External position fixes.
    #[serde(default)]
    pub priors: Vec<KeyframePrior>,
    /// External plane observations.
    #[serde(default)]
    pub planes: Vec<KeyframePlane>,
}

const CHECKPOINT_FORMAT: &str = "mipslam-slam-checkpoint-1";

impl Slam {
    /// The state to save (the keyframe images are re-read on resume).
    pub fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            format: CHECKPOINT_FORMAT.into(),
            config: self.config.clone(),
            keyframes: self
                .keyframes
                .frames()
                .iter()
                .zip(self.keyframes.poses())
                .map(|(f, p)| (*f, pose_to_array(p)))
                .collect(),
            poses: self.poses.iter().map(pose_to_array).collect(),
            frame_ids: self.frame_ids.clone(),
            attach: self
                .attach
                .iter()
                .map(|(a, p)| (*a, pose_to_array(p)))
                .collect(),
            edges: self.edges.clone(),
            anchors: self.map.anchors.clone(),
            log: self.log.clone(),
            backend_log: self.backend_log.clone(),
            origin: pose_to_array(&self.origin),
            priors: self.priors.clone(),
            planes: self.planes.clone(),
        }
    }

    /// Rebuilds the state from a checkpoint, its map, and the source of the keyframes' images
    /// (frame index → colour, depth), which stays the run's image source
    /// ([`Slam::set_image_source`]); under `map.max_keyframe_images` only that many keyframes'
    /// images stay in memory as they are read.
    pub fn restore(
        c: Checkpoint,
        cam: Camera,
        gaussians: crate::gaussians::Gaussians,
        source: Arc<dyn ImageSource>,
    ) -> Result<Self, SlamError> {
        if c.format != CHECKPOINT_FORMAT {
            return Err(SlamError::Checkpoint(format!(
                "format `{}`, expected `{CHECKPOINT_FORMAT}`",
                c.format
            )));
        }
        if c.anchors.len() != gaussians.len() {
            return Err(SlamError::Checkpoint(format!(
                "{} anchors for {} Gaussians",
                c.anchors.len(),
                gaussians.len()
            )));
        }
        if c.poses.len() != c.frame_ids.len() || c.poses.len() != c.attach.len() {
            return Err(SlamError::Checkpoint(
                "pose lists disagree in length".into(),
            ));
        }
        let mut s = Slam::new(c.config, cam)?;
        s.set_image_source(source);
        for (frame, p) in &c.keyframes {
            let im = s
                .keyframes
                .source_load(*frame)
                .map_err(SlamError::Checkpoint)?;
            s.keyframes
                .push(Keyframe::new(*frame, pose_from_array(p), im.rgb, im.depth));
        }
        s.map = GaussianMap {
            gaussians,
            anchors: c.anchors,
        };
        s.poses = c.poses.iter().map(pose_from_array).collect();
        s.frame_ids = c.frame_ids;
        s.attach = c
            .attach
            .iter()
            .map(|(a, p)| (*a, pose_from_array(p)))
            .collect();
        s.edges = c.edges;
        s.log = c.log;
        s.backend_log = c.backend_log;
        s.origin = pose_from_array(&c.origin);
        s.priors = c.priors;
        s.planes = c.planes;
        Ok(s)
    }
}

//! The options every map-building run is given (`mipslam slam` and `mipslam fuse` share
//! them): where the sequence is, where the run directory goes or which one to resume, how
//! often to checkpoint, the configuration file and its overrides, the renderer and the
//! progress display. Each driver's own option struct embeds them beside its own switches.

use std::path::PathBuf;

/// What a SLAM or fused run is given in common.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The sequence folder (the fused run needs a synthetic one with its radio channel).
    pub seq: PathBuf,
    /// Run directory to write (created; must be given unless `resume`).
    pub out: Option<PathBuf>,
    /// Continue the interrupted run in this directory from its checkpoint.
    pub resume: Option<PathBuf>,
    /// Checkpoint every K frames (0: only at the end, before the final refinement).
    pub checkpoint_every: usize,
    /// Bound on the map's Gaussians (overrides the SLAM configuration's `map.max_gaussians`).
    pub max_gaussians: Option<usize>,
    /// Bound on the keyframes whose images stay in memory (overrides the SLAM configuration's
    /// `map.max_keyframe_images`; the others are read again from the sequence).
    pub max_keyframe_images: Option<usize>,
    /// Anti-aliasing mode: eaa, mip or point (overrides the config file).
    pub aa: Option<String>,
    /// Process only the first N frames.
    pub frames: Option<usize>,
    /// Configuration file (JSON; its layout is the driver's).
    pub config: Option<PathBuf>,
    /// Rasterizer: gpu or cpu.
    pub renderer: String,
    /// No progress bar (log lines instead).
    pub quiet: bool,
}

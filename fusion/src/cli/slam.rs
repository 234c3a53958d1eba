//! `mipslam slam`: the visual SLAM run of [`fusion::run::slam`] over a sequence (its run
//! directory and checkpoints are described there); this module parses the flags and prints
//! the summary.

use super::run_args::{OwnRunFlags, RunArgs};
use clap::Args;
use fusion::run::slam::{SlamOptions, SlamSummary};
use splat::slam::SlamConfig;
use std::path::PathBuf;

/// Arguments of `mipslam slam`.
#[derive(Debug, Args)]
pub struct SlamArgs {
    /// The sequence: synthetic, Replica (NICE-SLAM layout) or TUM RGB-D folder.
    #[arg(required_unless_present = "print_config")]
    pub seq: Option<PathBuf>,
    /// The flags shared with `mipslam fuse`.
    #[command(flatten)]
    pub run: RunArgs,
    /// Configuration file (JSON; every field optional, defaults in `splat::slam::SlamConfig`;
    /// `mipslam slam --print-config` prints them all).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Continue the interrupted run in this directory from its checkpoint.
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Checkpoint every K frames (0: only at the end).
    #[arg(long, default_value_t = 25)]
    pub checkpoint_every: usize,
    /// Bound on the map's Gaussians (overrides `map.max_gaussians`; about 250 bytes each with
    /// their optimiser state, so 1000000 holds about 250 MB): densification and the detail
    /// rounds add at most up to it.
    #[arg(long)]
    pub max_gaussians: Option<usize>,
    /// Disable the back end (no loop closure, no SA-PGO): the ablation baseline.
    #[arg(long)]
    pub no_backend: bool,
    /// Start in the ground-truth frame: the first camera gets the sequence's first
    /// ground-truth pose instead of the identity.
    #[arg(long)]
    pub start_from_gt: bool,
}

impl SlamArgs {
    /// The driver's options (the sequence checked present, after the renderer).
    fn options(&self) -> anyhow::Result<SlamOptions> {
        let own = OwnRunFlags {
            seq: &self.seq,
            resume: &self.resume,
            checkpoint_every: self.checkpoint_every,
            max_gaussians: self.max_gaussians,
            config: &self.config,
        };
        Ok(SlamOptions {
            run: self.run.options(own)?,
            no_backend: self.no_backend,
            start_from_gt: self.start_from_gt,
        })
    }
}

/// Runs SLAM with these arguments; returns the summary.
pub fn slam(a: &SlamArgs) -> anyhow::Result<SlamSummary> {
    fusion::run::slam::slam(&a.options()?)
}

/// Runs `mipslam slam`.
pub fn run(a: SlamArgs) -> anyhow::Result<()> {
    if a.run.print_config {
        println!("{}", serde_json::to_string_pretty(&SlamConfig::default())?);
        return Ok(());
    }
    let r = slam(&a)?;
    let dir = a
        .resume
        .as_ref()
        .or(a.run.out.as_ref())
        .cloned()
        .unwrap_or_default();
    println!(
        "slam: {} frames, {} keyframes, {} Gaussians in {:.1} s (tracking {:.0} ms/frame, mapping {:.0} ms/keyframe); wrote {}",
        r.frames,
        r.keyframes,
        r.gaussians,
        r.seconds,
        r.track_ms,
        r.map_ms,
        dir.display()
    );
    println!(
        "slam: evaluate with `mipslam eval {} {}`",
        a.seq.clone().unwrap_or_default().display(),
        dir.display()
    );
    Ok(())
}

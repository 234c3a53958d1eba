//! The flags `mipslam slam` and `mipslam fuse` share word for word (the run directory, the
//! anti-aliasing override, the frame limit, the renderer, the configuration printout and the
//! progress display), flattened into both commands' arguments, and their conversion into the
//! drivers' [`RunOptions`]. The flags whose help differs between the commands (the sequence,
//! `--resume`, `--checkpoint-every`, `--max-gaussians`, `--config`) stay with each command.

use anyhow::Context;
use clap::Args;
use fusion::run::RunOptions;
use std::path::PathBuf;

/// The arguments `mipslam slam` and `mipslam fuse` share.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Run directory to write (created; must be given unless --resume).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Anti-aliasing mode: eaa, mip or point (overrides the config file).
    #[arg(long)]
    pub aa: Option<String>,
    /// Process only the first N frames.
    #[arg(long)]
    pub frames: Option<usize>,
    /// Rasterizer: gpu (the WGSL kernels through wgpu) or cpu (the f64 reference; slow).
    #[arg(long, default_value = "gpu")]
    pub renderer: String,
    /// Print the default configuration as JSON and exit.
    #[arg(long)]
    pub print_config: bool,
    /// No progress bar (log lines instead).
    #[arg(long)]
    pub quiet: bool,
    /// Keep the images of at most N keyframes in memory (overrides `map.max_keyframe_images`;
    /// 16 bytes per pixel each, 13 MB at 1200x680): the others are read again from the
    /// sequence when a window, a covisibility check or the final refinement needs them. The
    /// results are the same; the reads cost time.
    #[arg(long)]
    pub max_keyframe_images: Option<usize>,
}

/// The command's own flags that feed [`RunOptions`] (their help differs per command).
pub struct OwnRunFlags<'a> {
    /// The sequence folder, if given.
    pub seq: &'a Option<PathBuf>,
    /// `--resume`.
    pub resume: &'a Option<PathBuf>,
    /// `--checkpoint-every`.
    pub checkpoint_every: usize,
    /// `--max-gaussians`.
    pub max_gaussians: Option<usize>,
    /// `--config`.
    pub config: &'a Option<PathBuf>,
}

impl RunArgs {
    /// The drivers' common options: a bad --renderer is refused first, as the drivers do,
    /// then a missing sequence.
    pub fn options(&self, own: OwnRunFlags<'_>) -> anyhow::Result<RunOptions> {
        fusion::run::check_renderer(&self.renderer)?;
        let seq = own.seq.clone().context("the sequence folder is required")?;
        Ok(RunOptions {
            seq,
            out: self.out.clone(),
            resume: own.resume.clone(),
            checkpoint_every: own.checkpoint_every,
            max_gaussians: own.max_gaussians,
            max_keyframe_images: self.max_keyframe_images,
            aa: self.aa.clone(),
            frames: self.frames,
            config: own.config.clone(),
            renderer: self.renderer.clone(),
            quiet: self.quiet,
        })
    }
}

//! `mipslam fuse`: the fused run of [`fusion::run::fuse`] (the visual SLAM and the radio
//! MP-SLAM coupled; its run directory is described there); this module parses the flags and
//! prints the summary.

use super::run_args::{OwnRunFlags, RunArgs};
use clap::Args;
use fusion::fused_run::FusedSummary;
use fusion::run::fuse::{FuseOptions, FuseSummary};
use std::path::{Path, PathBuf};

/// Arguments of `mipslam fuse`.
#[derive(Debug, Args)]
pub struct FuseArgs {
    /// A synthetic sequence with its radio channel (`mipslam synth`, radio on by default).
    #[arg(required_unless_present = "print_config")]
    pub seq: Option<PathBuf>,
    /// The flags shared with `mipslam slam`.
    #[command(flatten)]
    pub run: RunArgs,
    /// Continue the interrupted run in this directory from its checkpoint (given the same
    /// sequence and the same flags; anything else is refused).
    #[arg(long, conflicts_with = "out")]
    pub resume: Option<PathBuf>,
    /// Checkpoint every K frames (0: only at the end, before the final refinement).
    #[arg(long, default_value_t = 25)]
    pub checkpoint_every: usize,
    /// Bound on the map's Gaussians (overrides the slam section's `map.max_gaussians`).
    #[arg(long)]
    pub max_gaussians: Option<usize>,
    /// Configuration (JSON object with optional sections "slam" (splat::slam::SlamConfig),
    /// "fusion" (fusion::fused::FuseConfig) and "radio" (radio::BpParams over
    /// BpParams::indoor_3d); `--print-config` prints them all).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// No radio factors on the pose graph and no holding of lost frames by the radio (the
    /// ablation: the radio half still runs, on the tracker's orientation).
    #[arg(long)]
    pub no_radio_factors: bool,
    /// Feed the radio filter the true orientation plus noise instead of the tracker's (the
    /// ablation).
    #[arg(long)]
    pub no_visual_orientation: bool,
    /// No plane factors: the planes of each keyframe's own depth do not pin its pose to the
    /// start window's planes and the building axes (the ablation).
    #[arg(long)]
    pub no_plane_factors: bool,
    /// Particles of the radio filter (overrides the config).
    #[arg(long)]
    pub particles: Option<usize>,
    /// Extractor false-alarm probability per frame and base station.
    #[arg(long, default_value_t = 1e-3)]
    pub pfa: f64,
    /// True VAs visible in fewer frames are not counted in the map metrics.
    #[arg(long, default_value_t = 30)]
    pub min_visible: usize,
}

impl FuseArgs {
    /// The driver's options (the sequence checked present, after the renderer).
    fn options(&self) -> anyhow::Result<FuseOptions> {
        let own = OwnRunFlags {
            seq: &self.seq,
            resume: &self.resume,
            checkpoint_every: self.checkpoint_every,
            max_gaussians: self.max_gaussians,
            config: &self.config,
        };
        Ok(FuseOptions {
            run: self.run.options(own)?,
            no_radio_factors: self.no_radio_factors,
            no_visual_orientation: self.no_visual_orientation,
            no_plane_factors: self.no_plane_factors,
            particles: self.particles,
            pfa: self.pfa,
            min_visible: self.min_visible,
        })
    }
}

/// Runs the fused pipeline with these arguments; returns the summary.
pub fn fuse(a: &FuseArgs) -> anyhow::Result<FuseSummary> {
    fusion::run::fuse::fuse(&a.options()?)
}

/// Prints the fused maps' figures (alignment, radio, VA map, walls, overhead).
pub fn print_summary(s: &FusedSummary) {
    if let Some((r, t)) = s.alignment_error {
        println!("fuse: alignment error vs the first true camera pose {r:.3} deg, {t:.2} cm");
    }
    if let Some(r) = s.radio_rmse {
        println!("fuse: radio agent RMSE {:.2} cm", 100.0 * r);
    }
    if let (Some(a), Some(b)) = (s.ospa_radio, s.ospa_fused) {
        println!("fuse: VA map OSPA radio {a:.3} m, fused {b:.3} m");
    }
    for w in &s.walls {
        println!(
            "fuse: wall {:<8} map plane {} | with the keyframes' depth {} | radio VA plane {}",
            w.wall,
            w.map_plane
                .map_or("-".into(), |(_, a, o)| format!("{a:.2} deg {o:.2} cm")),
            w.depth_plane
                .map_or("-".into(), |(a, o)| format!("{a:.2} deg {o:.2} cm")),
            w.radio_va_plane
                .map_or("-".into(), |(a, o, _)| format!("{a:.2} deg {o:.2} cm"))
        );
    }
    println!(
        "fuse: {} frames held by the radio; overhead {:.1} ms per frame (radio step, plane correction), {:.1} ms per keyframe (alignment, plane fit, factors) vs visual {:.0} ms per frame",
        s.held, s.overhead_ms[0], s.overhead_ms[1], s.overhead_ms[2]
    );
}

/// Runs `mipslam fuse`.
pub fn run(a: FuseArgs) -> anyhow::Result<()> {
    if a.run.print_config {
        println!(
            "{}",
            serde_json::to_string_pretty(&fusion::run::fuse::default_config())?
        );
        return Ok(());
    }
    let r = fuse(&a)?;
    print_summary(&r.fused);
    let dir: &Path = a
        .run
        .out
        .as_deref()
        .or(a.resume.as_deref())
        .unwrap_or(Path::new("."));
    println!(
        "fuse: {} frames in {:.1} s; wrote {}; evaluate with `mipslam eval {} {}`",
        r.frames,
        r.seconds,
        dir.display(),
        a.seq.clone().unwrap_or_default().display(),
        dir.display()
    );
    Ok(())
}

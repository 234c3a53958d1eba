//! `mipslam synth`: write a synthetic sequence, list presets, or render one ground-truth view.

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use datasets_synth::{Intrinsics, PRESETS, SynthConfig, files, render_preset_view, synthesize};
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `mipslam synth`.
#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct SynthArgs {
    #[command(subcommand)]
    render: Option<SynthCommand>,
    /// List the presets and exit.
    #[arg(long)]
    list: bool,
    /// Scene preset (see --list).
    #[arg(long, default_value = "room0")]
    preset: String,
    /// Number of frames.
    #[arg(long, default_value_t = 200)]
    frames: usize,
    /// Resolution scale relative to Replica's 1200x680 (0.25 gives 300x170).
    #[arg(long, default_value_t = 0.25, allow_negative_numbers = true)]
    scale: f64,
    /// Seed of the scene layout, trajectory and sample jitter.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Ground-truth supersampling: SPP x SPP stratified samples per pixel.
    #[arg(long, default_value_t = 4)]
    spp: u32,
    /// Frame rate of the timestamps.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Output directory (must be empty or absent unless --force).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Replace a non-empty output directory.
    #[arg(long)]
    force: bool,
}

#[derive(Debug, Subcommand)]
enum SynthCommand {
    /// Render the ground truth of a preset at one pose and camera: rgb.png, depth.exr, rgb.exr.
    Render(RenderArgs),
}

#[derive(Debug, Args)]
struct RenderArgs {
    /// Scene preset.
    #[arg(long, default_value = "room0")]
    preset: String,
    /// Scene seed (the same seed as the sequence gives the same room).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Camera-to-world pose, 16 numbers row-major.
    #[arg(long, allow_hyphen_values = true)]
    c2w: String,
    /// Replica scale for the intrinsics; overridden by --width/--height/--fx/--fy/--cx/--cy.
    #[arg(long, default_value_t = 0.25, allow_negative_numbers = true)]
    scale: f64,
    /// Image width in pixels.
    #[arg(long)]
    width: Option<u32>,
    /// Image height in pixels.
    #[arg(long)]
    height: Option<u32>,
    /// Focal length x, pixels.
    #[arg(long)]
    fx: Option<f64>,
    /// Focal length y, pixels.
    #[arg(long)]
    fy: Option<f64>,
    /// Principal point x, pixels.
    #[arg(long)]
    cx: Option<f64>,
    /// Principal point y, pixels.
    #[arg(long)]
    cy: Option<f64>,
    /// Supersampling: SPP x SPP samples per pixel.
    #[arg(long, default_value_t = 4)]
    spp: u32,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
}

/// Runs `mipslam synth`.
pub fn run(args: SynthArgs) -> anyhow::Result<()> {
    if let Some(SynthCommand::Render(r)) = args.render {
        return render(r);
    }
    if args.list {
        for (name, what) in PRESETS {
            println!("{name:<10} {what}");
        }
        return Ok(());
    }
    let Some(out) = args.out else {
        bail!("--out DIR is required (or --list)");
    };
    let cfg = SynthConfig {
        preset: args.preset,
        frames: args.frames,
        scale: args.scale,
        seed: args.seed,
        spp: args.spp,
        fps: args.fps,
    };
    synthesize_with_progress(&cfg, &out, args.force).map(|_| ())
}

/// Synthesises with a progress bar and prints the one-line summary.
pub fn synthesize_with_progress(
    cfg: &SynthConfig,
    out: &std::path::Path,
    force: bool,
) -> anyhow::Result<datasets_synth::SynthSummary> {
    let start = Instant::now();
    let bar = super::progress_bar(cfg.frames as u64, &format!("synth {}", cfg.preset));
    let summary = synthesize(cfg, out, force, &mut |done, _| {
        bar.set_position(done as u64);
        true
    });
    bar.finish_and_clear();
    let summary = summary.with_context(|| format!("synthesising into {}", out.display()))?;
    let k = summary.intrinsics;
    println!(
        "synth: {} seed {} -> {}: {} frames {}x{} (fx {:.1}), path {:.2} m, rotation {:.0} deg, spp {}x{}, {:.1} s",
        cfg.preset,
        cfg.seed,
        out.display(),
        summary.frames,
        k.width,
        k.height,
        k.fx,
        summary.path_length,
        summary.rotation.to_degrees(),
        cfg.spp,
        cfg.spp,
        start.elapsed().as_secs_f64()
    );
    Ok(summary)
}

fn render(r: RenderArgs) -> anyhow::Result<()> {
    let c2w = super::parse_c2w(&r.c2w)?;
    if !(r.scale.is_finite() && r.scale > 0.0) {
        bail!("--scale {} must be positive", r.scale);
    }
    let base = Intrinsics::replica_scaled(r.scale);
    let width = r.width.unwrap_or(base.width);
    let height = r.height.unwrap_or(base.height);
    let k = Intrinsics {
        width,
        height,
        fx: r.fx.unwrap_or(base.fx),
        fy: r.fy.unwrap_or(base.fy),
        cx: r.cx.unwrap_or((f64::from(width) - 1.0) / 2.0),
        cy: r.cy.unwrap_or((f64::from(height) - 1.0) / 2.0),
    };
    k.validate().map_err(|m| anyhow::anyhow!("camera: {m}"))?;
    if r.spp == 0 || r.spp > 64 {
        bail!("--spp {} must be in 1..=64", r.spp);
    }
    let start = Instant::now();
    let view = render_preset_view(&r.preset, r.seed, &k, &c2w, r.spp)?;
    std::fs::create_dir_all(&r.out).with_context(|| format!("creating {}", r.out.display()))?;
    files::write_atomic(
        &r.out.join("rgb.png"),
        &files::encode_rgb_png(k.width, k.height, &view.rgb),
    )?;
    let depth =
        files::encode_exr(k.width, k.height, &[("Y", &view.depth)]).map_err(anyhow::Error::msg)?;
    files::write_atomic(&r.out.join("depth.exr"), &depth)?;
    let chans: Vec<Vec<f32>> = (0..3)
        .map(|c| view.rgb.iter().map(|p| p[c]).collect())
        .collect();
    let rgb = files::encode_exr(
        k.width,
        k.height,
        &[("R", &chans[0]), ("G", &chans[1]), ("B", &chans[2])],
    )
    .map_err(anyhow::Error::msg)?;
    files::write_atomic(&r.out.join("rgb.exr"), &rgb)?;
    println!(
        "synth render: {} seed {} at {}x{} (fx {:.1}), spp {}x{} -> {} ({:.2} s)",
        r.preset,
        r.seed,
        k.width,
        k.height,
        k.fx,
        r.spp,
        r.spp,
        r.out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

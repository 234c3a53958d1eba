//! `mipslam demo`: the main job on an embedded default. It synthesises a short room0 sequence
//! (RGB-D and radio channel), reads it back through the dataset reader and checks the stored
//! depth against the analytic scene, runs the GPU check, runs the visual SLAM (tracking, mapping,
//! back end on the WGSL rasterizer), evaluates it (ATE, PSNR, SSIM at the training resolution
//! and half of it), runs radio MP-SLAM on the sequence's channel, runs the two coupled
//! (`mipslam fuse`), and prints the summary tables (visual only, radio only, fused) and where
//! the files are.

use anyhow::{Context, bail};
use clap::Args;
use datasets_synth::{Sequence, SynthConfig};
use fusion::radio_run::RadioMetrics;
use fusion::run::RunOptions;
use fusion::run::demo::{check_readback, fresh, fused_ate, sibling};
use fusion::run::fuse::{FuseOptions, FuseSummary};
use fusion::run::slam::{SlamOptions, SlamSummary};
use std::path::PathBuf;

/// Arguments of `mipslam demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Where to write the demo sequence.
    #[arg(long, default_value = "demo-out/room0")]
    out: PathBuf,
    /// Frames to synthesise.
    #[arg(long, default_value_t = 100)]
    frames: usize,
    /// Resolution scale relative to Replica (0.1334: 160×91).
    #[arg(long, default_value_t = 0.1334)]
    scale: f64,
    /// Anti-aliasing mode of the SLAM run.
    #[arg(long, default_value = "eaa")]
    aa: String,
}

/// The visual SLAM run and its evaluation.
struct Visual {
    out: PathBuf,
    summary: SlamSummary,
    metrics: fusion::eval::Metrics,
}

/// The fused run and its trajectory's ATE (SE(3)-aligned, unaligned).
struct Fused {
    out: PathBuf,
    summary: FuseSummary,
    ate: (f64, f64),
}

/// Runs `mipslam demo`.
pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    let t_demo = std::time::Instant::now();
    let seq = synthesise_and_read_back(&args)?;
    gpu_check()?;
    let visual = visual(&args, &seq)?;
    // The radio half on the same sequence: MPC extraction from the simulated channel and
    // BP-SLAM with virtual anchors, the camera orientation (plus noise) as input.
    let radio_out = sibling(&args.out, "radio");
    let m_radio =
        super::radio::run_with_metrics(super::radio::default_args(&args.out, &radio_out)?)?;
    if m_radio.agent_rmse_after_skip > 0.1 {
        bail!(
            "radio SLAM: agent RMSE {:.3} m after frame {} (expected below 0.1 m)",
            m_radio.agent_rmse_after_skip,
            m_radio.skip
        );
    }
    let fused = fused(&args, &seq)?;
    print_comparison(&seq, &visual, &radio_out, &m_radio, &fused);
    print_figures(&seq, &visual, &m_radio, t_demo.elapsed().as_secs_f64());
    println!();
    println!(
        "demo: dataset in {}, SLAM run (traj_est.txt, map.ply, metrics.json, plots/) in {}, radio run in {}, fused run (traj_fused_tum.txt, alignment.json, fused_map.json) in {}",
        args.out.display(),
        visual.out.display(),
        radio_out.display(),
        fused.out.display()
    );
    let (m, r1) = (&visual.metrics, visual_rendering(&visual)?);
    if m.ate.rmse > 0.03 || r1.psnr < 20.0 {
        bail!(
            "visual SLAM far off its expected quality: ATE {:.2} cm (expected below 3), PSNR {:.2} dB (expected above 20)",
            100.0 * m.ate.rmse,
            r1.psnr
        );
    }
    Ok(())
}

/// Synthesises the sequence, reads it back and checks its depth against the scene.
fn synthesise_and_read_back(args: &DemoArgs) -> anyhow::Result<Sequence> {
    let cfg = SynthConfig {
        frames: args.frames,
        scale: args.scale,
        ..SynthConfig::default()
    };
    super::synth::synthesize_with_progress(&cfg, &args.out, true)?;
    let seq = Sequence::open(&args.out)
        .with_context(|| format!("reading back {}", args.out.display()))?;
    let worst = check_readback(&seq)?;
    let k = seq.intrinsics;
    println!(
        "demo: read back {} frames ({:?} layout, {}x{}); centre depth matches the scene within {:.2} mm",
        seq.len(),
        seq.layout,
        k.width,
        k.height,
        worst * 1e3
    );
    Ok(seq)
}

/// The GPU prefix-sum check.
fn gpu_check() -> anyhow::Result<()> {
    let ctx = splat::gpu::GpuContext::for_process().context("GPU check")?;
    let (ms, ok) = super::gpu::check(&ctx, 1 << 20)?;
    if !ok {
        bail!("GPU prefix sum disagrees with the CPU");
    }
    println!(
        "demo: GPU {} ok (prefix sum of 2^20 in {ms:.1} ms)",
        ctx.describe()
    );
    Ok(())
}

/// Visual SLAM on the sequence, then its evaluation.
fn visual(args: &DemoArgs, seq: &Sequence) -> anyhow::Result<Visual> {
    let slam_out = sibling(&args.out, "slam");
    fresh(&slam_out)?;
    let sa = SlamOptions {
        run: RunOptions {
            seq: args.out.clone(),
            out: Some(slam_out.clone()),
            aa: Some(args.aa.clone()),
            frames: None,
            config: None,
            resume: None,
            checkpoint_every: 25,
            max_gaussians: None,
            max_keyframe_images: None,
            renderer: "gpu".into(),
            quiet: false,
        },
        no_backend: false,
        start_from_gt: false,
    };
    let sr = fusion::run::slam::slam(&sa)?;
    // Evaluated with the depth rule the run used (its config.json).
    let planar_depth = super::eval::run_render_settings(&slam_out)?.is_some_and(|(_, p)| p);
    let opts = fusion::eval::EvalOptions {
        align: "se3".parse().map_err(anyhow::Error::msg)?,
        every: 5,
        scales: vec![1.0, 0.5],
        trajectory_only: false,
        max_diff: 0.02,
        rpe_delta: 1,
        aa: args.aa.parse().map_err(anyhow::Error::msg)?,
        planar_depth,
        spp: 4,
        gpu: true,
    };
    let (m, outputs) = fusion::eval::evaluate(seq, &slam_out, &opts)?;
    fusion::eval::write_outputs(&slam_out, &outputs)?;
    let v = Visual {
        out: slam_out,
        summary: sr,
        metrics: m,
    };
    visual_rendering(&v)?;
    Ok(v)
}

/// The rendering metrics at the training resolution.
fn visual_rendering(v: &Visual) -> anyhow::Result<&fusion::eval::ScaleMetrics> {
    v.metrics.rendering.first().context("no rendering metrics")
}

/// The two halves coupled: the fused pipeline on the same sequence.
fn fused(args: &DemoArgs, seq: &Sequence) -> anyhow::Result<Fused> {
    let fuse_out = sibling(&args.out, "fuse");
    fresh(&fuse_out)?;
    let fa = FuseOptions {
        run: RunOptions {
            seq: args.out.clone(),
            out: Some(fuse_out.clone()),
            resume: None,
            checkpoint_every: 25,
            max_gaussians: None,
            max_keyframe_images: None,
            aa: Some(args.aa.clone()),
            frames: None,
            config: None,
            renderer: "gpu".into(),
            quiet: false,
        },
        no_radio_factors: false,
        no_visual_orientation: false,
        no_plane_factors: false,
        particles: None,
        pfa: 1e-3,
        min_visible: 30,
    };
    let fr = fusion::run::fuse::fuse(&fa)?;
    super::fuse::print_summary(&fr.fused);
    let ate = fused_ate(seq, &fuse_out)?;
    Ok(Fused {
        out: fuse_out,
        summary: fr,
        ate,
    })
}

/// The table of the three runs side by side.
fn print_comparison(
    seq: &Sequence,
    visual: &Visual,
    radio_out: &std::path::Path,
    m_radio: &RadioMetrics,
    fused: &Fused,
) {
    let k = seq.intrinsics;
    let (fused_se3, fused_none) = fused.ate;
    let fr = &fused.summary;
    println!();
    println!(
        "| {} frames of room0 at {}x{} | ATE, SE(3)-aligned | ATE in the radio world frame, no alignment | map |",
        seq.len(),
        k.width,
        k.height
    );
    println!("|---|---|---|---|");
    println!(
        "| visual only (`{}`) | {:.2} cm | - (own frame) | {} Gaussians |",
        visual.out.display(),
        100.0 * visual.metrics.ate.rmse,
        visual.summary.gaussians
    );
    println!(
        "| radio only (`{}`) | - | {:.2} cm | {} VAs, OSPA {:.3} m |",
        radio_out.display(),
        100.0 * m_radio.agent_rmse,
        m_radio.detected,
        m_radio.ospa
    );
    println!(
        "| fused (`{}`) | {:.2} cm | {:.2} cm | alignment error {} ; VA OSPA {} |",
        fused.out.display(),
        100.0 * fused_se3,
        100.0 * fused_none,
        fr.fused
            .alignment_error
            .map_or("-".into(), |(r, t)| format!("{r:.2} deg / {t:.2} cm")),
        fr.fused
            .ospa_fused
            .map_or("-".into(), |o| format!("{o:.3} m"))
    );
}

/// The table of the demo's figures.
fn print_figures(seq: &Sequence, visual: &Visual, m_radio: &RadioMetrics, seconds: f64) {
    let k = seq.intrinsics;
    let (m, sr) = (&visual.metrics, &visual.summary);
    println!();
    println!(
        "| {} frames of room0 at {}x{} | value |",
        seq.len(),
        k.width,
        k.height
    );
    println!("|---|---|");
    println!(
        "| visual ATE RMSE (SE(3)-aligned, all frames) | {:.2} cm |",
        100.0 * m.ate.rmse
    );
    for r in &m.rendering {
        println!(
            "| PSNR / SSIM (8-bit sRGB) / depth L1 at {}x{} (every 5th frame) | {:.2} dB / {:.3} / {:.2} cm |",
            r.width, r.height, r.psnr, r.ssim, r.depth_l1_cm
        );
    }
    println!(
        "| SLAM: keyframes, Gaussians, wall time | {}, {}, {:.0} s ({:.0} ms tracking per frame, {:.0} ms mapping per keyframe) |",
        sr.keyframes, sr.gaussians, sr.seconds, sr.track_ms, sr.map_ms
    );
    println!(
        "| radio agent RMSE after frame {} / map OSPA | {:.2} cm / {:.3} m |",
        m_radio.skip,
        100.0 * m_radio.agent_rmse_after_skip,
        m_radio.ospa
    );
    println!("| demo wall time | {seconds:.0} s |");
}

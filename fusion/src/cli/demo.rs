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

/// Runs `mipslam demo`.
pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    let t_demo = std::time::Instant::now();
    let cfg = SynthConfig {
        frames: args.frames,
        scale: args.scale,
        ..SynthConfig::default()
    };
    super::synth::synthesize_with_progress(&cfg, &args.out, true)?;
    let seq = Sequence::open(&args.out)
        .with_context(|| format!("reading back {}", args.out.display()))?;
    let scene = seq
        .scene()?
        .context("the demo sequence has no scene.json")?;
    // Depth at the centre pixel of every 10th frame against a fresh ray cast.
    let k = seq.intrinsics;
    let mut worst: f64 = 0.0;
    for f in seq.frames.iter().step_by(10) {
        let frame = seq.frame(f.index)?;
        let c2w = f.c2w.context("frame without pose")?;
        let (u, v) = (k.width / 2, k.height / 2);
        let dir = glam::DMat3::from_mat4(c2w) * k.ray(f64::from(u), f64::from(v));
        let hit = scene
            .intersect(c2w.w_axis.truncate(), dir, 1e-9)
            .context("centre ray escaped the room")?;
        let stored = f64::from(frame.depth[(v * k.width + u) as usize]);
        worst = worst.max((stored - hit.t).abs());
    }
    if worst > 1.0 / seq.depth_scale {
        bail!("stored depth differs from the scene by {worst:.5} m");
    }
    println!(
        "demo: read back {} frames ({:?} layout, {}x{}); centre depth matches the scene within {:.2} mm",
        seq.len(),
        seq.layout,
        k.width,
        k.height,
        worst * 1e3
    );
    match splat::gpu::GpuContext::for_process() {
        Ok(ctx) => {
            let (ms, ok) = super::gpu::check(&ctx, 1 << 20)?;
            if !ok {
                bail!("GPU prefix sum disagrees with the CPU");
            }
            println!(
                "demo: GPU {} ok (prefix sum of 2^20 in {ms:.1} ms)",
                ctx.describe()
            );
        }
        Err(e) => bail!("GPU check: {e}"),
    }
    // Visual SLAM on the sequence, then its evaluation.
    let slam_out = sibling(&args.out, "slam");
    fresh(&slam_out)?;
    let sa = super::slam::SlamArgs {
        seq: Some(args.out.clone()),
        out: Some(slam_out.clone()),
        aa: Some(args.aa.clone()),
        frames: None,
        config: None,
        resume: None,
        checkpoint_every: 25,
        max_gaussians: None,
        renderer: "gpu".into(),
        no_backend: false,
        start_from_gt: false,
        print_config: false,
        quiet: false,
    };
    let sr = super::slam::slam(&sa)?;
    let opts = fusion::eval::EvalOptions {
        align: "se3".parse().map_err(anyhow::Error::msg)?,
        every: 5,
        scales: vec![1.0, 0.5],
        trajectory_only: false,
        max_diff: 0.02,
        rpe_delta: 1,
        aa: args.aa.parse().map_err(anyhow::Error::msg)?,
        spp: 4,
        gpu: true,
    };
    let (m, outputs) = fusion::eval::evaluate(&seq, &slam_out, &opts)?;
    fusion::eval::write_outputs(&slam_out, &outputs)?;
    let r1 = m.rendering.first().context("no rendering metrics")?;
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
    // The two halves coupled: the fused pipeline on the same sequence.
    let fuse_out = sibling(&args.out, "fuse");
    fresh(&fuse_out)?;
    let fa = super::fuse::FuseArgs {
        seq: Some(args.out.clone()),
        out: Some(fuse_out.clone()),
        resume: None,
        checkpoint_every: 25,
        max_gaussians: None,
        aa: Some(args.aa.clone()),
        frames: None,
        config: None,
        no_radio_factors: false,
        no_visual_orientation: false,
        no_plane_factors: false,
        particles: None,
        renderer: "gpu".into(),
        pfa: 1e-3,
        min_visible: 30,
        print_config: false,
        quiet: false,
    };
    let fr = super::fuse::fuse(&fa)?;
    let scores = fusion::eval::segments::score_run(&seq, &fuse_out, 0.02)?;
    let pick = |name: &str, align: fusion::eval::trajectory::Alignment| {
        scores
            .iter()
            .find(|s| s.name == name && s.align == align)
            .map(|s| s.all.rmse)
    };
    use fusion::eval::trajectory::Alignment as Al;
    let fused_se3 = pick("fused", Al::Se3).context("no fused trajectory score")?;
    let fused_none = pick("fused", Al::None).context("no fused trajectory score")?;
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
        slam_out.display(),
        100.0 * m.ate.rmse,
        sr.gaussians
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
        fuse_out.display(),
        100.0 * fused_se3,
        100.0 * fused_none,
        fr.fused
            .alignment_error
            .map_or("-".into(), |(r, t)| format!("{r:.2} deg / {t:.2} cm")),
        fr.fused
            .ospa_fused
            .map_or("-".into(), |o| format!("{o:.3} m"))
    );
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
    println!(
        "| demo wall time | {:.0} s |",
        t_demo.elapsed().as_secs_f64()
    );
    println!();
    println!(
        "demo: dataset in {}, SLAM run (traj_est.txt, map.ply, metrics.json, plots/) in {}, radio run in {}, fused run (traj_fused_tum.txt, alignment.json, fused_map.json) in {}",
        args.out.display(),
        slam_out.display(),
        radio_out.display(),
        fuse_out.display()
    );
    if m.ate.rmse > 0.03 || r1.psnr < 20.0 {
        bail!(
            "visual SLAM far off its expected quality: ATE {:.2} cm (expected below 3), PSNR {:.2} dB (expected above 20)",
            100.0 * m.ate.rmse,
            r1.psnr
        );
    }
    Ok(())
}

/// `<dir>-<suffix>` beside `dir`.
/// Removes the demo's own run directory from an earlier demo (the sequence is re-synthesised
/// with --force likewise): a run directory that holds a checkpoint is otherwise refused.
fn fresh(dir: &std::path::Path) -> anyhow::Result<()> {
    if dir.exists() {
        std::fs::remove_dir_all(dir)
            .with_context(|| format!("removing the earlier demo run {}", dir.display()))?;
    }
    Ok(())
}

fn sibling(dir: &std::path::Path, suffix: &str) -> PathBuf {
    dir.with_file_name(format!(
        "{}-{suffix}",
        dir.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    ))
}

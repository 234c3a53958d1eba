//! `mipslam demo`: the main job on an embedded default. Until the SLAM pipeline lands it
//! synthesises a short room0 sequence, reads it back through the dataset reader, checks the
//! stored depth against the analytic scene, runs the GPU check, and fits a small Gaussian map to
//! four ground-truth views on the WGSL rasterizer (forward and backward), then recovers a
//! perturbed camera on it, and runs radio MP-SLAM on the sequence's simulated channel.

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
    #[arg(long, default_value_t = 60)]
    frames: usize,
    /// Steps of the fitting demonstration (and of its pose refinement).
    #[arg(long, default_value_t = 120)]
    fit_steps: usize,
}

/// Runs `mipslam demo`.
pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    let cfg = SynthConfig {
        frames: args.frames,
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
    match splat::gpu::GpuContext::new(splat::gpu::AdapterPreference::Cpu) {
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
    let fit = super::fit::FitArgs {
        preset: "room0".into(),
        seed: 1,
        views: 4,
        gaussians: 4000,
        iterations: args.fit_steps,
        scale: 0.25,
        aa: "eaa".into(),
        pose_iterations: args.fit_steps,
        out: Some(args.out.join("fitted_map.ply")),
        map: None,
        depth_weight: 1.0,
        pose_lr: 1e-3,
        pose_lr_decay: 0.01,
        pose_solver: "adam".into(),
        track_config: None,
        every: 20,
    };
    let r = super::fit::fit(&fit)?;
    if r.psnr_after <= r.psnr_before {
        bail!(
            "fitting did not improve the map ({:.2} -> {:.2} dB)",
            r.psnr_before,
            r.psnr_after
        );
    }
    // The radio half on the same sequence: MPC extraction from the simulated channel and
    // BP-SLAM with virtual anchors, the camera orientation (plus noise) as input.
    let radio_out = args.out.with_file_name(format!(
        "{}-radio",
        args.out
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    ));
    let m = super::radio::run_with_metrics(super::radio::default_args(&args.out, &radio_out)?)?;
    if m.agent_rmse_after_skip > 0.1 {
        bail!(
            "radio SLAM: agent RMSE {:.3} m after frame {} (expected below 0.1 m)",
            m.agent_rmse_after_skip,
            m.skip
        );
    }
    println!(
        "demo: done; dataset and fitted map in {}, radio run in {}",
        args.out.display(),
        radio_out.display()
    );
    Ok(())
}

//! `mipslam`: the command-line program. One subcommand per job; `--help` on each explains every
//! flag and its default.

mod cli;

use clap::{Parser, Subcommand};

/// Anti-aliased 3D Gaussian-splatting SLAM fused with radio multipath SLAM.
#[derive(Debug, Parser)]
#[command(name = "mipslam", version, about, long_about = None)]
struct Args {
    /// GPU adapter for the WGSL rasterizer: auto (a discrete GPU, then an integrated one, then
    /// lavapipe), cpu (lavapipe only), or part of an adapter's name (`mipslam gpu` lists them).
    #[arg(long, global = true, env = "MIPSLAM_ADAPTER", default_value = "auto")]
    adapter: splat::gpu::AdapterChoice,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Synthesise a Replica-like RGB-D sequence with exact ground truth (or list the presets,
    /// or render one ground-truth view).
    Synth(Box<cli::synth::SynthArgs>),
    /// Run the main job on an embedded default: synthesise a short room0 sequence, read it
    /// back, check it against the analytic scene and run the GPU check.
    Demo(cli::demo::DemoArgs),
    /// Show the GPU adapter mipslam would use and run a compute kernel on it.
    Gpu(cli::gpu::GpuArgs),
    /// Render a 3DGS map (PLY or KHR_gaussian_splatting .glb) at one camera: rgb.png and float EXR of RGB, depth and alpha.
    Render(cli::render::RenderArgs),
    /// Evaluate a run against a dataset: ATE/RPE, PSNR/SSIM/depth at several scales, plots, or
    /// score two images (`eval images A B`).
    Eval(Box<cli::eval::EvalArgs>),
    /// Compare the metrics.json of several runs in one table (markdown, optional CSV).
    Compare(cli::eval::CompareArgs),
    /// Fit randomly initialised Gaussians to views of a synthetic scene (the gradient check end
    /// to end), then recover a perturbed camera by pose-only optimisation.
    Fit(Box<cli::fit::FitArgs>),
    /// Optimise a g2o SE(3) pose graph (Levenberg–Marquardt, optional SA-PGO check).
    Pgo(cli::pgo::PgoArgs),
    /// Radio multipath SLAM on a sequence's channel: MPC extraction, BP-SLAM with virtual
    /// anchors, map and trajectory metrics.
    Radio(Box<cli::radio::RadioArgs>),
    /// RGB-D Gaussian-splatting SLAM over a sequence (tracking, mapping, SA-PGO back end),
    /// writing a run directory that `mipslam eval` scores.
    Slam(Box<cli::slam::SlamArgs>),
    /// Visual and radio SLAM coupled: the map alignment, the tracker's orientation and
    /// odometry into the radio filter, radio factors on the visual pose graph; both maps in
    /// the radio world frame.
    Fuse(Box<cli::fuse::FuseArgs>),
    /// Export a run's map as glTF 2.0 binary (KHR_gaussian_splatting) with its trajectories,
    /// keyframe cameras, anchors and walls, or as INRIA PLY.
    Export(cli::export::ExportArgs),
    /// Serve a browser viewer of a run's exported map on 127.0.0.1.
    View(cli::view::ViewArgs),
    /// Benchmarks that print figures with the problem size and a same-run baseline.
    Bench(cli::bench::BenchArgs),
}

/// Without a usable `XDG_RUNTIME_DIR` (a headless machine, a container, CI), Mesa's Vulkan
/// device-selection layer tries to reach a Wayland display while the loader starts and
/// libwayland prints "error: XDG_RUNTIME_DIR is invalid or not set in the environment." to
/// stderr, twice per adapter enumeration: harmless, but it reads as a failure. The layer only
/// reorders GPUs, and mipslam picks its adapter itself (`--adapter`), so in that case the
/// program re-executes itself (same process, same arguments) with the layer's documented off
/// switch `NODEVICE_SELECT=1`. Setting the variable in-process would need `unsafe`, which the
/// workspace forbids; an exec before anything started is the clean equivalent.
#[cfg(unix)]
fn quiet_vulkan_loader() {
    use std::os::unix::process::CommandExt;
    let runtime_ok =
        std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|d| std::path::Path::new(&d).is_dir());
    if runtime_ok || std::env::var_os("NODEVICE_SELECT").is_some() {
        return;
    }
    let Ok(exe) = std::env::current_exe() else {
        return;
    };
    let mut args = std::env::args_os();
    let arg0 = args.next();
    let mut cmd = std::process::Command::new(exe);
    if let Some(a0) = arg0 {
        cmd.arg0(a0);
    }
    // exec only returns on failure: then carry on with the messages.
    let _ = cmd.args(args).env("NODEVICE_SELECT", "1").exec();
}

#[cfg(not(unix))]
fn quiet_vulkan_loader() {}

fn main() -> std::process::ExitCode {
    quiet_vulkan_loader();
    let args = Args::parse();
    splat::gpu::set_process_choice(args.adapter.clone());
    let result = match args.command {
        Command::Synth(a) => cli::synth::run(*a),
        Command::Demo(a) => cli::demo::run(a),
        Command::Gpu(a) => cli::gpu::run(a),
        Command::Pgo(a) => cli::pgo::run(a),
        Command::Fit(a) => cli::fit::run(*a),
        Command::Eval(a) => cli::eval::run(*a),
        Command::Compare(a) => cli::eval::compare(a),
        Command::Render(a) => cli::render::run(a),
        Command::Export(a) => cli::export::run(a),
        Command::View(a) => cli::view::run(a),
        Command::Bench(a) => cli::bench::run(a),
        Command::Radio(a) => cli::radio::run(*a),
        Command::Slam(a) => cli::slam::run(*a),
        Command::Fuse(a) => cli::fuse::run(*a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

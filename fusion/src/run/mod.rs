//! The drivers of the `mipslam` subcommands that do the work: the visual SLAM run
//! ([`slam`]), the radio MP-SLAM run ([`radio`]), the Gaussian fit and pose recovery
//! ([`fit`]), the fused run ([`fuse`]) and the demo's own checks ([`demo`]). Each takes an
//! option struct that knows nothing of the command line (the CLI converts its arguments into
//! it), writes the run directory and returns what the CLI prints, so that the drivers are
//! tested by calling them, without spawning the binary.
//!
//! Progress goes to standard error (a progress bar, or log lines when quiet); lines a driver
//! prints on standard output as it goes are handed to a `say` callback (the CLI prints them,
//! a test may keep them).

pub mod checkpoint;
pub mod demo;
pub mod fit;
pub mod fuse;
pub mod memory;
pub mod options;
pub mod radio;
pub mod slam;

pub use options::RunOptions;

/// What a `--renderer` choice needs alive while an [`splat::engine::Engine`] borrows it: the GPU
/// context and rasterizer for `gpu`, nothing for `cpu` (the f64 reference).
pub type RendererParts = Option<(splat::gpu::GpuContext, splat::raster::gpu::GpuRasterizer)>;

/// Checks a `--renderer` value without creating anything.
pub fn check_renderer(name: &str) -> anyhow::Result<()> {
    match name {
        "gpu" | "cpu" => Ok(()),
        other => anyhow::bail!("--renderer {other}: expected gpu or cpu"),
    }
}

/// The parts of `--renderer NAME` (`gpu` or `cpu`).
pub fn renderer(name: &str) -> anyhow::Result<RendererParts> {
    use anyhow::Context;
    match name {
        "gpu" => {
            let ctx = splat::gpu::GpuContext::for_process()
                .context("GPU context for SLAM (--renderer cpu avoids it)")?;
            let raster = splat::raster::gpu::GpuRasterizer::new(&ctx);
            Ok(Some((ctx, raster)))
        }
        "cpu" => Ok(None),
        other => anyhow::bail!("--renderer {other}: expected gpu or cpu"),
    }
}

/// The engine over the parts.
pub fn engine(parts: &RendererParts) -> splat::engine::Engine<'_> {
    match parts {
        Some((ctx, raster)) => splat::engine::Engine::Gpu { ctx, raster },
        None => splat::engine::Engine::Cpu,
    }
}

/// A progress bar for `total` steps of `what`, on standard error.
pub fn progress_bar(total: u64, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(total);
    let style = indicatif::ProgressStyle::with_template(
        "{msg} [{elapsed_precise}] {wide_bar} {pos}/{len} ({per_sec}, eta {eta})",
    )
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    bar.set_style(style);
    bar.set_message(what.to_owned());
    bar
}

/// Reports step `i` of the final refinement's `steps` (loss `l`, started at `started`) on
/// `bar`, and where the bar draws nothing (quiet, or stderr a log file) as a line every 5 % of
/// the steps: at 600×340 the refinement runs for an hour.
pub(crate) fn refine_progress(
    bar: &indicatif::ProgressBar,
    i: usize,
    steps: usize,
    l: f64,
    started: std::time::Instant,
) {
    bar.set_message(format!("final refinement, loss {l:.4}"));
    bar.set_position(i as u64);
    if bar.is_hidden() && i > 0 && i.is_multiple_of(steps.div_ceil(20).max(1)) {
        eprintln!(
            "final refinement: step {i}/{steps}, loss {l:.4}, {:.0} s",
            started.elapsed().as_secs_f64()
        );
    }
}

/// A progress bar for `total` steps of `what`, or a hidden one when `quiet`.
pub(crate) fn bar_unless(quiet: bool, total: u64, what: &str) -> indicatif::ProgressBar {
    if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        progress_bar(total, what)
    }
}

//! One module per subcommand.

pub mod bench;
pub mod bench_radio;
pub mod demo;
pub mod eval;
pub mod export;
pub mod fingerprint;
pub mod fit;
pub mod fuse;
pub mod gpu;
pub mod pgo;
pub mod radio;
pub mod render;
pub mod slam;
pub mod synth;
pub mod view;

/// Parses 16 whitespace- or comma-separated numbers (row-major 4×4 c2w).
pub fn parse_c2w(text: &str) -> anyhow::Result<glam::DMat4> {
    let values: Result<Vec<f64>, _> = text
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|s| !s.is_empty())
        .map(str::parse::<f64>)
        .collect();
    let values = values.map_err(|e| anyhow::anyhow!("--c2w: {e}"))?;
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        anyhow::bail!(
            "--c2w: entry {} is {} (every entry must be finite)",
            i + 1,
            values[i]
        );
    }
    let arr: [f64; 16] = values.try_into().map_err(|v: Vec<f64>| {
        anyhow::anyhow!("--c2w needs 16 numbers (row-major 4x4), got {}", v.len())
    })?;
    Ok(datasets_synth::camera::from_row_major(&arr))
}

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
    match name {
        "gpu" => {
            let ctx = splat::gpu::GpuContext::for_process().map_err(|e| {
                anyhow::anyhow!("GPU context for SLAM (--renderer cpu avoids it): {e}")
            })?;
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

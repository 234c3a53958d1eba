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
pub mod run_args;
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
    let values = anyhow::Context::context(values, "--c2w")?;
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

pub use fusion::run::progress_bar;

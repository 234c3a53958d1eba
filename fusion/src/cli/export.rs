//! `mipslam export`: a run's map as a binary glTF with `KHR_gaussian_splatting` (or the INRIA
//! PLY), with the trajectories, keyframe cameras, base stations, virtual anchors and walls.

use anyhow::{Context, bail};
use clap::Args;
use datasets_synth::files;
use fusion::export::{ExportOptions, run_scene};
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `mipslam export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The run directory (of `mipslam slam` or `mipslam fuse`).
    pub run: PathBuf,
    /// The output file (written atomically).
    #[arg(long)]
    pub out: PathBuf,
    /// glb (glTF 2.0 binary with KHR_gaussian_splatting) or ply (INRIA 3DGS PLY).
    #[arg(long, default_value = "glb")]
    pub format: String,
    /// Keep at most N Gaussians: the most opaque and largest (opacity × projected area).
    #[arg(long)]
    pub max_gaussians: Option<usize>,
    /// Drop Gaussians whose opacity is below A.
    #[arg(long, default_value_t = 0.0)]
    pub min_opacity: f32,
    /// The run's sequence (keyframe intrinsics, ground truth); default: config.json's.
    #[arg(long)]
    pub sequence: Option<PathBuf>,
}

/// Runs `mipslam export`.
pub fn run(a: ExportArgs) -> anyhow::Result<()> {
    if !(0.0..=1.0).contains(&a.min_opacity) {
        bail!(
            "--min-opacity {}: expected a value in [0, 1]",
            a.min_opacity
        );
    }
    if a.max_gaussians == Some(0) {
        bail!("--max-gaussians 0 would export nothing");
    }
    let start = Instant::now();
    let opts = ExportOptions {
        max_gaussians: a.max_gaussians,
        min_opacity: a.min_opacity,
        sequence: a.sequence.clone(),
    };
    let rs = run_scene(&a.run, &opts)?;
    let n = rs.scene.gaussians.len();
    let bytes = match a.format.as_str() {
        "glb" => fusion::glb::write::write(&rs.scene)
            .with_context(|| format!("exporting {}", a.run.display()))?,
        "ply" => {
            if rs.scene.gaussians.is_empty() {
                bail!("the map has no Gaussians (after --min-opacity / --max-gaussians)");
            }
            splat::ply::write(&rs.scene.gaussians)
        }
        other => bail!("--format {other}: expected glb or ply"),
    };
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    files::write_atomic(&a.out, &bytes)?;
    for note in &rs.notes {
        eprintln!("note: {note}");
    }
    println!(
        "export: {n} of {} Gaussians, {} cameras, {} markers, {} walls -> {} ({} bytes, {:.1} bytes per Gaussian, {:.2} s)",
        rs.total_gaussians,
        rs.scene.cameras.len(),
        rs.scene.markers.len(),
        rs.scene.walls.len(),
        a.out.display(),
        bytes.len(),
        bytes.len() as f64 / n.max(1) as f64,
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

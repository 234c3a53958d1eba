//! `mipslam bench export`: the .glb writer and reader on N Gaussians on room0's surfaces,
//! beside the PLY writer (the baseline).

use anyhow::{Context, bail};
use clap::Args;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, Args)]
pub(super) struct ExportBench {
    /// Gaussian counts.
    #[arg(long, value_delimiter = ',', default_value = "100000")]
    gaussians: Vec<usize>,
    /// Also write the largest map here (with one keyframe camera inside the room), e.g. for
    /// timing `mipslam view` on it.
    #[arg(long)]
    out: Option<PathBuf>,
}

pub(super) fn bench_export(b: &ExportBench) -> anyhow::Result<()> {
    use fusion::glb::{SourceFrame, read, write};
    println!(
        "| Gaussians | .glb write | bytes/Gaussian | .glb read | PLY write (baseline) | PLY bytes/Gaussian |"
    );
    println!("|---|---|---|---|---|---|");
    let mut last = None;
    for &n in &b.gaussians {
        // The raster benchmark's map: Gaussians on room0's surfaces seen from its first camera.
        let (g, c2w) = super::room_gaussians(n)?;
        let scene = write::MapScene {
            gaussians: g.clone(),
            frame: SourceFrame::ZUpWorld,
            polylines: Vec::new(),
            cameras: vec![write::KeyframeCamera {
                name: "keyframe/000000".into(),
                frame: 0,
                c2w,
                intrinsics: datasets_synth::Intrinsics::replica_scaled(0.25),
            }],
            markers: Vec::new(),
            walls: Vec::new(),
            extras: serde_json::Map::new(),
        };
        let median = |f: &mut dyn FnMut() -> f64| {
            let mut t: Vec<f64> = (0..3).map(|_| f()).collect();
            t.sort_by(f64::total_cmp);
            t[1]
        };
        let mut bytes = Vec::new();
        let tw = median(&mut || {
            let s = Instant::now();
            bytes = write::write(&scene).unwrap_or_default();
            s.elapsed().as_secs_f64()
        });
        if bytes.is_empty() {
            bail!("the .glb writer failed on the synthetic room");
        }
        let tr = median(&mut || {
            let s = Instant::now();
            let ok = read::read(&bytes).is_ok();
            if ok {
                s.elapsed().as_secs_f64()
            } else {
                f64::NAN
            }
        });
        let mut ply = Vec::new();
        let tp = median(&mut || {
            let s = Instant::now();
            ply = splat::ply::write(&g);
            s.elapsed().as_secs_f64()
        });
        println!(
            "| {n} | {:.3} s | {:.1} | {:.3} s | {:.3} s | {:.1} |",
            tw,
            bytes.len() as f64 / n as f64,
            tr,
            tp,
            ply.len() as f64 / n as f64
        );
        last = Some(bytes);
    }
    println!(
        "(.glb at SH degree 0, float attributes: POSITION 12 + ROTATION 16 + SCALE 12 + OPACITY 4 + SH0 12 + COLOR_0 16 bytes, plus the JSON)"
    );
    if let (Some(path), Some(bytes)) = (&b.out, last) {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        datasets_synth::files::write_atomic(path, &bytes)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

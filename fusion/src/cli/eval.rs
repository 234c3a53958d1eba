//! `mipslam eval`, `mipslam eval images`, `mipslam compare`.

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use datasets_synth::{Sequence, files};
use fusion::eval::{self, EvalOptions, image as metrics};
use std::path::{Path, PathBuf};

/// Arguments of `mipslam eval`.
#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct EvalArgs {
    #[command(subcommand)]
    images: Option<EvalCommand>,
    /// The dataset (synthetic, Replica or TUM layout) with the ground truth.
    seq: Option<PathBuf>,
    /// The run: a directory with traj_est_tum.txt or traj_est.txt (and map.ply), or a trajectory
    /// file (TUM: 8 numbers per line; Replica: 16).
    run: Option<PathBuf>,
    /// Alignment of the estimate before ATE: se3, sim3 or none.
    #[arg(long, default_value = "se3")]
    align: String,
    /// Render every N-th associated frame.
    #[arg(long, default_value_t = 5)]
    every: usize,
    /// Resolution scales of the rendering evaluation, relative to the dataset's.
    #[arg(long, default_value = "2,1,0.5,0.25", value_delimiter = ',')]
    scales: Vec<f64>,
    /// Trajectory metrics only (no map.ply needed).
    #[arg(long)]
    trajectory_only: bool,
    /// Output directory (default: RUN when it is a directory, else the trajectory file's folder).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Anti-aliasing mode of the map renders: eaa, mip or point (default: the run's, from its
    /// config.json; eaa when there is none).
    #[arg(long)]
    aa: Option<String>,
    /// Render each Gaussian's depth planar across its footprint, as a run made with
    /// `planar_depth` does (default: as the run's config.json says; centre depths when there is
    /// none).
    #[arg(long, conflicts_with = "centre_depth")]
    planar_depth: bool,
    /// Render each Gaussian's centre depth whatever the run's config.json says.
    #[arg(long)]
    centre_depth: bool,
    /// Timestamp association tolerance, seconds.
    #[arg(long, default_value_t = 0.02)]
    max_diff: f64,
    /// RPE frame delta.
    #[arg(long, default_value_t = 1)]
    rpe_delta: usize,
    /// Supersampling (per axis) of the re-rendered ground truth.
    #[arg(long, default_value_t = 4)]
    spp: u32,
    /// Map renderer: gpu (the WGSL rasterizer) or cpu (the f64 reference).
    #[arg(long, default_value = "gpu")]
    renderer: String,
}

#[derive(Debug, Subcommand)]
enum EvalCommand {
    /// PSNR and SSIM of two images (PNG: sRGB, or EXR: linear R, G, B or Y).
    Images(ImagesArgs),
}

#[derive(Debug, Args)]
struct ImagesArgs {
    /// The image to score.
    a: PathBuf,
    /// The reference.
    b: PathBuf,
    /// Mask image: pixels that are non-zero are kept for the masked PSNR.
    #[arg(long)]
    mask: Option<PathBuf>,
}

/// Arguments of `mipslam compare`.
#[derive(Debug, Args)]
pub struct CompareArgs {
    /// Run directories holding metrics.json.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Also write the table as CSV here.
    #[arg(long)]
    csv: Option<PathBuf>,
}

fn read_image(path: &Path) -> anyhow::Result<(u32, u32, Vec<[f32; 3]>)> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    if ext == "exr" {
        if let Ok((w, h, r)) = files::read_exr_channel(path, "R") {
            let (_, _, g) = files::read_exr_channel(path, "G")?;
            let (_, _, b) = files::read_exr_channel(path, "B")?;
            anyhow::ensure!(
                g.len() == r.len() && b.len() == r.len(),
                "{}: channels R, G, B hold {}, {}, {} samples",
                path.display(),
                r.len(),
                g.len(),
                b.len()
            );
            return Ok((w, h, (0..r.len()).map(|i| [r[i], g[i], b[i]]).collect()));
        }
        let (w, h, y) = files::read_exr_channel(path, "Y")?;
        return Ok((w, h, y.iter().map(|v| [*v; 3]).collect()));
    }
    Ok(files::read_rgb(path)?)
}

/// The 8-bit sRGB codes of an image as stored: a PNG's own bytes (8-bit RGB; 16-bit PNGs are
/// rounded to 8 bits), an EXR's linear floats encoded as an 8-bit sRGB file would hold them.
fn stored_image(path: &Path, linear: &[[f32; 3]]) -> anyhow::Result<Vec<[u8; 3]>> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    if ext == "exr" {
        return Ok(metrics::stored(linear));
    }
    let img = image::open(path)
        .with_context(|| format!("reading {}", path.display()))?
        .to_rgb8();
    Ok(img.pixels().map(|p| p.0).collect())
}

fn images(a: ImagesArgs) -> anyhow::Result<()> {
    let (wa, ha, ia) = read_image(&a.a)?;
    let (wb, hb, ib) = read_image(&a.b)?;
    if (wa, ha) != (wb, hb) {
        bail!(
            "{} is {wa}x{ha} but {} is {wb}x{hb}",
            a.a.display(),
            a.b.display()
        );
    }
    let mask = match &a.mask {
        Some(m) => {
            let (wm, hm, im) = read_image(m)?;
            if (wm, hm) != (wa, ha) {
                bail!(
                    "mask {} is {wm}x{hm}, the images are {wa}x{ha}",
                    m.display()
                );
            }
            Some(
                im.iter()
                    .map(|p| p.iter().any(|v| *v > 0.0))
                    .collect::<Vec<bool>>(),
            )
        }
        None => None,
    };
    let (sa, sb) = (stored_image(&a.a, &ia)?, stored_image(&a.b, &ib)?);
    let (w, h) = (wa as usize, ha as usize);
    let psnr = metrics::psnr8(&sa, &sb, None);
    let ssim = metrics::ssim8(&sa, &sb, w, h).map_err(anyhow::Error::msg)?;
    let mut out = serde_json::json!({
        "a": a.a, "b": a.b, "width": wa, "height": ha,
        "psnr": psnr, "ssim": ssim,
        "psnr_linear": metrics::psnr(&ia, &ib, None),
        "ssim_linear": metrics::ssim(&ia, &ib, w, h).map_err(anyhow::Error::msg)?,
        "convention": metrics::CONVENTION,
    });
    if let Some(m) = &mask {
        out["psnr_masked"] = serde_json::json!(metrics::psnr8(&sa, &sb, Some(m)));
    }
    println!("{out}");
    Ok(())
}

/// How the run rendered its map, from the `config.json` that `mipslam slam` writes beside its
/// map (in RUN, or beside RUN when it is a trajectory file): the anti-aliasing mode and whether
/// depths are planar. `None` when there is no such file or it holds no SLAM settings (a fused
/// run's, an older run's); an error when it exists but cannot be read.
pub(super) fn run_render_settings(run: &Path) -> anyhow::Result<Option<(String, bool)>> {
    let dir = if run.is_dir() {
        run.to_path_buf()
    } else {
        run.parent().map(Path::to_path_buf).unwrap_or_default()
    };
    let path = dir.join("config.json");
    if !path.is_file() {
        return Ok(None);
    }
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{}: not valid JSON", path.display()))?;
    let slam = &v["slam"];
    let Some(aa) = slam["aa"].as_str() else {
        return Ok(None);
    };
    Ok(Some((
        aa.to_owned(),
        slam["planar_depth"].as_bool().unwrap_or(false),
    )))
}

/// The evaluation's options from the flags (checked), with the run's own render settings
/// (`run_render_settings`) where no flag gives them.
fn options(args: &EvalArgs) -> anyhow::Result<EvalOptions> {
    if args.scales.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
        bail!("--scales must be positive");
    }
    let from_run = match (&args.run, args.trajectory_only) {
        (Some(run), false) => run_render_settings(run)?,
        _ => None,
    };
    let aa = match (&args.aa, &from_run) {
        (Some(aa), _) => aa.clone(),
        (None, Some((aa, _))) => aa.clone(),
        (None, None) => "eaa".to_owned(),
    };
    let planar_depth = if args.planar_depth {
        true
    } else if args.centre_depth {
        false
    } else {
        from_run.as_ref().is_some_and(|(_, p)| *p)
    };
    if let Some((run_aa, run_planar)) = &from_run {
        let depth = |p: bool| if p { "planar" } else { "centre" };
        println!(
            "eval: renders with {aa}, {} depths (the run's config.json: {run_aa}, {} depths)",
            depth(planar_depth),
            depth(*run_planar)
        );
        if *run_aa != aa || *run_planar != planar_depth {
            eprintln!(
                "eval: warning: the flags render the map otherwise than the run was made; its PSNR and depth error will not be the run's"
            );
        }
    }
    Ok(EvalOptions {
        align: args.align.parse().map_err(anyhow::Error::msg)?,
        every: args.every.max(1),
        scales: args.scales.clone(),
        trajectory_only: args.trajectory_only,
        max_diff: args.max_diff,
        rpe_delta: args.rpe_delta,
        aa: aa.parse().map_err(anyhow::Error::msg)?,
        planar_depth,
        spp: args.spp.clamp(1, 64),
        gpu: match args.renderer.as_str() {
            "gpu" => true,
            "cpu" => false,
            other => bail!("--renderer {other}: expected gpu or cpu"),
        },
    })
}

/// Runs `mipslam eval`.
pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    if let Some(EvalCommand::Images(a)) = args.images {
        return images(a);
    }
    let (Some(seq_path), Some(run)) = (args.seq.clone(), args.run.clone()) else {
        bail!("usage: mipslam eval SEQ RUN [options] (or mipslam eval images A B)");
    };
    let opts = options(&args)?;
    let seq =
        Sequence::open(&seq_path).with_context(|| format!("opening {}", seq_path.display()))?;
    let out_dir = match args.out {
        Some(o) => o,
        None if run.is_dir() => run.clone(),
        None => run
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from(".")),
    };
    let (m, outputs) = eval::evaluate(&seq, &run, &opts)?;
    eval::write_outputs(&out_dir, &outputs)?;
    print_metrics(&m, &opts);
    let scores = trajectory_scores(&seq, &run, &opts)?;
    if !scores.is_empty() {
        let table = eval::segments::table(&scores);
        println!("{table}");
        write_scores(&out_dir, &scores, &table)?;
    }
    println!(
        "eval: wrote {} (metrics.json, metrics.csv, plots/{}) in {:.1} s",
        out_dir.display(),
        if scores.is_empty() {
            ""
        } else {
            ", trajectories.json, trajectories.md"
        },
        m.seconds
    );
    Ok(())
}

/// Prints the trajectory and rendering metrics.
fn print_metrics(m: &eval::Metrics, opts: &EvalOptions) {
    println!(
        "eval: {} pairs ({:?} alignment, scale {:.4})",
        m.pairs,
        opts.align,
        m.alignment["scale"].as_f64().unwrap_or(1.0)
    );
    println!(
        "  ATE  rmse {:.4} cm  mean {:.4}  median {:.4}  max {:.4}",
        100.0 * m.ate.rmse,
        100.0 * m.ate.mean,
        100.0 * m.ate.median,
        100.0 * m.ate.max
    );
    println!(
        "  RPE  {:.4} cm, {:.4} deg (rmse, delta {})",
        100.0 * m.rpe_translation_m.rmse,
        m.rpe_rotation_deg.rmse,
        opts.rpe_delta
    );
    if !m.rendering.is_empty() {
        println!(
            "  PSNR and SSIM on the 8-bit sRGB images as stored (the field's convention); linear light beside"
        );
        println!(
            "  scale  size       PSNR   PSNR(mask)  SSIM    depth L1 (cm)  PSNR lin  SSIM lin"
        );
        for s in &m.rendering {
            println!(
                "  {:<5}  {:>4}x{:<4}  {:>6.2}  {:>6.2}      {:.4}  {:<13.3}  {:>8.2}  {:.4}",
                s.scale,
                s.width,
                s.height,
                s.psnr,
                s.psnr_masked,
                s.ssim,
                s.depth_l1_cm,
                s.psnr_linear,
                s.ssim_linear
            );
        }
    }
    if let Some(o) = &m.map_depth_offset {
        println!(
            "  map depth at frame {}: Gaussian centres {:+.2} % (median; quartiles {:+.2} / {:+.2} %) behind the measured surface, {} Gaussians",
            o.frame,
            100.0 * o.median,
            100.0 * o.p25,
            100.0 * o.p75,
            o.gaussians
        );
    }
}

/// A fused run's trajectories side by side, and every trajectory over the degraded segments
/// of the sequence.
fn trajectory_scores(
    seq: &Sequence,
    run: &Path,
    opts: &EvalOptions,
) -> anyhow::Result<Vec<eval::segments::TrajectoryScore>> {
    let mut scores = if run.is_dir() {
        eval::segments::score_run(seq, run, opts.max_diff)?
    } else {
        Vec::new()
    };
    let segments = seq.degradations()?;
    if scores.is_empty()
        && !segments.is_empty()
        && let Some(gt) = seq.poses()
    {
        let gt: Vec<_> = gt.iter().map(eval::to_pose).collect();
        let est = eval::read_estimate(run)?;
        if est.timestamped {
            let e: Vec<_> = est
                .trajectory
                .stamps
                .iter()
                .copied()
                .zip(est.trajectory.poses.iter().copied())
                .collect();
            let truth = eval::segments::GroundTruth {
                seq,
                poses: &gt,
                segments: &segments,
                max_diff: opts.max_diff,
            };
            scores.push(eval::segments::score(
                "estimate", &est.path, &e, &truth, opts.align,
            )?);
        }
    }
    Ok(scores)
}

/// `trajectories.json` and `trajectories.md`.
fn write_scores(
    out_dir: &Path,
    scores: &[eval::segments::TrajectoryScore],
    table: &str,
) -> anyhow::Result<()> {
    files::write_atomic(
        &out_dir.join("trajectories.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "protocol": "ATE RMSE of positions per trajectory; the alignment (none or SE(3) Umeyama) is computed over all associated frames, then the errors are split by the degraded segments of degraded.json",
            "scores": scores,
        }))?
        .as_bytes(),
    )?;
    files::write_atomic(&out_dir.join("trajectories.md"), table.as_bytes())?;
    Ok(())
}

/// Runs `mipslam compare`.
pub fn compare(args: CompareArgs) -> anyhow::Result<()> {
    let mut rows = Vec::new();
    let mut scales: Vec<f64> = Vec::new();
    for r in &args.runs {
        let path = r.join("metrics.json");
        let text = files::read_text(&path)?;
        let v: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
        for s in v["rendering"].as_array().into_iter().flatten() {
            if let Some(x) = s["scale"].as_f64()
                && !scales.contains(&x)
            {
                scales.push(x);
            }
        }
        rows.push((r.display().to_string(), v));
    }
    let mut head = vec![
        "run".to_string(),
        "ATE rmse (cm)".into(),
        "RPE (cm)".into(),
        "RPE (deg)".into(),
    ];
    for s in &scales {
        head.push(format!("PSNR x{s}"));
        head.push(format!("SSIM x{s}"));
    }
    let mut table = vec![head];
    for (name, v) in &rows {
        let f = |x: &serde_json::Value, k: f64| {
            x.as_f64()
                .map(|y| format!("{:.4}", y * k))
                .unwrap_or_else(|| "-".into())
        };
        let mut row = vec![
            name.clone(),
            f(&v["ate"]["rmse"], 100.0),
            f(&v["rpe_translation_m"]["rmse"], 100.0),
            f(&v["rpe_rotation_deg"]["rmse"], 1.0),
        ];
        for s in &scales {
            let m = v["rendering"]
                .as_array()
                .and_then(|a| a.iter().find(|x| x["scale"].as_f64() == Some(*s)));
            row.push(m.map(|x| f(&x["psnr"], 1.0)).unwrap_or_else(|| "-".into()));
            row.push(m.map(|x| f(&x["ssim"], 1.0)).unwrap_or_else(|| "-".into()));
        }
        table.push(row);
    }
    for (i, row) in table.iter().enumerate() {
        println!("| {} |", row.join(" | "));
        if i == 0 {
            println!("|{}", "---|".repeat(row.len()));
        }
    }
    if let Some(csv) = &args.csv {
        let text: String = table.iter().map(|r| r.join(",") + "\n").collect();
        files::write_atomic(csv, text.as_bytes())?;
    }
    Ok(())
}

//! Evaluation: trajectory metrics (ATE/RPE after a stated alignment), image metrics (PSNR, SSIM,
//! depth L1) of map renders at the aligned estimated poses against ground truth re-rendered at
//! several resolutions, plots, and the `metrics.json` that states the protocol with the numbers.

pub mod image;
pub mod map_depth;
pub mod plot;
mod renders;
pub mod segments;
pub mod trajectory;

use anyhow::{Context, bail};
use datasets_synth::sequence::{Sequence, read_traj, read_tum_trajectory};
use datasets_synth::{Intrinsics, files};
use serde::Serialize;
use splat::raster::{AntiAliasing, Camera};
use std::path::{Path, PathBuf};
use std::time::Instant;
use trajectory::{Alignment, Pose, Stats, Trajectory};

/// glam c2w → nalgebra isometry.
pub fn to_pose(m: &glam::DMat4) -> Pose {
    let (_, q, t) = m.to_scale_rotation_translation();
    Pose::from_parts(
        nalgebra::Translation3::new(t.x, t.y, t.z),
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z)),
    )
}

/// `p` as 16 row-major numbers of its 4×4 matrix (the layout of Replica's `traj.txt` and of
/// the 4×4 matrices in our JSON files).
pub fn row_major(p: &Pose) -> [f64; 16] {
    let m = p.to_homogeneous();
    std::array::from_fn(|k| m[(k / 4, k % 4)])
}

/// The rasterizer's camera for intrinsics `k` at camera-to-world pose `c2w`.
pub fn camera_at(k: &Intrinsics, c2w: &Pose) -> Camera {
    Camera {
        width: k.width,
        height: k.height,
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
        world_to_camera: c2w.inverse(),
    }
}

/// An estimated trajectory and whether it carries real timestamps.
#[derive(Debug, Clone)]
pub struct Estimate {
    /// The poses and stamps.
    pub trajectory: Trajectory,
    /// True for TUM files (associate by time), false for Replica ones (by index).
    pub timestamped: bool,
    /// The file read.
    pub path: PathBuf,
}

/// Reads an estimate: a run directory (`traj_est_tum.txt`, else `traj_est.txt`) or a file (8
/// columns: TUM; 16: Replica).
pub fn read_estimate(run: &Path) -> anyhow::Result<Estimate> {
    let path = if run.is_dir() {
        let tum = run.join("traj_est_tum.txt");
        let rep = run.join("traj_est.txt");
        if tum.is_file() {
            tum
        } else if rep.is_file() {
            rep
        } else {
            bail!("{}: no traj_est_tum.txt or traj_est.txt", run.display());
        }
    } else {
        run.to_owned()
    };
    let text = files::read_text(&path)?;
    let cols = text
        .lines()
        .map(str::trim)
        .find(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| l.split_whitespace().count())
        .with_context(|| format!("{}: no poses", path.display()))?;
    let (trajectory, timestamped) = match cols {
        8 => {
            let t = read_tum_trajectory(&path)?;
            (
                Trajectory {
                    stamps: t.iter().map(|x| x.0).collect(),
                    poses: t.iter().map(|x| to_pose(&x.1)).collect(),
                },
                true,
            )
        }
        16 => {
            let p = read_traj(&path)?;
            (
                Trajectory {
                    stamps: (0..p.len()).map(|i| i as f64).collect(),
                    poses: p.iter().map(to_pose).collect(),
                },
                false,
            )
        }
        n => bail!(
            "{}: {n} numbers per line is neither TUM (8) nor Replica (16)",
            path.display()
        ),
    };
    Ok(Estimate {
        trajectory,
        timestamped,
        path,
    })
}

/// What to evaluate and how.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Alignment of the estimate to the ground truth.
    pub align: Alignment,
    /// Render every N-th associated frame.
    pub every: usize,
    /// Resolution scales relative to the sequence's.
    pub scales: Vec<f64>,
    /// Trajectory metrics only (no map needed).
    pub trajectory_only: bool,
    /// Timestamp association tolerance, seconds.
    pub max_diff: f64,
    /// RPE frame delta.
    pub rpe_delta: usize,
    /// Anti-aliasing mode of the map renders.
    pub aa: AntiAliasing,
    /// Render each Gaussian's depth planar across its footprint (a run made with
    /// `planar_depth`); false: its centre's depth.
    pub planar_depth: bool,
    /// Supersampling of the re-rendered ground truth (samples per axis).
    pub spp: u32,
    /// Render the map with the WGSL rasterizer (true) or the f64 CPU reference (false).
    pub gpu: bool,
}

/// Per-frame rendering metrics at one scale.
#[derive(Debug, Clone, Serialize)]
pub struct FrameMetrics {
    /// Ground-truth frame index.
    pub frame: usize,
    /// PSNR over all pixels, dB (stored 8-bit sRGB, the field's convention).
    pub psnr: f64,
    /// PSNR over pixels with valid ground-truth depth, dB (stored 8-bit sRGB).
    pub psnr_masked: f64,
    /// SSIM (stored 8-bit sRGB).
    pub ssim: f64,
    /// PSNR on linear-light floats, dB.
    pub psnr_linear: f64,
    /// SSIM on linear-light floats.
    pub ssim_linear: f64,
    /// Depth L1 over valid pixels, cm.
    pub depth_l1_cm: f64,
}

/// Rendering metrics at one scale.
#[derive(Debug, Clone, Serialize)]
pub struct ScaleMetrics {
    /// Scale relative to the sequence resolution.
    pub scale: f64,
    /// Render width.
    pub width: u32,
    /// Render height.
    pub height: u32,
    /// Mean PSNR, dB (stored 8-bit sRGB, the field's convention).
    pub psnr: f64,
    /// Mean masked PSNR, dB (stored 8-bit sRGB).
    pub psnr_masked: f64,
    /// Mean SSIM (stored 8-bit sRGB).
    pub ssim: f64,
    /// Mean PSNR on linear-light floats, dB.
    pub psnr_linear: f64,
    /// Mean SSIM on linear-light floats.
    pub ssim_linear: f64,
    /// Mean depth L1, cm.
    pub depth_l1_cm: f64,
    /// Per frame.
    pub frames: Vec<FrameMetrics>,
}

/// Everything `metrics.json` holds.
#[derive(Debug, Clone, Serialize)]
pub struct Metrics {
    /// How the numbers were computed.
    pub protocol: serde_json::Value,
    /// Associated pose pairs.
    pub pairs: usize,
    /// ATE of positions after alignment, metres.
    pub ate: Stats,
    /// ATE over keyframes (RUN/keyframes.txt), when given.
    pub ate_keyframes: Option<Stats>,
    /// RPE translation, metres.
    pub rpe_translation_m: Stats,
    /// RPE rotation, degrees.
    pub rpe_rotation_deg: Stats,
    /// The alignment found: rotation (row-major), translation, scale.
    pub alignment: serde_json::Value,
    /// Rendering metrics per scale (empty with --trajectory-only).
    pub rendering: Vec<ScaleMetrics>,
    /// Where the map's Gaussians sit against the first associated frame's measured depth
    /// (None with --trajectory-only or when none projects onto it).
    pub map_depth_offset: Option<map_depth::MapDepthOffset>,
    /// Wall time, seconds.
    pub seconds: f64,
}

/// Intrinsics at resolution scale s (pixel-centre convention kept).
pub fn scaled_intrinsics(k: &Intrinsics, s: f64) -> Intrinsics {
    let width = (f64::from(k.width) * s).round().max(1.0) as u32;
    let height = (f64::from(k.height) * s).round().max(1.0) as u32;
    Intrinsics {
        width,
        height,
        fx: k.fx * s,
        fy: k.fy * s,
        cx: (k.cx + 0.5) * s - 0.5,
        cy: (k.cy + 0.5) * s - 0.5,
    }
}

/// The output files of an evaluation, built in memory before anything is written.
#[derive(Debug)]
pub struct Outputs {
    /// metrics.json text.
    pub json: String,
    /// metrics.csv text.
    pub csv: String,
    /// (file name under plots/, PNG bytes).
    pub plots: Vec<(String, Vec<u8>)>,
}

/// Evaluates RUN against SEQ.
pub fn evaluate(
    seq: &Sequence,
    run: &Path,
    opts: &EvalOptions,
) -> anyhow::Result<(Metrics, Outputs)> {
    let start = Instant::now();
    let est = read_estimate(run)?;
    let gt_poses = ground_truth_poses(seq)?;
    let gt_stamps: Vec<f64> = seq.frames.iter().map(|f| f.timestamp).collect();
    let (pairs, association) = associate(seq, &est, &gt_poses, &gt_stamps, opts)?;
    let (errors, sim) = trajectory::ate(&est.trajectory.poses, &gt_poses, &pairs, opts.align)?;
    let ate = Stats::of(&errors);
    let ate_keyframes = keyframe_ate(run, &pairs, &errors)?;
    // RPE on the estimate in ground-truth scale.
    let scaled: Vec<Pose> = est
        .trajectory
        .poses
        .iter()
        .map(|p| Pose::from_parts((p.translation.vector * sim.scale).into(), p.rotation))
        .collect();
    let (rt, rr) = trajectory::rpe(&scaled, &gt_poses, &pairs, opts.rpe_delta);

    let mut plots = Vec::new();
    let rendered_frames: Vec<(usize, usize)> =
        pairs.iter().copied().step_by(opts.every.max(1)).collect();
    let (rendering, map_depth_offset) = if opts.trajectory_only {
        (Vec::new(), None)
    } else {
        let map = renders::read_map(run)?;
        let offset = first_frame_depth_offset(seq, &map, &est, &pairs)?;
        let r = renders::render_metrics(seq, map, &est, &sim, &rendered_frames, opts, &mut plots)?;
        (r, offset)
    };
    plots.extend(trajectory_plots(
        &pairs, &gt_poses, &gt_stamps, &est, &sim, &errors,
    ));
    let metrics = Metrics {
        protocol: protocol_json(seq, &est, &association, &rendered_frames, opts),
        pairs: pairs.len(),
        ate,
        ate_keyframes,
        rpe_translation_m: Stats::of(&rt),
        rpe_rotation_deg: Stats::of(&rr),
        alignment: alignment_json(&sim),
        rendering,
        map_depth_offset,
        seconds: start.elapsed().as_secs_f64(),
    };
    let json = serde_json::to_string_pretty(&metrics)? + "\n";
    let csv = per_frame_csv(&metrics, &pairs, &errors, &gt_stamps);
    Ok((metrics, Outputs { json, csv, plots }))
}

/// [`map_depth::map_depth_offset`] of the run's map `map` at the first associated frame (its
/// estimated pose, its measured depth).
fn first_frame_depth_offset(
    seq: &Sequence,
    map: &splat::gaussians::Gaussians,
    est: &Estimate,
    pairs: &[(usize, usize)],
) -> anyhow::Result<Option<map_depth::MapDepthOffset>> {
    let Some(&(e, g)) = pairs.first() else {
        return Ok(None);
    };
    let frame = seq.frame(g)?;
    Ok(map_depth::map_depth_offset(
        map,
        &est.trajectory.poses[e],
        &seq.intrinsics,
        &frame.depth,
        g,
    ))
}

/// The ground-truth camera-to-world pose of every frame of `seq`.
fn ground_truth_poses(seq: &Sequence) -> anyhow::Result<Vec<Pose>> {
    let mut gt_poses = Vec::with_capacity(seq.len());
    for f in &seq.frames {
        gt_poses.push(to_pose(&f.c2w.with_context(|| {
            format!(
                "{}: frame {} has no ground-truth pose",
                seq.root.display(),
                f.index
            )
        })?));
    }
    Ok(gt_poses)
}

/// The estimate's poses paired with the ground truth's (estimate index, ground-truth index),
/// by time for a timestamped estimate, else by index; with the rule's description.
fn associate(
    seq: &Sequence,
    est: &Estimate,
    gt_poses: &[Pose],
    gt_stamps: &[f64],
    opts: &EvalOptions,
) -> anyhow::Result<(Vec<(usize, usize)>, String)> {
    Ok(if est.timestamped {
        (
            trajectory::associate_by_time(&est.trajectory.stamps, gt_stamps, opts.max_diff)?,
            format!(
                "timestamps, greedy closest-first within {} s",
                opts.max_diff
            ),
        )
    } else {
        if est.trajectory.poses.len() != gt_poses.len() {
            return Err(trajectory::TrajectoryError::LengthMismatch(
                est.trajectory.poses.len(),
                gt_poses.len(),
            ))
            .with_context(|| format!("{} vs {}", est.path.display(), seq.root.display()));
        }
        (
            (0..gt_poses.len()).map(|i| (i, i)).collect(),
            "frame index".to_owned(),
        )
    })
}

/// The ATE over the keyframes listed in RUN/keyframes.txt, when there is one.
fn keyframe_ate(
    run: &Path,
    pairs: &[(usize, usize)],
    errors: &[f64],
) -> anyhow::Result<Option<Stats>> {
    let keyframes_path = run.join("keyframes.txt");
    if !(run.is_dir() && keyframes_path.is_file()) {
        return Ok(None);
    }
    let text = files::read_text(&keyframes_path)?;
    let mut kf = std::collections::BTreeSet::new();
    for (i, l) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'))
    {
        kf.insert(l.trim().parse::<usize>().with_context(|| {
            format!(
                "{} line {}: not a frame index",
                keyframes_path.display(),
                i + 1
            )
        })?);
    }
    let sel: Vec<f64> = pairs
        .iter()
        .zip(errors)
        .filter(|((_, g), _)| kf.contains(g))
        .map(|(_, e)| *e)
        .collect();
    Ok(Some(Stats::of(&sel)))
}

/// The trajectory plots: the top view of both trajectories and the ATE over time.
fn trajectory_plots(
    pairs: &[(usize, usize)],
    gt_poses: &[Pose],
    gt_stamps: &[f64],
    est: &Estimate,
    sim: &trajectory::Similarity,
    errors: &[f64],
) -> Vec<(String, Vec<u8>)> {
    let mut plots = Vec::new();
    // Plots: top view and ATE over time.
    let top_gt: Vec<(f64, f64)> = pairs
        .iter()
        .map(|&(_, g)| (gt_poses[g].translation.x, gt_poses[g].translation.y))
        .collect();
    let top_est: Vec<(f64, f64)> = pairs
        .iter()
        .map(|&(e, _)| {
            let p = sim.apply(&est.trajectory.poses[e].translation.vector);
            (p.x, p.y)
        })
        .collect();
    plots.push((
        "trajectory_top.png".into(),
        plot::png(&plot::chart(
            &plot::Chart {
                title: "Trajectory, top view (estimate after alignment)",
                x_label: "x [m]",
                y_label: "y [m]",
                equal_aspect: true,
                log_y: false,
            },
            &[
                plot::Series::line("ground truth", top_gt, plot::COLORS[0]),
                plot::Series::line("estimate", top_est, plot::COLORS[1]),
            ],
            700,
            700,
        )),
    ));
    let ate_t: Vec<(f64, f64)> = pairs
        .iter()
        .zip(errors)
        .map(|(&(_, g), e)| (gt_stamps[g], *e))
        .collect();
    plots.push((
        "ate.png".into(),
        plot::png(&plot::chart(
            &plot::Chart {
                title: "Absolute trajectory error over time",
                x_label: "time [s]",
                y_label: "position error [m]",
                equal_aspect: false,
                log_y: false,
            },
            &[plot::Series::line("ATE per frame", ate_t, plot::COLORS[1])],
            900,
            360,
        )),
    ));
    plots
}

/// The evaluation protocol stated beside the numbers.
fn protocol_json(
    seq: &Sequence,
    est: &Estimate,
    association: &str,
    rendered_frames: &[(usize, usize)],
    opts: &EvalOptions,
) -> serde_json::Value {
    serde_json::json!({
        "software": format!("mipslam {}", env!("CARGO_PKG_VERSION")),
        "sequence": seq.root.display().to_string(),
        "estimate": est.path.display().to_string(),
        "association": association,
        "alignment": opts.align,
        "ate": "position error ||s R p_est + t - p_gt|| after Umeyama alignment of the estimate to the ground truth (reflection-safe); all associated frames",
        "rpe": format!("E = (Q_i^-1 Q_i+d)^-1 (P_i^-1 P_i+d), d = {} associated frames, estimate scaled by the alignment scale", opts.rpe_delta),
        "frames_rendered": rendered_frames.iter().map(|p| p.1).collect::<Vec<_>>(),
        "every": opts.every,
        "scales": opts.scales,
        "aa": format!("{:?}", opts.aa).to_lowercase(),
        "depth_render": if opts.planar_depth { "planar per-Gaussian depth (the densest point along each pixel's ray)" } else { "each Gaussian's centre depth" },
        "renderer": if opts.gpu { "splat WGSL rasterizer (f32), black background" } else { "splat CPU reference rasterizer (f64), black background" },
        "ground_truth_images": "datasets-synth ray casting re-rendered at each scale at the ground-truth pose (scene.json), stratified jittered supersampling",
        "ground_truth_spp": spp_text(opts.spp),
        "image_convention": image::CONVENTION,
        "psnr": "10 log10(1/MSE) over all pixels and RGB channels of the stored 8-bit sRGB images scaled to [0,1] (scikit-image's peak_signal_noise_ratio with data_range 1); psnr_masked keeps pixels with valid ground-truth depth; psnr_linear on linear-light floats",
        "ssim": "Wang et al. 2004, 11x11 Gaussian window sigma 1.5, K1 0.01, K2 0.03, L 1, valid window positions, mean over positions and RGB channels, on the stored 8-bit sRGB images scaled to [0,1]; ssim_linear on linear-light floats",
        "depth": "L1 of expected depth (alpha-normalised, times the alignment scale) vs ground-truth z-depth over pixels with ground-truth depth > 0, cm",
        "intrinsics_at_scale": "w = round(W s), h = round(H s), f = F s, c = (C + 0.5) s - 0.5",
    })
}

/// The similarity found by the alignment: rotation (row-major), translation, scale.
fn alignment_json(sim: &trajectory::Similarity) -> serde_json::Value {
    let r = sim.rotation.matrix();
    serde_json::json!({
        "rotation_row_major": [r[(0,0)], r[(0,1)], r[(0,2)], r[(1,0)], r[(1,1)], r[(1,2)], r[(2,0)], r[(2,1)], r[(2,2)]],
        "translation": [sim.translation.x, sim.translation.y, sim.translation.z],
        "scale": sim.scale,
    })
}

fn spp_text(spp: u32) -> String {
    format!("{spp}x{spp}")
}

fn per_frame_csv(m: &Metrics, pairs: &[(usize, usize)], errors: &[f64], stamps: &[f64]) -> String {
    let mut head = String::from("frame,timestamp,ate_m");
    for s in &m.rendering {
        head += &format!(
            ",psnr_s{0},psnr_masked_s{0},ssim_s{0},depth_l1_cm_s{0},psnr_linear_s{0},ssim_linear_s{0}",
            s.scale
        );
    }
    let mut out = head + "\n";
    for (&(_, g), e) in pairs.iter().zip(errors) {
        out += &format!("{g},{:.6},{e:.6}", stamps[g]);
        for s in &m.rendering {
            match s.frames.iter().find(|f| f.frame == g) {
                Some(f) => {
                    out += &format!(
                        ",{:.4},{:.4},{:.5},{:.4},{:.4},{:.5}",
                        f.psnr, f.psnr_masked, f.ssim, f.depth_l1_cm, f.psnr_linear, f.ssim_linear
                    )
                }
                None => out += ",,,,,,",
            }
        }
        out.push('\n');
    }
    out
}

/// Writes the outputs into `dir` (each file atomically; plots under `plots/`).
pub fn write_outputs(dir: &Path, out: &Outputs) -> anyhow::Result<()> {
    let plots = dir.join("plots");
    std::fs::create_dir_all(&plots).with_context(|| format!("creating {}", plots.display()))?;
    for (name, bytes) in &out.plots {
        files::write_atomic(&plots.join(name), bytes)?;
    }
    files::write_atomic(&dir.join("metrics.csv"), out.csv.as_bytes())?;
    // metrics.json last: its presence means the evaluation completed.
    files::write_atomic(&dir.join("metrics.json"), out.json.as_bytes())?;
    Ok(())
}

//! The visual SLAM run ([`splat::slam`]) over a sequence, writing the run directory of
//! DESIGN.md: `traj_est.txt` (Replica layout), `traj_est_tum.txt`, `map.ply` (INRIA 3DGS, after
//! the final refinement), `config.json` (the effective configuration), `frames.jsonl` (one log
//! line per frame), `backend.log` (every λ₂ and loop decision), `timings.json`, and
//! `checkpoint-NNNNNN/` (every `checkpoint_every` frames and at the end, before the final
//! refinement; a resumed run continues from it to the same result as an uninterrupted run).
//!
//! The checkpoint's manifest names what the run was made from (the sequence's identity
//! fingerprint, the renderer, `--no-backend`, `--start-from-gt`, the frames processed); a
//! resume refuses any difference with a message saying which.

use super::RunOptions;
use super::checkpoint::{
    check_manifest_origin, latest_checkpoint, refuse_existing_run, restore_slam, sequence_images,
    write_checkpoint_with, write_json,
};
use super::memory::{MemoryLog, peak_rss_mib};
use crate::eval::{camera_at, to_pose};
use anyhow::{Context, bail};
use datasets_synth::{Sequence, files};
use splat::engine::Engine;
use splat::lie::Pose;
use splat::slam::{Slam, SlamConfig};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What a SLAM run is given (`mipslam slam`'s flags).
#[derive(Debug, Clone)]
pub struct SlamOptions {
    /// The options every run is given (the sequence: synthetic, Replica (NICE-SLAM layout) or
    /// TUM RGB-D folder; the configuration file: JSON, every field optional, defaults in
    /// `SlamConfig`).
    pub run: RunOptions,
    /// Disable the back end (no loop closure, no SA-PGO).
    pub no_backend: bool,
    /// The first camera gets the sequence's first ground-truth pose instead of the identity.
    pub start_from_gt: bool,
}

/// What a run did, for the demo's summary.
#[derive(Debug, Clone)]
pub struct SlamSummary {
    /// Frames processed.
    pub frames: usize,
    /// Keyframes.
    pub keyframes: usize,
    /// Gaussians in the final map.
    pub gaussians: usize,
    /// Wall time, seconds.
    pub seconds: f64,
    /// Mean tracking time per tracked frame, ms.
    pub track_ms: f64,
    /// Mean mapping time per keyframe, ms.
    pub map_ms: f64,
}

fn load_config(a: &SlamOptions) -> anyhow::Result<SlamConfig> {
    let mut c: SlamConfig = match &a.run.config {
        Some(p) => {
            let text = files::read_text(p)?;
            serde_json::from_str(&text)
                .with_context(|| format!("{}: bad configuration", p.display()))?
        }
        None => SlamConfig::default(),
    };
    if let Some(aa) = &a.run.aa {
        c.aa = aa
            .parse()
            .map_err(|e: String| anyhow::anyhow!("configuration: aa: {e}"))?;
    }
    if a.no_backend {
        c.backend.enabled = false;
    }
    if let Some(n) = a.run.max_gaussians {
        c.map.max_gaussians = n;
    }
    if let Some(n) = a.run.max_keyframe_images {
        c.map.max_keyframe_images = n;
    }
    Ok(c)
}

/// Writes the trajectory files, the map, the logs and the timings.
pub fn write_outputs(
    dir: &Path,
    seq: &Sequence,
    s: &Slam,
    seconds: f64,
    refine_seconds: f64,
    memory: &mut MemoryLog,
) -> anyhow::Result<()> {
    write_trajectories(dir, seq, s)?;
    files::write_atomic(&dir.join("map.ply"), &splat::ply::write(&s.map().gaussians))?;
    write_logs(dir, s)?;
    write_timings(dir, s, seconds, refine_seconds, memory)
}

/// `traj_est.txt` (Replica: row-major 4×4 per line) and `traj_est_tum.txt`.
fn write_trajectories(dir: &Path, seq: &Sequence, s: &Slam) -> anyhow::Result<()> {
    let mut rep = String::new();
    for p in s.poses() {
        rep.push_str(&datasets_synth::dataset::traj_record(
            &crate::eval::row_major(p),
            datasets_synth::dataset::TRAJ_ESTIMATE_DECIMALS,
        ));
        rep.push('\n');
    }
    let stamps: Vec<f64> = s
        .frame_ids()
        .iter()
        .map(|&f| seq.frames[f].timestamp)
        .collect();
    let tum = crate::fused_run::tum_text("mipslam slam estimate", &stamps, s.poses());
    files::write_atomic(&dir.join("traj_est.txt"), rep.as_bytes())?;
    files::write_atomic(&dir.join("traj_est_tum.txt"), tum.as_bytes())?;
    Ok(())
}

/// `frames.jsonl`, `backend.log` and `keyframes.txt`.
fn write_logs(dir: &Path, s: &Slam) -> anyhow::Result<()> {
    let lines: Vec<String> = s
        .log()
        .iter()
        .map(serde_json::to_string)
        .collect::<Result<_, _>>()?;
    files::write_atomic(
        &dir.join("frames.jsonl"),
        (lines.join("\n") + "\n").as_bytes(),
    )?;
    files::write_atomic(
        &dir.join("backend.log"),
        (s.backend_log().join("\n") + "\n").as_bytes(),
    )?;
    let kfs: String = s
        .keyframes()
        .frames()
        .iter()
        .map(|f| format!("{f}\n"))
        .collect();
    files::write_atomic(&dir.join("keyframes.txt"), kfs.as_bytes())?;
    Ok(())
}

/// `timings.json`: the stages' times, the refinement, the memory.
fn write_timings(
    dir: &Path,
    s: &Slam,
    seconds: f64,
    refine_seconds: f64,
    memory: &mut MemoryLog,
) -> anyhow::Result<()> {
    let (tracked, mapped, backend) = stage_times(s);
    let stats = |v: &[f64]| {
        let mut w = v.to_vec();
        w.sort_by(f64::total_cmp);
        serde_json::json!({
            "count": v.len(),
            "mean_ms": if v.is_empty() { 0.0 } else { v.iter().sum::<f64>() / v.len() as f64 },
            "median_ms": w.get(w.len() / 2).copied().unwrap_or(0.0),
            "max_ms": w.last().copied().unwrap_or(0.0),
        })
    };
    let iters: Vec<f64> = s
        .log()
        .iter()
        .filter(|l| l.track_iterations > 0)
        .map(|l| l.track_iterations as f64)
        .collect();
    write_json(
        &dir.join("timings.json"),
        &serde_json::json!({
            "frames": s.poses().len(),
            "keyframes": s.keyframes().len(),
            "gaussians": s.map().gaussians.len(),
            "resolution": [s.cam().width, s.cam().height],
            "wall_seconds_this_process": seconds,
            "tracking_per_frame": stats(&tracked),
            "tracking_renders_per_frame_mean": if iters.is_empty() { 0.0 } else { iters.iter().sum::<f64>() / iters.len() as f64 },
            "mapping_per_keyframe": stats(&mapped),
            "backend_per_run": stats(&backend),
            "final_refinement_seconds": refine_seconds,
            "final_refinement_steps": s.refine_steps(),
            "peak_rss_mib": peak_rss_mib(),
            "memory": memory.record("outputs written").json(s, dir),
        }),
    )
}

/// Milliseconds of tracking (tracked frames), mapping (keyframes) and the back end (keyframes
/// that ran it), from the frame logs.
fn stage_times(s: &Slam) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let pick = |keep: fn(&splat::slam::FrameLog) -> Option<f64>| -> Vec<f64> {
        s.log().iter().filter_map(keep).collect()
    };
    (
        pick(|l| (l.track_iterations > 0).then_some(l.track_ms)),
        pick(|l| l.keyframe.then_some(l.map_ms)),
        pick(|l| (l.backend_ms > 0.0).then_some(l.backend_ms)),
    )
}

const MANIFEST_FORMAT: &str = "mipslam-slam-manifest-1";

/// What a checkpoint was made from; a resume refuses any difference.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Format tag.
    pub format: String,
    /// The sequence folder as given.
    pub sequence: PathBuf,
    /// [`Sequence::identity`] of the sequence.
    pub sequence_identity: String,
    /// `--renderer`.
    pub renderer: String,
    /// `--no-backend`.
    pub no_backend: bool,
    /// `--start-from-gt`.
    pub start_from_gt: bool,
    /// Frames processed.
    pub frames: usize,
}

/// Writes the checkpoint of `s` (see [`super::checkpoint`]).
fn write_checkpoint(dir: &Path, s: &Slam, manifest: &Manifest) -> anyhow::Result<()> {
    let manifest = Manifest {
        frames: s.poses().len(),
        ..manifest.clone()
    };
    let bytes = serde_json::to_string_pretty(&manifest)?.into_bytes();
    write_checkpoint_with(dir, s, &[("manifest.json", bytes)])
}

/// Checks that a checkpoint's manifest matches what the resume was given.
fn check_manifest(
    cp: &Path,
    m: &Manifest,
    a: &SlamOptions,
    seq_path: &Path,
    identity: &str,
) -> anyhow::Result<()> {
    let at = cp.join("manifest.json");
    check_manifest_origin(
        &at,
        (&m.format, MANIFEST_FORMAT),
        (&m.sequence, &m.sequence_identity),
        (seq_path, identity),
    )?;
    if m.renderer != a.run.renderer {
        bail!(
            "{}: the run used --renderer {}, this resume --renderer {}: the results would differ; resume with --renderer {}",
            at.display(),
            m.renderer,
            a.run.renderer,
            m.renderer
        );
    }
    if a.no_backend && !m.no_backend {
        bail!(
            "{}: the run has its back end on; --no-backend cannot change that on resume",
            at.display()
        );
    }
    if a.start_from_gt && !m.start_from_gt {
        bail!(
            "{}: the run started at the identity; --start-from-gt cannot change that on resume",
            at.display()
        );
    }
    if let Some(n) = a.run.frames
        && n < m.frames
    {
        bail!(
            "{}: the checkpoint already holds {} frames; --frames {n} is below it",
            at.display(),
            m.frames
        );
    }
    Ok(())
}

/// The resumed run of `run`: its checkpoint's SLAM, the manifest's flags taken over.
fn resume_run(
    a: &SlamOptions,
    run: &Path,
    seq: &Sequence,
    cam: splat::raster::Camera,
    manifest: &mut Manifest,
) -> anyhow::Result<(PathBuf, Slam)> {
    if a.run.config.is_some()
        || a.run.aa.is_some()
        || a.run.max_gaussians.is_some()
        || a.run.max_keyframe_images.is_some()
    {
        bail!(
            "--resume continues with the run's own configuration: drop --config/--aa/--max-gaussians/--max-keyframe-images"
        );
    }
    let (cp, m): (_, Manifest) = latest_checkpoint(run)?;
    check_manifest(&cp, &m, a, &a.run.seq, &manifest.sequence_identity)?;
    manifest.no_backend = m.no_backend;
    manifest.start_from_gt = m.start_from_gt;
    Ok((run.to_path_buf(), restore_slam(&cp, cam, seq)?))
}

/// A fresh run into `a.run.out` (created), from the configuration and the start pose.
fn fresh_run(
    a: &SlamOptions,
    seq: &Sequence,
    cam: splat::raster::Camera,
) -> anyhow::Result<(PathBuf, Slam)> {
    let seq_path = &a.run.seq;
    let Some(dir) = a.run.out.clone() else {
        bail!("--out RUN is required (or --resume RUN)");
    };
    refuse_existing_run(&dir)?;
    let config = load_config(a)?;
    let mut s = Slam::new(config, cam)?;
    s.set_image_source(sequence_images(seq));
    if a.start_from_gt {
        let m = seq.frames[0].c2w.with_context(|| {
            format!(
                "{}: --start-from-gt, but frame 0 has no ground-truth pose",
                seq_path.display()
            )
        })?;
        if !m.to_cols_array().iter().all(|v| v.is_finite()) {
            bail!(
                "{}: the ground-truth pose of frame 0 is not finite; cannot start from it",
                seq_path.display()
            );
        }
        s.set_origin(to_pose(&m));
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok((dir, s))
}

/// Tracks and maps frames `start..n`, checkpointing every `a.run.checkpoint_every` frames.
#[allow(clippy::too_many_arguments)]
fn process_frames(
    a: &SlamOptions,
    seq: &Sequence,
    s: &mut Slam,
    engine: &Engine,
    dir: &Path,
    manifest: &Manifest,
    bar: &indicatif::ProgressBar,
    n: usize,
) -> anyhow::Result<()> {
    let seq_path = &a.run.seq;
    for f in s.poses().len()..n {
        let fr = seq
            .frame(f)
            .with_context(|| format!("{}: frame {f}", seq_path.display()))?;
        let tf = Instant::now();
        let log = s
            .process(engine, f, &fr.rgb, &fr.depth)
            .with_context(|| seq_path.display().to_string())?
            .clone();
        let ms = tf.elapsed().as_secs_f64() * 1e3;
        let msg = format!(
            "slam frame {f}{} {ms:.0} ms ({} renders), {} Gaussians",
            if log.keyframe { " [kf]" } else { "" },
            log.track_iterations,
            log.gaussians
        );
        // Quiet, or stderr not a terminal (a log file, where the bar draws nothing): a line per
        // keyframe and per noted frame.
        if bar.is_hidden() {
            if log.keyframe || !log.notes.is_empty() {
                eprintln!("{msg}");
            }
        } else {
            bar.set_message(msg);
            bar.inc(1);
        }
        for note in &log.notes {
            bar.suspend(|| eprintln!("frame {f}: {note}"));
        }
        if a.run.checkpoint_every > 0 && (f + 1) % a.run.checkpoint_every == 0 && f + 1 < n {
            write_checkpoint(dir, s, manifest)?;
        }
    }
    Ok(())
}

/// The final refinement of the map (when the configuration asks for steps); its seconds.
fn refine(a: &SlamOptions, s: &mut Slam, engine: &Engine) -> anyhow::Result<f64> {
    let steps = s.refine_steps();
    let tr = Instant::now();
    if steps > 0 {
        let bar = super::bar_unless(a.run.quiet, steps as u64, "refine");
        let r = s
            .refine(engine, |i, l| super::refine_progress(&bar, i, steps, l, tr))
            .context("final refinement")?;
        bar.finish_and_clear();
        eprintln!(
            "slam: final refinement, {steps} steps: {} detail Gaussians added, {} pruned, {} Gaussians",
            r.detail_added,
            r.pruned,
            s.map().gaussians.len()
        );
    }
    Ok(tr.elapsed().as_secs_f64())
}

/// The run's figures from its final state.
fn summary(s: &Slam, seconds: f64) -> SlamSummary {
    let (tracked, mapped, _) = stage_times(s);
    let mean = |v: &[f64]| {
        if v.is_empty() {
            0.0
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    SlamSummary {
        frames: s.poses().len(),
        keyframes: s.keyframes().len(),
        gaussians: s.map().gaussians.len(),
        seconds,
        track_ms: mean(&tracked),
        map_ms: mean(&mapped),
    }
}

/// Runs SLAM; returns the summary.
pub fn slam(a: &SlamOptions) -> anyhow::Result<SlamSummary> {
    // Refuse a bad renderer before anything is created or written.
    super::check_renderer(&a.run.renderer)?;
    let seq_path = &a.run.seq;
    let seq = Sequence::open(seq_path)?;
    if seq.is_empty() {
        bail!("{}: no frames", seq_path.display());
    }
    let k = seq.intrinsics;
    let cam = camera_at(&k, &Pose::identity());
    let identity = seq
        .identity()
        .with_context(|| format!("{}: fingerprinting the sequence", seq_path.display()))?;
    let mut manifest = Manifest {
        format: MANIFEST_FORMAT.into(),
        sequence: seq_path.clone(),
        sequence_identity: identity.clone(),
        renderer: a.run.renderer.clone(),
        no_backend: a.no_backend,
        start_from_gt: a.start_from_gt,
        frames: 0,
    };
    let (dir, mut s) = match &a.run.resume {
        Some(run) => resume_run(a, run, &seq, cam, &mut manifest)?,
        None => fresh_run(a, &seq, cam)?,
    };
    write_json(
        &dir.join("config.json"),
        &serde_json::json!({
            "sequence": seq_path,
            "renderer": a.run.renderer,
            "sequence_identity": identity,
            "no_backend": manifest.no_backend,
            "start_from_gt": manifest.start_from_gt,
            "slam": s.config(),
        }),
    )?;
    let n = a.run.frames.unwrap_or(seq.len()).min(seq.len());
    let start_frame = s.poses().len();
    let parts = super::renderer(&a.run.renderer)?;
    let engine = super::engine(&parts);
    let bar = super::bar_unless(a.run.quiet, (n.saturating_sub(start_frame)) as u64, "slam");
    let t0 = Instant::now();
    process_frames(a, &seq, &mut s, &engine, &dir, &manifest, &bar, n)?;
    bar.finish_and_clear();
    let mut memory = MemoryLog::default();
    memory.record("frames (tracking, mapping, back end)");
    // The checkpoint holds the unrefined state: a resumed run that goes on with more frames
    // continues from it exactly as an uninterrupted run would.
    write_checkpoint(&dir, &s, &manifest)?;
    let refine_seconds = refine(a, &mut s, &engine)?;
    memory.record("final refinement");
    let seconds = t0.elapsed().as_secs_f64();
    write_outputs(&dir, &seq, &s, seconds, refine_seconds, &mut memory)?;
    Ok(summary(&s, seconds))
}

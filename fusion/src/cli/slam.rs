//! `mipslam slam`: the visual SLAM pipeline ([`splat::slam`]) over a sequence, writing the run
//! directory of DESIGN.md: `traj_est.txt` (Replica layout), `traj_est_tum.txt`, `map.ply`
//! (INRIA 3DGS, after the final refinement), `config.json` (the effective configuration),
//! `frames.jsonl` (one log line per frame), `backend.log` (every λ₂ and loop decision),
//! `timings.json`, and `checkpoint-NNNNNN/` (every `--checkpoint-every` frames and at the end,
//! before the final refinement; `--resume RUN` continues from it to the same result as an
//! uninterrupted run).
//!
//! A checkpoint is one directory, `checkpoint-NNNNNN` for NNNNNN frames processed, holding
//! `state.json`, `map.ply` and `manifest.json`. It is written under a temporary name and
//! renamed into place in one step, and only then are older checkpoints removed: a kill at any
//! moment leaves at least one complete checkpoint, never a state from one frame beside a map
//! from another. The manifest names what the run was made from (the sequence's identity
//! fingerprint, the renderer, `--no-backend`, `--start-from-gt`, the frames processed);
//! `--resume` refuses any difference with a message saying which.

use anyhow::{Context, bail};
use clap::Args;
use datasets_synth::{Sequence, files};
use fusion::eval::{camera_at, to_pose};
use splat::lie::Pose;
use splat::slam::{Checkpoint, Slam, SlamConfig};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `mipslam slam`.
#[derive(Debug, Args)]
pub struct SlamArgs {
    /// The sequence: synthetic, Replica (NICE-SLAM layout) or TUM RGB-D folder.
    #[arg(required_unless_present = "print_config")]
    pub seq: Option<PathBuf>,
    /// Run directory to write (created; must be given unless --resume).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Anti-aliasing mode: eaa, mip or point (overrides the config file).
    #[arg(long)]
    pub aa: Option<String>,
    /// Process only the first N frames.
    #[arg(long)]
    pub frames: Option<usize>,
    /// Configuration file (JSON; every field optional, defaults in `splat::slam::SlamConfig`;
    /// `mipslam slam --print-config` prints them all).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Continue the interrupted run in this directory from its checkpoint.
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Checkpoint every K frames (0: only at the end).
    #[arg(long, default_value_t = 25)]
    pub checkpoint_every: usize,
    /// Bound on the map's Gaussians (overrides `map.max_gaussians`; about 250 bytes each with
    /// their optimiser state, so 1000000 holds about 250 MB): densification and the detail
    /// rounds add at most up to it.
    #[arg(long)]
    pub max_gaussians: Option<usize>,
    /// Rasterizer: gpu (the WGSL kernels through wgpu) or cpu (the f64 reference; slow).
    #[arg(long, default_value = "gpu")]
    pub renderer: String,
    /// Disable the back end (no loop closure, no SA-PGO): the ablation baseline.
    #[arg(long)]
    pub no_backend: bool,
    /// Start in the ground-truth frame: the first camera gets the sequence's first
    /// ground-truth pose instead of the identity.
    #[arg(long)]
    pub start_from_gt: bool,
    /// Print the default configuration as JSON and exit.
    #[arg(long)]
    pub print_config: bool,
    /// No progress bar (log lines instead).
    #[arg(long)]
    pub quiet: bool,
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

fn load_config(a: &SlamArgs) -> anyhow::Result<SlamConfig> {
    let mut c: SlamConfig = match &a.config {
        Some(p) => {
            let text = files::read_text(p)?;
            serde_json::from_str(&text)
                .with_context(|| format!("{}: bad configuration", p.display()))?
        }
        None => SlamConfig::default(),
    };
    if let Some(aa) = &a.aa {
        c.aa = aa.clone();
    }
    if a.no_backend {
        c.backend.enabled = false;
    }
    if let Some(n) = a.max_gaussians {
        c.map.max_gaussians = n;
    }
    c.raster().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(c)
}

pub(crate) fn write_json(path: &Path, v: &impl serde::Serialize) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(v)?;
    files::write_atomic(path, text.as_bytes())?;
    Ok(())
}

fn row_major(p: &Pose) -> [f64; 16] {
    let m = p.to_homogeneous();
    std::array::from_fn(|k| m[(k / 4, k % 4)])
}

/// Writes the trajectory files, the map, the logs and the timings.
pub(crate) fn write_outputs(
    dir: &Path,
    seq: &Sequence,
    s: &Slam,
    seconds: f64,
    refine_seconds: f64,
    memory: &mut MemoryLog,
) -> anyhow::Result<()> {
    let mut rep = String::new();
    for p in &s.poses {
        let v = row_major(p);
        rep.push_str(
            &v.iter()
                .map(|x| format!("{x:.9e}"))
                .collect::<Vec<_>>()
                .join(" "),
        );
        rep.push('\n');
    }
    let stamps: Vec<f64> = s
        .frame_ids
        .iter()
        .map(|&f| seq.frames[f].timestamp)
        .collect();
    let tum = fusion::fused_run::tum_text("mipslam slam estimate", &stamps, &s.poses);
    files::write_atomic(&dir.join("traj_est.txt"), rep.as_bytes())?;
    files::write_atomic(&dir.join("traj_est_tum.txt"), tum.as_bytes())?;
    files::write_atomic(&dir.join("map.ply"), &splat::ply::write(&s.map.gaussians))?;
    let lines: Vec<String> = s
        .log
        .iter()
        .map(serde_json::to_string)
        .collect::<Result<_, _>>()?;
    files::write_atomic(
        &dir.join("frames.jsonl"),
        (lines.join("\n") + "\n").as_bytes(),
    )?;
    files::write_atomic(
        &dir.join("backend.log"),
        (s.backend_log.join("\n") + "\n").as_bytes(),
    )?;
    let kfs: String = s
        .keyframes
        .iter()
        .map(|k| format!("{}\n", k.frame))
        .collect();
    files::write_atomic(&dir.join("keyframes.txt"), kfs.as_bytes())?;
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
        .log
        .iter()
        .filter(|l| l.track_iterations > 0)
        .map(|l| l.track_iterations as f64)
        .collect();
    write_json(
        &dir.join("timings.json"),
        &serde_json::json!({
            "frames": s.poses.len(),
            "keyframes": s.keyframes.len(),
            "gaussians": s.map.gaussians.len(),
            "resolution": [s.cam.width, s.cam.height],
            "wall_seconds_this_process": seconds,
            "tracking_per_frame": stats(&tracked),
            "tracking_renders_per_frame_mean": if iters.is_empty() { 0.0 } else { iters.iter().sum::<f64>() / iters.len() as f64 },
            "mapping_per_keyframe": stats(&mapped),
            "backend_per_run": stats(&backend),
            "final_refinement_seconds": refine_seconds,
            "final_refinement_steps": s.refine_steps(),
            "peak_rss_mib": crate::cli::radio::peak_rss_mib(),
            "memory": memory.record("outputs written").json(s, dir),
        }),
    )?;
    Ok(())
}

/// Resident memory after each stage of a run (frames streamed one at a time, so what grows is
/// the map and the keyframes' images, both reported).
#[derive(Debug, Default)]
pub(crate) struct MemoryLog(Vec<(String, Option<f64>, Option<f64>)>);

impl MemoryLog {
    /// Records the peak and current resident memory at the end of `stage`.
    pub(crate) fn record(&mut self, stage: &str) -> &mut Self {
        self.0.push((
            stage.into(),
            crate::cli::radio::peak_rss_mib(),
            crate::cli::radio::rss_mib(),
        ));
        self
    }

    fn json(&self, s: &Slam, dir: &Path) -> serde_json::Value {
        let px: usize = s.keyframes.iter().map(|k| k.rgb.len()).sum();
        let mib = |bytes: usize| bytes as f64 / (1024.0 * 1024.0);
        serde_json::json!({
            "stages": self.0.iter().map(|(stage, peak, now)| serde_json::json!({
                "stage": stage,
                "peak_rss_mib": peak,
                "rss_mib": now,
            })).collect::<Vec<_>>(),
            // Colour (3 f32) and depth (1 f32) per pixel of every keyframe.
            "keyframe_images_mib": mib(px * 16),
            // The map as stored (map.ply).
            "map_mib": std::fs::metadata(dir.join("map.ply")).map(|m| mib(m.len() as usize)).ok(),
        })
    }
}

/// Milliseconds of tracking (tracked frames), mapping (keyframes) and the back end (keyframes
/// that ran it), from the frame logs.
fn stage_times(s: &Slam) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let pick = |keep: fn(&splat::slam::FrameLog) -> Option<f64>| -> Vec<f64> {
        s.log.iter().filter_map(keep).collect()
    };
    (
        pick(|l| (l.track_iterations > 0).then_some(l.track_ms)),
        pick(|l| l.keyframe.then_some(l.map_ms)),
        pick(|l| (l.backend_ms > 0.0).then_some(l.backend_ms)),
    )
}

const MANIFEST_FORMAT: &str = "mipslam-slam-manifest-1";
const CHECKPOINT_PREFIX: &str = "checkpoint-";

/// What a checkpoint was made from; `--resume` refuses any difference.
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

/// The complete checkpoints of a run directory, oldest first: (frames, folder).
pub(crate) fn checkpoints(run: &Path) -> anyhow::Result<Vec<(usize, PathBuf)>> {
    let mut out = Vec::new();
    let entries = match std::fs::read_dir(run) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(e) => return Err(e).with_context(|| format!("reading {}", run.display())),
    };
    for e in entries {
        let e = e.with_context(|| format!("reading {}", run.display()))?;
        let name = e.file_name().to_string_lossy().into_owned();
        if let Some(n) = name.strip_prefix(CHECKPOINT_PREFIX)
            && !n.is_empty()
            && n.bytes().all(|b| b.is_ascii_digit())
            && let Ok(frames) = n.parse::<usize>()
            && e.path().is_dir()
        {
            out.push((frames, e.path()));
        }
    }
    out.sort();
    Ok(out)
}

/// The newest complete checkpoint of run directory `run` and its manifest.
pub(crate) fn latest_checkpoint<M: serde::de::DeserializeOwned>(
    run: &Path,
) -> anyhow::Result<(PathBuf, M)> {
    let Some((_, cp)) = checkpoints(run)?.pop() else {
        bail!(
            "{}: no checkpoint (checkpoint-NNNNNN/) to resume from",
            run.display()
        );
    };
    let at = cp.join("manifest.json");
    let m = serde_json::from_str(&files::read_text(&at)?)
        .with_context(|| format!("{}: bad manifest", at.display()))?;
    Ok((cp, m))
}

/// Writes the checkpoint of `s` (see the module notes).
fn write_checkpoint(dir: &Path, s: &Slam, manifest: &Manifest) -> anyhow::Result<()> {
    let manifest = Manifest {
        frames: s.poses.len(),
        ..manifest.clone()
    };
    let bytes = serde_json::to_string_pretty(&manifest)?.into_bytes();
    write_checkpoint_with(dir, s, &[("manifest.json", bytes)])
}

/// Writes the checkpoint of `s` with `extra` files beside its map and state (the manifest,
/// and for a fused run the fusion's state), as one folder renamed into place.
pub(crate) fn write_checkpoint_with(
    dir: &Path,
    s: &Slam,
    extra: &[(&str, Vec<u8>)],
) -> anyhow::Result<()> {
    let frames = s.poses.len();
    let name = format!("{CHECKPOINT_PREFIX}{frames:06}");
    let dest = dir.join(&name);
    let tmp = dir.join(format!(".{name}.partial-{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).with_context(|| format!("removing {}", tmp.display()))?;
    }
    std::fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    let written = (|| -> anyhow::Result<()> {
        files::write_atomic(&tmp.join("map.ply"), &splat::ply::write(&s.map.gaussians))?;
        write_json(&tmp.join("state.json"), &s.checkpoint())?;
        for (name, bytes) in extra {
            files::write_atomic(&tmp.join(name), bytes)?;
        }
        Ok(())
    })();
    if let Err(e) = written {
        // A full disk: no partial folder is left behind (the last complete checkpoint stays).
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    if dest.exists() {
        // The same frame count again (a resumed run that ends where its checkpoint stands):
        // the checkpoint in place is complete and stays.
        std::fs::remove_dir_all(&tmp).with_context(|| format!("removing {}", tmp.display()))?;
    } else {
        std::fs::rename(&tmp, &dest)
            .with_context(|| format!("renaming {} to {}", tmp.display(), dest.display()))?;
    }
    // Older checkpoints and partial folders of killed runs go only now.
    for (f, p) in checkpoints(dir)? {
        if f != frames {
            std::fs::remove_dir_all(&p).with_context(|| format!("removing {}", p.display()))?;
        }
    }
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            let n = e.file_name().to_string_lossy().into_owned();
            if n.starts_with(&format!(".{CHECKPOINT_PREFIX}")) && n.contains(".partial-") {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
    }
    Ok(())
}

/// The visual SLAM of checkpoint folder `cp` (its state.json and map.ply, the keyframes'
/// images read again from `seq`).
pub(crate) fn restore_slam(
    cp: &Path,
    cam: splat::raster::Camera,
    seq: &Sequence,
) -> anyhow::Result<Slam> {
    let text = files::read_text(&cp.join("state.json"))?;
    let c: Checkpoint = serde_json::from_str(&text)
        .with_context(|| format!("{}: bad checkpoint", cp.join("state.json").display()))?;
    let bytes = std::fs::read(cp.join("map.ply"))
        .with_context(|| format!("reading {}", cp.join("map.ply").display()))?;
    let g = splat::ply::read(&bytes)
        .with_context(|| format!("parsing {}", cp.join("map.ply").display()))?;
    Slam::restore(c, cam, g, |f| {
        seq.frame(f)
            .map(|fr| (fr.rgb, fr.depth))
            .map_err(|e| e.to_string())
    })
    .map_err(|e| anyhow::anyhow!("{}: {e}", cp.display()))
}

/// Checks that a checkpoint's manifest matches what `--resume` was given.
fn check_manifest(
    cp: &Path,
    m: &Manifest,
    a: &SlamArgs,
    seq_path: &Path,
    identity: &str,
) -> anyhow::Result<()> {
    let at = cp.join("manifest.json");
    if m.format != MANIFEST_FORMAT {
        bail!(
            "{}: format {:?}, expected {MANIFEST_FORMAT:?}",
            at.display(),
            m.format
        );
    }
    if m.sequence_identity != identity {
        bail!(
            "{}: the run was made from the sequence {} (identity {}); {} is a different or a changed sequence (identity {identity}): refusing to resume",
            at.display(),
            m.sequence.display(),
            m.sequence_identity,
            seq_path.display()
        );
    }
    if m.renderer != a.renderer {
        bail!(
            "{}: the run used --renderer {}, this resume --renderer {}: the results would differ; resume with --renderer {}",
            at.display(),
            m.renderer,
            a.renderer,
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
    if let Some(n) = a.frames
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

/// Runs SLAM; returns the summary.
pub fn slam(a: &SlamArgs) -> anyhow::Result<SlamSummary> {
    // Refuse a bad --renderer before anything is created or written.
    super::check_renderer(&a.renderer)?;
    let seq_path = a.seq.clone().context("the sequence folder is required")?;
    let seq = Sequence::open(&seq_path)?;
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
        renderer: a.renderer.clone(),
        no_backend: a.no_backend,
        start_from_gt: a.start_from_gt,
        frames: 0,
    };
    let (dir, mut s) = match &a.resume {
        Some(run) => {
            if a.config.is_some() || a.aa.is_some() || a.max_gaussians.is_some() {
                bail!(
                    "--resume continues with the run's own configuration: drop --config/--aa/--max-gaussians"
                );
            }
            let (cp, m): (_, Manifest) = latest_checkpoint(run)?;
            check_manifest(&cp, &m, a, &seq_path, &identity)?;
            manifest.no_backend = m.no_backend;
            manifest.start_from_gt = m.start_from_gt;
            (run.clone(), restore_slam(&cp, cam, &seq)?)
        }
        None => {
            let Some(dir) = a.out.clone() else {
                bail!("--out RUN is required (or --resume RUN)");
            };
            if let Some((f, _)) = checkpoints(&dir)?.pop() {
                bail!(
                    "{}: holds a run with a checkpoint at {f} frames; continue it with `--resume {}` or write to another --out",
                    dir.display(),
                    dir.display()
                );
            }
            let config = load_config(a)?;
            let mut s = Slam::new(config, cam).map_err(|e| anyhow::anyhow!("{e}"))?;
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
                s.origin = to_pose(&m);
            }
            std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
            (dir, s)
        }
    };
    write_json(
        &dir.join("config.json"),
        &serde_json::json!({
            "sequence": seq_path,
            "renderer": a.renderer,
            "sequence_identity": identity,
            "no_backend": manifest.no_backend,
            "start_from_gt": manifest.start_from_gt,
            "slam": s.config,
        }),
    )?;
    let n = a.frames.unwrap_or(seq.len()).min(seq.len());
    let start_frame = s.poses.len();
    let parts = super::renderer(&a.renderer)?;
    let engine = super::engine(&parts);
    let bar = if a.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        super::progress_bar((n.saturating_sub(start_frame)) as u64, "slam")
    };
    let t0 = Instant::now();
    for f in start_frame..n {
        let fr = seq
            .frame(f)
            .with_context(|| format!("{}: frame {f}", seq_path.display()))?;
        let tf = Instant::now();
        let log = s
            .process(&engine, f, &fr.rgb, &fr.depth)
            .map_err(|e| anyhow::anyhow!("{}: {e}", seq_path.display()))?
            .clone();
        let ms = tf.elapsed().as_secs_f64() * 1e3;
        let msg = format!(
            "slam frame {f}{} {ms:.0} ms ({} renders), {} Gaussians",
            if log.keyframe { " [kf]" } else { "" },
            log.track_iterations,
            log.gaussians
        );
        if a.quiet {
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
        if a.checkpoint_every > 0 && (f + 1) % a.checkpoint_every == 0 && f + 1 < n {
            write_checkpoint(&dir, &s, &manifest)?;
        }
    }
    bar.finish_and_clear();
    let mut memory = MemoryLog::default();
    memory.record("frames (tracking, mapping, back end)");
    // The checkpoint holds the unrefined state: a resumed run that goes on with more frames
    // continues from it exactly as an uninterrupted run would.
    write_checkpoint(&dir, &s, &manifest)?;
    let steps = s.refine_steps();
    let tr = Instant::now();
    if steps > 0 {
        let bar = if a.quiet {
            indicatif::ProgressBar::hidden()
        } else {
            super::progress_bar(steps as u64, "refine")
        };
        let r = s
            .refine(&engine, |i, l| {
                bar.set_message(format!("final refinement, loss {l:.4}"));
                bar.set_position(i as u64);
            })
            .map_err(|e| anyhow::anyhow!("final refinement: {e}"))?;
        bar.finish_and_clear();
        eprintln!(
            "slam: final refinement, {steps} steps: {} detail Gaussians added, {} pruned, {} Gaussians",
            r.detail_added,
            r.pruned,
            s.map.gaussians.len()
        );
    }
    let refine_seconds = tr.elapsed().as_secs_f64();
    memory.record("final refinement");
    let seconds = t0.elapsed().as_secs_f64();
    write_outputs(&dir, &seq, &s, seconds, refine_seconds, &mut memory)?;
    let (tracked, mapped, _) = stage_times(&s);
    let mean = |v: &[f64]| {
        if v.is_empty() {
            0.0
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    Ok(SlamSummary {
        frames: s.poses.len(),
        keyframes: s.keyframes.len(),
        gaussians: s.map.gaussians.len(),
        seconds,
        track_ms: mean(&tracked),
        map_ms: mean(&mapped),
    })
}

/// Runs `mipslam slam`.
pub fn run(a: SlamArgs) -> anyhow::Result<()> {
    if a.print_config {
        println!("{}", serde_json::to_string_pretty(&SlamConfig::default())?);
        return Ok(());
    }
    let r = slam(&a)?;
    let dir = a
        .resume
        .as_ref()
        .or(a.out.as_ref())
        .cloned()
        .unwrap_or_default();
    println!(
        "slam: {} frames, {} keyframes, {} Gaussians in {:.1} s (tracking {:.0} ms/frame, mapping {:.0} ms/keyframe); wrote {}",
        r.frames,
        r.keyframes,
        r.gaussians,
        r.seconds,
        r.track_ms,
        r.map_ms,
        dir.display()
    );
    println!(
        "slam: evaluate with `mipslam eval {} {}`",
        a.seq.clone().unwrap_or_default().display(),
        dir.display()
    );
    Ok(())
}

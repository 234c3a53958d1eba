//! `mipslam fuse`: the visual SLAM and the radio MP-SLAM coupled ([`fusion::fused`]). Writes
//! the run directory of `mipslam slam` with everything in the radio world frame (`map.ply`,
//! `traj_est*.txt`) plus `traj_fused_tum.txt`, `traj_visual_tum.txt` (visual frame),
//! `traj_radio_tum.txt`, `alignment.json`, `fused_map.json`, `fusion.log`,
//! `radio_metrics.json` and `measurements.json`.

use anyhow::{Context, bail};
use clap::Args;
use datasets_synth::radio::RadioDataset;
use datasets_synth::{Sequence, files};
use fusion::align::Plane;
use fusion::eval::{camera_at, to_pose};
use fusion::fused::{FuseConfig, Fusion};
use fusion::fused_run::{FusedSummary, Truth, VaChannel, to_world, write_fused_files};
use fusion::radio_run::{extracted_measurements, radio_extractor, true_vas};
use fusion::va_map::VaMapConfig;
use nalgebra::Vector3;
use radio::BpParams;
use serde::Deserialize;
use splat::lie::Pose;
use splat::slam::{Slam, SlamConfig};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `mipslam fuse`.
#[derive(Debug, Args)]
pub struct FuseArgs {
    /// A synthetic sequence with its radio channel (`mipslam synth`, radio on by default).
    #[arg(required_unless_present = "print_config")]
    pub seq: Option<PathBuf>,
    /// Run directory to write (created; must be given unless --resume).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Continue the interrupted run in this directory from its checkpoint (given the same
    /// sequence and the same flags; anything else is refused).
    #[arg(long, conflicts_with = "out")]
    pub resume: Option<PathBuf>,
    /// Checkpoint every K frames (0: only at the end, before the final refinement).
    #[arg(long, default_value_t = 25)]
    pub checkpoint_every: usize,
    /// Bound on the map's Gaussians (overrides the slam section's `map.max_gaussians`).
    #[arg(long)]
    pub max_gaussians: Option<usize>,
    /// Anti-aliasing mode: eaa, mip or point (overrides the config file).
    #[arg(long)]
    pub aa: Option<String>,
    /// Process only the first N frames.
    #[arg(long)]
    pub frames: Option<usize>,
    /// Configuration (JSON object with optional sections "slam" (splat::slam::SlamConfig),
    /// "fusion" (fusion::fused::FuseConfig) and "radio" (radio::BpParams over
    /// BpParams::indoor_3d); `--print-config` prints them all).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// No radio factors on the pose graph and no holding of lost frames by the radio (the
    /// ablation: the radio half still runs, on the tracker's orientation).
    #[arg(long)]
    pub no_radio_factors: bool,
    /// Feed the radio filter the true orientation plus noise instead of the tracker's (the
    /// ablation).
    #[arg(long)]
    pub no_visual_orientation: bool,
    /// No plane factors: the planes of each keyframe's own depth do not pin its pose to the
    /// start window's planes and the building axes (the ablation).
    #[arg(long)]
    pub no_plane_factors: bool,
    /// Particles of the radio filter (overrides the config).
    #[arg(long)]
    pub particles: Option<usize>,
    /// Rasterizer: gpu (the WGSL kernels through wgpu) or cpu (the f64 reference; slow).
    #[arg(long, default_value = "gpu")]
    pub renderer: String,
    /// Extractor false-alarm probability per frame and base station.
    #[arg(long, default_value_t = 1e-3)]
    pub pfa: f64,
    /// True VAs visible in fewer frames are not counted in the map metrics.
    #[arg(long, default_value_t = 30)]
    pub min_visible: usize,
    /// Print the default configuration as JSON and exit.
    #[arg(long)]
    pub print_config: bool,
    /// No progress bar (log lines instead).
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileConfig {
    #[serde(default)]
    slam: Option<serde_json::Value>,
    #[serde(default)]
    fusion: Option<FuseConfig>,
    #[serde(default)]
    radio: Option<serde_json::Value>,
    /// Options of the fused VA map (`fusion::va_map`). It is built once at the end of the run
    /// from the final trajectory and maps, so it is not part of the checkpoint's manifest: a
    /// resumed run may change it.
    #[serde(default)]
    va_map: Option<VaMapConfig>,
}

fn configs(a: &FuseArgs) -> anyhow::Result<(SlamConfig, FuseConfig, BpParams, VaMapConfig)> {
    let file: FileConfig = match &a.config {
        Some(p) => serde_json::from_str(&files::read_text(p)?)
            .with_context(|| format!("{}: bad configuration", p.display()))?,
        None => FileConfig::default(),
    };
    let mut slam: SlamConfig = match file.slam {
        Some(v) => serde_json::from_value(v).context("config section \"slam\"")?,
        None => SlamConfig::default(),
    };
    if let Some(aa) = &a.aa {
        slam.aa = aa.clone();
    }
    if let Some(n) = a.max_gaussians {
        slam.map.max_gaussians = n;
    }
    slam.raster().map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut fuse = file.fusion.unwrap_or_default();
    if a.no_radio_factors {
        fuse.radio_factors = false;
    }
    if a.no_visual_orientation {
        fuse.visual_orientation = false;
    }
    if a.no_plane_factors {
        fuse.plane_factors = false;
    }
    let mut radio = match file.radio {
        Some(serde_json::Value::Object(user)) => {
            let mut merged = serde_json::to_value(BpParams::indoor_3d())?;
            let m = merged
                .as_object_mut()
                .expect("a struct serialises to an object");
            for (k, v) in user {
                if !m.contains_key(&k) {
                    bail!("config section \"radio\": unknown parameter {k:?}");
                }
                m.insert(k, v);
            }
            serde_json::from_value(merged).context("config section \"radio\"")?
        }
        Some(_) => bail!("config section \"radio\" must be an object"),
        None => BpParams::indoor_3d(),
    };
    if let Some(n) = a.particles {
        radio.particles = n;
    }
    let va_map = file.va_map.unwrap_or_default();
    let positive = |x: f64| x.is_finite() && x > 0.0;
    let ok = (1..=2).contains(&va_map.max_order)
        && va_map.min_frames >= 1
        && positive(va_map.threshold)
        && va_map.min_snr.is_finite()
        && va_map.min_snr >= 0.0
        && positive(va_map.merge_gate)
        && positive(va_map.same_va)
        && positive(va_map.search_range);
    if !ok {
        bail!(
            "config section \"va_map\": max_order must be 1 or 2, min_frames at least 1, min_snr a number ≥ 0, and threshold, merge_gate, same_va and search_range positive numbers"
        );
    }
    Ok((slam, fuse, radio, va_map))
}

const MANIFEST_FORMAT: &str = "mipslam-fuse-manifest-1";

/// What a fused run's checkpoint was made from; `--resume` refuses any difference.
#[derive(Debug, Clone, PartialEq, serde::Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FuseManifest {
    /// Format tag.
    format: String,
    /// The sequence folder as given.
    sequence: PathBuf,
    /// [`Sequence::identity`] of the sequence.
    sequence_identity: String,
    /// `--renderer`.
    renderer: String,
    /// The configuration every flag resolved to: the slam, fusion and radio sections and the
    /// extractor's false-alarm probability.
    configuration: serde_json::Value,
    /// Frames processed.
    frames: usize,
}

/// Writes the checkpoint of a fused run: the visual SLAM's (map.ply, state.json), the
/// fusion's state (fusion.json) and the manifest, as one folder renamed into place.
fn write_checkpoint(dir: &Path, fz: &Fusion, manifest: &FuseManifest) -> anyhow::Result<()> {
    let manifest = FuseManifest {
        frames: fz.slam.poses.len(),
        ..manifest.clone()
    };
    super::slam::write_checkpoint_with(
        dir,
        &fz.slam,
        &[
            ("fusion.json", serde_json::to_vec(&fz.state())?),
            (
                "manifest.json",
                serde_json::to_string_pretty(&manifest)?.into_bytes(),
            ),
        ],
    )
}

/// Checks a checkpoint's manifest against this resume's sequence, renderer, configuration and
/// frame count.
fn check_manifest(cp: &Path, m: &FuseManifest, now: &FuseManifest, n: usize) -> anyhow::Result<()> {
    let at = cp.join("manifest.json");
    if m.format != MANIFEST_FORMAT {
        bail!(
            "{}: format {:?}, expected {MANIFEST_FORMAT:?}",
            at.display(),
            m.format
        );
    }
    if m.sequence_identity != now.sequence_identity {
        bail!(
            "{}: the run was made from the sequence {} (identity {}); {} is a different or a changed sequence (identity {}): refusing to resume",
            at.display(),
            m.sequence.display(),
            m.sequence_identity,
            now.sequence.display(),
            now.sequence_identity
        );
    }
    if m.renderer != now.renderer {
        bail!(
            "{}: the run used --renderer {}, this resume --renderer {}: the results would differ",
            at.display(),
            m.renderer,
            now.renderer
        );
    }
    if m.configuration != now.configuration {
        bail!(
            "{}: the run was made with another configuration than these flags give (--config, --aa, --particles, --pfa, --no-radio-factors, --no-visual-orientation, --no-plane-factors): resume with the run's own flags (its config.json holds them)",
            at.display()
        );
    }
    if n < m.frames {
        bail!(
            "{}: the checkpoint already holds {} frames; --frames {n} is below it",
            at.display(),
            m.frames
        );
    }
    Ok(())
}

/// What the run did, for the demo's summary.
#[derive(Debug, Clone)]
pub struct FuseSummary {
    /// The fused maps' summary.
    pub fused: FusedSummary,
    /// Frames processed.
    pub frames: usize,
    /// Wall time, seconds.
    pub seconds: f64,
}

/// Runs `mipslam fuse`; returns the summary.
pub fn fuse(a: &FuseArgs) -> anyhow::Result<FuseSummary> {
    // Refuse a bad --renderer before anything is created or written.
    super::check_renderer(&a.renderer)?;
    let seq_path = a.seq.clone().context("the sequence folder is required")?;
    let Some(dir) = a.resume.clone().or_else(|| a.out.clone()) else {
        bail!("--out RUN is required (or --resume RUN)");
    };
    let (slam_cfg, fuse_cfg, params, va_cfg) = configs(a)?;
    let seq = Sequence::open(&seq_path)?;
    if seq.is_empty() {
        bail!("{}: no frames", seq_path.display());
    }
    let gt = seq.poses().with_context(|| {
        format!(
            "{}: the fused run needs the sequence's start position (ground-truth poses)",
            seq_path.display()
        )
    })?;
    let ds = RadioDataset::read(&seq_path).with_context(|| {
        format!(
            "{}: no readable radio/ folder (synthesise the sequence with radio, the default of `mipslam synth`)",
            seq_path.display()
        )
    })?;
    let n = a
        .frames
        .unwrap_or(seq.len())
        .min(seq.len())
        .min(ds.frames.len());
    if n < fuse_cfg.boot_frames {
        bail!(
            "{n} frames: the fused run needs at least boot_frames = {} frames",
            fuse_cfg.boot_frames
        );
    }
    let identity = seq
        .identity()
        .with_context(|| format!("{}: fingerprinting the sequence", seq_path.display()))?;
    let manifest = FuseManifest {
        format: MANIFEST_FORMAT.into(),
        sequence: seq_path.clone(),
        sequence_identity: identity,
        renderer: a.renderer.clone(),
        configuration: serde_json::json!({
            "slam": slam_cfg,
            "fusion": fuse_cfg,
            "radio": params,
            "pfa": a.pfa,
        }),
        frames: 0,
    };
    let checkpoint = match &a.resume {
        Some(run) => {
            let (cp, m): (_, FuseManifest) = super::slam::latest_checkpoint(run)?;
            check_manifest(&cp, &m, &manifest, n)?;
            Some(cp)
        }
        None => {
            if let Some((f, _)) = super::slam::checkpoints(&dir)?.pop() {
                bail!(
                    "{}: holds a run with a checkpoint at {f} frames; continue it with `--resume {}` or write to another --out",
                    dir.display(),
                    dir.display()
                );
            }
            None
        }
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let t0 = Instant::now();
    let mp = radio::mpc::MpcParams {
        pfa: a.pfa,
        ..Default::default()
    };
    let meas = extracted_measurements(&ds, &gt, &mp, Some(n))?;
    meas.write(&dir.join("measurements.json"))?;
    eprintln!(
        "fuse: {} radio frames extracted in {:.1} s ({:.1} components per frame)",
        meas.frames.len(),
        t0.elapsed().as_secs_f64(),
        meas.frames
            .iter()
            .map(|f| f.measurements.len())
            .sum::<usize>() as f64
            / meas.frames.len().max(1) as f64
    );
    let k = seq.intrinsics;
    let cam = camera_at(&k, &Pose::identity());
    let start = gt[0].w_axis.truncate();
    let start_v = Vector3::new(start.x, start.y, start.z);
    let truth_rot: Vec<nalgebra::UnitQuaternion<f64>> =
        gt.iter().map(|m| to_pose(m).rotation).collect();
    let mut fz = match &checkpoint {
        Some(cp) => {
            let slam = super::slam::restore_slam(cp, cam, &seq)?;
            let at = cp.join("fusion.json");
            let state: fusion::fused::FusionState =
                serde_json::from_str(&files::read_text(&at)?)
                    .with_context(|| format!("{}: bad fusion state", at.display()))?;
            Fusion::resume(state, slam, &meas, start_v, Some(truth_rot))
                .map_err(|e| anyhow::anyhow!("{}: {e}", cp.display()))?
        }
        None => {
            let slam = Slam::new(slam_cfg.clone(), cam).map_err(|e| anyhow::anyhow!("{e}"))?;
            Fusion::new(
                fuse_cfg.clone(),
                slam,
                params.clone(),
                &meas,
                start_v,
                Some(truth_rot),
            )?
        }
    };
    let first = fz.slam.poses.len();
    if first > 0 {
        eprintln!("fuse: resuming {} at frame {first} of {n}", dir.display());
    }
    super::slam::write_json(
        &dir.join("config.json"),
        &serde_json::json!({
            "sequence": seq_path,
            "renderer": a.renderer,
            "slam": slam_cfg,
            "fusion": fuse_cfg,
            "radio": params,
            "va_map": va_cfg,
            "start_position": [start.x, start.y, start.z],
            "start_position_source": "the sequence's first ground-truth position (the radio filter's start prior; the only use of ground truth in the fused run besides --no-visual-orientation's true orientation)",
        }),
    )?;
    let parts = super::renderer(&a.renderer)?;
    let engine = super::engine(&parts);
    let bar = if a.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        super::progress_bar(n as u64, "fuse")
    };
    bar.inc(first as u64);
    let mut logged = fz.log.len();
    for f in first..n {
        let fr = seq
            .frame(f)
            .with_context(|| format!("{}: frame {f}", seq_path.display()))?;
        fz.process(&engine, f, &fr.rgb, &fr.depth)
            .map_err(|e| anyhow::anyhow!("{}: {e}", seq_path.display()))?;
        let err = fz.fixes.get(f).copied().flatten().map(|x| {
            (Vector3::from(x.position)
                - Vector3::new(gt[f].w_axis.x, gt[f].w_axis.y, gt[f].w_axis.z))
            .norm()
        });
        let msg = format!(
            "fuse frame {f}: {} Gaussians, radio error {}",
            fz.slam.map.gaussians.len(),
            err.map_or("-".into(), |e| format!("{:.1} cm", 100.0 * e))
        );
        if a.quiet {
            if fz.slam.log.last().is_some_and(|l| l.keyframe) {
                eprintln!("{msg}");
            }
        } else {
            bar.set_message(msg);
            bar.inc(1);
        }
        for line in &fz.log[logged..] {
            bar.suspend(|| eprintln!("{line}"));
        }
        logged = fz.log.len();
        if a.checkpoint_every > 0 && (f + 1) % a.checkpoint_every == 0 && f + 1 < n {
            write_checkpoint(&dir, &fz, &manifest)?;
        }
    }
    bar.finish_and_clear();
    // The checkpoint holds the unrefined state, as slam's does.
    write_checkpoint(&dir, &fz, &manifest)?;
    let mut memory = super::slam::MemoryLog::default();
    memory.record("frames (visual, radio, alignment)");
    let steps = fz.slam.refine_steps();
    let tr = Instant::now();
    if steps > 0 {
        let bar = if a.quiet {
            indicatif::ProgressBar::hidden()
        } else {
            super::progress_bar(steps as u64, "refine")
        };
        fz.slam
            .refine(&engine, |i, l| {
                bar.set_message(format!("final refinement, loss {l:.4}"));
                bar.set_position(i as u64);
            })
            .map_err(|e| anyhow::anyhow!("final refinement: {e}"))?;
        bar.finish_and_clear();
    }
    let refine_seconds = tr.elapsed().as_secs_f64();
    memory.record("final refinement");
    fz.finish()?;
    for line in &fz.log[logged..] {
        eprintln!("{line}");
    }
    let a_t = fz
        .alignment
        .as_ref()
        .context("no alignment was estimated")?
        .transform;
    let world = to_world(&fz.slam, &a_t);
    let seconds = t0.elapsed().as_secs_f64();
    super::slam::write_outputs(&dir, &seq, &world, seconds, refine_seconds, &mut memory)?;
    let truth = Truth {
        poses: Some(gt.iter().map(to_pose).collect()),
        vas: true_vas(&ds, a.min_visible),
        walls: match seq.scene()? {
            Some(s) => s
                .surfaces
                .iter()
                .map(|w| {
                    (
                        w.name.clone(),
                        Plane {
                            normal: Vector3::from(w.normal).normalize(),
                            offset: w.offset / Vector3::from(w.normal).norm(),
                        },
                    )
                })
                .collect(),
            None => Vec::new(),
        },
        min_visible: a.min_visible,
        ospa: (1.0, 2.0),
    };
    let stamps: Vec<f64> = seq.frames.iter().map(|f| f.timestamp).collect();
    let extractor = radio_extractor(&ds, &mp)?;
    let channel = VaChannel {
        dataset: &ds,
        extractor: &extractor,
        config: va_cfg,
    };
    let tv = Instant::now();
    let fused = write_fused_files(&dir, &stamps, &fz, &truth, Some(&channel))?;
    eprintln!(
        "fuse: fused maps written in {:.1} s (VA map tested in the channel)",
        tv.elapsed().as_secs_f64()
    );
    print_summary(&fused);
    Ok(FuseSummary {
        fused,
        frames: n,
        seconds,
    })
}

fn print_summary(s: &FusedSummary) {
    if let Some((r, t)) = s.alignment_error {
        println!("fuse: alignment error vs the first true camera pose {r:.3} deg, {t:.2} cm");
    }
    if let Some(r) = s.radio_rmse {
        println!("fuse: radio agent RMSE {:.2} cm", 100.0 * r);
    }
    if let (Some(a), Some(b)) = (s.ospa_radio, s.ospa_fused) {
        println!("fuse: VA map OSPA radio {a:.3} m, fused {b:.3} m");
    }
    for w in &s.walls {
        println!(
            "fuse: wall {:<8} map plane {} | with the keyframes' depth {} | radio VA plane {}",
            w.wall,
            w.map_plane
                .map_or("-".into(), |(_, a, o)| format!("{a:.2} deg {o:.2} cm")),
            w.depth_plane
                .map_or("-".into(), |(a, o)| format!("{a:.2} deg {o:.2} cm")),
            w.radio_va_plane
                .map_or("-".into(), |(a, o, _)| format!("{a:.2} deg {o:.2} cm"))
        );
    }
    println!(
        "fuse: {} frames held by the radio; overhead {:.1} ms per frame (radio step, plane correction), {:.1} ms per keyframe (alignment, plane fit, factors) vs visual {:.0} ms per frame",
        s.held, s.overhead_ms[0], s.overhead_ms[1], s.overhead_ms[2]
    );
}

/// Runs `mipslam fuse`.
pub fn run(a: FuseArgs) -> anyhow::Result<()> {
    if a.print_config {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "slam": SlamConfig::default(),
                "fusion": FuseConfig::default(),
                "radio": BpParams::indoor_3d(),
                "va_map": VaMapConfig::default(),
            }))?
        );
        return Ok(());
    }
    let r = fuse(&a)?;
    let dir: &Path = a
        .out
        .as_deref()
        .or(a.resume.as_deref())
        .unwrap_or(Path::new("."));
    println!(
        "fuse: {} frames in {:.1} s; wrote {}; evaluate with `mipslam eval {} {}`",
        r.frames,
        r.seconds,
        dir.display(),
        a.seq.clone().unwrap_or_default().display(),
        dir.display()
    );
    Ok(())
}

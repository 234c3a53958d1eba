//! The fused run: the visual SLAM and the radio MP-SLAM coupled ([`crate::fused`]). Writes
//! the run directory of a SLAM run with everything in the radio world frame (`map.ply`,
//! `traj_est*.txt`) plus `traj_fused_tum.txt`, `traj_visual_tum.txt` (visual frame),
//! `traj_radio_tum.txt`, `alignment.json`, `fused_map.json`, `fusion.log`,
//! `radio_metrics.json` and `measurements.json`.

use super::RunOptions;
use super::checkpoint::{
    check_manifest_origin, latest_checkpoint, refuse_existing_run, restore_slam, sequence_images,
    write_checkpoint_with, write_json,
};
use super::memory::MemoryLog;
use crate::align::Plane;
use crate::eval::{camera_at, to_pose};
use crate::fused::{FuseConfig, Fusion};
use crate::fused_run::{FusedSummary, Truth, VaChannel, to_world, write_fused_files};
use crate::radio_run::{extracted_measurements, radio_extractor, true_vas};
use crate::va_map::VaMapConfig;
use anyhow::{Context, bail};
use datasets_synth::radio::RadioDataset;
use datasets_synth::{Sequence, files};
use glam::DMat4;
use nalgebra::Vector3;
use radio::BpParams;
use radio::measurement::Measurements;
use serde::Deserialize;
use splat::engine::Engine;
use splat::lie::Pose;
use splat::slam::{Slam, SlamConfig};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What a fused run is given (`mipslam fuse`'s flags).
#[derive(Debug, Clone)]
pub struct FuseOptions {
    /// The options every run is given (the sequence: a synthetic one with its radio channel;
    /// the configuration: JSON object with optional sections "slam", "fusion", "radio",
    /// "va_map").
    pub run: RunOptions,
    /// No radio factors on the pose graph and no holding of lost frames by the radio.
    pub no_radio_factors: bool,
    /// Feed the radio filter the true orientation plus noise instead of the tracker's.
    pub no_visual_orientation: bool,
    /// No plane factors.
    pub no_plane_factors: bool,
    /// Particles of the radio filter (overrides the config).
    pub particles: Option<usize>,
    /// Extractor false-alarm probability per frame and base station.
    pub pfa: f64,
    /// True VAs visible in fewer frames are not counted in the map metrics.
    pub min_visible: usize,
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
    /// Options of the fused VA map (`crate::va_map`). It is built once at the end of the run
    /// from the final trajectory and maps, so it is not part of the checkpoint's manifest: a
    /// resumed run may change it.
    #[serde(default)]
    va_map: Option<VaMapConfig>,
}

/// The default configuration of every section, as `--print-config` shows it.
pub fn default_config() -> serde_json::Value {
    serde_json::json!({
        "slam": SlamConfig::default(),
        "fusion": FuseConfig::default(),
        "radio": BpParams::indoor_3d(),
        "va_map": VaMapConfig::default(),
    })
}

/// The four configurations: the file's sections with the flags applied.
struct Configs {
    slam: SlamConfig,
    fuse: FuseConfig,
    radio: BpParams,
    va_map: VaMapConfig,
}

fn configs(a: &FuseOptions) -> anyhow::Result<Configs> {
    let file: FileConfig = match &a.run.config {
        Some(p) => serde_json::from_str(&files::read_text(p)?)
            .with_context(|| format!("{}: bad configuration", p.display()))?,
        None => FileConfig::default(),
    };
    let mut slam: SlamConfig = match file.slam {
        Some(v) => serde_json::from_value(v).context("config section \"slam\"")?,
        None => SlamConfig::default(),
    };
    if let Some(aa) = &a.run.aa {
        slam.aa = aa
            .parse()
            .map_err(|e: String| anyhow::anyhow!("configuration: aa: {e}"))?;
    }
    if let Some(n) = a.run.max_gaussians {
        slam.map.max_gaussians = n;
    }
    if let Some(n) = a.run.max_keyframe_images {
        slam.map.max_keyframe_images = n;
    }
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
    let mut radio = radio_section(file.radio)?;
    if let Some(n) = a.particles {
        radio.particles = n;
    }
    let va_map = file.va_map.unwrap_or_default();
    check_va_map(&va_map)?;
    Ok(Configs {
        slam,
        fuse,
        radio,
        va_map,
    })
}

/// The "radio" section: `BpParams::indoor_3d` with the section's fields replaced.
fn radio_section(section: Option<serde_json::Value>) -> anyhow::Result<BpParams> {
    Ok(match section {
        Some(serde_json::Value::Object(user)) => crate::overrides::with_overrides(
            &BpParams::indoor_3d(),
            &user,
            "config section \"radio\"",
        )?,
        Some(_) => bail!("config section \"radio\" must be an object"),
        None => BpParams::indoor_3d(),
    })
}

fn check_va_map(va_map: &VaMapConfig) -> anyhow::Result<()> {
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
    Ok(())
}

const MANIFEST_FORMAT: &str = "mipslam-fuse-manifest-1";

/// What a fused run's checkpoint was made from; a resume refuses any difference.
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
        frames: fz.slam.poses().len(),
        ..manifest.clone()
    };
    write_checkpoint_with(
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
    check_manifest_origin(
        &at,
        (&m.format, MANIFEST_FORMAT),
        (&m.sequence, &m.sequence_identity),
        (&now.sequence, &now.sequence_identity),
    )?;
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
            "{}: the run was made with another configuration than these flags give (--config, --aa, --max-gaussians, --max-keyframe-images, --particles, --pfa, --no-radio-factors, --no-visual-orientation, --no-plane-factors): resume with the run's own flags (its config.json holds them)",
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

/// The sequence, its ground-truth poses, its radio channel and the frames to process.
struct Inputs {
    seq: Sequence,
    gt: Vec<DMat4>,
    ds: RadioDataset,
    n: usize,
}

fn open_inputs(a: &FuseOptions, fuse_cfg: &FuseConfig) -> anyhow::Result<Inputs> {
    let seq_path = &a.run.seq;
    let seq = Sequence::open(seq_path)?;
    if seq.is_empty() {
        bail!("{}: no frames", seq_path.display());
    }
    let gt = seq.poses().with_context(|| {
        format!(
            "{}: the fused run needs the sequence's start position (ground-truth poses)",
            seq_path.display()
        )
    })?;
    let ds = RadioDataset::read(seq_path).with_context(|| {
        format!(
            "{}: no readable radio/ folder (synthesise the sequence with radio, the default of `mipslam synth`)",
            seq_path.display()
        )
    })?;
    let n = a
        .run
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
    Ok(Inputs { seq, gt, ds, n })
}

/// The checkpoint a resume continues from (checked against `manifest`), or none for a fresh
/// run into `dir` (which must not hold one).
fn checkpoint_to_resume(
    a: &FuseOptions,
    dir: &Path,
    manifest: &FuseManifest,
    n: usize,
) -> anyhow::Result<Option<PathBuf>> {
    Ok(match &a.run.resume {
        Some(run) => {
            let (cp, m): (_, FuseManifest) = latest_checkpoint(run)?;
            check_manifest(&cp, &m, manifest, n)?;
            Some(cp)
        }
        None => {
            refuse_existing_run(dir)?;
            None
        }
    })
}

/// The radio measurements of the first `n` frames, extracted from the channel (and written to
/// `measurements.json`).
fn extract(
    inputs: &Inputs,
    mp: &radio::mpc::MpcParams,
    dir: &Path,
    t0: Instant,
) -> anyhow::Result<Measurements> {
    let meas = extracted_measurements(&inputs.ds, &inputs.gt, mp, Some(inputs.n))?;
    let meas_path = dir.join("measurements.json");
    files::write_atomic(&meas_path, meas.to_json().as_bytes())
        .with_context(|| meas_path.display().to_string())?;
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
    Ok(meas)
}

/// The fusion, fresh or restored from checkpoint `cp`.
fn start_fusion<'m>(
    inputs: &Inputs,
    cfg: &Configs,
    checkpoint: Option<&Path>,
    meas: &'m Measurements,
    start_v: Vector3<f64>,
) -> anyhow::Result<Fusion<'m>> {
    let cam = camera_at(&inputs.seq.intrinsics, &Pose::identity());
    let truth_rot: Vec<nalgebra::UnitQuaternion<f64>> =
        inputs.gt.iter().map(|m| to_pose(m).rotation).collect();
    Ok(match checkpoint {
        Some(cp) => {
            let slam = restore_slam(cp, cam, &inputs.seq)?;
            let at = cp.join("fusion.json");
            let state: crate::fused::FusionState = serde_json::from_str(&files::read_text(&at)?)
                .with_context(|| format!("{}: bad fusion state", at.display()))?;
            Fusion::resume(state, slam, meas, start_v, Some(truth_rot))
                .with_context(|| cp.display().to_string())?
        }
        None => {
            let mut slam = Slam::new(cfg.slam.clone(), cam)?;
            slam.set_image_source(sequence_images(&inputs.seq));
            Fusion::new(
                cfg.fuse.clone(),
                slam,
                cfg.radio.clone(),
                meas,
                start_v,
                Some(truth_rot),
            )?
        }
    })
}

/// Processes frames `first..n`, checkpointing every `a.run.checkpoint_every` frames; returns how
/// many fusion log lines were printed.
fn process_frames(
    a: &FuseOptions,
    inputs: &Inputs,
    fz: &mut Fusion,
    engine: &Engine,
    dir: &Path,
    manifest: &FuseManifest,
) -> anyhow::Result<usize> {
    let (seq, gt, n) = (&inputs.seq, &inputs.gt, inputs.n);
    let first = fz.slam.poses().len();
    let bar = super::bar_unless(a.run.quiet, n as u64, "fuse");
    bar.inc(first as u64);
    let mut logged = fz.log.len();
    for f in first..n {
        let fr = seq
            .frame(f)
            .with_context(|| format!("{}: frame {f}", a.run.seq.display()))?;
        fz.process(engine, f, &fr.rgb, &fr.depth)
            .with_context(|| a.run.seq.display().to_string())?;
        let err = fz.fixes.get(f).copied().flatten().map(|x| {
            (Vector3::from(x.position)
                - Vector3::new(gt[f].w_axis.x, gt[f].w_axis.y, gt[f].w_axis.z))
            .norm()
        });
        let msg = format!(
            "fuse frame {f}: {} Gaussians, radio error {}",
            fz.slam.map().gaussians.len(),
            err.map_or("-".into(), |e| format!("{:.1} cm", 100.0 * e))
        );
        // Quiet, or stderr not a terminal (the bar draws nothing): a line per keyframe.
        if bar.is_hidden() {
            if fz.slam.log().last().is_some_and(|l| l.keyframe) {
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
        if a.run.checkpoint_every > 0 && (f + 1) % a.run.checkpoint_every == 0 && f + 1 < n {
            write_checkpoint(dir, fz, manifest)?;
        }
    }
    bar.finish_and_clear();
    Ok(logged)
}

/// The final refinement of the visual map; its seconds.
fn refine(a: &FuseOptions, fz: &mut Fusion, engine: &Engine) -> anyhow::Result<f64> {
    let steps = fz.slam.refine_steps();
    let tr = Instant::now();
    if steps > 0 {
        let bar = super::bar_unless(a.run.quiet, steps as u64, "refine");
        fz.slam
            .refine(engine, |i, l| super::refine_progress(&bar, i, steps, l, tr))
            .context("final refinement")?;
        bar.finish_and_clear();
    }
    Ok(tr.elapsed().as_secs_f64())
}

/// What the sequence knows to be true: poses, VAs, walls.
fn truth(a: &FuseOptions, inputs: &Inputs) -> anyhow::Result<Truth> {
    Ok(Truth {
        poses: Some(inputs.gt.iter().map(to_pose).collect()),
        vas: true_vas(&inputs.ds, a.min_visible),
        walls: match inputs.seq.scene()? {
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
    })
}

/// The fused maps' files, the VA map tested in the channel.
fn write_fused(
    a: &FuseOptions,
    inputs: &Inputs,
    fz: &Fusion,
    mp: &radio::mpc::MpcParams,
    dir: &Path,
    va_map: VaMapConfig,
) -> anyhow::Result<FusedSummary> {
    let truth = truth(a, inputs)?;
    let stamps: Vec<f64> = inputs.seq.frames.iter().map(|f| f.timestamp).collect();
    let extractor = radio_extractor(&inputs.ds, mp)?;
    let channel = VaChannel {
        dataset: &inputs.ds,
        extractor: &extractor,
        config: va_map,
    };
    let tv = Instant::now();
    let fused = write_fused_files(dir, &stamps, fz, &truth, Some(&channel))?;
    eprintln!(
        "fuse: fused maps written in {:.1} s (VA map tested in the channel)",
        tv.elapsed().as_secs_f64()
    );
    Ok(fused)
}

/// Runs the fused pipeline; returns the summary.
pub fn fuse(a: &FuseOptions) -> anyhow::Result<FuseSummary> {
    // Refuse a bad renderer before anything is created or written.
    super::check_renderer(&a.run.renderer)?;
    let seq_path = &a.run.seq;
    let Some(dir) = a.run.resume.clone().or_else(|| a.run.out.clone()) else {
        bail!("--out RUN is required (or --resume RUN)");
    };
    let cfg = configs(a)?;
    let inputs = open_inputs(a, &cfg.fuse)?;
    let n = inputs.n;
    let identity = inputs
        .seq
        .identity()
        .with_context(|| format!("{}: fingerprinting the sequence", seq_path.display()))?;
    let manifest = FuseManifest {
        format: MANIFEST_FORMAT.into(),
        sequence: seq_path.clone(),
        sequence_identity: identity,
        renderer: a.run.renderer.clone(),
        configuration: serde_json::json!({
            "slam": cfg.slam,
            "fusion": cfg.fuse,
            "radio": cfg.radio,
            "pfa": a.pfa,
        }),
        frames: 0,
    };
    let checkpoint = checkpoint_to_resume(a, &dir, &manifest, n)?;
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let t0 = Instant::now();
    let mp = radio::mpc::MpcParams {
        pfa: a.pfa,
        ..Default::default()
    };
    let meas = extract(&inputs, &mp, &dir, t0)?;
    let start = inputs.gt[0].w_axis.truncate();
    let start_v = Vector3::new(start.x, start.y, start.z);
    let mut fz = start_fusion(&inputs, &cfg, checkpoint.as_deref(), &meas, start_v)?;
    let first = fz.slam.poses().len();
    if first > 0 {
        eprintln!("fuse: resuming {} at frame {first} of {n}", dir.display());
    }
    write_json(
        &dir.join("config.json"),
        &serde_json::json!({
            "sequence": seq_path,
            "renderer": a.run.renderer,
            "slam": cfg.slam,
            "fusion": cfg.fuse,
            "radio": cfg.radio,
            "va_map": cfg.va_map,
            "start_position": [start.x, start.y, start.z],
            "start_position_source": "the sequence's first ground-truth position (the radio filter's start prior; the only use of ground truth in the fused run besides --no-visual-orientation's true orientation)",
        }),
    )?;
    let parts = super::renderer(&a.run.renderer)?;
    let engine = super::engine(&parts);
    let logged = process_frames(a, &inputs, &mut fz, &engine, &dir, &manifest)?;
    // The checkpoint holds the unrefined state, as slam's does.
    write_checkpoint(&dir, &fz, &manifest)?;
    let mut memory = MemoryLog::default();
    memory.record("frames (visual, radio, alignment)");
    let refine_seconds = refine(a, &mut fz, &engine)?;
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
    super::slam::write_outputs(
        &dir,
        &inputs.seq,
        &world,
        seconds,
        refine_seconds,
        &mut memory,
    )?;
    let fused = write_fused(a, &inputs, &fz, &mp, &dir, cfg.va_map)?;
    Ok(FuseSummary {
        fused,
        frames: n,
        seconds,
    })
}

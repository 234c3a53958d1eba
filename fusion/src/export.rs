//! Gathers a run directory into a [`MapScene`] for the .glb writer: `map.ply`, the estimated
//! trajectory, the keyframes (with the sequence's intrinsics), the ground truth when the sequence
//! is at hand, and from a fused run its base stations, virtual anchors and reflecting walls, with
//! the run's metrics as metadata.

use crate::eval::read_estimate;
use crate::glb::SourceFrame;
use crate::glb::write::{
    KeyframeCamera, MapScene, Marker, MarkerKind, Polyline, Wall, plane_quad, select,
};
use anyhow::{Context, bail};
use datasets_synth::sequence::Sequence;
use glam::DMat4;
use serde_json::Value;
use std::path::{Path, PathBuf};

/// What to export.
#[derive(Debug, Clone)]
pub struct ExportOptions {
    /// Keep at most this many Gaussians (the most opaque and largest).
    pub max_gaussians: Option<usize>,
    /// Drop Gaussians below this opacity.
    pub min_opacity: f32,
    /// The sequence (intrinsics and ground truth); default: the run's `config.json` `sequence`.
    pub sequence: Option<PathBuf>,
}

impl Default for ExportOptions {
    fn default() -> Self {
        Self {
            max_gaussians: None,
            min_opacity: 0.0,
            sequence: None,
        }
    }
}

/// A scene and what was left out, for the caller to print.
#[derive(Debug, Clone)]
pub struct RunScene {
    /// The scene.
    pub scene: MapScene,
    /// Gaussians in map.ply before selection.
    pub total_gaussians: usize,
    /// Notes on what could not be included (e.g. no sequence: no cameras, no ground truth).
    pub notes: Vec<String>,
}

fn read_json(path: &Path) -> anyhow::Result<Option<Value>> {
    if !path.is_file() {
        return Ok(None);
    }
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let v = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    Ok(Some(v))
}

/// The sequence of a run: `explicit`, else `config.json`'s `sequence` as written (relative to
/// the working directory) or relative to the run's parent folder.
pub fn run_sequence(run: &Path, explicit: Option<&Path>) -> anyhow::Result<Option<Sequence>> {
    if let Some(p) = explicit {
        return Sequence::open(p)
            .map(Some)
            .with_context(|| format!("opening the sequence {}", p.display()));
    }
    let Some(cfg) = read_json(&run.join("config.json"))? else {
        return Ok(None);
    };
    let Some(s) = cfg.get("sequence").and_then(Value::as_str) else {
        return Ok(None);
    };
    let candidates = [
        PathBuf::from(s),
        run.parent()
            .unwrap_or(Path::new("."))
            .join(Path::new(s).file_name().unwrap_or_default()),
    ];
    for c in candidates {
        if c.is_dir() {
            return Sequence::open(&c)
                .map(Some)
                .with_context(|| format!("opening the run's sequence {}", c.display()));
        }
    }
    Ok(None)
}

fn translation(m: &DMat4) -> [f64; 3] {
    m.w_axis.truncate().to_array()
}

fn pose_matrix(p: &splat::lie::Pose) -> DMat4 {
    DMat4::from_cols_slice(p.to_homogeneous().as_slice())
}

/// Builds the scene of run directory `run`.
pub fn run_scene(run: &Path, opts: &ExportOptions) -> anyhow::Result<RunScene> {
    let all = read_map(run)?;
    let gaussians = select(&all, opts.min_opacity, opts.max_gaussians);
    let mut notes = Vec::new();
    let est = read_estimate(run)?;
    let poses: Vec<DMat4> = est.trajectory.poses.iter().map(pose_matrix).collect();
    let frame = source_frame(run, &poses);
    let mut polylines = vec![Polyline {
        name: "trajectory/estimate".into(),
        points: poses.iter().map(translation).collect(),
        color: [1.0, 0.85, 0.1, 1.0],
    }];
    let seq = run_sequence(run, opts.sequence.as_deref())?;
    let mut cameras = Vec::new();
    match &seq {
        Some(seq) => {
            match ground_truth_line(seq, frame, poses.len()) {
                Some(line) => polylines.push(line),
                None => {
                    notes.push("the sequence has no ground truth: no ground-truth line".into())
                }
            }
            cameras = keyframe_cameras(run, seq, &poses, &mut notes)?;
        }
        None => notes.push(
            "the run's sequence was not found (give --sequence): no keyframe cameras, no ground truth".into(),
        ),
    }

    let (markers, walls) = radio_parts(run, &all)?;
    let extras = run_extras(run, all.len(), opts)?;
    if extras.get("metrics").is_none() {
        notes.push(
            "no metrics.json in the run (run `mipslam eval SEQ RUN` first to embed metrics)".into(),
        );
    }
    Ok(RunScene {
        scene: MapScene {
            gaussians,
            frame,
            polylines,
            cameras,
            markers,
            walls,
            extras,
        },
        total_gaussians: all.len(),
        notes,
    })
}

/// The run's `map.ply`, refused when a Gaussian holds NaN or infinite values.
fn read_map(run: &Path) -> anyhow::Result<splat::gaussians::Gaussians> {
    if !run.is_dir() {
        bail!("{}: not a run directory", run.display());
    }
    let ply = run.join("map.ply");
    if !ply.is_file() {
        bail!(
            "{}: no map.ply (is this a run directory of `mipslam slam` or `fuse`?)",
            run.display()
        );
    }
    let bytes = std::fs::read(&ply).with_context(|| format!("reading {}", ply.display()))?;
    let all = splat::ply::read(&bytes).with_context(|| format!("parsing {}", ply.display()))?;
    let bad = all.invalid_count();
    if bad > 0 {
        bail!(
            "{}: {bad} of {} Gaussians hold NaN or infinite values; refusing to export a broken map",
            ply.display(),
            all.len()
        );
    }
    Ok(all)
}

/// The frame of the run's poses: the z-up world for a fused run or a trajectory that does not
/// start at the identity, else the first camera's.
fn source_frame(run: &Path, poses: &[DMat4]) -> SourceFrame {
    let fused = run.join("alignment.json").is_file();
    if fused
        || poses
            .first()
            .is_some_and(|p| !p.abs_diff_eq(DMat4::IDENTITY, 1e-9))
    {
        SourceFrame::ZUpWorld
    } else {
        SourceFrame::FirstCamera
    }
}

/// The sequence's ground-truth trajectory (its first `n` poses) in `frame`, when it has one.
fn ground_truth_line(seq: &Sequence, frame: SourceFrame, n: usize) -> Option<Polyline> {
    let gt = seq.poses()?;
    let base = match frame {
        SourceFrame::ZUpWorld => DMat4::IDENTITY,
        SourceFrame::FirstCamera => gt.first().copied().unwrap_or(DMat4::IDENTITY).inverse(),
    };
    Some(Polyline {
        name: "trajectory/ground-truth".into(),
        points: gt
            .iter()
            .take(n)
            .map(|m| translation(&(base * *m)))
            .collect(),
        color: [0.1, 0.8, 0.2, 1.0],
    })
}

/// A camera per keyframe of the run's `keyframes.txt` (none, with a note, without one).
fn keyframe_cameras(
    run: &Path,
    seq: &Sequence,
    poses: &[DMat4],
    notes: &mut Vec<String>,
) -> anyhow::Result<Vec<KeyframeCamera>> {
    let kf_path = run.join("keyframes.txt");
    let frames: Vec<usize> = if kf_path.is_file() {
        let text = std::fs::read_to_string(&kf_path)
            .with_context(|| format!("reading {}", kf_path.display()))?;
        text.lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'))
            .map(|(i, l)| {
                l.trim().parse::<usize>().with_context(|| {
                    format!("{} line {}: not a frame index", kf_path.display(), i + 1)
                })
            })
            .collect::<anyhow::Result<_>>()?
    } else {
        notes.push("no keyframes.txt: no keyframe cameras".into());
        Vec::new()
    };
    let mut cameras = Vec::new();
    for f in frames {
        let c2w = *poses.get(f).with_context(|| {
            format!(
                "{}: keyframe {f} beyond the {} poses",
                kf_path.display(),
                poses.len()
            )
        })?;
        cameras.push(KeyframeCamera {
            name: format!("keyframe/{f:06}"),
            frame: f,
            c2w,
            intrinsics: seq.intrinsics,
        });
    }
    Ok(cameras)
}

/// The scene's metadata: the run, the export options, the run's metrics files and the
/// alignment's transform, covariance and error (`gaussians_in_map`: map.ply's count).
fn run_extras(
    run: &Path,
    gaussians_in_map: usize,
    opts: &ExportOptions,
) -> anyhow::Result<serde_json::Map<String, Value>> {
    let mut extras = serde_json::Map::new();
    extras.insert("run".into(), Value::from(run.display().to_string()));
    extras.insert(
        "export".into(),
        serde_json::json!({
            "gaussians_in_map": gaussians_in_map,
            "min_opacity": opts.min_opacity,
            "max_gaussians": opts.max_gaussians,
        }),
    );
    for (key, file) in [
        ("metrics", "metrics.json"),
        ("trajectories", "trajectories.json"),
        ("radio_metrics", "radio_metrics.json"),
    ] {
        if let Some(v) = read_json(&run.join(file))? {
            extras.insert(key.into(), v);
        }
    }
    if let Some(a) = read_json(&run.join("alignment.json"))? {
        let keep = ["transform", "covariance", "error_vs_truth"];
        let small: serde_json::Map<String, Value> = keep
            .iter()
            .filter_map(|k| a.get(*k).map(|v| ((*k).to_owned(), v.clone())))
            .collect();
        extras.insert("alignment".into(), Value::Object(small));
    }
    Ok(extras)
}

fn point(v: &Value) -> Option<[f64; 3]> {
    let a = v.as_array()?;
    if a.len() != 3 {
        return None;
    }
    Some([a[0].as_f64()?, a[1].as_f64()?, a[2].as_f64()?])
}

/// Base stations, virtual anchors and reflecting walls of a fused run (`fused_map.json`); none
/// for other runs.
fn radio_parts(
    run: &Path,
    g: &splat::gaussians::Gaussians,
) -> anyhow::Result<(Vec<Marker>, Vec<Wall>)> {
    let path = run.join("fused_map.json");
    let Some(m) = read_json(&path)? else {
        return Ok((Vec::new(), Vec::new()));
    };
    let bad = |what: &str| anyhow::anyhow!("{}: {what}", path.display());
    let mut markers = Vec::new();
    for (i, pa) in m
        .get("pas")
        .and_then(Value::as_array)
        .ok_or_else(|| bad("no pas"))?
        .iter()
        .enumerate()
    {
        markers.push(Marker {
            name: format!("base-station/{i}"),
            kind: MarkerKind::BaseStation,
            position: point(pa).ok_or_else(|| bad("a PA is not 3 numbers"))?,
            extras: serde_json::json!({ "index": i }),
        });
    }
    let visible: Vec<(u64, u64)> = read_json(&run.join("radio_metrics.json"))?
        .and_then(|r| r.get("first_order").cloned())
        .and_then(|f| f.as_array().cloned())
        .unwrap_or_default()
        .iter()
        .filter_map(|e| {
            let frames = e.get("visible_frames")?.as_u64()?;
            let ids = e.get("ids")?.as_array()?.clone();
            Some(
                ids.into_iter()
                    .filter_map(move |id| Some((id.as_u64()?, frames))),
            )
        })
        .flatten()
        .collect();
    for va in m
        .get("vas")
        .and_then(Value::as_array)
        .ok_or_else(|| bad("no vas"))?
    {
        let id = va
            .get("id")
            .and_then(Value::as_u64)
            .ok_or_else(|| bad("a VA without id"))?;
        let mut extras = serde_json::json!({
            "id": id,
            "existence": va.get("existence"),
            "order": va.get("order"),
            "pa": va.get("pa"),
            "radio_position": va.get("radio_position"),
            "correction_m": va.get("correction"),
        });
        if let Some((_, f)) = visible.iter().find(|(i, _)| *i == id) {
            extras["true_visible_frames"] = Value::from(*f);
        }
        markers.push(Marker {
            name: format!("virtual-anchor/{id}"),
            kind: MarkerKind::VirtualAnchor,
            position: point(va.get("position").unwrap_or(&Value::Null))
                .ok_or_else(|| bad("a VA position is not 3 numbers"))?,
            extras,
        });
    }
    let mut walls = Vec::new();
    for p in m
        .get("planes")
        .and_then(Value::as_array)
        .unwrap_or(&Vec::new())
    {
        let support = p
            .get("va_support")
            .and_then(Value::as_array)
            .map_or(0, Vec::len);
        if support == 0 {
            continue;
        }
        let (Some(n), Some(c)) = (
            p.get("normal").and_then(point),
            p.get("centroid").and_then(point),
        ) else {
            return Err(bad("a plane without normal or centroid"));
        };
        // The wall's extent: the opaque Gaussians within 3 cm of the plane, 2 %–98 % quantiles.
        let nv = glam::DVec3::from(n).normalize();
        let cv = glam::DVec3::from(c);
        let near: Vec<[f64; 3]> = g
            .means
            .iter()
            .zip(&g.opacity_logits)
            .filter(|&(_, &l)| l > 0.0)
            .map(|(m, _)| m.map(f64::from))
            .filter(|m| (glam::DVec3::from(*m) - cv).dot(nv).abs() < 0.03)
            .collect();
        walls.push(Wall {
            name: format!(
                "wall/{}",
                p.get("index").and_then(Value::as_u64).unwrap_or(0)
            ),
            corners: plane_quad(n, c, &near, 0.02),
            extras: p.clone(),
        });
    }
    Ok((markers, walls))
}

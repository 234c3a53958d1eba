//! Trajectory scores of a run's trajectories side by side (the fused one in the radio world
//! frame without alignment and after SE(3) alignment, the visual one in its own frame after
//! SE(3) alignment, the radio filter's positions without alignment), over the whole sequence
//! and separately over each degraded segment of `degraded.json` and over the clean frames.

use super::trajectory::{Alignment, Pose, Stats, associate_by_time, ate};
use datasets_synth::Sequence;
use datasets_synth::degrade::Degradation;
use datasets_synth::sequence::read_tum_trajectory;
use serde::Serialize;
use std::path::Path;

/// ATE of one trajectory under one alignment.
#[derive(Debug, Clone, Serialize)]
pub struct TrajectoryScore {
    /// Which trajectory (`fused`, `visual`, `radio`, `estimate`).
    pub name: String,
    /// File read.
    pub file: String,
    /// Alignment applied (computed over all associated frames).
    pub align: Alignment,
    /// Over every associated frame, metres.
    pub all: Stats,
    /// Over each degraded segment: (label, stats).
    pub segments: Vec<(String, Stats)>,
    /// Over the frames outside every segment (None without segments).
    pub clean: Option<Stats>,
}

/// What a trajectory is scored against.
#[derive(Debug, Clone, Copy)]
pub struct GroundTruth<'a> {
    /// The sequence (timestamps, frame indices).
    pub seq: &'a Sequence,
    /// Its ground-truth poses, one per frame.
    pub poses: &'a [Pose],
    /// Its degraded segments.
    pub segments: &'a [Degradation],
    /// Timestamp association tolerance, seconds.
    pub max_diff: f64,
}

/// Scores `est` (timestamped poses) against the sequence's ground truth.
pub fn score(
    name: &str,
    file: &Path,
    est: &[(f64, Pose)],
    truth: &GroundTruth,
    align: Alignment,
) -> anyhow::Result<TrajectoryScore> {
    let GroundTruth {
        seq,
        poses: gt,
        segments,
        max_diff,
    } = *truth;
    let es: Vec<f64> = est.iter().map(|e| e.0).collect();
    let gs: Vec<f64> = seq.frames.iter().map(|f| f.timestamp).collect();
    let pairs = associate_by_time(&es, &gs, max_diff)
        .map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
    let ep: Vec<Pose> = est.iter().map(|e| e.1).collect();
    let (errors, _) =
        ate(&ep, gt, &pairs, align).map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
    let frame_of: Vec<usize> = pairs.iter().map(|&(_, j)| seq.frames[j].index).collect();
    let pick = |keep: &dyn Fn(usize) -> bool| -> Vec<f64> {
        errors
            .iter()
            .zip(&frame_of)
            .filter(|(_, f)| keep(**f))
            .map(|(e, _)| *e)
            .collect()
    };
    let segs = segments
        .iter()
        .map(|d| {
            (
                format!("{} {}-{}", d.kind.name(), d.first, d.last),
                Stats::of(&pick(&|f| d.covers(f))),
            )
        })
        .collect();
    let clean = (!segments.is_empty())
        .then(|| Stats::of(&pick(&|f| !segments.iter().any(|d| d.covers(f)))));
    Ok(TrajectoryScore {
        name: name.into(),
        file: file.display().to_string(),
        align,
        all: Stats::of(&errors),
        segments: segs,
        clean,
    })
}

/// The trajectories of run directory `run` that exist among `traj_fused_tum.txt` (scored with
/// no alignment and with SE(3)), `traj_visual_tum.txt` (SE(3)) and `traj_radio_tum.txt` (none).
pub fn score_run(
    seq: &Sequence,
    run: &Path,
    max_diff: f64,
) -> anyhow::Result<Vec<TrajectoryScore>> {
    let Some(gt) = seq.poses() else {
        return Ok(Vec::new());
    };
    let gt: Vec<Pose> = gt.iter().map(super::to_pose).collect();
    let segments = seq.degradations()?;
    let mut out = Vec::new();
    for (name, file, aligns) in [
        (
            "fused",
            "traj_fused_tum.txt",
            &[Alignment::None, Alignment::Se3][..],
        ),
        ("visual", "traj_visual_tum.txt", &[Alignment::Se3][..]),
        ("radio", "traj_radio_tum.txt", &[Alignment::None][..]),
    ] {
        let path = run.join(file);
        if !path.is_file() {
            continue;
        }
        let est: Vec<(f64, Pose)> = read_tum_trajectory(&path)?
            .iter()
            .map(|(t, m)| (*t, super::to_pose(m)))
            .collect();
        let truth = GroundTruth {
            seq,
            poses: &gt,
            segments: &segments,
            max_diff,
        };
        for a in aligns {
            out.push(score(name, &path, &est, &truth, *a)?);
        }
    }
    Ok(out)
}

/// A markdown table of scores (cm).
pub fn table(scores: &[TrajectoryScore]) -> String {
    let mut head = vec![
        "trajectory".to_string(),
        "align".into(),
        "ATE all (cm)".into(),
    ];
    if let Some(s) = scores.first() {
        for (l, _) in &s.segments {
            head.push(format!("ATE {l} (cm)"));
        }
        if s.clean.is_some() {
            head.push("ATE clean frames (cm)".into());
        }
    }
    let mut out = format!("| {} |\n|{}\n", head.join(" | "), "---|".repeat(head.len()));
    for s in scores {
        let mut row = vec![
            s.name.clone(),
            format!("{:?}", s.align).to_lowercase(),
            format!("{:.3}", 100.0 * s.all.rmse),
        ];
        for (_, st) in &s.segments {
            row.push(format!("{:.3}", 100.0 * st.rmse));
        }
        if let Some(c) = &s.clean {
            row.push(format!("{:.3}", 100.0 * c.rmse));
        }
        out.push_str(&format!("| {} |\n", row.join(" | ")));
    }
    out
}

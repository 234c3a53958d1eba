//! The demo's own checks around the drivers it runs: the synthesised sequence read back
//! against the analytic scene, the fused run's trajectory scores, and the run directories
//! beside the sequence.

use anyhow::{Context, bail};
use datasets_synth::Sequence;
use std::path::{Path, PathBuf};

/// The largest difference (metres) between the stored depth at the centre pixel of every 10th
/// frame and a fresh ray cast into the sequence's scene; an error when it exceeds one depth
/// quantum.
pub fn check_readback(seq: &Sequence) -> anyhow::Result<f64> {
    let scene = seq
        .scene()?
        .context("the demo sequence has no scene.json")?;
    let k = seq.intrinsics;
    let mut worst: f64 = 0.0;
    for f in seq.frames.iter().step_by(10) {
        let frame = seq.frame(f.index)?;
        let c2w = f.c2w.context("frame without pose")?;
        let (u, v) = (k.width / 2, k.height / 2);
        let dir = glam::DMat3::from_mat4(c2w) * k.ray(f64::from(u), f64::from(v));
        let hit = scene
            .intersect(c2w.w_axis.truncate(), dir, 1e-9)
            .context("centre ray escaped the room")?;
        let stored = f64::from(frame.depth[(v * k.width + u) as usize]);
        worst = worst.max((stored - hit.t).abs());
    }
    if worst > 1.0 / seq.depth_scale {
        bail!("stored depth differs from the scene by {worst:.5} m");
    }
    Ok(worst)
}

/// The fused trajectory's ATE RMSE of run `run` (metres): SE(3)-aligned and unaligned.
pub fn fused_ate(seq: &Sequence, run: &Path) -> anyhow::Result<(f64, f64)> {
    use crate::eval::trajectory::Alignment as Al;
    let scores = crate::eval::segments::score_run(seq, run, 0.02)?;
    let pick = |name: &str, align: Al| {
        scores
            .iter()
            .find(|s| s.name == name && s.align == align)
            .map(|s| s.all.rmse)
    };
    let fused_se3 = pick("fused", Al::Se3).context("no fused trajectory score")?;
    let fused_none = pick("fused", Al::None).context("no fused trajectory score")?;
    Ok((fused_se3, fused_none))
}

/// Removes the demo's own run directory from an earlier demo (the sequence is re-synthesised
/// with --force likewise): a run directory that holds a checkpoint is otherwise refused.
pub fn fresh(dir: &Path) -> anyhow::Result<()> {
    if dir.exists() {
        std::fs::remove_dir_all(dir)
            .with_context(|| format!("removing the earlier demo run {}", dir.display()))?;
    }
    Ok(())
}

/// `<dir>-<suffix>` beside `dir`.
pub fn sibling(dir: &Path, suffix: &str) -> PathBuf {
    dir.with_file_name(format!(
        "{}-{suffix}",
        dir.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    ))
}

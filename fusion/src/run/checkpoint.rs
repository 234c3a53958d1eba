//! Checkpoints of a SLAM run directory (`mipslam slam` and `mipslam fuse`).
//!
//! A checkpoint is one directory, `checkpoint-NNNNNN` for NNNNNN frames processed, holding
//! `state.json`, `map.ply` and `manifest.json` (a fused run adds `fusion.json`). It is written
//! under a temporary name and renamed into place in one step, and only then are older
//! checkpoints removed: a kill at any moment leaves at least one complete checkpoint, never a
//! state from one frame beside a map from another.

use anyhow::{Context, bail};
use datasets_synth::{Sequence, files};
use splat::map::{ImageSource, KeyframeImages};
use splat::slam::{Checkpoint, Slam};
use std::path::{Path, PathBuf};
use std::sync::Arc;

const CHECKPOINT_PREFIX: &str = "checkpoint-";

/// Writes `v` as pretty JSON to `path` (atomically).
pub fn write_json(path: &Path, v: &impl serde::Serialize) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(v)?;
    files::write_atomic(path, text.as_bytes())?;
    Ok(())
}

/// The complete checkpoints of a run directory, oldest first: (frames, folder).
pub fn checkpoints(run: &Path) -> anyhow::Result<Vec<(usize, PathBuf)>> {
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

/// Refuses to start a fresh run in `dir` when it holds a checkpoint (it is to be resumed).
pub fn refuse_existing_run(dir: &Path) -> anyhow::Result<()> {
    if let Some((f, _)) = checkpoints(dir)?.pop() {
        bail!(
            "{}: holds a run with a checkpoint at {f} frames; continue it with `--resume {}` or write to another --out",
            dir.display(),
            dir.display()
        );
    }
    Ok(())
}

/// The newest complete checkpoint of run directory `run` and its manifest.
pub fn latest_checkpoint<M: serde::de::DeserializeOwned>(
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

/// Writes the checkpoint of `s` with `extra` files beside its map and state (the manifest,
/// and for a fused run the fusion's state), as one folder renamed into place.
pub fn write_checkpoint_with(
    dir: &Path,
    s: &Slam,
    extra: &[(&str, Vec<u8>)],
) -> anyhow::Result<()> {
    let frames = s.poses().len();
    let name = format!("{CHECKPOINT_PREFIX}{frames:06}");
    let dest = dir.join(&name);
    let tmp = dir.join(format!(".{name}.partial-{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).with_context(|| format!("removing {}", tmp.display()))?;
    }
    std::fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    let written = (|| -> anyhow::Result<()> {
        files::write_atomic(&tmp.join("map.ply"), &splat::ply::write(&s.map().gaussians))?;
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
    remove_older(dir, frames)
}

/// Removes the checkpoints of `dir` other than the one at `frames`, and the partial folders
/// of killed runs.
fn remove_older(dir: &Path, frames: usize) -> anyhow::Result<()> {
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
pub fn restore_slam(cp: &Path, cam: splat::raster::Camera, seq: &Sequence) -> anyhow::Result<Slam> {
    let text = files::read_text(&cp.join("state.json"))?;
    let c: Checkpoint = serde_json::from_str(&text)
        .with_context(|| format!("{}: bad checkpoint", cp.join("state.json").display()))?;
    let bytes = std::fs::read(cp.join("map.ply"))
        .with_context(|| format!("reading {}", cp.join("map.ply").display()))?;
    let g = splat::ply::read(&bytes)
        .with_context(|| format!("parsing {}", cp.join("map.ply").display()))?;
    Slam::restore(c, cam, g, sequence_images(seq)).with_context(|| cp.display().to_string())
}

/// The keyframe image source of a run on `seq`: a frame's colour and depth read again from its
/// files, decoded as the run's loop decodes them (the error, a String, keeps the reader's
/// text, which names the file).
pub fn sequence_images(seq: &Sequence) -> Arc<dyn ImageSource> {
    let seq = seq.clone();
    Arc::new(move |f: usize| {
        seq.frame(f)
            .map(|fr| KeyframeImages {
                rgb: fr.rgb,
                depth: fr.depth,
            })
            .map_err(|e| e.to_string())
    })
}

/// Refuses a checkpoint's manifest (`at`) whose format tag is not the expected one
/// (`format`: the manifest's, the expected), or that was made from another sequence than
/// this resume's (`made_from` and `now`: the sequence folder as given and its identity).
pub fn check_manifest_origin(
    at: &Path,
    format: (&str, &str),
    made_from: (&Path, &str),
    now: (&Path, &str),
) -> anyhow::Result<()> {
    if format.0 != format.1 {
        bail!(
            "{}: format {:?}, expected {:?}",
            at.display(),
            format.0,
            format.1
        );
    }
    if made_from.1 != now.1 {
        bail!(
            "{}: the run was made from the sequence {} (identity {}); {} is a different or a changed sequence (identity {}): refusing to resume",
            at.display(),
            made_from.0.display(),
            made_from.1,
            now.0.display(),
            now.1
        );
    }
    Ok(())
}

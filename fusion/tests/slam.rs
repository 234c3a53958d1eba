//! `mipslam slam` end to end on a tiny synthetic sequence (20 frames at 160×91): the run
//! directory, ATE and PSNR thresholds a broken tracker or mapper would miss, resume after an
//! interruption to the same trajectory, and bad input (a corrupt frame, a frame whose depth is
//! all zero, a non-finite ground-truth start pose).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Output;

mod common;
use common::{mipslam, text};

fn synth(dir: &Path, frames: usize) {
    synth_seed(dir, frames, 1);
}

fn synth_seed(dir: &Path, frames: usize, seed: u64) {
    synth_at(dir, frames, seed, "0.1334");
}

fn synth_at(dir: &Path, frames: usize, seed: u64, scale: &str) {
    let o = mipslam(&[
        "synth",
        "--preset",
        "room0",
        "--seed",
        &seed.to_string(),
        "--frames",
        &frames.to_string(),
        "--scale",
        scale,
        "--spp",
        "2",
        "--no-radio",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
}

/// A small configuration for tests: fewer mapping steps.
const CONFIG: &str = r#"{"map": {"iterations": 10, "first_iterations": 40}}"#;

fn slam(seq: &Path, run: &Path, extra: &[&str]) -> Output {
    let cfg = run.with_extension("config.json");
    std::fs::write(&cfg, CONFIG).unwrap();
    let mut args = vec![
        "slam",
        seq.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "--quiet",
        "--config",
        cfg.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    mipslam(&args)
}

fn metric(json: &serde_json::Value, path: &[&str]) -> f64 {
    let mut v = json;
    for p in path {
        v = match p.parse::<usize>() {
            Ok(i) => &v[i],
            Err(_) => &v[*p],
        };
    }
    v.as_f64()
        .unwrap_or_else(|| panic!("{path:?} missing in {json}"))
}

#[test]
fn slam_tracks_and_maps_a_tiny_sequence_and_resumes_to_the_same_result() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    synth(&seq, 20);

    // The whole run.
    let full = tmp.path().join("full");
    let o = slam(&seq, &full, &["--checkpoint-every", "10"]);
    assert!(o.status.success(), "{}", text(&o));
    for f in [
        "traj_est.txt",
        "traj_est_tum.txt",
        "map.ply",
        "config.json",
        "frames.jsonl",
        "timings.json",
        "backend.log",
        "checkpoint-000020/state.json",
        "checkpoint-000020/map.ply",
        "checkpoint-000020/manifest.json",
    ] {
        assert!(full.join(f).is_file(), "{f} missing");
    }
    // Memory per stage: the resident peak after the frames, the refinement and the writes,
    // beside what the keyframes' images and the map hold.
    let t: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(full.join("timings.json")).unwrap()).unwrap();
    let stages = t["memory"]["stages"].as_array().expect("memory stages");
    assert_eq!(stages.len(), 3, "{t}");
    for st in stages {
        let peak = st["peak_rss_mib"].as_f64().expect("a peak");
        assert!(peak > 10.0 && peak < 4096.0, "{st}");
    }
    assert!(t["memory"]["keyframe_images_mib"].as_f64().unwrap() > 0.0);
    assert!(t["memory"]["map_mib"].as_f64().unwrap() > 0.0);
    let o = mipslam(&[
        "eval",
        seq.to_str().unwrap(),
        full.to_str().unwrap(),
        "--scales",
        "1",
        "--every",
        "5",
        "--spp",
        "2",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(full.join("metrics.json")).unwrap()).unwrap();
    let ate = metric(&m, &["ate", "rmse"]);
    let psnr = metric(&m, &["rendering", "0", "psnr"]);
    println!(
        "tiny sequence: ATE {:.3} cm, PSNR {psnr:.2} dB",
        100.0 * ate
    );
    // Identity poses (no tracking) give several cm on this path; a working tracker stays near
    // a millimetre. An empty or broken map renders far below 18 dB.
    assert!(ate < 0.005, "ATE {ate} m");
    assert!(psnr > 18.0, "PSNR {psnr}");

    // Interrupted after frame 10, resumed: the same trajectory, bit for bit.
    let part = tmp.path().join("part");
    let o = slam(&seq, &part, &["--frames", "10"]);
    assert!(o.status.success(), "{}", text(&o));
    let o = mipslam(&[
        "slam",
        seq.to_str().unwrap(),
        "--resume",
        part.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let a = std::fs::read_to_string(full.join("traj_est.txt")).unwrap();
    let b = std::fs::read_to_string(part.join("traj_est.txt")).unwrap();
    assert_eq!(a.lines().count(), 20);
    assert_eq!(
        a, b,
        "resumed trajectory differs from the uninterrupted one"
    );
    // Only the newest checkpoint is left, and no partial folder.
    let names: Vec<String> = std::fs::read_dir(&full)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("checkpoint"))
        .collect();
    assert_eq!(names, ["checkpoint-000020"], "{names:?}");
}

#[test]
fn resume_refuses_what_would_silently_differ() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    synth(&seq, 8);
    let run = tmp.path().join("run");
    let o = slam(&seq, &run, &["--frames", "4"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(run.join("checkpoint-000004/manifest.json").is_file());
    let resume = |extra: &[&str], seq: &Path| {
        let mut args = vec![
            "slam",
            seq.to_str().unwrap(),
            "--resume",
            run.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        mipslam(&args)
    };
    let refused = |o: &Output, needle: &str| {
        let t = text(o);
        assert!(!o.status.success(), "accepted: {t}");
        assert!(t.contains(needle), "no {needle:?} in: {t}");
    };
    // Another renderer, a flag the run did not have, fewer frames than the checkpoint.
    refused(&resume(&["--renderer", "cpu"], &seq), "--renderer gpu");
    refused(&resume(&["--no-backend"], &seq), "--no-backend");
    refused(&resume(&["--start-from-gt"], &seq), "--start-from-gt");
    refused(&resume(&["--frames", "3"], &seq), "already holds 4 frames");
    // A different sequence (another seed) and the same one changed (one depth file touched).
    let other = tmp.path().join("other");
    synth_seed(&other, 8, 9);
    refused(&resume(&[], &other), "different or a changed sequence");
    let depth = std::fs::read_dir(seq.join("results"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("depth")
        })
        .max()
        .unwrap();
    let mut bytes = std::fs::read(&depth).unwrap();
    let saved = bytes.clone();
    bytes.push(0);
    std::fs::write(&depth, &bytes).unwrap();
    refused(&resume(&[], &seq), "different or a changed sequence");
    std::fs::write(&depth, &saved).unwrap();
    // A fresh run into the run directory is refused instead of continuing its checkpoint.
    refused(&slam(&seq, &run, &[]), "--resume");
    // Unchanged, it resumes.
    let o = resume(&["--quiet"], &seq);
    assert!(o.status.success(), "{}", text(&o));
    assert!(run.join("checkpoint-000008/state.json").is_file());
    assert!(!run.join("checkpoint-000004").exists());
}

#[test]
fn slam_reports_bad_frames_clearly() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    synth(&seq, 6);

    // A frame whose depth is all zero: a logged fallback, the run completes with finite poses.
    let depth_png = seq.join("results/depth000003.png");
    let img = image::open(&depth_png).unwrap().to_luma16();
    let zero = image::ImageBuffer::<image::Luma<u16>, _>::new(img.width(), img.height());
    zero.save(&depth_png).unwrap();
    let run = tmp.path().join("run");
    let o = slam(&seq, &run, &[]);
    assert!(o.status.success(), "{}", text(&o));
    let log = std::fs::read_to_string(run.join("frames.jsonl")).unwrap();
    let line3: serde_json::Value = serde_json::from_str(log.lines().nth(3).unwrap()).unwrap();
    let notes = line3["notes"].to_string();
    assert!(notes.contains("valid depth"), "{notes}");
    let traj = std::fs::read_to_string(run.join("traj_est.txt")).unwrap();
    assert!(
        traj.split_whitespace()
            .all(|v| v.parse::<f64>().unwrap().is_finite())
    );

    // A corrupt colour image: a clear error naming the frame and the file.
    std::fs::write(seq.join("results/frame000004.png"), b"not a png").unwrap();
    let o = slam(&seq, &tmp.path().join("run2"), &[]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(
        t.contains("frame 4") && t.contains("frame000004.png"),
        "{t}"
    );

    // A non-finite ground-truth start pose with --start-from-gt.
    let traj_path = seq.join("traj.txt");
    let gt = std::fs::read_to_string(&traj_path).unwrap();
    let mut lines: Vec<String> = gt.lines().map(str::to_owned).collect();
    let mut first: Vec<&str> = lines[0].split_whitespace().collect();
    first[3] = "nan";
    lines[0] = first.join(" ");
    std::fs::write(&traj_path, lines.join("\n") + "\n").unwrap();
    let tum = seq.join("groundtruth.txt");
    if tum.is_file() {
        std::fs::remove_file(&tum).unwrap();
    }
    let o = slam(&seq, &tmp.path().join("run3"), &["--start-from-gt"]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(t.contains("non-finite") || t.contains("not finite"), "{t}");
}

#[test]
fn max_gaussians_bounds_the_map() {
    // The map of 8 frames at 160×91 grows to several thousand Gaussians (the first keyframe
    // alone back-projects every other pixel); bounded at 2000, densification and the detail
    // round stop there and the run still finishes with a usable trajectory.
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    synth(&seq, 8);
    let run = tmp.path().join("run");
    let o = slam(&seq, &run, &["--max-gaussians", "2000"]);
    assert!(o.status.success(), "{}", text(&o));
    let map = splat::ply::read(&std::fs::read(run.join("map.ply")).unwrap()).unwrap();
    assert!(
        map.len() <= 2000 && map.len() > 1500,
        "{} Gaussians",
        map.len()
    );
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
    assert_eq!(cfg["slam"]["map"]["max_gaussians"], 2000, "{cfg}");
    // A resumed run keeps its own bound.
    let o = mipslam(&[
        "slam",
        seq.to_str().unwrap(),
        "--resume",
        run.to_str().unwrap(),
        "--max-gaussians",
        "10",
    ]);
    assert!(
        !o.status.success() && text(&o).contains("--max-gaussians"),
        "{}",
        text(&o)
    );
}

#[test]
fn max_keyframe_images_bounds_the_images_in_memory_and_changes_nothing() {
    // Keyframes every 2 frames: 10 frames give 5 keyframes. Bounded at 1, the others' images
    // are read again from the sequence for every window, covisibility check, loop
    // verification and refinement step, and the run (and a resumed one) ends byte-identical
    // to the unbounded run.
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    synth(&seq, 10);
    let cfg = tmp.path().join("kf2.json");
    std::fs::write(
        &cfg,
        r#"{"keyframe_every": 2, "map": {"iterations": 8, "first_iterations": 40}}"#,
    )
    .unwrap();
    let run = |name: &str, extra: &[&str]| {
        let dir = tmp.path().join(name);
        let mut args = vec![
            "slam",
            seq.to_str().unwrap(),
            "--out",
            dir.to_str().unwrap(),
        ];
        args.extend_from_slice(&["--quiet", "--config", cfg.to_str().unwrap()]);
        args.extend_from_slice(extra);
        let o = mipslam(&args);
        assert!(o.status.success(), "{}", text(&o));
        dir
    };
    let full = run("full", &[]);
    let bounded = run("bounded", &["--max-keyframe-images", "1"]);
    let memory = |dir: &Path| -> serde_json::Value {
        let t = std::fs::read_to_string(dir.join("timings.json")).unwrap();
        serde_json::from_str::<serde_json::Value>(&t).unwrap()["memory"].clone()
    };
    let (mf, mb) = (memory(&full), memory(&bounded));
    assert!(mf["keyframes"].as_u64().unwrap() >= 4, "{mf}");
    assert_eq!(mf["keyframes_with_images"], mf["keyframes"], "{mf}");
    assert_eq!(mf["keyframe_image_reads"], 0, "{mf}");
    assert_eq!(mb["keyframes_with_images"], 1, "{mb}");
    assert!(mb["keyframe_image_reads"].as_u64().unwrap() > 10, "{mb}");
    assert!(
        mb["keyframe_images_mib"].as_f64().unwrap() * 4.0
            < mf["keyframe_images_mib"].as_f64().unwrap(),
        "{mb} {mf}"
    );
    // Interrupted at 6 frames and resumed under its bound.
    let resumed = run("resumed", &["--max-keyframe-images", "1", "--frames", "6"]);
    let o = mipslam(&[
        "slam",
        seq.to_str().unwrap(),
        "--resume",
        resumed.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    for dir in [&bounded, &resumed] {
        for f in [
            "traj_est.txt",
            "traj_est_tum.txt",
            "map.ply",
            "keyframes.txt",
        ] {
            assert_eq!(
                std::fs::read(full.join(f)).unwrap(),
                std::fs::read(dir.join(f)).unwrap(),
                "{} differs from the unbounded run's",
                dir.join(f).display()
            );
        }
    }
    assert_eq!(memory(&resumed)["keyframes_with_images"], 1);
}

/// Loop verification where the map no longer shows the old place (after a long walk its
/// Gaussians are pruned, re-anchored or fitted again from drifted poses): with the map gone,
/// the submap check refuses, and the second check, against the old keyframe's own map,
/// measures the relative pose from an estimate 8 cm and 3° off, and from one 12 cm and 4.5°
/// off, to the accuracy of tracking (the verification's deeper pyramid: with frame tracking's
/// one level these ended 2.6 and 7.4 cm off, and were verified). Turned off, nothing is
/// verified; a keyframe that does not see the new view is refused.
#[test]
fn a_loop_the_map_cannot_show_is_verified_against_the_old_keyframes_own_map() {
    use splat::lie::Pose;
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("seq");
    synth(&seq, 11);
    let run = dir.path().join("run");
    let o = slam(&seq, &run, &["--no-backend"]);
    assert!(o.status.success(), "{}", text(&o));
    let sq = datasets_synth::Sequence::open(&seq).unwrap();
    let state = std::fs::read_to_string(run.join("checkpoint-000011/state.json")).unwrap();
    let mut c: splat::slam::Checkpoint = serde_json::from_str(&state).unwrap();
    c.anchors.clear();
    let cam = fusion::eval::camera_at(&sq.intrinsics, &Pose::identity());
    let restore = |c: splat::slam::Checkpoint| {
        let images = fusion::run::checkpoint::sequence_images(&sq);
        splat::slam::Slam::restore(c, cam, Default::default(), images).unwrap()
    };
    let s = restore(c.clone());
    // The keyframes at their true poses, the new one's estimate off by 8 cm and 3 degrees.
    let gt = |k: usize| {
        let f = s.keyframes().frame(k);
        fusion::eval::to_pose(&sq.frames[f].c2w.unwrap())
    };
    let (i, j) = (0, s.keyframes().len() - 1);
    assert!(j >= 2, "{} keyframes", j + 1);
    let mut poses: Vec<Pose> = (0..=j).map(gt).collect();
    let (dt, dr) = (
        nalgebra::Vector3::new(0.06, -0.04, 0.035),
        nalgebra::Vector3::new(0.02, 0.045, -0.01),
    );
    poses[j] *= Pose::new(dt, dr);
    let truth = gt(i).inverse() * gt(j);
    let engine = splat::engine::Engine::Cpu;
    let (z, msg) = s.verify_loop(&engine, i, j, &poses, 0.0).unwrap();
    assert!(msg.contains("submap is empty: refused"), "{msg}");
    assert!(msg.contains(&format!("keyframe {i}'s own map")), "{msg}");
    let z = z.unwrap_or_else(|| panic!("not verified: {msg}"));
    let e = z.inverse() * truth;
    let (et, er) = (e.translation.vector.norm(), e.rotation.angle().to_degrees());
    eprintln!("{msg}: {et} m, {er} deg off");
    assert!(et < 0.01 && er < 0.3, "{et} m, {er} deg off ({msg})");
    // Keyframe maps are kept: asking again gives the same measurement to the bit.
    let (z2, _) = s.verify_loop(&engine, i, j, &poses, 0.0).unwrap();
    assert_eq!(z2, Some(z));
    // Half as far off again.
    let mut far: Vec<Pose> = (0..=j).map(gt).collect();
    far[j] *= Pose::new(dt * 1.5, dr * 1.5);
    let (z, msg) = s.verify_loop(&engine, i, j, &far, 0.0).unwrap();
    let z = z.unwrap_or_else(|| panic!("not verified from 12 cm off: {msg}"));
    let e = z.inverse() * truth;
    let (et, er) = (e.translation.vector.norm(), e.rotation.angle().to_degrees());
    eprintln!("from 12 cm and 4.5 deg off: {msg}: {et} m, {er} deg off");
    assert!(et < 0.01 && er < 0.3, "{et} m, {er} deg off ({msg})");

    // Without the second check the loop stays unverified.
    let mut off_cfg = c.clone();
    off_cfg.config.backend.verify_keyframe_iterations = 0;
    let (z, msg) = restore(off_cfg)
        .verify_loop(&engine, i, j, &poses, 0.0)
        .unwrap();
    assert!(z.is_none() && !msg.contains("own map"), "{msg}");

    // A keyframe's own map placed where it does not see the new view: refused.
    let mut far = poses.clone();
    far[i] = poses[j]
        * Pose::new(
            nalgebra::Vector3::zeros(),
            nalgebra::Vector3::new(0.0, 2.5, 0.0),
        );
    let (z, msg) = s.verify_loop(&engine, i, j, &far, 0.0).unwrap();
    assert!(
        z.is_none(),
        "verified a loop against a view turned away: {msg}"
    );
}

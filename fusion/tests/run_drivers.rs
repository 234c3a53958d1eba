#![allow(clippy::unwrap_used, clippy::expect_used)]
//! The drivers of `fusion::run` called directly (no binary spawned), each on a tiny
//! synthetic sequence: the SLAM run with its checkpoint and resume, the radio MP-SLAM run, the
//! Gaussian fit with its pose recovery, and the fused run with its refusals.

use datasets_synth::{Sequence, SynthConfig};
use fusion::run::RunOptions;
use fusion::run::fit::{FitOptions, fit};
use fusion::run::fuse::{FuseOptions, fuse};
use fusion::run::radio::RadioOptions;
use fusion::run::slam::{SlamOptions, slam};
use std::path::{Path, PathBuf};

/// The CPU adapter (lavapipe), whatever GPU the machine has, as the CLI tests use.
fn cpu_adapter() {
    splat::gpu::set_process_choice(splat::gpu::AdapterChoice::Cpu);
}

/// Synthesises `frames` frames of room0 at `scale` (`spp` × `spp` supersampling) into `dir`.
fn synth(dir: &Path, frames: usize, scale: f64, spp: u32, radio: bool) {
    let cfg = SynthConfig {
        frames,
        scale,
        spp,
        radio: if radio {
            SynthConfig::default().radio
        } else {
            None
        },
        ..SynthConfig::default()
    };
    datasets_synth::synthesize(&cfg, dir, false, &mut |_, _| true).unwrap();
}

fn lines(path: &Path) -> usize {
    std::fs::read_to_string(path).unwrap().lines().count()
}

fn slam_options(seq: &Path, out: Option<PathBuf>, config: &Path) -> SlamOptions {
    SlamOptions {
        run: RunOptions {
            seq: seq.to_path_buf(),
            out,
            aa: None,
            frames: None,
            config: Some(config.to_path_buf()),
            resume: None,
            checkpoint_every: 2,
            max_gaussians: None,
            max_keyframe_images: None,
            renderer: "gpu".into(),
            quiet: true,
        },
        no_backend: false,
        start_from_gt: false,
    }
}

#[test]
fn slam_driver_writes_a_run_and_resumes_to_the_same_trajectory() {
    cpu_adapter();
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    synth(&seq, 5, 0.1, 1, false);
    // The demo's read-back check on the same sequence: within one depth quantum.
    let opened = Sequence::open(&seq).unwrap();
    let worst = fusion::run::demo::check_readback(&opened).unwrap();
    assert!(worst <= 1.0 / opened.depth_scale, "{worst}");
    assert_eq!(
        fusion::run::demo::sibling(&seq, "slam"),
        tmp.path().join("seq-slam")
    );

    let config = tmp.path().join("config.json");
    std::fs::write(
        &config,
        r#"{"map": {"iterations": 10, "first_iterations": 40}}"#,
    )
    .unwrap();
    let full = tmp.path().join("full");
    let s = slam(&slam_options(&seq, Some(full.clone()), &config)).unwrap();
    assert_eq!(s.frames, 5);
    assert!(s.keyframes >= 1 && s.keyframes <= 5, "{s:?}");
    assert!(s.gaussians > 0, "{s:?}");
    assert_eq!(lines(&full.join("traj_est.txt")), 5);
    assert_eq!(lines(&full.join("frames.jsonl")), 5);
    assert_eq!(lines(&full.join("keyframes.txt")), s.keyframes);
    for f in [
        "traj_est_tum.txt",
        "map.ply",
        "config.json",
        "timings.json",
        "backend.log",
        "checkpoint-000005/state.json",
        "checkpoint-000005/map.ply",
        "checkpoint-000005/manifest.json",
    ] {
        assert!(full.join(f).is_file(), "{f} missing");
    }
    let checkpoints: Vec<String> = std::fs::read_dir(&full)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("checkpoint"))
        .collect();
    assert_eq!(checkpoints, ["checkpoint-000005"]);
    let map = splat::ply::read(&std::fs::read(full.join("map.ply")).unwrap()).unwrap();
    assert_eq!(map.len(), s.gaussians);

    // A fresh run into a directory holding a checkpoint is refused.
    let e = slam(&slam_options(&seq, Some(full.clone()), &config)).unwrap_err();
    assert!(format!("{e:#}").contains("--resume"), "{e:#}");

    // Stopped after 3 frames, then resumed: the same trajectory, bit for bit.
    let part = tmp.path().join("part");
    let mut first = slam_options(&seq, Some(part.clone()), &config);
    first.run.frames = Some(3);
    assert_eq!(slam(&first).unwrap().frames, 3);
    assert!(part.join("checkpoint-000003/state.json").is_file());
    let mut resume = slam_options(&seq, None, &config);
    resume.run.config = None;
    resume.run.resume = Some(part.clone());
    // A resume that would differ is refused, naming why.
    let mut other = resume.clone();
    other.run.renderer = "cpu".into();
    let e = slam(&other).unwrap_err();
    assert!(format!("{e:#}").contains("--renderer gpu"), "{e:#}");
    assert_eq!(slam(&resume).unwrap().frames, 5);
    assert_eq!(
        std::fs::read_to_string(full.join("traj_est.txt")).unwrap(),
        std::fs::read_to_string(part.join("traj_est.txt")).unwrap(),
        "resumed trajectory differs from the uninterrupted one"
    );
}

#[test]
fn radio_driver_writes_the_run_and_tracks_the_agent() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    synth(&seq, 20, 0.05, 1, true);
    let out = tmp.path().join("radio");
    let opts = RadioOptions {
        seq: seq.clone(),
        out: out.clone(),
        particles: Some(2000),
        true_mpcs: false,
        measurements: None,
        true_range_std: 0.01,
        true_angle_std_deg: 1.0,
        orientation_noise_deg: 0.5,
        pfa: 1e-3,
        frames: None,
        config: None,
        prior_radius: 0.3,
        prior_speed: 0.1,
        skip: 5,
        min_visible: 5,
        ospa_c: 1.0,
        ospa_p: 2.0,
        seed: 1,
        wall_map: true,
    };
    let mut said = Vec::new();
    let m = fusion::run::radio::run(&opts, &mut |l| said.push(l.to_string())).unwrap();
    assert_eq!(m.frames, 20);
    assert_eq!(m.agent_error.len(), 20);
    assert_eq!(m.particles, 2000);
    assert!(
        m.agent_rmse_after_skip.is_finite() && m.agent_rmse_after_skip < 0.5,
        "agent RMSE {} m",
        m.agent_rmse_after_skip
    );
    assert_eq!(said.len(), 1, "{said:?}");
    assert!(
        said[0].starts_with("position error bound: RMS "),
        "{said:?}"
    );
    for f in [
        "measurements.json",
        "radio_map.json",
        "metrics.json",
        "timings.json",
        "plots/radio_top.png",
        "plots/peb.png",
        "wall_map.json",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let wm = m.wall_map.as_ref().expect("the wall-image map's scores");
    assert!(wm.walls >= 1 && wm.vas >= 1, "{wm:?}");
    let wall_map: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("wall_map.json")).unwrap()).unwrap();
    assert_eq!(wall_map["format"], "mipslam-radio-wall-map");
    assert_eq!(wall_map["walls"].as_array().unwrap().len(), wm.walls);
    assert_eq!(wall_map["vas"].as_array().unwrap().len(), wm.vas);
    // The header and one line per frame.
    assert_eq!(lines(&out.join("traj_radio_tum.txt")), 21);
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(metrics["metrics"]["frames"], 20);
    assert_eq!(metrics["params"]["particles"], 2000);

    // An unknown filter parameter is refused, naming it.
    let bad = tmp.path().join("bad.json");
    std::fs::write(&bad, r#"{"particlez": 10}"#).unwrap();
    let e = fusion::run::radio::run(
        &RadioOptions {
            config: Some(bad),
            ..opts
        },
        &mut |_| {},
    )
    .unwrap_err();
    assert!(format!("{e:#}").contains("particlez"), "{e:#}");
}

#[test]
fn fit_driver_improves_the_map_and_recovers_the_pose() {
    cpu_adapter();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("fit.ply");
    let opts = FitOptions {
        preset: "room0".into(),
        seed: 1,
        views: 2,
        gaussians: 300,
        iterations: 50,
        scale: 0.05,
        aa: "eaa".into(),
        pose_iterations: 5,
        pose_lr: 1e-3,
        pose_lr_decay: 0.01,
        out: Some(out.clone()),
        map: None,
        depth_weight: 1.0,
        // Adam: the GN solver needs the map to cover enough pixels, which a 50-step map may not.
        pose_solver: "adam".into(),
        track_config: None,
        every: 25,
    };
    let mut said = Vec::new();
    let r = fit(&opts, &mut |l| said.push(l.to_string())).unwrap();
    assert!(
        r.psnr_before.is_finite() && r.psnr_after.is_finite(),
        "{r:?}"
    );
    assert!(r.psnr_after > r.psnr_before, "{r:?}");
    let (_, _, t0, r0) = r.pose_error.expect("the pose refinement ran");
    // The start perturbation: 2 cm and 2 degrees.
    assert!(
        (t0 - 0.02).abs() < 1e-9 && (r0 - 2.0).abs() < 1e-6,
        "{t0} {r0}"
    );
    assert!(
        said[0].starts_with("fit: 300 Gaussians, 2 views 60x34, Eaa;"),
        "{said:?}"
    );
    let steps: Vec<&String> = said
        .iter()
        .filter(|l| l.starts_with("fit: step "))
        .collect();
    assert_eq!(steps.len(), 2, "{said:?}");
    assert_eq!(said.len(), 6, "{said:?}");
    assert!(
        said[3].starts_with("fit: mean PSNR (8-bit sRGB) over the 2 views "),
        "{said:?}"
    );
    assert_eq!(said[4], format!("fit: wrote {}", out.display()));
    assert!(
        said.last().unwrap().starts_with("fit: pose refinement "),
        "{said:?}"
    );
    let g = splat::ply::read(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(g.len(), 300);

    // Bad options are refused, naming the flag.
    let e = fit(
        &FitOptions {
            aa: "bogus".into(),
            ..opts.clone()
        },
        &mut |_| {},
    )
    .unwrap_err();
    assert!(!format!("{e:#}").is_empty());
    let e = fit(
        &FitOptions {
            iterations: 0,
            pose_solver: "newton".into(),
            ..opts.clone()
        },
        &mut |_| {},
    )
    .unwrap_err();
    assert!(format!("{e:#}").contains("--pose-solver"), "{e:#}");
    let e = fit(&FitOptions { views: 0, ..opts }, &mut |_| {}).unwrap_err();
    assert!(format!("{e:#}").contains("--views"), "{e:#}");
}

#[test]
fn fuse_driver_writes_the_fused_run_and_refuses_what_would_differ() {
    cpu_adapter();
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    // `mipslam synth --frames 12 --scale 0.05` (4×4 supersampling), the sequence of the CLI's
    // fused resume test: its alignment is determined within the 12 frames.
    synth(&seq, 12, 0.05, 4, true);
    let run = tmp.path().join("fused");
    let opts = FuseOptions {
        run: RunOptions {
            seq: seq.clone(),
            out: Some(run.clone()),
            resume: None,
            checkpoint_every: 4,
            max_gaussians: None,
            max_keyframe_images: None,
            aa: None,
            frames: None,
            config: None,
            renderer: "gpu".into(),
            quiet: true,
        },
        no_radio_factors: false,
        no_visual_orientation: false,
        no_plane_factors: false,
        particles: None,
        pfa: 1e-3,
        min_visible: 30,
    };
    // Fewer frames than the boot window: refused before anything is written.
    let e = fuse(&FuseOptions {
        run: RunOptions {
            frames: Some(5),
            out: Some(tmp.path().join("short")),
            ..opts.run.clone()
        },
        ..opts.clone()
    })
    .unwrap_err();
    assert!(format!("{e:#}").contains("boot_frames"), "{e:#}");
    assert!(!tmp.path().join("short").exists());

    let s = fuse(&opts).unwrap();
    assert_eq!(s.frames, 12);
    assert!(s.fused.alignment_error.is_some(), "{:?}", s.fused);
    for f in [
        "traj_est.txt",
        "traj_fused_tum.txt",
        "traj_visual_tum.txt",
        "traj_radio_tum.txt",
        "alignment.json",
        "fused_map.json",
        "measurements.json",
        "config.json",
        "map.ply",
        "checkpoint-000012/fusion.json",
        "checkpoint-000012/manifest.json",
    ] {
        assert!(run.join(f).is_file(), "{f} missing");
    }
    assert_eq!(lines(&run.join("traj_est.txt")), 12);

    // A resume with another configuration is refused, naming why.
    let e = fuse(&FuseOptions {
        run: RunOptions {
            out: None,
            resume: Some(run.clone()),
            ..opts.run.clone()
        },
        particles: Some(500),
        ..opts
    })
    .unwrap_err();
    assert!(format!("{e:#}").contains("another configuration"), "{e:#}");
}

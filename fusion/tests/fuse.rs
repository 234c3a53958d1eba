//! `mipslam fuse` end to end on a tiny degraded sequence (room0 seed 3, 48 frames at 120×68, vision blind over
//! frames 12–35: lights off and no depth, the radio channel untouched): the fused trajectory
//! must beat the visual-only one by a margin that a broken coupling would miss, in both frames
//! (SE(3)-aligned, and in the radio world frame without alignment), the ablation without radio
//! factors must lose that gain, and the run directory holds the fused files.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

mod common;
use common::{mipslam, text};

fn synth(dir: &Path) {
    let o = mipslam(&[
        "synth",
        "--preset",
        "room0",
        "--seed",
        "3",
        "--frames",
        "48",
        "--scale",
        "0.1",
        "--spp",
        "2",
        "--degrade",
        "lights-off:12-35",
        "--degrade",
        "depth-dropout:12-35",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
}

/// Fewer mapping steps and no final refinement: the trajectory is what is tested.
const CONFIG: &str =
    r#"{"map": {"iterations": 10, "first_iterations": 40, "refine_per_keyframe": 0}}"#;

fn ate(run: &Path, name: &str, align: &str) -> f64 {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("trajectories.json")).unwrap())
            .unwrap();
    let s = v["scores"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["name"] == name && s["align"] == align)
        .unwrap_or_else(|| panic!("no {name}/{align} in {v}"));
    s["all"]["rmse"].as_f64().unwrap()
}

#[test]
fn fused_pipeline_beats_visual_only_on_a_degraded_sequence() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    synth(&seq);
    let cfg = tmp.path().join("config.json");
    std::fs::write(&cfg, CONFIG).unwrap();
    let slam_cfg = tmp.path().join("slam.json");
    std::fs::write(
        &slam_cfg,
        r#"{"map": {"iterations": 10, "first_iterations": 40, "refine_per_keyframe": 0}}"#,
    )
    .unwrap();
    let fuse_cfg = tmp.path().join("fuse.json");
    std::fs::write(
        &fuse_cfg,
        format!(r#"{{"slam": {CONFIG}, "radio": {{"particles": 1000}}}}"#),
    )
    .unwrap();

    // Visual only.
    let vis = tmp.path().join("visual");
    let o = mipslam(&[
        "slam",
        seq.to_str().unwrap(),
        "--out",
        vis.to_str().unwrap(),
        "--quiet",
        "--config",
        slam_cfg.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let o = mipslam(&[
        "eval",
        seq.to_str().unwrap(),
        vis.to_str().unwrap(),
        "--trajectory-only",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let visual = ate(&vis, "estimate", "se3");

    // Fused, and the ablation without radio factors.
    let mut fused = Vec::new();
    for (name, extra) in [("fused", None), ("nofactors", Some("--no-radio-factors"))] {
        let run = tmp.path().join(name);
        let mut args = vec![
            "fuse",
            seq.to_str().unwrap(),
            "--out",
            run.to_str().unwrap(),
            "--quiet",
            "--config",
            fuse_cfg.to_str().unwrap(),
        ];
        args.extend(extra);
        let o = mipslam(&args);
        assert!(o.status.success(), "{}", text(&o));
        let o = mipslam(&[
            "eval",
            seq.to_str().unwrap(),
            run.to_str().unwrap(),
            "--trajectory-only",
        ]);
        assert!(o.status.success(), "{}", text(&o));
        let out = text(&o);
        assert!(out.contains("| fused | none |"), "{out}");
        fused.push((
            run.clone(),
            ate(&run, "fused", "se3"),
            ate(&run, "fused", "none"),
            ate(&run, "radio", "none"),
        ));
    }
    let (run, f_se3, f_none, radio) = fused[0].clone();
    let (_, nf_se3, _, _) = fused[1].clone();
    eprintln!(
        "visual {visual:.4} m, fused {f_se3:.4} m (no alignment {f_none:.4} m), radio {radio:.4} m, without factors {nf_se3:.4} m"
    );
    // The blind frames drift far in the visual-only run; the radio holds them.
    assert!(
        visual > 0.02,
        "visual-only ATE {visual} m: the blind segment did not hurt"
    );
    // Measured (planar depths, the motion prior on): visual 2.26 cm, fused 0.53 cm (no
    // alignment 0.68), radio 0.72 cm, without radio factors 2.09 cm. Seed 3: its walk turns
    // through the blind frames (a constant-velocity prediction from frame 11 is 7 cm and 4.4°
    // off by frame 35; seed 1's is 2 cm, and vision alone bridged it with 0.9 cm ATE).
    assert!(f_se3 < 0.6 * visual, "fused {f_se3} m vs visual {visual} m");
    assert!(f_se3 < radio, "fused {f_se3} m vs radio {radio} m");
    assert!(f_none < 0.06, "fused without alignment {f_none} m");
    assert!(
        nf_se3 > 1.5 * f_se3,
        "without radio factors {nf_se3} m vs fused {f_se3} m: the factors did nothing"
    );

    // The run directory.
    for f in [
        "traj_fused_tum.txt",
        "traj_visual_tum.txt",
        "traj_radio_tum.txt",
        "traj_est_tum.txt",
        "map.ply",
        "alignment.json",
        "fused_map.json",
        "fusion.log",
        "backend.log",
        "radio_metrics.json",
    ] {
        assert!(run.join(f).is_file(), "missing {f}");
    }
    let a: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("alignment.json")).unwrap())
            .unwrap();
    assert_eq!(a["transform"].as_array().unwrap().len(), 16);
    assert_eq!(a["covariance"].as_array().unwrap().len(), 6);
    let rot = a["error_vs_truth"]["rotation_deg"].as_f64().unwrap();
    let tr = a["error_vs_truth"]["translation_cm"].as_f64().unwrap();
    // Measured: 0.034 deg, 0.23 cm (the alignment from the largest Gaussian wall was 0.5-1.3
    // deg off on the 160×91 sequences).
    eprintln!("alignment error {rot:.3} deg, {tr:.3} cm");
    assert!(rot < 0.4 && tr < 3.0, "alignment error {rot} deg, {tr} cm");
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("fused_map.json")).unwrap())
            .unwrap();
    assert!(!m["planes"].as_array().unwrap().is_empty(), "no planes");
    assert!(!m["vas"].as_array().unwrap().is_empty(), "no VAs");
    assert!(
        m["va_hypotheses"].as_array().unwrap().len() >= m["vas"].as_array().unwrap().len(),
        "every VA of the map is a tested hypothesis"
    );
    // The VA map tested in the channel beats the filter's own (measured on this sequence:
    // see the printout).
    let rm: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("radio_metrics.json")).unwrap())
            .unwrap();
    let (o_r, o_f) = (
        rm["summary"]["ospa_radio"].as_f64().unwrap(),
        rm["summary"]["ospa_fused"].as_f64().unwrap(),
    );
    eprintln!(
        "VA map OSPA: radio {o_r:.3} m, fused {o_f:.3} m; {}",
        rm["va_map"]
    );
    assert!(o_f < 0.8 * o_r, "fused VA map OSPA {o_f} vs radio {o_r}");
    let log = std::fs::read_to_string(run.join("fusion.log")).unwrap();
    assert!(log.contains("VA map:"), "{log}");
    // The fused map exports (every plane that supports a VA, the ones found in the channel and
    // the landmarks included).
    let glb = tmp.path().join("fused.glb");
    let o = mipslam(&[
        "export",
        run.to_str().unwrap(),
        "--out",
        glb.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(glb.is_file());
    assert!(log.contains("held at the radio position"), "{log}");
    let backend = std::fs::read_to_string(run.join("backend.log")).unwrap();
    assert!(backend.contains("position priors"), "{backend}");
}

#[test]
fn fuse_reports_missing_radio_and_bad_config_clearly() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    let o = mipslam(&[
        "synth",
        "--frames",
        "12",
        "--scale",
        "0.05",
        "--spp",
        "1",
        "--no-radio",
        "--out",
        seq.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let run = tmp.path().join("run");
    let o = mipslam(&[
        "fuse",
        seq.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("no readable radio/ folder"),
        "{}",
        text(&o)
    );
    // An unknown key of the fusion section names itself.
    let cfg = tmp.path().join("bad.json");
    std::fs::write(&cfg, r#"{"fusion": {"boot_frame": 3}}"#).unwrap();
    let o = mipslam(&[
        "fuse",
        seq.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("boot_frame"), "{}", text(&o));
    // --print-config lists the three sections.
    let o = mipslam(&["fuse", "--print-config"]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for k in ["slam", "fusion", "radio", "va_map"] {
        assert!(v.get(k).is_some(), "no {k} section");
    }
}

#[test]
fn an_interrupted_fused_run_resumes_to_the_same_bytes_and_refuses_what_would_differ() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    let o = mipslam(&[
        "synth",
        "--preset",
        "room0",
        "--frames",
        "12",
        "--scale",
        "0.05",
        "--out",
        seq.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let fuse = |extra: &[&str]| {
        let mut args = vec![
            "fuse",
            seq.to_str().unwrap(),
            "--quiet",
            "--checkpoint-every",
            "4",
        ];
        args.extend_from_slice(extra);
        mipslam(&args)
    };
    let (full, part) = (tmp.path().join("full"), tmp.path().join("part"));
    let o = fuse(&["--out", full.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    // A run stopped after 11 frames (its checkpoint holds them), then resumed.
    let o = fuse(&["--out", part.to_str().unwrap(), "--frames", "11"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(part.join("checkpoint-000011/fusion.json").is_file());
    // What would make the resumed run differ is refused, naming why.
    let o = fuse(&["--resume", part.to_str().unwrap(), "--particles", "500"]);
    assert!(
        !o.status.success() && text(&o).contains("another configuration"),
        "{}",
        text(&o)
    );
    let o = fuse(&["--resume", part.to_str().unwrap(), "--frames", "10"]);
    assert!(
        !o.status.success() && text(&o).contains("below it"),
        "{}",
        text(&o)
    );
    let o = fuse(&["--out", part.to_str().unwrap()]);
    assert!(
        !o.status.success() && text(&o).contains("--resume"),
        "{}",
        text(&o)
    );
    let o = fuse(&["--resume", part.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("resuming"), "{}", text(&o));
    for f in [
        "traj_est.txt",
        "traj_est_tum.txt",
        "traj_fused_tum.txt",
        "traj_radio_tum.txt",
        "traj_visual_tum.txt",
        "keyframes.txt",
        "map.ply",
        "alignment.json",
        "fused_map.json",
        "fusion.log",
    ] {
        assert!(
            std::fs::read(full.join(f)).unwrap() == std::fs::read(part.join(f)).unwrap(),
            "{f} differs after the resume"
        );
    }
}

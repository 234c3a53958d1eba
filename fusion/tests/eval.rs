//! The evaluation toolkit: Umeyama alignment recovers known transforms (SE(3) and Sim(3)) and
//! never a reflection; ATE of a known offset equals its analytic value; TUM files written by
//! mipslam keep the standard format; PSNR and SSIM match closed forms computed independently;
//! `mipslam eval` on a synthetic dataset with its own ground truth as the estimate gives ATE 0
//! and a metrics.json that states the protocol; bad input fails clearly and writes nothing.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use fusion::eval::image::{gaussian_window, psnr, ssim};
use fusion::eval::trajectory::{Alignment, Pose, Similarity, associate_by_time, ate, umeyama};
use nalgebra::{Rotation3, Translation3, UnitQuaternion, Vector3};
use std::path::Path;
use std::process::{Command, Output};

fn points(n: usize) -> Vec<Vector3<f64>> {
    (0..n)
        .map(|i| {
            let t = i as f64 * 0.37;
            Vector3::new(
                t.sin() * 2.0 + 0.1 * t,
                (1.3 * t).cos(),
                0.5 * (0.7 * t).sin() + 1.0,
            )
        })
        .collect()
}

#[test]
fn umeyama_recovers_rigid_and_similarity_transforms() {
    let x = points(50);
    let r = Rotation3::from_euler_angles(0.3, -0.5, 1.1);
    let t = Vector3::new(1.0, -2.0, 0.5);
    for (scale, with_scale) in [(1.0, false), (2.5, true)] {
        let sim = Similarity {
            rotation: r,
            translation: t,
            scale,
        };
        let y: Vec<_> = x.iter().map(|p| sim.apply(p)).collect();
        let est = umeyama(&x, &y, with_scale).unwrap();
        assert!((est.rotation.matrix() - r.matrix()).abs().max() < 1e-12);
        assert!((est.translation - t).norm() < 1e-12);
        assert!((est.scale - scale).abs() < 1e-12);
        let residual: f64 = x
            .iter()
            .zip(&y)
            .map(|(a, b)| (est.apply(a) - b).norm())
            .fold(0.0, f64::max);
        assert!(residual < 1e-9, "{residual}");
    }
}

#[test]
fn reflections_are_never_returned() {
    // A mirrored point set: the best orthogonal map is a reflection; Umeyama must return a
    // rotation (det +1) instead.
    let x = points(30);
    let y: Vec<_> = x.iter().map(|p| Vector3::new(-p.x, p.y, p.z)).collect();
    let est = umeyama(&x, &y, true).unwrap();
    assert!((est.rotation.matrix().determinant() - 1.0).abs() < 1e-12);
}

#[test]
fn ate_of_a_known_offset_is_analytic() {
    // Every estimated position 1.5 cm from the truth in a different direction: with no
    // alignment the RMSE is exactly 1.5 cm; with SE(3) alignment it can only be lower.
    let gt: Vec<Pose> = points(40)
        .iter()
        .map(|p| Pose::from_parts(Translation3::from(*p), UnitQuaternion::identity()))
        .collect();
    let est: Vec<Pose> = gt
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let a = i as f64 * 2.399;
            let d = Vector3::new(
                a.cos() * (0.5f64).sqrt(),
                a.sin() * (0.5f64).sqrt(),
                if i % 2 == 0 {
                    0.5f64.sqrt()
                } else {
                    -(0.5f64.sqrt())
                },
            );
            Pose::from_parts(
                Translation3::from(p.translation.vector + d * 0.015),
                p.rotation,
            )
        })
        .collect();
    let pairs: Vec<(usize, usize)> = (0..40).map(|i| (i, i)).collect();
    let (e, _) = ate(&est, &gt, &pairs, Alignment::None).unwrap();
    let rmse = (e.iter().map(|v| v * v).sum::<f64>() / 40.0).sqrt();
    assert!((rmse - 0.015).abs() < 1e-12, "{rmse}");
    let (e2, _) = ate(&est, &gt, &pairs, Alignment::Se3).unwrap();
    let rmse2 = (e2.iter().map(|v| v * v).sum::<f64>() / 40.0).sqrt();
    assert!(rmse2 <= rmse + 1e-15);
    // Transformed copy: zero after alignment.
    let moved: Vec<Pose> = gt
        .iter()
        .map(|p| {
            Pose::from_parts(
                Translation3::new(0.3, 0.2, -0.1),
                UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
            ) * p
        })
        .collect();
    let (e3, _) = ate(&moved, &gt, &pairs, Alignment::Se3).unwrap();
    assert!(e3.iter().all(|v| *v < 1e-9));
}

#[test]
fn timestamp_association_is_greedy_and_reports_no_overlap() {
    let pairs = associate_by_time(&[0.0, 0.1, 0.2], &[0.005, 0.105, 0.5], 0.02).unwrap();
    assert_eq!(pairs, vec![(0, 0), (1, 1)]);
    assert!(
        associate_by_time(&[0.0, 0.1], &[5.0, 6.0], 0.02)
            .unwrap_err()
            .to_string()
            .contains("no estimated timestamp")
    );
}

#[test]
fn psnr_and_ssim_match_closed_forms() {
    let (w, h) = (20usize, 20usize);
    let a: Vec<[f32; 3]> = vec![[0.5; 3]; w * h];
    let b: Vec<[f32; 3]> = vec![[0.6; 3]; w * h];
    // MSE 0.01 → 20 dB.
    assert!((psnr(&a, &b, None) - 20.0).abs() < 1e-5);
    assert!(psnr(&a, &a, None).is_infinite());
    assert!((ssim(&a, &a, w, h).unwrap() - 1.0).abs() < 1e-12);
    // Constant images: SSIM = (2 μx μy + C1) / (μx² + μy² + C1).
    let c1 = 1e-4;
    let want = (2.0 * 0.5 * 0.6 + c1) / (0.25 + 0.36 + c1);
    assert!((ssim(&a, &b, w, h).unwrap() - want).abs() < 1e-6);

    // Checkerboards x = 0.5 + 0.2 s, y = 0.45 + 0.1 s, s = (−1)^(i+j). In every window the
    // weighted mean of s is ±ε², ε = Σ_k w_k (−1)^k (1D Gaussian taps), and the weighted mean of
    // s² is 1; so μ, σ², σxy are closed-form, and the windows split evenly between the signs.
    let x: Vec<[f32; 3]> = (0..w * h)
        .map(|i| [(0.5 + 0.2 * if (i / w + i % w) % 2 == 0 { 1.0 } else { -1.0 }) as f32; 3])
        .collect();
    let y: Vec<[f32; 3]> = (0..w * h)
        .map(|i| [(0.45 + 0.1 * if (i / w + i % w) % 2 == 0 { 1.0 } else { -1.0 }) as f32; 3])
        .collect();
    let g = gaussian_window();
    let eps: f64 = g
        .iter()
        .enumerate()
        .map(|(k, v)| if k % 2 == 0 { *v } else { -*v })
        .sum();
    let (e2, e4) = (eps * eps, eps.powi(4));
    let (c1, c2) = (1e-4, 9e-4);
    let s = |sign: f64| {
        let (mx, my) = (0.5 + 0.2 * sign * e2, 0.45 + 0.1 * sign * e2);
        let (vx, vy, cxy) = (0.04 * (1.0 - e4), 0.01 * (1.0 - e4), 0.02 * (1.0 - e4));
        ((2.0 * mx * my + c1) * (2.0 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
    };
    let want = 0.5 * (s(1.0) + s(-1.0));
    let got = ssim(&x, &y, w, h).unwrap();
    assert!((got - want).abs() < 1e-4, "{got} vs {want}");
    assert!(ssim(&a[..100], &b[..100], 10, 10).is_err());
}

#[test]
fn tum_files_keep_the_standard_format() {
    // A reference file in the TUM benchmark's own layout reads; and groundtruth.txt written by
    // mipslam has 8 numbers per line, single spaces, no trailing separator, '#' comments.
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tum_reference.txt");
    let t = datasets_synth::sequence::read_tum_trajectory(&fixture).unwrap();
    assert_eq!(t.len(), 3);
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    let cfg = datasets_synth::SynthConfig {
        frames: 3,
        scale: 0.05,
        spp: 1,
        ..Default::default()
    };
    datasets_synth::synthesize(&cfg, &seq, false, &mut |_, _| true).unwrap();
    let text = std::fs::read_to_string(seq.join("groundtruth.txt")).unwrap();
    for line in text.lines() {
        if line.starts_with('#') {
            continue;
        }
        assert!(
            !line.ends_with(' ') && !line.contains("  ") && !line.contains('\t'),
            "{line:?}"
        );
        let v: Vec<f64> = line.split(' ').map(|s| s.parse().unwrap()).collect();
        assert_eq!(v.len(), 8);
        let qn = (v[4] * v[4] + v[5] * v[5] + v[6] * v[6] + v[7] * v[7]).sqrt();
        assert!((qn - 1.0).abs() < 1e-8);
    }
}

fn mipslam(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mipslam"))
        .env("MIPSLAM_ADAPTER", "cpu")
        .args(args)
        .output()
        .unwrap()
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// A small synthetic sequence and a run that is its ground truth, with a map back-projected
/// from its first frame.
fn sequence_and_run(root: &Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let seq = root.join("seq");
    let cfg = datasets_synth::SynthConfig {
        frames: 6,
        scale: 0.1,
        spp: 2,
        ..Default::default()
    };
    datasets_synth::synthesize(&cfg, &seq, false, &mut |_, _| true).unwrap();
    let run = root.join("run");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::copy(seq.join("traj.txt"), run.join("traj_est.txt")).unwrap();
    let s = datasets_synth::Sequence::open(&seq).unwrap();
    let f = s.frame(0).unwrap();
    let k = s.intrinsics;
    let mut g = splat::gaussians::Gaussians::default();
    let c2w = fusion::eval::to_pose(&s.frames[0].c2w.unwrap());
    splat::init::from_rgbd(
        &f.rgb,
        &f.depth,
        k.width,
        k.height,
        (k.fx, k.fy, k.cx, k.cy),
        &c2w,
        1,
        &mut g,
    );
    std::fs::write(run.join("map.ply"), splat::ply::write(&g)).unwrap();
    (seq, run)
}

#[test]
fn eval_of_the_ground_truth_gives_zero_ate_and_states_the_protocol() {
    let tmp = tempfile::tempdir().unwrap();
    let (seq, run) = sequence_and_run(tmp.path());
    let o = mipslam(&[
        "eval",
        seq.to_str().unwrap(),
        run.to_str().unwrap(),
        "--every",
        "5",
        "--scales",
        "1,0.5",
        "--spp",
        "1",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("metrics.json")).unwrap()).unwrap();
    assert!(m["ate"]["rmse"].as_f64().unwrap() < 1e-9, "{}", m["ate"]);
    assert_eq!(m["pairs"], 6);
    for key in [
        "alignment",
        "association",
        "ssim",
        "psnr",
        "aa",
        "frames_rendered",
        "software",
        "scales",
    ] {
        assert!(!m["protocol"][key].is_null(), "protocol lacks {key}");
    }
    assert_eq!(m["protocol"]["frames_rendered"], serde_json::json!([0, 5]));
    let r = &m["rendering"][0];
    assert_eq!(
        (r["width"].as_u64(), r["height"].as_u64()),
        (Some(120), Some(68))
    );
    // Frame 0 is the frame the map was made from: a close render.
    let psnr0 = r["frames"][0]["psnr"].as_f64().unwrap();
    assert!(psnr0 > 18.0, "{psnr0}");
    assert_eq!(m["rendering"][1]["width"], 60);
    for f in [
        "metrics.csv",
        "plots/trajectory_top.png",
        "plots/ate.png",
        "plots/renders_scale1.png",
    ] {
        assert!(run.join(f).is_file(), "{f}");
    }
    // A TUM trajectory file, trajectory only, Sim(3).
    let tum = tmp.path().join("est_tum.txt");
    std::fs::copy(seq.join("groundtruth.txt"), &tum).unwrap();
    let out = tmp.path().join("tum_eval");
    let o = mipslam(&[
        "eval",
        seq.to_str().unwrap(),
        tum.to_str().unwrap(),
        "--trajectory-only",
        "--align",
        "sim3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    assert!(m["ate"]["rmse"].as_f64().unwrap() < 1e-6);
    assert!((m["alignment"]["scale"].as_f64().unwrap() - 1.0).abs() < 1e-6);
    let o = mipslam(&["compare", run.to_str().unwrap(), out.to_str().unwrap()]);
    assert!(
        o.status.success() && text(&o).contains("ATE rmse"),
        "{}",
        text(&o)
    );
}

#[test]
fn eval_renders_as_the_run_was_made_unless_told_otherwise() {
    let tmp = tempfile::tempdir().unwrap();
    let (seq, run) = sequence_and_run(tmp.path());
    let protocol = |args: &[&str]| {
        let mut all = vec![
            "eval",
            seq.to_str().unwrap(),
            run.to_str().unwrap(),
            "--every",
            "10",
            "--scales",
            "0.5",
            "--spp",
            "1",
        ];
        all.extend_from_slice(args);
        let o = mipslam(&all);
        assert!(o.status.success(), "{}", text(&o));
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.join("metrics.json")).unwrap())
                .unwrap();
        (
            m["protocol"]["aa"].as_str().unwrap().to_owned(),
            m["protocol"]["depth_render"].as_str().unwrap().to_owned(),
            text(&o),
        )
    };
    // No config.json: EAA and centre depths.
    let (aa, depth, _) = protocol(&[]);
    assert_eq!(aa, "eaa");
    assert!(depth.contains("centre"), "{depth}");
    // The run's own settings, as `mipslam slam` writes them.
    std::fs::write(
        run.join("config.json"),
        r#"{"slam": {"aa": "point", "planar_depth": true}, "renderer": "gpu"}"#,
    )
    .unwrap();
    let (aa, depth, out) = protocol(&[]);
    assert_eq!(aa, "point", "{out}");
    assert!(depth.contains("planar"), "{depth}");
    assert!(!out.contains("warning"), "{out}");
    // Flags win, with a warning that the figures are not the run's.
    let (aa, depth, out) = protocol(&["--aa", "mip", "--centre-depth"]);
    assert_eq!(aa, "mip");
    assert!(depth.contains("centre"), "{depth}");
    assert!(out.contains("warning"), "{out}");
    // A config.json that is not JSON is an error naming it.
    std::fs::write(run.join("config.json"), "{ not json").unwrap();
    let o = mipslam(&[
        "eval",
        seq.to_str().unwrap(),
        run.to_str().unwrap(),
        "--scales",
        "0.5",
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("config.json"), "{}", text(&o));
}

#[test]
fn bad_input_fails_clearly_and_writes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let (seq, run) = sequence_and_run(tmp.path());
    let out = tmp.path().join("out");
    let s = seq.to_str().unwrap();
    let o_s = out.to_str().unwrap();
    // Different lengths.
    let short = tmp.path().join("short.txt");
    let text_traj = std::fs::read_to_string(run.join("traj_est.txt")).unwrap();
    std::fs::write(
        &short,
        text_traj.lines().take(4).collect::<Vec<_>>().join("\n"),
    )
    .unwrap();
    let o = mipslam(&[
        "eval",
        s,
        short.to_str().unwrap(),
        "--trajectory-only",
        "--out",
        o_s,
    ]);
    assert!(
        !o.status.success() && text(&o).contains("equal lengths"),
        "{}",
        text(&o)
    );
    // No common timestamps.
    let far = tmp.path().join("far.txt");
    std::fs::write(
        &far,
        "100.0 0 0 0 0 0 0 1\n101.0 0 0 0 0 0 0 1\n102.0 0 0 0 0 0 0 1\n",
    )
    .unwrap();
    let o = mipslam(&[
        "eval",
        s,
        far.to_str().unwrap(),
        "--trajectory-only",
        "--out",
        o_s,
    ]);
    assert!(
        !o.status.success() && text(&o).contains("no estimated timestamp"),
        "{}",
        text(&o)
    );
    // Missing map.
    std::fs::remove_file(run.join("map.ply")).unwrap();
    let o = mipslam(&["eval", s, run.to_str().unwrap(), "--out", o_s]);
    assert!(
        !o.status.success() && text(&o).contains("map.ply"),
        "{}",
        text(&o)
    );
    assert!(!out.exists(), "a failed evaluation wrote {o_s}");
    // Unreadable image.
    let bad = tmp.path().join("bad.png");
    std::fs::write(&bad, b"not a png").unwrap();
    let o = mipslam(&[
        "eval",
        "images",
        bad.to_str().unwrap(),
        seq.join("results/frame000000.png").to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && text(&o).contains("bad.png"),
        "{}",
        text(&o)
    );
    let o = mipslam(&[
        "eval",
        "images",
        seq.join("results/frame000000.png").to_str().unwrap(),
        seq.join("results/frame000001.png").to_str().unwrap(),
    ]);
    assert!(
        o.status.success() && text(&o).contains("ssim"),
        "{}",
        text(&o)
    );
}

#[test]
fn ssim_metric_and_ssim_loss_agree() {
    // The evaluation's SSIM and the training loss 1 − SSIM are one definition.
    let (w, h) = (31, 23);
    let a: Vec<[f32; 3]> = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f32, (i / w) as f32);
            [
                (0.3 * x).sin() * 0.4 + 0.5,
                (0.2 * y).cos() * 0.3 + 0.4,
                0.5,
            ]
        })
        .collect();
    let b: Vec<[f32; 3]> = a
        .iter()
        .enumerate()
        .map(|(i, p)| [p[0] * 0.9, p[1] + 0.05 * ((i % 7) as f32 / 7.0), p[2]])
        .collect();
    let metric = ssim(&a, &b, w, h).unwrap();
    let (loss, _) = splat::loss::ssim(&a, &b, w, h);
    assert!(
        (1.0 - metric - loss).abs() < 1e-12,
        "metric {metric}, loss {loss}"
    );
}

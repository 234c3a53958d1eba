//! The `mipslam` program as a user runs it: `synth --list`, a small `synth`, `synth render`,
//! and the clear, non-zero exits on bad input (unknown preset, non-positive scale or frames,
//! non-empty output without --force, malformed --c2w).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Output;

mod common;
use common::{mipslam, text};

#[test]
fn list_names_every_preset() {
    let o = mipslam(&["synth", "--list"]);
    assert!(o.status.success(), "{}", text(&o));
    for p in ["room0", "room1", "office0"] {
        assert!(text(&o).contains(p), "{}", text(&o));
    }
}

#[test]
fn synth_writes_a_dataset_and_refuses_to_overwrite() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("seq");
    let out_s = out.to_str().unwrap();
    let args = [
        "synth", "--preset", "office0", "--frames", "3", "--scale", "0.05", "--spp", "1", "--out",
        out_s,
    ];
    let o = mipslam(&args);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("3 frames 60x34"), "{}", text(&o));
    for f in [
        "traj.txt",
        "groundtruth.txt",
        "cam_params.json",
        "scene.json",
        "results/frame000002.png",
        "depth_exr/depth000002.exr",
        "radio/config.json",
        "radio/cfr.bin",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let o = mipslam(&args);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("not empty") && text(&o).contains("--force"),
        "{}",
        text(&o)
    );
    let mut forced = args.to_vec();
    forced.push("--force");
    assert!(mipslam(&forced).status.success());
}

#[test]
fn bad_input_fails_with_a_clear_message() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("x");
    let out_s = out.to_str().unwrap();
    let cases: [(&[&str], &str); 9] = [
        (
            &["synth", "--preset", "attic", "--out", out_s],
            "unknown preset `attic`",
        ),
        (&["synth", "--scale", "-0.5", "--out", out_s], "scale"),
        (&["synth", "--scale", "0", "--out", out_s], "scale"),
        (&["synth", "--frames", "0", "--out", out_s], "frame count"),
        (
            &["synth", "--radio-bs", "9,1,2", "--out", out_s],
            "--radio-bs 9,1,2: (9.000, 1.000, 2.000) is outside the room",
        ),
        (
            &["synth", "--radio-bs", "1,2", "--out", out_s],
            "--radio-bs",
        ),
        (
            &["synth", "--radio-max-order", "3", "--out", out_s],
            "--radio-max-order",
        ),
        (&["synth", "--radio-fc", "0", "--out", out_s], "--radio-fc"),
        (
            &["synth", "--no-radio", "--radio-snr-db", "3", "--out", out_s],
            "--no-radio",
        ),
    ];
    for (args, needle) in cases {
        let o = mipslam(args);
        assert!(!o.status.success(), "{args:?}");
        assert!(text(&o).contains(needle), "{args:?}: {}", text(&o));
        assert!(!Path::new(&out).exists(), "{args:?} left {out_s}");
    }
}

#[test]
fn render_writes_png_and_exr_at_any_intrinsics() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("view");
    let c2w = "0 0 1 1.0  -1 0 0 2.5  0 -1 0 1.4  0 0 0 1";
    let o = mipslam(&[
        "synth",
        "render",
        "--preset",
        "room1",
        "--c2w",
        c2w,
        "--width",
        "40",
        "--height",
        "30",
        "--fx",
        "30",
        "--fy",
        "30",
        "--spp",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let (w, h, depth) =
        datasets_synth::files::read_exr_channel(&out.join("depth.exr"), "Y").unwrap();
    assert_eq!((w, h), (40, 30));
    assert!(depth.iter().all(|d| *d > 0.0 && *d < 8.0));
    assert!(out.join("rgb.png").is_file() && out.join("rgb.exr").is_file());

    let o = mipslam(&[
        "synth",
        "render",
        "--c2w",
        "1 2 3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("16 numbers"), "{}", text(&o));
}

#[test]
fn pgo_optimises_a_g2o_file_and_reports_bad_lines() {
    let tmp = tempfile::tempdir().unwrap();
    let input = tmp.path().join("in.g2o");
    let out = tmp.path().join("out.g2o");
    // A square loop whose initial estimate is off; the edges are consistent.
    let info = "100 0 0 0 0 0 100 0 0 0 0 100 0 0 0 400 0 0 400 0 400";
    let q = "0 0 0.7071067811865476 0.7071067811865476"; // 90 degrees about z
    let mut text = String::new();
    for (i, (x, y)) in [(0.0, 0.0), (1.2, 0.1), (0.9, 1.3), (-0.2, 0.8)]
        .iter()
        .enumerate()
    {
        text += &format!("VERTEX_SE3:QUAT {i} {x} {y} 0 0 0 0 1\n");
    }
    for i in 0..4 {
        text += &format!("EDGE_SE3:QUAT {i} {} 1 0 0 {q} {info}\n", (i + 1) % 4);
    }
    std::fs::write(&input, &text).unwrap();
    let o = mipslam(&[
        "pgo",
        input.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text_of(&o));
    assert!(text_of(&o).contains("chi2"), "{}", text_of(&o));
    let result = std::fs::read_to_string(&out).unwrap();
    assert_eq!(
        result
            .lines()
            .filter(|l| l.starts_with("VERTEX_SE3:QUAT"))
            .count(),
        4
    );

    let o = mipslam(&[
        "pgo",
        input.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--spectral",
        "--tau",
        "0.01",
    ]);
    assert!(o.status.success(), "{}", text_of(&o));
    assert!(text_of(&o).contains("lambda2"), "{}", text_of(&o));

    std::fs::write(
        &input,
        text.replace("VERTEX_SE3:QUAT 2 0.9", "VERTEX_SE3:QUAT 2 zz"),
    )
    .unwrap();
    let o = mipslam(&[
        "pgo",
        input.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        text_of(&o).contains("line 3") && text_of(&o).contains("in.g2o"),
        "{}",
        text_of(&o)
    );
}

fn text_of(o: &Output) -> String {
    text(o)
}

#[test]
fn render_draws_a_ply_map() {
    let tmp = tempfile::tempdir().unwrap();
    let map = tmp.path().join("map.ply");
    let mut g = splat::gaussians::Gaussians::default();
    // Three Gaussians 2 m in front of a camera at the origin looking along +z.
    for (i, x) in [-0.3f32, 0.0, 0.3].iter().enumerate() {
        g.push(
            [*x, 0.0, 2.0],
            [-3.0; 3],
            [1.0, 0.0, 0.0, 0.0],
            2.0,
            [0.9 * (i == 0) as u8 as f32, 0.5, 0.2],
        );
    }
    std::fs::write(&map, splat::ply::write(&g)).unwrap();
    let out = tmp.path().join("view");
    let c2w = "1 0 0 0  0 1 0 0  0 0 1 0  0 0 0 1";
    let o = mipslam(&[
        "render",
        map.to_str().unwrap(),
        "--width",
        "40",
        "--height",
        "30",
        "--fx",
        "40",
        "--fy",
        "40",
        "--c2w",
        c2w,
        "--aa",
        "eaa",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let (w, h, alpha) =
        datasets_synth::files::read_exr_channel(&out.join("alpha.exr"), "Y").unwrap();
    assert_eq!((w, h), (40, 30));
    // The centre pixel sees the middle Gaussian; a corner sees nothing.
    assert!(alpha[15 * 40 + 20] > 0.5, "{}", alpha[15 * 40 + 20]);
    assert_eq!(alpha[0], 0.0);
    let (_, _, depth) =
        datasets_synth::files::read_exr_channel(&out.join("depth.exr"), "Y").unwrap();
    let d = depth[15 * 40 + 20] / alpha[15 * 40 + 20];
    assert!((d - 2.0).abs() < 1e-3, "{d}");
    // The CPU reference gives the same images to f32 precision.
    let out_cpu = tmp.path().join("view_cpu");
    let o = mipslam(&[
        "render",
        map.to_str().unwrap(),
        "--width",
        "40",
        "--height",
        "30",
        "--fx",
        "40",
        "--fy",
        "40",
        "--c2w",
        c2w,
        "--renderer",
        "cpu",
        "--out",
        out_cpu.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let (_, _, alpha_cpu) =
        datasets_synth::files::read_exr_channel(&out_cpu.join("alpha.exr"), "Y").unwrap();
    let worst = alpha
        .iter()
        .zip(&alpha_cpu)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-4, "GPU and CPU alpha differ by {worst}");
    let o = mipslam(&[
        "render",
        "nope.ply",
        "--width",
        "4",
        "--height",
        "4",
        "--fx",
        "4",
        "--fy",
        "4",
        "--c2w",
        c2w,
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && text(&o).contains("nope.ply"),
        "{}",
        text(&o)
    );
}

#[test]
fn fit_improves_psnr_and_recovers_a_perturbed_pose() {
    // The suite's small version of the fitting example: 2 views at 120x68, 3000 random Gaussians;
    // the pose refinement by Adam on the backward pass's pose gradient (Gauss–Newton, the
    // default, is tested through tracking in tests/slam.rs).
    let o = mipslam(&[
        "fit",
        "--views",
        "2",
        "--gaussians",
        "3000",
        "--iterations",
        "120",
        "--scale",
        "0.1",
        "--pose-iterations",
        "100",
        "--pose-solver",
        "adam",
        "--every",
        "40",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    let json: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    let (before, after) = (
        json["psnr_before"].as_f64().unwrap(),
        json["psnr_after"].as_f64().unwrap(),
    );
    println!("{out}");
    assert!(after > before + 6.0, "PSNR {before:.2} -> {after:.2}");
    let (t0, t1) = (
        json["pose"]["start_m"].as_f64().unwrap(),
        json["pose"]["final_m"].as_f64().unwrap(),
    );
    let (r0, r1) = (
        json["pose"]["start_deg"].as_f64().unwrap(),
        json["pose"]["final_deg"].as_f64().unwrap(),
    );
    assert!(
        t1 < 0.5 * t0 && r1 < 0.5 * r0,
        "pose {t0} m / {r0} deg -> {t1} m / {r1} deg"
    );
}

#[test]
fn radio_runs_on_a_synthetic_sequence_and_reports_bad_measurements() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("seq");
    let seq_s = seq.to_str().unwrap();
    let o = mipslam(&[
        "synth", "--preset", "room0", "--frames", "40", "--scale", "0.05", "--spp", "1", "--out",
        seq_s,
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let run = dir.path().join("run");
    let run_s = run.to_str().unwrap();
    let o = mipslam(&["radio", seq_s, "--out", run_s]);
    assert!(o.status.success(), "{}", text(&o));
    for f in [
        "radio_map.json",
        "traj_radio_tum.txt",
        "measurements.json",
        "metrics.json",
        "timings.json",
        "plots/radio_top.png",
    ] {
        assert!(run.join(f).is_file(), "{f} missing");
    }
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("metrics.json")).unwrap()).unwrap();
    let rmse = m["metrics"]["agent_rmse_after_skip"].as_f64().unwrap();
    assert!(rmse < 0.1, "agent RMSE {rmse}");
    assert!(
        m["extraction"]["orders"][0]["detection_rate"]
            .as_f64()
            .unwrap()
            > 0.99
    );
    // 40 TUM lines plus the header.
    let tum = std::fs::read_to_string(run.join("traj_radio_tum.txt")).unwrap();
    assert_eq!(tum.lines().filter(|l| !l.starts_with('#')).count(), 40);

    // The measurements it wrote feed back in; a corrupted copy fails naming file and frame.
    let meas = std::fs::read_to_string(run.join("measurements.json")).unwrap();
    let bad = dir.path().join("bad.json");
    let first = meas.find("\"distance\": ").unwrap() + "\"distance\": ".len();
    let corrupted = format!("{}-{}", &meas[..first], &meas[first..]);
    std::fs::write(&bad, corrupted).unwrap();
    let o = mipslam(&[
        "radio",
        seq_s,
        "--out",
        dir.path().join("run2").to_str().unwrap(),
        "--measurements",
        bad.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(
        t.contains("bad.json")
            && t.contains("frame 0, measurement 0")
            && t.contains("negative distance"),
        "{t}"
    );
    let o = mipslam(&[
        "radio",
        seq_s,
        "--out",
        dir.path().join("run3").to_str().unwrap(),
        "--measurements",
        run.join("measurements.json").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    // A sequence without a radio folder: the message says how to get one.
    std::fs::remove_dir_all(seq.join("radio")).unwrap();
    let o = mipslam(&[
        "radio",
        seq_s,
        "--out",
        dir.path().join("run4").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("radio/"), "{}", text(&o));
}

#[test]
fn gpu_lists_adapters_and_refuses_an_unknown_name() {
    let o = mipslam(&["gpu", "--n", "1000"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("adapter(s) on Vulkan") && text(&o).contains("--adapter cpu uses"),
        "{}",
        text(&o)
    );
    let o = mipslam(&["--adapter", "no-such-adapter", "gpu", "--n", "10"]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("no-such-adapter") && text(&o).contains("adapters found"),
        "{}",
        text(&o)
    );
}

#[test]
fn bench_raster_sweeps_the_saturation_threshold() {
    let o = mipslam(&[
        "bench",
        "raster",
        "--gaussians",
        "500",
        "--sizes",
        "48x32",
        "--modes",
        "eaa",
        "--cpu-budget",
        "0",
        "--repeat",
        "1",
        "--t-min",
        "1e-3,1e-2",
    ]);
    let out = text_of(&o);
    assert!(o.status.success(), "{out}");
    for t in ["1e-3", "1e-2"] {
        let line = out
            .lines()
            .find(|l| l.contains(&format!("t_min {t}: composite")))
            .unwrap_or_else(|| panic!("no line for t_min {t}: {out}"));
        assert!(
            line.contains("at 1e-4") && line.contains("colour change max"),
            "{line}"
        );
    }
    // A threshold outside (0, 1) is refused before any rendering.
    let o = mipslam(&["bench", "raster", "--t-min", "2"]);
    assert!(
        !o.status.success() && text_of(&o).contains("--t-min 2"),
        "{}",
        text_of(&o)
    );
    assert!(!text_of(&o).contains("entries"), "{}", text_of(&o));
}

#[test]
fn pgo_reads_files_as_public_collections_have_them() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out.g2o");
    let out_s = out.to_str().unwrap();
    let q = "0 0 0.7071067811865476 0.7071067811865476"; // 90 degrees about z
    let good = "100 0 0 0 0 0 100 0 0 0 0 100 0 0 0 400 0 0 400 0 400";
    let indefinite = "100 0 0 0 0 0 100 0 0 0 0 100 0 0 0 400 0 0 400 0 -7";
    // A square, every vertex at the identity (no initial values), one indefinite information.
    let mut text = String::new();
    for i in 0..4 {
        text += &format!("VERTEX_SE3:QUAT {i} 0 0 0 0 0 0 1\n");
    }
    for i in 0..4 {
        let info = if i == 2 { indefinite } else { good };
        text += &format!("EDGE_SE3:QUAT {i} {} 1 0 0 {q} {info}\n", (i + 1) % 4);
    }
    let input = tmp.path().join("square.g2o");
    std::fs::write(&input, &text).unwrap();
    let o = mipslam(&["pgo", input.to_str().unwrap(), "--out", out_s]);
    assert!(o.status.success(), "{}", text_of(&o));
    let t = text_of(&o);
    assert!(t.contains("lines 7") && t.contains("nearest SPD"), "{t}");
    assert!(t.contains("same pose") && t.contains("init chordal"), "{t}");
    let result = std::fs::read_to_string(&out).unwrap();
    let v2 = result
        .lines()
        .find(|l| l.starts_with("VERTEX_SE3:QUAT 2 "))
        .unwrap();
    let xy: Vec<f64> = v2
        .split_whitespace()
        .skip(2)
        .take(2)
        .map(|s| s.parse().unwrap())
        .collect();
    assert!(
        (xy[0] - 1.0).abs() < 1e-6 && (xy[1] - 1.0).abs() < 1e-6,
        "{v2}"
    );
    let o = mipslam(&["pgo", input.to_str().unwrap(), "--out", out_s, "--strict"]);
    assert!(
        !o.status.success() && text_of(&o).contains("line 7"),
        "{}",
        text_of(&o)
    );
    // SE(2), written back as SE(2).
    let se2 = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0.9 0.2 1.4\nEDGE_SE2 0 1 1 0 1.5707963267948966 100 0 0 100 0 1000\n";
    let input2 = tmp.path().join("planar.g2o");
    std::fs::write(&input2, se2).unwrap();
    let o = mipslam(&["pgo", input2.to_str().unwrap(), "--out", out_s]);
    assert!(
        o.status.success() && text_of(&o).contains("SE(2)") && text_of(&o).contains("LogMap"),
        "{}",
        text_of(&o)
    );
    let result = std::fs::read_to_string(&out).unwrap();
    assert!(
        result.starts_with("VERTEX_SE2 0 ") && result.contains("VERTEX_SE2 1 1e0 "),
        "{result}"
    );
}

#[test]
fn bad_numbers_are_refused_before_any_work() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("r");
    let out_s = out.to_str().unwrap();
    let ply = tmp.path().join("m.ply");
    std::fs::write(
        &ply,
        splat::ply::write(&{
            let mut g = splat::gaussians::Gaussians::default();
            g.push(
                [0.0, 0.0, 2.0],
                [-3.0; 3],
                [1.0, 0.0, 0.0, 0.0],
                2.0,
                [0.5; 3],
            );
            g
        }),
    )
    .unwrap();
    let ply_s = ply.to_str().unwrap();
    // A NaN in --c2w used to render an empty image.
    let nan = "1 0 0 NaN 0 1 0 0 0 0 1 0 0 0 0 1";
    let o = mipslam(&[
        "render", ply_s, "--width", "8", "--height", "8", "--fx", "8", "--fy", "8", "--c2w", nan,
        "--out", out_s,
    ]);
    assert!(
        !o.status.success() && text_of(&o).contains("entry 4") && text_of(&o).contains("finite"),
        "{}",
        text_of(&o)
    );
    let id = "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1";
    let o = mipslam(&[
        "render", ply_s, "--width", "0", "--height", "8", "--fx", "8", "--fy", "8", "--c2w", id,
        "--out", out_s,
    ]);
    assert!(
        !o.status.success() && text_of(&o).contains("positive"),
        "{}",
        text_of(&o)
    );
    assert!(!out.exists());
    // Sizes whose pixel count overflows used to panic.
    let o = mipslam(&[
        "bench",
        "raster",
        "--gaussians",
        "10",
        "--sizes",
        "70000x70000",
        "--modes",
        "point",
    ]);
    assert_eq!(
        o.status.code(),
        Some(1),
        "a clean error, not a panic: {}",
        text_of(&o)
    );
    assert!(text_of(&o).contains("70000x70000"), "{}", text_of(&o));
    // A bad --renderer used to fail only after RUN and its config.json were written.
    let seq = tmp.path().join("seq");
    common::tiny_sequence(&seq, "0.05");
    for cmd in ["slam", "fuse"] {
        let run = tmp.path().join(format!("run-{cmd}"));
        let o = mipslam(&[
            cmd,
            seq.to_str().unwrap(),
            "--out",
            run.to_str().unwrap(),
            "--renderer",
            "bogus",
        ]);
        assert!(
            !o.status.success() && text_of(&o).contains("--renderer bogus"),
            "{cmd}: {}",
            text_of(&o)
        );
        assert!(
            !run.exists(),
            "{cmd} created {} before refusing the renderer",
            run.display()
        );
    }
}

#[test]
fn no_loader_noise_without_a_runtime_dir() {
    // Headless, without XDG_RUNTIME_DIR, Mesa's device-selection layer made libwayland print
    // "error: XDG_RUNTIME_DIR is invalid or not set in the environment." at every adapter
    // enumeration, which reads as a failure on a newcomer's first run.
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_mipslam"))
        .arg("gpu")
        .env("MIPSLAM_ADAPTER", "cpu")
        .env_remove("XDG_RUNTIME_DIR")
        .env_remove("NODEVICE_SELECT")
        .output()
        .expect("run mipslam");
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("prefix sum"), "{t}");
    assert!(!t.contains("XDG_RUNTIME_DIR"), "{t}");
}

/// Runs `mipslam` under a file-size limit of `kib` KiB (RLIMIT_FSIZE, with SIGXFSZ ignored so a
/// write past it fails with EFBIG): what a full disk does to a write.
fn mipslam_on_a_full_disk(kib: u32, args: &[&str]) -> Output {
    std::process::Command::new("bash")
        .arg("-c")
        .arg(format!("trap '' XFSZ; ulimit -f {kib}; exec \"$0\" \"$@\""))
        .arg(env!("CARGO_BIN_EXE_mipslam"))
        .args(args)
        .env("MIPSLAM_ADAPTER", "cpu")
        .output()
        .expect("run mipslam under bash")
}

/// Every file under `dir` with its bytes.
fn tree(dir: &Path) -> std::collections::BTreeMap<std::path::PathBuf, Vec<u8>> {
    let mut out = std::collections::BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.clone(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn a_full_disk_gives_a_clear_error_and_leaves_nothing_half_written() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    let seq_s = seq.to_str().unwrap();
    let o = mipslam(&[
        "synth", "--preset", "room0", "--frames", "12", "--scale", "0.05", "--spp", "1", "--out",
        seq_s,
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let inputs = tree(&seq);
    let runs = tmp.path().join("runs");
    std::fs::create_dir(&runs).unwrap();
    for (name, args) in [
        (
            "synth",
            vec!["synth", "--frames", "12", "--scale", "0.05", "--spp", "1"],
        ),
        ("slam", vec!["slam", seq_s, "--quiet"]),
        ("fuse", vec!["fuse", seq_s, "--quiet"]),
    ] {
        let out = runs.join(name);
        let mut args = args.clone();
        args.extend(["--out", out.to_str().unwrap()]);
        let o = mipslam_on_a_full_disk(20, &args);
        let t = text(&o);
        assert!(!o.status.success(), "{name} succeeded on a full disk: {t}");
        assert!(t.contains("File too large"), "{name}: {t}");
        // The message names the file, once.
        assert!(t.contains(&*runs.to_string_lossy()), "{name}: {t}");
        assert_eq!(t.matches("File too large").count(), 1, "{name}: {t}");
        assert!(!t.contains("panicked"), "{name}: {t}");
        // Nothing half-written: no temporary file or partial folder is left.
        let left: Vec<_> = tree(&runs)
            .into_keys()
            .filter(|p| {
                let s = p.to_string_lossy();
                s.contains(".tmp-") || s.contains(".partial")
            })
            .collect();
        assert!(left.is_empty(), "{name} left {left:?}");
        assert!(!runs.join(".seq.partial").exists());
    }
    assert!(tree(&seq) == inputs, "an input file changed");
}

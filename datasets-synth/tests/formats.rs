//! The dataset writer and readers: a small synthetic sequence is written, read back and compared
//! with what was rendered; traj.txt and groundtruth.txt must agree; PNG and EXR depth must agree
//! to the PNG quantisation; two runs must give the same bytes; bad input must give an error that
//! names the thing and leave nothing half-written behind.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use datasets_synth::camera::{Intrinsics, rotation_angle_between, translation};
use datasets_synth::dataset::{SynthConfig, SynthError, synthesize};
use datasets_synth::render::{RenderOptions, linear_to_srgb, render, to_srgb8};
use datasets_synth::sequence::{Layout, Sequence, read_traj, read_tum_trajectory};
use datasets_synth::{Scene, trajectory};
use std::path::{Path, PathBuf};

fn small() -> SynthConfig {
    SynthConfig {
        preset: "room0".into(),
        frames: 6,
        scale: 0.1,
        seed: 3,
        spp: 2,
        fps: 30.0,
        radio: Some(Default::default()),
        revisit: false,
        closed: false,
        degrade: Vec::new(),
    }
}

fn write(cfg: &SynthConfig, out: &Path) -> Result<(), SynthError> {
    synthesize(cfg, out, false, &mut |_, _| true).map(|_| ())
}

/// A 2-frame sequence of `small()` in `root/room0`.
fn two_frames(root: &Path) -> PathBuf {
    let seq_dir = root.join("room0");
    let cfg = SynthConfig {
        frames: 2,
        ..small()
    };
    write(&cfg, &seq_dir).unwrap();
    seq_dir
}

fn all_files(root: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_owned()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(root).unwrap().to_owned());
            }
        }
    }
    out.sort();
    out
}

#[test]
fn written_sequence_reads_back_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("seq");
    let cfg = small();
    write(&cfg, &out).unwrap();

    let seq = Sequence::open(&out).unwrap();
    assert_eq!(seq.layout, Layout::Synthetic);
    assert_eq!(seq.len(), cfg.frames);
    let k = Intrinsics::replica_scaled(cfg.scale);
    assert_eq!(seq.intrinsics, k);
    assert_eq!((k.width, k.height), (120, 68));
    assert_eq!(seq.depth_scale, 6553.5);

    // Poses: exactly the generator's.
    let scene = Scene::preset(&cfg.preset, cfg.seed).unwrap();
    assert_eq!(seq.scene().unwrap().unwrap(), scene);
    let poses = trajectory::generate(&scene, cfg.frames, cfg.seed, &Default::default()).unwrap();
    for (f, p) in seq.frames.iter().zip(&poses) {
        let got = f.c2w.unwrap();
        assert!(got.abs_diff_eq(*p, 1e-12), "frame {}", f.index);
    }

    // Images: the renderer's output, up to 8-bit sRGB (colour) and float32 (EXR depth).
    let opts = RenderOptions {
        spp: cfg.spp,
        seed: cfg.seed,
        jitter: true,
    };
    for i in [0, cfg.frames - 1] {
        let view = render(&scene, &k, &poses[i], &opts);
        let frame = seq.frame(i).unwrap();
        for (a, b) in view.rgb.iter().zip(&frame.rgb) {
            for c in 0..3 {
                let code = (linear_to_srgb(b[c]) * 255.0).round() as u8;
                assert_eq!(to_srgb8(a[c]), code);
            }
        }
        let exr = seq.depth_exr(i).unwrap().unwrap();
        assert_eq!(exr, view.depth, "EXR depth of frame {i}");
        // PNG depth agrees with EXR depth to the quantisation step (1 / 6553.5 m).
        let half_step = 0.5 / 6553.5 + 1e-6;
        for (p, e) in frame.depth.iter().zip(&exr) {
            assert!((p - e).abs() <= half_step, "png {p} vs exr {e}");
            assert!(*e > 0.0);
        }
    }
}

#[test]
fn traj_and_groundtruth_describe_the_same_poses() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("seq");
    let cfg = small();
    write(&cfg, &out).unwrap();
    let traj = read_traj(&out.join("traj.txt")).unwrap();
    let tum = read_tum_trajectory(&out.join("groundtruth.txt")).unwrap();
    assert_eq!(traj.len(), cfg.frames);
    assert_eq!(tum.len(), cfg.frames);
    for (i, (a, (t, b))) in traj.iter().zip(&tum).enumerate() {
        assert!((t - i as f64 / cfg.fps).abs() < 1e-6);
        assert!(
            (translation(a) - translation(b)).length() < 2e-9,
            "frame {i}"
        );
        assert!(rotation_angle_between(a, b) < 1e-7, "frame {i}");
    }
}

#[test]
fn same_command_twice_gives_identical_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let cfg = SynthConfig {
        frames: 3,
        ..small()
    };
    write(&cfg, &a).unwrap();
    write(&cfg, &b).unwrap();
    let files = all_files(&a);
    assert_eq!(files, all_files(&b));
    // 4 sequence files, 3 per frame, 6 in radio/.
    assert_eq!(files.len(), 4 + 3 * 3 + 6, "{files:?}");
    for f in &files {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{}",
            f.display()
        );
    }
    // A different seed gives a different sequence.
    let c = tmp.path().join("c");
    write(&SynthConfig { seed: 4, ..cfg }, &c).unwrap();
    assert_ne!(
        std::fs::read(a.join("traj.txt")).unwrap(),
        std::fs::read(c.join("traj.txt")).unwrap()
    );
}

#[test]
fn bad_configuration_is_refused_before_anything_is_written() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("seq");
    let cases = [
        (
            SynthConfig {
                preset: "kitchen".into(),
                ..small()
            },
            "unknown preset `kitchen`",
        ),
        (
            SynthConfig {
                scale: 0.0,
                ..small()
            },
            "scale",
        ),
        (
            SynthConfig {
                scale: -1.0,
                ..small()
            },
            "scale",
        ),
        (
            SynthConfig {
                frames: 0,
                ..small()
            },
            "frame count",
        ),
        (SynthConfig { spp: 0, ..small() }, "samples per axis"),
    ];
    for (cfg, needle) in cases {
        let e = write(&cfg, &out).unwrap_err().to_string();
        assert!(e.contains(needle), "{e}");
        assert!(!out.exists());
    }
    assert!(all_files(tmp.path()).is_empty());
}

#[test]
fn non_empty_output_needs_force_and_cancel_leaves_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("seq");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("keep.txt"), "mine").unwrap();
    let e = write(&small(), &out).unwrap_err().to_string();
    assert!(e.contains("not empty") && e.contains("seq"), "{e}");
    assert_eq!(
        std::fs::read_to_string(out.join("keep.txt")).unwrap(),
        "mine"
    );

    // Cancelling half-way (as an interrupted run would) leaves the old contents and no partial
    // directory.
    let r = synthesize(&small(), &out, true, &mut |done, _| done < 3);
    assert!(matches!(r, Err(SynthError::Cancelled(3))), "{r:?}");
    assert_eq!(all_files(tmp.path()), vec![PathBuf::from("seq/keep.txt")]);

    // With force the old dataset is replaced whole.
    synthesize(&small(), &out, true, &mut |_, _| true).unwrap();
    assert!(!out.join("keep.txt").exists());
    assert_eq!(Sequence::open(&out).unwrap().len(), small().frames);
    let stray: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(stray.len(), 1, "{stray:?}");
}

#[test]
fn truncated_traj_and_missing_frames_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("seq");
    write(&small(), &out).unwrap();
    let traj = out.join("traj.txt");
    let text = std::fs::read_to_string(&traj).unwrap();

    // Last line cut in the middle.
    let cut = &text[..text.len() - 200];
    std::fs::write(&traj, cut).unwrap();
    let e = Sequence::open(&out).unwrap_err().to_string();
    assert!(
        e.contains("traj.txt") && e.contains("line 6") && e.contains("expected 16 numbers"),
        "{e}"
    );

    // Last line missing altogether.
    let lines: Vec<&str> = text.lines().collect();
    std::fs::write(&traj, lines[..5].join("\n")).unwrap();
    let e = Sequence::open(&out).unwrap_err().to_string();
    assert!(
        e.contains("traj.txt") && e.contains("5 poses") && e.contains("6 colour frames"),
        "{e}"
    );

    // Frame 2's depth removed.
    std::fs::write(&traj, &text).unwrap();
    std::fs::remove_file(out.join("results/depth000002.png")).unwrap();
    let e = Sequence::open(&out).unwrap_err().to_string();
    assert!(
        e.contains("frame 2 depth") && e.contains("depth000002.png"),
        "{e}"
    );

    // A non-rotation in traj.txt.
    let first = text.split_whitespace().next().unwrap();
    let bad = text.replacen(first, "5.0", 1);
    std::fs::write(&traj, bad).unwrap();
    std::fs::copy(
        out.join("results/depth000001.png"),
        out.join("results/depth000002.png"),
    )
    .unwrap();
    let e = Sequence::open(&out).unwrap_err().to_string();
    assert!(e.contains("traj.txt") && e.contains("line 1"), "{e}");
}

#[test]
fn replica_layout_with_parent_cam_params_loads() {
    // NICE-SLAM's Replica: <root>/cam_params.json with a "camera" block, <root>/room0/results.
    let tmp = tempfile::tempdir().unwrap();
    let seq_dir = two_frames(tmp.path());
    std::fs::remove_file(seq_dir.join("cam_params.json")).unwrap();
    std::fs::remove_dir_all(seq_dir.join("depth_exr")).unwrap();
    std::fs::write(
        tmp.path().join("cam_params.json"),
        r#"{"camera": {"w": 120, "h": 68, "fx": 60.0, "fy": 60.0, "cx": 59.5, "cy": 33.5, "scale": 6553.5}}"#,
    )
    .unwrap();
    let seq = Sequence::open(&seq_dir).unwrap();
    assert_eq!(seq.layout, Layout::Replica);
    assert_eq!(seq.intrinsics, Intrinsics::replica_scaled(0.1));
    assert!(seq.intrinsics_source.ends_with("cam_params.json"));
    assert_eq!(seq.frame(1).unwrap().width, 120);
    assert!(seq.depth_exr(0).unwrap().is_none());
}

#[test]
fn flat_cam_params_without_our_extra_fields_read_with_defaults() {
    // A Replica folder whose cam_params.json has only the intrinsics: depth scale 6553.5
    // (Replica's), frame rate unknown.
    let tmp = tempfile::tempdir().unwrap();
    let seq_dir = two_frames(tmp.path());
    std::fs::write(
        seq_dir.join("cam_params.json"),
        r#"{"w": 120, "h": 68, "fx": 60.0, "fy": 60.0, "cx": 59.5, "cy": 33.5}"#,
    )
    .unwrap();
    let seq = Sequence::open(&seq_dir).unwrap();
    assert_eq!(seq.intrinsics, Intrinsics::replica_scaled(0.1));
    assert_eq!(seq.depth_scale, 6553.5);
    assert_eq!(seq.fps, None);
    assert_eq!(seq.frame(1).unwrap().width, 120);
}

/// A 4×2 scanline EXR written byte by byte from the OpenEXR file layout (magic, version 2,
/// the required header attributes, one offset per line, uncompressed line chunks), with R at
/// full resolution (8 samples) and G subsampled 2×2 (2 samples: only line 0 holds any, 2
/// per line). The exr crate cannot write subsampled channels, hence the hand-made file.
fn subsampled_exr() -> Vec<u8> {
    fn attr(out: &mut Vec<u8>, name: &str, kind: &str, value: &[u8]) {
        out.extend_from_slice(name.as_bytes());
        out.push(0);
        out.extend_from_slice(kind.as_bytes());
        out.push(0);
        out.extend_from_slice(&(value.len() as i32).to_le_bytes());
        out.extend_from_slice(value);
    }
    let i32s = |v: &[i32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let mut out = vec![0x76, 0x2f, 0x31, 0x01, 2, 0, 0, 0];
    // chlist, channels in alphabetical order: name, pixel type 2 (FLOAT), pLinear and three
    // reserved bytes, x and y sampling; a null byte ends the list.
    let mut ch = Vec::new();
    for (name, sampling) in [("G", 2i32), ("R", 1)] {
        ch.extend_from_slice(name.as_bytes());
        ch.push(0);
        ch.extend_from_slice(&2i32.to_le_bytes());
        ch.extend_from_slice(&[0, 0, 0, 0]);
        ch.extend_from_slice(&i32s(&[sampling, sampling]));
    }
    ch.push(0);
    attr(&mut out, "channels", "chlist", &ch);
    attr(&mut out, "compression", "compression", &[0]);
    attr(&mut out, "dataWindow", "box2i", &i32s(&[0, 0, 3, 1]));
    attr(&mut out, "displayWindow", "box2i", &i32s(&[0, 0, 3, 1]));
    attr(&mut out, "lineOrder", "lineOrder", &[0]);
    attr(&mut out, "pixelAspectRatio", "float", &1f32.to_le_bytes());
    attr(&mut out, "screenWindowCenter", "v2f", &[0; 8]);
    attr(&mut out, "screenWindowWidth", "float", &1f32.to_le_bytes());
    out.push(0);
    let floats = |n: usize, v: f32| (0..n).flat_map(|_| v.to_le_bytes()).collect::<Vec<u8>>();
    // Line 0: G's 2 samples then R's 4; line 1: R's 4 only.
    let lines = [[floats(2, 0.25), floats(4, 0.5)].concat(), floats(4, 0.5)];
    let table_end = out.len() + 8 * lines.len();
    let mut offset = table_end;
    for l in &lines {
        out.extend_from_slice(&(offset as u64).to_le_bytes());
        offset += 8 + l.len();
    }
    for (y, l) in lines.iter().enumerate() {
        out.extend_from_slice(&(y as i32).to_le_bytes());
        out.extend_from_slice(&(l.len() as i32).to_le_bytes());
        out.extend_from_slice(l);
    }
    out
}

#[test]
fn a_subsampled_exr_channel_is_refused_by_name() {
    // A reader that indexes G by pixel would run off its end. exr 1.73 refuses subsampled
    // channels when reading (the error names the file); `read_exr_channel` also checks that
    // a channel holds one sample per pixel, should a later exr read them.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sub.exr");
    std::fs::write(&path, subsampled_exr()).unwrap();
    let err = datasets_synth::files::read_exr_channel(&path, "G").unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("sub.exr"), "{msg}");
}

#[test]
fn an_exr_whose_data_window_claims_billions_of_pixels_is_refused_at_once() {
    // `mipslam bench fuzz` found a 500-byte EXR whose data window has min and max swapped
    // (x from 536870912 down to 7): the exr crate takes it as 536870906 × 6 pixels and the
    // decoder spent 2–4 s allocating before it found the data missing. The header is now
    // checked first.
    let y = [0.5f32; 48];
    let mut bytes = datasets_synth::files::encode_exr(8, 6, &[("Y", &y)]).unwrap();
    let key = b"dataWindow\0box2i\0";
    let at = bytes
        .windows(key.len())
        .position(|w| w == key)
        .expect("a dataWindow attribute")
        + key.len()
        + 4;
    bytes[at..at + 4].copy_from_slice(&536_870_912i32.to_le_bytes());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("huge.exr");
    std::fs::write(&path, &bytes).unwrap();
    let t = std::time::Instant::now();
    let err = datasets_synth::files::read_exr_channel(&path, "Y").unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("huge.exr") && msg.contains("data window"),
        "{msg}"
    );
    assert!(t.elapsed().as_secs_f64() < 0.5, "{:?}", t.elapsed());
}

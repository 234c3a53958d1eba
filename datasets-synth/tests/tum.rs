//! Loads the hand-written TUM RGB-D fixture (`tests/fixtures/rgbd_dataset_freiburg1_mini`) and
//! checks the association at 0.08 s (TUM's greedy closest-first rule), the interpolated ground
//! truth, the freiburg1 intrinsics and the depth scale 5000.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use datasets_synth::sequence::{Layout, Sequence, associate};
use std::path::Path;

fn copy_fixture(dst: &Path) {
    let src =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/rgbd_dataset_freiburg1_mini");
    std::fs::create_dir_all(dst.join("rgb")).unwrap();
    std::fs::create_dir_all(dst.join("depth")).unwrap();
    for f in ["rgb.txt", "depth.txt", "groundtruth.txt"] {
        std::fs::copy(src.join(f), dst.join(f)).unwrap();
    }
    // Images at the listed paths: colour mid-grey, depth 5000 (= 1 m at TUM's scale) + index.
    for (list, is_depth) in [("rgb.txt", false), ("depth.txt", true)] {
        let text = std::fs::read_to_string(dst.join(list)).unwrap();
        for (k, line) in text.lines().filter(|l| !l.starts_with('#')).enumerate() {
            let file = line.split_whitespace().nth(1).unwrap();
            if is_depth {
                let img = image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(
                    640,
                    480,
                    image::Luma([5000 + k as u16]),
                );
                img.save(dst.join(file)).unwrap();
            } else {
                let img = image::RgbImage::from_pixel(640, 480, image::Rgb([128, 128, 128]));
                img.save(dst.join(file)).unwrap();
            }
        }
    }
}

#[test]
fn fixture_loads_with_the_right_association() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("rgbd_dataset_freiburg1_mini");
    copy_fixture(&root);
    let seq = Sequence::open(&root).unwrap();
    assert_eq!(seq.layout, Layout::Tum);
    assert_eq!(seq.depth_scale, 5000.0);
    assert_eq!((seq.intrinsics.fx, seq.intrinsics.cy), (517.3, 255.3));
    assert!(seq.intrinsics_source.contains("freiburg1"));

    // Closest pairs first: colour 2 takes depth 1, because depth 2 went to colour 1 (0.01552 s)
    // before colour 2's own 0.01647 s candidate; colour 5 has no partner within 0.08 s.
    let pairs: Vec<(String, String)> = seq
        .frames
        .iter()
        .map(|f| {
            let name = |p: &Path| p.file_stem().unwrap().to_string_lossy().into_owned();
            (name(&f.rgb), name(&f.depth))
        })
        .collect();
    let expect = [
        ("1305031102.175304", "1305031102.160407"),
        ("1305031102.211214", "1305031102.226738"),
        ("1305031102.243211", "1305031102.194330"),
        ("1305031102.275326", "1305031102.262886"),
        ("1305031102.311267", "1305031102.295279"),
    ];
    let expect: Vec<(String, String)> = expect
        .iter()
        .map(|(a, b)| (a.to_string(), b.to_string()))
        .collect();
    assert_eq!(pairs, expect);

    // Ground truth interpolated at the colour timestamp: tx = 1 + (t - .17) m/s.
    for f in &seq.frames {
        let p = f.c2w.unwrap();
        let want = 1.0 + (f.timestamp - 1305031102.17);
        assert!(
            (p.w_axis.x - want).abs() < 1e-5,
            "t {}: {} vs {want}",
            f.timestamp,
            p.w_axis.x
        );
        assert!((p.w_axis.z - 1.5).abs() < 1e-9);
    }

    // Depth: 5000 + k over 5000 metres, k the depth's line index.
    let d = seq.frame(2).unwrap().depth;
    assert!((d[0] - 5001.0 / 5000.0).abs() < 1e-6, "{}", d[0]);
}

#[test]
fn missing_tum_image_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("rgbd_dataset_freiburg1_mini");
    copy_fixture(&root);
    std::fs::remove_file(root.join("depth/1305031102.262886.png")).unwrap();
    let e = Sequence::open(&root).unwrap_err().to_string();
    assert!(
        e.contains("frame 3 depth") && e.contains("1305031102.262886.png"),
        "{e}"
    );
}

#[test]
fn associate_is_one_to_one_and_respects_the_tolerance() {
    let a = [0.0, 0.03, 0.06, 1.0];
    let b = [0.01, 0.02, 0.5];
    let pairs = associate(&a, &b, 0.08);
    assert_eq!(pairs, vec![(0, 0), (1, 1)]);
    assert!(associate(&a, &[], 0.08).is_empty());
}

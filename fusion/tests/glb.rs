//! The .glb map (KHR_gaussian_splatting): the writer's round trip through our reader and the
//! WGSL rasterizer, a file written by hand from the extension's text (normalized-integer
//! rotations and opacities, a second primitive under a translated node, a y-up scene without
//! mipslam's metadata), broken files, and the Khronos glTF-Validator on an export.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use fusion::glb::write::{KeyframeCamera, MapScene, Marker, MarkerKind, Polyline, Wall};
use fusion::glb::{SourceFrame, read, write};
use glam::DMat4;
use splat::gaussians::Gaussians;
use splat::raster::{AntiAliasing, Camera, RasterParams};

mod common;
use common::{mipslam, random_map, text, web_dir};

/// The test camera's intrinsics.
const K: datasets_synth::camera::Intrinsics = datasets_synth::camera::Intrinsics {
    width: 64,
    height: 48,
    fx: 60.0,
    fy: 60.0,
    cx: 31.5,
    cy: 23.5,
};

fn scene_of(g: Gaussians, frame: SourceFrame) -> MapScene {
    let k = K;
    MapScene {
        gaussians: g,
        frame,
        polylines: vec![Polyline {
            name: "trajectory/estimate".into(),
            points: vec![[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.05, 0.0]],
            color: [1.0, 0.8, 0.1, 1.0],
        }],
        cameras: vec![KeyframeCamera {
            name: "keyframe/000000".into(),
            frame: 0,
            c2w: DMat4::IDENTITY,
            intrinsics: k,
        }],
        markers: vec![
            Marker {
                name: "base-station/0".into(),
                kind: MarkerKind::BaseStation,
                position: [0.5, 0.5, 2.0],
                extras: serde_json::json!({ "index": 0 }),
            },
            Marker {
                name: "virtual-anchor/1".into(),
                kind: MarkerKind::VirtualAnchor,
                position: [0.5, -0.5, 2.0],
                extras: serde_json::json!({ "existence": 0.97 }),
            },
        ],
        walls: vec![Wall {
            name: "wall/0".into(),
            corners: [
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 0.0, 1.0],
                [0.0, 0.0, 1.0],
            ],
            extras: serde_json::json!({ "normal": [0.0, 1.0, 0.0] }),
        }],
        extras: serde_json::Map::new(),
    }
}

fn camera() -> Camera {
    fusion::eval::camera_at(&K, &splat::lie::Pose::identity())
}

#[test]
fn round_trip_renders_the_same_as_the_ply() {
    let g = random_map(400, 7);
    let ply = splat::ply::read(&splat::ply::write(&g)).unwrap();
    for frame in [SourceFrame::FirstCamera, SourceFrame::ZUpWorld] {
        let bytes = write::write(&scene_of(g.clone(), frame)).unwrap();
        let back = read::read(&bytes).unwrap();
        assert_eq!(back.len(), g.len());
        // Means go through f32 unchanged: the root node's matrix is undone exactly.
        assert_eq!(back.means, g.means, "{frame:?}");
        for i in 0..g.len() {
            let q = g.rotations[i];
            let n = q.iter().map(|x| x * x).sum::<f32>().sqrt();
            for c in 0..4 {
                assert!((back.rotations[i][c] - q[c] / n).abs() < 1e-6);
            }
            for c in 0..3 {
                assert!((back.log_scales[i][c] - g.log_scales[i][c]).abs() < 1e-5);
            }
            assert!((back.opacity_logits[i] - g.opacity_logits[i]).abs() < 1e-4);
        }
        assert_eq!(back.sh, g.sh);
        let ctx = splat::gpu::GpuContext::new(splat::gpu::AdapterPreference::Cpu).expect(
            "the WGSL rasterizer needs a Vulkan adapter: apt-get install mesa-vulkan-drivers",
        );
        let r = splat::raster::gpu::GpuRasterizer::new(&ctx);
        for aa in [AntiAliasing::Eaa, AntiAliasing::Point] {
            let params = RasterParams {
                aa,
                ..Default::default()
            };
            let a = r.render(&ctx, &ply, &camera(), &params).unwrap();
            let b = r.render(&ctx, &back, &camera(), &params).unwrap();
            let diff = a
                .rgb
                .iter()
                .flatten()
                .zip(b.rgb.iter().flatten())
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max);
            let lit = a.alpha.iter().filter(|&&x| x > 0.1).count();
            assert!(
                lit > 500,
                "the test map must cover the image ({lit} pixels)"
            );
            assert!(diff <= 1e-5, "{frame:?} {aa:?}: max |ply − glb| = {diff}");
        }
    }
}

/// The JSON of the hand-written file, from the extension's README: two splat primitives,
/// rotations as normalized i16, opacities as normalized u8, scales as float; the second
/// primitive's node is translated by (1, 2, 3) (glTF's frame, y up).
const FIXTURE_JSON: &str = r#"{
  "asset": {"version": "2.0", "generator": "hand-written from the KHR_gaussian_splatting README"},
  "extensionsUsed": ["KHR_gaussian_splatting"],
  "scene": 0,
  "scenes": [{"nodes": [0, 1]}],
  "nodes": [{"mesh": 0}, {"mesh": 1, "translation": [1.0, 2.0, 3.0]}],
  "meshes": [
    {"primitives": [{"mode": 0,
      "attributes": {"POSITION": 0, "KHR_gaussian_splatting:ROTATION": 1,
        "KHR_gaussian_splatting:SCALE": 2, "KHR_gaussian_splatting:OPACITY": 3,
        "KHR_gaussian_splatting:SH_DEGREE_0_COEF_0": 4},
      "extensions": {"KHR_gaussian_splatting": {"kernel": "ellipse", "colorSpace": "lin_rec709_display"}}}]},
    {"primitives": [{"mode": 0,
      "attributes": {"POSITION": 5, "KHR_gaussian_splatting:ROTATION": 6,
        "KHR_gaussian_splatting:SCALE": 7, "KHR_gaussian_splatting:OPACITY": 8,
        "KHR_gaussian_splatting:SH_DEGREE_0_COEF_0": 9},
      "extensions": {"KHR_gaussian_splatting": {"kernel": "ellipse", "colorSpace": "lin_rec709_display"}}}]}
  ],
  "buffers": [{"byteLength": 160}],
  "bufferViews": [
    {"buffer": 0, "byteOffset": 0, "byteLength": 24},
    {"buffer": 0, "byteOffset": 24, "byteLength": 16},
    {"buffer": 0, "byteOffset": 40, "byteLength": 24},
    {"buffer": 0, "byteOffset": 64, "byteLength": 4},
    {"buffer": 0, "byteOffset": 68, "byteLength": 24},
    {"buffer": 0, "byteOffset": 92, "byteLength": 12},
    {"buffer": 0, "byteOffset": 104, "byteLength": 16},
    {"buffer": 0, "byteOffset": 120, "byteLength": 12},
    {"buffer": 0, "byteOffset": 132, "byteLength": 4},
    {"buffer": 0, "byteOffset": 136, "byteLength": 12}
  ],
  "accessors": [
    {"bufferView": 0, "componentType": 5126, "count": 2, "type": "VEC3", "min": [0, 0, 0], "max": [1, 2, 3]},
    {"bufferView": 1, "componentType": 5122, "normalized": true, "count": 2, "type": "VEC4"},
    {"bufferView": 2, "componentType": 5126, "count": 2, "type": "VEC3"},
    {"bufferView": 3, "componentType": 5121, "normalized": true, "count": 2, "type": "SCALAR"},
    {"bufferView": 4, "componentType": 5126, "count": 2, "type": "VEC3"},
    {"bufferView": 5, "componentType": 5126, "count": 1, "type": "VEC3", "min": [0, 0, 0], "max": [0, 0, 0]},
    {"bufferView": 6, "componentType": 5126, "count": 1, "type": "VEC4"},
    {"bufferView": 7, "componentType": 5126, "count": 1, "type": "VEC3"},
    {"bufferView": 8, "componentType": 5126, "count": 1, "type": "SCALAR"},
    {"bufferView": 9, "componentType": 5126, "count": 1, "type": "VEC3"}
  ]
}"#;

fn fixture_bin() -> Vec<u8> {
    let mut b = Vec::new();
    let f = |b: &mut Vec<u8>, v: &[f32]| v.iter().for_each(|x| b.extend(x.to_le_bytes()));
    f(&mut b, &[0.0, 0.0, 0.0, 1.0, 2.0, 3.0]); // positions
    // Rotations x y z w as normalized i16: identity, and 90° about glTF's y.
    for q in [[0i16, 0, 0, 32767], [0, 23170, 0, 23170]] {
        q.iter().for_each(|x| b.extend(x.to_le_bytes()));
    }
    f(&mut b, &[0.1, 0.2, 0.3, 0.05, 0.05, 0.05]); // scales
    b.extend([255u8, 51, 0, 0]); // opacities 1.0 and 0.2 (+2 padding bytes)
    f(&mut b, &[0.0, 0.0, 0.0, 1.0, -1.0, 0.5]); // SH degree 0
    f(&mut b, &[0.0, 0.0, 0.0]); // second primitive: position
    f(&mut b, &[0.0, 0.0, 0.0, 1.0]);
    f(&mut b, &[0.02, 0.02, 0.02]);
    f(&mut b, &[0.5]);
    f(&mut b, &[0.2, 0.2, 0.2]);
    assert_eq!(b.len(), 148);
    b.resize(160, 0);
    b
}

/// A GLB container around `json` and `bin`, assembled by hand (spec §4.4).
fn glb(json: &str, bin: &[u8]) -> Vec<u8> {
    let mut j = json.as_bytes().to_vec();
    while !j.len().is_multiple_of(4) {
        j.push(b' ');
    }
    let total = 12 + 8 + j.len() + 8 + bin.len();
    let mut out = Vec::new();
    out.extend(b"glTF");
    out.extend(2u32.to_le_bytes());
    out.extend((total as u32).to_le_bytes());
    out.extend((j.len() as u32).to_le_bytes());
    out.extend(b"JSON");
    out.extend(&j);
    out.extend((bin.len() as u32).to_le_bytes());
    out.extend(b"BIN\0");
    out.extend(bin);
    out
}

#[test]
fn reads_a_hand_written_file_with_normalized_integers_and_two_primitives() {
    let g = read::read(&glb(FIXTURE_JSON, &fixture_bin())).unwrap();
    assert_eq!(g.len(), 3);
    // glTF y-up → z-up: (x, y, z) ↦ (x, −z, y).
    let expect_means = [[0.0, 0.0, 0.0], [1.0, -3.0, 2.0], [1.0, -3.0, 2.0]];
    for (m, e) in g.means.iter().zip(expect_means) {
        for c in 0..3 {
            assert!((f64::from(m[c]) - e[c]).abs() < 1e-6, "{m:?} vs {e:?}");
        }
    }
    // Identity in glTF becomes the frame change itself: +90° about x (w x y z).
    let h = std::f32::consts::FRAC_1_SQRT_2;
    let r0 = g.rotations[0];
    assert!(
        (r0[0].abs() - h).abs() < 1e-4 && (r0[1].abs() - h).abs() < 1e-4,
        "{r0:?}"
    );
    assert!(r0[2].abs() < 1e-6 && r0[3].abs() < 1e-6);
    // Scales: linear in the file, logs here.
    assert!((g.log_scales[0][1] - 0.2f32.ln()).abs() < 1e-6);
    // u8 normalized: 255 → 1 (clamped below 1 for a finite logit), 51 → 0.2.
    let op = |l: f32| 1.0 / (1.0 + (-l).exp());
    assert!(op(g.opacity_logits[0]) > 0.999_99);
    assert!((op(g.opacity_logits[1]) - 0.2).abs() < 1e-6);
    assert!((op(g.opacity_logits[2]) - 0.5).abs() < 1e-6);
    // The colour of SH (1, −1, 0.5): 0.5 + C0 · c.
    let c = g.color(1);
    assert!((c[0] - (0.5 + splat::gaussians::SH_C0)).abs() < 1e-6);
    assert!((c[1] - (0.5 - splat::gaussians::SH_C0)).abs() < 1e-6);
}

#[test]
fn broken_files_give_clear_errors() {
    let good = glb(FIXTURE_JSON, &fixture_bin());
    // Every truncation: an error, never a panic.
    for len in 0..good.len() {
        assert!(read::read(&good[..len]).is_err(), "truncated at {len}");
    }
    let e = read::read(&good[..good.len() - 20])
        .unwrap_err()
        .to_string();
    assert!(e.contains("truncated"), "{e}");
    // A header length beyond the file.
    let mut long = good.clone();
    long[8..12].copy_from_slice(&(good.len() as u32 + 100).to_le_bytes());
    assert!(
        read::read(&long)
            .unwrap_err()
            .to_string()
            .contains("truncated")
    );
    // Without the extension: a point cloud, not a Gaussian map.
    let plain = FIXTURE_JSON.replace(
        r#""extensions": {"KHR_gaussian_splatting": {"kernel": "ellipse", "colorSpace": "lin_rec709_display"}}"#,
        r#""extras": {}"#,
    );
    let e = read::read(&glb(&plain, &fixture_bin()))
        .unwrap_err()
        .to_string();
    assert!(e.contains("KHR_gaussian_splatting"), "{e}");
    // An accessor past its view, a wrong component type, a missing degree-0 attribute.
    let past = FIXTURE_JSON.replace(
        r#"{"bufferView": 2, "componentType": 5126, "count": 2"#,
        r#"{"bufferView": 2, "componentType": 5126, "count": 3"#,
    );
    let e = read::read(&glb(&past, &fixture_bin()))
        .unwrap_err()
        .to_string();
    assert!(e.contains("needs 36 bytes"), "{e}");
    let wrong = FIXTURE_JSON.replace(
        r#""componentType": 5122, "normalized": true"#,
        r#""componentType": 5125, "normalized": true"#,
    );
    let e = read::read(&glb(&wrong, &fixture_bin()))
        .unwrap_err()
        .to_string();
    assert!(e.contains("componentType 5125"), "{e}");
    let nosh = FIXTURE_JSON.replacen(
        r#""KHR_gaussian_splatting:SH_DEGREE_0_COEF_0": 4"#,
        r#""_SH_DEGREE_0_COEF_0": 4"#,
        1,
    );
    let e = read::read(&glb(&nosh, &fixture_bin()))
        .unwrap_err()
        .to_string();
    assert!(e.contains("SH_DEGREE_0_COEF_0"), "{e}");
    // The writer refuses NaN and empty maps.
    let mut g = random_map(10, 3);
    g.means[4][1] = f32::NAN;
    let e = write::write(&scene_of(g, SourceFrame::ZUpWorld))
        .unwrap_err()
        .to_string();
    assert!(e.contains("Gaussian 4") && e.contains("mean"), "{e}");
    let e = write::write(&scene_of(Gaussians::default(), SourceFrame::ZUpWorld)).unwrap_err();
    assert!(e.to_string().contains("no Gaussians"));
}

/// A run directory with a random map and two keyframes at the identity and 0.1 m to the right.
fn write_run(dir: &std::path::Path, g: &Gaussians) {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join("map.ply"), splat::ply::write(g)).unwrap();
    std::fs::write(
        dir.join("traj_est_tum.txt"),
        "# t tx ty tz qx qy qz qw\n0.0 0 0 0 0 0 0 1\n0.1 0.1 0 0 0 0 0 1\n",
    )
    .unwrap();
    std::fs::write(dir.join("keyframes.txt"), "0\n1\n").unwrap();
}

#[test]
fn export_cli_refuses_bad_runs_and_writes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("map.glb");
    let out_s = out.to_str().unwrap();
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = mipslam(&["export", empty.to_str().unwrap(), "--out", out_s]);
    assert!(
        !o.status.success() && text(&o).contains("no map.ply"),
        "{}",
        text(&o)
    );
    let mut g = random_map(20, 5);
    g.opacity_logits[3] = f32::NAN;
    let bad = tmp.path().join("nan");
    write_run(&bad, &g);
    let o = mipslam(&["export", bad.to_str().unwrap(), "--out", out_s]);
    assert!(
        !o.status.success() && text(&o).contains("NaN"),
        "{}",
        text(&o)
    );
    assert!(!out.exists(), "nothing half-written");
    // A good run without its sequence: exported, with a note on what is missing.
    let good = tmp.path().join("good");
    write_run(&good, &random_map(50, 6));
    let o = mipslam(&[
        "export",
        good.to_str().unwrap(),
        "--out",
        out_s,
        "--max-gaussians",
        "30",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("30 of 50 Gaussians") && text(&o).contains("--sequence"),
        "{}",
        text(&o)
    );
    let back = read::read(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(back.len(), 30);
    let ply = tmp.path().join("map.ply");
    let o = mipslam(&[
        "export",
        good.to_str().unwrap(),
        "--out",
        ply.to_str().unwrap(),
        "--format",
        "ply",
        "--min-opacity",
        "0.5",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let p = splat::ply::read(&std::fs::read(&ply).unwrap()).unwrap();
    assert!(p.opacity_logits.iter().all(|&l| l >= 0.0) && !p.is_empty());
    // A truncated .glb handed to render.
    let bytes = std::fs::read(&out).unwrap();
    let cut = tmp.path().join("cut.glb");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let o = mipslam(&[
        "render",
        cut.to_str().unwrap(),
        "--width",
        "8",
        "--height",
        "8",
        "--fx",
        "8",
        "--fy",
        "8",
        "--c2w",
        "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1",
        "--out",
        tmp.path().join("r").to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && text(&o).contains("cut.glb"),
        "{}",
        text(&o)
    );
}

#[test]
fn khronos_validator_reports_only_the_unknown_attribute_names() {
    let dir = web_dir();
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("map.glb");
    let mut g = random_map(200, 11);
    // A degree-1 map exercises the higher SH attributes too.
    g.sh_degree = 1;
    g.sh = (0..g.len() * 12)
        .map(|i| ((i % 7) as f32 - 3.0) * 0.1)
        .collect();
    std::fs::write(
        &path,
        write::write(&scene_of(g, SourceFrame::ZUpWorld)).unwrap(),
    )
    .unwrap();
    let o = std::process::Command::new("node")
        .arg(dir.join("validate.mjs"))
        .arg(&path)
        .output()
        .expect("node (Node.js) must be installed for this test");
    assert!(o.status.success(), "{}", text(&o));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let messages = report["issues"]["messages"].as_array().unwrap();
    let mut unknown = 0;
    for m in messages {
        let code = m["code"].as_str().unwrap();
        let severity = m["severity"].as_u64().unwrap();
        match code {
            "MESH_PRIMITIVE_INVALID_ATTRIBUTE" => {
                let p = m["pointer"].as_str().unwrap();
                assert!(p.contains("KHR_gaussian_splatting:"), "{m}");
                unknown += 1;
            }
            // An info, not an error or a warning.
            "UNSUPPORTED_EXTENSION" => assert!(severity >= 2, "{m}"),
            _ => assert!(severity >= 2, "unexpected validator message {m}"),
        }
    }
    // ROTATION, SCALE, OPACITY and the 4 SH coefficients of degrees 0 and 1.
    assert_eq!(unknown, 7, "{report}");
    assert_eq!(report["issues"]["numWarnings"], 0, "{report}");
}

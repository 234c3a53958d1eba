//! `mipslam view` in a real browser: the page served on 127.0.0.1 is loaded in headless
//! Chromium (Debian's `chromium`, driven by Playwright), set to a keyframe's camera with the
//! overlays off, and its canvas compared with our WGSL rasterizer's render of the same camera; a
//! drag on the canvas must change the picture (the orbit controls work).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

mod common;
use common::{random_map, text, web_dir};

/// 8-bit sRGB pixels of a PNG.
fn rgb8(path: &std::path::Path) -> (u32, u32, Vec<u8>) {
    let img = image::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_rgb8();
    (img.width(), img.height(), img.into_raw())
}

/// PSNR of two 8-bit images scaled to [0, 1] (the field's convention).
fn psnr(a: &[u8], b: &[u8]) -> f64 {
    let mse = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| ((f64::from(x) - f64::from(y)) / 255.0).powi(2))
        .sum::<f64>()
        / a.len() as f64;
    10.0 * (1.0 / mse).log10()
}

#[test]
fn the_viewer_in_chromium_matches_our_rasterizer_and_orbits() {
    let web = web_dir();
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    common::tiny_sequence(&seq, "0.1");
    let k = datasets_synth::sequence::Sequence::open(&seq)
        .unwrap()
        .intrinsics;
    // A map of 3000 anisotropic, randomly rotated Gaussians in front of the first camera.
    let g = random_map(3000, 99);
    let run = tmp.path().join("run");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(run.join("map.ply"), splat::ply::write(&g)).unwrap();
    std::fs::write(
        run.join("traj_est_tum.txt"),
        "0.0 0 0 0 0 0 0 1\n0.1 0.1 0.05 0 0 0.0499792 0 0.99875\n",
    )
    .unwrap();
    std::fs::write(run.join("keyframes.txt"), "0\n1\n").unwrap();

    let mut server = Command::new(env!("CARGO_BIN_EXE_mipslam"))
        .env("MIPSLAM_ADAPTER", "cpu")
        .args([
            "view",
            run.to_str().unwrap(),
            "--port",
            "0",
            "--sequence",
            seq.to_str().unwrap(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut url = None;
    for line in BufReader::new(server.stdout.take().unwrap()).lines() {
        let line = line.unwrap();
        if let Some(i) = line.find("http://") {
            url = Some(line[i..].split_whitespace().next().unwrap().to_owned());
            break;
        }
    }
    let url = url.expect("mipslam view printed no URL");
    let shots = tmp.path().join("shots");
    std::fs::create_dir_all(&shots).unwrap();
    let o = Command::new("node")
        .arg(web.join("view.mjs"))
        .args([url.as_str(), shots.to_str().unwrap(), "1", "10"])
        .output()
        .expect("node (Node.js) must be installed for this test");
    server.kill().ok();
    server.wait().ok();
    assert!(
        o.status.success(),
        "the browser run failed (Debian's chromium installed? apt-get install chromium): {}",
        text(&o)
    );
    let summary: serde_json::Value = serde_json::from_slice(
        o.stdout
            .split(|&b| b == b'\n')
            .find(|l| l.starts_with(b"{"))
            .unwrap(),
    )
    .unwrap();
    println!("browser: {summary}");
    assert_eq!(summary["n"], 3000, "{summary}");
    assert_eq!(summary["keyframes"], 2, "{summary}");

    // Our rasterizer at keyframe 1's camera.
    let c2w = fusion::eval::read_estimate(&run).unwrap().trajectory.poses[1];
    let cam = fusion::eval::camera_at(&k, &c2w);
    let ctx = splat::gpu::GpuContext::new(splat::gpu::AdapterPreference::Cpu)
        .expect("the WGSL rasterizer needs a Vulkan adapter: apt-get install mesa-vulkan-drivers");
    let raster = splat::raster::gpu::GpuRasterizer::new(&ctx);
    let ours = raster.render(&ctx, &g, &cam, &Default::default()).unwrap();
    let ours_png = shots.join("ours.png");
    std::fs::write(
        &ours_png,
        datasets_synth::files::encode_rgb_png(k.width, k.height, &ours.rgb),
    )
    .unwrap();
    let (w, h, browser) = rgb8(&shots.join("keyframe.png"));
    assert_eq!(
        (w, h),
        (k.width, k.height),
        "the canvas takes the keyframe's resolution"
    );
    let (_, _, reference) = rgb8(&ours_png);
    let p = psnr(&browser, &reference);
    println!("browser vs WGSL rasterizer (EAA) at {w}x{h}: PSNR {p:.2} dB");
    assert!(p >= 25.0, "PSNR {p:.2} dB below 25 dB");
    let (_, _, dragged) = rgb8(&shots.join("dragged.png"));
    let moved = psnr(&browser, &dragged);
    assert!(
        moved < 20.0,
        "the drag did not move the camera (PSNR {moved:.1} dB to the first)"
    );
}

//! Tests of the mapping: refinement, pose refinement and detail densification.

use super::*;
use crate::engine::Engine;
use crate::loss;
use crate::raster::RasterParams;
use nalgebra::UnitQuaternion;

pub(crate) fn camera() -> Camera {
    Camera {
        width: 40,
        height: 30,
        fx: 40.0,
        fy: 40.0,
        cx: 20.0,
        cy: 15.0,
        world_to_camera: Pose::identity(),
    }
}

/// A grid of small Gaussians on the plane z = 2 with a checkered colour.
fn wall(n: usize, jitter: f32) -> GaussianMap {
    let mut g = Gaussians::default();
    for i in 0..n {
        for j in 0..n {
            let (x, y) = (
                (i as f32 / (n - 1) as f32 - 0.5) * 2.4,
                (j as f32 / (n - 1) as f32 - 0.5) * 1.8,
            );
            let c = if (i + j) % 2 == 0 { 0.9 } else { 0.1 };
            g.push(
                [x, y, 2.0],
                [(0.06f32).ln(); 3],
                [1.0, 0.0, 0.0, 0.0],
                2.0,
                [c, (c + jitter).min(1.0), 1.0 - c],
            );
        }
    }
    let anchors = (0..g.len() as u32).map(|i| i % 3).collect();
    GaussianMap {
        gaussians: g,
        anchors,
    }
}

/// Keyframes of `truth` rendered from cameras at x = `xs` (identity rotation), with the
/// rendered expected depth as their measurement.
fn views_along_x(
    truth: &GaussianMap,
    xs: &[f64],
    cam: &Camera,
    raster: &RasterParams,
) -> Vec<Keyframe> {
    xs.iter()
        .enumerate()
        .map(|(k, &x)| {
            let c2w = Pose::from_parts(
                nalgebra::Translation3::new(x, 0.0, 0.0),
                UnitQuaternion::identity(),
            );
            let out = Engine::Cpu
                .render(&truth.gaussians, &camera_at(cam, &c2w), raster)
                .unwrap();
            let depth = (0..out.alpha.len())
                .map(|i| out.depth[i] / out.alpha[i].max(1e-6))
                .collect();
            Keyframe::new(k, c2w, out.rgb, depth)
        })
        .collect()
}

#[test]
fn refinement_lowers_the_loss_and_repeats_exactly() {
    let cam = camera();
    let raster = RasterParams::default();
    let truth = wall(9, 0.0);
    let views = views_along_x(&truth, &[-0.1, 0.1], &cam, &raster);
    let p = MapParams {
        refine_pose_lr: [0.0; 2],
        ..MapParams::default()
    };
    let loss_of = |m: &GaussianMap| -> f64 {
        views
            .iter()
            .map(|kf| {
                let out = Engine::Cpu
                    .render(&m.gaussians, &camera_at(&cam, &kf.c2w), &raster)
                    .unwrap();
                loss::l1_rgb(&out.rgb, kf.rgb(), None).0
            })
            .sum()
    };
    let start = wall(9, 0.08);
    // `bound`: the images of at most that many keyframes in memory (0: all), the others read
    // again from a source that gives the views' images.
    let run_with = |bound: usize, p: &MapParams| {
        let mut m = start.clone();
        let mut trace = Vec::new();
        let mut kfs = KeyframeStore::new(bound);
        let source = views.clone();
        kfs.set_source(std::sync::Arc::new(move |f: usize| {
            Ok((*source[f].images).clone())
        }));
        for v in &views {
            kfs.push(v.clone());
        }
        let r = refine(
            &Engine::Cpu,
            &mut m,
            &mut kfs,
            &cam,
            &raster,
            p,
            100,
            |i, l| trace.push((i, l)),
        )
        .unwrap();
        assert_eq!(trace.len(), 100);
        let poses: Vec<Pose> = views.iter().map(|v| v.c2w).collect();
        assert_eq!(kfs.poses(), &poses[..], "poses fixed at zero rates");
        assert!(bound == 0 || kfs.resident_count() <= bound);
        (m, r, kfs.reloads())
    };
    let run = |bound: usize| run_with(bound, &p);
    let (a, ra, _) = run(0);
    let (b, rb, _) = run(0);
    assert_eq!(a, b, "seeded: two refinements agree exactly");
    assert_eq!(ra, rb);
    // One keyframe's images in memory: every other step reads them again, and the result is
    // the same to the bit.
    let (c, rc, reads) = run(1);
    assert_eq!((&a, &ra), (&c, &rc), "a bounded store refines identically");
    assert!(reads >= 40, "{reads} reads");
    assert_eq!(
        a.gaussians.len(),
        start.gaussians.len() + ra.detail_added - ra.pruned
    );
    assert_eq!(a.anchors.len(), a.gaussians.len());
    let (l0, l1) = (loss_of(&start), loss_of(&a));
    println!("colour L1 {l0:.4} -> {l1:.4}");
    assert!(l1 < 0.5 * l0, "colour L1 {l0:.4} -> {l1:.4}");
    // A half-resolution step after every step: the full-resolution fit still holds, and the
    // half-resolution one is better than full-resolution steps alone give.
    let coarse = MapParams {
        refine_coarse_every: 1,
        refine_coarse_factor: 2,
        ..p.clone()
    };
    let (d, _, _) = run_with(0, &coarse);
    let half_loss = |m: &GaussianMap| -> f64 {
        views
            .iter()
            .map(|kf| {
                let (small, sc) = downsampled(kf, &cam, 2);
                let out = Engine::Cpu
                    .render(&m.gaussians, &camera_at(&sc, &kf.c2w), &raster)
                    .unwrap();
                loss::l1_rgb(&out.rgb, small.rgb(), None).0
            })
            .sum()
    };
    let (ld, ha, hd) = (loss_of(&d), half_loss(&a), half_loss(&d));
    println!(
        "with half-resolution steps: colour L1 {ld:.4}; at half resolution {ha:.4} -> {hd:.4}"
    );
    assert!(ld < 0.5 * l0, "colour L1 {l0:.4} -> {ld:.4}");
    assert!(
        hd < ha,
        "half-resolution L1 {ha:.4} (full-resolution steps) vs {hd:.4}"
    );
}

#[test]
fn refinement_with_poses_pulls_a_displaced_keyframe_back() {
    let cam = camera();
    let raster = RasterParams::default();
    // A checkered wall at 2 m and a smaller one at 1 m: parallax, so that a sideways shift
    // of the camera is not a turn.
    let mut truth = wall(9, 0.0);
    let near = wall(5, 0.3);
    for (i, m) in near.gaussians.means.iter().enumerate() {
        truth.gaussians.push(
            [0.25 * m[0], 0.25 * m[1], 1.0],
            [(0.02f32).ln(); 3],
            [1.0, 0.0, 0.0, 0.0],
            3.0,
            [0.2, 0.8 * (i % 2) as f32, 0.5],
        );
    }
    truth.anchors.resize(truth.gaussians.len(), 0);
    let at = |x: f64| {
        Pose::from_parts(
            nalgebra::Translation3::new(x, 0.0, 0.0),
            UnitQuaternion::identity(),
        )
    };
    let mut views = views_along_x(&truth, &[-0.1, 0.1, 0.0], &cam, &raster);
    // Keyframe 1 estimated 1 cm off; the map is the truth.
    views[1].c2w = at(0.11);
    let p = MapParams {
        refine_pose_lr: [2e-3, 2e-3],
        refine_detail_rounds: 0,
        ..MapParams::default()
    };
    let mut m = truth.clone();
    let mut store = KeyframeStore::from(views);
    refine(
        &Engine::Cpu,
        &mut m,
        &mut store,
        &cam,
        &raster,
        &p,
        150,
        |_, _| {},
    )
    .unwrap();
    let err = (store.pose(1).translation.vector - at(0.1).translation.vector).norm();
    println!("keyframe 1: 10 mm -> {:.2} mm", 1000.0 * err);
    assert!(err < 0.004, "{:.2} mm", 1000.0 * err);
    assert_eq!(store.pose(0), at(-0.1), "keyframe 0 holds the gauge");
}

#[test]
fn detail_densification_fills_the_blurred_texture_once() {
    let cam = camera();
    let raster = RasterParams::default();
    // The truth: a fine checker of one-pixel Gaussians; the map: the same wall, coarse.
    let truth = wall(21, 0.0);
    let c2w = Pose::identity();
    let out = Engine::Cpu
        .render(&truth.gaussians, &camera_at(&cam, &c2w), &raster)
        .unwrap();
    let depth: Vec<f32> = (0..out.alpha.len())
        .map(|i| {
            if out.alpha[i] > 0.5 {
                out.depth[i] / out.alpha[i]
            } else {
                0.0
            }
        })
        .collect();
    let kf = Keyframe::new(0, c2w, out.rgb, depth);
    // The map: the wall at half the sampling, blurred to its mean colour.
    let mut coarse = wall(11, 0.0);
    for l in &mut coarse.gaussians.log_scales {
        *l = [(0.12f32).ln(); 3];
    }
    coarse.gaussians.sh.fill(0.0);
    let p = MapParams {
        detail_flatten: 0.1,
        detail_scale: 0.5,
        detail_error: 0.04,
        ..MapParams::default()
    };
    let render = |m: &GaussianMap| {
        Engine::Cpu
            .render(&m.gaussians, &camera_at(&cam, &kf.c2w), &raster)
            .unwrap()
    };
    let before = render(&coarse);
    let mut m = coarse.clone();
    let added = densify_detail(&mut m, 5, &kf, &before, &cam, &p);
    let n0 = coarse.gaussians.len();
    assert!(added > 300, "{added} added");
    assert_eq!(m.gaussians.len(), n0 + added);
    assert_eq!(m.anchors.len(), m.gaussians.len());
    assert!(m.anchors[n0..].iter().all(|&a| a == 5));
    // Every new Gaussian sits on the wall (z = 2), its normal on the z axis; all but those
    // on the image border (no neighbouring depths) are flattened along it.
    let mut flat = 0;
    for i in n0..m.gaussians.len() {
        assert!((m.gaussians.means[i][2] - 2.0).abs() < 1e-3);
        let q = m.gaussians.rotations[i];
        let r = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            f64::from(q[0]),
            f64::from(q[1]),
            f64::from(q[2]),
            f64::from(q[3]),
        ));
        assert!((r * Vector3::z()).z.abs() > 0.999);
        let s = m.gaussians.log_scales[i];
        if (s[2] - s[0] - (0.1f32).ln()).abs() < 1e-4 {
            flat += 1;
        } else {
            assert_eq!(s[2], s[0]);
        }
    }
    assert!(flat + 2 * (40 + 30) >= added, "{flat} of {added} flattened");
    // A second round finds the pixels taken.
    let again = densify_detail(&mut m, 5, &kf, &before, &cam, &p);
    assert!(
        again * 10 < added,
        "second round added {again} after {added}"
    );
    // What it is for: the same refinement reaches a lower error with the detail round.
    let refined_from = |rounds: usize, start: usize| {
        let mut m = coarse.clone();
        let q = MapParams {
            refine_detail_rounds: rounds,
            refine_detail_start: start,
            ..p.clone()
        };
        let mut kfs = KeyframeStore::from(vec![kf.clone()]);
        let r = refine(
            &Engine::Cpu,
            &mut m,
            &mut kfs,
            &cam,
            &raster,
            &q,
            40,
            |_, _| {},
        )
        .unwrap();
        (
            loss::l1_rgb(&render(&m).rgb, kf.rgb(), None).0,
            r.detail_added,
        )
    };
    let refined = |rounds: usize| refined_from(rounds, 1);
    let ((plain, n_plain), (detail, n_detail)) = (refined(0), refined(1));
    println!(
        "colour L1 after 40 steps: {plain:.4} without, {detail:.4} with {n_detail} detail Gaussians"
    );
    assert_eq!(n_plain, 0);
    assert!(n_detail > 300);
    assert!(detail < 0.7 * plain, "{plain:.4} without, {detail:.4} with");
    // One keyframe: an epoch is one step. A round starting at the last of the 40 epochs still
    // runs; one starting after them does not.
    assert!(refined_from(1, 39).1 > 300);
    assert_eq!(refined_from(1, 40).1, 0);
}

#[test]
fn a_downsampled_keyframe_averages_its_blocks_and_keeps_the_pixel_centres() {
    let cam = Camera {
        width: 9,
        height: 6,
        fx: 10.0,
        fy: 12.0,
        cx: 4.3,
        cy: 2.6,
        world_to_camera: Pose::identity(),
    };
    let (w, h) = (9usize, 6usize);
    let rgb: Vec<[f32; 3]> = (0..w * h)
        .map(|i| [i as f32, (i % w) as f32 * 0.5, 1.0 - (i / w) as f32 * 0.1])
        .collect();
    // Depth: valid everywhere but three pixels of block (0, 0) (one of four valid, fewer than
    // half: invalid) and one of block (1, 0) (the mean of the other three).
    let mut depth: Vec<f32> = (0..w * h).map(|i| 1.0 + i as f32 * 0.01).collect();
    depth[0] = 0.0;
    depth[1] = f32::NAN;
    depth[w] = -1.0;
    depth[2] = 0.0;
    let kf = Keyframe::new(3, Pose::identity(), rgb.clone(), depth.clone());
    let (small, sc) = downsampled(&kf, &cam, 2);
    assert_eq!((sc.width, sc.height), (4, 3));
    assert_eq!(small.frame, 3);
    for v in 0..3 {
        for u in 0..4 {
            let block: Vec<usize> = [(0, 0), (1, 0), (0, 1), (1, 1)]
                .iter()
                .map(|(dx, dy)| (2 * v + dy) * w + 2 * u + dx)
                .collect();
            for c in 0..3 {
                let mean = block.iter().map(|&i| f64::from(rgb[i][c])).sum::<f64>() / 4.0;
                assert!((f64::from(small.rgb()[v * 4 + u][c]) - mean).abs() < 1e-5);
            }
            let valid: Vec<f64> = block
                .iter()
                .map(|&i| f64::from(depth[i]))
                .filter(|z| z.is_finite() && *z > 0.0)
                .collect();
            let z = f64::from(small.depth()[v * 4 + u]);
            if valid.len() * 2 >= 4 {
                let mean = valid.iter().sum::<f64>() / valid.len() as f64;
                assert!((z - mean).abs() < 1e-5, "block ({u}, {v}): {z} vs {mean}");
            } else {
                assert_eq!(z, 0.0, "block ({u}, {v})");
            }
        }
    }
    assert_eq!(small.depth()[0], 0.0);
    assert!(small.depth()[1] > 0.0);
    // A point on the centre of a full-resolution block (the mean of its four pixel centres)
    // lands on the centre of the coarse pixel.
    for (u, v) in [(0.0, 0.0), (3.0, 2.0), (1.0, 1.0)] {
        let (x, y) = (2.0 * u + 0.5, 2.0 * v + 0.5);
        let p = crate::raster::back_project(cam.fx, cam.fy, cam.cx, cam.cy, x, y, 2.0);
        let (xs, ys) = (sc.fx * p.x / p.z + sc.cx, sc.fy * p.y / p.z + sc.cy);
        assert!(
            (xs - u).abs() < 1e-12 && (ys - v).abs() < 1e-12,
            "{xs} {ys}"
        );
    }
}

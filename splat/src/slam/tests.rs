//! Tests of the front end's prediction around frames that tracking did not fix: lost frames,
//! frames held by an outside fix, and the recovery after them.

use super::*;
use crate::engine::Engine;
use crate::gaussians::Gaussians;
use crate::map::camera_at;
use crate::map::tests::camera;
use nalgebra::{Translation3, UnitQuaternion};

fn at_x(x: f64) -> Pose {
    Pose::from_parts(Translation3::new(x, 0.0, 0.0), UnitQuaternion::identity())
}

/// `truth` seen from `c2w`: colour and expected depth.
fn view(truth: &GaussianMap, cam: &Camera, raster: &RasterParams, c2w: &Pose) -> Frame {
    let out = Engine::Cpu
        .render(&truth.gaussians, &camera_at(cam, c2w), raster)
        .unwrap();
    let depth = (0..out.alpha.len())
        .map(|i| out.depth[i] / out.alpha[i].max(1e-6))
        .collect();
    (out.rgb, depth)
}

type Frame = (Vec<[f32; 3]>, Vec<f32>);

/// A wall at z = 2 m, wider than any view here, of overlapping Gaussians 5 cm apart, with
/// stripes of period 0.4 m across x (red, blue) and 0.5 m across y (green).
fn striped_wall() -> GaussianMap {
    let mut g = Gaussians::default();
    for i in 0..=80 {
        for j in 0..=48 {
            let (x, y) = (-2.0 + 0.05 * i as f32, -1.2 + 0.05 * j as f32);
            let c = 0.5 + 0.4 * (std::f32::consts::TAU * x / 0.4).sin();
            let green = 0.5 + 0.3 * (std::f32::consts::TAU * y / 0.5).sin();
            g.push(
                [x, y, 2.0],
                [(0.04f32).ln(); 3],
                [1.0, 0.0, 0.0, 0.0],
                2.0,
                [c, green, 1.0 - c],
            );
        }
    }
    let anchors = vec![0; g.len()];
    GaussianMap {
        gaussians: g,
        anchors,
    }
}

/// Few mapping steps and no final refinement: the poses are what is tested. Centre depths:
/// these tests are of the prediction around untracked frames, and their premise is that the
/// two tracked views fix the velocity; with planar depths the map of the first view after its
/// 20 steps tracks the second view's 1 cm slide as 4.7 mm (5.3 mm short, the premise allows 5).
fn quick() -> SlamConfig {
    let mut c = SlamConfig {
        planar_depth: false,
        ..SlamConfig::default()
    };
    c.map.iterations = 5;
    c.map.first_iterations = 20;
    c.map.refine_per_keyframe = 0;
    c
}

/// A pipeline that has seen the striped wall from x = 0 and then from x = `x1` (both frames
/// tracked), with the wall and the rasterizer parameters.
fn after_two_views(x1: f64) -> (Slam, GaussianMap, RasterParams) {
    let config = quick();
    let raster = config.raster();
    let truth = striped_wall();
    let mut s = Slam::new(config, camera()).unwrap();
    for (f, x) in [(0, 0.0), (1, x1)] {
        let (rgb, depth) = view(&truth, &camera(), &raster, &at_x(x));
        assert!(s.process(&Engine::Cpu, f, &rgb, &depth).unwrap().tracked);
    }
    (s, truth, raster)
}

#[test]
fn a_frame_held_by_an_outside_fix_gives_no_velocity_to_the_next_prediction() {
    let cam = camera();
    let e = Engine::Cpu;
    let (mut s, truth, raster) = after_two_views(0.01);
    let x1 = s.poses()[1].translation.x;
    assert!(
        (x1 - 0.01).abs() < 5e-3,
        "frame 1 at x = {x1} m, truth 0.01 m"
    );
    let (rgb, depth) = view(&truth, &cam, &raster, &at_x(0.02));
    let blind = vec![0.0f32; depth.len()];
    // A lost frame keeps the constant-velocity prediction, and the next lost one goes on
    // from it (dead reckoning).
    for f in [2, 3] {
        let l = s.process(&e, f, &rgb, &blind).unwrap();
        assert!(!l.tracked && !l.held);
        let p = s.poses();
        let cv = track::predict_constant_velocity(&p[f - 2], &p[f - 1]);
        assert!((p[f].to_homogeneous() - cv.to_homogeneous()).norm() < 1e-12);
    }
    // Held by a fix, the next two frames start from the fix, not from a velocity through it.
    assert!(s.hold_last_frame([0.05, 0.0, 0.0], None));
    assert!(s.log()[3].held);
    let held = s.poses()[3];
    assert_eq!(held.translation.x, 0.05);
    for f in [4, 5] {
        let l = s.process(&e, f, &rgb, &blind).unwrap();
        assert!(!l.tracked && !l.held);
        assert_eq!(s.poses()[f], held, "frame {f}");
    }
}

#[test]
fn after_a_lost_frame_tracking_also_starts_from_the_last_poses_and_keeps_the_better_fit() {
    // The camera moves 10 cm in the first frame, is lost for one, and has stopped when it
    // sees again: the constant-velocity prediction is 20 cm off, the lost frame's pose 10 cm,
    // the last tracked one right.
    let cam = camera();
    let e = Engine::Cpu;
    let (mut s, truth, raster) = after_two_views(0.1);
    let (rgb, depth) = view(&truth, &cam, &raster, &at_x(0.1));
    let blind = vec![0.0f32; depth.len()];
    assert!(!s.process(&e, 2, &rgb, &blind).unwrap().tracked);
    let l = s.process(&e, 3, &rgb, &depth).unwrap().clone();
    // Frame 3 shows frame 1's image: it should come out where frame 1 did (from the
    // prediction alone it lands a stripe away, at x = 0.30 m, and is poor).
    let (x1, x) = (s.poses()[1].translation.x, s.poses()[3].translation.x);
    eprintln!(
        "frame 1 at x = {x1:.4} m, frame 3 at {x:.4} m; {:?}",
        l.notes
    );
    assert!(
        (x1 - 0.1).abs() < 0.02,
        "frame 1 at x = {x1} m, truth 0.1 m"
    );
    assert!(l.tracked && !l.poor, "{l:?}");
    assert!(
        (x - x1).abs() < 0.01,
        "frame 3 at x = {x} m, frame 1 at {x1} m"
    );
    assert!(
        l.notes
            .iter()
            .any(|n| n.contains("rather than the prediction")),
        "{:?}",
        l.notes
    );
}

//! Ground truth against analytic values: rendered depth of known planes at known poses, cameras
//! that never leave the room or enter furniture at Replica-like speeds, and supersampling that
//! visibly removes aliasing of a near-Nyquist texture and converges as samples grow.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use datasets_synth::PRESETS;
use datasets_synth::camera::{Intrinsics, look_at, rotation_angle_between, translation};
use datasets_synth::render::{RenderOptions, render};
use datasets_synth::scene::{Light, Material, RadioMaterial, RoomSurface, Scene};
use datasets_synth::texture::Texture;
use datasets_synth::trajectory::{self, TrajectoryOptions};
use glam::{DMat3, DVec3};

fn plain(texture: Texture) -> Material {
    Material {
        texture,
        color_a: [0.1, 0.1, 0.1],
        color_b: [0.9, 0.9, 0.9],
        radio: RadioMaterial::new("concrete", 0.5),
    }
}

/// An empty 6 × 5 × 3 m room; wall x1 (x = 6) carries `wall_texture`.
fn empty_room(wall_texture: Texture) -> Scene {
    let s = |name: &str, normal: [f64; 3], offset: f64, t: Texture| RoomSurface {
        name: name.into(),
        normal,
        offset,
        material: plain(t),
    };
    Scene {
        name: "empty".into(),
        seed: 0,
        size: [6.0, 5.0, 3.0],
        surfaces: vec![
            s(
                "floor",
                [0.0, 0.0, 1.0],
                0.0,
                Texture::Checker { size: 0.5 },
            ),
            s("ceiling", [0.0, 0.0, -1.0], -3.0, Texture::Solid),
            s("wall_x0", [1.0, 0.0, 0.0], 0.0, Texture::Solid),
            s("wall_x1", [-1.0, 0.0, 0.0], -6.0, wall_texture),
            s("wall_y0", [0.0, 1.0, 0.0], 0.0, Texture::Solid),
            s("wall_y1", [0.0, -1.0, 0.0], -5.0, Texture::Solid),
        ],
        objects: vec![],
        lights: vec![Light {
            position: [3.0, 2.5, 2.7],
            intensity: [2.0, 2.0, 2.0],
        }],
        ambient: [0.3, 0.3, 0.3],
    }
}

#[test]
fn depth_of_a_known_plane_is_analytic() {
    let scene = empty_room(Texture::Solid);
    let k = Intrinsics::replica_scaled(0.1);
    let opts = RenderOptions {
        spp: 1,
        ..Default::default()
    };

    // Facing wall x = 6 squarely from x = 4.5 (the 90-degree view fits inside the wall):
    // every pixel's z-depth is 1.5 m.
    let c2w = look_at(
        DVec3::new(4.5, 2.5, 1.5),
        DVec3::new(6.0, 2.5, 1.5),
        DVec3::Z,
        0.0,
    );
    let view = render(&scene, &k, &c2w, &opts);
    for &d in &view.depth {
        assert!((d - 1.5).abs() < 1e-6, "{d}");
    }

    // Tilted and rolled towards the floor: z-depth of the plane z = 0 along each pixel ray is
    // t = -o.z / (R r).z for r = ((u - cx)/fx, (v - cy)/fy, 1).
    let eye = DVec3::new(3.0, 2.5, 1.4);
    let c2w = look_at(eye, DVec3::new(3.3, 2.7, 0.0), DVec3::Z, 0.2);
    let view = render(&scene, &k, &c2w, &opts);
    let r = DMat3::from_mat4(c2w);
    let mut floor_pixels = 0;
    for v in 0..k.height {
        for u in 0..k.width {
            let ray = r * k.ray(f64::from(u), f64::from(v));
            let t = -eye.z / ray.z;
            let hit = eye + ray * t;
            if ray.z < 0.0 && hit.x > 0.0 && hit.x < 6.0 && hit.y > 0.0 && hit.y < 5.0 {
                let d = f64::from(view.depth[(v * k.width + u) as usize]);
                assert!((d - t).abs() < 1e-5 * t, "pixel ({u}, {v}): {d} vs {t}");
                floor_pixels += 1;
            }
        }
    }
    assert!(floor_pixels > k.pixels() / 2, "{floor_pixels}");
}

#[test]
fn depth_of_the_floor_in_a_preset_is_the_camera_height() {
    // Looking straight down from a free spot of room0, the centre ray's z-depth is the height.
    let scene = Scene::preset("room0", 1).unwrap();
    let spot = (0..200)
        .map(|i| {
            DVec3::new(
                0.5 + (i % 20) as f64 * 0.28,
                0.5 + (i / 20) as f64 * 0.4,
                1.3,
            )
        })
        .find(|p| {
            scene.clearance(*p) > 0.3
                && scene.objects.iter().all(|o| {
                    let (lo, hi) = o.shape.bounds();
                    p.x < lo.x - 0.2 || p.x > hi.x + 0.2 || p.y < lo.y - 0.2 || p.y > hi.y + 0.2
                })
        })
        .unwrap();
    let c2w = look_at(spot, spot - DVec3::Z, DVec3::Y, 0.0);
    let k = Intrinsics {
        width: 9,
        height: 9,
        fx: 50.0,
        fy: 50.0,
        cx: 4.0,
        cy: 4.0,
    };
    let view = render(
        &scene,
        &k,
        &c2w,
        &RenderOptions {
            spp: 1,
            ..Default::default()
        },
    );
    assert!((f64::from(view.depth[4 * 9 + 4]) - spot.z).abs() < 1e-5);
}

#[test]
fn trajectories_stay_in_free_space_at_replica_like_rates() {
    let opts = TrajectoryOptions::default();
    for &(name, _) in PRESETS {
        for seed in [1, 2, 3] {
            let scene = Scene::preset(name, seed).unwrap();
            let poses = trajectory::generate(&scene, 300, seed, &opts).unwrap();
            assert_eq!(poses.len(), 300);
            let e = scene.extent();
            let (mut speed_sum, mut max_speed, mut max_turn) = (0.0, 0.0f64, 0.0f64);
            // How far each frame's orientation is from the constant-velocity prediction of the
            // two before it (the angular acceleration, per frame²).
            let mut max_jerk = 0.0f64;
            for (f, p) in poses.iter().enumerate() {
                let c = translation(p);
                assert!(
                    c.cmpgt(DVec3::ZERO).all() && c.cmplt(e).all(),
                    "{name}/{seed} frame {f} outside: {c}"
                );
                assert!(
                    (1.0..=1.8).contains(&c.z),
                    "{name}/{seed} frame {f} height {}",
                    c.z
                );
                for o in &scene.objects {
                    let d = o.shape.signed_distance(c);
                    assert!(
                        d > 0.25,
                        "{name}/{seed} frame {f} within {d:.2} m of {}",
                        o.name
                    );
                }
                // It looks at something at least 0.6 m away.
                let hit = scene.intersect(c, p.z_axis.truncate(), 1e-9).unwrap();
                assert!(
                    hit.t > 0.6,
                    "{name}/{seed} frame {f} stares at a surface {} m away",
                    hit.t
                );
                if f > 0 {
                    let v = (c - translation(&poses[f - 1])).length() * opts.fps;
                    let w = rotation_angle_between(&poses[f - 1], p) * opts.fps;
                    speed_sum += v;
                    max_speed = max_speed.max(v);
                    max_turn = max_turn.max(w);
                }
                if f > 1 {
                    let (a, b) = (poses[f - 2], poses[f - 1]);
                    let predicted = b * a.inverse() * b;
                    max_jerk = max_jerk.max(rotation_angle_between(&predicted, p));
                }
            }
            let mean = speed_sum / 299.0;
            assert!(
                (0.1..=0.5).contains(&mean),
                "{name}/{seed} mean speed {mean:.2} m/s"
            );
            assert!(
                max_speed < 1.0,
                "{name}/{seed} max speed {max_speed:.2} m/s"
            );
            assert!(
                max_turn < 50f64.to_radians(),
                "{name}/{seed} turn {:.1} deg/s",
                max_turn.to_degrees()
            );
            // The gaze glides: no frame turns more than 0.2° off the constant-velocity
            // prediction (a gaze target taken at the nearest spline sample jumped by 0.4–1°
            // every 2–4 frames).
            assert!(
                max_jerk < 0.2f64.to_radians(),
                "{name}/{seed}: orientation {:.3} deg off the constant-velocity prediction",
                max_jerk.to_degrees()
            );
            // Deterministic.
            assert_eq!(
                poses,
                trajectory::generate(&scene, 300, seed, &opts).unwrap()
            );
        }
    }
}

#[test]
fn revisiting_trajectories_come_back_to_where_they_started() {
    let opts = TrajectoryOptions {
        revisit: true,
        ..Default::default()
    };
    let scene = Scene::preset("room0", 1).unwrap();
    let poses = trajectory::generate(&scene, 200, 1, &opts).unwrap();
    assert_eq!(poses.len(), 200);
    trajectory::check(&scene, &poses, &opts).unwrap();
    let out = translation(&poses[0]);
    let far = translation(&poses[99]);
    assert!((far - out).length() > 0.5, "the path should go somewhere");
    for f in [0, 10, 50] {
        // Mirror frames share the place (up to the hand jitter, a few cm) and the gaze.
        let (a, b) = (&poses[f], &poses[199 - f]);
        let d = (translation(a) - translation(b)).length();
        assert!(d < 0.06, "frame {f} and {}: {d:.3} m apart", 199 - f);
        assert!(rotation_angle_between(a, b) < 8f64.to_radians());
    }
}

#[test]
fn circuits_come_back_to_the_start_by_another_way() {
    let opts = TrajectoryOptions {
        closed: true,
        ..Default::default()
    };
    for (preset, seed) in [("room0", 1), ("room1", 2), ("office0", 3)] {
        let scene = Scene::preset(preset, seed).unwrap();
        let poses = trajectory::generate(&scene, 240, seed, &opts).unwrap();
        trajectory::check(&scene, &poses, &opts).unwrap();
        let (first, last) = (&poses[0], &poses[239]);
        // The end stands where the start stood (up to the hand jitter) looking the same way.
        let d = (translation(first) - translation(last)).length();
        assert!(d < 0.06, "{preset}: the end is {d:.3} m from the start");
        assert!(rotation_angle_between(first, last) < 10f64.to_radians());
        // ... after a tour: the middle is far from the start, and the way back is not the
        // way out (frame f and its mirror 239 − f are apart somewhere).
        let mid = (translation(&poses[120]) - translation(first)).length();
        assert!(
            mid > 0.5,
            "{preset}: the middle is {mid:.2} m from the start"
        );
        let apart = (20..100)
            .map(|f| (translation(&poses[f]) - translation(&poses[239 - f])).length())
            .fold(0.0f64, f64::max);
        assert!(
            apart > 0.2,
            "{preset}: way back within {apart:.2} m of the way out"
        );
    }
}

#[test]
fn supersampling_removes_aliasing_and_converges() {
    // Stripes of 1.6 cm period on a wall 3 m away, seen at fx = 60 px: 5 cm per pixel, so about
    // three periods per pixel, far above Nyquist. One sample per pixel aliases; the box-filtered
    // truth is nearly flat grey.
    let scene = empty_room(Texture::Stripes {
        period: 0.016,
        angle: 0.3,
    });
    let k = Intrinsics {
        width: 48,
        height: 32,
        fx: 60.0,
        fy: 60.0,
        cx: 23.5,
        cy: 15.5,
    };
    let c2w = look_at(
        DVec3::new(3.0, 2.5, 1.5),
        DVec3::new(6.0, 2.5, 1.5),
        DVec3::Z,
        0.0,
    );
    let luma = |spp: u32| -> Vec<f64> {
        render(
            &scene,
            &k,
            &c2w,
            &RenderOptions {
                spp,
                seed: 9,
                jitter: true,
            },
        )
        .rgb
        .iter()
        .map(|c| f64::from(c[0] + c[1] + c[2]) / 3.0)
        .collect()
    };
    let truth = luma(32);
    let err = |spp: u32| -> f64 {
        let x = luma(spp);
        x.iter()
            .zip(&truth)
            .map(|(a, b)| (a - b).abs())
            .sum::<f64>()
            / x.len() as f64
    };
    let errors: Vec<f64> = [1, 2, 4, 8, 16].iter().map(|&s| err(s)).collect();
    let mean = truth.iter().sum::<f64>() / truth.len() as f64;
    // Aliasing is there: single samples are off by a large fraction of the signal.
    assert!(errors[0] > 0.2 * mean, "errors {errors:?}, mean {mean}");
    // And converges: every doubling helps, 16x16 is within 3 % of the 32x32 truth.
    for w in errors.windows(2) {
        assert!(w[1] < w[0], "errors {errors:?}");
    }
    assert!(errors[4] < 0.03 * mean, "errors {errors:?}, mean {mean}");
}

#[test]
fn a_long_walk_is_drawn_where_the_plain_draws_meet_a_dead_end() {
    // 2000 frames at 30 fps walk about 17 m: more legs than one plain draw gets through within
    // the turn-rate limit (room0 seed 1 failed every plain draw, at a dead end). The patient
    // draws back off a dead end and turn the gaze no faster than the limit allows; every frame
    // passes the same checks, and a short walk is what it was (the plain draws come first).
    let opts = TrajectoryOptions::default();
    for (name, seed) in [("room0", 1), ("office0", 2)] {
        let scene = Scene::preset(name, seed).unwrap();
        let poses = trajectory::generate(&scene, 2000, seed, &opts).unwrap();
        assert_eq!(poses.len(), 2000);
        trajectory::check(&scene, &poses, &opts).unwrap();
        let path: f64 = poses
            .windows(2)
            .map(|w| (translation(&w[1]) - translation(&w[0])).length())
            .sum();
        assert!(path > 14.0, "{name}/{seed}: path {path:.1} m");
        let max_turn = poses
            .windows(2)
            .map(|w| rotation_angle_between(&w[0], &w[1]) * opts.fps)
            .fold(0.0f64, f64::max);
        assert!(max_turn < opts.max_turn_rate, "{name}/{seed}: {max_turn}");
    }
}

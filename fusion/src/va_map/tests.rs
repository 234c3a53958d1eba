//! Tests of the VA map: mirror images, the channel deciding between hypotheses, ln I₀, the
//! mixture estimate, wall images confirmed by their paths.

use super::evidence::ln_i0;
use super::*;
use crate::planes;
use nalgebra::Isometry3;
use radio::mpc::Extractor;
use radio::mpc::{ArrayModel, MpcParams};
use radio::rng::Rng;

/// A 4 × 3 × 2.5 m shoebox: floor, ceiling, x0, x1, y0, y1 (normals into the room).
fn room() -> Vec<Plane> {
    let p = |n: [f64; 3], d: f64| Plane {
        normal: Vector3::from(n),
        offset: d,
    };
    vec![
        p([0.0, 0.0, 1.0], 0.0),
        p([0.0, 0.0, -1.0], -2.5),
        p([1.0, 0.0, 0.0], 0.0),
        p([-1.0, 0.0, 0.0], -4.0),
        p([0.0, 1.0, 0.0], 0.0),
        p([0.0, -1.0, 0.0], -3.0),
    ]
}

fn has(h: &[Hypothesis], x: [f64; 3]) -> Option<&Hypothesis> {
    h.iter()
        .find(|h| (h.position - Vector3::from(x)).norm() < 1e-9)
}

#[test]
fn mirror_images_match_hand_computed_ones() {
    let pa = Vector3::new(1.0, 0.5, 2.0);
    let inside = Vector3::new(2.0, 1.5, 1.0);
    let h = mirror_hypotheses(&[pa], &room(), &inside, 2, 0.05);
    // Order 1: floor (1, .5, −2), ceiling (1, .5, 3), x0 (−1, .5, 2), x1 (7, .5, 2),
    // y0 (1, −.5, 2), y1 (1, 5.5, 2).
    for (x, k) in [
        ([1.0, 0.5, -2.0], 0),
        ([1.0, 0.5, 3.0], 1),
        ([-1.0, 0.5, 2.0], 2),
        ([7.0, 0.5, 2.0], 3),
        ([1.0, -0.5, 2.0], 4),
        ([1.0, 5.5, 2.0], 5),
    ] {
        let v = has(&h, x).unwrap_or_else(|| panic!("no image at {x:?}"));
        assert_eq!(v.planes, vec![k]);
    }
    // Order 2: floor then ceiling: (1, .5, −2) mirrored in z = 2.5 is (1, .5, 7); ceiling
    // then floor (1, .5, −3); x0 then x1: (−1) → 9; x1 then x0: 7 → −7; a corner (x0
    // then y0) (−1, −.5, 2), the same point as y0 then x0 (one hypothesis).
    for x in [
        [1.0, 0.5, 7.0],
        [1.0, 0.5, -3.0],
        [9.0, 0.5, 2.0],
        [-7.0, 0.5, 2.0],
        [-1.0, -0.5, 2.0],
    ] {
        assert!(has(&h, x).is_some(), "no image at {x:?}");
    }
    // 6 first-order and 30 ordered pairs: the 6 parallel ones are distinct, the 24
    // perpendicular ones coincide two by two: 6 + 6 + 12 = 24 distinct images.
    assert_eq!(h.len(), 24, "{h:?}");
    // A rug 1 cm above the floor is shadowed by the floor: nothing mirrors in it.
    let mut with_rug = room();
    with_rug.push(Plane {
        normal: Vector3::z(),
        offset: 0.01,
    });
    let h2 = mirror_hypotheses(&[pa], &with_rug, &inside, 2, 0.05);
    assert_eq!(h2.len(), h.len());
    assert!(h2.iter().all(|x| !x.planes.contains(&6)));
    // Order 1 only.
    assert_eq!(mirror_hypotheses(&[pa], &room(), &inside, 1, 0.05).len(), 6);
}

fn radio_va(pa: usize, x: [f64; 3]) -> planes::RadioVa {
    planes::RadioVa {
        pa,
        id: 0,
        existence: 0.9,
        position: Vector3::from(x),
        covariance: [0.0; 9],
    }
}

#[test]
fn the_channel_decides_and_the_image_method_fills_what_it_cannot_test() {
    let pa = Vector3::new(1.0, 0.5, 2.0);
    let inside = Vector3::new(2.0, 1.5, 1.0);
    let radio = [
        radio_va(0, [1.05, 0.5, -2.0]), // the floor image, 5 cm off
        radio_va(0, [3.0, 3.0, 3.0]),   // a VA nothing supports
    ];
    let config = VaMapConfig {
        search: false,
        ..Default::default()
    };
    let visual: Vec<(Plane, PlaneSource)> = room()
        .into_iter()
        .map(|p| (p, PlaneSource::Visual))
        .collect();
    let map = build::<()>(&[pa], &visual, &[inside], &radio, &config, |h| {
        Ok(h.iter()
            .map(|h| {
                let first = h.planes.len() == 1;
                // y1 (plane 5) is blocked: none of its images is seen; the floor·ceiling
                // double bounce is never resolved; every other image is detected.
                let blocked = h.planes.contains(&5) || h.radio.is_some();
                let unresolvable = h.planes == [0, 1];
                Evidence {
                    tested: 100,
                    resolved: if unresolvable { 0 } else { 100 },
                    detected: if blocked || unresolvable {
                        3
                    } else if first {
                        100
                    } else {
                        60
                    },
                    median_statistic: 0.0,
                    mean_statistic: 0.0,
                    present: 0.0,
                    snr: 0.0,
                }
            })
            .collect())
    })
    .unwrap();
    let find = |x: [f64; 3]| {
        map.vas
            .iter()
            .find(|v| (Vector3::from(v.position) - Vector3::from(x)).norm() < 1e-9)
    };
    // The floor image is the filter's VA, moved to the mirror position.
    let floor = find([1.0, 0.5, -2.0]).expect("floor image");
    assert_eq!(floor.source, "walls+radio");
    assert!((floor.correction.unwrap() - 0.05).abs() < 1e-9);
    // Nothing of y1, nor the unsupported filter VA.
    assert!(find([1.0, 5.5, 2.0]).is_none());
    assert!(
        map.vas
            .iter()
            .all(|v| !v.planes.contains(&5) && v.source != "radio")
    );
    // The unresolvable double bounce of two confirmed walls is implied.
    let fc = find([1.0, 0.5, 7.0]).expect("floor·ceiling image");
    assert!(fc.implied && fc.source == "walls");
    // Every second-order image not involving y1 is in.
    let second = map.vas.iter().filter(|v| v.order == Some(2)).count();
    let expect = mirror_hypotheses(&[pa], &room(), &inside, 2, 0.05)
        .iter()
        .filter(|h| h.planes.len() == 2 && !h.planes.contains(&5))
        .count();
    assert_eq!(second, expect);
    assert_eq!(map.vas.iter().filter(|v| v.order == Some(1)).count(), 5);
}

#[test]
fn ln_i0_matches_tabulated_values() {
    // I₀(0) = 1, I₀(1) = 1.2660658777520082, I₀(10) = 2815.716628466254,
    // I₀(20) = 4.355828255955353e7, I₀(100) = 1.0737517071310738e42.
    for (x, v) in [
        (0.0, 1.0f64),
        (1.0, 1.2660658777520082),
        (10.0, 2815.716628466254),
        (20.0, 4.355828255955353e7),
        (100.0, 1.0737517071310738e42),
    ] {
        assert!(
            (ln_i0(x) - v.ln()).abs() < 1e-9 * v.ln().abs().max(1.0),
            "{x}"
        );
    }
    // Continuous across the switch at 50.
    assert!((ln_i0(50.0 - 1e-9) - ln_i0(50.0)).abs() < 1e-8);
}

/// The statistic of a path of SNR `rho` in one frame: |√ρ + z|², z complex normal, E|z|² = 1.
fn statistic(rng: &mut Rng, rho: f64) -> f64 {
    let (a, b) = (rng.normal() / 2f64.sqrt(), rng.normal() / 2f64.sqrt());
    (rho.sqrt() + a).powi(2) + b * b
}

#[test]
fn the_mixture_counts_a_weak_path_where_detections_miss_it() {
    let mut rng = Rng::new(11, 0);
    // Present in 120 of 200 frames at SNR 4: a threshold of 10 detects few of them.
    let t: Vec<f64> = (0..200)
        .map(|k| statistic(&mut rng, if k % 5 < 3 { 4.0 } else { 0.0 }))
        .collect();
    let detected = t.iter().filter(|&&x| x > 10.0).count();
    let (present, snr) = present_frames(&t, 3.0);
    println!("detected {detected}, present {present:.1}, snr {snr:.2}");
    assert!(detected < 40, "{detected}");
    assert!((present - 120.0).abs() < 25.0, "{present}");
    assert!((snr - 4.0).abs() < 1.5, "{snr}");
    // Noise alone: nothing is present.
    let t0: Vec<f64> = (0..200).map(|_| statistic(&mut rng, 0.0)).collect();
    let (p0, _) = present_frames(&t0, 3.0);
    assert!(p0 < 5.0, "{p0}");
    // A path present in 25 of 200 frames at SNR 30 is counted 25 (not more).
    let t25: Vec<f64> = (0..200)
        .map(|k| statistic(&mut rng, if k < 25 { 30.0 } else { 0.0 }))
        .collect();
    let (p25, s25) = present_frames(&t25, 3.0);
    assert!(
        (p25 - 25.0).abs() < 3.0 && (s25 - 30.0).abs() < 8.0,
        "{p25} {s25}"
    );
    assert_eq!(present_frames(&[], 3.0), (0.0, 0.0));
}

/// The 3 × 3 × 3 half-wavelength cube at 7 GHz, 128 subcarriers over 2 GHz.
fn cube() -> ArrayModel {
    let c = 299_792_458.0;
    let s = c / (2.0 * 7e9);
    let mut pos = Vec::new();
    for iz in 0..3 {
        for iy in 0..3 {
            for ix in 0..3 {
                pos.push(glam::DVec3::new(
                    (ix as f64 - 1.0) * s,
                    (iy as f64 - 1.0) * s,
                    (iz as f64 - 1.0) * s,
                ));
            }
        }
    }
    let n = 128;
    let df = 2e9 / n as f64;
    ArrayModel::uniform(pos, 7e9 - (n as f64 - 1.0) / 2.0 * df, df, n, c)
}

#[test]
fn paths_in_the_channel_confirm_their_images_and_not_the_others() {
    // CFRs synthesised here (the model of radio::mpc) from the LOS and the six first-order
    // images except y1's (blocked), at 20 poses; every first-order hypothesis is tested.
    let array = cube();
    let ex = Extractor::new(&array, &MpcParams::default()).unwrap();
    let c = array.speed_of_light;
    let pa = Vector3::new(1.0, 0.5, 2.0);
    let planes = room();
    let inside = Vector3::new(2.0, 1.5, 1.0);
    let hyps = mirror_hypotheses(&[pa], &planes, &inside, 1, 0.05);
    let sigma2: f64 = 1e-6;
    let mut rng = Rng::new(5, 0);
    let mut cfrs = Vec::new();
    let mut poses = Vec::new();
    for k in 0..20 {
        let t = k as f64 / 19.0;
        let pose = Isometry3::new(
            Vector3::new(1.5 + 1.5 * t, 1.0 + 0.8 * t, 1.4),
            Vector3::new(0.1 * t, 1.0 + 0.5 * t, 0.05),
        );
        let mut sources: Vec<(Vector3<f64>, f64)> = vec![(pa, 1.0)];
        sources.extend(
            hyps.iter()
                .filter(|h| h.planes != [5])
                .map(|h| (h.position, 0.5)),
        );
        let mut h = Vec::new();
        for r in &array.positions_body {
            for &f in &array.frequencies {
                let (mut re, mut im) = (0.0, 0.0);
                for (src, gain) in &sources {
                    let p = predicted_path(&pose, src);
                    let u = p.direction.normalize();
                    // 40 dB matched-filter SNR at 1 m, falling with distance.
                    let amp = gain * (1e4 * sigma2 / (27.0 * 128.0)).sqrt() / p.distance;
                    let cycles = f * (p.distance - u.dot(*r)) / c;
                    let (s, co) = (-std::f64::consts::TAU * cycles.fract()).sin_cos();
                    re += amp * co;
                    im += amp * s;
                }
                let sd = (sigma2 / 2.0_f64).sqrt();
                h.push([
                    (re + sd * rng.normal()) as f32,
                    (im + sd * rng.normal()) as f32,
                ]);
            }
        }
        cfrs.push(h);
        poses.push(pose);
    }
    let frames: Vec<FrameChannel<'_>> = cfrs
        .iter()
        .zip(&poses)
        .map(|(h, p)| FrameChannel {
            pose: *p,
            per_pa: vec![(&h[..], Vec::new())],
        })
        .collect();
    let ev = evidence(&ex, sigma2, &[pa], &hyps, &frames, 10.0, 3.0).unwrap();
    for (h, e) in hyps.iter().zip(&ev) {
        println!("{:?}: {e:?}", h.planes);
        assert_eq!(e.tested, 20);
        if h.planes == [5] {
            assert!(e.detected <= 1, "blocked y1 detected: {e:?}");
        } else {
            assert!(e.detected >= 19, "{:?} missed: {e:?}", h.planes);
        }
    }
    // A pose 50 cm off makes the tests miss (the predictions leave the paths' cells).
    let off: Vec<FrameChannel<'_>> = cfrs
        .iter()
        .zip(&poses)
        .map(|(h, p)| FrameChannel {
            pose: Isometry3::from_parts(
                (p.translation.vector + Vector3::new(0.5, -0.4, 0.3)).into(),
                p.rotation,
            ),
            per_pa: vec![(&h[..], Vec::new())],
        })
        .collect();
    let ev_off = evidence(&ex, sigma2, &[pa], &hyps, &off, 10.0, 3.0).unwrap();
    let hits: usize = ev_off.iter().map(|e| e.detected).sum();
    let hits_true: usize = ev.iter().map(|e| e.detected).sum();
    assert!(hits * 2 < hits_true, "{hits} of {hits_true}");
}

#![allow(clippy::unwrap_used, clippy::expect_used)]
//! The radio baselines on room0's simulated channel: fingerprinting recovers the survey
//! positions exactly without shadowing, loses accuracy with it, and MP-SLAM's snapshot bound
//! is finite, below the fingerprinting error, and tightens with angles.

use datasets_synth::radio::{BaseStation, RadioConfig, simulate};
use datasets_synth::trajectory::{TrajectoryOptions, generate};
use fusion::radio_baselines::{
    FingerprintOptions, fingerprint, peb_per_frame, peb_summary, rss_db, survey_grid,
};
use glam::DMat4;

fn four_stations() -> RadioConfig {
    let bs = [
        [0.5, 0.5, 2.16],
        [6.0, 0.5, 2.16],
        [6.0, 4.5, 2.16],
        [0.5, 4.5, 2.16],
    ];
    RadioConfig {
        base_stations: bs
            .iter()
            .enumerate()
            .map(|(id, p)| BaseStation { id, position: *p })
            .collect(),
        max_order: 1,
        subcarriers: 64,
        ..RadioConfig::default()
    }
}

#[test]
fn noiseless_fingerprints_at_survey_points_are_located_exactly() {
    let scene = datasets_synth::Scene::preset("room0", 1).unwrap();
    let opts = FingerprintOptions {
        spacing: 0.5,
        shadowing_db: 0.0,
        k: 1,
        weighted: true,
        ..FingerprintOptions::default()
    };
    // Frames placed on every survey point (the grid at one height), with the simulator's own
    // paths there: each query equals a fingerprint. Points inside furniture, blocked from
    // every station, share the noise-floor fingerprint; those may land on each other.
    let grid = survey_grid(&scene, opts.spacing, opts.margin, [1.3, 1.3]);
    let poses: Vec<DMat4> = grid.iter().map(|p| DMat4::from_translation(*p)).collect();
    let ds = simulate(&scene, &poses, 30.0, &four_stations(), 1).unwrap();
    let r = fingerprint(&scene, &ds, &poses, &opts).unwrap();
    assert_eq!(r.grid_points, grid.len());
    let print = |i: usize| -> Vec<f64> {
        (0..4)
            .map(|b| rss_db(&ds.frames[i].paths, b, ds.noise_variance))
            .collect()
    };
    let mut exact = 0;
    for (i, e) in r.agent_error.iter().enumerate() {
        if *e == 0.0 {
            exact += 1;
            continue;
        }
        let landed = glam::DVec3::from(r.positions[i]);
        let j = grid
            .iter()
            .position(|g| *g == landed)
            .expect("a survey point");
        assert_eq!(
            print(i),
            print(j),
            "point {i} landed on {j} with another fingerprint"
        );
    }
    assert!(
        exact * 10 >= grid.len() * 9,
        "{exact} of {} exact",
        grid.len()
    );
    // k 4 weighted also returns the exact point (a zero RSS distance wins).
    let r4 = fingerprint(&scene, &ds, &poses, &FingerprintOptions { k: 4, ..opts }).unwrap();
    for (a, b) in r.agent_error.iter().zip(&r4.agent_error) {
        assert!(*a != 0.0 || *b == 0.0);
    }
    // Shadowing spoils it, and more of it spoils it more.
    let noisy = |db| {
        fingerprint(
            &scene,
            &ds,
            &poses,
            &FingerprintOptions {
                shadowing_db: db,
                k: 4,
                ..opts
            },
        )
        .unwrap()
        .agent_rmse
    };
    let (a, b) = (noisy(1.0), noisy(8.0));
    assert!(a > 0.0 && b > a, "shadowing 1 dB: {a} m, 8 dB: {b} m");
    // Bad settings are refused with their value.
    let e = fingerprint(
        &scene,
        &ds,
        &poses,
        &FingerprintOptions {
            spacing: 0.0,
            ..opts
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("spacing"), "{e}");
    let e = fingerprint(
        &scene,
        &ds,
        &poses,
        &FingerprintOptions {
            base_stations: Some(5),
            ..opts
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("the sequence has 4"), "{e}");
}

#[test]
fn the_multipath_bound_on_a_trajectory_is_finite_and_beats_fingerprinting() {
    let scene = datasets_synth::Scene::preset("room0", 1).unwrap();
    let poses = generate(&scene, 20, 1, &TrajectoryOptions::default()).unwrap();
    let ds = simulate(&scene, &poses, 30.0, &four_stations(), 1).unwrap();
    let bounds = peb_per_frame(&ds, &poses);
    assert_eq!(bounds.len(), poses.len());
    for (i, b) in bounds.iter().enumerate() {
        assert!(b.paths >= 4, "frame {i}: {} paths", b.paths);
        assert!(b.peb.is_finite() && b.peb > 0.0, "frame {i}: {}", b.peb);
        assert!(b.peb <= b.peb_delay_only, "frame {i}");
        // Millimetres: 2 GHz of band and a 27-element array.
        assert!(b.peb < 0.01, "frame {i}: {} m", b.peb);
    }
    let fp = fingerprint(&scene, &ds, &poses, &FingerprintOptions::default()).unwrap();
    let s = peb_summary(&bounds, &fp.agent_error);
    assert_eq!(s.unbounded_frames, 0);
    assert!(s.rmse_over_peb > 10.0, "RMSE/PEB {}", s.rmse_over_peb);
}

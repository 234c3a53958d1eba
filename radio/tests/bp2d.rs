#![allow(clippy::unwrap_used, clippy::expect_used)]
//! The 2D range-only mode: a generated rectangular room (2 PAs, their first-order VAs,
//! σ = 0.1 m, P_d = 0.95, one clutter measurement per step per PA) and the reference
//! implementation's own scenario.

use radio::BpParams;
use radio::scenario::{RoomSettings, load_reference, rectangular_room, run};

#[test]
fn rectangular_room_converges() {
    // Three independent measurement realisations; each must converge.
    for seed in 1..=3 {
        let scenario = rectangular_room(&RoomSettings {
            seed,
            ..RoomSettings::default()
        });
        let params = BpParams {
            particles: 5000,
            anchor_noise_std: 0.003,
            seed,
            ..BpParams::default()
        };
        let r = run(&scenario, &params, Some(200), [1.0, 2.0]).unwrap();
        let late = &r.errors[100..];
        let late_rmse = (late.iter().map(|e| e * e).sum::<f64>() / late.len() as f64).sqrt();
        let late_max = late.iter().copied().fold(0.0, f64::max);
        println!(
            "seed {seed}: rmse after step 100 {late_rmse:.3} m (max {late_max:.3}), detected {:?} of {:?}, OSPA(c=1,p=2) {:?}, {:.1} ms/step",
            r.detected, r.true_vas, r.ospa, r.step_ms_median
        );
        assert!(
            late_rmse < 0.2,
            "seed {seed}: agent rmse after step 100 {late_rmse}"
        );
        assert!(
            late_max < 0.35,
            "seed {seed}: agent max error after step 100 {late_max}"
        );
        let found: usize = r.detected.iter().sum();
        assert!(found >= 6, "seed {seed}: only {found} of 8 VAs detected");
    }
}

#[test]
fn an_empty_step_is_a_missed_detection() {
    let scenario = rectangular_room(&RoomSettings {
        steps: 60,
        ..RoomSettings::default()
    });
    let mut filter = radio::BpSlam::new(
        BpParams {
            particles: 2000,
            ..BpParams::default()
        },
        2,
        &scenario.pas,
        scenario.prior,
    )
    .unwrap();
    for k in 1..60 {
        let meas: &[radio::Measurement] = if (20..25).contains(&k) {
            &[]
        } else {
            &scenario.measurements[k]
        };
        let rep = filter
            .step(&radio::StepInput {
                dt: 1.0,
                orientation: None,
                measurements: meas,
                displacement: None,
            })
            .unwrap();
        assert!(rep.position.iter().all(|v| v.is_finite()), "step {k}");
    }
    let err = filter.position().distance(scenario.trajectory[59]);
    assert!(err < 0.5, "error after a 5-step outage: {err}");
}

#[test]
fn bad_step_input_is_refused() {
    let mut filter = radio::BpSlam::new(
        BpParams {
            particles: 100,
            ..BpParams::default()
        },
        2,
        &[glam::DVec3::ZERO],
        radio::AgentPrior {
            position: glam::DVec3::new(1.0, 1.0, 0.0),
            position_radius: 0.1,
            velocity: glam::DVec3::ZERO,
            velocity_radius: 0.01,
        },
    )
    .unwrap();
    let m = |pa: usize, d: f64| radio::Measurement {
        pa,
        distance: d,
        var_distance: 0.01,
        aoa: None,
        amplitude: None,
    };
    let e = filter
        .step(&radio::StepInput {
            dt: 1.0,
            orientation: None,
            measurements: &[m(3, 1.0)],
            displacement: None,
        })
        .unwrap_err();
    assert!(e.to_string().contains("unknown PA index 3"), "{e}");
    let e = filter
        .step(&radio::StepInput {
            dt: 1.0,
            orientation: None,
            measurements: &[m(0, f64::NAN)],
            displacement: None,
        })
        .unwrap_err();
    assert!(e.to_string().contains("distance NaN"), "{e}");
}

#[test]
fn reference_scenario_side_by_side() {
    // The reference's 2D scenario with exactly the measurements it consumed; first 200 steps.
    // The reference reached a mean agent error of 6.4 cm with 10 000 particles on these steps
    // and found all 9 VAs (reference_results.json).
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/datasets/bp-slam-2d/scenario.json"
    );
    let (scenario, params) = load_reference(std::path::Path::new(path), 5000)
        .expect("shared/datasets/bp-slam-2d/scenario.json beside the repository");
    assert_eq!(scenario.trajectory.len(), 900);
    assert_eq!(scenario.vas.iter().map(Vec::len).sum::<usize>(), 11);
    let r = run(&scenario, &params, Some(200), [10.0, 1.0]).unwrap();
    println!(
        "reference scenario, 200 steps, 5000 particles: mean error {:.3} m, rmse {:.3}, detected {:?} of {:?}, OSPA(c=10,p=1) {:?}, {:.1} ms/step",
        r.mean, r.rmse, r.detected, r.true_vas, r.ospa, r.step_ms_median
    );
    assert!(r.mean < 0.15, "mean agent error {}", r.mean);
    let found: usize = r.detected.iter().sum();
    assert!(found >= 8, "detected {found} of 9 VAs");
}

#[test]
fn odometry_displacement_drives_the_prediction() {
    // No measurements: the prediction alone moves the agent. With a displacement input it
    // moves by the displacement (the velocity prior is zero); without, it stays put.
    let make = || {
        radio::BpSlam::new(
            BpParams {
                particles: 2000,
                ..BpParams::default()
            },
            3,
            &[glam::DVec3::ZERO],
            radio::AgentPrior {
                position: glam::DVec3::new(1.0, 1.0, 1.0),
                position_radius: 0.01,
                velocity: glam::DVec3::ZERO,
                velocity_radius: 0.001,
            },
        )
        .unwrap()
    };
    let step = |f: &mut radio::BpSlam, d: Option<radio::Displacement>| {
        f.step(&radio::StepInput {
            dt: 0.1,
            orientation: None,
            measurements: &[],
            displacement: d,
        })
    };
    let (mut with, mut without) = (make(), make());
    let d = radio::Displacement {
        delta: glam::DVec3::new(0.05, -0.02, 0.01),
        std: 0.001,
    };
    for _ in 0..10 {
        step(&mut with, Some(d)).unwrap();
        step(&mut without, None).unwrap();
    }
    let moved = with.position() - glam::DVec3::new(1.0, 1.0, 1.0);
    assert!(
        moved.distance(d.delta * 10.0) < 0.005,
        "moved {moved:?}, expected {:?}",
        d.delta * 10.0
    );
    assert!(without.position().distance(glam::DVec3::new(1.0, 1.0, 1.0)) < 0.01);
    // A non-finite displacement is refused.
    let bad = radio::Displacement {
        delta: glam::DVec3::new(f64::NAN, 0.0, 0.0),
        std: 0.001,
    };
    let e = step(&mut with, Some(bad)).unwrap_err();
    assert!(e.to_string().contains("displacement"), "{e}");
}

fn reference_scenario() -> (radio::scenario::Scenario, radio::BpParams) {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/datasets/bp-slam-2d/scenario.json"
    );
    load_reference(
        std::path::Path::new(path),
        radio::BpParams::default().particles,
    )
    .expect("shared/datasets/bp-slam-2d/scenario.json beside the repository")
}

/// The whole 900-step reference run at the default configuration (10 000 particles, seed 1).
/// Measured: agent RMSE 5.3 cm with the least-squares refinement (the default; the same with
/// every state free, before the 300-step window), 11.2 cm without it and 16.2 cm without the
/// VA spread floor either, against the reference's 12.5 cm at 100 000 particles.
#[test]
fn reference_scenario_full_run_beats_the_earlier_default() {
    let (scenario, params) = reference_scenario();
    let r = run(&scenario, &params, None, [10.0, 1.0]).unwrap();
    println!(
        "reference scenario, 900 steps, {} particles: agent RMSE {:.4} m, final {:.4}, detected {:?}",
        params.particles, r.rmse, r.last, r.detected
    );
    assert!(r.rmse < 0.08, "agent RMSE {} m", r.rmse);
    assert!(r.last < 0.5, "final error {} m", r.last);
    assert!(r.ospa.iter().all(|o| *o < 0.15), "OSPA {:?}", r.ospa);
}

/// Fresh draw 14 of the reference scenario's measurements (its own statistics): the draw on
/// which an earlier default did worst of 20 (agent RMSE 19.7 cm; 14.0 cm before the
/// least-squares refinement, 5.7 cm with it, 5.6 cm with its 300-step window).
#[test]
fn a_hard_fresh_draw_keeps_the_agent() {
    let (scenario, params) = reference_scenario();
    let stats = scenario.stats.expect("the file states its statistics");
    assert_eq!(stats.detection_probability, 0.95);
    let draw = scenario.redraw(&stats, 14);
    assert_eq!(draw.measurements.len(), scenario.measurements.len());
    assert_ne!(draw.measurements[5], scenario.measurements[5]);
    // The same seed draws the same measurements.
    assert_eq!(scenario.redraw(&stats, 14).measurements, draw.measurements);
    let r = run(&draw, &params, None, [10.0, 1.0]).unwrap();
    let max = r.errors.iter().copied().fold(0.0, f64::max);
    println!(
        "draw 14, 900 steps: agent RMSE {:.4} m, max {:.4}, final {:.4}, detected {:?}",
        r.rmse, max, r.last, r.detected
    );
    assert!(r.rmse < 0.08, "agent RMSE {} m", r.rmse);
    assert!(r.last < 0.5, "final error {} m", r.last);
}

/// The first 300 steps of the reference scenario at 2000 particles: the default (with the
/// least-squares refinement) against the landed default before it (`refine_iterations` 0).
#[test]
fn the_refinement_beats_the_filter_alone_on_a_short_run() {
    let (scenario, params) = reference_scenario();
    let params = BpParams {
        particles: 2000,
        ..params
    };
    let new = run(&scenario, &params, Some(300), [10.0, 1.0]).unwrap();
    let old = run(
        &scenario,
        &BpParams {
            refine_iterations: 0,
            ..params.clone()
        },
        Some(300),
        [10.0, 1.0],
    )
    .unwrap();
    println!(
        "300 steps, 2000 particles: agent RMSE {:.4} m with the refinement, {:.4} m without; OSPA {:?} / {:?}",
        new.rmse, old.rmse, new.ospa, old.ospa
    );
    // Measured: 6.6 cm and OSPA [0.04, 0.12] m with it; 8.7 cm and [0.60, 0.45] m without.
    assert!(new.rmse < 0.075, "agent RMSE {} m", new.rmse);
    assert!(old.rmse > 0.075, "the filter alone: {} m", old.rmse);
    assert!(new.ospa.iter().all(|o| *o < 0.2), "OSPA {:?}", new.ospa);
    assert!(
        old.ospa.iter().all(|o| *o > 0.2),
        "the filter alone: {:?}",
        old.ospa
    );
}

/// A VA that comes into view late (after the undetected-VA intensity has decayed to the birth
/// intensity) is born and detected: its new PVA starts under the prune threshold (about 2e-5
/// at the reference's birth intensity) and is kept through its first update
/// (`birth_prune_threshold`), then rises with every detection. With the reference's single
/// threshold it is never born.
#[test]
fn a_va_that_comes_into_view_late_is_born() {
    use glam::DVec3;
    let pa = DVec3::new(0.0, 0.0, 0.0);
    let va = DVec3::new(-3.0, 4.0, 0.0);
    let start = DVec3::new(2.0, -1.0, 0.0);
    let velocity = DVec3::new(0.0, 0.5, 0.0);
    let run_with = |params: BpParams| {
        let mut f = radio::BpSlam::new(
            params,
            2,
            &[pa],
            radio::AgentPrior {
                position: start,
                position_radius: 0.05,
                velocity,
                velocity_radius: 0.01,
            },
        )
        .unwrap();
        let mut late_detected = Vec::new();
        for k in 1..=60 {
            let x = start + velocity * (k as f64 * 0.1);
            let m = |d: f64| radio::Measurement {
                pa: 0,
                distance: d,
                var_distance: 0.01,
                aoa: None,
                amplitude: None,
            };
            let mut meas = vec![m(x.distance(pa))];
            if k > 30 {
                meas.push(m(x.distance(va)));
            }
            f.step(&radio::StepInput {
                dt: 0.1,
                orientation: None,
                measurements: &meas,
                displacement: None,
            })
            .unwrap();
            late_detected = f
                .detected()
                .into_iter()
                .filter(|v| !v.is_pa && v.born >= 30)
                .collect::<Vec<_>>();
        }
        late_detected
    };
    let base = BpParams {
        particles: 2000,
        ..BpParams::default()
    };
    assert!(base.birth_prune_threshold < base.prune_threshold);
    let born = run_with(base.clone());
    assert_eq!(born.len(), 1, "default: {born:?}");
    let single = run_with(BpParams {
        birth_prune_threshold: base.prune_threshold,
        ..base
    });
    assert!(single.is_empty(), "single threshold: {single:?}");
}

/// A short hard draw: fresh draw 2 of the reference scenario, 400 steps at 2000 particles.
/// Two VAs of PA 0, (0.5, 10.09) and (−1.12, 7.0), have ranges that cross on a slow stretch
/// of the walk (near step 140); the filter's PVAs swap there and, without the refinement's
/// swap at crossings, both settle between the two (0.9 and 1.3 m off at step 400, and one
/// still lost at step 900 in `mipslam bench radio --draws 20` before it).
#[test]
fn a_short_hard_draw_undoes_a_swap_at_a_range_crossing() {
    let (scenario, params) = reference_scenario();
    let stats = scenario.stats.expect("the file states its statistics");
    let draw = scenario.redraw(&stats, 2);
    let params = BpParams {
        particles: 2000,
        ..params
    };
    let crossing = [scenario.vas[0][4], scenario.vas[0][5]];
    assert!(crossing[0].distance(glam::DVec3::new(0.5, 10.094, 0.0)) < 0.01);
    let errors = |p: &BpParams| {
        let r = run(&draw, p, Some(400), [10.0, 1.0]).unwrap();
        let e: Vec<f64> = crossing
            .iter()
            .map(|t| {
                r.final_vas[0]
                    .iter()
                    .map(|v| glam::DVec3::from(*v).distance(*t))
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        (r.rmse, e)
    };
    let (rmse, with) = errors(&params);
    let (_, without) = errors(&BpParams {
        refine_swap_every: 0,
        ..params.clone()
    });
    println!(
        "draw 2, 400 steps: agent RMSE {rmse:.4} m; the two VAs {with:?} m off, {without:?} m without the swap"
    );
    assert!(rmse < 0.08, "agent RMSE {rmse} m");
    assert!(with.iter().all(|e| *e < 0.15), "with the swap: {with:?}");
    assert!(without.iter().any(|e| *e > 0.5), "without: {without:?}");
}

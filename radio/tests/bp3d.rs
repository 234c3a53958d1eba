#![allow(clippy::unwrap_used, clippy::expect_used)]
//! The 3D filter on hand-made walks with range + angle-of-arrival measurements: the first fix
//! near a base station, and a VA that leaves view.

use glam::{DMat3, DVec3};
use radio::measurement::aoa_of;
use radio::{AgentPrior, Aoa, BpParams, BpSlam, Measurement, StepInput};

const DT: f64 = 1.0 / 30.0;

/// The path from `a` (the PA, or a VA of PA 0) to a receiver at `x` with body-to-world `rot`:
/// exact, with a reported 1 mm range and 0.18° angle standard deviation.
fn path(a: DVec3, x: DVec3, rot: DMat3) -> Measurement {
    let (az, el) = aoa_of(rot.transpose() * (a - x));
    Measurement {
        pa: 0,
        distance: (a - x).length(),
        var_distance: 1e-6,
        aoa: Some(Aoa {
            az,
            el,
            var_az: 1e-5,
            var_el: 1e-5,
        }),
        amplitude: None,
    }
}

/// A straight walk from `start` at velocity `v` past the PA `pa`, seen every step, and the
/// VAs `vas` (position, steps in view from the start); returns the filter after `steps`.
fn walk(
    params: BpParams,
    prior: AgentPrior,
    pa: DVec3,
    vas: &[(DVec3, usize)],
    (start, v): (DVec3, DVec3),
    rot: DMat3,
    steps: usize,
) -> BpSlam {
    let mut f = BpSlam::new(params, 3, &[pa], prior).unwrap();
    for k in 0..steps {
        let x = start + v * (k as f64 * DT);
        let mut meas = vec![path(pa, x, rot)];
        meas.extend(
            vas.iter()
                .filter(|(_, seen)| k < *seen)
                .map(|(a, _)| path(*a, x, rot)),
        );
        f.step(&StepInput {
            dt: DT,
            orientation: Some(rot),
            measurements: &meas,
            displacement: None,
        })
        .unwrap();
    }
    f
}

/// A receiver 0.67 m from its base station, a prior ball of 0.3 m, the line of sight only with
/// millimetre range and sub-degree angles (the room1 seed 2 start, where the filter lost the
/// agent before any VA was born): error of the particle mean after 15 steps.
fn first_fix_error(first_fix_proposal: bool) -> f64 {
    let pa = DVec3::new(0.5, 0.5, 2.08);
    let start = DVec3::new(0.73, 0.76, 1.5);
    let v = DVec3::new(0.3, 0.08, 0.0);
    // The particle filter alone: the refinement would place a line-of-sight-only agent
    // exactly whatever its particles did.
    let params = BpParams {
        first_fix_proposal,
        refine_iterations: 0,
        ..BpParams::indoor_3d()
    };
    let prior = AgentPrior {
        position: start + DVec3::new(0.05, -0.04, 0.03),
        position_radius: 0.3,
        velocity: DVec3::ZERO,
        velocity_radius: 0.1,
    };
    let rot = DMat3::from_rotation_z(0.8) * DMat3::from_rotation_x(-1.2);
    let f = walk(params, prior, pa, &[], (start, v), rot, 15);
    f.position().distance(start + v * (14.0 * DT))
}

#[test]
fn the_first_fix_is_not_lost_near_the_base_station() {
    let with = first_fix_error(true);
    let without = first_fix_error(false);
    println!("error after 15 steps: {with:.4} m with the proposal, {without:.4} m without");
    assert!(with < 0.02, "with the first-fix proposal: {with} m");
    assert!(without > 2.0 * with, "without: {without} m, with: {with} m");
}

#[test]
fn a_va_out_of_view_stays_in_the_map() {
    // 100 steps past a base station and the VA of one wall, in view for the first 60 only.
    let pa = DVec3::new(0.0, 0.0, 2.0);
    let va = DVec3::new(0.0, 6.0, 2.0);
    let start = DVec3::new(1.0, 1.0, 1.5);
    let v = DVec3::new(0.3, 0.1, 0.0);
    let prior = AgentPrior {
        position: start,
        position_radius: 0.05,
        velocity: v,
        velocity_radius: 0.05,
    };
    let rot = DMat3::from_rotation_z(0.3) * DMat3::from_rotation_x(-1.4);
    let map = |params| walk(params, prior, pa, &[(va, 60)], (start, v), rot, 100).detected();
    let kept = map(BpParams::indoor_3d());
    assert_eq!(kept.len(), 1, "{kept:?}");
    assert!(kept[0].retired);
    let err = DVec3::from(kept[0].position).distance(va);
    assert!(err < 0.05, "retired VA {err} m off");
    // Without retiring, the filter forgets it within a few steps of losing sight.
    let forgotten = map(BpParams {
        retire_min_steps: 0,
        ..BpParams::indoor_3d()
    });
    assert!(forgotten.is_empty(), "{forgotten:?}");
}

#![allow(clippy::unwrap_used, clippy::expect_used)]
//! The first fix in 3D: a receiver 0.67 m from its base station, a prior ball of 0.3 m, a
//! line of sight with millimetre range and sub-degree angles (the room1 seed 2 start, where
//! the filter lost the agent before any VA was born).

use glam::{DMat3, DVec3};
use radio::measurement::aoa_of;
use radio::{AgentPrior, Aoa, BpParams, BpSlam, Measurement, StepInput};

/// Error of the agent's particle mean after 15 steps of walking 0.3 m/s with the line of sight only.
fn error_after_walk(first_fix_proposal: bool) -> f64 {
    let pa = DVec3::new(0.5, 0.5, 2.08);
    let start = DVec3::new(0.73, 0.76, 1.5);
    let v = DVec3::new(0.3, 0.08, 0.0);
    let dt = 1.0 / 30.0;
    let rot = DMat3::from_rotation_z(0.8) * DMat3::from_rotation_x(-1.2);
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
    let mut f = BpSlam::new(params, 3, &[pa], prior).unwrap();
    let mut err = 0.0;
    for k in 0..15 {
        let x = start + v * (k as f64 * dt);
        let (az, el) = aoa_of(rot.transpose() * (pa - x));
        let m = Measurement {
            pa: 0,
            distance: (pa - x).length(),
            var_distance: 1e-6,
            aoa: Some(Aoa {
                az,
                el,
                var_az: 1e-5,
                var_el: 1e-5,
            }),
            amplitude: None,
        };
        f.step(&StepInput {
            dt,
            orientation: Some(rot),
            measurements: &[m],
            displacement: None,
        })
        .unwrap();
        err = f.position().distance(x);
    }
    err
}

#[test]
fn the_first_fix_is_not_lost_near_the_base_station() {
    let with = error_after_walk(true);
    let without = error_after_walk(false);
    println!("error after 15 steps: {with:.4} m with the proposal, {without:.4} m without");
    assert!(with < 0.02, "with the first-fix proposal: {with} m");
    assert!(without > 2.0 * with, "without: {without} m, with: {with} m");
}

#![allow(clippy::unwrap_used, clippy::expect_used)]
//! A VA that leaves view stays in the 3D map (retired) instead of being forgotten.

use glam::{DMat3, DVec3};
use radio::measurement::aoa_of;
use radio::{AgentPrior, Aoa, BpParams, BpSlam, Measurement, StepInput, VaEstimate};

/// 100 steps past a base station and the VA of one wall, which is in view for the first 60
/// steps only; returns the detected VAs at the end.
fn walk(params: BpParams) -> Vec<VaEstimate> {
    let pa = DVec3::new(0.0, 0.0, 2.0);
    let va = DVec3::new(0.0, 6.0, 2.0);
    let start = DVec3::new(1.0, 1.0, 1.5);
    let v = DVec3::new(0.3, 0.1, 0.0);
    let dt = 1.0 / 30.0;
    let rot = DMat3::from_rotation_z(0.3) * DMat3::from_rotation_x(-1.4);
    let prior = AgentPrior {
        position: start,
        position_radius: 0.05,
        velocity: v,
        velocity_radius: 0.05,
    };
    let mut f = BpSlam::new(params, 3, &[pa], prior).unwrap();
    let path = |a: DVec3, x: DVec3| {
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
    };
    for k in 0..100 {
        let x = start + v * (k as f64 * dt);
        let mut meas = vec![path(pa, x)];
        if k < 60 {
            meas.push(path(va, x));
        }
        f.step(&StepInput {
            dt,
            orientation: Some(rot),
            measurements: &meas,
            displacement: None,
        })
        .unwrap();
    }
    f.detected()
}

#[test]
fn a_va_out_of_view_stays_in_the_map() {
    let va = DVec3::new(0.0, 6.0, 2.0);
    let kept = walk(BpParams::indoor_3d());
    assert_eq!(kept.len(), 1, "{kept:?}");
    assert!(kept[0].retired);
    let err = DVec3::from(kept[0].position).distance(va);
    assert!(err < 0.05, "retired VA {err} m off");
    // Without retiring, the filter forgets it within a few steps of losing sight.
    let forgotten = walk(BpParams {
        retire_min_steps: 0,
        ..BpParams::indoor_3d()
    });
    assert!(forgotten.is_empty(), "{forgotten:?}");
}

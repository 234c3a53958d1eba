#![allow(clippy::unwrap_used, clippy::expect_used)]
//! MP-SLAM on room0's simulated radio channel (one base station, 3D range + AoA), short
//! versions of the acceptance runs with their thresholds.

use datasets_synth::radio::{RadioConfig, simulate};
use datasets_synth::trajectory::{TrajectoryOptions, generate};
use fusion::radio_run::{RunOptions, evaluate, run_filter, true_path_measurements, true_vas};
use radio::BpParams;

fn room0(frames: usize) -> (datasets_synth::radio::RadioDataset, Vec<glam::DMat4>) {
    scene_run("room0", 1, frames)
}

fn scene_run(
    preset: &str,
    seed: u64,
    frames: usize,
) -> (datasets_synth::radio::RadioDataset, Vec<glam::DMat4>) {
    let scene = datasets_synth::Scene::preset(preset, seed).unwrap();
    let poses = generate(&scene, frames, seed, &TrajectoryOptions::default()).unwrap();
    let ds = simulate(&scene, &poses, 30.0, &RadioConfig::default(), seed).unwrap();
    (ds, poses)
}

/// MPCs extracted from the simulated CFR with the default extractor.
fn extracted(
    ds: &datasets_synth::radio::RadioDataset,
    poses: &[glam::DMat4],
) -> radio::Measurements {
    fusion::radio_run::extracted_measurements(ds, poses, &radio::mpc::MpcParams::default(), None)
        .unwrap()
}

/// Filters `meas` with `particles` particles (orientation + 0.5° per axis) and scores the run;
/// prints the figures under `label`.
fn filter_and_score(
    ds: &datasets_synth::radio::RadioDataset,
    poses: &[glam::DMat4],
    meas: &radio::Measurements,
    particles: usize,
    label: &str,
) -> (
    fusion::radio_run::RadioMetrics,
    fusion::radio_run::FilterRun,
) {
    let opts = RunOptions {
        params: BpParams {
            particles,
            ..BpParams::indoor_3d()
        },
        prior_radius: 0.3,
        prior_speed: 0.1,
        orientation_noise: 0.5f64.to_radians(),
        seed: 1,
    };
    let run = run_filter(meas, poses, &opts, |_, _| {}).unwrap();
    let truth = true_vas(ds, 30);
    let m = evaluate(&run, poses, &truth, 30, 20, 1.0, 2.0);
    println!(
        "{label}: agent RMSE after 20 frames {:.3} m (max {:.3}), {} detected of {} true VAs, OSPA {:.3} m (first order {:.3}), GOSPA missed {} false {}, {:.1} ms/step",
        m.agent_rmse_after_skip,
        m.agent_max_after_skip,
        m.detected,
        m.true_vas,
        m.ospa,
        m.ospa_first_order,
        m.gospa.missed,
        m.gospa.false_,
        m.step_ms_median
    );
    (m, run)
}

#[test]
fn room0_true_mpcs() {
    let (ds, poses) = room0(200);
    let meas = true_path_measurements(&ds, &poses, 0.01, 1f64.to_radians(), 1);
    let (m, _) = filter_and_score(&ds, &poses, &meas, 1000, "true MPCs");
    assert!(
        m.agent_rmse_after_skip <= 0.10,
        "agent RMSE {}",
        m.agent_rmse_after_skip
    );
    for f in &m.first_order {
        assert!(
            f.error.is_some(),
            "first-order VA {} (visible {} frames) missed",
            f.id,
            f.visible_frames
        );
    }
    assert!(m.ospa <= 0.3, "OSPA {}", m.ospa);
    // The final map is mostly right, not a cloud of guesses.
    assert!(m.gospa.false_ <= 2, "{} false VAs", m.gospa.false_);
}

#[test]
fn room0_extracted_mpcs() {
    // The acceptance run in short: 200 frames, one base station, measurements from the MPC
    // extractor, the camera orientation with 0.5° noise per axis as input.
    let (ds, poses) = room0(200);
    let meas = extracted(&ds, &poses);
    let x = fusion::radio_run::extraction_stats(&meas, &ds);
    for o in &x.orders {
        println!(
            "order {}: detected {:.3} of {}, distance RMSE {:.2} cm, az {:.2}°, el {:.2}°",
            o.order,
            o.detection_rate,
            o.true_paths,
            100.0 * o.distance_rmse,
            o.az_rmse_deg,
            o.el_rmse_deg
        );
    }
    assert!(x.orders[0].detection_rate > 0.99 && x.orders[1].detection_rate > 0.95);
    let (m, run) = filter_and_score(&ds, &poses, &meas, 2000, "extracted MPCs");
    // Measured: 0.61 cm (the aim is 2.5 cm; 0.90 cm before the least-squares
    // refinement), OSPA 0.36 m with 2 VAs missed and 3 false. The map's OSPA is bounded by
    // the extractor here: the far VAs 1 m apart at 12 m merge into one path (0.2–0.34 m off),
    // and the retired VAs that leave view include ghosts of merged floor paths. Before the
    // refinement and the retired VAs: 0.256 m on this seed, 0.38–1.0 m on the other seven
    // sequences of the note's table (0.34–0.48 m then). On the walk with the gliding gaze:
    // 2.1 cm, OSPA 0.455 m (4 missed, 2 false).
    assert!(
        m.agent_rmse_after_skip <= 0.025,
        "agent RMSE {}",
        m.agent_rmse_after_skip
    );
    for f in &m.first_order {
        assert!(
            f.error.is_some(),
            "first-order VA {} (visible {} frames) missed",
            f.id,
            f.visible_frames
        );
    }
    assert!(m.ospa <= 0.5, "OSPA {}", m.ospa);
    // The wall-image map: the walls the filter's VAs propose, placed by the channel, and
    // their mirror images tested in every frame. Judged on the walls the walk's channel shows:
    // on this walk the wall x = 6.5 m reflects the base station to no position of the walk
    // (its first-order VA is visible in 0 frames), so it cannot be placed and is not in the
    // map; of the 4 double bounces through it the map holds 2, found by the other walls'
    // images (see `fusion::va_map::filter_walls`, "a side without its first-order VA").
    // Measured: 19 VAs on 5 walls, none false, the 2 missed both through that wall, RMS
    // error of the 19 2.5 cm (the filter's own map above: OSPA 0.455 m). On the walk before
    // the gliding gaze, where that wall's path was visible in all 200 frames: all 24 VAs on
    // the 6 walls, none false, OSPA 0.028 m.
    let truth = true_vas(&ds, 30);
    let seen: Vec<usize> = ds
        .vas
        .iter()
        .filter(|v| v.order == 1 && v.visible_frames >= 30)
        .map(|v| v.surfaces[0])
        .collect();
    let through_unseen = truth
        .iter()
        .filter(|t| {
            !t.ids.iter().any(|id| {
                ds.vas
                    .iter()
                    .find(|v| v.bs == t.bs && v.id == *id)
                    .is_some_and(|v| v.surfaces.iter().all(|s| seen.contains(s)))
            })
        })
        .count();
    let ex = fusion::radio_run::radio_extractor(&ds, &radio::mpc::MpcParams::default()).unwrap();
    let map = fusion::radio_run::filter_va_map(
        &ds,
        &meas,
        &run,
        &ex,
        &fusion::va_map::VaMapConfig::default(),
    )
    .unwrap();
    let w = fusion::radio_run::WallMapMetrics::score(&map, &truth, 1.0, 2.0, 0.0);
    let rms = w.gospa.localisation / (w.gospa.assigned.max(1) as f64).sqrt();
    println!(
        "wall-image map: {} VAs on {} walls ({} of the {} surfaces with a first-order path), OSPA {:.3} m, missed {} false {} ({} true VAs through a wall without one), RMS error of the found {:.4} m",
        w.vas,
        w.walls,
        seen.len(),
        ds.surfaces.len(),
        w.ospa,
        w.gospa.missed,
        w.gospa.false_,
        through_unseen,
        rms
    );
    assert_eq!(w.walls, seen.len(), "the walls the channel shows");
    assert_eq!(w.gospa.false_, 0, "false VAs in the wall-image map");
    assert!(
        w.gospa.missed <= through_unseen,
        "{} missed, {through_unseen} through a wall the channel never shows",
        w.gospa.missed
    );
    assert!(rms <= 0.05, "wall-image map: RMS error {rms} m");
}

/// room0 seed 2, one base station, extracted MPCs: the earlier default locked onto the agent's
/// error at the first frames (VAs born from the 30 cm prior pulled the agent back to it; the
/// first fix is sharper than 2000 particles in a 30 cm ball can represent) and ended 10–14 cm
/// off; the tempered first fix and births after the line of sight has localised the agent
/// keep it within a few centimetres.
#[test]
fn an_unseen_seed_keeps_the_agent_within_centimetres() {
    let (ds, poses) = scene_run("room0", 2, 100);
    let meas = extracted(&ds, &poses);
    let (m, _) = filter_and_score(&ds, &poses, &meas, 2000, "room0 seed 2, extracted MPCs");
    assert!(m.agent_rmse <= 0.04, "agent RMSE {}", m.agent_rmse);
}

/// room1 seed 2 starts 0.67 m from the base station: the landed filter lost the agent from
/// frame 5 (4.2 m RMSE over 200 frames, no VA found), because the 30 cm prior ball held no
/// particle within the line of sight's millimetres. The first-fix proposal keeps it.
#[test]
fn a_start_near_the_base_station_keeps_the_agent() {
    let (ds, poses) = scene_run("room1", 2, 60);
    let meas = extracted(&ds, &poses);
    let (m, _) = filter_and_score(&ds, &poses, &meas, 2000, "room1 seed 2, extracted MPCs");
    assert!(m.agent_rmse <= 0.03, "agent RMSE {}", m.agent_rmse);
}

//! Timing of the MPC extractor on the simulator's room0 channel (seed 1, default radio
//! configuration: 27 antennas × 256 subcarriers): `cargo run --release -p radio --example
//! mpc_bench [frames] [repetitions]`. Prints the milliseconds per frame on one thread and with
//! `extract_frames` (rayon over frames).
#![allow(clippy::unwrap_used)]

use datasets_synth::radio::simulate;
use datasets_synth::trajectory::{TrajectoryOptions, generate};
use datasets_synth::{RadioConfig, Scene};
use glam::DVec3;
use radio::mpc::{ArrayModel, Extractor, MpcParams};
use std::time::Instant;

fn main() {
    let arg = |i: usize, d: usize| {
        std::env::args()
            .nth(i)
            .map(|s| s.parse().unwrap())
            .unwrap_or(d)
    };
    let (frames, reps) = (arg(1, 20), arg(2, 5));
    let scene = Scene::preset("room0", 1).unwrap();
    let opts = TrajectoryOptions::default();
    let poses = generate(&scene, frames * 10, 1, &opts).unwrap();
    let subset: Vec<_> = poses.iter().step_by(10).copied().collect();
    let ds = simulate(&scene, &subset, opts.fps, &RadioConfig::default(), 1).unwrap();
    let cfg = &ds.config;
    let array = ArrayModel {
        positions_body: cfg
            .array
            .positions_body
            .iter()
            .map(|p| DVec3::from(*p))
            .collect(),
        frequencies: cfg.frequencies(),
        speed_of_light: cfg.speed_of_light,
    };
    let ex = Extractor::new(&array, &MpcParams::default()).unwrap();
    let sigma2 = ds.noise_variance;
    let mut components = 0;
    let start = Instant::now();
    for _ in 0..reps {
        for f in 0..ds.num_frames() {
            components += ex.extract(ds.cfr(f, 0), sigma2).unwrap().len();
        }
    }
    let n = (reps * ds.num_frames()) as f64;
    let single = start.elapsed().as_secs_f64() * 1e3 / n;
    let start = Instant::now();
    for _ in 0..reps {
        ex.extract_frames(&ds.cfr, sigma2).unwrap();
    }
    let parallel = start.elapsed().as_secs_f64() * 1e3 / n;
    println!(
        "room0: {} frames x {reps}: {:.1} true paths, {:.1} components per frame; {single:.2} ms \
         per frame on one thread, {parallel:.2} ms per frame with extract_frames on {} threads",
        ds.num_frames(),
        ds.frames.iter().map(|f| f.paths.len()).sum::<usize>() as f64 / ds.num_frames() as f64,
        components as f64 / n,
        rayon::current_num_threads()
    );
}

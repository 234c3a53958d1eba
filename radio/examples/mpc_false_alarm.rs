//! Calibration of the detection threshold: on noise-only CFRs of the simulator's default array
//! (27-element half-wavelength cube at 7 GHz, 256 subcarriers over 1 GHz), the observed
//! probability that the first search's statistic exceeds η, against the expected Euler
//! characteristic the threshold is solved from. `cargo run --release -p radio --example
//! mpc_false_alarm [frames]`.
#![allow(clippy::unwrap_used)]

use glam::DVec3;
use radio::mpc::{ArrayModel, Extractor, MpcParams};
use radio::rng::Rng;

fn main() {
    let frames: u64 = std::env::args()
        .nth(1)
        .map(|s| s.parse().unwrap())
        .unwrap_or(2000);
    let c = 299_792_458.0;
    let s = c / 14e9;
    let mut positions = Vec::new();
    for iz in 0..3 {
        for iy in 0..3 {
            for ix in 0..3 {
                positions.push(DVec3::new(
                    (ix as f64 - 1.0) * s,
                    (iy as f64 - 1.0) * s,
                    (iz as f64 - 1.0) * s,
                ));
            }
        }
    }
    let df = 1e9 / 256.0;
    let array = ArrayModel::uniform(positions, 7e9 - 127.5 * df, df, 256, c);
    let default = Extractor::new(&array, &MpcParams::default()).unwrap();
    // A low threshold and a single search: the reported SNR of the one component is the
    // statistic T of the first search.
    let params = MpcParams {
        pfa: 0.99,
        max_components: 1,
        refine_sweeps: 0,
        ..Default::default()
    };
    let ex = Extractor::new(&array, &params).unwrap();
    let start = std::time::Instant::now();
    let mut t = Vec::new();
    for k in 0..frames {
        let mut rng = Rng::new(99, k);
        let h: Vec<[f32; 2]> = (0..27 * 256)
            .map(|_| {
                let sd = 0.5f64.sqrt();
                [(sd * rng.normal()) as f32, (sd * rng.normal()) as f32]
            })
            .collect();
        let m = ex.extract(&h, 1.0).unwrap();
        t.push(m.first().map_or(0.0, |m| m.snr));
    }
    println!(
        "{frames} noise-only frames, {:.2} ms each; curvatures {:?}; default threshold {:.2} \
         (pfa {})",
        start.elapsed().as_secs_f64() * 1e3 / frames as f64,
        default.curvatures(),
        default.threshold(),
        default.params().pfa
    );
    println!("  eta   observed P(T > eta)   expected Euler characteristic");
    for eta in [12.0, 13.0, 14.0, 15.0, 16.0, 17.0, 18.0, 19.0, 20.0] {
        let p = t.iter().filter(|&&v| v > eta).count() as f64 / frames as f64;
        println!(
            "{eta:5.1}   {p:19.5}   {:29.5}",
            ex.false_alarm_probability(eta)
        );
    }
}

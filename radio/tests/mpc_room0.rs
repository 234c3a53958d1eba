#![allow(clippy::unwrap_used, clippy::expect_used)]
//! MPC extraction on the simulator's room0 channel (seed 1, default radio configuration): the
//! extracted components are matched to the true paths by a gated assignment and scored per
//! reflection order.

use datasets_synth::radio::{RadioDataset, RadioPath, simulate};
use datasets_synth::trajectory::{TrajectoryOptions, generate};
use datasets_synth::{RadioConfig, Scene};
use glam::DVec3;
use radio::measurement::aoa_direction;
use radio::mpc::{ArrayModel, Extractor, Mpc, MpcParams};
use std::f64::consts::TAU;
use std::time::Instant;

const C: f64 = 299_792_458.0;

/// Gate of the assignment: distance error, metres, and angle between directions, radians.
const GATE_DISTANCE: f64 = 0.15;
const GATE_ANGLE: f64 = 0.26;

fn array_model(cfg: &RadioConfig) -> ArrayModel {
    ArrayModel {
        positions_body: cfg
            .array
            .positions_body
            .iter()
            .map(|p| DVec3::from(*p))
            .collect(),
        frequencies: cfg.frequencies(),
        speed_of_light: cfg.speed_of_light,
    }
}

fn dataset(frames: usize, every: usize) -> RadioDataset {
    let scene = Scene::preset("room0", 1).unwrap();
    let opts = TrajectoryOptions::default();
    let poses = generate(&scene, frames * every, 1, &opts).unwrap();
    let subset: Vec<_> = poses.iter().step_by(every).copied().collect();
    simulate(&scene, &subset, opts.fps, &RadioConfig::default(), 1).unwrap()
}

fn angle_between(a: DVec3, b: DVec3) -> f64 {
    a.normalize().dot(b.normalize()).clamp(-1.0, 1.0).acos()
}

fn wrap(x: f64) -> f64 {
    (x + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// Greedy gated assignment: pairs (true index, estimate index) in order of increasing
/// normalised cost.
fn assign(paths: &[RadioPath], mpcs: &[Mpc]) -> Vec<(usize, usize)> {
    let mut pairs = Vec::new();
    for (i, p) in paths.iter().enumerate() {
        let dir = aoa_direction(p.aoa_azimuth_rad, p.aoa_elevation_rad);
        for (j, m) in mpcs.iter().enumerate() {
            let dd = (m.distance - p.distance_m).abs();
            let da = angle_between(dir, m.direction());
            if dd <= GATE_DISTANCE && da <= GATE_ANGLE {
                pairs.push((
                    (dd / GATE_DISTANCE).powi(2) + (da / GATE_ANGLE).powi(2),
                    i,
                    j,
                ));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (mut used_p, mut used_m) = (vec![false; paths.len()], vec![false; mpcs.len()]);
    let mut out = Vec::new();
    for (_, i, j) in pairs {
        if !used_p[i] && !used_m[j] {
            used_p[i] = true;
            used_m[j] = true;
            out.push((i, j));
        }
    }
    out
}

#[derive(Default)]
struct OrderStats {
    paths: usize,
    detected: usize,
    strong: usize,
    strong_detected: usize,
    se_d: f64,
    se_az: f64,
    se_el: f64,
    z2_d: f64,
    z2_az: f64,
    z2_el: f64,
}

impl OrderStats {
    fn rate(&self) -> f64 {
        self.detected as f64 / self.paths.max(1) as f64
    }
    fn strong_rate(&self) -> f64 {
        self.strong_detected as f64 / self.strong.max(1) as f64
    }
    fn rmse(&self, se: f64) -> f64 {
        (se / self.strong_detected.max(1) as f64).sqrt()
    }
}

#[test]
fn room0_paths_are_recovered() {
    let ds = dataset(20, 10);
    let array = array_model(&ds.config);
    let ex = Extractor::new(&array, &MpcParams::default()).unwrap();
    let sigma2 = ds.noise_variance;
    let s0 = (array.num_antennas() * array.num_subcarriers()) as f64;
    // A path is "strong" when its matched-filter SNR exceeds the detection threshold by 6 dB.
    let strong_snr = 4.0 * ex.threshold();
    let fbar = array.frequencies.iter().sum::<f64>() / array.num_subcarriers() as f64;

    let start = Instant::now();
    let all: Vec<Vec<Mpc>> = (0..ds.num_frames())
        .map(|f| ex.extract(ds.cfr(f, 0), sigma2).unwrap())
        .collect();
    let ms_per_frame = start.elapsed().as_secs_f64() * 1e3 / ds.num_frames() as f64;

    let mut stats: Vec<OrderStats> = (0..3).map(|_| OrderStats::default()).collect();
    let (mut false_detections, mut components, mut true_paths) = (0, 0, 0);
    let (mut worst_gain, mut worst_phase) = (0.0f64, 0.0f64);
    // The same in standard deviations of the estimate at the path's SNR (1/√(2 SNR) for the
    // relative magnitude and for the phase).
    let mut worst_sigmas = 0.0f64;
    for (f, mpcs) in all.iter().enumerate() {
        let paths = &ds.frames[f].paths;
        true_paths += paths.len();
        components += mpcs.len();
        let pairs = assign(paths, mpcs);
        false_detections += mpcs.len() - pairs.len();
        let mut hit = vec![None; paths.len()];
        for &(i, j) in &pairs {
            hit[i] = Some(j);
        }
        for (i, p) in paths.iter().enumerate() {
            let snr = (p.gain[0].powi(2) + p.gain[1].powi(2)) * s0 / sigma2;
            let st = &mut stats[p.order];
            let strong = snr >= strong_snr;
            st.paths += 1;
            st.strong += usize::from(strong);
            let Some(j) = hit[i] else { continue };
            let m = &mpcs[j];
            st.detected += 1;
            if !strong {
                continue;
            }
            st.strong_detected += 1;
            let dd = m.distance - p.distance_m;
            st.se_d += dd * dd;
            let (daz, del) = (wrap(m.az - p.aoa_azimuth_rad), m.el - p.aoa_elevation_rad);
            st.se_az += (daz * p.aoa_elevation_rad.cos()).powi(2);
            st.se_el += del * del;
            st.z2_d += dd * dd / m.var_distance;
            st.z2_az += daz * daz / m.var_az;
            st.z2_el += del * del / m.var_el;
            if p.order == 0 {
                // |α| is the path gain; the phase of α follows the distance error through the
                // absolute frequencies (2π f̄ δd / c).
                let g = p.gain[0].hypot(p.gain[1]);
                let std = 1.0 / (2.0 * snr).sqrt();
                let eg = (m.magnitude() / g - 1.0).abs();
                worst_gain = worst_gain.max(eg);
                let phase = m.amplitude[1].atan2(m.amplitude[0]) - p.gain[1].atan2(p.gain[0]);
                let ep = wrap(phase - TAU * fbar * dd / C).abs();
                worst_phase = worst_phase.max(ep);
                worst_sigmas = worst_sigmas.max(eg.max(ep) / std);
            }
        }
    }
    let frames = ds.num_frames() as f64;
    println!(
        "room0 seed 1, {} frames (every 10th of 200), {:.1} true paths and {:.1} components per \
         frame; threshold {:.2}; strong = SNR >= {:.1} dB",
        ds.num_frames(),
        true_paths as f64 / frames,
        components as f64 / frames,
        ex.threshold(),
        10.0 * strong_snr.log10()
    );
    println!(
        "order  paths  detected  strong  detected (strong)  d RMSE (cm)  az cos(el) RMSE (deg)  \
         el RMSE (deg)  RMS error / CRLB std: d, az, el"
    );
    for (o, st) in stats.iter().enumerate() {
        println!(
            "{o:>5}  {:>5}  {:>8.3}  {:>6}  {:>17.3}  {:>11.2}  {:>21.2}  {:>13.2}  {:>8.2} {:>5.2} {:>5.2}",
            st.paths,
            st.rate(),
            st.strong,
            st.strong_rate(),
            st.rmse(st.se_d) * 100.0,
            st.rmse(st.se_az).to_degrees(),
            st.rmse(st.se_el).to_degrees(),
            st.rmse(st.z2_d),
            st.rmse(st.z2_az),
            st.rmse(st.z2_el)
        );
    }
    let false_per_frame = false_detections as f64 / frames;
    println!(
        "false detections per frame {false_per_frame:.2}; {ms_per_frame:.1} ms per frame (one \
         thread); LOS |α| within {:.2} % of the gain, phase within {:.3} rad ({:.2} stds)",
        worst_gain * 100.0,
        worst_phase,
        worst_sigmas
    );

    // Measured (defaults, 16 mm unambiguous cube; detection / distance / az cos(el) / el RMSE,
    // the angles also in CRLB stds): LOS 1.000 / 0.10 cm / 0.56° (1.31) / 0.46° (1.08); order 1
    // (strong) 0.98 / 0.83 cm / 2.21° (2.23) / 1.43° (1.52); order 2 (strong) 0.79 / 1.4 cm /
    // 2.6° (1.70) / 3.9° (2.29); 0.15 false detections per frame. On the walk before the
    // gliding gaze, nearer the base station: LOS 1.000 / 0.07 cm / 0.16° / 0.15°; order 1
    // 1.000 / 2.3 cm / 1.6° / 1.7°; order 2 0.92 / 2.0 cm / 3.5° / 3.0°; 0.05 false per frame.
    // (The half-wavelength cube at fc: 1.45 false detections per frame, mirror images along
    // the lattice axes.)
    let (los, o1, o2) = (&stats[0], &stats[1], &stats[2]);
    assert_eq!(los.strong, los.paths, "every LOS path of room0 is strong");
    assert!(
        los.strong_rate() >= 0.95,
        "LOS detection {}",
        los.strong_rate()
    );
    assert!(
        los.rmse(los.se_d) < 0.005,
        "LOS distance RMSE {}",
        los.rmse(los.se_d)
    );
    // The LOS angles to their CRLB: their accuracy is the array's at the path's SNR, which
    // the walk sets (the walk of this sequence keeps 5 m from the base station, where the
    // CRLB std is 0.42°: measured 0.56° az cos(el) and 0.46° el RMS, 1.3 and 1.1 CRLB stds;
    // on the walk before the gliding gaze 0.16° and 0.15°).
    for (name, z2) in [("azimuth", los.z2_az), ("elevation", los.z2_el)] {
        assert!(
            los.rmse(z2) < 2.0,
            "LOS {name} errors vs CRLB {}",
            los.rmse(z2)
        );
    }
    assert!(los.rmse(los.se_az).to_degrees() < 1.0);
    assert!(los.rmse(los.se_el).to_degrees() < 1.0);
    assert!(
        los.rmse(los.z2_d) < 3.0,
        "LOS distance errors vs CRLB {}",
        los.rmse(los.z2_d)
    );
    assert!(
        worst_sigmas < 4.0 && worst_gain < 0.05 && worst_phase < 0.1,
        "{worst_gain} {worst_phase}: {worst_sigmas} stds"
    );
    assert!(o1.strong >= 100, "{}", o1.strong);
    assert!(
        o1.strong_rate() >= 0.9,
        "order-1 detection {}",
        o1.strong_rate()
    );
    assert!(
        o1.rmse(o1.se_d) < 0.03,
        "order-1 distance RMSE {}",
        o1.rmse(o1.se_d)
    );
    // The reflections' angles: to their single-path CRLB (which a neighbouring path in the
    // same resolution cell makes optimistic), and in degrees.
    for (o, st, deg) in [(1, o1, 3.0), (2, o2, 5.0)] {
        for (name, z2, se) in [
            ("azimuth", st.z2_az, st.se_az),
            ("elevation", st.z2_el, st.se_el),
        ] {
            assert!(
                st.rmse(z2) < 3.0,
                "order-{o} {name} errors vs CRLB {}",
                st.rmse(z2)
            );
            assert!(
                st.rmse(se).to_degrees() < deg,
                "order-{o} {name} RMSE {} deg",
                st.rmse(se).to_degrees()
            );
        }
    }
    // Strong second-order paths that share a resolution cell with a stronger one merge into
    // it (0.79 detected on this walk, 0.92 on the one before the gliding gaze).
    assert!(
        o2.strong_rate() >= 0.75,
        "order-2 detection {}",
        o2.strong_rate()
    );
    assert!(
        o2.rmse(o2.se_d) < 0.025,
        "order-2 distance RMSE {}",
        o2.rmse(o2.se_d)
    );
    assert!(
        false_per_frame < 3.0,
        "{false_per_frame} false detections per frame"
    );
    // Loose: the test shares two cores with the other tests (about 16 ms when alone).
    assert!(ms_per_frame < 150.0, "{ms_per_frame} ms per frame");
}

#![allow(clippy::unwrap_used, clippy::expect_used)]
//! MPC extraction on CFRs synthesised here with the simulator's model
//! `H[a][n] = Σ_p α_p exp(−j 2π f_n (d_p − u_p · r_a) / c) + w`.

use glam::DVec3;
use radio::measurement::aoa_direction;
use radio::mpc::{ArrayModel, Extractor, KnownPath, Mpc, MpcError, MpcParams, extract};
use radio::rng::Rng;
use std::f64::consts::TAU;

const C: f64 = 299_792_458.0;
const FC: f64 = 7e9;
const B: f64 = 1e9;
const N: usize = 256;

/// The default array of the simulator: a 3 × 3 × 3 half-wavelength cube, 256 subcarriers over
/// 1 GHz at 7 GHz.
fn cube() -> ArrayModel {
    let s = C / (2.0 * FC);
    let mut positions_body = Vec::new();
    for iz in 0..3 {
        for iy in 0..3 {
            for ix in 0..3 {
                positions_body.push(DVec3::new(
                    (ix as f64 - 1.0) * s,
                    (iy as f64 - 1.0) * s,
                    (iz as f64 - 1.0) * s,
                ));
            }
        }
    }
    let df = B / N as f64;
    ArrayModel::uniform(positions_body, FC - (N as f64 - 1.0) / 2.0 * df, df, N, C)
}

#[derive(Clone)]
struct Path {
    d: f64,
    az: f64,
    el: f64,
    alpha: [f64; 2],
}

/// Path with amplitude set from its matched-filter SNR (linear) at noise variance `sigma2`.
fn path(d: f64, az_deg: f64, el_deg: f64, snr_db: f64, phase: f64, sigma2: f64) -> Path {
    let s0 = (27 * N) as f64;
    let mag = (10f64.powf(snr_db / 10.0) * sigma2 / s0).sqrt();
    Path {
        d,
        az: az_deg.to_radians(),
        el: el_deg.to_radians(),
        alpha: [mag * phase.cos(), mag * phase.sin()],
    }
}

/// The CFR of `paths` plus complex white noise of variance `sigma2` (own code, f64 then f32).
fn synthesise(array: &ArrayModel, paths: &[Path], sigma2: f64, rng: &mut Rng) -> Vec<[f32; 2]> {
    let mut out = Vec::with_capacity(array.num_antennas() * array.num_subcarriers());
    let sd = (sigma2 / 2.0).sqrt();
    for r in &array.positions_body {
        for &f in &array.frequencies {
            let (mut re, mut im) = (0.0, 0.0);
            for p in paths {
                let u = aoa_direction(p.az, p.el);
                let cycles = f * (p.d - u.dot(*r)) / C;
                let (s, c) = (-TAU * (cycles - cycles.floor())).sin_cos();
                re += p.alpha[0] * c - p.alpha[1] * s;
                im += p.alpha[0] * s + p.alpha[1] * c;
            }
            re += sd * rng.normal();
            im += sd * rng.normal();
            out.push([re as f32, im as f32]);
        }
    }
    out
}

/// The noise-free model of `paths`, complex f64 samples.
fn model(array: &ArrayModel, paths: &[Path]) -> Vec<[f64; 2]> {
    let mut out = Vec::with_capacity(array.num_antennas() * array.num_subcarriers());
    for r in &array.positions_body {
        for &f in &array.frequencies {
            let (mut re, mut im) = (0.0, 0.0);
            for p in paths {
                let u = aoa_direction(p.az, p.el);
                let (s, c) = (-TAU * f * (p.d - u.dot(*r)) / C).sin_cos();
                re += p.alpha[0] * c - p.alpha[1] * s;
                im += p.alpha[0] * s + p.alpha[1] * c;
            }
            out.push([re, im]);
        }
    }
    out
}

/// The joint CRLB of `(d, az, el)` of every path of `paths` (amplitudes as nuisance), from the
/// Fisher information `(2/σ²) Re(Jᴴ J)` with a central-difference Jacobian of [`model`].
fn joint_crlb(array: &ArrayModel, paths: &[Path], sigma2: f64) -> Vec<[f64; 3]> {
    let np = 5 * paths.len();
    let get = |ps: &[Path], k: usize| {
        let p = &ps[k / 5];
        [p.d, p.az, p.el, p.alpha[0], p.alpha[1]][k % 5]
    };
    let set = |ps: &mut Vec<Path>, k: usize, v: f64| {
        let p = &mut ps[k / 5];
        match k % 5 {
            0 => p.d = v,
            1 => p.az = v,
            2 => p.el = v,
            3 => p.alpha[0] = v,
            _ => p.alpha[1] = v,
        }
    };
    let copy = || -> Vec<Path> {
        paths
            .iter()
            .map(|p| Path {
                d: p.d,
                az: p.az,
                el: p.el,
                alpha: p.alpha,
            })
            .collect()
    };
    let mut jac = Vec::with_capacity(np);
    for k in 0..np {
        let h = if k % 5 < 3 {
            1e-6
        } else {
            1e-3 * get(paths, k).abs().max(1e-9)
        };
        let (mut a, mut b) = (copy(), copy());
        set(&mut a, k, get(paths, k) + h);
        set(&mut b, k, get(paths, k) - h);
        let (ma, mb) = (model(array, &a), model(array, &b));
        let col: Vec<[f64; 2]> = ma
            .iter()
            .zip(&mb)
            .map(|(x, y)| [(x[0] - y[0]) / (2.0 * h), (x[1] - y[1]) / (2.0 * h)])
            .collect();
        jac.push(col);
    }
    // FIM and its inverse (Gauss–Jordan).
    let mut m = vec![vec![0.0; 2 * np]; np];
    for i in 0..np {
        for j in 0..np {
            m[i][j] = 2.0 / sigma2
                * jac[i]
                    .iter()
                    .zip(&jac[j])
                    .map(|(a, b)| a[0] * b[0] + a[1] * b[1])
                    .sum::<f64>();
        }
        m[i][np + i] = 1.0;
    }
    for col in 0..np {
        let piv = (col..np)
            .max_by(|&a, &b| m[a][col].abs().total_cmp(&m[b][col].abs()))
            .unwrap();
        m.swap(col, piv);
        let d = m[col][col];
        for v in &mut m[col] {
            *v /= d;
        }
        for r in 0..np {
            if r != col {
                let f = m[r][col];
                let pivot_row = m[col].clone();
                for (v, p) in m[r].iter_mut().zip(&pivot_row) {
                    *v -= f * p;
                }
            }
        }
    }
    (0..paths.len())
        .map(|p| [0, 1, 2].map(|i| m[5 * p + i][np + 5 * p + i]))
        .collect()
}

fn angle_between(a: DVec3, b: DVec3) -> f64 {
    a.dot(b).clamp(-1.0, 1.0).acos()
}

/// The component nearest to `p` (distance error scaled by 0.1 m plus angle in radians).
fn nearest<'a>(mpcs: &'a [Mpc], p: &Path) -> &'a Mpc {
    let u = aoa_direction(p.az, p.el);
    let cost = |m: &Mpc| (m.distance - p.d).abs() / 0.1 + angle_between(u, m.direction());
    mpcs.iter()
        .min_by(|a, b| cost(a).total_cmp(&cost(b)))
        .expect("no component")
}

fn wrap(x: f64) -> f64 {
    (x + std::f64::consts::PI).rem_euclid(TAU) - std::f64::consts::PI
}

const SIGMA2: f64 = 1e-6;

#[test]
fn single_path_is_recovered() {
    let array = cube();
    let ex = Extractor::new(&array, &MpcParams::default()).unwrap();
    let mut rng = Rng::new(7, 1);
    let p = path(5.3, 40.0, 15.0, 30.0, 0.7, SIGMA2);
    let h = synthesise(&array, std::slice::from_ref(&p), SIGMA2, &mut rng);
    let mpcs = ex.extract(&h, SIGMA2).unwrap();
    assert_eq!(mpcs.len(), 1, "{mpcs:?}");
    let m = &mpcs[0];
    let (ed, eaz, eel) = (m.distance - p.d, wrap(m.az - p.az), m.el - p.el);
    println!(
        "single path at SNR 30 dB: errors d {:.2} mm (std {:.2} mm), az {:.3}° (std {:.3}°), \
         el {:.3}° (std {:.3}°), SNR {:.2} dB",
        ed * 1e3,
        m.var_distance.sqrt() * 1e3,
        eaz.to_degrees(),
        m.var_az.sqrt().to_degrees(),
        eel.to_degrees(),
        m.var_el.sqrt().to_degrees(),
        10.0 * m.snr.log10()
    );
    // c/B = 0.3 m; the estimate is within 4 CRLB standard deviations.
    assert!(
        ed.abs() < 4.0 * m.var_distance.sqrt() && ed.abs() < 0.01,
        "{ed}"
    );
    assert!(eaz.abs() < 4.0 * m.var_az.sqrt(), "{eaz}");
    assert!(eel.abs() < 4.0 * m.var_el.sqrt(), "{eel}");
    assert!((10.0 * m.snr.log10() - 30.0).abs() < 0.5, "{}", m.snr);
    // |α| within 5 % (its phase refers to absolute frequencies and follows the delay error).
    let mag = p.alpha[0].hypot(p.alpha[1]);
    assert!((m.magnitude() / mag - 1.0).abs() < 0.05);
    let meas = m.to_measurement(3);
    assert_eq!(meas.pa, 3);
    assert_eq!(meas.distance, m.distance);
    assert_eq!(meas.var_distance, m.var_distance);
    let aoa = meas.aoa.unwrap();
    assert_eq!(
        (aoa.az, aoa.el, aoa.var_az, aoa.var_el),
        (m.az, m.el, m.var_az, m.var_el)
    );
    assert_eq!(meas.amplitude, Some(m.magnitude()));
}

#[test]
fn noise_only_gives_rare_detections() {
    let array = cube();
    let ex = Extractor::new(&array, &MpcParams::default()).unwrap();
    let trials = 300;
    let mut detections = 0;
    for t in 0..trials {
        let mut rng = Rng::new(11, t);
        let h = synthesise(&array, &[], SIGMA2, &mut rng);
        detections += ex.extract(&h, SIGMA2).unwrap().len();
    }
    println!(
        "noise only: {detections} detections in {trials} frames (pfa {} per frame, threshold {:.2} \
         from the expected Euler characteristic)",
        ex.params().pfa,
        ex.threshold()
    );
    assert!(
        detections <= 3,
        "{detections} false detections in {trials} frames"
    );
}

#[test]
fn false_alarm_rate_follows_the_threshold_formula() {
    // At pfa = 0.05 the threshold is lower; the expected Euler characteristic bounds the
    // probability from above (observed about 0.6 of it near these levels).
    let array = cube();
    let params = MpcParams {
        pfa: 0.05,
        ..Default::default()
    };
    let ex = Extractor::new(&array, &params).unwrap();
    assert!((ex.false_alarm_probability(ex.threshold()) / 0.05 - 1.0).abs() < 1e-6);
    let default = Extractor::new(&array, &MpcParams::default()).unwrap();
    assert!(default.threshold() > ex.threshold() + 2.0);
    let trials = 400;
    let mut frames_with_detection = 0;
    for t in 0..trials {
        let mut rng = Rng::new(13, t);
        let h = synthesise(&array, &[], SIGMA2, &mut rng);
        frames_with_detection += usize::from(!ex.extract(&h, SIGMA2).unwrap().is_empty());
    }
    let rate = frames_with_detection as f64 / trials as f64;
    println!(
        "pfa 0.05 (threshold {:.2}): false alarms in {:.3} of {trials} noise-only frames",
        ex.threshold(),
        rate
    );
    assert!((0.005..=0.075).contains(&rate), "{rate}");
}

#[test]
fn two_paths_half_a_resolution_cell_apart_are_separated() {
    let array = cube();
    let ex = Extractor::new(&array, &MpcParams::default()).unwrap();
    // c/B = 0.3 m: 0.15 m apart in distance, 35° apart in azimuth.
    let paths = [
        path(4.0, 10.0, 5.0, 30.0, 0.3, SIGMA2),
        path(4.15, 45.0, -5.0, 27.0, 2.1, SIGMA2),
    ];
    let crlb = joint_crlb(&array, &paths, SIGMA2);
    for seed in 0..3 {
        let mut rng = Rng::new(21, seed);
        let h = synthesise(&array, &paths, SIGMA2, &mut rng);
        let mpcs = ex.extract(&h, SIGMA2).unwrap();
        assert_eq!(mpcs.len(), 2, "seed {seed}: {mpcs:?}");
        for (p, v) in paths.iter().zip(&crlb) {
            let m = nearest(&mpcs, p);
            let e = [m.distance - p.d, wrap(m.az - p.az), m.el - p.el];
            let z = [0, 1, 2].map(|i| e[i] / v[i].sqrt());
            println!(
                "seed {seed}: path at {:.2} m: errors d {:.2} mm, az {:.2}°, el {:.2}°; in joint \
                 CRLB std (d {:.2} mm, az {:.2}°, el {:.2}°): {:.2} {:.2} {:.2}",
                p.d,
                e[0] * 1e3,
                e[1].to_degrees(),
                e[2].to_degrees(),
                v[0].sqrt() * 1e3,
                v[1].sqrt().to_degrees(),
                v[2].sqrt().to_degrees(),
                z[0],
                z[1],
                z[2]
            );
            assert!(e[0].abs() < 0.03, "seed {seed}: {e:?}");
            assert!(z.iter().all(|z| z.abs() < 4.0), "seed {seed}: {z:?}");
        }
    }
}

#[test]
fn crlb_matches_the_empirical_variance() {
    let array = cube();
    let ex = Extractor::new(&array, &MpcParams::default()).unwrap();
    let p = path(7.1, -60.0, 20.0, 25.0, 1.0, SIGMA2);
    let runs = 50;
    let (mut sd, mut saz, mut sel) = (0.0, 0.0, 0.0);
    let (mut vd, mut vaz, mut vel) = (0.0, 0.0, 0.0);
    for t in 0..runs {
        let mut rng = Rng::new(31, t);
        let h = synthesise(&array, std::slice::from_ref(&p), SIGMA2, &mut rng);
        let mpcs = ex.extract(&h, SIGMA2).unwrap();
        let m = nearest(&mpcs, &p);
        sd += (m.distance - p.d).powi(2);
        saz += wrap(m.az - p.az).powi(2);
        sel += (m.el - p.el).powi(2);
        vd += m.var_distance;
        vaz += m.var_az;
        vel += m.var_el;
    }
    let ratios = [sd / vd, saz / vaz, sel / vel];
    println!(
        "50 runs at SNR 25 dB: empirical / CRLB variance: distance {:.2}, az {:.2}, el {:.2} \
         (CRLB std {:.2} mm, {:.3}°, {:.3}°)",
        ratios[0],
        ratios[1],
        ratios[2],
        (vd / runs as f64).sqrt() * 1e3,
        (vaz / runs as f64).sqrt().to_degrees(),
        (vel / runs as f64).sqrt().to_degrees()
    );
    for r in ratios {
        assert!((0.5..=2.0).contains(&r), "{ratios:?}");
    }
}

#[test]
fn distance_crlb_is_the_design_formula() {
    let array = cube();
    let ex = Extractor::new(&array, &MpcParams::default()).unwrap();
    for (az, el) in [(0.3, 0.1), (-2.0, 1.2), (1.0, -0.7)] {
        let alpha = [3e-4, -1e-4];
        let (var_d, _, _) = ex.crlb(aoa_direction(az, el), alpha, SIGMA2);
        let snr = (alpha[0] * alpha[0] + alpha[1] * alpha[1]) * (27 * N) as f64 / SIGMA2;
        let design = array.distance_crlb(snr);
        assert!((var_d / design - 1.0).abs() < 1e-9, "{var_d} vs {design}");
    }
    // β = B / √12 up to the discrete spacing: √((N² − 1) / 12) B / N.
    let beta = ((N * N - 1) as f64 / 12.0).sqrt() * B / N as f64;
    assert!((array.rms_bandwidth() / beta - 1.0).abs() < 1e-9);
}

#[test]
fn extract_frames_matches_single_frames() {
    let array = cube();
    let ex = Extractor::new(&array, &MpcParams::default()).unwrap();
    let mut all = Vec::new();
    let mut single = Vec::new();
    for t in 0..3 {
        let mut rng = Rng::new(41, t);
        let p = path(2.0 + t as f64, 20.0 * t as f64, 0.0, 30.0, 0.0, SIGMA2);
        let h = synthesise(&array, &[p], SIGMA2, &mut rng);
        single.push(ex.extract(&h, SIGMA2).unwrap());
        all.extend(h);
    }
    assert_eq!(ex.extract_frames(&all, SIGMA2).unwrap(), single);
    // The free function gives the same as the extractor.
    let first = &all[..27 * N];
    assert_eq!(
        extract(first, &array, SIGMA2, &MpcParams::default()).unwrap(),
        single[0]
    );
}

#[test]
fn bad_input_gives_clear_errors() {
    let array = cube();
    let ex = Extractor::new(&array, &MpcParams::default()).unwrap();
    let h = vec![[0.0f32; 2]; 27 * N];

    let e = ex.extract(&h[1..], SIGMA2).unwrap_err();
    assert!(matches!(e, MpcError::Size { got, .. } if got == 27 * N - 1));
    let msg = e.to_string();
    assert!(
        msg.contains("27 antennas") && msg.contains("256 subcarriers"),
        "{msg}"
    );

    let mut bad = h.clone();
    bad[3 * N + 5] = [f32::NAN, 0.0];
    let e = ex.extract(&bad, SIGMA2).unwrap_err();
    assert!(
        matches!(
            e,
            MpcError::NonFinite {
                antenna: 3,
                subcarrier: 5,
                value
            } if value[0].is_nan()
        ),
        "{e:?}"
    );
    assert!(e.to_string().contains("antenna 3, subcarrier 5"), "{e}");

    for s2 in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let e = ex.extract(&h, s2).unwrap_err();
        assert!(e.to_string().contains("noise variance"), "{e}");
    }

    let mut two = h.clone();
    two.extend(&h);
    let e = ex
        .extract_frames(&two[..27 * N * 2 - 10], SIGMA2)
        .unwrap_err();
    assert!(matches!(e, MpcError::Size { .. }), "{e}");
    let mut two = h.clone();
    two.extend(&bad);
    let e = ex.extract_frames(&two, SIGMA2).unwrap_err();
    assert!(e.to_string().starts_with("frame 1: "), "{e}");

    let mut uneven = array.clone();
    uneven.frequencies[10] += 1e5;
    let e = Extractor::new(&uneven, &MpcParams::default()).unwrap_err();
    assert!(e.to_string().contains("uniformly spaced"), "{e}");
    let mut empty = array.clone();
    empty.positions_body.clear();
    assert!(Extractor::new(&empty, &MpcParams::default()).is_err());
    let mut nan = array.clone();
    nan.positions_body[2].y = f64::NAN;
    let e = Extractor::new(&nan, &MpcParams::default()).unwrap_err();
    assert!(e.to_string().contains("antenna 2"), "{e}");
    for params in [
        MpcParams {
            pfa: 0.0,
            ..Default::default()
        },
        MpcParams {
            max_distance: -1.0,
            ..Default::default()
        },
        MpcParams {
            padding: 0,
            ..Default::default()
        },
    ] {
        let e = Extractor::new(&array, &params).unwrap_err();
        assert!(matches!(e, MpcError::Params { .. }), "{e}");
    }
    assert!(extract(&h, &uneven, SIGMA2, &MpcParams::default()).is_err());
}

fn known(p: &Path) -> KnownPath {
    KnownPath {
        distance: p.d,
        direction: aoa_direction(p.az, p.el),
    }
}

#[test]
fn known_path_statistic_is_unit_exponential_under_noise() {
    // At a fixed θ, |α|² / (σ² [G⁻¹]_kk) of pure noise is exponential with mean 1, alone or
    // fitted beside other columns.
    let array = cube();
    let ex = Extractor::new(&array, &MpcParams::default()).unwrap();
    let hyp = [
        known(&path(3.0, 20.0, 0.0, 0.0, 0.0, SIGMA2)),
        known(&path(3.1, 30.0, 10.0, 0.0, 0.0, SIGMA2)),
        known(&path(7.0, -60.0, 20.0, 0.0, 0.0, SIGMA2)),
    ];
    let trials = 300;
    let mut sum = [0.0; 3];
    for seed in 0..trials {
        let mut rng = Rng::new(77, seed);
        let h = synthesise(&array, &[], SIGMA2, &mut rng);
        let t = ex.test_paths(&h, SIGMA2, &hyp, &[]).unwrap();
        for (s, t) in sum.iter_mut().zip(&t) {
            assert!(t.resolved);
            *s += t.statistic;
        }
    }
    for s in sum {
        let mean = s / trials as f64;
        // Standard error of the mean of Exp(1) over 300 draws: 0.058.
        assert!((mean - 1.0).abs() < 0.2, "mean statistic {mean}");
    }
}

#[test]
fn known_paths_inside_one_resolution_cell_are_tested_apart() {
    // c/B = 0.3 m: the weak path is 0.1 m behind the strong one and 12° away, inside one
    // resolution cell, where the search reports one merged component; fitted as two known
    // columns each gets its own amplitude, and an empty hypothesis stays at the noise level.
    let array = cube();
    let ex = Extractor::new(&array, &MpcParams::default()).unwrap();
    let strong = path(5.0, 30.0, 0.0, 35.0, 0.4, SIGMA2);
    let weak = path(5.1, 42.0, 4.0, 22.0, 1.9, SIGMA2);
    let empty = path(5.05, -80.0, 30.0, 0.0, 0.0, SIGMA2);
    let hyp = [known(&strong), known(&weak), known(&empty)];
    for seed in 0..5 {
        let mut rng = Rng::new(78, seed);
        let h = synthesise(&array, &[strong.clone(), weak.clone()], SIGMA2, &mut rng);
        let t = ex.test_paths(&h, SIGMA2, &hyp, &[]).unwrap();
        println!("seed {seed}: {t:?}");
        assert!(t[0].statistic > 1000.0, "{t:?}");
        // 22 dB matched-filter SNR is 158; the correlated neighbour costs it some of that.
        assert!(t[1].statistic > 40.0, "{t:?}");
        assert!(t[2].statistic < 15.0, "{t:?}");
        let e = ((t[1].amplitude[0] - weak.alpha[0]).powi(2)
            + (t[1].amplitude[1] - weak.alpha[1]).powi(2))
        .sqrt();
        let mag = (weak.alpha[0].powi(2) + weak.alpha[1].powi(2)).sqrt();
        assert!(e < 0.3 * mag, "amplitude error {e} of {mag}");
    }
    // A strong component beside an empty prediction, fitted as another column, keeps its energy
    // out of the prediction; left out, it leaks into it.
    let near = path(5.12, -40.0, 10.0, 40.0, 0.7, SIGMA2);
    let mut rng = Rng::new(80, 0);
    let h = synthesise(&array, &[strong.clone(), near.clone()], SIGMA2, &mut rng);
    let alone = ex.test_paths(&h, SIGMA2, &hyp[2..], &[]).unwrap();
    let fitted = ex
        .test_paths(&h, SIGMA2, &hyp[2..], &[known(&strong), known(&near)])
        .unwrap();
    println!("empty prediction: alone {alone:?}, beside the others {fitted:?}");
    assert!(alone[0].statistic > 15.0, "{alone:?}");
    assert!(fitted[0].statistic < 15.0, "{fitted:?}");
    // The same path twice cannot be fitted twice: the second copy is unresolved.
    let mut rng = Rng::new(79, 0);
    let h = synthesise(&array, std::slice::from_ref(&strong), SIGMA2, &mut rng);
    let t = ex
        .test_paths(&h, SIGMA2, &[known(&strong), known(&strong)], &[])
        .unwrap();
    assert!(
        t[0].resolved && !t[1].resolved && t[1].statistic == 0.0,
        "{t:?}"
    );
    // Bad hypotheses are refused.
    let bad = KnownPath {
        distance: f64::NAN,
        direction: DVec3::X,
    };
    assert!(ex.test_paths(&h, SIGMA2, &[bad], &[]).is_err());
    assert!(
        ex.test_paths(&h[1..], SIGMA2, &[known(&strong)], &[])
            .is_err()
    );
}

#![allow(clippy::unwrap_used, clippy::expect_used)]
//! Every loss against central differences (directional derivatives along random directions),
//! plus the values at known points.

use splat::loss::{
    FrequencyLossParams, frequency_depth, l1_depth, l1_expected_depth, l1_rgb, ssim, ssim_map,
};
use splat::rng::Lcg;

/// Directional-derivative check: ⟨∇L, v⟩ against (L(x + εv) − L(x − εv)) / 2ε.
fn check_dir(
    name: &str,
    x: &[f32],
    grad: &[f32],
    loss: impl Fn(&[f32]) -> f64,
    eps: f32,
    tol: f64,
) {
    let mut s = Lcg::new(99);
    for trial in 0..4 {
        let v: Vec<f32> = (0..x.len())
            .map(|_| (s.uniform() * 2.0 - 1.0) as f32)
            .collect();
        let plus: Vec<f32> = x.iter().zip(&v).map(|(a, b)| a + eps * b).collect();
        let minus: Vec<f32> = x.iter().zip(&v).map(|(a, b)| a - eps * b).collect();
        let fd = (loss(&plus) - loss(&minus)) / (2.0 * f64::from(eps));
        // The analytic side along the direction actually taken after rounding to f32.
        let an: f64 = grad
            .iter()
            .zip(plus.iter().zip(&minus))
            .map(|(g, (p, m))| f64::from(*g) * (f64::from(*p) - f64::from(*m)))
            .sum::<f64>()
            / (2.0 * f64::from(eps));
        let rel = (fd - an).abs() / fd.abs().max(an.abs()).max(1e-12);
        println!("{name} trial {trial}: analytic {an:.6e} numeric {fd:.6e} rel {rel:.2e}");
        assert!(
            rel < tol,
            "{name}: analytic {an} vs numeric {fd} (rel {rel})"
        );
    }
}

fn image(w: usize, h: usize, seed: u64) -> Vec<[f32; 3]> {
    let mut s = Lcg::new(seed);
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            let base = 0.5 + 0.3 * (x * 0.4).sin() * (y * 0.3).cos();
            std::array::from_fn(|c| (base + 0.15 * s.uniform() + 0.05 * c as f64) as f32)
        })
        .collect()
}

fn flat(img: &[[f32; 3]]) -> Vec<f32> {
    img.iter().flat_map(|p| p.iter().copied()).collect()
}

fn unflat(v: &[f32]) -> Vec<[f32; 3]> {
    v.chunks(3).map(|c| [c[0], c[1], c[2]]).collect()
}

#[test]
fn l1_losses() {
    let (w, h) = (9, 7);
    let a = image(w, h, 1);
    let b = image(w, h, 2);
    let mask: Vec<bool> = (0..w * h).map(|i| i % 3 != 0).collect();
    let (l, g) = l1_rgb(&a, &b, Some(&mask));
    check_dir(
        "l1_rgb",
        &flat(&a),
        &flat(&g),
        |x| l1_rgb(&unflat(x), &b, Some(&mask)).0,
        1e-4,
        1e-3,
    );
    assert!(l > 0.0);
    assert_eq!(l1_rgb(&a, &a, None).0, 0.0);
    assert_eq!(l1_rgb(&a, &b, Some(&vec![false; w * h])).0, 0.0);
    let d: Vec<f32> = a.iter().map(|p| 1.0 + p[0]).collect();
    let t: Vec<f32> = b
        .iter()
        .enumerate()
        .map(|(i, p)| if i % 5 == 0 { 0.0 } else { 1.0 + p[1] })
        .collect();
    let alpha: Vec<f32> = (0..w * h)
        .map(|i| if i % 7 == 0 { 0.2 } else { 0.99 })
        .collect();
    let (_, gd) = l1_depth(&d, &alpha, &t, 0.5);
    check_dir(
        "l1_depth",
        &d,
        &gd,
        |x| l1_depth(x, &alpha, &t, 0.5).0,
        1e-4,
        1e-3,
    );
    // Invalid targets and low silhouettes get no gradient.
    assert!(
        gd.iter()
            .enumerate()
            .all(|(i, g)| (i % 5 != 0 && i % 7 != 0) || *g == 0.0)
    );
}

#[test]
fn expected_depth_l1_gradients() {
    let (w, h) = (13, 9);
    let mut s = Lcg::new(5);
    let t: Vec<f32> = (0..w * h)
        .map(|i| {
            if i % 5 == 0 {
                0.0
            } else {
                1.0 + s.uniform() as f32
            }
        })
        .collect();
    let alpha: Vec<f32> = (0..w * h)
        .map(|i| {
            if i % 7 == 0 {
                0.2
            } else {
                0.6 + 0.39 * s.uniform() as f32
            }
        })
        .collect();
    let d: Vec<f32> = (0..w * h)
        .map(|i| alpha[i] * (t[i] + 0.3 * (s.uniform() as f32 - 0.5)))
        .collect();
    let (_, gd, ga) = l1_expected_depth(&d, &alpha, &t, 0.5);
    check_dir(
        "l1_expected_depth (depth)",
        &d,
        &gd,
        |x| l1_expected_depth(x, &alpha, &t, 0.5).0,
        1e-4,
        1e-3,
    );
    check_dir(
        "l1_expected_depth (alpha)",
        &alpha,
        &ga,
        |x| l1_expected_depth(&d, x, &t, 0.5).0,
        1e-5,
        1e-3,
    );
    // A map that is right where it is opaque has no loss whatever its α.
    let exact: Vec<f32> = t.iter().zip(&alpha).map(|(z, a)| z * a).collect();
    assert!(l1_expected_depth(&exact, &alpha, &t, 0.5).0 < 1e-6);
    assert!(l1_depth(&exact, &alpha, &t, 0.5).0 > 0.05);
}

#[test]
fn ssim_loss_and_gradient() {
    let (w, h) = (23, 17);
    let a = image(w, h, 3);
    let b = image(w, h, 4);
    let (l, g) = ssim(&a, &b, w, h);
    assert!(l > 0.0 && l < 1.0, "{l}");
    assert!(ssim(&a, &a, w, h).0.abs() < 1e-12);
    check_dir(
        "ssim",
        &flat(&a),
        &flat(&g),
        |x| ssim(&unflat(x), &b, w, h).0,
        1e-3,
        1e-3,
    );
}

#[test]
fn ssim_map_averages_to_the_ssim() {
    let (w, h) = (23, 17);
    let a = image(w, h, 3);
    let b = image(w, h, 4);
    let m = ssim_map(&a, &b, w, h);
    assert_eq!(m.len(), w * h);
    let interior: Vec<f64> = (5..h - 5)
        .flat_map(|v| (5..w - 5).map(move |u| (u, v)))
        .map(|(u, v)| m[v * w + u])
        .collect();
    let mean = interior.iter().sum::<f64>() / interior.len() as f64;
    assert!(
        (mean - (1.0 - ssim(&a, &b, w, h).0)).abs() < 1e-12,
        "{mean}"
    );
    // The border repeats the nearest window.
    assert_eq!(m[0], m[5 * w + 5]);
    assert_eq!(m[w * h - 1], m[(h - 6) * w + w - 6]);
    assert!(
        ssim_map(&a, &a, w, h)
            .iter()
            .all(|s| (s - 1.0).abs() < 1e-12)
    );
}

#[test]
fn frequency_loss_and_gradient() {
    let (w, h) = (40, 36);
    let params = FrequencyLossParams {
        patch: 8,
        ..Default::default()
    };
    let mut s = Lcg::new(5);
    // Target: a tilted plane with a step and a bump (patches of different complexity).
    let t: Vec<f32> = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            let step = if x > 20.0 { 0.3 } else { 0.0 };
            (2.0 + 0.01 * x
                + 0.02 * y
                + step
                + 0.2
                    * ((x - 10.0).powi(2) + (y - 25.0).powi(2))
                        .mul_add(-0.02, 0.0)
                        .exp()) as f32
        })
        .collect();
    // Noise well above the target detail, so that no magnitude bin sits on the kink of
    // ||F| − |G|| within the difference step.
    let d: Vec<f32> = t
        .iter()
        .map(|v| v + (0.5 * (s.uniform() - 0.5)) as f32)
        .collect();
    let (l, g) = frequency_depth(&d, &t, w, h, &params);
    assert!(l > 0.0);
    assert!(frequency_depth(&t, &t, w, h, &params).0 < 1e-9);
    check_dir(
        "frequency",
        &d,
        &g,
        |x| frequency_depth(x, &t, w, h, &params).0,
        1e-4,
        2e-3,
    );
    // A constant offset of the whole depth map is invisible to it (DC removed per patch).
    let shifted: Vec<f32> = t.iter().map(|v| v + 0.5).collect();
    assert!(frequency_depth(&shifted, &t, w, h, &params).0 < 1e-6);
    // Pixels outside whole patches get no gradient; invalid targets drop their patch.
    assert!(
        g.iter()
            .enumerate()
            .all(|(i, v)| (i % w < 40 && i / w < 32) || *v == 0.0)
    );
    let mut t2 = t.clone();
    t2[0] = 0.0;
    let (_, g2) = frequency_depth(&d, &t2, w, h, &params);
    assert!((0..8).all(|j| (0..8).all(|i| g2[j * w + i] == 0.0)));
}

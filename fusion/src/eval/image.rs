//! Image metrics with the field's definitions, stated where they are used:
//! PSNR = 10 log₁₀(1 / MSE) over linear [0, 1] RGB (all pixels, or those a mask keeps); SSIM
//! (Wang et al. 2004) with an 11×11 Gaussian window of σ = 1.5, K₁ = 0.01, K₂ = 0.03, L = 1,
//! per channel over the window positions that fit inside the image ("valid", as the authors'
//! ssim.m), averaged over positions and channels; depth L1 in centimetres over pixels with valid
//! ground-truth depth.

/// PSNR in dB of `a` against `b`; `mask` keeps pixels where true. Infinite for identical images.
pub fn psnr(a: &[[f32; 3]], b: &[[f32; 3]], mask: Option<&[bool]>) -> f64 {
    let (mut se, mut n) = (0.0f64, 0usize);
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        if mask.is_some_and(|m| !m[i]) {
            continue;
        }
        for c in 0..3 {
            let d = f64::from(x[c]) - f64::from(y[c]);
            se += d * d;
        }
        n += 3;
    }
    if n == 0 {
        return f64::NAN;
    }
    let mse = se / n as f64;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (1.0 / mse).log10()
    }
}

/// The normalised 1D Gaussian window (11 taps, σ = 1.5): the one the SSIM loss of tracking
/// and mapping uses, so that the metric and the loss agree.
pub fn gaussian_window() -> [f64; 11] {
    splat::loss::ssim_window()
}

/// Separable "valid" filtering of a w×h plane with the window.
fn filter_valid(p: &[f64], w: usize, h: usize, k: &[f64; 11]) -> (Vec<f64>, usize, usize) {
    (splat::loss::filter_valid(p, w, h, k), w - 10, h - 10)
}

/// SSIM of two RGB images (w × h, both at least 11 × 11).
pub fn ssim(a: &[[f32; 3]], b: &[[f32; 3]], w: usize, h: usize) -> Result<f64, String> {
    if w < 11 || h < 11 {
        return Err(format!(
            "SSIM needs images of at least 11x11 pixels, got {w}x{h}"
        ));
    }
    if a.len() != w * h || b.len() != w * h {
        return Err(format!("image sizes differ from {w}x{h}"));
    }
    let k = gaussian_window();
    let (c1, c2) = (0.01f64 * 0.01, 0.03f64 * 0.03);
    let mut total = 0.0;
    for c in 0..3 {
        let x: Vec<f64> = a.iter().map(|p| f64::from(p[c])).collect();
        let y: Vec<f64> = b.iter().map(|p| f64::from(p[c])).collect();
        let xx: Vec<f64> = x.iter().map(|v| v * v).collect();
        let yy: Vec<f64> = y.iter().map(|v| v * v).collect();
        let xy: Vec<f64> = x.iter().zip(&y).map(|(p, q)| p * q).collect();
        let (mx, ow, oh) = filter_valid(&x, w, h, &k);
        let (my, _, _) = filter_valid(&y, w, h, &k);
        let (sxx, _, _) = filter_valid(&xx, w, h, &k);
        let (syy, _, _) = filter_valid(&yy, w, h, &k);
        let (sxy, _, _) = filter_valid(&xy, w, h, &k);
        let mut sum = 0.0;
        for i in 0..ow * oh {
            let (ux, uy) = (mx[i], my[i]);
            let vx = sxx[i] - ux * ux;
            let vy = syy[i] - uy * uy;
            let cxy = sxy[i] - ux * uy;
            sum += ((2.0 * ux * uy + c1) * (2.0 * cxy + c2))
                / ((ux * ux + uy * uy + c1) * (vx + vy + c2));
        }
        total += sum / (ow * oh) as f64;
    }
    Ok(total / 3.0)
}

/// Mean absolute depth error in centimetres over pixels whose ground truth is positive and
/// finite; (value, pixel count).
pub fn depth_l1_cm(est: &[f32], gt: &[f32]) -> (f64, usize) {
    let (mut s, mut n) = (0.0, 0usize);
    for (e, g) in est.iter().zip(gt) {
        if *g > 0.0 && g.is_finite() {
            s += (f64::from(*e) - f64::from(*g)).abs();
            n += 1;
        }
    }
    if n == 0 {
        (f64::NAN, 0)
    } else {
        (100.0 * s / n as f64, n)
    }
}

//! Image metrics with the field's definitions, stated where they are used.
//!
//! **Convention.** The figures a paper prints (SplaTAM, MonoGS, MipSLAM, GS-ICP) are computed on
//! the images as stored: 8-bit sRGB codes scaled to [0, 1] ([`stored`], then [`psnr8`],
//! [`ssim8`]). Our renders are linear light, so they are encoded as an 8-bit sRGB file would be
//! before they are scored; the linear-light figures ([`psnr`], [`ssim`] on the floats) are kept
//! as an extra column.
//!
//! PSNR = 10 log₁₀(1 / MSE) over [0, 1] values (all pixels, or those a mask keeps), every
//! channel; SSIM (Wang et al. 2004) with an 11×11 Gaussian window of σ = 1.5, K₁ = 0.01,
//! K₂ = 0.03, L = 1, per channel over the window positions that fit inside the image ("valid",
//! as the authors' ssim.m), averaged over positions and channels; depth L1 in centimetres over
//! pixels with valid ground-truth depth.

use datasets_synth::render::to_srgb8;

/// One sentence for metrics.json on how PSNR and SSIM were computed.
pub const CONVENTION: &str = "psnr and ssim on the 8-bit sRGB images as stored, scaled to [0, 1] (renders encoded to 8-bit sRGB first), the convention of SplaTAM, MonoGS and MipSLAM; psnr_linear and ssim_linear on linear-light floats";

/// A linear-light image as it would be stored: 8-bit sRGB codes.
pub fn stored(rgb: &[[f32; 3]]) -> Vec<[u8; 3]> {
    rgb.iter().map(|p| p.map(to_srgb8)).collect()
}

fn psnr_by<T: Copy>(
    a: &[[T; 3]],
    b: &[[T; 3]],
    mask: Option<&[bool]>,
    f: impl Fn(T) -> f64,
) -> f64 {
    let (mut se, mut n) = (0.0f64, 0usize);
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        if mask.is_some_and(|m| !m[i]) {
            continue;
        }
        for c in 0..3 {
            let d = f(x[c]) - f(y[c]);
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

/// PSNR in dB of linear-light `a` against `b`; `mask` keeps pixels where true. Infinite for
/// identical images.
pub fn psnr(a: &[[f32; 3]], b: &[[f32; 3]], mask: Option<&[bool]>) -> f64 {
    psnr_by(a, b, mask, f64::from)
}

/// PSNR in dB of stored 8-bit images (codes / 255), the field's convention.
pub fn psnr8(a: &[[u8; 3]], b: &[[u8; 3]], mask: Option<&[bool]>) -> f64 {
    psnr_by(a, b, mask, |v| f64::from(v) / 255.0)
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

/// SSIM of two linear-light RGB images (w × h, both at least 11 × 11).
pub fn ssim(a: &[[f32; 3]], b: &[[f32; 3]], w: usize, h: usize) -> Result<f64, String> {
    ssim_by(a, b, w, h, f64::from)
}

/// SSIM of two stored 8-bit images (codes / 255), the field's convention.
pub fn ssim8(a: &[[u8; 3]], b: &[[u8; 3]], w: usize, h: usize) -> Result<f64, String> {
    ssim_by(a, b, w, h, |v| f64::from(v) / 255.0)
}

fn ssim_by<T: Copy>(
    a: &[[T; 3]],
    b: &[[T; 3]],
    w: usize,
    h: usize,
    f: impl Fn(T) -> f64,
) -> Result<f64, String> {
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
        let x: Vec<f64> = a.iter().map(|p| f(p[c])).collect();
        let y: Vec<f64> = b.iter().map(|p| f(p[c])).collect();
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

#[cfg(test)]
mod tests {
    use super::*;

    /// PSNR of stored images from the definition, by hand: 2×1 pixels differing by 10 codes in
    /// one channel and 5 in another: MSE = ((10/255)² + (5/255)²) / 6.
    #[test]
    fn psnr8_matches_the_hand_computed_value() {
        let a = [[100u8, 50, 0], [255, 255, 255]];
        let b = [[110u8, 50, 0], [255, 250, 255]];
        let mse = ((10.0f64 / 255.0).powi(2) + (5.0f64 / 255.0).powi(2)) / 6.0;
        let want = 10.0 * (1.0 / mse).log10();
        assert!((psnr8(&a, &b, None) - want).abs() < 1e-9);
        // 34.943216 dB: 10 log10(6 · 255² / 125).
        assert!((psnr8(&a, &b, None) - 34.943_215_982_434_98).abs() < 1e-6);
        assert!(
            (psnr8(&a, &b, Some(&[false, true])) - 10.0 * (3.0 * 255.0f64.powi(2) / 25.0).log10())
                .abs()
                < 1e-9
        );
    }

    /// SSIM of two constant 11×11 images: one window position, σ = 0, so
    /// SSIM = (2 μx μy + C1) / (μx² + μy² + C1) per channel.
    #[test]
    fn ssim8_of_constant_images_matches_the_definition() {
        let a = vec![[200u8, 100, 0]; 121];
        let b = vec![[150u8, 100, 30]; 121];
        let c1 = 0.01f64.powi(2);
        let f = |x: f64, y: f64| (2.0 * x * y + c1) / (x * x + y * y + c1);
        let want = (f(200.0 / 255.0, 150.0 / 255.0) + 1.0 + f(0.0, 30.0 / 255.0)) / 3.0;
        assert!((ssim8(&a, &b, 11, 11).unwrap() - want).abs() < 1e-6);
    }

    /// SSIM on a textured 12×11 image against a direct evaluation of the definition: weighted
    /// means, variances and covariance over each 11×11 window with the 2D Gaussian weights.
    #[test]
    fn ssim8_matches_a_direct_evaluation() {
        let (w, h) = (12usize, 11usize);
        let a: Vec<[u8; 3]> = (0..w * h)
            .map(|i| [(i * 37 % 256) as u8, (i * 11 % 200) as u8, 9])
            .collect();
        let b: Vec<[u8; 3]> = (0..w * h)
            .map(|i| [(i * 31 % 256) as u8, (i * 11 % 190) as u8, 12])
            .collect();
        let g1 = {
            let mut g: Vec<f64> = (0..11)
                .map(|i| (-((i as f64 - 5.0).powi(2)) / (2.0 * 1.5 * 1.5)).exp())
                .collect();
            let s: f64 = g.iter().sum();
            g.iter_mut().for_each(|v| *v /= s);
            g
        };
        let (c1, c2) = (0.01f64.powi(2), 0.03f64.powi(2));
        let mut total = 0.0;
        for c in 0..3 {
            let mut sum = 0.0;
            for ox in 0..=(w - 11) {
                let (mut mx, mut my, mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
                for y in 0..11 {
                    for x in 0..11 {
                        let wt = g1[x] * g1[y];
                        let p = f64::from(a[y * w + ox + x][c]) / 255.0;
                        let q = f64::from(b[y * w + ox + x][c]) / 255.0;
                        mx += wt * p;
                        my += wt * q;
                        sxx += wt * p * p;
                        syy += wt * q * q;
                        sxy += wt * p * q;
                    }
                }
                let (vx, vy, cxy) = (sxx - mx * mx, syy - my * my, sxy - mx * my);
                sum += ((2.0 * mx * my + c1) * (2.0 * cxy + c2))
                    / ((mx * mx + my * my + c1) * (vx + vy + c2));
            }
            total += sum / (w - 10) as f64;
        }
        assert!((ssim8(&a, &b, w, h).unwrap() - total / 3.0).abs() < 1e-6);
    }

    /// Every 8-bit code survives decoding to linear light and encoding back, so a stored frame
    /// read as floats is scored on its own bytes.
    #[test]
    fn stored_codes_round_trip_through_linear_light() {
        let lin: Vec<[f32; 3]> = (0..=255u8)
            .map(|v| [datasets_synth::render::srgb_to_linear(f32::from(v) / 255.0); 3])
            .collect();
        let back = stored(&lin);
        for (v, b) in back.iter().enumerate() {
            assert_eq!(b[0] as usize, v);
        }
    }
}

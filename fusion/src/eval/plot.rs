//! Small PNG plots drawn directly into pixels (no font rendering, so no labels: the figures
//! pair with the numbers in metrics.json/csv). Lines are drawn 2 px wide over a light grid whose
//! lines sit at round values (1, 2 or 5 × 10ᵏ).

use image::{Rgb, RgbImage};

/// One polyline: points in data units and its colour.
pub type Series = (Vec<(f64, f64)>, [u8; 3]);
/// One row of a comparison grid: ground truth and render, linear RGB.
pub type GridRow = (Vec<[f32; 3]>, Vec<[f32; 3]>);

/// Colours of the series: ground truth black, estimate red, then blue, green.
pub const COLORS: [[u8; 3]; 4] = [[20, 20, 20], [220, 40, 30], [30, 90, 220], [30, 160, 60]];

fn nice_step(range: f64) -> f64 {
    let raw = range / 6.0;
    let p = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * p)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * p)
}

fn line(img: &mut RgbImage, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: [u8; 3]) {
    let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
    for k in 0..=n {
        let t = k as f64 / n as f64;
        let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            let (px, py) = (x as i64 + dx, y as i64 + dy);
            if px >= 0 && py >= 0 && (px as u32) < img.width() && (py as u32) < img.height() {
                img.put_pixel(px as u32, py as u32, Rgb(c));
            }
        }
    }
}

/// Plots polylines (x, y) in data units; `equal_aspect` for maps (top views).
pub fn lines(series: &[Series], width: u32, height: u32, equal_aspect: bool) -> RgbImage {
    let mut img = RgbImage::from_pixel(width, height, Rgb([255, 255, 255]));
    let pts = series.iter().flat_map(|s| s.0.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, y) in pts {
        if x.is_finite() && y.is_finite() {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if !x0.is_finite() {
        return img;
    }
    let pad = 0.05 * (x1 - x0).max(y1 - y0).max(1e-9);
    let (mut x0, mut x1, mut y0, mut y1) = (x0 - pad, x1 + pad, y0 - pad, y1 + pad);
    let m = 20.0;
    let (pw, ph) = (f64::from(width) - 2.0 * m, f64::from(height) - 2.0 * m);
    if equal_aspect {
        let s = ((x1 - x0) / pw).max((y1 - y0) / ph);
        let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        x0 = cx - s * pw / 2.0;
        x1 = cx + s * pw / 2.0;
        y0 = cy - s * ph / 2.0;
        y1 = cy + s * ph / 2.0;
    }
    let to_px = |x: f64, y: f64| {
        (
            m + (x - x0) / (x1 - x0) * pw,
            m + (1.0 - (y - y0) / (y1 - y0)) * ph,
        )
    };
    // Grid.
    for (lo, hi, vertical) in [(x0, x1, true), (y0, y1, false)] {
        let step = nice_step(hi - lo);
        let mut v = (lo / step).ceil() * step;
        while v <= hi {
            let (a, b) = if vertical {
                (to_px(v, y0), to_px(v, y1))
            } else {
                (to_px(x0, v), to_px(x1, v))
            };
            let c = if v.abs() < 1e-12 {
                [150, 150, 150]
            } else {
                [225, 225, 225]
            };
            line(&mut img, a, b, c);
            v += step;
        }
    }
    // Frame.
    let corners = [to_px(x0, y0), to_px(x1, y0), to_px(x1, y1), to_px(x0, y1)];
    for k in 0..4 {
        line(&mut img, corners[k], corners[(k + 1) % 4], [90, 90, 90]);
    }
    for (pts, c) in series {
        for w in pts.windows(2) {
            line(&mut img, to_px(w[0].0, w[0].1), to_px(w[1].0, w[1].1), *c);
        }
    }
    img
}

/// Rows of ground truth | render | 4× absolute error, images of one size, sRGB-encoded.
pub fn comparison_grid(rows: &[GridRow], width: u32, height: u32) -> RgbImage {
    let mut img = RgbImage::new(3 * width, height * rows.len().max(1) as u32);
    let enc = |v: f32| datasets_synth::render::to_srgb8(v);
    for (r, (gt, est)) in rows.iter().enumerate() {
        for y in 0..height {
            for x in 0..width {
                let i = (y * width + x) as usize;
                let oy = r as u32 * height + y;
                img.put_pixel(x, oy, Rgb(gt[i].map(enc)));
                img.put_pixel(width + x, oy, Rgb(est[i].map(enc)));
                let e: f32 = (0..3).map(|c| (gt[i][c] - est[i][c]).abs()).sum::<f32>() / 3.0;
                let v = (4.0 * e * 255.0).min(255.0) as u8;
                img.put_pixel(2 * width + x, oy, Rgb([v, v / 3, 0]));
            }
        }
    }
    img
}

/// Encodes an RGB image as PNG bytes.
pub fn png(img: &RgbImage) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    // Encoding into memory only fails for zero-sized images, which callers never make.
    if img.write_to(&mut out, image::ImageFormat::Png).is_err() {
        return Vec::new();
    }
    out.into_inner()
}

//! The ground-truth renderer: CPU ray casting of the analytic scene with stratified, jittered
//! supersampling of each pixel's footprint, averaged in linear light. Depth is the z-depth of the
//! pixel-centre ray. Rows are rendered in parallel (rayon); every sample position comes from a
//! stateless hash, so the output does not depend on thread timing.

use crate::camera::Intrinsics;
use crate::rng::hash;
use crate::scene::Scene;
use glam::{DMat3, DMat4, DVec3};
use rayon::prelude::*;

/// How to render.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Samples per pixel along each axis: `spp × spp` stratified samples (default 4).
    pub spp: u32,
    /// Seed of the sample jitter.
    pub seed: u64,
    /// Jitter inside each stratum (true) or sample the stratum centres (false).
    pub jitter: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            spp: 4,
            seed: 0,
            jitter: true,
        }
    }
}

/// A rendered view: linear RGB in [0, 1] (row-major, y down) and z-depth in metres.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Linear RGB per pixel.
    pub rgb: Vec<[f32; 3]>,
    /// z-depth per pixel in metres (0 where the centre ray escapes, which a closed room never
    /// lets happen).
    pub depth: Vec<f32>,
}

/// Renders `scene` seen by a camera with intrinsics `k` at pose `c2w`.
pub fn render(scene: &Scene, k: &Intrinsics, c2w: &DMat4, opts: &RenderOptions) -> View {
    let r = DMat3::from_mat4(*c2w);
    let origin = c2w.w_axis.truncate();
    let n = opts.spp.max(1);
    let inv_n = 1.0 / f64::from(n);
    let weight = 1.0 / f64::from(n * n);
    let w = k.width as usize;
    let tracer = scene.tracer();
    let rows: Vec<(Vec<[f32; 3]>, Vec<f32>)> = (0..k.height)
        .into_par_iter()
        .map(|y| {
            let mut rgb = Vec::with_capacity(w);
            let mut depth = Vec::with_capacity(w);
            for x in 0..k.width {
                let mut acc = DVec3::ZERO;
                for sy in 0..n {
                    for sx in 0..n {
                        let (jx, jy) = if opts.jitter {
                            // One 64-bit hash per sample, split into two 32-bit jitters.
                            let h = hash(&[
                                opts.seed,
                                (u64::from(y) << 32) | u64::from(x),
                                u64::from(sy * n + sx),
                            ]);
                            let unit = |b: u64| (b & 0xFFFF_FFFF) as f64 * (1.0 / 4_294_967_296.0);
                            (unit(h), unit(h >> 32))
                        } else {
                            (0.5, 0.5)
                        };
                        let u = f64::from(x) - 0.5 + (f64::from(sx) + jx) * inv_n;
                        let v = f64::from(y) - 0.5 + (f64::from(sy) + jy) * inv_n;
                        let d = r * k.ray(u, v);
                        if let Some(hit) = tracer.intersect(origin, d, 1e-9) {
                            acc += tracer.shade(origin + d * hit.t, &hit);
                        }
                    }
                }
                let c = (acc * weight).clamp(DVec3::ZERO, DVec3::ONE);
                rgb.push([c.x as f32, c.y as f32, c.z as f32]);
                // The camera-frame ray has z = 1, so the ray parameter is the z-depth.
                let d = r * k.ray(f64::from(x), f64::from(y));
                depth.push(
                    tracer
                        .intersect(origin, d, 1e-9)
                        .map_or(0.0, |h| h.t as f32),
                );
            }
            (rgb, depth)
        })
        .collect();
    let mut view = View {
        width: k.width,
        height: k.height,
        rgb: Vec::with_capacity(k.pixels()),
        depth: Vec::with_capacity(k.pixels()),
    };
    for (rgb, depth) in rows {
        view.rgb.extend(rgb);
        view.depth.extend(depth);
    }
    view
}

/// sRGB encoding of a linear value in [0, 1] (IEC 61966-2-1).
pub fn linear_to_srgb(c: f32) -> f32 {
    let c = c.clamp(0.0, 1.0);
    if c <= 0.003_130_8 {
        12.92 * c
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

/// sRGB decoding to linear.
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.040_45 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear value to an 8-bit sRGB code.
pub fn to_srgb8(c: f32) -> u8 {
    (linear_to_srgb(c) * 255.0).round() as u8
}

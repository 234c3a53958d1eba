//! Procedural surface textures, evaluated at surface coordinates (u, v) in metres.
//!
//! They span low to very high spatial frequency on purpose: sharp stripes and checkers near the
//! Nyquist limit of the default resolution (at scale 0.25, fx = 150 px, a pixel at 2 m covers
//! 1.3 cm, so a 2.7 cm period is at Nyquist), multi-octave value noise, glyph-like bitmaps and a
//! zone plate (a chirp through every frequency), so point sampling visibly aliases.

use crate::rng::{hash, hash_unit};
use serde::{Deserialize, Serialize};

/// A scalar pattern t(u, v) ∈ [0, 1] that blends a material's two colours.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Texture {
    /// Constant 0 (colour A everywhere).
    Solid,
    /// Square-wave stripes of the given period (m) across direction `angle` (rad).
    Stripes {
        /// Full period, metres.
        period: f64,
        /// Direction of variation, radians from the u axis.
        angle: f64,
    },
    /// Checkerboard of square cells of side `size` (m).
    Checker {
        /// Cell side, metres.
        size: f64,
    },
    /// Fractal value noise: `octaves` octaves from `period` (m) down, gain ½, lacunarity 2.
    Noise {
        /// Period of the coarsest octave, metres.
        period: f64,
        /// Number of octaves.
        octaves: u32,
        /// Lattice seed.
        seed: u64,
    },
    /// Rows of 5×7 pseudo-random glyphs; each glyph cell (with one-dot spacing) is `cell` m wide.
    Glyphs {
        /// Width of one glyph cell (6 dots), metres.
        cell: f64,
        /// Glyph seed.
        seed: u64,
    },
    /// Zone plate ½ + ½ cos(k r²) about `center`: local frequency k r / π cycles per metre.
    ZonePlate {
        /// Chirp rate, rad / m².
        k: f64,
        /// Centre in (u, v), metres.
        center: [f64; 2],
    },
}

fn smooth(t: f64) -> f64 {
    t * t * (3.0 - 2.0 * t)
}

fn lattice(seed: u64, octave: u32, i: i64, j: i64) -> f64 {
    // One mixing round per lattice point: this is the renderer's innermost texture cost.
    let key = seed
        ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ u64::from(octave).wrapping_mul(0x1656_67B1_9E37_79F9);
    (crate::rng::mix(key) >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

fn value_noise(seed: u64, octave: u32, u: f64, v: f64) -> f64 {
    let (fu, fv) = (u.floor(), v.floor());
    let (i, j) = (fu as i64, fv as i64);
    let (a, b) = (smooth(u - fu), smooth(v - fv));
    let n00 = lattice(seed, octave, i, j);
    let n10 = lattice(seed, octave, i + 1, j);
    let n01 = lattice(seed, octave, i, j + 1);
    let n11 = lattice(seed, octave, i + 1, j + 1);
    let top = n00 + (n10 - n00) * a;
    let bottom = n01 + (n11 - n01) * a;
    top + (bottom - top) * b
}

impl Texture {
    /// The pattern value at (u, v) metres, in [0, 1].
    pub fn eval(&self, u: f64, v: f64) -> f64 {
        match *self {
            Texture::Solid => 0.0,
            Texture::Stripes { period, angle } => {
                let s = (u * angle.cos() + v * angle.sin()) / period;
                if s - s.floor() < 0.5 { 1.0 } else { 0.0 }
            }
            Texture::Checker { size } => {
                let parity = ((u / size).floor() as i64 + (v / size).floor() as i64) & 1;
                parity as f64
            }
            Texture::Noise {
                period,
                octaves,
                seed,
            } => {
                let (mut sum, mut amp, mut norm, mut freq) = (0.0, 1.0, 0.0, 1.0 / period);
                for o in 0..octaves.max(1) {
                    sum += amp * value_noise(seed, o, u * freq, v * freq);
                    norm += amp;
                    amp *= 0.5;
                    freq *= 2.0;
                }
                // Stretch the contrast: fBm concentrates around ½.
                ((sum / norm - 0.5) * 2.2 + 0.5).clamp(0.0, 1.0)
            }
            Texture::Glyphs { cell, seed } => {
                let dot = cell / 6.0;
                let (cu, cv) = ((u / dot).floor() as i64, (v / dot).floor() as i64);
                let (gi, gj) = (cu.div_euclid(6), cv.div_euclid(8));
                let (x, y) = (cu.rem_euclid(6), cv.rem_euclid(8));
                if x == 5 || y == 7 {
                    return 0.0;
                }
                // Some glyph slots are blank, like spaces between words.
                if hash_unit(&[seed, gi as u64, gj as u64, 99]) < 0.18 {
                    return 0.0;
                }
                let bits = hash(&[seed, gi as u64, gj as u64]);
                let bit = (y * 5 + x) as u32;
                if (bits >> bit) & 1 == 1 && (bits >> (bit + 35).min(63)) & 1 == 1 {
                    1.0
                } else if (bits >> bit) & 1 == 1 {
                    0.6
                } else {
                    0.0
                }
            }
            Texture::ZonePlate { k, center } => {
                let (du, dv) = (u - center[0], v - center[1]);
                0.5 + 0.5 * (k * (du * du + dv * dv)).cos()
            }
        }
    }

    /// The finest spatial period of the pattern in metres (infinite for `Solid`; a zone plate's
    /// period shrinks without bound, so it reports 0).
    pub fn finest_period(&self) -> f64 {
        match *self {
            Texture::Solid => f64::INFINITY,
            Texture::Stripes { period, .. } => period,
            Texture::Checker { size } => 2.0 * size,
            Texture::Noise {
                period, octaves, ..
            } => period / f64::from(1u32 << octaves.clamp(1, 31).saturating_sub(1)),
            Texture::Glyphs { cell, .. } => cell / 3.0,
            Texture::ZonePlate { .. } => 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patterns_stay_in_range_and_vary() {
        let textures = [
            Texture::Stripes {
                period: 0.03,
                angle: 0.3,
            },
            Texture::Checker { size: 0.02 },
            Texture::Noise {
                period: 0.5,
                octaves: 6,
                seed: 3,
            },
            Texture::Glyphs {
                cell: 0.03,
                seed: 5,
            },
            Texture::ZonePlate {
                k: 300.0,
                center: [0.5, 0.5],
            },
        ];
        for t in &textures {
            let mut lo: f64 = 1.0;
            let mut hi: f64 = 0.0;
            for i in 0..400 {
                for j in 0..40 {
                    let x = t.eval(i as f64 * 0.0031, j as f64 * 0.0173);
                    assert!((0.0..=1.0).contains(&x), "{t:?} gave {x}");
                    lo = lo.min(x);
                    hi = hi.max(x);
                }
            }
            assert!(hi - lo > 0.5, "{t:?} has too little contrast: {lo}..{hi}");
        }
        assert_eq!(Texture::Solid.eval(1.0, 2.0), 0.0);
    }
}

//! The channel frequency response: the plane-wave sum of the specular paths over the UE's antenna
//! array and the subcarriers, plus complex white Gaussian noise.

use super::{RadioConfig, RadioPath};
use crate::rng::Rng;
use glam::{DMat3, DMat4, DVec3};
use std::f64::consts::TAU;

/// Subcarriers between exact phasor evaluations in the CFR loop (rotation in between).
const PHASOR_BLOCK: usize = 64;

fn cmul(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0]]
}

/// `exp(−j 2π x)`, with x reduced to its fractional part first for accuracy.
fn cis_neg_cycles(x: f64) -> [f64; 2] {
    let (s, c) = (-TAU * (x - x.floor())).sin_cos();
    [c, s]
}

/// The CFR of base station `bs` at a UE with pose `c2w`: antenna-major, subcarrier-minor
/// (`antennas × subcarriers` values), from the paths of `paths` whose `bs` matches. With
/// `noise = Some(rng)` complex white Gaussian noise of variance [`RadioConfig::noise_variance`]
/// is added (real part first, antenna-major, subcarrier-minor); `None` gives the noise-free CFR.
pub fn channel_response(
    cfg: &RadioConfig,
    c2w: &DMat4,
    paths: &[RadioPath],
    bs: usize,
    noise: Option<&mut Rng>,
) -> Vec<[f32; 2]> {
    let n = cfg.subcarriers;
    let rot = DMat3::from_mat4(*c2w);
    let (f0, df) = (cfg.first_frequency(), cfg.subcarrier_spacing());
    let c = cfg.speed_of_light;
    let mut acc = vec![[0.0f64; 2]; cfg.array.len() * n];
    for (a, r) in cfg.array.positions_body.iter().enumerate() {
        let r = rot * DVec3::from(*r);
        let row = &mut acc[a * n..(a + 1) * n];
        for p in paths.iter().filter(|p| p.bs == bs) {
            let tau = p.delay_s - DVec3::from(p.arrival_direction_world).dot(r) / c;
            let step = cis_neg_cycles(df * tau);
            // Exact phasor every PHASOR_BLOCK subcarriers, rotated by `step` in between.
            for (b, block) in row.chunks_mut(PHASOR_BLOCK).enumerate() {
                let k = b * PHASOR_BLOCK;
                let mut z = cmul(p.gain, cis_neg_cycles((f0 + k as f64 * df) * tau));
                for h in block {
                    h[0] += z[0];
                    h[1] += z[1];
                    z = cmul(z, step);
                }
            }
        }
    }
    if let Some(rng) = noise {
        let sigma = (cfg.noise_variance() / 2.0).sqrt();
        for h in &mut acc {
            h[0] += sigma * rng.normal();
            h[1] += sigma * rng.normal();
        }
    }
    acc.iter().map(|h| [h[0] as f32, h[1] as f32]).collect()
}

//! Position error bound (PEB) of a multipath snapshot: the square root of the trace of the
//! inverse equivalent Fisher information of the receiver position, from the delays and angles
//! of arrival of every visible specular path (Shen & Win 2010; Leitinger et al., "Evaluation
//! of position-related information in multipath components for indoor positioning", IEEE JSAC
//! 2015), with the map (the VA positions) and the receiver's orientation known.
//!
//! Signal model, per path with complex amplitude α and source (VA) v, at antenna m (body
//! position r_m, world R r_m) and subcarrier f_n:
//! s_mn = α exp(−j 2π f_n (‖v − p‖ − u·R r_m) / c), u = (v − p)/‖v − p‖,
//! in complex white noise of variance σ² per sample. The amplitude and phase are nuisance
//! parameters; with the paths resolvable (disjoint in delay or angle), each path adds the
//! Schur complement of its phase:
//! J_k = (2 |α|² / σ²) Σ_mn (∇ψ_mn − ∇ψ̄)(∇ψ_mn − ∇ψ̄)ᵀ, ∇ψ_mn = −(2π f_n / c) g_m,
//! g_m = −u + (I − u uᵀ) R r_m / ‖v − p‖.
//! The per-path SINR is |α|² M N / σ² (all antennas and subcarriers integrated). For an array
//! whose element positions have zero mean and isotropic second moment M s² I, this reduces to
//! the closed form J_k = 8π² SINR_k / c² (β² u uᵀ + (f̄² + β²) s² / d² (I − u uᵀ)), β² the
//! mean squared subcarrier offset from the centre f̄: range information along u, angle
//! information across it (tested against this form).

use glam::{DMat3, DVec3};

/// The receiver: array, band and noise.
#[derive(Debug, Clone, PartialEq)]
pub struct Receiver {
    /// Antenna positions in the body frame, metres.
    pub elements: Vec<DVec3>,
    /// Subcarrier frequencies, Hz.
    pub frequencies: Vec<f64>,
    /// Noise variance per complex sample.
    pub noise_variance: f64,
    /// Propagation speed, m/s.
    pub speed_of_light: f64,
}

/// One visible path: its source (the VA, or the base station for line of sight) and |α|².
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathSource {
    /// World position of the VA.
    pub source: DVec3,
    /// Squared magnitude of the complex amplitude.
    pub power: f64,
}

/// The bound of one snapshot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bound {
    /// √tr(J⁻¹) from delays and angles, metres (infinite when J is singular).
    pub peb: f64,
    /// The same from the delays alone (the angle terms dropped), metres.
    pub peb_delay_only: f64,
    /// Paths used.
    pub paths: usize,
}

impl Receiver {
    /// SINR of a path of power |α|²: |α|² M N / σ².
    pub fn sinr(&self, power: f64) -> f64 {
        power * (self.elements.len() * self.frequencies.len()) as f64 / self.noise_variance
    }

    /// The Fisher information of the position p (3 × 3) from one path; `delay_only` drops the
    /// antenna terms (an omnidirectional receiver of the same SINR).
    pub fn path_information(
        &self,
        p: DVec3,
        rotation: DMat3,
        path: &PathSource,
        delay_only: bool,
    ) -> DMat3 {
        let d = path.source.distance(p);
        if d < 1e-9 || path.power <= 0.0 {
            return DMat3::ZERO;
        }
        let u = (path.source - p) / d;
        let proj = DMat3::IDENTITY - outer(u, u);
        let k = std::f64::consts::TAU / self.speed_of_light;
        let g: Vec<DVec3> = self
            .elements
            .iter()
            .map(|r| {
                if delay_only {
                    -u
                } else {
                    -u + proj * (rotation * *r) / d
                }
            })
            .collect();
        let count = (g.len() * self.frequencies.len()) as f64;
        let mut mean = DVec3::ZERO;
        for gm in &g {
            for f in &self.frequencies {
                mean += *gm * (-k * f);
            }
        }
        mean /= count;
        let mut j = DMat3::ZERO;
        for gm in &g {
            for f in &self.frequencies {
                let e = *gm * (-k * f) - mean;
                j += outer(e, e);
            }
        }
        j * (2.0 * path.power / self.noise_variance)
    }

    /// The bound at position `p` with orientation `rotation` (body to world) from `paths`.
    pub fn bound(&self, p: DVec3, rotation: DMat3, paths: &[PathSource]) -> Bound {
        let mut j = DMat3::ZERO;
        let mut jd = DMat3::ZERO;
        for path in paths {
            j += self.path_information(p, rotation, path, false);
            jd += self.path_information(p, rotation, path, true);
        }
        Bound {
            peb: trace_inverse(j).sqrt(),
            peb_delay_only: trace_inverse(jd).sqrt(),
            paths: paths.len(),
        }
    }
}

fn outer(a: DVec3, b: DVec3) -> DMat3 {
    DMat3::from_cols(a * b.x, a * b.y, a * b.z)
}

/// tr(J⁻¹), infinite for a singular (or nearly singular) J.
fn trace_inverse(j: DMat3) -> f64 {
    let det = j.determinant();
    let scale = j.x_axis.length() * j.y_axis.length() * j.z_axis.length();
    if !(det.is_finite() && det > 1e-12 * scale) || scale == 0.0 {
        return f64::INFINITY;
    }
    let inv = j.inverse();
    inv.x_axis.x + inv.y_axis.y + inv.z_axis.z
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 3×3×3 cube of spacing h centred on the origin: per-axis second moment s² = 2h²/3.
    fn receiver(h: f64) -> Receiver {
        let mut elements = Vec::new();
        for i in -1..=1 {
            for j in -1..=1 {
                for k in -1..=1 {
                    elements.push(DVec3::new(i as f64, j as f64, k as f64) * h);
                }
            }
        }
        let (fc, b, n) = (7e9, 2e9, 64);
        let frequencies = (0..n)
            .map(|i| fc + (i as f64 - (n as f64 - 1.0) / 2.0) * b / n as f64)
            .collect();
        Receiver {
            elements,
            frequencies,
            noise_variance: 1e-9,
            speed_of_light: 299_792_458.0,
        }
    }

    #[test]
    fn one_los_path_matches_the_closed_form() {
        let rx = receiver(0.02);
        let p = DVec3::new(1.0, 2.0, 1.2);
        let bs = DVec3::new(4.0, -1.0, 2.5);
        let path = PathSource {
            source: bs,
            power: 1e-8,
        };
        let rot = DMat3::from_euler(glam::EulerRot::XYZ, 0.3, -0.2, 1.1);
        let j = rx.path_information(p, rot, &path, false);
        // Closed form.
        let f = &rx.frequencies;
        let fbar = f.iter().sum::<f64>() / f.len() as f64;
        let beta2 = f.iter().map(|x| (x - fbar) * (x - fbar)).sum::<f64>() / f.len() as f64;
        let s2 = 2.0 * 0.02 * 0.02 / 3.0;
        let d = bs.distance(p);
        let u = (bs - p) / d;
        let sinr = rx.sinr(path.power);
        let c = rx.speed_of_light;
        let k = 8.0 * std::f64::consts::PI.powi(2) * sinr / (c * c);
        let expect = (outer(u, u) * beta2
            + (DMat3::IDENTITY - outer(u, u)) * ((fbar * fbar + beta2) * s2 / (d * d)))
            * k;
        for (a, b) in j.to_cols_array().iter().zip(expect.to_cols_array()) {
            assert!(
                (a - b).abs() <= 1e-9 * expect.x_axis.length().max(1.0),
                "{j} vs {expect}"
            );
        }
        // The PEB: range variance along u plus two angle variances across it.
        let bound = rx.bound(p, rot, &[path]);
        let closed = (1.0 / (k * beta2) + 2.0 * d * d / (k * (fbar * fbar + beta2) * s2)).sqrt();
        assert!(
            (bound.peb - closed).abs() < 1e-9 * closed,
            "{} vs {closed}",
            bound.peb
        );
        // Delay alone cannot fix a position from one path.
        assert!(bound.peb_delay_only.is_infinite());
    }

    #[test]
    fn more_paths_never_loosen_the_bound() {
        let rx = receiver(0.02);
        let p = DVec3::new(1.0, 2.0, 1.2);
        let sources = [
            DVec3::new(4.0, -1.0, 2.5),
            DVec3::new(-4.0, -1.0, 2.5),
            DVec3::new(4.0, 9.0, 2.5),
            DVec3::new(4.0, -1.0, -2.5),
        ];
        let mut last = f64::INFINITY;
        for n in 1..=sources.len() {
            let paths: Vec<PathSource> = sources[..n]
                .iter()
                .map(|s| PathSource {
                    source: *s,
                    power: 1e-8 / s.distance(p).powi(2),
                })
                .collect();
            let b = rx.bound(p, DMat3::IDENTITY, &paths);
            assert!(
                b.peb <= last * (1.0 + 1e-12),
                "{n} paths: {} > {last}",
                b.peb
            );
            assert!(b.peb <= b.peb_delay_only);
            last = b.peb;
        }
        // Four non-coplanar delays fix the position without angles.
        let paths: Vec<PathSource> = sources
            .iter()
            .map(|s| PathSource {
                source: *s,
                power: 1e-8,
            })
            .collect();
        assert!(
            rx.bound(p, DMat3::IDENTITY, &paths)
                .peb_delay_only
                .is_finite()
        );
    }
}

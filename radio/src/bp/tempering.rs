//! Tempered agent updates: while only the physical anchors inform the agent, a sharp first
//! fix is applied in stages (see `BpParams::tempering_ess`).

use super::particles::{jitter, measure};
use super::{BpSlam, MeasModel};
use crate::rng::resample_systematic;
use glam::{DMat3, DVec3};

/// The agent-message terms of one physical anchor: its position and, per measurement, the
/// model and the association message ζ_{m→PA}.
pub(super) struct PaTerm {
    pub(super) anchor: DVec3,
    pub(super) terms: Vec<(MeasModel, f64)>,
}

impl PaTerm {
    /// ln of the PA's message to an agent at `x`: 1 − P_d + Σ_m ζ_m P_d f(z_m | x) / (μ_c f_c).
    fn log_message(&self, x: DVec3, pd: f64, angles: bool, rt: &DMat3) -> f64 {
        let h = measure(self.anchor - x, angles, rt);
        let mut g = 1.0 - pd;
        for (mm, zeta) in &self.terms {
            let q = mm.distance2(&h);
            if q < 80.0 {
                g += zeta * mm.scale * (-0.5 * q).exp();
            }
        }
        g.max(1e-300).ln()
    }
}

/// Effective sample size of log weights.
pub(super) fn ess_of(logw: &[f64]) -> f64 {
    let max = logw.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (mut s1, mut s2) = (0.0, 0.0);
    for l in logw {
        let w = (l - max).exp();
        s1 += w;
        s2 += w * w;
    }
    s1 * s1 / s2
}

impl BpSlam {
    /// Applies the PA-only agent log-likelihood `logw` in tempered stages: each stage takes
    /// the largest exponent β that keeps the effective sample size at N/2, resamples by
    /// exp(β·logw), regularises the cloud (Gaussian kernel, Silverman's bandwidth) and
    /// re-evaluates the likelihood at the moved particles. Returns uniform log weights.
    pub(super) fn tempered_update(
        &mut self,
        mut logw: Vec<f64>,
        pa_terms: &[PaTerm],
        angles: bool,
        rt: &DMat3,
    ) -> Vec<f64> {
        let n = self.pos.len();
        let pd = self.params.detection_probability;
        let mut remaining = 1.0f64;
        for _ in 0..64 {
            let target = 0.5 * n as f64;
            let scaled = |b: f64| logw.iter().map(|l| l * b).collect::<Vec<_>>();
            let beta = if ess_of(&scaled(remaining)) >= target {
                remaining
            } else {
                let (mut lo, mut hi) = (0.0, remaining);
                for _ in 0..40 {
                    let mid = 0.5 * (lo + hi);
                    if ess_of(&scaled(mid)) >= target {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                lo.max(remaining * 1e-6)
            };
            let max = logw.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let w: Vec<f64> = logw.iter().map(|l| ((l - max) * beta).exp()).collect();
            let idx = resample_systematic(&w, n, &mut self.rng);
            let (op, ov) = (std::mem::take(&mut self.pos), std::mem::take(&mut self.vel));
            self.pos = idx.iter().map(|&i| op[i]).collect();
            self.vel = idx.iter().map(|&i| ov[i]).collect();
            jitter(&mut self.pos, self.dim, 1.0, &mut self.rng);
            remaining -= beta;
            if remaining <= 1e-9 {
                break;
            }
            logw = self
                .pos
                .iter()
                .map(|x| {
                    pa_terms
                        .iter()
                        .map(|t| t.log_message(*x, pd, angles, rt))
                        .sum()
                })
                .collect();
        }
        vec![0.0; n]
    }
}

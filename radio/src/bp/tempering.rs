//! Tempered agent updates: while only the physical anchors inform the agent, a sharp first
//! fix is applied in stages (see `BpParams::tempering_ess`).

use super::particles::{jitter, measure};
use super::{BpSlam, MeasModel};
use crate::measurement::{Measurement, aoa_direction};
use crate::rng::resample_systematic;
use glam::{DMat3, DVec3};

/// The agent-message terms of one physical anchor: its position and, per measurement, the
/// model and the association message ζ_{m→PA}.
pub(super) struct PaTerm {
    pub(super) anchor: DVec3,
    pub(super) terms: Vec<(MeasModel, f64)>,
}

impl PaTerm {
    /// ln of the PA's message to an agent at `x`: 1 − P_d + Σ_m ζ_m P_d f(z_m | x) / (μ_c f_c),
    /// summed in the log domain so that a particle far out in the tails (a millimetre line of
    /// sight against a prior of decimetres) still gets a finite, ordered weight: with every
    /// particle beyond a cut-off the message would be flat and the fix lost.
    pub(super) fn log_message(&self, x: DVec3, pd: f64, angles: bool, rt: &DMat3) -> f64 {
        let h = measure(self.anchor - x, angles, rt);
        let miss = (1.0 - pd).max(1e-300).ln();
        let mut logs = Vec::with_capacity(self.terms.len());
        for (mm, zeta) in &self.terms {
            let f = zeta * mm.scale;
            if f > 0.0 {
                logs.push(f.ln() - 0.5 * mm.distance2(&h));
            }
        }
        let max = logs.iter().copied().fold(miss, f64::max);
        let s: f64 = (miss - max).exp() + logs.iter().map(|l| (l - max).exp()).sum::<f64>();
        max + s.ln()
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

    /// The first fix with angles of arrival (see `BpParams::first_fix_proposal`): half the
    /// agent particles are drawn again around the positions that the measurements imply when
    /// read as the line of sight of their PA (`PA − R·dir(az, el)·d`, those inside the prior
    /// ball), the other half stay draws of the prior. Returns the log importance weights
    /// ln(prior / proposal) of every particle, onto which the PA messages are then added, so
    /// the weighted cloud is still the posterior: it only has particles where the posterior
    /// lives, which a ball of decimetres holds none of against a millimetre line of sight.
    pub(super) fn first_fix_proposal(
        &mut self,
        measurements: &[Measurement],
        rot: &DMat3,
        dt: f64,
    ) -> Option<Vec<f64>> {
        let n = self.pos.len();
        let centre = self.prior_centre + self.prior_velocity * dt;
        let radius = self.prior_radius;
        if radius <= 0.0 {
            return None;
        }
        // Candidates: (position, isotropic standard deviation).
        let pas = self.pa_positions();
        let mut cand: Vec<(DVec3, f64)> = Vec::new();
        for m in measurements {
            let Some(a) = m.aoa else { continue };
            let mm = self.model(m);
            let anchor = pas[m.pa];
            let x = anchor - *rot * aoa_direction(a.az, a.el) * m.distance;
            let sd = (mm.var[0] + m.distance * m.distance * (mm.var[1] + mm.var[2])).sqrt();
            if (x - centre).length() <= radius + 3.0 * sd {
                cand.push((x, 2.0 * sd.max(1e-4)));
            }
        }
        if cand.is_empty() {
            return None;
        }
        let volume = 4.0 / 3.0 * std::f64::consts::PI * radius.powi(3);
        let half = 0.5;
        let nc = cand.len() as f64;
        for i in 0..n {
            if self.rng.uniform() < half {
                continue;
            }
            let k = ((self.rng.uniform() * nc) as usize).min(cand.len() - 1);
            let (x, sd) = cand[k];
            self.pos[i] =
                x + DVec3::new(self.rng.normal(), self.rng.normal(), self.rng.normal()) * sd;
        }
        let logw = self
            .pos
            .iter()
            .map(|x| {
                let inside = (*x - centre).length() <= radius;
                let prior = if inside { 1.0 / volume } else { 0.0 };
                let mut q = half * prior;
                for (c, sd) in &cand {
                    let d2 = (*x - *c).length_squared() / (sd * sd);
                    if d2 < 80.0 {
                        q += (1.0 - half) / nc * (-0.5 * d2).exp()
                            / (std::f64::consts::TAU.powf(1.5) * sd.powi(3));
                    }
                }
                if prior > 0.0 && q > 0.0 {
                    (prior / q).ln()
                } else {
                    f64::NEG_INFINITY
                }
            })
            .collect();
        Some(logw)
    }
}

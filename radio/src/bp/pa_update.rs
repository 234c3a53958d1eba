//! One physical anchor's part of a step (sections 2–5 of the module doc): the legacy PVAs'
//! prediction and predicted measurements, the association inputs, the message passing, the
//! per-particle beliefs (existence, agent messages, resampling), new PVAs and pruning.

use super::association::associate;
use super::particles::{
    jitter, measure, moments, new_pva_constant, raise_spread, shuffle, shuffle2, weighted_mean_cov,
};
use super::refine::Obs;
use super::tempering::PaTerm;
use super::{BpParams, BpSlam, MeasModel, Pva, wrap};
use crate::measurement::{Measurement, aoa_direction};
use crate::rng::{Rng, resample_systematic};
use glam::{DMat3, DVec3};
use rayon::prelude::*;
use std::f64::consts::TAU;

/// What every PA's update of one step shares.
pub(super) struct StepCtx<'a> {
    pub p: &'a BpParams,
    /// Transposed input orientation (world to body).
    pub rt: DMat3,
    /// Input orientation (body to world).
    pub rot: DMat3,
    /// Measurements carry angles (3D with an orientation).
    pub angles: bool,
    /// Birth intensity per unit volume.
    pub birth: f64,
    pub step_seed: u64,
    /// Floor on a resampled PVA cloud's per-axis spread, metres.
    pub spread_floor: f64,
    /// New PVAs may be born this step.
    pub births: bool,
    /// 2 or 3.
    pub dim: usize,
}

/// What one PA's update hands back.
pub(super) struct PaOutcome {
    /// The PA's agent-message terms (for a tempered agent update).
    pub term: Option<PaTerm>,
    /// Some PVA other than the PA informed the agent.
    pub vas_inform: bool,
    pub da_iterations: usize,
    pub pvas: usize,
    pub detected: usize,
    /// The measurements associated with a PVA (or the PA) at the refinement's threshold.
    pub obs: Vec<Obs>,
}

/// A legacy PVA's prediction.
struct Pred {
    h: Vec<[f64; 3]>,
    mean: [f64; 3],
    var: [f64; 3],
    r_pred: f64,
    partner: Vec<usize>,
    informs_agent: bool,
}

impl BpSlam {
    /// Updates PA `j` with its measurements of `input`, adding its PVAs' messages to
    /// `agent_logw` (one log weight per agent particle).
    pub(super) fn update_pa(
        &mut self,
        j: usize,
        measurements: &[Measurement],
        ctx: &StepCtx<'_>,
        agent_logw: &mut [f64],
    ) -> PaOutcome {
        let p = ctx.p;
        let n = p.particles;
        let meas: Vec<&Measurement> = measurements.iter().filter(|m| m.pa == j).collect();
        let models: Vec<MeasModel> = meas.iter().map(|m| self.model(m)).collect();
        let nm = models.len();
        let pos = &self.pos;
        let dim = self.dim;
        let state = &mut self.pas[j];
        state.undetected = state.undetected * p.survival_probability + ctx.birth;
        // 2. Legacy prediction + predicted measurements (parallel over PVAs).
        let preds = predict_pvas(&mut state.pvas, pos, dim, j, ctx);
        let nk = preds.len();
        // β inputs ((M+1) × K) and ξ.
        let pd = p.detection_probability;
        let (beta0, beta) = association_inputs(&preds, &models, pd);
        let v_new: Vec<f64> = models
            .iter()
            .map(|mm| {
                if ctx.births {
                    state.undetected * pd * new_pva_constant(dim, mm) / mm.clutter
                } else {
                    0.0
                }
            })
            .collect();
        // 3. Data association.
        let da = associate(
            &beta0,
            &beta,
            &v_new,
            nk,
            nm,
            p.da_max_iterations,
            p.da_tolerance,
        );
        // The associations the refinement keeps.
        let mut obs = Vec::new();
        if p.refine_iterations > 0 {
            for (k, v) in state.pvas.iter().enumerate() {
                for (m, mm) in models.iter().enumerate() {
                    let prob = da.probabilities[(m + 1) * nk + k];
                    if prob >= p.refine_min_probability {
                        obs.push(Obs {
                            pa: j,
                            id: v.id,
                            z: mm.z,
                            var: mm.var,
                            n: mm.n,
                            prob,
                        });
                    }
                }
            }
        }
        // 4. Legacy beliefs (parallel over PVAs): per-particle weights.
        let zeta = &da.zeta;
        let results = legacy_weights(&state.pvas, &preds, &models, zeta, pos, ctx);
        // Existence, agent messages, resampling.
        let mut rng = Rng::new(ctx.step_seed, 0xC0FFEE ^ j as u64);
        let term = state.pvas.iter().position(|v| v.known).map(|k| PaTerm {
            anchor: state.pvas[k].particles[0],
            terms: models
                .iter()
                .enumerate()
                .map(|(m, mm)| (*mm, zeta[m * nk + k]))
                .collect(),
        });
        let vas_inform = preds
            .iter()
            .zip(&state.pvas)
            .any(|(pr, v)| pr.informs_agent && !v.known);
        // The PA's own message in the log domain (see `PaTerm::log_message`).
        let pa_log: Option<Vec<f64>> = term.as_ref().map(|t| {
            pos.par_iter()
                .map(|x| t.log_message(*x, pd, ctx.angles, &ctx.rt))
                .collect()
        });
        apply_beliefs(
            &mut state.pvas,
            &preds,
            results,
            pa_log.as_deref(),
            agent_logw,
            ctx,
            &mut rng,
        );
        if ctx.births {
            state.undetected *= 1.0 - pd;
        }
        // New PVAs.
        for (r, particles) in new_pvas(&models, &v_new, &da.iota, pos, ctx, &mut rng) {
            state.pvas.push(Pva {
                id: self.next_id,
                particles,
                weights: vec![1.0 / n as f64; n],
                existence: r,
                born: self.step,
                known: false,
                detected_steps: 0,
                confirmed_existence: 0.0,
            });
            self.next_id += 1;
        }
        // 5. Pruning; a confirmed VA is kept in the map as retired.
        for v in state.pvas.iter_mut().filter(|v| !v.known) {
            if v.existence > p.retire_existence {
                v.detected_steps += 1;
                v.confirmed_existence = v.existence;
            }
        }
        let mut retired = Vec::new();
        for v in state.pvas.iter().filter(|v| !v.known) {
            if v.existence < p.prune_threshold
                && p.retire_min_steps > 0
                && v.detected_steps >= p.retire_min_steps
            {
                let (m, c) = weighted_mean_cov(&v.particles, &v.weights);
                retired.push(super::VaEstimate {
                    pa: j,
                    id: v.id,
                    position: m.to_array(),
                    covariance: c,
                    existence: v.confirmed_existence,
                    born: v.born,
                    is_pa: false,
                    retired: true,
                });
            }
        }
        // A PVA born this step is kept through its first update (`birth_prune_threshold`).
        let step = self.step;
        state
            .pvas
            .retain(|v| v.known || v.existence >= p.prune_threshold || v.born == step);
        // A newly retired VA replaces an older retired one at the same place.
        let d_merge = p.retire_merge_distance;
        for r in retired {
            let x = DVec3::from(r.position);
            self.retired
                .retain(|o| o.pa != j || DVec3::from(o.position).distance(x) >= d_merge);
            self.retired.push(r);
        }
        PaOutcome {
            term,
            vas_inform,
            da_iterations: da.iterations,
            pvas: state.pvas.len(),
            detected: state
                .pvas
                .iter()
                .filter(|v| !v.known && v.existence > p.detection_threshold)
                .count(),
            obs,
        }
    }
}

/// Section 2: each legacy PVA's prediction (regularisation noise, predicted existence), its
/// predicted measurement per paired particle and their moments, and the partners of its
/// agent message.
fn predict_pvas(
    pvas: &mut [Pva],
    pos: &[DVec3],
    dim: usize,
    j: usize,
    ctx: &StepCtx<'_>,
) -> Vec<Pred> {
    let (p, angles, rt) = (ctx.p, ctx.angles, &ctx.rt);
    pvas.par_iter_mut()
        .map(|v| {
            let mut rng = Rng::new(
                ctx.step_seed,
                v.id.wrapping_mul(2).wrapping_add(j as u64 * 7919),
            );
            if !v.known && p.anchor_noise_std > 0.0 {
                for a in &mut v.particles {
                    *a += DVec3::new(
                        rng.normal(),
                        rng.normal(),
                        if dim == 3 { rng.normal() } else { 0.0 },
                    ) * p.anchor_noise_std;
                }
            }
            let r_pred = if v.known {
                1.0
            } else {
                v.existence * p.survival_probability
            };
            let h: Vec<[f64; 3]> = v
                .particles
                .iter()
                .zip(pos)
                .map(|(a, x)| measure(*a - *x, angles, rt))
                .collect();
            let (mean, var) = moments(&h, &v.weights, angles);
            // Partners for the agent message: PVA particles drawn from the weighted
            // belief, in random order.
            let partner = if v.known {
                Vec::new()
            } else {
                let mut idx = resample_systematic(&v.weights, v.particles.len(), &mut rng);
                shuffle(&mut idx, &mut rng);
                idx
            };
            let informs_agent = v.known || {
                let (_, c) = weighted_mean_cov(&v.particles, &v.weights);
                (c[0] + c[4] + c[8]).sqrt() <= p.agent_message_max_spread
            };
            Pred {
                h,
                mean,
                var,
                r_pred,
                partner,
                informs_agent,
            }
        })
        .collect()
}

/// β(0) per PVA and β(m) per (measurement, PVA) from the Gaussian approximation of each
/// PVA's predicted measurement.
fn association_inputs(preds: &[Pred], models: &[MeasModel], pd: f64) -> (Vec<f64>, Vec<f64>) {
    let nk = preds.len();
    let mut beta0 = vec![0.0; nk];
    let mut beta = vec![0.0; models.len() * nk];
    for (k, pr) in preds.iter().enumerate() {
        beta0[k] = pr.r_pred * (1.0 - pd) + (1.0 - pr.r_pred);
        for (m, mm) in models.iter().enumerate() {
            let mut q = 0.0;
            let mut norm = 1.0;
            for c in 0..mm.n {
                let s = mm.var[c] + pr.var[c];
                let e = if c == 1 {
                    wrap(mm.z[c] - pr.mean[c])
                } else {
                    mm.z[c] - pr.mean[c]
                };
                q += e * e / s;
                norm *= (TAU * s).sqrt();
            }
            beta[m * nk + k] = pr.r_pred * pd / norm / mm.clutter * (-0.5 * q).exp();
        }
    }
    (beta0, beta)
}

/// Particles per parallel work item of the per-particle likelihoods and of the agent
/// messages' logarithms.
const CHUNK: usize = 512;

/// Section 4, per PVA: w, the paired likelihood ratios (PVA particle i with agent particle i),
/// the PVA's weights; g, the agent message averaged over `agent_message_samples` PVA particles;
/// and the PVA's mean weight. The PVAs run in parallel and so do the chunks of each one's
/// particles (a PVA's cost is its gated measurements times its particles: over the PVAs alone
/// a core waits behind the one PVA near many measurements, over the chunks alone every small
/// PVA pays the split); the predicted measurements of a particle pair are computed once for
/// all its gated measurements. Per particle the sums run in the order they always did, so
/// the result is bit for bit the one-loop-per-measurement result.
fn legacy_weights(
    pvas: &[Pva],
    preds: &[Pred],
    models: &[MeasModel],
    zeta: &[f64],
    pos: &[DVec3],
    ctx: &StepCtx<'_>,
) -> Vec<(Vec<f64>, Vec<f64>, f64)> {
    let (p, angles, rt) = (ctx.p, ctx.angles, &ctx.rt);
    let n = p.particles;
    let nk = preds.len();
    let pd = p.detection_probability;
    let gate2 = p.gate_sigma * p.gate_sigma;
    let samples = p.agent_message_samples.max(1);
    let inv = 1.0 / samples as f64;
    preds
        .par_iter()
        .enumerate()
        .map(|(k, pr)| {
            let v = &pvas[k];
            if v.known {
                // The PA's message comes from its `PaTerm` (in the log domain); it has no
                // weights of its own.
                return (Vec::new(), Vec::new(), 1.0);
            }
            let (particles, weights) = (&v.particles[..], &v.weights[..]);
            // The measurements within the gate of the Gaussian approximation, with their
            // likelihood-ratio factor ζ × scale.
            let gated: Vec<(&MeasModel, f64)> = models
                .iter()
                .enumerate()
                .filter_map(|(m, mm)| {
                    let f = zeta[m * nk + k] * mm.scale;
                    let mut q = 0.0;
                    for c in 0..mm.n {
                        let e = if c == 1 {
                            wrap(mm.z[c] - pr.mean[c])
                        } else {
                            mm.z[c] - pr.mean[c]
                        };
                        q += e * e / (mm.var[c] + pr.var[c]);
                    }
                    // (A NaN gate lets the measurement in, as it always has.)
                    ((q <= gate2 || q.is_nan()) && f != 0.0).then_some((mm, f))
                })
                .collect();
            let mut w = vec![1.0 - pd; n];
            let mut g = vec![1.0 - pd; n];
            if !gated.is_empty() {
                let lik = |mm: &MeasModel, f: f64, h: &[f64; 3]| -> f64 {
                    let q = mm.distance2(h);
                    if q < 80.0 { f * (-0.5 * q).exp() } else { 0.0 }
                };
                w.par_chunks_mut(CHUNK)
                    .zip(g.par_chunks_mut(CHUNK))
                    .enumerate()
                    .for_each(|(c, (wc, gc))| {
                        // Per particle: the S PVA particles its agent particle meets (its
                        // message) and the S − 1 further agent particles its PVA particle
                        // meets (its weight; the first is its own pair, `pr.h`).
                        let mut hg = vec![[0.0; 3]; samples];
                        let mut hw = vec![[0.0; 3]; samples];
                        for (o, (wi, gi)) in wc.iter_mut().zip(gc.iter_mut()).enumerate() {
                            let i = c * CHUNK + o;
                            if samples == 1 {
                                for &(mm, f) in &gated {
                                    let l = lik(mm, f, &pr.h[i]);
                                    *wi += l;
                                    *gi += l;
                                }
                                continue;
                            }
                            // Pair i with i + s N/S: particle i of the agent meets S PVA
                            // particles, particle i of the PVA meets S agent particles.
                            for s in 0..samples {
                                let off = s * n / samples;
                                let a = particles[pr.partner[(i + off) % n]];
                                hg[s] = measure(a - pos[i], angles, rt);
                                if s > 0 {
                                    hw[s] = measure(particles[i] - pos[(i + off) % n], angles, rt);
                                }
                            }
                            for &(mm, f) in &gated {
                                let (mut ga, mut wa) = (0.0, lik(mm, f, &pr.h[i]));
                                for s in 0..samples {
                                    ga += lik(mm, f, &hg[s]);
                                    if s > 0 {
                                        wa += lik(mm, f, &hw[s]);
                                    }
                                }
                                *gi += ga * inv;
                                *wi += wa * inv;
                            }
                        }
                    });
            }
            let mean_w = w.iter().zip(weights).map(|(a, b)| a * b).sum::<f64>();
            (w, g, mean_w)
        })
        .collect()
}

/// Section 4, in PVA order: existence, the agent messages, the importance weights and, when
/// they have degenerated, resampling (with the regularisation and the spread floor).
fn apply_beliefs(
    pvas: &mut [Pva],
    preds: &[Pred],
    results: Vec<(Vec<f64>, Vec<f64>, f64)>,
    pa_log: Option<&[f64]>,
    agent_logw: &mut [f64],
    ctx: &StepCtx<'_>,
    rng: &mut Rng,
) {
    let p = ctx.p;
    let n = p.particles;
    for (k, (w, g, mean_w)) in results.into_iter().enumerate() {
        let r_pred = preds[k].r_pred;
        let v = &mut pvas[k];
        if v.known {
            // The PA's message, evaluated in the log domain by its `PaTerm`.
            for (lw, l) in agent_logw.iter_mut().zip(pa_log.unwrap_or_default()) {
                *lw += l;
            }
            continue;
        }
        let alive = r_pred * mean_w;
        let dead = 1.0 - r_pred;
        v.existence = alive / (alive + dead);
        if preds[k].informs_agent {
            agent_logw
                .par_iter_mut()
                .zip(g.par_iter())
                .with_min_len(CHUNK)
                .for_each(|(lw, wi)| *lw += (r_pred * wi + dead).max(1e-300).ln());
        }
        // Importance weights; resample only when they have degenerated, so that a flat
        // likelihood (a VA not yet observable) does not collapse the cloud by resampling
        // noise alone.
        let mut total = 0.0;
        for (om, wi) in v.weights.iter_mut().zip(&w) {
            *om *= wi;
            total += *om;
        }
        if total > 0.0 && total.is_finite() {
            v.weights.iter_mut().for_each(|om| *om /= total);
        } else {
            v.weights.iter_mut().for_each(|om| *om = 1.0 / n as f64);
        }
        let ess = 1.0 / v.weights.iter().map(|x| x * x).sum::<f64>();
        let dim = ctx.dim;
        if ess < p.resample_ess * n as f64 {
            let idx = resample_systematic(&v.weights, n, rng);
            let old = std::mem::take(&mut v.particles);
            v.particles = idx.iter().map(|&i| old[i]).collect();
            v.weights.iter_mut().for_each(|om| *om = 1.0 / n as f64);
            if p.anchor_jitter > 0.0 {
                jitter(&mut v.particles, dim, p.anchor_jitter, rng);
            }
            if ctx.spread_floor > 0.0 {
                raise_spread(&mut v.particles, dim, ctx.spread_floor, rng);
            }
        }
        if p.decorrelate {
            shuffle2(&mut v.particles, &mut v.weights, rng);
        }
    }
}

/// The new PVAs of one PA's step, as (existence, particles): one per measurement whose
/// new-PVA existence `r = v ι / (v ι + 1)` (`v` the new-PVA message input, `ι` the association
/// output) reaches the birth prune threshold.
fn new_pvas(
    models: &[MeasModel],
    v_new: &[f64],
    iota: &[f64],
    pos: &[DVec3],
    ctx: &StepCtx<'_>,
    rng: &mut Rng,
) -> Vec<(f64, Vec<DVec3>)> {
    let mut out = Vec::new();
    for (m, mm) in models.iter().enumerate() {
        let vm = v_new[m];
        let iota = iota[m];
        let r = vm * iota / (vm * iota + 1.0);
        if r < ctx.p.birth_prune_threshold.min(ctx.p.prune_threshold) {
            continue;
        }
        out.push((r, birth_particles(mm, pos, ctx.dim, ctx, rng)));
    }
    out
}

/// A new PVA's particles: the measurement drawn around every agent particle (a ring or a
/// sphere for a range alone), paired with the agent particles at random.
fn birth_particles(
    mm: &MeasModel,
    pos: &[DVec3],
    dim: usize,
    ctx: &StepCtx<'_>,
    rng: &mut Rng,
) -> Vec<DVec3> {
    let mut particles = Vec::with_capacity(pos.len());
    for x in pos.iter() {
        let d = (mm.z[0] + rng.normal() * mm.var[0].sqrt()).max(0.0);
        let dir = if mm.n == 3 {
            let az = mm.z[1] + rng.normal() * mm.var[1].sqrt();
            let el = mm.z[2] + rng.normal() * mm.var[2].sqrt();
            ctx.rot * aoa_direction(az, el)
        } else if dim == 2 {
            let t = rng.range(0.0, TAU);
            DVec3::new(t.cos(), t.sin(), 0.0)
        } else {
            let zc = rng.range(-1.0, 1.0);
            let t = rng.range(0.0, TAU);
            let s = (1.0 - zc * zc).sqrt();
            DVec3::new(s * t.cos(), s * t.sin(), zc)
        };
        particles.push(*x + dir * d);
    }
    // Pair the new PVA's particles with agent particles at random, so that a particle pair is
    // a draw from the product of the two beliefs (the messages to the agent are then unbiased
    // instead of pulling it towards its old position).
    if ctx.p.decorrelate {
        shuffle(&mut particles, rng);
    }
    particles
}

//! Particle-based belief propagation for multipath-based SLAM (Leitinger, Meyer, Meyer, Witrisal,
//! Tufvesson & Win, "A Belief Propagation Algorithm for Multipath-Based SLAM", IEEE TWC 2019):
//! the agent (position + velocity, constant-velocity model; orientation an input) and, per
//! physical anchor (PA), a set of potential virtual anchors (PVAs) with existence probabilities
//! are estimated jointly from the range (and angle-of-arrival) measurements of each step, with
//! probabilistic data association by iterative message passing.
//!
//! One step, per PA:
//! 1. Prediction: agent particles by the constant-velocity model; legacy PVAs keep their
//!    particles (plus a small regularisation noise) and their existence times p_s; the intensity
//!    of undetected VAs λ_u ← p_s λ_u + λ_b.
//! 2. Each legacy PVA k (the PA itself is one, with existence 1) predicts the measurement from
//!    paired particles (agent particle i with PVA particle i); a Gaussian approximation of that
//!    prediction gives the association inputs β_k(m) = r_k P_d N(z_m; ẑ_k, σ_m² + σ̂_k²) /
//!    (μ_c f_c(z_m)), β_k(0) = r_k (1 − P_d) + 1 − r_k. Each measurement m may also stem from a
//!    new PVA: ξ_m = 1 + v_m with v_m = λ_u P_d ∫f(z_m | x, a) da / (μ_c f_c(z_m)).
//! 3. Iterative data association (Williams & Lau 2014; Meyer et al. 2018): messages
//!    ν_{k→m} = β_k(m) / (β_k(0) + Σ_{m'≠m} β_k(m') ζ_{m'→k}),
//!    ζ_{m→k} = 1 / (ξ_m + Σ_{k'≠k} ν_{k'→m}), until max |log ζ_new/ζ_old| < tolerance.
//! 4. Beliefs: per particle w_{k,i} = 1 − P_d + Σ_m ζ_{m→k} P_d f(z_m | x_i, a_{k,i}) /
//!    (μ_c f_c(z_m)); the PVA's existence r_k ← r_k w̄_k / (r_k w̄_k + 1 − r_k), its particles
//!    resampled by w_k; the agent particle i gathers the message r_k w_{k,i} + 1 − r_k of every
//!    legacy PVA of every PA. New PVAs get existence v_m ι_m / (v_m ι_m + 1) with
//!    ι_m = 1 / (1 + Σ_k ν_{k→m}) and particles sampled from the measurement around the agent
//!    particles. λ_u ← (1 − P_d) λ_u.
//! 5. PVAs with existence below the pruning threshold are removed; those above the detection
//!    threshold are the map.
//!
//! 2D range-only and 3D range + angle-of-arrival measurements are both handled (a 3D
//! measurement without angles is a range). The angle model: the body-frame direction of
//! `a − x`, rotated by the transposed input orientation, gives (az, el) as in
//! [`crate::measurement`].

mod association;
mod pa_update;
mod params;
mod particles;
mod refine;
mod tempering;

pub use association::{Association, associate};
pub use params::BpParams;
pub use particles::{mean_cov, weighted_mean_cov};

use crate::measurement::Measurement;
use crate::rng::{Rng, resample_systematic};
use glam::{DMat3, DVec3};
use pa_update::StepCtx;
use particles::jitter;
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};
use tempering::{PaTerm, ess_of};

/// The agent's prior: uniform in a disc/ball around `position`, velocity uniform in a box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentPrior {
    /// Centre of the position prior, metres.
    pub position: DVec3,
    /// Radius of the position prior, metres.
    pub position_radius: f64,
    /// Centre of the velocity prior, m/s.
    pub velocity: DVec3,
    /// Half width of the velocity prior per axis, m/s.
    pub velocity_radius: f64,
}

/// One step's input.
#[derive(Debug, Clone, Copy)]
pub struct StepInput<'a> {
    /// Time since the previous step, seconds.
    pub dt: f64,
    /// Body-to-world rotation of the receiver (needed when measurements carry angles).
    pub orientation: Option<DMat3>,
    /// Measurements of all PAs; [`Measurement::pa`] indexes the filter's PAs.
    pub measurements: &'a [Measurement],
    /// Odometry (e.g. the visual tracker's): the agent's displacement since the previous step
    /// in the filter's frame. With it the prediction moves each particle by the displacement
    /// plus N(0, σ²) per axis and sets its velocity to displacement / dt; without it, the
    /// constant-velocity model.
    pub displacement: Option<Displacement>,
}

/// An odometry displacement with its uncertainty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Displacement {
    /// Displacement, metres.
    pub delta: DVec3,
    /// Standard deviation per axis, metres.
    pub std: f64,
}

/// Why a step was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BpError {
    /// A measurement names a PA the filter does not have.
    #[error("measurement {index}: unknown PA index {pa} (the filter has {count})")]
    UnknownPa {
        /// Index in the step's list.
        index: usize,
        /// Its PA.
        pa: usize,
        /// PAs known.
        count: usize,
    },
    /// A value is not finite or not positive where it must be.
    #[error("measurement {index}: {what}")]
    BadValue {
        /// Index in the step's list.
        index: usize,
        /// What.
        what: String,
    },
    /// Angles without an orientation.
    #[error("measurement {index} has an angle of arrival but the step has no orientation")]
    NoOrientation {
        /// Index in the step's list.
        index: usize,
    },
    /// Parameters out of range.
    #[error("invalid parameters: {0}")]
    Params(String),
}

/// A VA estimate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VaEstimate {
    /// PA index.
    pub pa: usize,
    /// Stable identifier of the PVA (0 is the PA itself).
    pub id: u64,
    /// Mean of the particles, metres.
    pub position: [f64; 3],
    /// Covariance of the particles, row-major 3×3, m².
    pub covariance: [f64; 9],
    /// Existence probability.
    pub existence: f64,
    /// Step at which the PVA was created.
    pub born: usize,
    /// Whether this is the PA (known position).
    pub is_pa: bool,
    /// A VA the filter confirmed and has since forgotten (out of view: its PVA's existence
    /// decayed below the pruning threshold); kept in the map as last estimated (see
    /// `BpParams::retire_min_steps`).
    #[serde(default)]
    pub retired: bool,
}

/// What one step did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepReport {
    /// Step index (0 is the first processed step).
    pub step: usize,
    /// Weighted mean of the agent position, metres.
    pub position: [f64; 3],
    /// Weighted mean velocity, m/s.
    pub velocity: [f64; 3],
    /// Agent position covariance (row-major 3×3).
    pub covariance: [f64; 9],
    /// Legacy PVAs per PA after pruning (including the PA).
    pub pvas: Vec<usize>,
    /// Detected VAs per PA (existence above the threshold, PA excluded).
    pub detected: Vec<usize>,
    /// Data-association iterations per PA.
    pub da_iterations: Vec<usize>,
    /// Effective sample size of the agent weights before resampling.
    pub ess: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct Pva {
    id: u64,
    particles: Vec<DVec3>,
    /// Normalised importance weights of the particles.
    weights: Vec<f64>,
    existence: f64,
    born: usize,
    known: bool,
    /// Steps with existence above `BpParams::retire_existence` so far.
    #[serde(default)]
    detected_steps: usize,
    /// Existence at the last of those steps.
    #[serde(default)]
    confirmed_existence: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct PaState {
    pvas: Vec<Pva>,
    undetected: f64,
}

/// The filter. Its whole state (particles, PVAs, random stream) serialises, so a checkpointed
/// run resumes bit for bit.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BpSlam {
    params: BpParams,
    dim: usize,
    pas: Vec<PaState>,
    pos: Vec<DVec3>,
    vel: Vec<DVec3>,
    rng: Rng,
    step: usize,
    next_id: u64,
    /// Per-axis standard deviation of the agent's position after the last update, metres.
    #[serde(default)]
    agent_sd: f64,
    /// The refinement's history and last solution (with `refine_iterations` > 0).
    #[serde(default)]
    history: refine::History,
    /// The prior ball (centre, radius) and velocity centre, for the first-fix proposal.
    #[serde(default)]
    prior_centre: DVec3,
    #[serde(default)]
    prior_radius: f64,
    #[serde(default)]
    prior_velocity: DVec3,
    /// Confirmed VAs that have left view (see `VaEstimate::retired`).
    #[serde(default)]
    retired: Vec<VaEstimate>,
}

/// Effective per-measurement model quantities.
#[derive(Debug, Clone, Copy)]
struct MeasModel {
    z: [f64; 3],
    var: [f64; 3],
    /// Number of components used (1: range, 3: range + az + el).
    n: usize,
    /// μ_c f_c(z).
    clutter: f64,
    /// P_d / ((2π)^{n/2} √Π var) / clutter: the scale of a per-particle likelihood ratio.
    scale: f64,
}

impl MeasModel {
    /// Squared Mahalanobis distance of the predicted measurement `h` from z (the azimuth
    /// difference wrapped).
    fn distance2(&self, h: &[f64; 3]) -> f64 {
        let e0 = self.z[0] - h[0];
        let mut q = e0 * e0 / self.var[0];
        if self.n == 3 {
            let e1 = wrap(self.z[1] - h[1]);
            let e2 = self.z[2] - h[2];
            q += e1 * e1 / self.var[1] + e2 * e2 / self.var[2];
        }
        q
    }
}

fn wrap(a: f64) -> f64 {
    let mut x = (a + PI).rem_euclid(TAU) - PI;
    if x < -PI {
        x += TAU;
    }
    x
}

impl BpSlam {
    /// A filter for physical anchors `pas` (positions; z = 0 in 2D) in `dimension` 2 or 3.
    pub fn new(
        params: BpParams,
        dimension: usize,
        pas: &[DVec3],
        prior: AgentPrior,
    ) -> Result<Self, BpError> {
        if dimension != 2 && dimension != 3 {
            return Err(BpError::Params(format!("dimension {dimension} (2 or 3)")));
        }
        if params.particles < 10 {
            return Err(BpError::Params(format!(
                "{} particles (at least 10)",
                params.particles
            )));
        }
        let p = &params;
        let probs = [
            p.detection_probability,
            p.survival_probability,
            p.detection_threshold,
            p.prune_threshold,
            p.birth_prune_threshold,
        ];
        if probs.iter().any(|v| !(*v > 0.0 && *v <= 1.0)) {
            return Err(BpError::Params("probabilities must lie in (0, 1]".into()));
        }
        if !(p.refine_reassociate >= 0.0
            && p.refine_reassociate.is_finite()
            && p.refine_swap_gain >= 0.0
            && p.refine_swap_gain.is_finite())
        {
            return Err(BpError::Params(
                "refine_reassociate and refine_swap_gain must be finite and >= 0".into(),
            ));
        }
        if !(p.clutter_mean > 0.0 && p.max_distance > 0.0 && p.roi_half_size > 0.0) {
            return Err(BpError::Params(
                "clutter_mean, max_distance and roi_half_size must be > 0".into(),
            ));
        }
        let mut rng = Rng::new(params.seed, 0xA6E7);
        let n = params.particles;
        let mut pos = Vec::with_capacity(n);
        let mut vel = Vec::with_capacity(n);
        for _ in 0..n {
            // Uniform in the disc / ball by rejection.
            let off = loop {
                let v = DVec3::new(
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                    if dimension == 3 {
                        rng.range(-1.0, 1.0)
                    } else {
                        0.0
                    },
                );
                if v.length_squared() <= 1.0 {
                    break v;
                }
            };
            pos.push(prior.position + off * prior.position_radius);
            let r = prior.velocity_radius;
            vel.push(
                prior.velocity
                    + DVec3::new(
                        rng.range(-r, r),
                        rng.range(-r, r),
                        if dimension == 3 {
                            rng.range(-r, r)
                        } else {
                            0.0
                        },
                    ),
            );
        }
        let volume = (2.0 * params.roi_half_size).powi(dimension as i32);
        // The prior as a Gaussian for the refinement: per-axis variance r²/4 of a uniform disc,
        // r²/5 of a ball, w²/3 of a uniform velocity box.
        let history = refine::History {
            prior_mean: [
                prior.position.x,
                prior.position.y,
                prior.position.z,
                prior.velocity.x,
                prior.velocity.y,
                prior.velocity.z,
            ],
            prior_var: [
                prior.position_radius.powi(2) / if dimension == 3 { 5.0 } else { 4.0 },
                prior.velocity_radius.powi(2) / 3.0,
            ],
            ..Default::default()
        };
        let pas = pas
            .iter()
            .map(|&a| PaState {
                pvas: vec![Pva {
                    id: 0,
                    particles: vec![a; n],
                    weights: vec![1.0 / n as f64; n],
                    existence: 1.0,
                    born: 0,
                    known: true,
                    detected_steps: 0,
                    confirmed_existence: 1.0,
                }],
                undetected: params.undetected_mean / volume,
            })
            .collect();
        Ok(Self {
            params,
            dim: dimension,
            pas,
            pos,
            vel,
            rng,
            step: 0,
            next_id: 1,
            agent_sd: 0.0,
            history,
            prior_centre: prior.position,
            prior_radius: prior.position_radius,
            prior_velocity: prior.velocity,
            retired: Vec::new(),
        }
        .with_agent_sd())
    }

    fn with_agent_sd(mut self) -> Self {
        let (_, c) = mean_cov(&self.pos);
        self.agent_sd = ((c[0] + c[4] + c[8]) / self.dim as f64).sqrt();
        self
    }

    /// The parameters.
    pub fn params(&self) -> &BpParams {
        &self.params
    }

    /// Number of PAs.
    pub fn num_pas(&self) -> usize {
        self.pas.len()
    }

    /// Current agent position estimate (mean of the particles).
    pub fn position(&self) -> DVec3 {
        self.pos.iter().copied().sum::<DVec3>() / self.pos.len() as f64
    }

    /// Every PVA of every PA with its estimate (including the PAs, `is_pa`).
    pub fn pvas(&self) -> Vec<VaEstimate> {
        let mut out = Vec::new();
        for (j, pa) in self.pas.iter().enumerate() {
            for v in &pa.pvas {
                let (m, c) = weighted_mean_cov(&v.particles, &v.weights);
                out.push(VaEstimate {
                    pa: j,
                    id: v.id,
                    position: m.to_array(),
                    covariance: c,
                    existence: v.existence,
                    born: v.born,
                    is_pa: v.known,
                    retired: false,
                });
            }
        }
        // The retired VAs that no current detected PVA of their PA has taken up again.
        let t = self.params.detection_threshold;
        let d_merge = self.params.retire_merge_distance;
        let live: Vec<(usize, DVec3)> = out
            .iter()
            .filter(|v| !v.is_pa && v.existence > t)
            .map(|v| (v.pa, DVec3::from(v.position)))
            .collect();
        for r in &self.retired {
            let p = DVec3::from(r.position);
            if !live
                .iter()
                .any(|(pa, x)| *pa == r.pa && x.distance(p) < d_merge)
            {
                out.push(r.clone());
            }
        }
        out
    }

    /// The detected VAs (existence above the detection threshold; PAs excluded).
    pub fn detected(&self) -> Vec<VaEstimate> {
        let t = self.params.detection_threshold;
        self.pvas()
            .into_iter()
            .filter(|v| !v.is_pa && v.existence > t)
            .collect()
    }

    fn model(&self, m: &Measurement) -> MeasModel {
        let p = &self.params;
        let vd = m.var_distance + p.range_std_floor * p.range_std_floor;
        let (z, var, n, f_c) = match m.aoa {
            Some(a) if self.dim == 3 => {
                let fl = p.angle_std_floor * p.angle_std_floor;
                (
                    [m.distance, a.az, a.el],
                    [vd, a.var_az + fl, a.var_el + fl],
                    3,
                    1.0 / (p.max_distance * TAU * PI),
                )
            }
            _ => (
                [m.distance, 0.0, 0.0],
                [vd, 1.0, 1.0],
                1,
                1.0 / p.max_distance,
            ),
        };
        let clutter = p.clutter_mean * f_c;
        let norm: f64 = var[..n].iter().map(|v| (TAU * v).sqrt()).product();
        MeasModel {
            z,
            var,
            n,
            clutter,
            scale: p.detection_probability / norm / clutter,
        }
    }

    /// Advances the filter by one step.
    pub fn step(&mut self, input: &StepInput<'_>) -> Result<StepReport, BpError> {
        self.check_input(input)?;
        let n = self.params.particles;
        let p = self.params.clone();
        // 1. Agent prediction: by the odometry when given, else by constant velocity.
        self.predict_agent(input);
        let volume = (2.0 * p.roi_half_size).powi(self.dim as i32);
        let ctx = StepCtx {
            p: &p,
            rt: input
                .orientation
                .map(|r| r.transpose())
                .unwrap_or(DMat3::IDENTITY),
            rot: input.orientation.unwrap_or(DMat3::IDENTITY),
            angles: input.orientation.is_some() && self.dim == 3,
            birth: p.birth_mean / volume,
            step_seed: p.seed ^ (self.step as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
            spread_floor: p.anchor_spread_floor * self.agent_sd,
            births: p.birth_max_agent_sd.is_none_or(|max| self.agent_sd <= max)
                || self.step >= p.birth_wait_max_steps,
            dim: self.dim,
        };
        let npa = self.pas.len();
        let mut agent_logw = vec![0.0f64; n];
        if self.step == 0
            && ctx.angles
            && p.first_fix_proposal
            && let Some(lw) = self.first_fix_proposal(input.measurements, &ctx.rot, input.dt)
        {
            agent_logw = lw;
        }
        let mut report_pvas = Vec::with_capacity(npa);
        let mut report_det = Vec::with_capacity(npa);
        let mut report_da = Vec::with_capacity(npa);
        // The physical anchors' terms of the agent message (evaluable at any position), and
        // whether any other PVA informed the agent this step.
        let mut pa_terms: Vec<PaTerm> = Vec::with_capacity(npa);
        let mut vas_inform = false;
        let mut obs = Vec::new();
        for j in 0..npa {
            let out = self.update_pa(j, input.measurements, &ctx, &mut agent_logw);
            obs.extend(out.obs);
            pa_terms.extend(out.term);
            vas_inform |= out.vas_inform;
            report_da.push(out.da_iterations);
            report_pvas.push(out.pvas);
            report_det.push(out.detected);
        }
        // Agent update.
        if !vas_inform && p.tempering_ess > 0.0 && ess_of(&agent_logw) < p.tempering_ess * n as f64
        {
            agent_logw = self.tempered_update(agent_logw, &pa_terms, ctx.angles, &ctx.rt);
        }
        let (mut mp, mut mv, cov, ess) = self.update_agent(&agent_logw);
        if p.refine_iterations > 0 {
            self.history.steps.push(refine::HistStep {
                dt: input.dt,
                displacement: input.displacement.map(|d| (d.delta, d.std)),
                rt: ctx.angles.then_some(ctx.rt),
                obs,
            });
            if let Some((pos, vel)) = self.refine(mp, mv, input.displacement.is_some()) {
                (mp, mv) = (pos, vel);
            }
        }
        let report = StepReport {
            step: self.step,
            position: mp.to_array(),
            velocity: mv.to_array(),
            covariance: cov,
            pvas: report_pvas,
            detected: report_det,
            da_iterations: report_da,
            ess,
        };
        self.step += 1;
        Ok(report)
    }

    /// Refuses a step whose measurements name an unknown PA or carry a non-finite or
    /// non-positive value, angles without an orientation in 3D, or a bad dt or displacement.
    fn check_input(&self, input: &StepInput<'_>) -> Result<(), BpError> {
        let npa = self.pas.len();
        for (i, m) in input.measurements.iter().enumerate() {
            if m.pa >= npa {
                return Err(BpError::UnknownPa {
                    index: i,
                    pa: m.pa,
                    count: npa,
                });
            }
            if !(m.distance.is_finite() && m.distance >= 0.0) {
                return Err(BpError::BadValue {
                    index: i,
                    what: format!("distance {}", m.distance),
                });
            }
            if !(m.var_distance.is_finite() && m.var_distance > 0.0) {
                return Err(BpError::BadValue {
                    index: i,
                    what: format!("var_distance {}", m.var_distance),
                });
            }
            if let Some(a) = m.aoa {
                if input.orientation.is_none() && self.dim == 3 {
                    return Err(BpError::NoOrientation { index: i });
                }
                let ok = [a.az, a.el, a.var_az, a.var_el]
                    .iter()
                    .all(|v| v.is_finite())
                    && a.var_az > 0.0
                    && a.var_el > 0.0;
                if !ok {
                    return Err(BpError::BadValue {
                        index: i,
                        what: "angle or angle variance not finite / not positive".into(),
                    });
                }
            }
        }
        if !(input.dt.is_finite() && input.dt >= 0.0) {
            return Err(BpError::Params(format!("dt {}", input.dt)));
        }
        if let Some(d) = input.displacement
            && !(d.delta.is_finite() && d.std.is_finite() && d.std >= 0.0)
        {
            return Err(BpError::Params(format!(
                "displacement {:?} with std {}",
                d.delta, d.std
            )));
        }
        Ok(())
    }

    /// Section 1: the agent particles moved by the odometry displacement when given, else by
    /// the constant-velocity model with the driving noise.
    fn predict_agent(&mut self, input: &StepInput<'_>) {
        let n = self.params.particles;
        let dt = input.dt;
        let qa = self.params.driving_noise_std;
        if let Some(d) = input.displacement {
            let flat = if self.dim == 3 { 1.0 } else { 0.0 };
            let delta = DVec3::new(d.delta.x, d.delta.y, d.delta.z * flat);
            for i in 0..n {
                let e = DVec3::new(
                    self.rng.normal(),
                    self.rng.normal(),
                    self.rng.normal() * flat,
                ) * d.std;
                self.pos[i] += delta + e;
                if dt > 0.0 {
                    self.vel[i] = (delta + e) / dt;
                }
            }
        }
        for i in (0..n).filter(|_| input.displacement.is_none()) {
            let a = DVec3::new(
                self.rng.normal(),
                self.rng.normal(),
                if self.dim == 3 {
                    self.rng.normal()
                } else {
                    0.0
                },
            ) * qa;
            self.pos[i] += self.vel[i] * dt + a * (0.5 * dt * dt);
            self.vel[i] += a * dt;
        }
    }

    /// The physical anchors' positions (each PA's known PVA, which is never pruned).
    fn pa_positions(&self) -> Vec<DVec3> {
        self.pas
            .iter()
            .map(|pa| {
                pa.pvas
                    .iter()
                    .find(|v| v.known)
                    .map_or(DVec3::ZERO, |v| v.particles[0])
            })
            .collect()
    }

    /// The least-squares refinement over the history (see the `refine` module), from the
    /// filter's estimate `mp`, `mv` of the latest state. The detected VAs' particle clouds are
    /// shifted onto the solution; the agent's cloud is left as the filter has it (shifting it
    /// too made new VAs, born around the agent before the shift, inconsistent with it: 5 of 8
    /// VAs found in the generated room against 8), and the solution's latest state is returned
    /// (position, velocity) as the estimate.
    fn refine(&mut self, mp: DVec3, mv: DVec3, odometry: bool) -> Option<(DVec3, DVec3)> {
        let p = &self.params;
        let mut vars = Vec::new();
        for (j, pa) in self.pas.iter().enumerate() {
            for v in pa.pvas.iter().filter(|v| !v.known) {
                if v.existence <= p.detection_threshold {
                    continue;
                }
                let (m, c) = weighted_mean_cov(&v.particles, &v.weights);
                let tr = c[0] + c[4] + c[8];
                if tr.sqrt() > p.agent_message_max_spread {
                    continue;
                }
                vars.push(refine::VaVar {
                    id: v.id,
                    pa: j,
                    start: m,
                    prior_var: 100.0 * (tr / self.dim as f64).max(0.01),
                });
            }
        }
        let sp = refine::SolveParams {
            dim: self.dim,
            driving_noise_std: p.driving_noise_std,
            iterations: p.refine_iterations,
            window: p.refine_window,
            huber: p.refine_huber,
            gate: p.gate_sigma,
            reassociate_margin: p.refine_reassociate,
            swap_every: p.refine_swap_every,
            swap_gain: p.refine_swap_gain,
        };
        let new_state = [mp.x, mp.y, mp.z, mv.x, mv.y, mv.z];
        let pas = self.pa_positions();
        // Every PVA that lives, solved or not (`reassociate` leaves the measurements of one
        // not solved now where they are).
        let live: std::collections::HashSet<u64> = self
            .pas
            .iter()
            .flat_map(|pa| pa.pvas.iter().filter(|v| !v.known).map(|v| v.id))
            .collect();
        let sol = refine::refine(&mut self.history, new_state, &pas, &vars, &live, &sp)?;
        // Each solved VA's shift from the mean its cloud has (`start`, unchanged since).
        let shift: std::collections::HashMap<u64, DVec3> = sol
            .vas
            .iter()
            .zip(&vars)
            .map(|(a, var)| (var.id, *a - var.start))
            .collect();
        for pa in &mut self.pas {
            for v in pa.pvas.iter_mut() {
                if let Some(d) = shift.get(&v.id) {
                    v.particles.iter_mut().for_each(|q| *q += *d);
                }
            }
        }
        Some((sol.position, if odometry { mv } else { sol.velocity }))
    }

    /// The agent's belief from its log weights: weighted mean position and velocity, position
    /// covariance and effective sample size, then (regularised) resampling.
    fn update_agent(&mut self, agent_logw: &[f64]) -> (DVec3, DVec3, [f64; 9], f64) {
        let n = self.params.particles;
        let max = agent_logw.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let mut w: Vec<f64> = agent_logw.iter().map(|l| (l - max).exp()).collect();
        let total: f64 = w.iter().sum();
        for wi in &mut w {
            *wi /= total;
        }
        let ess = 1.0 / w.iter().map(|x| x * x).sum::<f64>();
        let mut mp = DVec3::ZERO;
        let mut mv = DVec3::ZERO;
        for i in 0..n {
            mp += self.pos[i] * w[i];
            mv += self.vel[i] * w[i];
        }
        let mut cov = [0.0; 9];
        for i in 0..n {
            let d = self.pos[i] - mp;
            let da = d.to_array();
            for r in 0..3 {
                for c in 0..3 {
                    cov[r * 3 + c] += w[i] * da[r] * da[c];
                }
            }
        }
        self.agent_sd = ((cov[0] + cov[4] + cov[8]) / self.dim as f64).sqrt();
        let idx = resample_systematic(&w, n, &mut self.rng);
        let (op, ov) = (std::mem::take(&mut self.pos), std::mem::take(&mut self.vel));
        self.pos = idx.iter().map(|&i| op[i]).collect();
        self.vel = idx.iter().map(|&i| ov[i]).collect();
        if self.params.agent_jitter > 0.0 {
            // Regularised resampling: a sharp likelihood (centimetre ranges, sub-degree angles)
            // leaves a few distinct agent particles after resampling, and the small driving
            // noise cannot spread them again, so an early offset would persist.
            let f = self.params.agent_jitter;
            jitter(&mut self.pos, self.dim, f, &mut self.rng);
            jitter(&mut self.vel, self.dim, f, &mut self.rng);
        }
        (mp, mv, cov, ess)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute-force marginals of the association problem by enumerating every consistent joint
    /// association (small problems): the BP marginals must be close (exact on trees; loopy BP is
    /// known to be accurate on these).
    #[test]
    fn association_marginals_match_enumeration() {
        let nk = 3;
        let nm = 3;
        let beta0 = [0.3, 0.5, 0.2];
        let beta = [5.0, 0.1, 0.0, 0.2, 3.0, 0.5, 0.0, 0.4, 2.0];
        let v_new = [0.5, 0.2, 0.1];
        let a = associate(&beta0, &beta, &v_new, nk, nm, 1000, 1e-10);
        // Enumerate a_k ∈ {0..nm}, consistent (no measurement twice).
        let mut marg = vec![0.0; (nm + 1) * nk];
        let mut total = 0.0;
        for a0 in 0..=nm {
            for a1 in 0..=nm {
                for a2 in 0..=nm {
                    let asg = [a0, a1, a2];
                    let mut ok = true;
                    for x in 0..nk {
                        for y in x + 1..nk {
                            if asg[x] != 0 && asg[x] == asg[y] {
                                ok = false;
                            }
                        }
                    }
                    if !ok {
                        continue;
                    }
                    let mut w = 1.0;
                    for k in 0..nk {
                        w *= if asg[k] == 0 {
                            beta0[k]
                        } else {
                            beta[(asg[k] - 1) * nk + k]
                        };
                    }
                    for m in 0..nm {
                        if !asg.contains(&(m + 1)) {
                            w *= 1.0 + v_new[m];
                        }
                    }
                    total += w;
                    for k in 0..nk {
                        marg[asg[k] * nk + k] += w;
                    }
                }
            }
        }
        for v in &mut marg {
            *v /= total;
        }
        for i in 0..marg.len() {
            assert!(
                (marg[i] - a.probabilities[i]).abs() < 0.03,
                "marginal {i}: exact {} bp {}",
                marg[i],
                a.probabilities[i]
            );
        }
        assert!(a.iterations < 1000);
    }

    #[test]
    fn wrap_is_in_range() {
        for x in [-10.0, -PI, -1.0, 0.0, 3.0, PI, 7.0] {
            let w = wrap(x);
            assert!((-PI..PI).contains(&w), "{x} → {w}");
            assert!(((x - w) / TAU - ((x - w) / TAU).round()).abs() < 1e-12);
        }
    }
}

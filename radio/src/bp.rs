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

use crate::measurement::{Measurement, aoa_direction, aoa_of};
use crate::rng::{Rng, resample_systematic};
use glam::{DMat3, DVec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};

/// Parameters of the filter. Defaults: the reference implementation's 2D values where they
/// exist (P_d 0.95, one clutter measurement per step per PA, p_s 0.999, 6 undetected VAs,
/// thresholds 0.5 / 1e-4), with fewer particles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BpParams {
    /// Particles per belief (agent and every PVA).
    pub particles: usize,
    /// Probability that an existing VA produces a measurement.
    pub detection_probability: f64,
    /// Probability that a VA persists from one step to the next.
    pub survival_probability: f64,
    /// Mean number of clutter measurements per step per PA (Poisson).
    pub clutter_mean: f64,
    /// Clutter distances are uniform on [0, max_distance] (metres); with angles, directions are
    /// uniform in (az, el) ∈ [−π, π) × [−π/2, π/2].
    pub max_distance: f64,
    /// Half size of the region of interest (a square/cube centred on the origin) over which the
    /// undetected VAs are spread, metres.
    pub roi_half_size: f64,
    /// Expected number of undetected VAs in the region of interest at the start.
    pub undetected_mean: f64,
    /// Expected number of VAs born per step in the region of interest.
    pub birth_mean: f64,
    /// Standard deviation of the agent's driving noise (acceleration), m/s².
    pub driving_noise_std: f64,
    /// Standard deviation of the noise added to PVA particles at each prediction, metres.
    pub anchor_noise_std: f64,
    /// Kernel regularisation of resampled PVA particles, as a fraction of Silverman's bandwidth
    /// times the cloud's own spread (0 turns it off).
    pub anchor_jitter: f64,
    /// Standard deviation added in quadrature to every distance measurement (model error), m.
    pub range_std_floor: f64,
    /// Standard deviation added in quadrature to every angle (model and orientation error), rad.
    pub angle_std_floor: f64,
    /// Existence above which a PVA is reported as a detected VA.
    pub detection_threshold: f64,
    /// Existence below which a PVA is removed.
    pub prune_threshold: f64,
    /// Iterations of the data-association message passing at most.
    pub da_max_iterations: usize,
    /// Convergence of the data association: max |log ζ_new / ζ_old|.
    pub da_tolerance: f64,
    /// Pairs (PVA, measurement) further apart than this many predicted standard deviations skip
    /// the per-particle likelihood.
    pub gate_sigma: f64,
    /// PVA particles averaged per agent particle in the message from a PVA to the agent (1 is
    /// the reference's paired estimate; more lowers the variance of the agent weights).
    pub agent_message_samples: usize,
    /// Shuffle PVA particles after each update so that the pairing with agent particles carries
    /// no correlation (false: the reference's behaviour, in which a PVA born around the agent
    /// keeps pulling it back to where it was born).
    pub decorrelate: bool,
    /// PVA particles are resampled when their effective sample size falls below this fraction
    /// of the particle count (1 resamples every step, as the reference does).
    pub resample_ess: f64,
    /// A PVA whose particle cloud spreads more than this (root of the covariance trace, metres)
    /// sends no message to the agent: a VA seen from one place only (a ring in range-only 2D)
    /// says almost nothing about the agent, and its Monte-Carlo message is mostly noise that
    /// drags the agent back towards where the VA was born. `f64::INFINITY`: the reference's
    /// behaviour.
    pub agent_message_max_spread: f64,
    /// Kernel regularisation of the resampled agent particles (position and velocity), as a
    /// fraction of Silverman's bandwidth times the cloud's spread (0: none, the reference's
    /// behaviour).
    pub agent_jitter: f64,
    /// Floor on the spread of a resampled PVA cloud, as a multiple of the agent's own spread
    /// (per axis; 0: no floor, the reference's behaviour; default 3). A VA is mapped from the agent's
    /// positions, so it is never known better than the agent was; belief propagation forgets
    /// that the agent's errors are correlated over time and would otherwise shrink a VA cloud to
    /// millimetres around wherever the early agent error put it, where it can no longer move
    /// and pulls the agent along.
    pub anchor_spread_floor: f64,
    /// No PVA is born while the agent's per-axis spread exceeds this, metres (None: births
    /// from the first step, the reference's behaviour). A VA born from a spread-out agent
    /// carries the agent's error at birth, and every such VA then pulls the agent back to
    /// where the prior put it (the prior counted once per VA); the physical anchors localise
    /// the agent first.
    pub birth_max_agent_sd: Option<f64>,
    /// Births start at this step at the latest, whatever the agent's spread (with
    /// `birth_max_agent_sd`; a geometry in which the anchors alone never localise the agent
    /// that well still gets a map).
    pub birth_wait_max_steps: usize,
    /// While only the physical anchors inform the agent, an update whose effective sample size
    /// falls below this fraction of the particles is applied in tempered stages (each stage
    /// resamples and regularises at an effective sample size of one half), so that a sharp
    /// first fix (millimetre line-of-sight range, sub-degree angles) against a wide prior
    /// leaves a cloud that covers the posterior instead of the few prior particles nearest
    /// to it. 0: off (the reference's single update).
    pub tempering_ess: f64,
    /// Seed of every random draw.
    pub seed: u64,
}

impl Default for BpParams {
    fn default() -> Self {
        Self {
            particles: 10_000,
            detection_probability: 0.95,
            survival_probability: 0.999,
            clutter_mean: 1.0,
            max_distance: 30.0,
            roi_half_size: 30.0,
            undetected_mean: 6.0,
            birth_mean: 1e-4,
            driving_noise_std: 0.01,
            anchor_noise_std: 1e-4,
            anchor_jitter: 0.0,
            range_std_floor: 0.0,
            angle_std_floor: 0.0,
            detection_threshold: 0.5,
            prune_threshold: 1e-4,
            da_max_iterations: 1000,
            da_tolerance: 1e-6,
            gate_sigma: 8.0,
            agent_message_samples: 4,
            decorrelate: true,
            resample_ess: 0.5,
            agent_message_max_spread: 1.0,
            agent_jitter: 0.0,
            anchor_spread_floor: 3.0,
            birth_max_agent_sd: None,
            birth_wait_max_steps: 30,
            tempering_ess: 0.1,
            seed: 1,
        }
    }
}

impl BpParams {
    /// Defaults for a 3D indoor sequence with range + angle-of-arrival measurements at camera
    /// frame rate (tens of frames per second, a walking or handheld receiver): driving noise
    /// 0.5 m/s² (handheld accelerations are a few tenths of m/s²), a VA region of ±15 m, two
    /// clutter components per frame, P_d 0.9 (an extractor misses weak paths more often than
    /// the 2D reference's 5 %), VA births 0.05 per frame (VAs appear as walls come into view),
    /// model-error floors of 5 mm and 0.01 rad, 2000 particles; VAs born only once the line of
    /// sight has localised the agent to 2 cm per axis (or after 30 frames, one second).
    pub fn indoor_3d() -> Self {
        Self {
            particles: 2000,
            detection_probability: 0.9,
            clutter_mean: 2.0,
            max_distance: 30.0,
            roi_half_size: 15.0,
            undetected_mean: 6.0,
            birth_mean: 0.05,
            driving_noise_std: 0.5,
            anchor_noise_std: 1e-3,
            range_std_floor: 0.005,
            angle_std_floor: 0.01,
            agent_jitter: 0.5,
            birth_max_agent_sd: Some(0.02),
            birth_wait_max_steps: 30,
            ..Self::default()
        }
    }
}

impl BpParams {
    /// The reference implementation's algorithmic choices on top of these parameters: the
    /// paired single-sample messages, PVA particles kept in their birth order (no
    /// decorrelation), resampling at every step, every PVA informing the agent, no floor on the
    /// PVA spread, a single (untempered) update, births from the first step.
    pub fn reference_mode(mut self) -> Self {
        self.anchor_spread_floor = 0.0;
        self.tempering_ess = 0.0;
        self.birth_max_agent_sd = None;
        self.agent_message_samples = 1;
        self.decorrelate = false;
        self.resample_ess = 1.0;
        self.agent_message_max_spread = f64::INFINITY;
        self.agent_jitter = 0.0;
        self
    }
}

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
        ];
        if probs.iter().any(|v| !(*v > 0.0 && *v <= 1.0)) {
            return Err(BpError::Params("probabilities must lie in (0, 1]".into()));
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
                });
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
        let n = self.params.particles;
        let dt = input.dt;
        let p = self.params.clone();
        // 1. Agent prediction: by the odometry when given, else by constant velocity.
        if let Some(d) = input.displacement
            && !(d.delta.is_finite() && d.std.is_finite() && d.std >= 0.0)
        {
            return Err(BpError::Params(format!(
                "displacement {:?} with std {}",
                d.delta, d.std
            )));
        }
        let qa = p.driving_noise_std;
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
        let rt = input
            .orientation
            .map(|r| r.transpose())
            .unwrap_or(DMat3::IDENTITY);
        let rot = input.orientation.unwrap_or(DMat3::IDENTITY);
        let volume = (2.0 * p.roi_half_size).powi(self.dim as i32);
        let birth = p.birth_mean / volume;
        let mut agent_logw = vec![0.0f64; n];
        let mut report_pvas = Vec::with_capacity(npa);
        let mut report_det = Vec::with_capacity(npa);
        let mut report_da = Vec::with_capacity(npa);
        // The physical anchors' terms of the agent message (evaluable at any position), and
        // whether any other PVA informed the agent this step.
        let mut pa_terms: Vec<PaTerm> = Vec::with_capacity(npa);
        let mut vas_inform = false;
        let step_seed = p.seed ^ (self.step as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let spread_floor = p.anchor_spread_floor * self.agent_sd;
        let agent_sd = self.agent_sd;
        for j in 0..npa {
            let meas: Vec<&Measurement> = input.measurements.iter().filter(|m| m.pa == j).collect();
            let models: Vec<MeasModel> = meas.iter().map(|m| self.model(m)).collect();
            let nm = models.len();
            let pos = &self.pos;
            let dim = self.dim;
            let state = &mut self.pas[j];
            state.undetected = state.undetected * p.survival_probability + birth;
            // 2. Legacy prediction + predicted measurements (parallel over PVAs).
            let angles = input.orientation.is_some() && dim == 3;
            struct Pred {
                h: Vec<[f64; 3]>,
                mean: [f64; 3],
                var: [f64; 3],
                r_pred: f64,
                partner: Vec<usize>,
                informs_agent: bool,
            }
            let preds: Vec<Pred> = state
                .pvas
                .par_iter_mut()
                .map(|v| {
                    let mut rng = Rng::new(
                        step_seed,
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
                        .map(|(a, x)| measure(*a - *x, angles, &rt))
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
                .collect();
            let nk = preds.len();
            let state_particles: Vec<(&[DVec3], &[f64])> = state
                .pvas
                .iter()
                .map(|v| {
                    if v.known {
                        (&v.particles[..1], &v.weights[..1])
                    } else {
                        (&v.particles[..], &v.weights[..])
                    }
                })
                .collect();
            // β inputs ((M+1) × K) and ξ.
            let pd = p.detection_probability;
            let mut beta0 = vec![0.0; nk];
            let mut beta = vec![0.0; nm * nk];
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
            let births = p.birth_max_agent_sd.is_none_or(|max| agent_sd <= max)
                || self.step >= p.birth_wait_max_steps;
            let v_new: Vec<f64> = models
                .iter()
                .map(|mm| {
                    if births {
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
            report_da.push(da.iterations);
            // 4. Legacy beliefs (parallel over PVAs): per-particle weights.
            let gate2 = p.gate_sigma * p.gate_sigma;
            let zeta = &da.zeta;
            let samples = p.agent_message_samples.max(1);
            let results: Vec<(Vec<f64>, Vec<f64>, f64)> = preds
                .par_iter()
                .enumerate()
                .map(|(k, pr)| {
                    let (particles, weights) = state_particles[k];
                    // w: paired likelihood ratios (PVA particle i with agent particle i), the
                    // PVA's weights; g: the agent message averaged over `samples` PVA particles.
                    let mut w = vec![1.0 - pd; n];
                    let mut g = vec![1.0 - pd; n];
                    for (m, mm) in models.iter().enumerate() {
                        let zm = zeta[m * nk + k];
                        // Gate on the Gaussian approximation.
                        let mut q = 0.0;
                        for c in 0..mm.n {
                            let e = if c == 1 {
                                wrap(mm.z[c] - pr.mean[c])
                            } else {
                                mm.z[c] - pr.mean[c]
                            };
                            q += e * e / (mm.var[c] + pr.var[c]);
                        }
                        if q > gate2 || zm * mm.scale == 0.0 {
                            continue;
                        }
                        let f = zm * mm.scale;
                        let lik = |h: &[f64; 3]| -> f64 {
                            let q = mm.distance2(h);
                            if q < 80.0 { f * (-0.5 * q).exp() } else { 0.0 }
                        };
                        if samples == 1 || particles.len() < n {
                            for ((wi, gi), h) in w.iter_mut().zip(g.iter_mut()).zip(&pr.h) {
                                let l = lik(h);
                                *wi += l;
                                *gi += l;
                            }
                        } else {
                            // Pair i with i + s N/S: particle i of the agent meets S PVA
                            // particles (its message), particle i of the PVA meets S agent
                            // particles (its weight).
                            let inv = 1.0 / samples as f64;
                            for i in 0..n {
                                let l = lik(&pr.h[i]);
                                let (mut ga, mut wa) = (0.0, l);
                                for s in 0..samples {
                                    let o = s * n / samples;
                                    let a = particles[pr.partner[(i + o) % n]];
                                    ga += lik(&measure(a - pos[i], angles, &rt));
                                    if s == 0 {
                                        continue;
                                    }
                                    let x = pos[(i + o) % n];
                                    wa += lik(&measure(particles[i] - x, angles, &rt));
                                }
                                g[i] += ga * inv;
                                w[i] += wa * inv;
                            }
                        }
                    }
                    let mean_w = if particles.len() < n {
                        w.iter().sum::<f64>() / n as f64
                    } else {
                        w.iter().zip(weights).map(|(a, b)| a * b).sum::<f64>()
                    };
                    (w, g, mean_w)
                })
                .collect();
            // Existence, agent messages, resampling.
            let mut rng = Rng::new(step_seed, 0xC0FFEE ^ j as u64);
            if let Some(k) = state.pvas.iter().position(|v| v.known) {
                pa_terms.push(PaTerm {
                    anchor: state.pvas[k].particles[0],
                    terms: models
                        .iter()
                        .enumerate()
                        .map(|(m, mm)| (*mm, zeta[m * nk + k]))
                        .collect(),
                });
            }
            vas_inform |= preds
                .iter()
                .zip(&state.pvas)
                .any(|(pr, v)| pr.informs_agent && !v.known);
            for (k, (w, g, mean_w)) in results.into_iter().enumerate() {
                let r_pred = preds[k].r_pred;
                let v = &mut state.pvas[k];
                let alive = r_pred * mean_w;
                let dead = 1.0 - r_pred;
                v.existence = if v.known { 1.0 } else { alive / (alive + dead) };
                if preds[k].informs_agent {
                    for (lw, wi) in agent_logw.iter_mut().zip(&g) {
                        *lw += (r_pred * wi + dead).max(1e-300).ln();
                    }
                }
                if !v.known {
                    // Importance weights; resample only when they have degenerated, so that a
                    // flat likelihood (a VA not yet observable) does not collapse the cloud by
                    // resampling noise alone.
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
                    if ess < p.resample_ess * n as f64 {
                        let idx = resample_systematic(&v.weights, n, &mut rng);
                        let old = std::mem::take(&mut v.particles);
                        v.particles = idx.iter().map(|&i| old[i]).collect();
                        v.weights.iter_mut().for_each(|om| *om = 1.0 / n as f64);
                        if p.anchor_jitter > 0.0 {
                            jitter(&mut v.particles, dim, p.anchor_jitter, &mut rng);
                        }
                        if spread_floor > 0.0 {
                            raise_spread(&mut v.particles, dim, spread_floor, &mut rng);
                        }
                    }
                    if p.decorrelate {
                        shuffle2(&mut v.particles, &mut v.weights, &mut rng);
                    }
                }
            }
            if births {
                state.undetected *= 1.0 - pd;
            }
            // New PVAs.
            for (m, mm) in models.iter().enumerate() {
                let vm = v_new[m];
                let iota = da.iota[m];
                let r = vm * iota / (vm * iota + 1.0);
                if r < p.prune_threshold {
                    continue;
                }
                let mut particles = Vec::with_capacity(n);
                for x in pos.iter() {
                    let d = (mm.z[0] + rng.normal() * mm.var[0].sqrt()).max(0.0);
                    let dir = if mm.n == 3 {
                        let az = mm.z[1] + rng.normal() * mm.var[1].sqrt();
                        let el = mm.z[2] + rng.normal() * mm.var[2].sqrt();
                        rot * aoa_direction(az, el)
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
                // Pair the new PVA's particles with agent particles at random, so that a
                // particle pair is a draw from the product of the two beliefs (the messages to
                // the agent are then unbiased instead of pulling it towards its old position).
                if p.decorrelate {
                    shuffle(&mut particles, &mut rng);
                }
                state.pvas.push(Pva {
                    id: self.next_id,
                    particles,
                    weights: vec![1.0 / n as f64; n],
                    existence: r,
                    born: self.step,
                    known: false,
                });
                self.next_id += 1;
            }
            // 5. Pruning.
            state
                .pvas
                .retain(|v| v.known || v.existence >= p.prune_threshold);
            report_pvas.push(state.pvas.len());
            report_det.push(
                state
                    .pvas
                    .iter()
                    .filter(|v| !v.known && v.existence > p.detection_threshold)
                    .count(),
            );
        }
        // Agent update.
        let angles = input.orientation.is_some() && self.dim == 3;
        if !vas_inform && p.tempering_ess > 0.0 && ess_of(&agent_logw) < p.tempering_ess * n as f64
        {
            agent_logw = self.tempered_update(agent_logw, &pa_terms, angles, &rt);
        }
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
        if p.agent_jitter > 0.0 {
            // Regularised resampling: a sharp likelihood (centimetre ranges, sub-degree angles)
            // leaves a few distinct agent particles after resampling, and the small driving
            // noise cannot spread them again, so an early offset would persist.
            jitter(&mut self.pos, self.dim, p.agent_jitter, &mut self.rng);
            jitter(&mut self.vel, self.dim, p.agent_jitter, &mut self.rng);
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
}

/// The agent-message terms of one physical anchor: its position and, per measurement, the
/// model and the association message ζ_{m→PA}.
struct PaTerm {
    anchor: DVec3,
    terms: Vec<(MeasModel, f64)>,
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
fn ess_of(logw: &[f64]) -> f64 {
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
    fn tempered_update(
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

/// ∫ f(z | x, a) da over the VA position: the Jacobian of the measurement coordinates (a ring
/// 2πd in 2D, d² cos(el) for range + angles, a sphere 4πd² for a 3D range).
fn new_pva_constant(dim: usize, mm: &MeasModel) -> f64 {
    let d = mm.z[0].max(1e-3);
    match (dim, mm.n) {
        (2, _) => TAU * d,
        (_, 3) => d * d * mm.z[2].cos().max(1e-6),
        _ => 2.0 * TAU * d * d,
    }
}

/// The measurement (distance, az, el) of a VA at offset `d` from the agent; `rt` is the
/// world-to-body rotation.
#[inline]
fn measure(d: DVec3, angles: bool, rt: &DMat3) -> [f64; 3] {
    if angles {
        let (az, el) = aoa_of(*rt * d);
        [d.length(), az, el]
    } else {
        [d.length(), 0.0, 0.0]
    }
}

/// Weighted mean and variance of predicted measurements (azimuth as a circular quantity);
/// `w` sums to one (a single weight: all particles equal).
fn moments(h: &[[f64; 3]], w: &[f64], angles: bool) -> ([f64; 3], [f64; 3]) {
    let uniform = 1.0 / h.len().max(1) as f64;
    let wt = |i: usize| if w.len() == h.len() { w[i] } else { uniform };
    let mut mean = [0.0; 3];
    let (mut s, mut c) = (0.0, 0.0);
    for (i, v) in h.iter().enumerate() {
        let wi = wt(i);
        mean[0] += wi * v[0];
        mean[2] += wi * v[2];
        if angles {
            s += wi * v[1].sin();
            c += wi * v[1].cos();
        }
    }
    mean[1] = if angles { s.atan2(c) } else { 0.0 };
    let mut var = [0.0; 3];
    for (i, v) in h.iter().enumerate() {
        let wi = wt(i);
        var[0] += wi * (v[0] - mean[0]).powi(2);
        var[1] += wi * wrap(v[1] - mean[1]).powi(2);
        var[2] += wi * (v[2] - mean[2]).powi(2);
    }
    (mean, var)
}

/// Output of the data association.
#[derive(Debug, Clone, PartialEq)]
pub struct Association {
    /// ζ_{m→k}, row-major M × K: the measurement-to-PVA messages.
    pub zeta: Vec<f64>,
    /// ι_m = 1 / (1 + Σ_k ν_{k→m}): the message to the new PVA of measurement m.
    pub iota: Vec<f64>,
    /// Marginal association probabilities of legacy PVAs, row-major (M + 1) × K (row 0: missed).
    pub probabilities: Vec<f64>,
    /// Iterations run.
    pub iterations: usize,
}

/// Iterative loopy BP for the association of `nk` legacy PVAs and `nm` measurements:
/// `beta0[k]` the missed-detection input, `beta[m*nk + k]` the association inputs, `v_new[m]`
/// the new-PVA ratio (ξ_m = 1 + v_m).
pub fn associate(
    beta0: &[f64],
    beta: &[f64],
    v_new: &[f64],
    nk: usize,
    nm: usize,
    max_iterations: usize,
    tolerance: f64,
) -> Association {
    let mut zeta = vec![1.0; nm * nk];
    let mut nu = vec![0.0; nm * nk];
    let mut iterations = 0;
    if nk > 0 && nm > 0 {
        let mut sum_k = vec![0.0; nk];
        let mut sum_m = vec![0.0; nm];
        for it in 0..max_iterations.max(1) {
            iterations = it + 1;
            // ν_{k→m} = β_k(m) / (β_k(0) + Σ_{m'≠m} β_k(m') ζ_{m'→k}).
            for k in 0..nk {
                sum_k[k] = beta0[k];
                for m in 0..nm {
                    sum_k[k] += beta[m * nk + k] * zeta[m * nk + k];
                }
            }
            for m in 0..nm {
                for k in 0..nk {
                    let den = sum_k[k] - beta[m * nk + k] * zeta[m * nk + k];
                    nu[m * nk + k] = beta[m * nk + k] / den.max(f64::MIN_POSITIVE);
                }
            }
            // ζ_{m→k} = 1 / (ξ_m + Σ_{k'≠k} ν_{k'→m}).
            for m in 0..nm {
                sum_m[m] = 1.0 + v_new[m] + nu[m * nk..(m + 1) * nk].iter().sum::<f64>();
            }
            let mut change: f64 = 0.0;
            for m in 0..nm {
                for k in 0..nk {
                    let z = 1.0 / (sum_m[m] - nu[m * nk + k]).max(f64::MIN_POSITIVE);
                    change = change.max((z / zeta[m * nk + k]).ln().abs());
                    zeta[m * nk + k] = z;
                }
            }
            if change < tolerance {
                break;
            }
        }
    }
    let iota: Vec<f64> = (0..nm)
        .map(|m| 1.0 / (1.0 + nu[m * nk..(m + 1) * nk].iter().sum::<f64>()))
        .collect();
    let mut probabilities = vec![0.0; (nm + 1) * nk];
    for k in 0..nk {
        let mut total = beta0[k];
        probabilities[k] = beta0[k];
        for m in 0..nm {
            let v = beta[m * nk + k] * zeta[m * nk + k];
            probabilities[(m + 1) * nk + k] = v;
            total += v;
        }
        for m in 0..=nm {
            probabilities[m * nk + k] /= total.max(f64::MIN_POSITIVE);
        }
    }
    Association {
        zeta,
        iota,
        probabilities,
        iterations,
    }
}

/// Regularised-particle-filter jitter: Gaussian noise with `factor` × Silverman's bandwidth
/// times the cloud's covariance (Cholesky factor of the sample covariance).
fn jitter(particles: &mut [DVec3], dim: usize, factor: f64, rng: &mut Rng) {
    let n = particles.len();
    if n < 2 {
        return;
    }
    let (_, c) = mean_cov(particles);
    let h = factor * (4.0 / ((dim as f64 + 2.0) * n as f64)).powf(1.0 / (dim as f64 + 4.0));
    // Cholesky of the 3×3 (2×2 in 2D) covariance with a tiny ridge.
    let m = |r: usize, k: usize| c[r * 3 + k] + if r == k { 1e-12 } else { 0.0 };
    let mut l = [[0.0f64; 3]; 3];
    for r in 0..dim {
        for k in 0..=r {
            let mut s = m(r, k);
            for q in 0..k {
                s -= l[r][q] * l[k][q];
            }
            l[r][k] = if r == k {
                s.max(0.0).sqrt()
            } else {
                s / l[k][k].max(1e-300)
            };
        }
    }
    for a in particles.iter_mut() {
        let z = [
            rng.normal(),
            rng.normal(),
            if dim == 3 { rng.normal() } else { 0.0 },
        ];
        let mut d = [0.0; 3];
        for r in 0..dim {
            for k in 0..=r {
                d[r] += l[r][k] * z[k];
            }
        }
        *a += DVec3::from(d) * h;
    }
}

/// Fisher–Yates shuffle.
/// Adds isotropic Gaussian noise to `particles` so that their per-axis variance (trace / dim)
/// reaches `floor`²; a cloud already that wide is left alone.
fn raise_spread(particles: &mut [DVec3], dim: usize, floor: f64, rng: &mut Rng) {
    let (_, c) = mean_cov(particles);
    let var = (c[0] + c[4] + c[8]) / dim as f64;
    let add = floor * floor - var;
    if add <= 0.0 {
        return;
    }
    let sd = add.sqrt();
    for a in particles.iter_mut() {
        *a += DVec3::new(
            rng.normal(),
            rng.normal(),
            if dim == 3 { rng.normal() } else { 0.0 },
        ) * sd;
    }
}

fn shuffle<T>(v: &mut [T], rng: &mut Rng) {
    for i in (1..v.len()).rev() {
        let k = ((rng.uniform() * (i + 1) as f64) as usize).min(i);
        v.swap(i, k);
    }
}

/// The same permutation applied to two slices.
fn shuffle2<T, U>(a: &mut [T], b: &mut [U], rng: &mut Rng) {
    for i in (1..a.len()).rev() {
        let k = ((rng.uniform() * (i + 1) as f64) as usize).min(i);
        a.swap(i, k);
        b.swap(i, k);
    }
}

/// Weighted mean and row-major covariance (`w` sums to one).
pub fn weighted_mean_cov(p: &[DVec3], w: &[f64]) -> (DVec3, [f64; 9]) {
    if w.len() != p.len() {
        return mean_cov(p);
    }
    let m = p.iter().zip(w).map(|(x, wi)| *x * *wi).sum::<DVec3>();
    let mut c = [0.0; 9];
    for (x, wi) in p.iter().zip(w) {
        let d = (*x - m).to_array();
        for r in 0..3 {
            for k in 0..3 {
                c[r * 3 + k] += wi * d[r] * d[k];
            }
        }
    }
    (m, c)
}

/// Mean and row-major covariance of a particle cloud.
pub fn mean_cov(p: &[DVec3]) -> (DVec3, [f64; 9]) {
    let n = p.len().max(1) as f64;
    let m = p.iter().copied().sum::<DVec3>() / n;
    let mut c = [0.0; 9];
    for x in p {
        let d = (*x - m).to_array();
        for r in 0..3 {
            for k in 0..3 {
                c[r * 3 + k] += d[r] * d[k];
            }
        }
    }
    for v in &mut c {
        *v /= n;
    }
    (m, c)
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

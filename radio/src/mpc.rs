//! Multipath-component (MPC) extraction: from the channel frequency response (CFR) of one frame
//! and base station to a list of specular components (distance, angle of arrival, complex
//! amplitude, Cramér–Rao variances), the measurements [`crate::bp`] consumes.
//!
//! # Model
//!
//! The CFR of antenna `a` at subcarrier `n` is
//!
//! ```text
//! H[a][n] = Σ_p α_p exp(−j 2π f_n (τ_p − u_p · r_a / c)) + w[a][n]
//! ```
//!
//! the channel simulator's model (`datasets_synth::radio::channel_response`) written in the body
//! frame: `r_a` the antenna positions in the body frame ([`ArrayModel::positions_body`]), `u_p`
//! the body-frame unit vector towards where path `p` comes from (`u_world · (R r_body) =
//! (Rᵀ u_world) · r_body`, so the body-frame form is exact), `f_n` the absolute subcarrier
//! frequencies, `α_p` complex, `w` white complex Gaussian with `E|w|² = σ²`. The CFR is
//! antenna-major, subcarrier-minor (`H[a][n]` at index `a · N + n`). Distances are `d = c τ`;
//! the angle of arrival follows [`crate::measurement`] (`az = atan2(u.x, u.z)`, `el =
//! asin(−u.y)`, body = camera frame x right, y down, z forward), through
//! [`aoa_of`] / [`aoa_direction`].
//!
//! Writing `s(θ)` for the unit-modulus steering vector of `θ = (d, u)`, with
//! `s[a][n] = exp(−j 2π f_n q_a)`, `q_a = (d − u · r_a) / c`, and `S0 = ‖s‖² = A N`, the
//! reported amplitude is the `α` of the formula above (the phase refers to the absolute
//! frequencies, so it is very sensitive to the delay; its modulus is what matters).
//!
//! The subcarriers must be uniformly spaced (`f_n = f_0 + n Δ`, as the simulator makes them):
//! the coarse delay search is a zero-padded FFT, and inner products of steering vectors have the
//! closed form `s_iᴴ s_j = Σ_a K(q_ia − q_ja)` with the Dirichlet kernel
//! `K(x) = Σ_n exp(j 2π f_n x) = exp(j 2π f̄ x) sin(π N Δ x) / sin(π Δ x)` (`f̄` the mean
//! frequency), so that Gram matrices cost `A` kernel evaluations per entry, not `A N`.
//!
//! # Algorithm (successive interference cancellation with refinement, SAGE-like)
//!
//! The residual `r = H − Σ_k α_k s(θ_k)` is kept explicitly. Repeat:
//!
//! 1. **Coarse delay.** Per antenna, the IDFT of the residual over subcarriers zero-padded to
//!    `P · N` points ([`MpcParams::padding`], default P = 4: bins `c / (P B)` = 7.5 cm apart at
//!    B = 1 GHz, 3.7 cm at 2 GHz; P = 8 gave the same results on room0 at twice the FFT cost); the powers are
//!    summed over antennas (non-coherent) over the bins of the search window
//!    `[−g, max_distance + g]`, `g = 2 c / B` a guard band (the whole unambiguous range `c / Δ`
//!    when that is shorter). The [`MpcParams::delay_candidates`] (default 3) largest local
//!    maxima are kept; a parabola through each peak and its neighbours gives a sub-bin delay.
//! 2. **Coarse direction.** At each candidate bin, the per-antenna IDFT values `X_a` are matched
//!    against a Fibonacci grid of [`MpcParams::direction_grid`] (default 400, about 10° apart)
//!    unit vectors with the narrowband array response at `f̄`,
//!    `score(u) = |Σ_a X_a exp(−j 2π f̄ u · r_a / c)|²`; the candidate with the largest score
//!    wins. At the winning delay, the best direction more than 40° away from the winner is kept
//!    as a second start when its score is at least half the best: a half-wavelength lattice
//!    array (the simulator's cube) is nearly ambiguous between a direction close to one of its
//!    axes and its mirror image through the plane perpendicular to that axis (e.g. forward and
//!    backward), and only the bandwidth (the wideband model) tells them apart.
//! 3. **Refinement** from each start on the exact wideband model: Levenberg–Marquardt
//!    (Gauss–Newton by variable projection) maximising the concentrated likelihood
//!    `L(θ) = |s(θ)ᴴ r|² / S0`, `α = sᴴ r / S0` eliminated; the start with the larger `L` wins.
//!    Parameters: the distance and two tangent-plane coordinates of `u` (re-centred after each
//!    step, so the poles of (az, el) are no singularity). The GN normal matrix is the Schur
//!    complement `M = |α|² Σ (φ_i − φ̄_i)(φ_k − φ̄_k)` of the phase derivatives `φ_i`, in closed
//!    form (separable over antennas and subcarriers); one pass over the `A N` samples per
//!    iteration gives `sᴴ r` and the gradient. Damping starts at 10⁻³ (÷10 on success, ×10 on
//!    failure); the refinement stops when the step is below 0.1 CRLB standard deviations
//!    (`2 δᵀ M δ / σ² < 10⁻²`), after [`MpcParams::max_iterations`] (default 10) evaluations,
//!    or when the damping exceeds 10⁶.
//! 4. **Detection.** The statistic of the refined candidate on the residual is
//!    `T = |s(θ)ᴴ r|² / (S0 σ²)`, exponential with mean 1 at any fixed θ under noise alone; the
//!    search takes its maximum over the whole domain (window × sphere), a χ²₂ random field. The
//!    threshold η solves `pfa = E[χ(excursion set above η)] = e^−η [L_0 + L_1 √(t/2π) +
//!    L_2 (t − 1)/2π + L_3 t^−½ (t² − 3t)/(2π)^{3/2}]`, `t = 2η` (the expected Euler
//!    characteristic of Worsley 1994 for χ² fields with 2 degrees of freedom, which
//!    approximates `P(max T > η)` from above when it is small), with the Lipschitz–Killing
//!    curvatures of the domain in the field's metric `Λ = Q / S0` (`Q` the matrix of step 3
//!    without `|α|²`): `L_0 = 2`, `L_1 = 2 W 2πβ/c`, `L_2 = ∫_{S²} √det Λ_εε`,
//!    `L_3 = W ∫_{S²} √det Λ` (the integrals over the direction grid). Only the search after
//!    the last true path can raise a false alarm, so `pfa` is per frame. With W = 31.2 m, the
//!    21.4 mm half-wavelength cube and pfa = 10⁻³: `L = (2, 378, 83, 15 600)`, `η = 19.2`
//!    (12.8 dB; the simulator's default 16 mm cube gives η = 18.6); on
//!    4000 noise-only frames the observed `P(max T > η)` is 0.5–0.6 of the formula for
//!    η = 16–20. `T < η` ends the search; so does [`MpcParams::max_components`] (default 40) or
//!    a third candidate that converges onto an existing component (steering correlation
//!    `|s_iᴴ s_j| / S0 > 0.9`; that component is refined instead).
//! 5. **Joint amplitudes and cyclic refinement.** After each accepted component all amplitudes
//!    are re-estimated jointly (least squares `G α = Sᴴ H`, `G` the Gram matrix of the steering
//!    vectors), and every component whose steering correlation `|s_kᴴ s_new| / S0` with the new
//!    one exceeds [`MpcParams::neighbour_correlation`] (default 0: every component; the
//!    Dirichlet sidelobes decay slowly, and on room0 a limit of 0.2 doubled the angle errors
//!    and false detections) is refined again on `r + α_k s_k` (SAGE step), followed by the new
//!    one, then the joint amplitudes again; this separates paths closer than `c / B` in delay
//!    that differ in angle. A SAGE step first evaluates the gradient at the current estimate
//!    (`α_k s_k` contributes `α_k S0` and `α_k Σ φ_i` in closed form) and leaves the component
//!    in place when the step would be below the tolerance. After the search,
//!    [`MpcParams::refine_sweeps`] (default 2) sweeps refine every component in turn (strongest
//!    first) and re-solve the amplitudes. Residual updates whose energy is below 0.01 σ² are
//!    deferred until they grow (the final residual is exact).
//! 6. **Pruning and output.** Of two components with steering correlation above 0.9 the weaker
//!    is dropped, then those whose joint amplitude is not significant
//!    (`|α_k|² / (σ² [G⁻¹]_kk) < η`, the same threshold); the amplitudes are solved again.
//!    Components outside `[0, max_distance]` (found in the guard bands) are modelled but not
//!    reported. The output is sorted by distance.
//!
//! # Variances (Cramér–Rao bound)
//!
//! For one path in white noise, with `θ = (d, ε1, ε2)` (ε the tangent coordinates of `u`) and
//! `α` a nuisance, `FIM = (2/σ²) Re(Jᴴ J)` with `J` the Jacobian of `α s(θ)`; eliminating `α`
//! gives `FIM_θ = (2 |α|² / σ²) Σ_{a,n} (φ_i − φ̄_i)(φ_k − φ̄_k)`, `φ_d = −2π f_n / c`,
//! `φ_εi = 2π f_n (e_i · r_a) / c`. Its inverse gives `var_distance` and, through the
//! gradients of az and el with respect to `u`, `var_az` and `var_el` (capped at `π²/3` and
//! `π²/12`, the variances of uniform angles, where an angle is not identifiable, e.g. the
//! azimuth at the zenith). For an array centred on the body origin delay and angle decouple
//! and `var_distance = c² / (8π² β² SNR)` exactly, `β² = (1/N) Σ (f_n − f̄)²`, `SNR = |α|² S0 / σ²`.
//! The bound is that of an isolated path: for paths closer than a resolution cell the actual
//! error is larger.
//!
//! # Cost
//!
//! About `A N` complex multiply-adds per refinement iteration, `A` FFTs of `P N` points per
//! search and `A` complex products per Gram entry. On room0 (27 antennas × 256 subcarriers,
//! about 24 true paths, default SNR): 16 ms per frame on one core of the 2-core development
//! machine (shared; `examples/mpc_bench.rs`). [`Extractor`] holds everything that depends only
//! on the array and the parameters (FFT plan, direction grid and its steering table, threshold);
//! build it once per sequence. [`Extractor::extract_frames`] runs frames in parallel (rayon).

use crate::measurement::{Aoa, Measurement, aoa_direction, aoa_of};
use glam::{DMat3, DVec3};
use rayon::prelude::*;
use rustfft::num_complex::Complex64;
use rustfft::{Fft, FftPlanner};
use std::f64::consts::{PI, TAU};
use std::sync::Arc;

mod known;
pub use known::{KnownPath, PathTest};

type C64 = Complex64;

/// Subcarriers between exact phasor evaluations (the phasor is rotated in between).
const BLOCK: usize = 256;
/// Steering correlation above which two components count as the same one.
const DUPLICATE_CORRELATION: f64 = 0.9;
/// How many times a candidate may converge onto an existing component before the search ends.
const MAX_STALLS: usize = 3;
/// Residual updates smaller than this fraction of σ² (total energy) are deferred.
const SYNC_TOLERANCE: f64 = 1e-2;
/// Smallest angle between the best coarse direction and the alternative one, radians.
const ALTERNATIVE_ANGLE: f64 = 0.7;
/// Smallest coarse score of the alternative direction relative to the best one.
const ALTERNATIVE_SCORE: f64 = 0.5;
/// Convergence of the refinement: squared step length in CRLB standard deviations.
const STEP_TOLERANCE: f64 = 1e-2;

/// The receiver's array and subcarriers.
#[derive(Debug, Clone, PartialEq)]
pub struct ArrayModel {
    /// Antenna positions in the body frame (camera frame: x right, y down, z forward), metres.
    pub positions_body: Vec<DVec3>,
    /// Subcarrier frequencies, Hz: uniformly spaced and increasing (`f_n = f_0 + n Δ`).
    pub frequencies: Vec<f64>,
    /// Propagation speed c, m/s.
    pub speed_of_light: f64,
}

impl ArrayModel {
    /// An array with `n` subcarriers `f_n = f0 + n · spacing`.
    pub fn uniform(
        positions_body: Vec<DVec3>,
        f0: f64,
        spacing: f64,
        n: usize,
        speed_of_light: f64,
    ) -> Self {
        Self {
            positions_body,
            frequencies: (0..n).map(|k| f0 + k as f64 * spacing).collect(),
            speed_of_light,
        }
    }

    /// Number of antennas A.
    pub fn num_antennas(&self) -> usize {
        self.positions_body.len()
    }

    /// Number of subcarriers N.
    pub fn num_subcarriers(&self) -> usize {
        self.frequencies.len()
    }

    /// Bandwidth `N Δ`, Hz (0 with fewer than two subcarriers).
    pub fn bandwidth(&self) -> f64 {
        let n = self.frequencies.len();
        if n < 2 {
            return 0.0;
        }
        (self.frequencies[n - 1] - self.frequencies[0]) / (n - 1) as f64 * n as f64
    }

    /// RMS bandwidth β: `β² = (1/N) Σ (f_n − f̄)²`, Hz.
    pub fn rms_bandwidth(&self) -> f64 {
        let n = self.frequencies.len().max(1) as f64;
        let mean = self.frequencies.iter().sum::<f64>() / n;
        (self
            .frequencies
            .iter()
            .map(|f| (f - mean) * (f - mean))
            .sum::<f64>()
            / n)
            .sqrt()
    }

    /// The delay CRLB in distance units of DESIGN.md, `c² / (8π² β² SNR)`, m².
    pub fn distance_crlb(&self, snr: f64) -> f64 {
        let (c, b) = (self.speed_of_light, self.rms_bandwidth());
        c * c / (8.0 * PI * PI * b * b * snr)
    }
}

/// Parameters of the extractor (see the module doc for their roles).
#[derive(Debug, Clone, PartialEq)]
pub struct MpcParams {
    /// False-alarm probability per frame of the detection threshold. Default 1e-3.
    pub pfa: f64,
    /// Largest number of components per frame. Default 40.
    pub max_components: usize,
    /// Largest reported distance, metres (components beyond are modelled, not reported).
    /// Default 30 m.
    pub max_distance: f64,
    /// Zero-padding factor of the coarse delay IDFT. Default 4.
    pub padding: usize,
    /// Number of directions of the coarse direction grid. Default 400.
    pub direction_grid: usize,
    /// Number of delay peaks whose directions are searched. Default 3.
    pub delay_candidates: usize,
    /// Refinement sweeps over all components after the search. Default 2.
    pub refine_sweeps: usize,
    /// Likelihood evaluations per refinement. Default 10.
    pub max_iterations: usize,
    /// Steering correlation `|s_kᴴ s_new| / ‖s‖²` with a new component above which a component
    /// is refined again. Default 0 (all).
    pub neighbour_correlation: f64,
}

impl Default for MpcParams {
    fn default() -> Self {
        Self {
            pfa: 1e-3,
            max_components: 40,
            max_distance: 30.0,
            padding: 4,
            direction_grid: 400,
            delay_candidates: 3,
            refine_sweeps: 2,
            max_iterations: 10,
            neighbour_correlation: 0.0,
        }
    }
}

/// One extracted multipath component.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mpc {
    /// c·τ, metres.
    pub distance: f64,
    /// Azimuth of arrival in the body frame, radians.
    pub az: f64,
    /// Elevation of arrival in the body frame, radians.
    pub el: f64,
    /// Complex amplitude α `[re, im]` of the model in the module doc.
    pub amplitude: [f64; 2],
    /// CRLB of `distance`, m².
    pub var_distance: f64,
    /// CRLB of `az`, rad².
    pub var_az: f64,
    /// CRLB of `el`, rad².
    pub var_el: f64,
    /// `|α|² ‖s‖² / σ²` (linear): the matched-filter SNR of the component.
    pub snr: f64,
}

impl Mpc {
    /// The body-frame unit vector towards where the component comes from.
    pub fn direction(&self) -> DVec3 {
        aoa_direction(self.az, self.el)
    }

    /// `|α|`.
    pub fn magnitude(&self) -> f64 {
        self.amplitude[0].hypot(self.amplitude[1])
    }

    /// The measurement of physical anchor (index) `pa`: distance, angle of arrival with its
    /// variances, amplitude `|α|`.
    pub fn to_measurement(&self, pa: usize) -> Measurement {
        Measurement {
            pa,
            distance: self.distance,
            var_distance: self.var_distance,
            aoa: Some(Aoa {
                az: self.az,
                el: self.el,
                var_az: self.var_az,
                var_el: self.var_el,
            }),
            amplitude: Some(self.magnitude()),
        }
    }
}

/// Why an extraction cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MpcError {
    /// The array model is unusable.
    #[error("invalid MPC array model: {0}")]
    Array(String),
    /// A parameter is out of range.
    #[error("invalid MPC parameter {what}: {message}")]
    Params {
        /// The [`MpcParams`] field.
        what: &'static str,
        /// Why.
        message: String,
    },
    /// The CFR does not have antennas × subcarriers samples (times frames).
    #[error(
        "CFR has {got} complex samples but the array model needs {antennas} antennas x \
         {subcarriers} subcarriers = {per_frame} per frame"
    )]
    Size {
        /// Samples given.
        got: usize,
        /// Antennas of the array model.
        antennas: usize,
        /// Subcarriers of the array model.
        subcarriers: usize,
        /// Samples per frame.
        per_frame: usize,
    },
    /// A CFR sample is NaN or infinite.
    #[error("CFR sample of antenna {antenna}, subcarrier {subcarrier} is not finite: {value:?}")]
    NonFinite {
        /// Antenna index.
        antenna: usize,
        /// Subcarrier index.
        subcarrier: usize,
        /// The `[re, im]` pair.
        value: [f32; 2],
    },
    /// The noise variance is not a positive finite number.
    #[error("noise variance {0} must be finite and positive")]
    NoiseVariance(f64),
    /// An error in one frame of [`Extractor::extract_frames`].
    #[error("frame {frame}: {cause}")]
    Frame {
        /// Frame index within the batch.
        frame: usize,
        /// The error (in the message, so not also a `source`).
        cause: Box<MpcError>,
    },
}

/// `x` minus the nearest integer (for |x| < 2⁶³; truncation by conversion, which is one
/// instruction, where `round` is a library call on baseline x86-64).
fn fractional(x: f64) -> f64 {
    let r = x - (x as i64) as f64;
    if r > 0.5 {
        r - 1.0
    } else if r < -0.5 {
        r + 1.0
    } else {
        r
    }
}

/// `exp(j 2π x)`, with `x` reduced to [−½, ½] cycles first for accuracy.
fn cis_cycles(x: f64) -> C64 {
    let (s, c) = (TAU * fractional(x)).sin_cos();
    C64::new(c, s)
}

/// Two unit vectors completing `u` to an orthonormal basis.
fn tangent_basis(u: DVec3) -> (DVec3, DVec3) {
    let a = if u.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    let e1 = (a - a.dot(u) * u).normalize();
    (e1, u.cross(e1))
}

/// `n` roughly uniform unit vectors (Fibonacci sphere).
fn fibonacci_sphere(n: usize) -> Vec<DVec3> {
    let golden = PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let (s, c) = (golden * i as f64).sin_cos();
            DVec3::new(r * c, r * s, z)
        })
        .collect()
}

/// Fills `sr`, `si` with `p0 · step^n` (four interleaved recurrences).
fn phasors(sr: &mut [f64], si: &mut [f64], p0: C64, step: C64) {
    let step4 = (step * step) * (step * step);
    let (s4r, s4i) = (step4.re, step4.im);
    let mut pr = [0.0; 4];
    let mut pi = [0.0; 4];
    let mut p = p0;
    for l in 0..4 {
        pr[l] = p.re;
        pi[l] = p.im;
        p *= step;
    }
    let mut cr = sr.chunks_exact_mut(4);
    let mut ci = si.chunks_exact_mut(4);
    for (r4, i4) in (&mut cr).zip(&mut ci) {
        for l in 0..4 {
            r4[l] = pr[l];
            i4[l] = pi[l];
            let t = pr[l] * s4r - pi[l] * s4i;
            pi[l] = pr[l] * s4i + pi[l] * s4r;
            pr[l] = t;
        }
    }
    let mut p = C64::new(pr[0], pi[0]);
    for (r, i) in cr
        .into_remainder()
        .iter_mut()
        .zip(ci.into_remainder().iter_mut())
    {
        *r = p.re;
        *i = p.im;
        p *= step;
    }
}

/// Scratch rows of phasors, [`BLOCK`] long.
struct Phasors {
    re: Vec<f64>,
    im: Vec<f64>,
}

impl Phasors {
    fn new() -> Self {
        Self {
            re: vec![0.0; BLOCK],
            im: vec![0.0; BLOCK],
        }
    }

    /// `(Σ_n conj(s_n) r_n, Σ_n n conj(s_n) r_n)` with `s_n = exp(−j 2π (f0 + n df) q)`.
    fn correlate(&mut self, re: &[f64], im: &[f64], f0: f64, df: f64, q: f64) -> (C64, C64) {
        let step = cis_cycles(-df * q);
        let mut y = C64::new(0.0, 0.0);
        let mut yn = C64::new(0.0, 0.0);
        for (b, (br, bi)) in re.chunks(BLOCK).zip(im.chunks(BLOCK)).enumerate() {
            let n0 = b * BLOCK;
            let len = br.len();
            let (sr, si) = (&mut self.re[..len], &mut self.im[..len]);
            phasors(sr, si, cis_cycles(-(f0 + n0 as f64 * df) * q), step);
            let mut ar = [0.0; 4];
            let mut ai = [0.0; 4];
            let mut tr = [0.0; 4];
            let mut ti = [0.0; 4];
            let (xr, _) = br.as_chunks::<4>();
            let (xi, _) = bi.as_chunks::<4>();
            let (pr, _) = sr.as_chunks::<4>();
            let (pi, _) = si.as_chunks::<4>();
            for (((x, y), s), c) in xr.iter().zip(xi).zip(pr).zip(pi) {
                for l in 0..4 {
                    ar[l] += s[l] * x[l] + c[l] * y[l];
                }
                for l in 0..4 {
                    ai[l] += s[l] * y[l] - c[l] * x[l];
                }
                for l in 0..4 {
                    tr[l] += ar[l];
                    ti[l] += ai[l];
                }
            }
            // Lane l holds n = 4m + l, m < M: with t = Σ_k Σ_{m≤k} v_m, Σ_m m v_m = M a − t.
            let m = (len / 4) as f64;
            let mut nr = [0.0; 4];
            let mut ni = [0.0; 4];
            for l in 0..4 {
                nr[l] = 4.0 * (m * ar[l] - tr[l]) + l as f64 * ar[l];
                ni[l] = 4.0 * (m * ai[l] - ti[l]) + l as f64 * ai[l];
            }
            let mut sy = C64::new(ar.iter().sum(), ai.iter().sum());
            let mut sn = C64::new(nr.iter().sum(), ni.iter().sum());
            for k in len / 4 * 4..len {
                let (x, yv, s, c) = (br[k], bi[k], sr[k], si[k]);
                let v = C64::new(s * x + c * yv, s * yv - c * x);
                sy += v;
                sn += k as f64 * v;
            }
            y += sy;
            yn += sn + n0 as f64 * sy;
        }
        (y, yn)
    }
}

/// `r_n += coef · exp(−j 2π (f0 + n df) q)`.
fn accumulate_row(re: &mut [f64], im: &mut [f64], f0: f64, df: f64, q: f64, coef: C64) {
    let step = cis_cycles(-df * q);
    let step4 = (step * step) * (step * step);
    let (s4r, s4i) = (step4.re, step4.im);
    for (b, (br, bi)) in re.chunks_mut(BLOCK).zip(im.chunks_mut(BLOCK)).enumerate() {
        let n0 = b * BLOCK;
        let mut p = coef * cis_cycles(-(f0 + n0 as f64 * df) * q);
        let mut pr = [0.0; 4];
        let mut pi = [0.0; 4];
        for l in 0..4 {
            pr[l] = p.re;
            pi[l] = p.im;
            p *= step;
        }
        let mut cr = br.chunks_exact_mut(4);
        let mut ci = bi.chunks_exact_mut(4);
        for (x4, y4) in (&mut cr).zip(&mut ci) {
            for l in 0..4 {
                x4[l] += pr[l];
                y4[l] += pi[l];
                let t = pr[l] * s4r - pi[l] * s4i;
                pi[l] = pr[l] * s4i + pi[l] * s4r;
                pr[l] = t;
            }
        }
        let mut p = C64::new(pr[0], pi[0]);
        for (x, yv) in cr
            .into_remainder()
            .iter_mut()
            .zip(ci.into_remainder().iter_mut())
        {
            *x += p.re;
            *yv += p.im;
            p *= step;
        }
    }
}

/// Solves the Hermitian positive definite system `G x = b` (row-major `n × n`) by Cholesky,
/// with a relative ridge; `None` when it is not positive definite.
fn solve_hermitian(g: &[C64], n: usize, b: &[C64]) -> Option<Vec<C64>> {
    let ridge = 1e-10 * (0..n).map(|i| g[i * n + i].re).fold(0.0, f64::max);
    // Lower factor L (row-major), G = L Lᴴ.
    let mut l = vec![C64::new(0.0, 0.0); n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = g[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k].conj();
            }
            if i == j {
                let d = s.re + ridge;
                if d.is_nan() || d <= 0.0 {
                    return None;
                }
                l[i * n + i] = C64::new(d.sqrt(), 0.0);
            } else {
                l[i * n + j] = s / l[j * n + j].re;
            }
        }
    }
    let mut y = vec![C64::new(0.0, 0.0); n];
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * y[k];
        }
        y[i] = s / l[i * n + i].re;
    }
    let mut x = vec![C64::new(0.0, 0.0); n];
    for i in (0..n).rev() {
        let mut s = y[i];
        for k in i + 1..n {
            s -= l[k * n + i].conj() * x[k];
        }
        x[i] = s / l[i * n + i].re;
    }
    Some(x)
}

/// Solves the real symmetric 3 × 3 system `m x = g`; `None` when singular.
fn solve3(m: &[[f64; 3]; 3], g: [f64; 3]) -> Option<[f64; 3]> {
    let mat = DMat3::from_cols_array_2d(m);
    let scale = m[0][0].abs().max(m[1][1].abs()).max(m[2][2].abs());
    let det = mat.determinant();
    if det.is_nan() || det.abs() <= 1e-14 * scale * scale * scale {
        return None;
    }
    let x = mat.inverse() * DVec3::from(g);
    x.is_finite().then(|| x.to_array())
}

/// The extractor for one array model and parameter set (see the module doc).
pub struct Extractor {
    array: ArrayModel,
    params: MpcParams,
    antennas: usize,
    subcarriers: usize,
    f0: f64,
    df: f64,
    fbar: f64,
    /// `Σ_n (f_n − f̄)²`.
    d2: f64,
    c: f64,
    s0: f64,
    fft: Arc<dyn Fft<f64>>,
    fft_len: usize,
    scratch_len: usize,
    /// Searched IDFT bins, in order of distance, and their (signed) distances.
    bins: Vec<usize>,
    bin_distance: Vec<f64>,
    bin_step: f64,
    /// Direction grid and its steering table `exp(−j 2π f̄ u_g · r_a / c)` (g major).
    grid: Vec<DVec3>,
    grid_steer: Vec<C64>,
    /// Lipschitz–Killing curvatures `L_0..L_3` of the search domain in the field's metric.
    curvatures: [f64; 4],
    threshold: f64,
}

impl std::fmt::Debug for Extractor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Extractor")
            .field("antennas", &self.antennas)
            .field("subcarriers", &self.subcarriers)
            .field("params", &self.params)
            .field("fft_len", &self.fft_len)
            .field("search_bins", &self.bins.len())
            .field("curvatures", &self.curvatures)
            .field("threshold", &self.threshold)
            .finish_non_exhaustive()
    }
}

/// A component of the model during extraction.
#[derive(Debug, Clone)]
struct Comp {
    d: f64,
    u: DVec3,
    /// Its steering vector.
    st: Steering,
    /// Joint least-squares amplitude.
    alpha: C64,
    /// The amplitude currently subtracted in the residual.
    alpha_res: C64,
    /// `s_kᴴ H`.
    proj: C64,
}

/// A steering vector in the form the kernels need.
#[derive(Debug, Clone)]
struct Steering {
    /// `q_a = (d − u · r_a) / c` per antenna.
    q: Vec<f64>,
    /// `exp(j 2π x q_a)` for `x` = f̄, N Δ / 2, Δ / 2, per antenna.
    ph: Vec<[C64; 3]>,
}

/// Result of a refinement: distance, direction, `sᴴ r`.
struct Refined {
    d: f64,
    u: DVec3,
    z: C64,
}

impl Extractor {
    /// Checks `array` and `params` and prepares the FFT plan and the direction grid.
    pub fn new(array: &ArrayModel, params: &MpcParams) -> Result<Self, MpcError> {
        let bad = |m: String| Err(MpcError::Array(m));
        let (a_n, n) = (array.num_antennas(), array.num_subcarriers());
        if a_n == 0 {
            return bad("no antenna".into());
        }
        if let Some((a, p)) = array
            .positions_body
            .iter()
            .enumerate()
            .find(|(_, p)| !p.is_finite())
        {
            return bad(format!("antenna {a} position {p} is not finite"));
        }
        if n < 2 {
            return bad(format!("{n} subcarriers; at least 2 are needed"));
        }
        let c = array.speed_of_light;
        if !(c.is_finite() && c > 0.0) {
            return bad(format!("speed of light {c} must be finite and positive"));
        }
        let f = &array.frequencies;
        if let Some((k, v)) = f
            .iter()
            .enumerate()
            .find(|(_, v)| !(v.is_finite() && **v > 0.0))
        {
            return bad(format!(
                "subcarrier {k} frequency {v} Hz must be finite and positive"
            ));
        }
        let (f0, df) = (f[0], (f[n - 1] - f[0]) / (n - 1) as f64);
        if df.is_nan() || df <= 0.0 {
            return bad("subcarrier frequencies must increase".into());
        }
        if let Some(k) = (0..n).find(|&k| (f[k] - (f0 + k as f64 * df)).abs() > 1e-6 * df) {
            return bad(format!(
                "subcarriers must be uniformly spaced: frequency {k} is {} Hz, expected {} Hz \
                 (f_0 + {k} x {df} Hz)",
                f[k],
                f0 + k as f64 * df
            ));
        }
        let p = params;
        let param = |what, message: String| Err(MpcError::Params { what, message });
        if !(p.pfa > 0.0 && p.pfa < 1.0) {
            return param("pfa", format!("{} must be in (0, 1)", p.pfa));
        }
        if !(p.max_distance.is_finite() && p.max_distance > 0.0) {
            return param(
                "max_distance",
                format!("{} m must be finite and positive", p.max_distance),
            );
        }
        if p.padding == 0 || p.padding > 64 {
            return param("padding", format!("{} must be in 1..=64", p.padding));
        }
        if p.direction_grid == 0 {
            return param("direction_grid", "must be at least 1".into());
        }
        if p.delay_candidates == 0 {
            return param("delay_candidates", "must be at least 1".into());
        }
        if p.max_iterations == 0 {
            return param("max_iterations", "must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&p.neighbour_correlation) {
            return param(
                "neighbour_correlation",
                format!("{} must be in [0, 1]", p.neighbour_correlation),
            );
        }

        let fbar = f0 + (n - 1) as f64 * df / 2.0;
        let d2: f64 = f.iter().map(|v| (v - fbar) * (v - fbar)).sum();
        let fft_len = n * p.padding;
        let fft = FftPlanner::new().plan_fft_inverse(fft_len);
        let scratch_len = fft.get_inplace_scratch_len();

        // Search window [−g, max_distance + g] on the bins (distance c k / (L Δ)).
        let bandwidth = n as f64 * df;
        let unambiguous = c / df;
        let guard = 2.0 * c / bandwidth;
        let bin_step = c / (fft_len as f64 * df);
        let (lo, hi) = (-guard, p.max_distance + guard);
        let (bins, bin_distance, window): (Vec<usize>, Vec<f64>, f64) = if hi - lo >= unambiguous {
            let k: Vec<usize> = (0..fft_len).collect();
            let d = k.iter().map(|&k| k as f64 * bin_step).collect();
            (k, d, unambiguous)
        } else {
            let (k0, k1) = (
                (lo / bin_step).ceil() as i64,
                (hi / bin_step).floor() as i64,
            );
            let ks: Vec<i64> = (k0..=k1).collect();
            (
                ks.iter()
                    .map(|&k| k.rem_euclid(fft_len as i64) as usize)
                    .collect(),
                ks.iter().map(|&k| k as f64 * bin_step).collect(),
                hi - lo,
            )
        };

        let grid = fibonacci_sphere(p.direction_grid);
        let mut grid_steer = Vec::with_capacity(grid.len() * a_n);
        for u in &grid {
            for r in &array.positions_body {
                grid_steer.push(cis_cycles(-fbar * u.dot(*r) / c));
            }
        }
        Ok(Self {
            array: array.clone(),
            params: params.clone(),
            antennas: a_n,
            subcarriers: n,
            f0,
            df,
            fbar,
            d2,
            c,
            s0: (a_n * n) as f64,
            fft,
            fft_len,
            scratch_len,
            bins,
            bin_distance,
            bin_step,
            grid,
            grid_steer,
            curvatures: [0.0; 4],
            threshold: 0.0,
        }
        .with_threshold(window))
    }

    /// Sets the curvatures of the search window (`window` metres × the sphere) and the
    /// threshold that makes [`Self::false_alarm_probability`] equal `pfa`.
    fn with_threshold(mut self, window: f64) -> Self {
        // Λ = Q / S0: the covariance of the derivatives of the unit-variance field.
        let (mut area, mut volume) = (0.0, 0.0);
        for &u in &self.grid {
            let (e1, e2) = tangent_basis(u);
            let q = self.q_matrix(e1, e2).map(|row| row.map(|v| v / self.s0));
            area += (q[1][1] * q[2][2] - q[1][2] * q[2][1]).max(0.0).sqrt();
            volume += DMat3::from_cols_array_2d(&q).determinant().max(0.0).sqrt();
        }
        let sphere = 4.0 * PI / self.grid.len() as f64;
        let length = window * TAU * (self.d2 / self.subcarriers as f64).sqrt() / self.c;
        // Interval × sphere: L_0 = χ = 2, L_1 = 2 · length, L_2 = area, L_3 = volume.
        self.curvatures = [2.0, 2.0 * length, area * sphere, window * volume * sphere];
        let (mut lo, mut hi) = (0.0, 1e3);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if self.false_alarm_probability(mid) > self.params.pfa {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        self.threshold = hi;
        self
    }

    /// The expected Euler characteristic of the excursion set `{T > eta}` of the noise-only
    /// statistic over the search domain: `e^−η [L_0 + L_1 √(t/2π) + L_2 (t − 1)/2π +
    /// L_3 t^−½ (t² − 3t)/(2π)^{3/2}]`, `t = 2η` (χ²₂ field, Worsley 1994), an approximation
    /// of the probability that noise alone exceeds `eta` anywhere (accurate for small values).
    pub fn false_alarm_probability(&self, eta: f64) -> f64 {
        let t = 2.0 * eta;
        let l = &self.curvatures;
        let rho = [
            1.0,
            (t / TAU).sqrt(),
            (t - 1.0) / TAU,
            if t > 0.0 {
                (t * t - 3.0 * t) / (t.sqrt() * TAU.powf(1.5))
            } else {
                0.0
            },
        ];
        (-eta).exp() * l.iter().zip(rho).map(|(l, r)| l * r).sum::<f64>()
    }

    /// The Lipschitz–Killing curvatures `[L_0, L_1, L_2, L_3]` of the search domain (window ×
    /// sphere) in the metric of the noise field (see the module doc).
    pub fn curvatures(&self) -> [f64; 4] {
        self.curvatures
    }

    /// The array model.
    pub fn array(&self) -> &ArrayModel {
        &self.array
    }

    /// The parameters.
    pub fn params(&self) -> &MpcParams {
        &self.params
    }

    /// The detection threshold η on `T = |sᴴ r|² / (‖s‖² σ²)` (see the module doc).
    pub fn threshold(&self) -> f64 {
        self.threshold
    }

    /// Extracts the components of one frame: `cfr` holds `A × N` samples, antenna-major,
    /// subcarrier-minor; `noise_variance` is σ² per complex sample.
    pub fn extract(&self, cfr: &[[f32; 2]], noise_variance: f64) -> Result<Vec<Mpc>, MpcError> {
        let per_frame = self.antennas * self.subcarriers;
        if cfr.len() != per_frame {
            return Err(self.size_error(cfr.len()));
        }
        self.check(cfr, noise_variance)?;
        let mut st = State::new(self, cfr, noise_variance);
        st.run();
        Ok(st.output())
    }

    /// Extracts the components of consecutive frames (`cfr` holds a multiple of `A × N`
    /// samples), in parallel over frames (rayon).
    pub fn extract_frames(
        &self,
        cfr: &[[f32; 2]],
        noise_variance: f64,
    ) -> Result<Vec<Vec<Mpc>>, MpcError> {
        let per_frame = self.antennas * self.subcarriers;
        if !cfr.len().is_multiple_of(per_frame) {
            return Err(self.size_error(cfr.len()));
        }
        cfr.par_chunks(per_frame)
            .enumerate()
            .map(|(frame, h)| {
                self.extract(h, noise_variance)
                    .map_err(|e| MpcError::Frame {
                        frame,
                        cause: Box::new(e),
                    })
            })
            .collect()
    }

    /// The CRLB variances `(distance, az, el)` of a single path with amplitude `alpha` from
    /// direction `u` (unit, body frame) in noise of variance `noise_variance`.
    pub fn crlb(&self, u: DVec3, alpha: [f64; 2], noise_variance: f64) -> (f64, f64, f64) {
        let a2 = alpha[0] * alpha[0] + alpha[1] * alpha[1];
        let (e1, e2) = tangent_basis(u);
        let q = self.q_matrix(e1, e2);
        let max_az = PI * PI / 3.0;
        let max_el = PI * PI / 12.0;
        let scale = noise_variance / (2.0 * a2);
        let m = DMat3::from_cols_array_2d(&q);
        let det = m.determinant();
        let tiny = 1e-12 * q[0][0] * q[1][1].max(q[2][2]).powi(2);
        if a2.is_nan() || a2 <= 0.0 || det.is_nan() || det.abs() <= tiny {
            // Angles not identifiable: delay from its own block (the Schur complement is
            // not available).
            return (scale / q[0][0], max_az, max_el);
        }
        let cov = m.inverse() * scale;
        let var_d = cov.x_axis.x;
        let ce = [[cov.y_axis.y, cov.z_axis.y], [cov.y_axis.z, cov.z_axis.z]];
        let quad = |g: DVec3| {
            let j = [g.dot(e1), g.dot(e2)];
            j[0] * (ce[0][0] * j[0] + ce[0][1] * j[1]) + j[1] * (ce[1][0] * j[0] + ce[1][1] * j[1])
        };
        let h2 = u.x * u.x + u.z * u.z;
        let var_az = if h2 > 1e-12 {
            quad(DVec3::new(u.z, 0.0, -u.x) / h2).min(max_az)
        } else {
            max_az
        };
        let var_el = if h2 > 1e-12 {
            quad(DVec3::new(0.0, -1.0 / h2.sqrt(), 0.0)).min(max_el)
        } else {
            max_el
        };
        (var_d, var_az, var_el)
    }

    fn size_error(&self, got: usize) -> MpcError {
        MpcError::Size {
            got,
            antennas: self.antennas,
            subcarriers: self.subcarriers,
            per_frame: self.antennas * self.subcarriers,
        }
    }

    fn check(&self, cfr: &[[f32; 2]], noise_variance: f64) -> Result<(), MpcError> {
        if !(noise_variance.is_finite() && noise_variance > 0.0) {
            return Err(MpcError::NoiseVariance(noise_variance));
        }
        if let Some(i) = cfr
            .iter()
            .position(|v| !(v[0].is_finite() && v[1].is_finite()))
        {
            return Err(MpcError::NonFinite {
                antenna: i / self.subcarriers,
                subcarrier: i % self.subcarriers,
                value: cfr[i],
            });
        }
        Ok(())
    }

    /// The per-antenna delays and kernel phasors of `(d, u)`.
    fn steering(&self, d: f64, u: DVec3) -> Steering {
        let q: Vec<f64> = self
            .array
            .positions_body
            .iter()
            .map(|r| (d - u.dot(*r)) / self.c)
            .collect();
        let n = self.subcarriers as f64;
        let ph = q
            .iter()
            .map(|&x| {
                [
                    cis_cycles(self.fbar * x),
                    cis_cycles(0.5 * n * self.df * x),
                    cis_cycles(0.5 * self.df * x),
                ]
            })
            .collect();
        Steering { q, ph }
    }

    /// `s_iᴴ s_j = Σ_a K(q_ia − q_ja)` with `K(x) = Σ_n exp(j 2π f_n x) = exp(j 2π f̄ x)
    /// sin(π N Δ x) / sin(π Δ x)`, the three exponentials of `x` from products of the
    /// phasors of `i` and `j`.
    fn inner(&self, si: &Steering, sj: &Steering) -> C64 {
        let n = self.subcarriers as f64;
        let mut sum = C64::new(0.0, 0.0);
        for (a, b) in si.ph.iter().zip(&sj.ph) {
            let phase = a[0] * b[0].conj();
            let big = a[1] * b[1].conj();
            let small = a[2] * b[2].conj();
            let dir = if small.im.abs() > 1e-9 {
                big.im / small.im
            } else {
                // The limit (l'Hôpital) at sin(π Δ x) = 0.
                n * big.re / small.re
            };
            sum += phase * dir;
        }
        sum
    }

    /// `Σ_{a,n} (φ_i − φ̄_i)(φ_k − φ̄_k)` for θ = (d, ε1, ε2) (see the module doc).
    fn q_matrix(&self, e1: DVec3, e2: DVec3) -> [[f64; 3]; 3] {
        let a_n = self.antennas as f64;
        let h: Vec<[f64; 3]> = self
            .array
            .positions_body
            .iter()
            .map(|r| [-1.0, e1.dot(*r), e2.dot(*r)])
            .collect();
        let mut mean = [0.0; 3];
        for v in &h {
            for i in 0..3 {
                mean[i] += v[i] / a_n;
            }
        }
        let n = self.subcarriers as f64;
        let k = (TAU / self.c).powi(2);
        let mut q = [[0.0; 3]; 3];
        for v in &h {
            for i in 0..3 {
                for j in 0..3 {
                    q[i][j] += k
                        * (n * self.fbar * self.fbar * (v[i] - mean[i]) * (v[j] - mean[j])
                            + self.d2 * v[i] * v[j]);
                }
            }
        }
        q
    }

    /// `sᴴ r` and the phase-derivative correlations `W_i = Σ φ_i conj(s) r` at `(d, u)`.
    fn evaluate(
        &self,
        ph: &mut Phasors,
        (re, im): (&[f64], &[f64]),
        d: f64,
        u: DVec3,
        e1: DVec3,
        e2: DVec3,
    ) -> (C64, [C64; 3]) {
        let n = self.subcarriers;
        let mut z = C64::new(0.0, 0.0);
        let mut w = [C64::new(0.0, 0.0); 3];
        let k = TAU / self.c;
        for (a, r) in self.array.positions_body.iter().enumerate() {
            let q = (d - u.dot(*r)) / self.c;
            let (y, yn) = ph.correlate(
                &re[a * n..(a + 1) * n],
                &im[a * n..(a + 1) * n],
                self.f0,
                self.df,
                q,
            );
            // Σ_n f_n conj(s) r.
            let yf = self.f0 * y + self.df * yn;
            z += y;
            w[0] -= k * yf;
            w[1] += k * e1.dot(*r) * yf;
            w[2] += k * e2.dot(*r) * yf;
        }
        (z, w)
    }

    /// `r += coef · s(q)`.
    fn accumulate(&self, re: &mut [f64], im: &mut [f64], q: &[f64], coef: C64) {
        let n = self.subcarriers;
        for (a, &qa) in q.iter().enumerate() {
            accumulate_row(
                &mut re[a * n..(a + 1) * n],
                &mut im[a * n..(a + 1) * n],
                self.f0,
                self.df,
                qa,
                coef,
            );
        }
    }

    /// `S_i = Σ_{a,n} φ_i` for θ = (d, ε1, ε2).
    fn phase_sums(&self, e1: DVec3, e2: DVec3) -> [f64; 3] {
        let k = TAU / self.c * self.fbar * self.subcarriers as f64;
        let mut out = [0.0; 3];
        for r in &self.array.positions_body {
            out[0] -= k;
            out[1] += k * e1.dot(*r);
            out[2] += k * e2.dot(*r);
        }
        out
    }

    /// The damped Gauss–Newton step from `sᴴ r = z` and the correlations `w`, and its squared
    /// length in CRLB standard deviations `2 δᵀ M δ / σ²`.
    fn gn_step(
        &self,
        z: C64,
        w: [C64; 3],
        e1: DVec3,
        e2: DVec3,
        lambda: f64,
        sigma2: f64,
    ) -> Option<([f64; 3], f64)> {
        let alpha = z / self.s0;
        let a2 = alpha.norm_sqr();
        if a2.is_nan() || a2 <= 0.0 {
            return None;
        }
        // g_i = Re(−j conj(α) W_i).
        let g = w.map(|wi| (C64::new(0.0, -1.0) * alpha.conj() * wi).re);
        let q = self.q_matrix(e1, e2);
        let mut m = [[0.0; 3]; 3];
        let dmax = (0..3).map(|i| q[i][i]).fold(0.0, f64::max);
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] = a2 * q[i][j];
            }
            m[i][i] += a2 * lambda * (q[i][i] + 1e-9 * dmax);
        }
        let step = solve3(&m, g)?;
        let mut quad = 0.0;
        for i in 0..3 {
            for j in 0..3 {
                quad += step[i] * a2 * q[i][j] * step[j];
            }
        }
        Some((step, 2.0 * quad / sigma2))
    }

    /// Levenberg–Marquardt on the concentrated likelihood `|s(θ)ᴴ r|² / S0` from `(d, u)`.
    fn refine(
        &self,
        ph: &mut Phasors,
        r: (&[f64], &[f64]),
        d: f64,
        u: DVec3,
        sigma2: f64,
    ) -> Refined {
        let u = u.normalize();
        let (e1, e2) = tangent_basis(u);
        let start = self.evaluate(ph, r, d, u, e1, e2);
        self.refine_from(ph, r, d, u, start, sigma2)
    }

    /// [`Self::refine`] given the evaluation `(z, w)` at the start `(d, u)` (`u` unit).
    fn refine_from(
        &self,
        ph: &mut Phasors,
        r: (&[f64], &[f64]),
        d: f64,
        u: DVec3,
        start: (C64, [C64; 3]),
        sigma2: f64,
    ) -> Refined {
        let (mut d, mut u) = (d, u);
        let (mut e1, mut e2) = tangent_basis(u);
        let (mut z, mut w) = start;
        let mut lambda = 1e-3;
        let mut evals = 1;
        while evals < self.params.max_iterations {
            let Some((step, quad)) = self.gn_step(z, w, e1, e2, lambda, sigma2) else {
                break;
            };
            if quad < STEP_TOLERANCE {
                break;
            }
            let nd = d + step[0];
            let nu = (u + step[1] * e1 + step[2] * e2).normalize();
            let (ne1, ne2) = tangent_basis(nu);
            let (nz, nw) = self.evaluate(ph, r, nd, nu, ne1, ne2);
            evals += 1;
            if nz.norm_sqr() > z.norm_sqr() {
                (d, u, e1, e2, z, w) = (nd, nu, ne1, ne2, nz, nw);
                lambda = (lambda * 0.1).max(1e-9);
            } else {
                lambda *= 10.0;
                if lambda > 1e6 {
                    break;
                }
            }
        }
        Refined { d, u, z }
    }
}

/// The working state of one extraction.
struct State<'a> {
    ex: &'a Extractor,
    sigma2: f64,
    re: Vec<f64>,
    im: Vec<f64>,
    comps: Vec<Comp>,
    /// Gram matrix `s_iᴴ s_j`, rows.
    gram: Vec<Vec<C64>>,
    buf: Vec<C64>,
    scratch: Vec<C64>,
    power: Vec<f64>,
    ph: Phasors,
}

impl<'a> State<'a> {
    fn new(ex: &'a Extractor, cfr: &[[f32; 2]], sigma2: f64) -> Self {
        Self {
            ex,
            sigma2,
            re: cfr.iter().map(|v| f64::from(v[0])).collect(),
            im: cfr.iter().map(|v| f64::from(v[1])).collect(),
            comps: Vec::new(),
            gram: Vec::new(),
            buf: vec![C64::new(0.0, 0.0); ex.antennas * ex.fft_len],
            scratch: vec![C64::new(0.0, 0.0); ex.scratch_len],
            power: vec![0.0; ex.bins.len()],
            ph: Phasors::new(),
        }
    }

    /// The best coarse (distance, direction) on the residual, and at the same delay the best
    /// direction more than [`ALTERNATIVE_ANGLE`] away when its score is at least
    /// [`ALTERNATIVE_SCORE`] times the best (a near-ambiguous direction of the array).
    fn coarse(&mut self) -> Vec<(f64, DVec3)> {
        let ex = self.ex;
        let (a_n, n, l) = (ex.antennas, ex.subcarriers, ex.fft_len);
        for a in 0..a_n {
            let row = &mut self.buf[a * l..(a + 1) * l];
            for i in 0..n {
                row[i] = C64::new(self.re[a * n + i], self.im[a * n + i]);
            }
            for v in &mut row[n..] {
                *v = C64::new(0.0, 0.0);
            }
        }
        ex.fft
            .process_with_scratch(&mut self.buf, &mut self.scratch);
        for (p, &k) in self.power.iter_mut().zip(&ex.bins) {
            *p = (0..a_n).map(|a| self.buf[a * l + k].norm_sqr()).sum();
        }
        let pw = &self.power;
        let nb = pw.len();
        let mut peaks: Vec<usize> = (0..nb)
            .filter(|&j| {
                let left = if j > 0 { pw[j - 1] } else { f64::NEG_INFINITY };
                let right = if j + 1 < nb {
                    pw[j + 1]
                } else {
                    f64::NEG_INFINITY
                };
                pw[j] >= left && pw[j] > right
            })
            .collect();
        peaks.sort_by(|&a, &b| pw[b].total_cmp(&pw[a]));
        peaks.truncate(ex.params.delay_candidates);
        if peaks.is_empty() {
            return Vec::new();
        }
        let (mut best_score, mut best_d, mut best_g) = (f64::NEG_INFINITY, 0.0, 0);
        let mut x = vec![C64::new(0.0, 0.0); a_n];
        let mut scores = vec![0.0; ex.grid.len()];
        let mut best_scores = vec![0.0; ex.grid.len()];
        for &j in &peaks {
            let k = ex.bins[j];
            for a in 0..a_n {
                x[a] = self.buf[a * l + k];
            }
            let (mut gbest, mut sbest) = (0, f64::NEG_INFINITY);
            for ((g, steer), sc) in ex.grid_steer.chunks_exact(a_n).enumerate().zip(&mut scores) {
                *sc = x
                    .iter()
                    .zip(steer)
                    .map(|(x, b)| x * b)
                    .sum::<C64>()
                    .norm_sqr();
                if *sc > sbest {
                    (gbest, sbest) = (g, *sc);
                }
            }
            let mut dj = 0.0;
            if j > 0 && j + 1 < nb {
                let (pl, pc, pr) = (pw[j - 1], pw[j], pw[j + 1]);
                let den = pl - 2.0 * pc + pr;
                if den < 0.0 {
                    dj = (0.5 * (pl - pr) / den).clamp(-0.5, 0.5);
                }
            }
            if sbest > best_score {
                (best_score, best_d, best_g) =
                    (sbest, ex.bin_distance[j] + dj * ex.bin_step, gbest);
                std::mem::swap(&mut scores, &mut best_scores);
            }
        }
        let u = ex.grid[best_g];
        let mut out = vec![(best_d, u)];
        let cos_min = ALTERNATIVE_ANGLE.cos();
        let alt = ex
            .grid
            .iter()
            .zip(&best_scores)
            .filter(|(v, _)| v.dot(u) < cos_min)
            .max_by(|a, b| a.1.total_cmp(b.1));
        if let Some((v, &sc)) = alt
            && sc >= ALTERNATIVE_SCORE * best_score
        {
            out.push((best_d, *v));
        }
        out
    }

    fn gram_entry(&self, i: usize, j: usize) -> C64 {
        self.ex.inner(&self.comps[i].st, &self.comps[j].st)
    }

    /// Recomputes row and column `k` of the Gram matrix.
    fn set_gram_row(&mut self, k: usize) {
        for j in 0..self.comps.len() {
            let g = if j == k {
                C64::new(self.ex.s0, 0.0)
            } else {
                self.gram_entry(k, j)
            };
            self.gram[k][j] = g;
            self.gram[j][k] = g.conj();
        }
    }

    /// Joint least-squares amplitudes `G α = Sᴴ H`.
    fn solve_amplitudes(&mut self) {
        let k = self.comps.len();
        let g: Vec<C64> = self.gram.iter().flatten().copied().collect();
        let b: Vec<C64> = self.comps.iter().map(|c| c.proj).collect();
        if let Some(x) = solve_hermitian(&g, k, &b) {
            for (c, a) in self.comps.iter_mut().zip(x) {
                c.alpha = a;
            }
        }
    }

    /// Brings the residual up to date with the joint amplitudes (changes whose energy is below
    /// `tol σ²` are deferred).
    fn sync(&mut self, tol: f64) {
        let ex = self.ex;
        for c in &mut self.comps {
            let delta = c.alpha - c.alpha_res;
            if delta.norm_sqr() * ex.s0 > tol * self.sigma2 {
                ex.accumulate(&mut self.re, &mut self.im, &c.st.q, -delta);
                c.alpha_res = c.alpha;
            }
        }
    }

    /// `s_kᴴ H` from `z = s_kᴴ (H − Σ_{j≠k} α_res_j s_j)`.
    fn projection(&self, k: usize, z: C64) -> C64 {
        z + self
            .comps
            .iter()
            .enumerate()
            .filter(|&(j, _)| j != k)
            .map(|(j, c)| c.alpha_res * self.gram[k][j])
            .sum::<C64>()
    }

    /// SAGE step: refines component `k` on the residual plus its own contribution.
    fn refine_component(&mut self, k: usize) {
        let ex = self.ex;
        let c = &mut self.comps[k];
        // At θ_k the own contribution α s_k adds α S0 to sᴴ r and α S_i to W_i: evaluate on
        // the residual, and put the component back into it only when it is going to move.
        let (e1, e2) = tangent_basis(c.u);
        let (zr, wr) = ex.evaluate(&mut self.ph, (&self.re, &self.im), c.d, c.u, e1, e2);
        let sums = ex.phase_sums(e1, e2);
        let z = zr + c.alpha_res * ex.s0;
        let w = [0, 1, 2].map(|i| wr[i] + c.alpha_res * sums[i]);
        match ex.gn_step(z, w, e1, e2, 1e-3, self.sigma2) {
            Some((_, quad)) if quad >= STEP_TOLERANCE => {}
            _ => return,
        }
        ex.accumulate(&mut self.re, &mut self.im, &c.st.q, c.alpha_res);
        c.alpha_res = C64::new(0.0, 0.0);
        let r = ex.refine_from(
            &mut self.ph,
            (&self.re, &self.im),
            c.d,
            c.u,
            (z, w),
            self.sigma2,
        );
        c.d = r.d;
        c.u = r.u;
        c.st = ex.steering(r.d, r.u);
        c.alpha = r.z / ex.s0;
        c.alpha_res = c.alpha;
        ex.accumulate(&mut self.re, &mut self.im, &c.st.q, -c.alpha_res);
        self.set_gram_row(k);
        self.comps[k].proj = self.projection(k, r.z);
    }

    fn push(&mut self, r: &Refined, st: Steering) {
        self.comps.push(Comp {
            d: r.d,
            u: r.u,
            st,
            alpha: C64::new(0.0, 0.0),
            alpha_res: C64::new(0.0, 0.0),
            proj: C64::new(0.0, 0.0),
        });
        for row in &mut self.gram {
            row.push(C64::new(0.0, 0.0));
        }
        self.gram.push(vec![C64::new(0.0, 0.0); self.comps.len()]);
        let k = self.comps.len() - 1;
        self.set_gram_row(k);
        self.comps[k].proj = self.projection(k, r.z);
    }

    fn remove(&mut self, k: usize) {
        let c = self.comps.remove(k);
        self.ex
            .accumulate(&mut self.re, &mut self.im, &c.st.q, c.alpha_res);
        self.gram.remove(k);
        for row in &mut self.gram {
            row.remove(k);
        }
    }

    fn correlation(&self, i: usize, j: usize) -> f64 {
        self.gram[i][j].norm() / self.ex.s0
    }

    fn run(&mut self) {
        let ex = self.ex;
        let p = &ex.params;
        let mut stalls = 0;
        while self.comps.len() < p.max_components {
            let Some(r) = self
                .coarse()
                .into_iter()
                .map(|(d0, u0)| ex.refine(&mut self.ph, (&self.re, &self.im), d0, u0, self.sigma2))
                .max_by(|a, b| a.z.norm_sqr().total_cmp(&b.z.norm_sqr()))
            else {
                break;
            };
            let t = r.z.norm_sqr() / (ex.s0 * self.sigma2);
            if t.is_nan() || t < ex.threshold {
                break;
            }
            let st = ex.steering(r.d, r.u);
            let dup = (0..self.comps.len())
                .find(|&k| ex.inner(&st, &self.comps[k].st).norm() / ex.s0 > DUPLICATE_CORRELATION);
            if let Some(k) = dup {
                stalls += 1;
                self.refine_component(k);
                self.solve_amplitudes();
                self.sync(SYNC_TOLERANCE);
                if stalls >= MAX_STALLS {
                    break;
                }
                continue;
            }
            self.push(&r, st);
            let m = self.comps.len() - 1;
            self.solve_amplitudes();
            self.sync(SYNC_TOLERANCE);
            let near: Vec<usize> = (0..m)
                .filter(|&k| self.correlation(k, m) > p.neighbour_correlation)
                .collect();
            if !near.is_empty() {
                for &k in &near {
                    self.refine_component(k);
                }
                self.refine_component(m);
                self.solve_amplitudes();
                self.sync(SYNC_TOLERANCE);
            }
        }
        for _ in 0..p.refine_sweeps {
            let mut order: Vec<usize> = (0..self.comps.len()).collect();
            order.sort_by(|&a, &b| {
                self.comps[b]
                    .alpha
                    .norm_sqr()
                    .total_cmp(&self.comps[a].alpha.norm_sqr())
            });
            for k in order {
                self.refine_component(k);
            }
            self.solve_amplitudes();
            self.sync(SYNC_TOLERANCE);
        }
        self.prune();
        self.solve_amplitudes();
        self.sync(0.0);
    }

    /// Drops duplicates (the weaker of two components with correlation above 0.9) and
    /// components whose joint amplitude is not significant.
    fn prune(&mut self) {
        let ex = self.ex;
        loop {
            let k = self.comps.len();
            let mut drop = None;
            'outer: for i in 0..k {
                for j in i + 1..k {
                    if self.correlation(i, j) > DUPLICATE_CORRELATION {
                        let weaker =
                            if self.comps[i].alpha.norm_sqr() < self.comps[j].alpha.norm_sqr() {
                                i
                            } else {
                                j
                            };
                        drop = Some(weaker);
                        break 'outer;
                    }
                }
            }
            let Some(w) = drop else { break };
            self.remove(w);
            self.solve_amplitudes();
        }
        // Significance of each joint amplitude: |α_k|² / (σ² [G⁻¹]_kk).
        let k = self.comps.len();
        if k == 0 {
            return;
        }
        let g: Vec<C64> = self.gram.iter().flatten().copied().collect();
        let mut weak = Vec::new();
        for i in 0..k {
            let mut e = vec![C64::new(0.0, 0.0); k];
            e[i] = C64::new(1.0, 0.0);
            let Some(col) = solve_hermitian(&g, k, &e) else {
                return;
            };
            let t = self.comps[i].alpha.norm_sqr() / (self.sigma2 * col[i].re.max(1e-300));
            if t < ex.threshold {
                weak.push(i);
            }
        }
        for &i in weak.iter().rev() {
            self.remove(i);
        }
    }

    fn output(&self) -> Vec<Mpc> {
        let ex = self.ex;
        let mut out: Vec<Mpc> = self
            .comps
            .iter()
            .filter(|c| c.d >= 0.0 && c.d <= ex.params.max_distance)
            .map(|c| {
                let alpha = [c.alpha.re, c.alpha.im];
                let (var_distance, var_az, var_el) = ex.crlb(c.u, alpha, self.sigma2);
                let (az, el) = aoa_of(c.u);
                Mpc {
                    distance: c.d,
                    az,
                    el,
                    amplitude: alpha,
                    var_distance,
                    var_az,
                    var_el,
                    snr: c.alpha.norm_sqr() * ex.s0 / self.sigma2,
                }
            })
            .collect();
        out.sort_by(|a, b| a.distance.total_cmp(&b.distance));
        out
    }
}

/// Extracts the components of one frame (builds an [`Extractor`]; build one yourself to reuse
/// it over frames).
pub fn extract(
    cfr: &[[f32; 2]],
    array: &ArrayModel,
    noise_variance: f64,
    params: &MpcParams,
) -> Result<Vec<Mpc>, MpcError> {
    Extractor::new(array, params)?.extract(cfr, noise_variance)
}

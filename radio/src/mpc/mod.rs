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
//! [`aoa_of`](crate::measurement::aoa_of) /
//! [`aoa_direction`](crate::measurement::aoa_direction).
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
//!
//! # Code
//!
//! `array` (the array model), `params`, `component` (the output), `error`; `extractor` (set-up
//! and entry points), `threshold` (step 4's threshold), `crlb` (the variances and the matrix
//! `Q`); `phasor` and `steering` (the steering numerics and model), `sphere` (tangent bases,
//! the direction grid), `solve` (the small linear solves); `state` (the successive-cancellation
//! loop, steps 1–6) with `coarse` (steps 1–2) and `refine` (step 3); `known` (tests of paths
//! known in advance).

mod array;
mod coarse;
mod component;
mod crlb;
mod error;
mod extractor;
mod known;
mod params;
mod phasor;
mod refine;
mod solve;
mod sphere;
mod state;
mod steering;
mod threshold;

pub use array::ArrayModel;
pub use component::Mpc;
pub use error::MpcError;
pub use extractor::Extractor;
pub use known::{KnownPath, PathTest};
pub use params::MpcParams;

type C64 = rustfft::num_complex::Complex64;

/// Steering correlation above which two components count as the same one.
const DUPLICATE_CORRELATION: f64 = 0.9;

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

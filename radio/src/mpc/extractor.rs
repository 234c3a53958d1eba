//! The extractor: everything that depends only on the array and the parameters (FFT plan, search
//! window, direction grid and its steering table, threshold), built once per sequence, and its
//! entry points for one frame and for a batch of frames (in parallel over frames).

use super::phasor::cis_cycles;
use super::sphere::fibonacci_sphere;
use super::state::State;
use super::{ArrayModel, C64, Mpc, MpcError, MpcParams};
use glam::DVec3;
use rayon::prelude::*;
use rustfft::{Fft, FftPlanner};
use std::sync::Arc;

/// The extractor for one array model and parameter set (see the module doc).
pub struct Extractor {
    pub(super) array: ArrayModel,
    pub(super) params: MpcParams,
    pub(super) antennas: usize,
    pub(super) subcarriers: usize,
    pub(super) f0: f64,
    pub(super) df: f64,
    pub(super) fbar: f64,
    /// `Σ_n (f_n − f̄)²`.
    pub(super) d2: f64,
    pub(super) c: f64,
    pub(super) s0: f64,
    pub(super) fft: Arc<dyn Fft<f64>>,
    pub(super) fft_len: usize,
    pub(super) scratch_len: usize,
    /// Searched IDFT bins, in order of distance, and their (signed) distances.
    pub(super) bins: Vec<usize>,
    pub(super) bin_distance: Vec<f64>,
    pub(super) bin_step: f64,
    /// Direction grid and its steering table `exp(−j 2π f̄ u_g · r_a / c)` (g major).
    pub(super) grid: Vec<DVec3>,
    pub(super) grid_steer: Vec<C64>,
    /// Lipschitz–Killing curvatures `L_0..L_3` of the search domain in the field's metric.
    pub(super) curvatures: [f64; 4],
    pub(super) threshold: f64,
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

impl Extractor {
    /// Checks `array` and `params` and prepares the FFT plan and the direction grid.
    pub fn new(array: &ArrayModel, params: &MpcParams) -> Result<Self, MpcError> {
        let (f0, df) = check_array(array)?;
        params.check()?;
        let p = params;
        let (a_n, n) = (array.num_antennas(), array.num_subcarriers());
        let c = array.speed_of_light;
        let f = &array.frequencies;
        let fbar = f0 + (n - 1) as f64 * df / 2.0;
        let d2: f64 = f.iter().map(|v| (v - fbar) * (v - fbar)).sum();
        let fft_len = n * p.padding;
        let fft = FftPlanner::new().plan_fft_inverse(fft_len);
        let scratch_len = fft.get_inplace_scratch_len();
        let search = SearchWindow::new(c, n, df, fft_len, p.max_distance);
        let grid = fibonacci_sphere(p.direction_grid);
        let grid_steer = grid_steering(&grid, &array.positions_body, fbar, c);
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
            bins: search.bins,
            bin_distance: search.bin_distance,
            bin_step: search.bin_step,
            grid,
            grid_steer,
            curvatures: [0.0; 4],
            threshold: 0.0,
        }
        .with_threshold(search.window))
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

    pub(super) fn size_error(&self, got: usize) -> MpcError {
        MpcError::Size {
            got,
            antennas: self.antennas,
            subcarriers: self.subcarriers,
            per_frame: self.antennas * self.subcarriers,
        }
    }

    pub(super) fn check(&self, cfr: &[[f32; 2]], noise_variance: f64) -> Result<(), MpcError> {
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
}

/// Checks the array model (antennas, speed of light, uniformly spaced increasing positive
/// subcarriers) and returns the first subcarrier `f_0` and the spacing `Δ`.
fn check_array(array: &ArrayModel) -> Result<(f64, f64), MpcError> {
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
    Ok((f0, df))
}

/// The searched IDFT bins: the window `[−g, max_distance + g]` (`g = 2 c / B` a guard band), or
/// the whole unambiguous range `c / Δ` when that is shorter.
struct SearchWindow {
    /// Bin indices, in order of distance.
    bins: Vec<usize>,
    /// Their (signed) distances, metres.
    bin_distance: Vec<f64>,
    /// Distance between bins `c / (L Δ)`, metres.
    bin_step: f64,
    /// Length of the window, metres.
    window: f64,
}

impl SearchWindow {
    /// The window of `n` subcarriers `df` apart, transformed over `fft_len` points.
    fn new(c: f64, n: usize, df: f64, fft_len: usize, max_distance: f64) -> Self {
        // Search window [−g, max_distance + g] on the bins (distance c k / (L Δ)).
        let bandwidth = n as f64 * df;
        let unambiguous = c / df;
        let guard = 2.0 * c / bandwidth;
        let bin_step = c / (fft_len as f64 * df);
        let (lo, hi) = (-guard, max_distance + guard);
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
        Self {
            bins,
            bin_distance,
            bin_step,
            window,
        }
    }
}

/// The narrowband steering table `exp(−j 2π f̄ u_g · r_a / c)` of the direction grid (grid
/// direction major, antenna minor).
fn grid_steering(grid: &[DVec3], positions_body: &[DVec3], fbar: f64, c: f64) -> Vec<C64> {
    let mut grid_steer = Vec::with_capacity(grid.len() * positions_body.len());
    for u in grid {
        for r in positions_body {
            grid_steer.push(cis_cycles(-fbar * u.dot(*r) / c));
        }
    }
    grid_steer
}

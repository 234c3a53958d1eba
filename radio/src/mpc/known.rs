//! Tests of paths known in advance (map-aided detection).
//!
//! Where a map predicts which paths a frame should hold (a virtual anchor mirrored from a
//! wall, seen from a known agent pose), the question per path is not "where is the next
//! component?" (the search of [`Extractor::extract`], whose threshold pays for searching the
//! whole delay × sphere domain) but "is there energy at this one `θ`?". The predicted paths
//! and any other components of the frame are fitted jointly by least squares,
//! `α = G⁻¹ Sᴴ H` (`G` the Gram matrix of their steering vectors, closed form through the
//! Dirichlet kernel), and each gets the statistic of its joint amplitude,
//! `T_k = |α_k|² / (σ² [G⁻¹]_kk)`, exponential with mean 1 under noise alone at a fixed `θ_k`.
//! Two paths closer than a resolution cell (`c / B` in delay at similar angles) are fitted as
//! two columns, so a weak second-order path beside a strong first-order one is tested for
//! what it adds, where the search merges the two into one biased component.
//!
//! The frame's other components (those the search extracted that no predicted path explains)
//! enter as further columns, so that their energy does not leak into a prediction near them;
//! one whose steering correlation with a predicted path exceeds [`EXPLAINED_CORRELATION`] is
//! that path and is left out.
//!
//! Columns whose steering correlation with an earlier column exceeds
//! [`DUPLICATE_CORRELATION`] cannot be told apart: such a path is reported unresolved
//! (statistic 0), and the earlier one keeps the energy.

use super::phasor::Phasors;
use super::solve::solve_hermitian;
use super::{C64, DUPLICATE_CORRELATION, Extractor, MpcError};
use glam::DVec3;

/// Steering correlation `|s_iᴴ s_j| / ‖s‖²` above which another component is taken to be the
/// predicted path itself (about a third of a resolution cell in delay at the same angle).
pub const EXPLAINED_CORRELATION: f64 = 0.5;

/// A path given by its distance (c·τ, metres) and the unit direction it arrives from, in the
/// body frame (the convention of [`crate::measurement`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KnownPath {
    /// c·τ, metres.
    pub distance: f64,
    /// Direction towards the source, body frame (normalised here).
    pub direction: DVec3,
}

/// The joint least-squares test of one [`KnownPath`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathTest {
    /// Joint amplitude α (re, im); 0 where unresolved.
    pub amplitude: [f64; 2],
    /// `|α|² / (σ² [G⁻¹]_kk)`: exponential with mean 1 under noise alone; 0 where unresolved.
    pub statistic: f64,
    /// False where the path's steering vector is too close to an earlier path's to be fitted.
    pub resolved: bool,
}

impl Extractor {
    /// Fits `paths` jointly to one frame's CFR (`A × N` samples, antenna-major) and tests each
    /// (see the module doc), beside the frame's `others` (e.g. its extracted components, as
    /// [`KnownPath`]s), which are fitted but not tested. Paths with a non-finite distance or a
    /// zero direction are refused.
    pub fn test_paths(
        &self,
        cfr: &[[f32; 2]],
        noise_variance: f64,
        paths: &[KnownPath],
        others: &[KnownPath],
    ) -> Result<Vec<PathTest>, MpcError> {
        let (a_n, n) = (self.antennas, self.subcarriers);
        if cfr.len() != a_n * n {
            return Err(self.size_error(cfr.len()));
        }
        self.check(cfr, noise_variance)?;
        if let Some(p) = paths.iter().find(|p| {
            !(p.distance.is_finite() && p.direction.is_finite()) || p.direction.length() < 1e-12
        }) {
            return Err(MpcError::Array(format!(
                "known path with distance {} and direction {:?} is not finite",
                p.distance, p.direction
            )));
        }
        let re: Vec<f64> = cfr.iter().map(|v| f64::from(v[0])).collect();
        let im: Vec<f64> = cfr.iter().map(|v| f64::from(v[1])).collect();
        let steer: Vec<_> = paths
            .iter()
            .chain(others)
            .map(|p| self.steering(p.distance, p.direction.normalize()))
            .collect();
        let corr = |i: usize, j: usize| self.inner(&steer[i], &steer[j]).norm() / self.s0;
        // Columns: every path not (nearly) a duplicate of an earlier kept one, then every other
        // component that no kept path explains.
        let mut kept: Vec<usize> = Vec::new();
        for i in 0..paths.len() {
            if !kept.iter().any(|&j| corr(i, j) > DUPLICATE_CORRELATION) {
                kept.push(i);
            }
        }
        let tested = kept.len();
        for i in paths.len()..steer.len() {
            let explained = kept[..tested]
                .iter()
                .any(|&j| corr(i, j) > EXPLAINED_CORRELATION);
            if !explained
                && !kept[tested..]
                    .iter()
                    .any(|&j| corr(i, j) > DUPLICATE_CORRELATION)
            {
                kept.push(i);
            }
        }
        let k = kept.len();
        let mut out = vec![
            PathTest {
                amplitude: [0.0; 2],
                statistic: 0.0,
                resolved: false,
            };
            paths.len()
        ];
        if k == 0 {
            return Ok(out);
        }
        let mut ph = Phasors::new();
        let y: Vec<C64> = kept
            .iter()
            .map(|&i| {
                (0..a_n)
                    .map(|a| {
                        let rows = a * n..(a + 1) * n;
                        ph.correlate(
                            &re[rows.clone()],
                            &im[rows],
                            self.f0,
                            self.df,
                            steer[i].q[a],
                        )
                        .0
                    })
                    .sum()
            })
            .collect();
        let mut g = vec![C64::new(0.0, 0.0); k * k];
        for (r, &i) in kept.iter().enumerate() {
            g[r * k + r] = C64::new(self.s0, 0.0);
            for (c, &j) in kept.iter().enumerate().skip(r + 1) {
                let v = self.inner(&steer[i], &steer[j]);
                g[r * k + c] = v;
                g[c * k + r] = v.conj();
            }
        }
        let Some(alpha) = solve_hermitian(&g, k, &y) else {
            return Ok(out);
        };
        for (r, &i) in kept.iter().enumerate().take(tested) {
            let mut e = vec![C64::new(0.0, 0.0); k];
            e[r] = C64::new(1.0, 0.0);
            let Some(col) = solve_hermitian(&g, k, &e) else {
                continue;
            };
            let ginv = col[r].re.max(1e-300);
            out[i] = PathTest {
                amplitude: [alpha[r].re, alpha[r].im],
                statistic: alpha[r].norm_sqr() / (noise_variance * ginv),
                resolved: true,
            };
        }
        Ok(out)
    }
}

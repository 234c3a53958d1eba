//! The wideband steering model: a path's per-antenna delays and kernel phasors, inner products
//! of steering vectors in closed form (Dirichlet kernel), the correlation of a steering vector
//! and its phase derivatives with the residual, and the addition of a scaled steering vector to
//! the residual.

use super::phasor::{Phasors, accumulate_row, cis_cycles};
use super::{C64, Extractor};
use glam::DVec3;
use std::f64::consts::TAU;

/// A steering vector in the form the kernels need.
#[derive(Debug, Clone)]
pub(super) struct Steering {
    /// `q_a = (d − u · r_a) / c` per antenna.
    pub(super) q: Vec<f64>,
    /// `exp(j 2π x q_a)` for `x` = f̄, N Δ / 2, Δ / 2, per antenna.
    pub(super) ph: Vec<[C64; 3]>,
}

impl Extractor {
    /// The per-antenna delays and kernel phasors of `(d, u)`.
    pub(super) fn steering(&self, d: f64, u: DVec3) -> Steering {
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
    pub(super) fn inner(&self, si: &Steering, sj: &Steering) -> C64 {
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

    /// `sᴴ r` and the phase-derivative correlations `W_i = Σ φ_i conj(s) r` at `(d, u)`.
    pub(super) fn evaluate(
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
    pub(super) fn accumulate(&self, re: &mut [f64], im: &mut [f64], q: &[f64], coef: C64) {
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
    pub(super) fn phase_sums(&self, e1: DVec3, e2: DVec3) -> [f64; 3] {
        let k = TAU / self.c * self.fbar * self.subcarriers as f64;
        let mut out = [0.0; 3];
        for r in &self.array.positions_body {
            out[0] -= k;
            out[1] += k * e1.dot(*r);
            out[2] += k * e2.dot(*r);
        }
        out
    }
}

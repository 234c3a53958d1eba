//! Steering numerics: unit phasors `exp(j 2π x)` with the argument reduced to [−½, ½] cycles,
//! rows of phasors `p0 · stepⁿ` by interleaved recurrences (re-anchored every [`BLOCK`]
//! subcarriers), the correlation of a residual row with a steering row, and the addition of a
//! scaled steering row to a residual row.

use super::C64;
use std::f64::consts::TAU;

/// Subcarriers between exact phasor evaluations (the phasor is rotated in between).
const BLOCK: usize = 256;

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
pub(super) fn cis_cycles(x: f64) -> C64 {
    let (s, c) = (TAU * fractional(x)).sin_cos();
    C64::new(c, s)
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
pub(super) struct Phasors {
    re: Vec<f64>,
    im: Vec<f64>,
}

impl Phasors {
    pub(super) fn new() -> Self {
        Self {
            re: vec![0.0; BLOCK],
            im: vec![0.0; BLOCK],
        }
    }

    /// `(Σ_n conj(s_n) r_n, Σ_n n conj(s_n) r_n)` with `s_n = exp(−j 2π (f0 + n df) q)`.
    pub(super) fn correlate(
        &mut self,
        re: &[f64],
        im: &[f64],
        f0: f64,
        df: f64,
        q: f64,
    ) -> (C64, C64) {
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
pub(super) fn accumulate_row(re: &mut [f64], im: &mut [f64], f0: f64, df: f64, q: f64, coef: C64) {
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

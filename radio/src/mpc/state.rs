//! The successive-cancellation state of one extraction: the residual, the components found so
//! far with their Gram matrix and joint amplitudes, the search loop (coarse search, refinement,
//! detection, SAGE refinement of neighbours), the final sweeps, pruning and output.

use super::phasor::Phasors;
use super::refine::{Refined, STEP_TOLERANCE};
use super::solve::solve_hermitian;
use super::sphere::tangent_basis;
use super::steering::Steering;
use super::{C64, DUPLICATE_CORRELATION, Extractor, Mpc};
use crate::measurement::aoa_of;
use glam::DVec3;

/// How many times a candidate may converge onto an existing component before the search ends.
const MAX_STALLS: usize = 3;
/// Residual updates smaller than this fraction of σ² (total energy) are deferred.
const SYNC_TOLERANCE: f64 = 1e-2;

/// A component of the model during extraction.
#[derive(Debug, Clone)]
pub(super) struct Comp {
    pub(super) d: f64,
    pub(super) u: DVec3,
    /// Its steering vector.
    pub(super) st: Steering,
    /// Joint least-squares amplitude.
    pub(super) alpha: C64,
    /// The amplitude currently subtracted in the residual.
    pub(super) alpha_res: C64,
    /// `s_kᴴ H`.
    pub(super) proj: C64,
}

/// The working state of one extraction.
pub(super) struct State<'a> {
    pub(super) ex: &'a Extractor,
    pub(super) sigma2: f64,
    pub(super) re: Vec<f64>,
    pub(super) im: Vec<f64>,
    pub(super) comps: Vec<Comp>,
    /// Gram matrix `s_iᴴ s_j`, rows.
    pub(super) gram: Vec<Vec<C64>>,
    pub(super) buf: Vec<C64>,
    pub(super) scratch: Vec<C64>,
    pub(super) power: Vec<f64>,
    pub(super) ph: Phasors,
}

impl<'a> State<'a> {
    pub(super) fn new(ex: &'a Extractor, cfr: &[[f32; 2]], sigma2: f64) -> Self {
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

    pub(super) fn run(&mut self) {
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

    pub(super) fn output(&self) -> Vec<Mpc> {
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

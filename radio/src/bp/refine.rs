//! Least-squares refinement of the map and the trajectory over the filter's history (see
//! `BpParams::refine_iterations`).
//!
//! Belief propagation treats the agent's errors as independent from step to step, so a VA's
//! particle cloud counts them again at every step: it shrinks around wherever the early agent
//! error put it, and then pulls the agent along. The associations the filter makes are good
//! long before its VA estimates are, so the filter keeps, per step, the measurements it
//! associated with a PVA (marginal probability ≥ `refine_min_probability`), and after each step
//! solves the maximum a-posteriori problem over every agent state of the history (its prior, the
//! constant-velocity model or the odometry, and the associated measurements, Huber-weighted)
//! and the positions of the detected VAs, by Gauss–Newton on the normal equations. Those are an
//! arrow: a block-tridiagonal trajectory part bordered by the VA columns, solved by block
//! elimination along the trajectory and a dense Schur complement on the VAs. The result is
//! causal: the state of step t uses the measurements up to t only. The agent and VA particle
//! clouds are then shifted onto the solution, so that the next step's association and messages
//! start from it.

use glam::{DMat3, DVec3};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap, HashSet};

use super::wrap;

/// One measurement the filter associated with a PVA (or the PA itself).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(super) struct Obs {
    /// PA index.
    pub pa: usize,
    /// PVA id (0: the PA).
    pub id: u64,
    /// Measured (distance, az, el).
    pub z: [f64; 3],
    /// Variances, including the model floors.
    pub var: [f64; 3],
    /// Components used (1 or 3).
    pub n: usize,
    /// Marginal association probability.
    pub prob: f64,
}

/// What the refinement needs of one step.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(super) struct HistStep {
    pub dt: f64,
    /// Odometry displacement and its per-axis standard deviation.
    pub displacement: Option<(DVec3, f64)>,
    /// World-to-body rotation when the measurements carry angles.
    pub rt: Option<DMat3>,
    pub obs: Vec<Obs>,
}

/// The refinement's state: the prior, the steps so far, and the last solution.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub(super) struct History {
    /// Prior mean of the state before the first step (position, velocity).
    pub prior_mean: [f64; 6],
    /// Prior variance per axis of the position and of the velocity.
    pub prior_var: [f64; 2],
    pub steps: Vec<HistStep>,
    /// Solution per state (index 0: before the first step), [p, v].
    pub states: Vec<[f64; 6]>,
    /// Solution per VA id (ordered, so that a checkpoint's bytes do not depend on hashing).
    pub vas: BTreeMap<u64, DVec3>,
}

/// A VA variable of one solve: its id, the position the filter holds, and a weak prior.
pub(super) struct VaVar {
    pub id: u64,
    /// The PA whose VA it is.
    pub pa: usize,
    pub start: DVec3,
    /// Variance per axis of the weak prior about `start`.
    pub prior_var: f64,
}

/// Parameters of one solve.
pub(super) struct SolveParams {
    pub dim: usize,
    pub driving_noise_std: f64,
    pub iterations: usize,
    /// States older than this many steps are held at their last solution (0: none).
    pub window: usize,
    /// Huber threshold on the whitened residual norm of a measurement.
    pub huber: f64,
    /// Measurements further than this (whitened) are left out of the iteration.
    pub gate: f64,
    /// A stored measurement of a VA moves to another VA of its PA when the other explains it
    /// better by at least this much in squared whitened residual (0: never; see
    /// `reassociate`).
    pub reassociate_margin: f64,
    /// Every this many steps, `swap_at_crossings` looks for VAs swapped at a range crossing
    /// (0: never).
    pub swap_every: usize,
    /// The robust-cost gain a swap at a crossing needs.
    pub swap_gain: f64,
}

/// The solution: the last state (position, velocity) and the VA positions.
pub(super) struct Solution {
    pub position: DVec3,
    pub velocity: DVec3,
    /// The VAs' positions, in the order of the `VaVar`s.
    pub vas: Vec<DVec3>,
}

/// The measurement (distance, az, el) of a VA at `a` from an agent at `x` and its Jacobian
/// with respect to `a` (rows per component; the Jacobian with respect to `x` is its negative).
fn measure_jac(a: DVec3, x: DVec3, rt: Option<&DMat3>) -> ([f64; 3], [DVec3; 3]) {
    let d = a - x;
    let r = d.length().max(1e-9);
    let jr = d / r;
    match rt {
        Some(rt) => {
            let u = *rt * d;
            let rho2 = (u.x * u.x + u.z * u.z).max(1e-18);
            let rho = rho2.sqrt();
            let n2 = u.length_squared().max(1e-18);
            let az = u.x.atan2(u.z);
            let el = (-u.y / n2.sqrt()).clamp(-1.0, 1.0).asin();
            // In the body frame, then to the world: row · Rᵀ = (R · row)ᵀ with R = rtᵀ.
            let daz = DVec3::new(u.z / rho2, 0.0, -u.x / rho2);
            let del = (DVec3::new(0.0, -1.0, 0.0) + u * (u.y / n2)) / rho;
            let r_bw = rt.transpose();
            ([r, az, el], [jr, r_bw * daz, r_bw * del])
        }
        None => ([r, 0.0, 0.0], [jr, DVec3::ZERO, DVec3::ZERO]),
    }
}

/// Per-axis information of the constant-velocity model over `dt` with driving noise `q`
/// (continuous white acceleration: Q = q² [dt³/3, dt²/2; dt²/2, dt]), as [pp, pv, vv].
fn cv_information(dt: f64, q: f64) -> [f64; 3] {
    let dt = dt.max(1e-3);
    let q2 = (q * q).max(1e-12);
    let (a, b, c) = (q2 * dt.powi(3) / 3.0, q2 * dt * dt / 2.0, q2 * dt);
    let det = a * c - b * b;
    [c / det, -b / det, a / det]
}

/// The Jacobian of one axis's (position, velocity) residual pair with respect to one state's
/// (position, velocity) on that axis.
type Jac2 = [[f64; 2]; 2];

/// The normal equations of one linearisation, in arrow form.
struct Normal {
    s: usize,
    /// Diagonal blocks of the free states.
    d: Vec<DMatrix<f64>>,
    /// Blocks (t, t + 1) of the free states.
    e: Vec<DMatrix<f64>>,
    /// Right-hand side of the free states.
    gx: DVector<f64>,
    /// State–VA coupling, (free states · s) × (VAs · dim).
    b: DMatrix<f64>,
    c: DMatrix<f64>,
    ga: DVector<f64>,
    cost: f64,
}

struct Problem<'a> {
    h: &'a History,
    p: &'a SolveParams,
    /// Fixed PA positions.
    pas: &'a [DVec3],
    va_index: HashMap<u64, usize>,
    vas: &'a [VaVar],
    /// First free state.
    first: usize,
}

impl Problem<'_> {
    fn s(&self) -> usize {
        2 * self.p.dim
    }

    /// The anchor `ob` measures: its position, and its variable index when it is one (a PA is
    /// fixed); None when it is neither (a VA not solved for: not detected now, or pruned).
    fn anchor(&self, ob: &Obs, va: &[DVec3]) -> Option<(DVec3, Option<usize>)> {
        if ob.id == 0 {
            return Some((self.pas[ob.pa], None));
        }
        if let Some(&i) = self.va_index.get(&ob.id) {
            return Some((va[i], Some(i)));
        }
        None
    }

    /// Cost and (with `build`) the normal equations at `states` / `va`; without `build` the
    /// blocks are left empty (a trial step's cost test).
    fn linearise(
        &self,
        states: &[[f64; 6]],
        va: &[DVec3],
        weights: &[Vec<f64>],
        build: bool,
    ) -> Normal {
        let dim = self.p.dim;
        let s = self.s();
        let nstate = states.len();
        let (nfree, nv) = if build {
            (nstate - self.first, self.vas.len())
        } else {
            (0, 0)
        };
        let mut nm = Normal {
            s,
            d: vec![DMatrix::zeros(s, s); nfree],
            e: vec![DMatrix::zeros(s, s); nfree.saturating_sub(1)],
            gx: DVector::zeros(nfree * s),
            b: DMatrix::zeros(nfree * s, nv * dim),
            c: DMatrix::zeros(nv * dim, nv * dim),
            ga: DVector::zeros(nv * dim),
            cost: 0.0,
        };
        let free = |t: usize| t.checked_sub(self.first);
        // Prior on state 0.
        if let Some(f) = free(0) {
            for k in 0..s {
                let axis_var = if k < dim {
                    self.h.prior_var[0]
                } else {
                    self.h.prior_var[1]
                };
                let m = if k < dim {
                    self.h.prior_mean[k]
                } else {
                    self.h.prior_mean[3 + k - dim]
                };
                let r = states[0][k] - m;
                let w = 1.0 / axis_var.max(1e-12);
                nm.cost += 0.5 * w * r * r;
                if build {
                    nm.d[f][(k, k)] += w;
                    nm.gx[f * s + k] -= w * r;
                }
            }
        }
        // Motion between states t and t + 1 (step t).
        for (t, st) in self.h.steps.iter().enumerate().take(nstate - 1) {
            let (fa, fb) = (free(t), free(t + 1));
            if fa.is_none() && fb.is_none() {
                continue;
            }
            let (x0, x1) = (&states[t], &states[t + 1]);
            // Residual r = x1 − F x0 per axis pair, with its per-axis Jacobians and information.
            for k in 0..dim {
                let (p0, v0, p1, v1) = (x0[k], x0[3 + k], x1[k], x1[3 + k]);
                let (r, j0, j1, info): ([f64; 2], Jac2, Jac2, [f64; 3]) = match st.displacement {
                    Some((delta, std)) => {
                        let wp = 1.0 / (std * std).max(1e-12);
                        (
                            [p1 - p0 - delta[k], v1 - v0],
                            [[-1.0, 0.0], [0.0, -1.0]],
                            [[1.0, 0.0], [0.0, 1.0]],
                            [wp, 0.0, 1.0],
                        )
                    }
                    None => {
                        let dt = st.dt;
                        (
                            [p1 - p0 - v0 * dt, v1 - v0],
                            [[-1.0, -dt], [0.0, -1.0]],
                            [[1.0, 0.0], [0.0, 1.0]],
                            cv_information(dt, self.p.driving_noise_std),
                        )
                    }
                };
                let om = [[info[0], info[1]], [info[1], info[2]]];
                let omr = [
                    om[0][0] * r[0] + om[0][1] * r[1],
                    om[1][0] * r[0] + om[1][1] * r[1],
                ];
                nm.cost += 0.5 * (r[0] * omr[0] + r[1] * omr[1]);
                if !build {
                    continue;
                }
                // Index of component c (0: position, 1: velocity) of axis k in a block.
                let ix = |c: usize| if c == 0 { k } else { dim + k };
                let jtoj = |ja: &Jac2, jb: &Jac2, c: usize, e: usize| {
                    let mut v = 0.0;
                    for a in 0..2 {
                        for b in 0..2 {
                            v += ja[a][c] * om[a][b] * jb[b][e];
                        }
                    }
                    v
                };
                let jtr = |ja: &Jac2, c: usize| ja[0][c] * omr[0] + ja[1][c] * omr[1];
                for c in 0..2 {
                    if let Some(f) = fa {
                        nm.gx[f * s + ix(c)] -= jtr(&j0, c);
                    }
                    if let Some(f) = fb {
                        nm.gx[f * s + ix(c)] -= jtr(&j1, c);
                    }
                    for e in 0..2 {
                        if let Some(f) = fa {
                            nm.d[f][(ix(c), ix(e))] += jtoj(&j0, &j0, c, e);
                        }
                        if let Some(f) = fb {
                            nm.d[f][(ix(c), ix(e))] += jtoj(&j1, &j1, c, e);
                        }
                        if let Some(f) = fa
                            && fb.is_some()
                        {
                            nm.e[f][(ix(c), ix(e))] += jtoj(&j0, &j1, c, e);
                        }
                    }
                }
            }
        }
        // Measurements of step t, at state t + 1.
        for (t, st) in self.h.steps.iter().enumerate().take(nstate - 1) {
            let fx = free(t + 1);
            let x = DVec3::new(states[t + 1][0], states[t + 1][1], states[t + 1][2]);
            for (o, ob) in st.obs.iter().enumerate() {
                let w = weights[t][o];
                if w == 0.0 {
                    continue;
                }
                let Some((a, vi)) = self.anchor(ob, va) else {
                    continue;
                };
                if fx.is_none() && vi.is_none() {
                    continue;
                }
                let (hm, jac) = measure_jac(a, x, st.rt.as_ref().filter(|_| ob.n == 3));
                for c in 0..ob.n {
                    let r = residual(ob, &hm, c);
                    let om = w / ob.var[c];
                    nm.cost += 0.5 * om * r * r;
                    if !build {
                        continue;
                    }
                    let ja = jac[c].to_array();
                    // Jx = −Ja.
                    for i in 0..dim {
                        if let Some(f) = fx {
                            nm.gx[f * s + i] += om * ja[i] * r;
                        }
                        if let Some(v) = vi {
                            nm.ga[v * dim + i] -= om * ja[i] * r;
                        }
                        for l in 0..dim {
                            let hh = om * ja[i] * ja[l];
                            if let Some(f) = fx {
                                nm.d[f][(i, l)] += hh;
                            }
                            if let Some(v) = vi {
                                nm.c[(v * dim + i, v * dim + l)] += hh;
                            }
                            if let (Some(f), Some(v)) = (fx, vi) {
                                nm.b[(f * s + i, v * dim + l)] -= hh;
                            }
                        }
                    }
                }
            }
        }
        // Weak priors on the VAs about where the filter holds them.
        for (i, v) in self.vas.iter().enumerate() {
            let w = 1.0 / v.prior_var.max(1e-12);
            let r = va[i] - v.start;
            for k in 0..dim {
                nm.cost += 0.5 * w * r[k] * r[k];
                if build {
                    nm.c[(i * dim + k, i * dim + k)] += w;
                    nm.ga[i * dim + k] -= w * r[k];
                }
            }
        }
        nm
    }

    /// Robust weights of every measurement at `states` / `va`: Huber on the whitened residual
    /// norm, 0 beyond the gate, times the association probability.
    fn weights(&self, states: &[[f64; 6]], va: &[DVec3]) -> Vec<Vec<f64>> {
        let nstate = states.len();
        self.h
            .steps
            .iter()
            .enumerate()
            .map(|(t, st)| {
                if t + 1 >= nstate {
                    return Vec::new();
                }
                let x = DVec3::new(states[t + 1][0], states[t + 1][1], states[t + 1][2]);
                st.obs
                    .iter()
                    .map(|ob| {
                        let Some((a, _)) = self.anchor(ob, va) else {
                            return 0.0;
                        };
                        robust_weight(residual2(ob, a, x, st.rt.as_ref()).sqrt(), ob.prob, self.p)
                    })
                    .collect()
            })
            .collect()
    }
}

/// Solves the arrow system for the update (δ states, δ VAs); None when a pivot fails.
fn solve(nm: &Normal, lambda: f64) -> Option<(DVector<f64>, DVector<f64>)> {
    let s = nm.s;
    let nfree = nm.d.len();
    let nva = nm.c.nrows();
    let cols = 1 + nva;
    // Right-hand sides [gx | B], eliminated along the trajectory (block Thomas algorithm).
    let mut rhs = DMatrix::zeros(nfree * s, cols);
    rhs.column_mut(0).copy_from(&nm.gx);
    if nva > 0 {
        rhs.columns_mut(1, nva).copy_from(&nm.b);
    }
    let damp = |m: &DMatrix<f64>| {
        let mut m = m.clone();
        for k in 0..s {
            m[(k, k)] += lambda * m[(k, k)].max(1e-9);
        }
        m
    };
    let mut chol = Vec::with_capacity(nfree);
    let mut sdiag = damp(&nm.d[0]);
    for t in 0..nfree {
        if t > 0 {
            // S_t = D_t − E_{t−1}ᵀ S_{t−1}⁻¹ E_{t−1}; Y_t = R_t − E_{t−1}ᵀ S_{t−1}⁻¹ Y_{t−1}.
            let prev: &nalgebra::Cholesky<f64, nalgebra::Dyn> = &chol[t - 1];
            let w = prev.solve(&nm.e[t - 1]); // S⁻¹ E
            sdiag = damp(&nm.d[t]) - nm.e[t - 1].transpose() * &w;
            let yprev = rhs.rows(s * (t - 1), s).clone_owned();
            let wy = prev.solve(&yprev);
            let upd = nm.e[t - 1].transpose() * wy;
            let mut rows = rhs.rows_mut(s * t, s);
            rows -= upd;
        }
        chol.push(sdiag.clone().cholesky()?);
    }
    // Back substitution: X_t = S_t⁻¹ (Y_t − E_t X_{t+1}).
    let mut x = DMatrix::zeros(nfree * s, cols);
    for t in (0..nfree).rev() {
        let mut y = rhs.rows(s * t, s).clone_owned();
        if t + 1 < nfree {
            y -= &nm.e[t] * x.rows(s * (t + 1), s);
        }
        let sol = chol[t].solve(&y);
        x.rows_mut(s * t, s).copy_from(&sol);
    }
    let xg = x.column(0).clone_owned();
    if nva == 0 {
        return Some((xg, DVector::zeros(0)));
    }
    let xb = x.columns(1, nva);
    let mut schur = &nm.c - nm.b.transpose() * xb;
    for k in 0..nva {
        schur[(k, k)] += lambda * nm.c[(k, k)].max(1e-9);
    }
    let rhs_a = &nm.ga - nm.b.transpose() * &xg;
    let da = schur.cholesky()?.solve(&rhs_a);
    let dx = xg - xb * &da;
    Some((dx, da))
}

/// Residual of component `c` of `ob` against the prediction `hm` (the azimuth wrapped).
fn residual(ob: &Obs, hm: &[f64; 3], c: usize) -> f64 {
    if c == 1 {
        wrap(hm[c] - ob.z[c])
    } else {
        hm[c] - ob.z[c]
    }
}

/// Squared whitened residual of `ob` against the prediction `hm`.
fn whitened2(ob: &Obs, hm: &[f64; 3]) -> f64 {
    (0..ob.n)
        .map(|c| {
            let r = residual(ob, hm, c);
            r * r / ob.var[c]
        })
        .sum()
}

/// Squared whitened residual of `ob` from a VA at `a`, the agent at `x`.
fn residual2(ob: &Obs, a: DVec3, x: DVec3, rt: Option<&DMat3>) -> f64 {
    whitened2(ob, &measure_jac(a, x, rt.filter(|_| ob.n == 3)).0)
}

/// Moves stored measurements between the VAs of a PA where the current solution says the
/// filter's association was wrong, and gives a VA the measurements of a PVA that is gone.
///
/// The filter associates a measurement once, with what its PVAs were then. In range-only 2D a
/// PVA can take the measurements of one VA for a hundred steps (the path leaves the two
/// explanations apart by decimetres), then lose them to a PVA born for that VA and move to
/// another: its history then mixes two VAs, and the solution is held between them (draw 7 of
/// `mipslam bench radio --draws` lost a VA so at 2000 particles). And a PVA that converged to
/// a range ring's mirror image and died leaves the measurements it took unused, while the VA
/// born again for them lacks them.
///
/// So each stored measurement of a VA (not of the PA) is scored, at the current solution,
/// against every VA of its PA being solved (squared whitened residual e²), and the single best
/// one, if within the Huber threshold, is tried. When no other measurement of the same step
/// belongs to that VA, the measurement moves if it beats its own VA by `reassociate_margin`
/// (its own VA counts as infinitely far when its PVA is gone, i.e. not in `live`); when one
/// does, the two swap if that lowers their summed e² by the margin (two VAs whose ranges
/// crossed, where the filter swapped their PVAs). A measurement of a PVA that lives but is
/// not solved now (its existence or its spread left it out) stays. The moves are kept in the
/// history.
fn reassociate(
    h: &mut History,
    states: &[[f64; 6]],
    vas: &[VaVar],
    va: &[DVec3],
    live: &HashSet<u64>,
    p: &SolveParams,
) {
    let index: HashMap<u64, usize> = vas.iter().enumerate().map(|(i, v)| (v.id, i)).collect();
    let accept = p.huber * p.huber;
    for (t, st) in h.steps.iter_mut().enumerate() {
        let Some(s) = states.get(t + 1) else {
            break;
        };
        let x = DVec3::new(s[0], s[1], s[2]);
        let score = |ob: &Obs, id: u64| {
            index
                .get(&id)
                .map_or(f64::INFINITY, |&i| residual2(ob, va[i], x, st.rt.as_ref()))
        };
        for o in 0..st.obs.len() {
            let ob = &st.obs[o];
            if ob.id == 0 || (live.contains(&ob.id) && !index.contains_key(&ob.id)) {
                continue;
            }
            let own = score(ob, ob.id);
            let best = vas
                .iter()
                .filter(|v| v.pa == ob.pa && v.id != ob.id)
                .map(|v| (v.id, score(ob, v.id)))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            let Some((id, e)) = best.filter(|b| b.1 <= accept) else {
                continue;
            };
            // The measurement of this step that holds `id`, if any: the two swap when that
            // lowers the pair's cost by the margin (a range crossing of two VAs), otherwise
            // the move needs `id` free.
            let holder = (0..st.obs.len()).find(|&q| st.obs[q].pa == ob.pa && st.obs[q].id == id);
            match holder {
                None if e + p.reassociate_margin < own => st.obs[o].id = id,
                Some(q) => {
                    let (own_id, other) = (ob.id, &st.obs[q]);
                    let now = own + score(other, id);
                    let swapped = e + score(other, own_id);
                    if swapped + p.reassociate_margin < now {
                        st.obs[o].id = id;
                        st.obs[q].id = own_id;
                    }
                }
                None => {}
            }
        }
    }
}

/// IRLS weight of one measurement of whitened residual norm `e`: Huber at `p.huber`, 0 beyond
/// the gate, times its association probability `prob`.
fn robust_weight(e: f64, prob: f64, p: &SolveParams) -> f64 {
    if e > p.gate {
        0.0
    } else if e <= p.huber {
        prob
    } else {
        prob * p.huber / e
    }
}

/// Robust cost of one measurement of squared whitened residual `e2`: Huber at `p.huber`,
/// constant beyond the gate (the iteration leaves such a measurement out), times `prob`.
fn robust_cost(e2: f64, prob: f64, p: &SolveParams) -> f64 {
    let e = e2.sqrt().min(p.gate);
    let rho = if e <= p.huber {
        e * e
    } else {
        2.0 * p.huber * e - p.huber * p.huber
    };
    prob * rho
}

/// One VA's position fitted to `obs` (each with the agent's position and rotation) with the
/// agent held, by damped Gauss–Newton on the robust cost from `start`; returns the position
/// and its cost.
fn fit_va(obs: &[(&Obs, DVec3, Option<&DMat3>)], start: DVec3, p: &SolveParams) -> (DVec3, f64) {
    let cost = |a: DVec3| -> f64 {
        obs.iter()
            .map(|(ob, x, rt)| robust_cost(residual2(ob, a, *x, *rt), ob.prob, p))
            .sum()
    };
    let mut a = start;
    let mut c = cost(a);
    let mut lambda = 1e-3;
    for _ in 0..10 {
        let mut hm = DMat3::ZERO;
        let mut g = DVec3::ZERO;
        for (ob, x, rt) in obs {
            let (z, jac) = measure_jac(a, *x, rt.filter(|_| ob.n == 3));
            let w = robust_weight(whitened2(ob, &z).sqrt(), ob.prob, p);
            if w == 0.0 {
                continue;
            }
            for k in 0..ob.n {
                let r = residual(ob, &z, k);
                let j = jac[k];
                let wi = w / ob.var[k];
                hm += DMat3::from_cols(j * j.x, j * j.y, j * j.z) * wi;
                g += j * (r * wi);
            }
        }
        let mut improved = false;
        for _ in 0..4 {
            let mut damped = hm;
            for k in 0..3 {
                let d = damped.col(k)[k];
                damped.col_mut(k)[k] = d * (1.0 + lambda) + 1e-12;
            }
            let mut step = -(damped.inverse() * g);
            if p.dim == 2 {
                step.z = 0.0;
            }
            if !step.is_finite() {
                break;
            }
            let trial = a + step;
            let tc = cost(trial);
            if tc < c {
                a = trial;
                improved = (c - tc) > 1e-9 * c.max(1.0);
                c = tc;
                lambda = (lambda * 0.1).max(1e-9);
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    (a, c)
}

/// Undoes a swap of two VAs of a PA at a range crossing: where the filter gave one PVA the
/// measurements of VA A up to a step and those of VA B after it (the two ranges met on a slow
/// walk and the association followed the wrong branch), both PVAs settle between the two VAs
/// and no single measurement is better explained by the other (`reassociate` cannot undo it).
///
/// Range-only measurements only: with angles two VAs whose ranges cross still arrive from
/// apart, and the association does not follow the wrong one. For each pair of solved VAs of
/// one PA (their measurements all range-only) whose predicted ranges come within three standard
/// deviations at some step (where a swap can happen), every such step T is tried as a swap
/// point: the measurements of the two at steps ≥ T exchange labels, each VA is fitted to its
/// measurements with the trajectory held (`fit_va`), and the best T is kept when it lowers
/// the pair's robust cost by `gain` against the pair fitted as associated. Returns the
/// number of swaps made.
fn swap_at_crossings(
    h: &mut History,
    states: &[[f64; 6]],
    vas: &[VaVar],
    va: &mut [DVec3],
    p: &SolveParams,
    gain: f64,
) -> usize {
    let index: HashMap<u64, usize> = vas.iter().enumerate().map(|(i, v)| (v.id, i)).collect();
    let nsteps = h.steps.len().min(states.len().saturating_sub(1));
    let pos = |t: usize| DVec3::new(states[t + 1][0], states[t + 1][1], states[t + 1][2]);
    let mut swaps = 0;
    for i in 0..vas.len() {
        for k in i + 1..vas.len() {
            if vas[i].pa != vas[k].pa {
                continue;
            }
            // The (step, measurement) pairs of each, and the range σ of the pair per step.
            let mut locs: [Vec<(usize, usize)>; 2] = [Vec::new(), Vec::new()];
            let mut sigma = 0.0_f64;
            let mut angles = false;
            for (t, st) in h.steps[..nsteps].iter().enumerate() {
                for (o, ob) in st.obs.iter().enumerate() {
                    let which = match index.get(&ob.id) {
                        Some(&q) if ob.id != 0 && q == i => 0,
                        Some(&q) if ob.id != 0 && q == k => 1,
                        _ => continue,
                    };
                    locs[which].push((t, o));
                    sigma = sigma.max(ob.var[0].sqrt());
                    angles |= ob.n > 1;
                }
            }
            if angles || locs[0].len() < 10 || locs[1].len() < 10 {
                continue;
            }
            let first = locs[0][0].0.min(locs[1][0].0);
            let last = locs[0]
                .last()
                .map_or(0, |l| l.0)
                .max(locs[1].last().map_or(0, |l| l.0));
            let close: Vec<usize> = (first + 1..=last)
                .filter(|&t| {
                    let x = pos(t);
                    (va[i].distance(x) - va[k].distance(x)).abs() < 3.0 * sigma
                })
                .collect();
            if close.is_empty() {
                continue;
            }
            let fit_split = |split: usize| {
                let mut sets: [Vec<(&Obs, DVec3, Option<&DMat3>)>; 2] = [Vec::new(), Vec::new()];
                for (w, l) in locs.iter().enumerate() {
                    for &(t, o) in l {
                        let to = if t >= split { 1 - w } else { w };
                        sets[to].push((&h.steps[t].obs[o], pos(t), h.steps[t].rt.as_ref()));
                    }
                }
                let (a0, c0) = fit_va(&sets[0], va[i], p);
                let (a1, c1) = fit_va(&sets[1], va[k], p);
                (c0 + c1, a0, a1)
            };
            let base = fit_split(usize::MAX);
            // Every crossing step, thinned to at most 32 tries.
            let stride = close.len().div_ceil(32);
            let best = close
                .iter()
                .step_by(stride)
                .map(|&t| (t, fit_split(t)))
                .min_by(|a, b| a.1.0.total_cmp(&b.1.0));
            let Some((split, (cost, a0, a1))) = best else {
                continue;
            };
            // False also when either cost is NaN.
            let lower = cost + gain < base.0;
            if !lower {
                continue;
            }
            let (id_i, id_k) = (vas[i].id, vas[k].id);
            for (w, l) in locs.iter().enumerate() {
                for &(t, o) in l.iter().filter(|l| l.0 >= split) {
                    h.steps[t].obs[o].id = if w == 0 { id_k } else { id_i };
                }
            }
            va[i] = a0;
            va[k] = a1;
            swaps += 1;
        }
    }
    swaps
}

/// Refines `h.states` (extended with `new_state` for the latest step) and the VAs `vas` by
/// Gauss–Newton; stores the solution in `h` and returns the last state and the VA positions.
pub(super) fn refine(
    h: &mut History,
    new_state: [f64; 6],
    pas: &[DVec3],
    vas: &[VaVar],
    live: &HashSet<u64>,
    p: &SolveParams,
) -> Option<Solution> {
    let nstate = h.steps.len() + 1;
    let mut states = h.states.clone();
    states.truncate(nstate - 1);
    if states.is_empty() {
        // The state before the first step: the prior mean, or back-predicted from the first.
        states.push(h.prior_mean);
    }
    while states.len() < nstate {
        states.push(new_state);
    }
    let first = if p.window > 0 {
        nstate.saturating_sub(p.window)
    } else {
        0
    };
    let mut va: Vec<DVec3> = vas
        .iter()
        .map(|v| h.vas.get(&v.id).copied().unwrap_or(v.start))
        .collect();
    if p.reassociate_margin > 0.0 {
        if p.swap_every > 0 && h.steps.len().is_multiple_of(p.swap_every) {
            swap_at_crossings(h, &states, vas, &mut va, p, p.swap_gain);
        }
        reassociate(h, &states, vas, &va, live, p);
    }
    let prob = Problem {
        h,
        p,
        pas,
        va_index: vas.iter().enumerate().map(|(i, v)| (v.id, i)).collect(),
        vas,
        first,
    };
    let s = prob.s();
    let dim = p.dim;
    let mut lambda = 1e-6;
    for _ in 0..p.iterations {
        let weights = prob.weights(&states, &va);
        let nm = prob.linearise(&states, &va, &weights, true);
        let mut accepted = false;
        for _ in 0..4 {
            let Some((dx, da)) = solve(&nm, lambda) else {
                lambda *= 100.0;
                continue;
            };
            let mut ts = states.clone();
            for (f, st) in ts[first..].iter_mut().enumerate() {
                for k in 0..dim {
                    st[k] += dx[f * s + k];
                    st[3 + k] += dx[f * s + dim + k];
                }
            }
            let tv: Vec<DVec3> = va
                .iter()
                .enumerate()
                .map(|(i, a)| {
                    let mut a = *a;
                    for k in 0..dim {
                        a[k] += da[i * dim + k];
                    }
                    a
                })
                .collect();
            let cost = prob.linearise(&ts, &tv, &weights, false).cost;
            if cost <= nm.cost {
                states = ts;
                va = tv;
                lambda = (lambda * 0.1).max(1e-9);
                accepted = true;
                break;
            }
            lambda *= 10.0;
        }
        if !accepted {
            break;
        }
    }
    drop(prob);
    let last = *states.last()?;
    h.states = states;
    for (v, a) in vas.iter().zip(&va) {
        h.vas.insert(v.id, *a);
    }
    Some(Solution {
        position: DVec3::new(last[0], last[1], last[2]),
        velocity: DVec3::new(last[3], last[4], last[5]),
        vas: va,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::measurement::aoa_of;

    fn rot(yaw: f64, pitch: f64) -> DMat3 {
        DMat3::from_rotation_z(yaw) * DMat3::from_rotation_x(pitch)
    }

    /// The Jacobian of (distance, az, el) against central differences in every axis.
    #[test]
    fn measurement_jacobian_matches_central_differences() {
        let rt = rot(0.7, -0.3).transpose();
        let x = DVec3::new(0.3, -0.2, 1.4);
        for a in [DVec3::new(2.0, 1.0, 2.5), DVec3::new(-1.5, 0.4, -0.8)] {
            let (h, jac) = measure_jac(a, x, Some(&rt));
            let u = rt * (a - x);
            let (az, el) = aoa_of(u);
            assert!((h[1] - az).abs() < 1e-12 && (h[2] - el).abs() < 1e-12);
            let eps = 1e-6;
            for k in 0..3 {
                let mut e = DVec3::ZERO;
                e[k] = eps;
                let (hp, _) = measure_jac(a + e, x, Some(&rt));
                let (hm, _) = measure_jac(a - e, x, Some(&rt));
                for c in 0..3 {
                    let d = if c == 1 {
                        wrap(hp[c] - hm[c])
                    } else {
                        hp[c] - hm[c]
                    };
                    let fd = d / (2.0 * eps);
                    assert!(
                        (fd - jac[c][k]).abs() < 1e-6,
                        "component {c} axis {k}: fd {fd} analytic {}",
                        jac[c][k]
                    );
                }
            }
        }
    }

    /// A small 3D history: a straight walk past one PA and two VAs, range + angles, noiseless.
    fn history(steps: usize) -> (History, Vec<DVec3>, Vec<DVec3>, Vec<[f64; 6]>) {
        let pas = vec![DVec3::new(0.0, 0.0, 2.0)];
        let vas = [DVec3::new(0.0, 6.0, 2.0), DVec3::new(-4.0, 0.0, 2.0)];
        let dt = 0.1;
        let v = DVec3::new(0.3, 0.1, 0.0);
        let truth: Vec<[f64; 6]> = (0..=steps)
            .map(|t| {
                let p = DVec3::new(1.0, 1.0, 1.5) + v * (t as f64 * dt);
                [p.x, p.y, p.z, v.x, v.y, v.z]
            })
            .collect();
        let rt = rot(0.4, 0.2).transpose();
        let mut h = History {
            prior_mean: truth[0],
            prior_var: [0.01, 0.01],
            ..Default::default()
        };
        for t in 0..steps {
            let s = truth[t + 1];
            let x = DVec3::new(s[0], s[1], s[2]);
            let mut obs = Vec::new();
            for (id, a) in std::iter::once(pas[0]).chain(vas).enumerate() {
                let (z, _) = measure_jac(a, x, Some(&rt));
                obs.push(Obs {
                    pa: 0,
                    id: id as u64,
                    z,
                    var: [1e-4, 1e-4, 1e-4],
                    n: 3,
                    prob: 1.0,
                });
            }
            h.steps.push(HistStep {
                dt,
                displacement: None,
                rt: Some(rt),
                obs,
            });
        }
        (h, pas, vas.to_vec(), truth)
    }

    fn params() -> SolveParams {
        SolveParams {
            dim: 3,
            driving_noise_std: 0.5,
            iterations: 10,
            window: 0,
            huber: 3.0,
            gate: 1e9,
            reassociate_margin: 0.0,
            swap_every: 0,
            swap_gain: 25.0,
        }
    }

    /// The VAs as variables (ids 1, 2, ...), started `offset` off, with a prior of `prior_var`.
    fn va_vars(vas: &[DVec3], offset: DVec3, prior_var: f64) -> Vec<VaVar> {
        vas.iter()
            .enumerate()
            .map(|(i, a)| VaVar {
                id: i as u64 + 1,
                pa: 0,
                start: *a + offset,
                prior_var,
            })
            .collect()
    }

    /// The arrow elimination against a dense Cholesky solve of the same normal equations.
    #[test]
    fn arrow_solve_matches_a_dense_solve() {
        let (h, pas, vas, truth) = history(12);
        let vars = va_vars(&vas, DVec3::new(0.1, -0.05, 0.02), 1.0);
        let p = params();
        let prob = Problem {
            h: &h,
            p: &p,
            pas: &pas,
            va_index: vars.iter().enumerate().map(|(i, v)| (v.id, i)).collect(),
            vas: &vars,
            first: 3,
        };
        // A perturbed linearisation point.
        let states: Vec<[f64; 6]> = truth
            .iter()
            .enumerate()
            .map(|(t, s)| {
                let mut s = *s;
                s[0] += 0.01 * (t as f64).sin();
                s[4] -= 0.02 * (t as f64).cos();
                s
            })
            .collect();
        let va: Vec<DVec3> = vars.iter().map(|v| v.start).collect();
        let w = prob.weights(&states, &va);
        let nm = prob.linearise(&states, &va, &w, true);
        let (dx, da) = solve(&nm, 0.0).expect("positive definite");
        // Dense assembly.
        let s = nm.s;
        let nfree = nm.d.len();
        let nx = nfree * s;
        let na = nm.c.nrows();
        let mut hd = DMatrix::zeros(nx + na, nx + na);
        let mut g = DVector::zeros(nx + na);
        for t in 0..nfree {
            hd.view_mut((t * s, t * s), (s, s)).copy_from(&nm.d[t]);
            if t + 1 < nfree {
                hd.view_mut((t * s, (t + 1) * s), (s, s))
                    .copy_from(&nm.e[t]);
                hd.view_mut(((t + 1) * s, t * s), (s, s))
                    .copy_from(&nm.e[t].transpose());
            }
        }
        hd.view_mut((0, nx), (nx, na)).copy_from(&nm.b);
        hd.view_mut((nx, 0), (na, nx)).copy_from(&nm.b.transpose());
        hd.view_mut((nx, nx), (na, na)).copy_from(&nm.c);
        g.rows_mut(0, nx).copy_from(&nm.gx);
        g.rows_mut(nx, na).copy_from(&nm.ga);
        let dense = hd.cholesky().expect("positive definite").solve(&g);
        let scale = dense.amax();
        for i in 0..nx {
            assert!(
                (dense[i] - dx[i]).abs() < 1e-8 * scale.max(1.0),
                "state row {i}"
            );
        }
        for i in 0..na {
            assert!(
                (dense[nx + i] - da[i]).abs() < 1e-8 * scale.max(1.0),
                "VA row {i}"
            );
        }
    }

    /// From a start 10–30 cm off, Gauss–Newton on noiseless measurements lands on the true
    /// trajectory and VAs.
    #[test]
    fn refinement_recovers_trajectory_and_vas() {
        let (mut h, pas, vas, truth) = history(30);
        h.states = truth
            .iter()
            .map(|s| {
                let mut s = *s;
                s[0] += 0.1;
                s[1] -= 0.1;
                s
            })
            .collect();
        h.states.pop();
        let vars = va_vars(&vas, DVec3::new(0.3, -0.2, 0.1), 100.0);
        let last = truth[30];
        let mut guess = last;
        guess[0] += 0.2;
        let sol = refine(&mut h, guess, &pas, &vars, &HashSet::new(), &params()).expect("solved");
        let p_true = DVec3::new(last[0], last[1], last[2]);
        assert!(
            sol.position.distance(p_true) < 1e-4,
            "position {:?}",
            sol.position
        );
        for (a, t) in sol.vas.iter().zip(&vas) {
            assert!(a.distance(*t) < 1e-3, "VA {a:?} against {t:?}");
        }
        assert_eq!(h.states.len(), 31);
    }

    /// With a window, the states older than it stay exactly where the last solution put them
    /// (their measurements still inform the VAs) and the free ones still reach the truth.
    #[test]
    fn a_window_holds_the_old_states_and_frees_the_recent_ones() {
        let (mut h, pas, vas, truth) = history(30);
        // The old states 1 cm off (an earlier solution), the recent ones 10 cm off.
        let off = |t: usize| if t < 21 { 0.01 } else { 0.1 };
        h.states = truth
            .iter()
            .enumerate()
            .map(|(t, s)| {
                let mut s = *s;
                s[0] += off(t);
                s
            })
            .collect();
        let guess = h.states.pop().expect("31 states");
        let before = h.states.clone();
        let vars = va_vars(&vas, DVec3::new(0.1, -0.1, 0.05), 100.0);
        let p = SolveParams {
            window: 10,
            ..params()
        };
        let sol = refine(&mut h, guess, &pas, &vars, &HashSet::new(), &p).expect("solved");
        assert_eq!(h.states.len(), 31);
        // States 0..21 are held (31 states, the last 10 free).
        for t in 0..21 {
            assert_eq!(h.states[t], before[t], "state {t} moved");
        }
        for t in 21..31 {
            let e = (h.states[t][0] - truth[t][0]).abs();
            assert!(e < 0.015, "state {t}: {e} m off in x");
        }
        let last = DVec3::new(truth[30][0], truth[30][1], truth[30][2]);
        assert!(sol.position.distance(last) < 0.015, "{:?}", sol.position);
        for (a, t) in sol.vas.iter().zip(&vas) {
            assert!(a.distance(*t) < 0.02, "VA {a:?} against {t:?}");
        }
    }

    /// Measurements the filter gave the wrong VA go back to the VA that explains them: a swap
    /// of two VAs' measurements within a step is undone, the measurements of a PVA that is gone
    /// move to the VA that explains them, and one that no VA explains within the Huber
    /// threshold, or that another VA explains by less than the margin, or whose PVA lives but
    /// is not solved, stays.
    #[test]
    fn reassociation_returns_measurements_to_their_vas() {
        let (mut h, _, vas, truth) = history(20);
        let vars = va_vars(&vas, DVec3::ZERO, 1.0);
        let va: Vec<DVec3> = vas.clone();
        let p = SolveParams {
            reassociate_margin: 4.0,
            ..params()
        };
        // Steps 3..8: the two VAs' measurements swapped. Steps 10..14: VA 2's measurement
        // under a PVA (id 99) that is gone. Step 16: VA 1's measurement 0.5 m off (no VA
        // explains it), under id 99.
        for st in &mut h.steps[3..8] {
            st.obs[1].id = 2;
            st.obs[2].id = 1;
        }
        for st in &mut h.steps[10..14] {
            st.obs[2].id = 99;
        }
        h.steps[16].obs[1].id = 99;
        h.steps[16].obs[1].z[0] += 0.5;
        // Step 18: VA 1's measurement under a PVA (id 98) that lives but is not solved.
        h.steps[18].obs[1].id = 98;
        let live: HashSet<u64> = [1, 2, 98].into();
        let mut untouched = h.clone();
        reassociate(&mut h, &truth, &vars, &va, &live, &p);
        for (t, st) in h.steps.iter().enumerate() {
            let ids: Vec<u64> = st.obs.iter().map(|o| o.id).collect();
            let want = match t {
                16 => vec![0, 99, 2],
                18 => vec![0, 98, 2],
                _ => vec![0, 1, 2],
            };
            assert_eq!(ids, want, "step {t}");
        }
        // A margin larger than any gain: the swapped and the unexplained stay.
        let before: Vec<Vec<u64>> = untouched
            .steps
            .iter()
            .map(|st| st.obs.iter().map(|o| o.id).collect())
            .collect();
        let huge = SolveParams {
            reassociate_margin: 1e12,
            ..params()
        };
        reassociate(&mut untouched, &truth, &vars, &va, &live, &huge);
        for (t, st) in untouched.steps.iter().enumerate() {
            let ids: Vec<u64> = st.obs.iter().map(|o| o.id).collect();
            // The gone PVA's measurements still move (its own VA counts as infinitely far).
            let want = if (10..14).contains(&t) {
                vec![0, 1, 2]
            } else {
                before[t].clone()
            };
            assert_eq!(ids, want, "step {t}");
        }
    }

    /// With the measurements swapped within steps reassociated, the refinement finds both VAs
    /// exactly; without, the swapped steps pull them off.
    #[test]
    fn refinement_with_reassociation_undoes_swapped_labels() {
        let solve_with = |margin: f64| {
            let (mut h, pas, vas, truth) = history(30);
            for st in &mut h.steps[5..15] {
                st.obs[1].id = 2;
                st.obs[2].id = 1;
            }
            let vars = va_vars(&vas, DVec3::new(0.05, -0.05, 0.0), 1.0);
            let p = SolveParams {
                reassociate_margin: margin,
                huber: 1e6,
                ..params()
            };
            let sol = refine(
                &mut h,
                *truth.last().unwrap(),
                &pas,
                &vars,
                &HashSet::new(),
                &p,
            )
            .expect("solved");
            sol.vas
                .iter()
                .zip(&vas)
                .map(|(a, t)| a.distance(*t))
                .fold(0.0, f64::max)
        };
        let with = solve_with(4.0);
        let without = solve_with(0.0);
        assert!(with < 1e-3, "with reassociation: VA error {with}");
        assert!(without > 0.05, "without reassociation: VA error {without}");
    }

    /// A range-only 2D walk along y = 1 past two VAs whose ranges cross at x = 0 (between steps
    /// 14 and 15), their measurements' labels exchanged from step `swap_from` on.
    fn crossing_history(swap_from: usize) -> (History, Vec<DVec3>, Vec<[f64; 6]>) {
        let vas = vec![DVec3::new(-2.0, 5.0, 0.0), DVec3::new(2.0, 5.0, 0.0)];
        let v = DVec3::new(0.2, 0.0, 0.0);
        let start = DVec3::new(-3.1, 1.0, 0.0);
        let truth: Vec<[f64; 6]> = (0..=30)
            .map(|t| {
                let x = start + v * t as f64;
                [x.x, x.y, 0.0, v.x, 0.0, 0.0]
            })
            .collect();
        let mut h = History {
            prior_mean: truth[0],
            prior_var: [0.01, 0.01],
            ..Default::default()
        };
        for t in 0..30 {
            let x = DVec3::new(truth[t + 1][0], truth[t + 1][1], 0.0);
            let obs = vas
                .iter()
                .enumerate()
                .map(|(j, a)| Obs {
                    pa: 0,
                    id: if t >= swap_from {
                        2 - j as u64
                    } else {
                        j as u64 + 1
                    },
                    z: [a.distance(x), 0.0, 0.0],
                    var: [0.01, 1.0, 1.0],
                    n: 1,
                    prob: 1.0,
                })
                .collect();
            h.steps.push(HistStep {
                dt: 1.0,
                displacement: None,
                rt: None,
                obs,
            });
        }
        (h, vas, truth)
    }

    /// Labels exchanged where two VAs' ranges cross are put back, and the VAs fitted to their
    /// own measurements; labels as made are left.
    #[test]
    fn a_swap_at_a_range_crossing_is_undone() {
        let p = SolveParams { dim: 2, ..params() };
        let (mut h, vas, truth) = crossing_history(15);
        let vars = va_vars(&vas, DVec3::new(0.2, -0.2, 0.0), 1.0);
        let mut va: Vec<DVec3> = vars.iter().map(|v| v.start).collect();
        assert_eq!(
            swap_at_crossings(&mut h, &truth, &vars, &mut va, &p, 25.0),
            1
        );
        for (t, st) in h.steps.iter().enumerate() {
            let ids: Vec<u64> = st.obs.iter().map(|o| o.id).collect();
            assert_eq!(ids, vec![1, 2], "step {t}");
        }
        for (a, t) in va.iter().zip(&vas) {
            assert!(a.distance(*t) < 1e-3, "VA {a:?} against {t:?}");
        }
        let (mut h, vas, truth) = crossing_history(usize::MAX);
        let mut va = vas.clone();
        assert_eq!(
            swap_at_crossings(&mut h, &truth, &vars, &mut va, &p, 25.0),
            0
        );
        assert!(
            h.steps
                .iter()
                .all(|st| st.obs[0].id == 1 && st.obs[1].id == 2)
        );
    }
}

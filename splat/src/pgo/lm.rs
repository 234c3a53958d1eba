//! Levenberg–Marquardt on the pose graph's manifold: the gauge choice (which vertices are
//! held), the damped normal equations solved by the reused sparse Cholesky factorisation, the
//! step along the SE(3) exponential and Nielsen's damping update.

use super::system::{Contribution, System, analyse, linearize};
use super::{Objective, PgoError, PoseGraph, init};
use crate::lie::Pose;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Mat, Side};
use nalgebra::Vector6;
use std::time::Instant;

/// Parameters of Levenberg–Marquardt.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmParams {
    /// Iteration limit (accepted or rejected steps).
    pub max_iterations: usize,
    /// Stop when an accepted step lowers the cost by less than this fraction (1e-5: GTSAM's
    /// default relative error tolerance).
    pub relative_decrease: f64,
    /// Stop when the step is smaller than this (max-norm of the tangent update).
    pub step_tolerance: f64,
    /// Initial damping, relative to each diagonal entry of the normal matrix (Marquardt).
    pub initial_damping: f64,
    /// Reuse the symbolic Cholesky analysis across iterations (false only as a benchmark
    /// baseline).
    pub reuse_symbolic: bool,
    /// Let faer factorise on all threads (rayon). Off by default: on machines with few cores the
    /// sequential supernodal factorisation is the faster one (about twice on sphere2500), as the
    /// parallel one pays its synchronisation on every small supernode.
    pub parallel: bool,
    /// The rotation error minimised.
    pub objective: Objective,
}

impl Default for LmParams {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            relative_decrease: 1e-5,
            step_tolerance: 1e-10,
            initial_damping: 1e-5,
            reuse_symbolic: true,
            parallel: false,
            objective: Objective::G2o,
        }
    }
}

/// What one optimisation did.
#[derive(Debug, Clone, PartialEq)]
pub struct LmReport {
    /// Iterations (accepted and rejected steps).
    pub iterations: usize,
    /// Accepted steps.
    pub accepted: usize,
    /// Robust cost before and after.
    pub initial_cost: f64,
    /// Robust cost after.
    pub final_cost: f64,
    /// χ² before.
    pub initial_chi2: f64,
    /// χ² after.
    pub final_chi2: f64,
    /// Cost after each accepted step (first entry: the initial cost).
    pub cost_history: Vec<f64>,
    /// Why it stopped.
    pub stop: String,
    /// Wall time, seconds.
    pub seconds: f64,
    /// Number of scalar unknowns.
    pub unknowns: usize,
    /// Non-zeros of the upper triangle of the normal matrix.
    pub nonzeros: usize,
    /// Whether the first vertex was held to fix the gauge.
    pub gauge_fixed_first: bool,
    /// Connected components of the edges (a graph with missing odometry edges has several).
    pub components: usize,
    /// Ids of the vertices held to fix the gauge: one per component that nothing else anchors
    /// (no fixed vertex, no pose prior, fewer than 3 position priors).
    pub gauge_held: Vec<usize>,
}

/// Which vertices are held to fix the gauge: the first vertex of every component that nothing
/// else anchors (no fixed vertex, no gauge-anchoring factor, fewer than 3 position priors).
fn held_vertices(graph: &PoseGraph, comps: &[Vec<usize>]) -> Vec<bool> {
    let mut held = vec![false; graph.vertices.len()];
    let mut comp_of = vec![0usize; graph.vertices.len()];
    for (k, c) in comps.iter().enumerate() {
        for &v in c {
            comp_of[v] = k;
        }
    }
    let mut anchored = vec![false; comps.len()];
    let mut positions = vec![0usize; comps.len()];
    for (i, v) in graph.vertices.iter().enumerate() {
        anchored[comp_of[i]] |= v.fixed;
    }
    for f in graph.factors().filter(|f| f.anchors_gauge()) {
        anchored[comp_of[f.vertices().0]] = true;
    }
    for p in &graph.position_priors {
        positions[comp_of[p.vertex]] += 1;
    }
    for (k, c) in comps.iter().enumerate() {
        if !anchored[k] && positions[k] < 3 {
            held[c[0]] = true;
        }
    }
    held
}

/// The report before the first iteration: the initial cost and χ², the system's size and the
/// gauge choice.
fn initial_report(
    graph: &PoseGraph,
    params: &LmParams,
    sys: &System,
    held: &[bool],
    components: usize,
) -> LmReport {
    let gauge_first = held.first().copied().unwrap_or(false);
    let gauge_held: Vec<usize> = (0..held.len())
        .filter(|&i| held[i])
        .map(|i| graph.vertices[i].id)
        .collect();
    let initial_cost = graph.robust_cost_with(params.objective);
    let initial_chi2 = graph.chi2();
    LmReport {
        iterations: 0,
        accepted: 0,
        initial_cost,
        final_cost: initial_cost,
        initial_chi2,
        final_chi2: initial_chi2,
        cost_history: vec![initial_cost],
        stop: String::from("iteration limit"),
        seconds: 0.0,
        unknowns: sys.n,
        nonzeros: sys.row_idx.len(),
        gauge_fixed_first: gauge_first,
        components,
        gauge_held,
    }
}

/// The numeric Cholesky factor and the scratch of factorisation and solve, allocated once.
struct Factorizer {
    par: faer::Par,
    l_values: Vec<f64>,
    factor_mem: MemBuffer,
    solve_mem: MemBuffer,
}

impl Factorizer {
    fn new(sys: &System, parallel: bool) -> Self {
        let par = if parallel {
            faer::get_global_parallelism()
        } else {
            faer::Par::Seq
        };
        let l_values: Vec<f64> = Vec::with_capacity(sys.symbolic.len_val());
        let factor_mem = MemBuffer::new(
            sys.symbolic
                .factorize_numeric_llt_scratch::<f64>(par, Default::default()),
        );
        let solve_mem = MemBuffer::new(sys.symbolic.solve_in_place_scratch::<f64>(1, par));
        Self {
            par,
            l_values,
            factor_mem,
            solve_mem,
        }
    }

    /// The step δ solving `damped` δ = −g, or None when the factorisation fails or the step is
    /// not finite.
    fn solve(
        &mut self,
        sys: &System,
        damped: &[f64],
        g: &[f64],
        reuse_symbolic: bool,
    ) -> Result<Option<Vec<f64>>, PgoError> {
        let sym =
            SymbolicSparseColMatRef::new_checked(sys.n, sys.n, &sys.col_ptr, None, &sys.row_idx);
        let mat = SparseColMatRef::new(sym, damped);
        let cold;
        let symbolic = if reuse_symbolic {
            &sys.symbolic
        } else {
            // The same analysis (order and factorisation kind) redone: the cost of not keeping it.
            cold = analyse(sym, &sys.order)?;
            &cold
        };
        self.l_values.resize(symbolic.len_val(), 0.0);
        let factor = symbolic.factorize_numeric_llt::<f64>(
            &mut self.l_values,
            mat,
            Side::Upper,
            Default::default(),
            self.par,
            MemStack::new(&mut self.factor_mem),
            Default::default(),
        );
        let Ok(llt) = factor else {
            return Ok(None);
        };
        let mut delta = Mat::from_fn(sys.n, 1, |i, _| -g[i]);
        llt.solve_in_place_with_conj(
            faer::Conj::No,
            delta.as_mut(),
            self.par,
            MemStack::new(&mut self.solve_mem),
        );
        let dx: Vec<f64> = (0..sys.n).map(|i| delta[(i, 0)]).collect();
        if !dx.iter().all(|x| x.is_finite()) {
            return Ok(None);
        }
        Ok(Some(dx))
    }
}

/// The state of Levenberg–Marquardt between iterations: the linearisation (normal matrix
/// values, gradient, diagonal), the cost and the damping.
struct Lm<'s> {
    sys: &'s System,
    values: Vec<f64>,
    g: Vec<f64>,
    diag: Vec<f64>,
    scratch: Vec<Contribution>,
    cost: f64,
    lambda: f64,
    nu: f64,
    relinearize: bool,
}

impl<'s> Lm<'s> {
    fn new(sys: &'s System, cost: f64) -> Self {
        Self {
            sys,
            values: vec![0.0; sys.row_idx.len()],
            g: vec![0.0; sys.n],
            diag: vec![0.0; sys.n],
            scratch: Vec::new(),
            cost,
            lambda: -1.0,
            nu: 2.0,
            relinearize: true,
        }
    }

    /// Linearises at the current poses; false when the gradient vanishes.
    fn linearize(&mut self, graph: &PoseGraph, objective: Objective) -> bool {
        let sys = self.sys;
        linearize(
            graph,
            sys,
            &mut self.scratch,
            &mut self.values,
            &mut self.g,
            objective,
        );
        for (j, d) in self.diag.iter_mut().enumerate() {
            *d = self.values[sys.diag_index(j)];
        }
        self.relinearize = false;
        !self.g.iter().all(|x| x.abs() < 1e-14)
    }

    /// Marquardt damping: H + λ diag(H) (floored so fixed-scale directions stay SPD).
    fn damped(&self) -> Vec<f64> {
        let mut damped = self.values.clone();
        for (j, d) in self.diag.iter().enumerate() {
            damped[self.sys.diag_index(j)] += self.lambda * d.max(1e-9);
        }
        damped
    }

    /// Predicted decrease of the quadratic model: ½ δᵀ(λ D δ − g).
    fn predicted_decrease(&self, dx: &[f64]) -> f64 {
        0.5 * dx
            .iter()
            .enumerate()
            .map(|(j, d)| d * (self.lambda * self.diag[j].max(1e-9) * d - self.g[j]))
            .sum::<f64>()
    }

    /// Raises the damping after a failed or rejected step (Nielsen).
    fn raise_damping(&mut self) {
        self.lambda *= self.nu;
        self.nu *= 2.0;
    }

    /// Keeps the step just applied (cost `new_cost`, gain ratio `rho`) or undoes it (restoring
    /// `backup`) and updates the damping; Some(reason) when the optimisation stops.
    #[allow(clippy::too_many_arguments)]
    fn accept_or_reject(
        &mut self,
        graph: &mut PoseGraph,
        backup: Vec<Pose>,
        new_cost: f64,
        rho: f64,
        step: f64,
        params: &LmParams,
        report: &mut LmReport,
    ) -> Option<String> {
        let cost = self.cost;
        if new_cost.is_finite() && new_cost <= cost && rho > 0.0 {
            let rel = (cost - new_cost) / cost.max(1e-300);
            self.cost = new_cost;
            report.accepted += 1;
            report.cost_history.push(self.cost);
            self.lambda *= (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3));
            self.nu = 2.0;
            self.relinearize = true;
            if rel < params.relative_decrease {
                return Some(format!(
                    "relative decrease {rel:.2e} below {:.0e}",
                    params.relative_decrease
                ));
            }
            if step < params.step_tolerance {
                return Some(format!(
                    "step {step:.2e} below {:.0e}",
                    params.step_tolerance
                ));
            }
        } else {
            for (v, p) in graph.vertices.iter_mut().zip(backup) {
                v.pose = p;
            }
            self.raise_damping();
            if step < params.step_tolerance {
                return Some(format!(
                    "step {step:.2e} below {:.0e}",
                    params.step_tolerance
                ));
            }
            if self.lambda > 1e30 {
                return Some("damping diverged (no decrease possible)".into());
            }
        }
        None
    }
}

/// Applies the tangent step `dx` to every variable vertex (SE(3) exponential); returns the
/// poses before it.
fn apply_step(graph: &mut PoseGraph, sys: &System, dx: &[f64]) -> Vec<Pose> {
    let backup: Vec<Pose> = graph.vertices.iter().map(|v| v.pose).collect();
    for (i, v) in graph.vertices.iter_mut().enumerate() {
        if let Some(b) = sys.var[i] {
            let d = Vector6::from_column_slice(&dx[6 * b..6 * b + 6]);
            v.pose = crate::lie::retract_exp(&v.pose, &d);
        }
    }
    backup
}

/// Optimises the graph in place with Levenberg–Marquardt.
pub fn optimize(graph: &mut PoseGraph, params: &LmParams) -> Result<LmReport, PgoError> {
    let start = Instant::now();
    let comps = init::components(graph);
    let held = held_vertices(graph, &comps);
    let sys = System::new(graph, &held)?;
    let mut report = initial_report(graph, params, &sys, &held, comps.len());
    if sys.n == 0 {
        report.stop = "nothing to optimise".into();
        return Ok(report);
    }
    let mut lm = Lm::new(&sys, report.initial_cost);
    let mut factorizer = Factorizer::new(&sys, params.parallel);
    while report.iterations < params.max_iterations {
        report.iterations += 1;
        if lm.relinearize && !lm.linearize(graph, params.objective) {
            report.stop = "zero gradient".into();
            break;
        }
        if lm.lambda < 0.0 {
            // Marquardt scaling makes the damping relative to each diagonal entry already.
            lm.lambda = params.initial_damping;
        }
        let damped = lm.damped();
        let Some(dx) = factorizer.solve(&sys, &damped, &lm.g, params.reuse_symbolic)? else {
            lm.raise_damping();
            continue;
        };
        let step = dx.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let predicted = lm.predicted_decrease(&dx);
        let backup = apply_step(graph, &sys, &dx);
        let new_cost = graph.robust_cost_with(params.objective);
        // The model's cost is ½ Σ ρ; compare like with like.
        let actual = 0.5 * (lm.cost - new_cost);
        let rho = if predicted > 0.0 {
            actual / predicted
        } else {
            -1.0
        };
        if let Some(stop) =
            lm.accept_or_reject(graph, backup, new_cost, rho, step, params, &mut report)
        {
            report.stop = stop;
            break;
        }
    }
    report.final_cost = lm.cost;
    report.final_chi2 = graph.chi2();
    report.seconds = start.elapsed().as_secs_f64();
    Ok(report)
}

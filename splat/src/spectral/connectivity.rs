//! The connectivity check and SA-PGO: weigh every relative factor by its spectral confidence,
//! compare the relative connectivity κ = λ₂ / λ₂(Pₙ) with τ, propose edges across the Fiedler
//! cut to the front end's verifier until κ ≥ τ, and optimise (with the confidence-scaled
//! information) only when the check passes.

use super::laplacian::{Fiedler, SpectralError, WeightedGraph, fiedler, path_fiedler};
use super::{SpectralParams, edge_weight, signatures};
use crate::lie::Pose;
use crate::pgo::{LmParams, LmReport, PgoError, PoseGraph, Robust, optimize};
use nalgebra::Matrix6;
use std::collections::HashSet;

/// Parameters of the connectivity check and SA-PGO.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SaPgoParams {
    /// Threshold on the relative connectivity κ = λ₂ / λ₂(Pₙ) (1: as connected as an evenly
    /// trusted chain of the same size).
    pub tau: f64,
    /// Signature and weight parameters.
    pub spectral: SpectralParams,
    /// Most edges added across cuts.
    pub max_added: usize,
    /// Candidates proposed to the verifier per cut before λ₂ is recomputed.
    pub candidates_per_round: usize,
    /// Floor of the spectral confidence that scales each edge's information.
    pub min_confidence: f64,
    /// Robust kernel of the added edges.
    pub robust: Robust,
}

impl Default for SaPgoParams {
    fn default() -> Self {
        Self {
            tau: 0.8,
            spectral: SpectralParams::default(),
            max_added: 50,
            candidates_per_round: 3,
            min_confidence: 0.1,
            robust: Robust::None,
        }
    }
}

/// What the connectivity check decided.
#[derive(Debug, Clone, PartialEq)]
pub struct ConnectivityReport {
    /// λ₂ of the graph as given (its position priors counted through the ground node).
    pub lambda_before: f64,
    /// λ₂ of the same graph without its unary position priors (None: it has none).
    pub lambda_without_priors: Option<f64>,
    /// λ₂ after the added edges.
    pub lambda_after: f64,
    /// Edges added (vertex indices, weight S_ij).
    pub added: Vec<(usize, usize, f64)>,
    /// Candidates the verifier refused.
    pub rejected: Vec<(usize, usize)>,
    /// Final weight S_ij of every edge of the graph (same order as `graph.edges`).
    pub weights: Vec<f64>,
    /// λ₂(Pₙ) of the weighted graph's size: κ = λ₂ / this.
    pub reference: f64,
    /// Whether κ = λ₂ / λ₂(Pₙ) ≥ τ at the end.
    pub passed: bool,
    /// One line per decision.
    pub log: Vec<String>,
}

/// A verifier of candidate loop closures: given vertex indices (i, j) and the graph, return the
/// measured relative pose Tᵢ⁻¹Tⱼ and its information, or None to refuse.
pub type Verifier<'a> = dyn FnMut(usize, usize, &PoseGraph) -> Option<(Pose, Matrix6<f64>)> + 'a;

/// The weighted graph of the relative factors; with `with_priors`, one more vertex (the ground
/// node, index n) joined to every vertex that carries unary position priors, so that the
/// Fiedler value counts the anchoring that the priors give. The weights returned are the
/// relative factors' only.
fn weighted(
    graph: &PoseGraph,
    params: &SpectralParams,
    with_priors: bool,
) -> (WeightedGraph, Vec<f64>) {
    let poses: Vec<Pose> = graph.vertices.iter().map(|v| v.pose).collect();
    let sig = signatures(&poses, params);
    let weights: Vec<f64> = graph
        .edges
        .iter()
        .map(|e| edge_weight(&sig, &poses, e.from, e.to, params).max(1e-12))
        .collect();
    let mut edges: Vec<(usize, usize, f64)> = graph
        .edges
        .iter()
        .zip(&weights)
        .filter(|(e, _)| e.from != e.to)
        .map(|(e, w)| (e.from, e.to, *w))
        .collect();
    let n = graph.vertices.len();
    let grounded = with_priors && !graph.position_priors.is_empty();
    if grounded {
        for p in &graph.position_priors {
            let var = p
                .information
                .try_inverse()
                .map_or(f64::INFINITY, |c| c.trace() / 3.0);
            let s0 = params.prior_sigma * params.prior_sigma;
            let w = params.prior_weight / (1.0 + var / s0);
            edges.push((p.vertex, n, w.max(1e-12)));
        }
    }
    (
        WeightedGraph {
            n: n + usize::from(grounded),
            edges,
        },
        weights,
    )
}

/// The candidate edges across the Fiedler cut (the sign of the Fiedler vector) that are neither
/// in the graph nor refused before: (distance, i, j), i < j, nearest first.
fn cut_candidates(
    graph: &PoseGraph,
    f: &Fiedler,
    connected: &HashSet<(usize, usize)>,
    rejected: &[(usize, usize)],
) -> Vec<(f64, usize, usize)> {
    let nv = graph.vertices.len();
    let side: Vec<bool> = f.vector.iter().map(|v| *v >= 0.0).collect();
    let mut candidates: Vec<(f64, usize, usize)> = Vec::new();
    for a in (0..nv).filter(|&a| side[a]) {
        let pa = graph.vertices[a].pose.translation.vector;
        for b in (0..nv).filter(|&b| !side[b]) {
            let key = (a.min(b), a.max(b));
            if connected.contains(&key) || rejected.contains(&key) {
                continue;
            }
            let dist = (graph.vertices[b].pose.translation.vector - pa).norm();
            candidates.push((dist, key.0, key.1));
        }
    }
    candidates.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
    candidates
}

/// The decisions of the connectivity check so far.
struct Decisions {
    /// Pairs joined by an edge (i < j).
    connected: HashSet<(usize, usize)>,
    /// Edges added (i, j, weight filled in at the end).
    added: Vec<(usize, usize, f64)>,
    /// Candidates refused by the verifier or the graph.
    rejected: Vec<(usize, usize)>,
    /// One line per decision.
    log: Vec<String>,
}

impl Decisions {
    /// Proposes `candidates` in order to the verifier, adding the confirmed edges, until
    /// `candidates_per_round` are added this round or `max_added` in all; returns how many
    /// were added.
    fn propose(
        &mut self,
        graph: &mut PoseGraph,
        params: &SaPgoParams,
        verify: &mut Verifier<'_>,
        candidates: &[(f64, usize, usize)],
    ) -> usize {
        let mut accepted_this_round = 0;
        for &(dist, i, j) in candidates {
            if accepted_this_round >= params.candidates_per_round
                || self.added.len() >= params.max_added
            {
                break;
            }
            match verify(i, j, graph) {
                Some((z, info)) => match graph.add_edge(i, j, z, info, params.robust) {
                    Ok(_) => {
                        self.connected.insert((i, j));
                        accepted_this_round += 1;
                        self.added.push((i, j, 0.0));
                        self.log.push(format!(
                            "added edge {i}-{j} across the cut ({dist:.2} m apart)"
                        ));
                    }
                    Err(e) => {
                        self.rejected.push((i, j));
                        self.log
                            .push(format!("verifier's edge {i}-{j} refused: {e}"));
                    }
                },
                None => {
                    self.rejected.push((i, j));
                    self.log
                        .push(format!("candidate {i}-{j} ({dist:.2} m) not verified"));
                }
            }
        }
        accepted_this_round
    }
}

/// The final line of the log: κ against τ.
fn verdict(kappa: f64, tau: f64, lambda: f64, passed: bool) -> String {
    if passed {
        format!("connectivity check passed: kappa {kappa:.3} >= tau {tau} (lambda2 {lambda:.6e})")
    } else {
        format!("connectivity check failed: kappa {kappa:.3} < tau {tau} (lambda2 {lambda:.6e})")
    }
}

/// Runs the connectivity check, adding verified edges across Fiedler cuts while λ₂ < τ.
pub fn check_connectivity(
    graph: &mut PoseGraph,
    params: &SaPgoParams,
    verify: &mut Verifier<'_>,
) -> Result<ConnectivityReport, SpectralError> {
    let (wg, _) = weighted(graph, &params.spectral, true);
    let mut f = fiedler(&wg)?;
    let lambda_before = f.value;
    let lambda_without_priors = if graph.position_priors.is_empty() {
        None
    } else {
        let (bare, _) = weighted(graph, &params.spectral, false);
        Some(fiedler(&bare)?.value)
    };
    let reference = path_fiedler(wg.n);
    let mut dec = Decisions {
        log: vec![format!(
            "lambda2 = {:.6e} ({}, {} vertices, {} edges): kappa = lambda2 / lambda2(chain of {}) = {:.3}, tau = {}",
            f.value,
            f.method,
            wg.n,
            wg.edges.len(),
            wg.n,
            f.value / reference,
            params.tau
        )],
        added: Vec::new(),
        rejected: Vec::new(),
        connected: graph
            .edges
            .iter()
            .map(|e| (e.from.min(e.to), e.from.max(e.to)))
            .collect(),
    };
    while f.value < params.tau * reference && dec.added.len() < params.max_added {
        let candidates = cut_candidates(graph, &f, &dec.connected, &dec.rejected);
        if candidates.is_empty() {
            dec.log.push("no candidate edge left across the cut".into());
            break;
        }
        let accepted_this_round = dec.propose(graph, params, verify, &candidates);
        if accepted_this_round == 0 && candidates.len() <= dec.rejected.len() {
            // Every candidate of this cut has been refused.
            let left = candidates
                .iter()
                .any(|c| !dec.rejected.contains(&(c.1, c.2)));
            if !left {
                dec.log
                    .push("every candidate across the cut was refused".into());
                break;
            }
        }
        let (wg_new, _) = weighted(graph, &params.spectral, true);
        f = fiedler(&wg_new)?;
        dec.log.push(format!(
            "lambda2 = {:.6e} (kappa {:.3}) after {} added edges",
            f.value,
            f.value / reference,
            dec.added.len()
        ));
    }
    let Decisions {
        mut added,
        rejected,
        mut log,
        ..
    } = dec;
    let (_, weights) = weighted(graph, &params.spectral, true);
    let n_old = graph.edges.len() - added.len();
    for (k, a) in added.iter_mut().enumerate() {
        a.2 = weights[n_old + k];
    }
    let kappa = f.value / reference;
    let passed = kappa >= params.tau;
    log.push(verdict(kappa, params.tau, f.value, passed));
    Ok(ConnectivityReport {
        lambda_before,
        lambda_without_priors,
        lambda_after: f.value,
        added,
        rejected,
        weights,
        reference,
        passed,
        log,
    })
}

/// SA-PGO: the connectivity check, then (only when it passes) Levenberg–Marquardt with every
/// edge's information scaled by its spectral confidence max(S_ij, floor). The graph keeps its
/// original information; its poses are updated.
pub fn sa_pgo(
    graph: &mut PoseGraph,
    params: &SaPgoParams,
    lm: &LmParams,
    verify: &mut Verifier<'_>,
) -> Result<(Option<LmReport>, ConnectivityReport), PgoError> {
    let report =
        check_connectivity(graph, params, verify).map_err(|e| PgoError::Cholesky(e.to_string()))?;
    if !report.passed {
        return Ok((None, report));
    }
    let mut scaled = graph.clone();
    for (e, w) in scaled.edges.iter_mut().zip(&report.weights) {
        e.information *= w.max(params.min_confidence);
    }
    let lm_report = optimize(&mut scaled, lm)?;
    for (v, s) in graph.vertices.iter_mut().zip(&scaled.vertices) {
        v.pose = s.pose;
    }
    Ok((Some(lm_report), report))
}

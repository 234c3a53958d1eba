//! The normal equations of the pose graph: their sparsity structure (one 6×6 block per pair
//! of joined variable vertices), its fill-reducing order and symbolic Cholesky analysis (done
//! once per graph structure), and the linearisation that fills in their values every iteration.

use super::factor::Factor;
use super::{Objective, PgoError, PoseGraph};
use faer::Side;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::perm::PermRef;
use faer::sparse::SymbolicSparseColMatRef;
use faer::sparse::linalg::SupernodalThreshold;
use faer::sparse::linalg::amd;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, SymbolicCholesky, SymmetricOrdering, factorize_symbolic_cholesky,
};
use nalgebra::{Matrix6, Vector6};
use rayon::prelude::*;
use std::collections::HashMap;

/// The sparsity structure of the normal equations, analysed once.
pub(super) struct System {
    /// Variable block of each vertex (None when fixed).
    pub(super) var: Vec<Option<usize>>,
    /// Number of scalar unknowns (six per variable block).
    pub(super) n: usize,
    /// Column pointers of the normal matrix's upper triangle (CSC).
    pub(super) col_ptr: Vec<usize>,
    /// Row indices of the normal matrix's upper triangle (CSC).
    pub(super) row_idx: Vec<usize>,
    /// Number of off-diagonal blocks in each block column.
    offdiag: Vec<usize>,
    pub(super) symbolic: SymbolicCholesky<usize>,
    /// The fill-reducing order of the scalar unknowns (forward, inverse).
    pub(super) order: (Vec<usize>, Vec<usize>),
    /// Where each factor (in [`PoseGraph::factors`] order) lands in the normal matrix.
    places: Vec<Place>,
    /// Per block column, the contributions that land in it, in factor order: (factor, part).
    by_column: Vec<Vec<(usize, Part)>>,
}

/// Which block of a factor's contribution lands in a block column.
#[derive(Debug, Clone, Copy)]
enum Part {
    /// JₐᵀΩJₐ and the gradient of the first vertex.
    A,
    /// J_bᵀΩJ_b and the gradient of the second vertex.
    B,
    /// JₐᵀΩJ_b in off-diagonal slot k, transposed when the first vertex is the later block.
    Off(usize, bool),
}

/// The symbolic Cholesky analysis of the normal matrix's pattern under `order`. The supernodal
/// factorisation always: faer's flop-ratio rule picks the simplicial one for graphs with little
/// fill (parking-garage), where the supernodal one, working on the dense 6×6 blocks, is about
/// twice as fast (and no slower on the others).
pub(super) fn analyse(
    pattern: SymbolicSparseColMatRef<'_, usize>,
    order: &(Vec<usize>, Vec<usize>),
) -> Result<SymbolicCholesky<usize>, PgoError> {
    let n = pattern.nrows();
    let ord = SymmetricOrdering::Custom(PermRef::new_checked(&order.0, &order.1, n));
    let params = CholeskySymbolicParams {
        supernodal_flop_ratio_threshold: SupernodalThreshold::FORCE_SUPERNODAL,
        ..Default::default()
    };
    factorize_symbolic_cholesky(pattern, Side::Upper, ord, params)
        .map_err(|e| PgoError::Cholesky(format!("{e:?}")))
}

/// The variable blocks of one factor's vertices in the normal matrix (None when fixed).
#[derive(Debug, Clone, Copy)]
struct Place {
    a: Option<usize>,
    b: Option<usize>,
}

/// One factor's contribution to the normal equations: JᵀΩJ blocks and Jᵀ Ω r.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Contribution {
    haa: Matrix6<f64>,
    hbb: Matrix6<f64>,
    hab: Matrix6<f64>,
    ga: Vector6<f64>,
    gb: Vector6<f64>,
}

/// Approximate-minimum-degree order of the block pattern (`rows[c]`: the blocks r < c joined
/// to block c), expanded to the scalar unknowns (six per block): forward and inverse.
fn block_amd_order(rows: &[Vec<usize>]) -> Result<(Vec<usize>, Vec<usize>), PgoError> {
    let nb = rows.len();
    let mut col_ptr = Vec::with_capacity(nb + 1);
    let mut row_idx = Vec::new();
    col_ptr.push(0);
    for (c, rs) in rows.iter().enumerate() {
        row_idx.extend_from_slice(rs);
        row_idx.push(c);
        col_ptr.push(row_idx.len());
    }
    let pattern = SymbolicSparseColMatRef::new_checked(nb, nb, &col_ptr, None, &row_idx);
    let (mut perm, mut perm_inv) = (vec![0usize; nb], vec![0usize; nb]);
    let mut mem = MemBuffer::new(amd::order_scratch::<usize>(nb, row_idx.len()));
    amd::order(
        &mut perm,
        &mut perm_inv,
        pattern,
        Default::default(),
        MemStack::new(&mut mem),
    )
    .map_err(|e| PgoError::Cholesky(format!("ordering: {e:?}")))?;
    let fwd: Vec<usize> = (0..6 * nb).map(|i| 6 * perm[i / 6] + i % 6).collect();
    let mut inv = vec![0usize; 6 * nb];
    for (i, &f) in fwd.iter().enumerate() {
        inv[f] = i;
    }
    Ok((fwd, inv))
}

impl System {
    pub(super) fn new(graph: &PoseGraph, held: &[bool]) -> Result<Self, PgoError> {
        let mut var = Vec::with_capacity(graph.vertices.len());
        let mut nb = 0;
        for (i, v) in graph.vertices.iter().enumerate() {
            if v.fixed || held[i] {
                var.push(None);
            } else {
                var.push(Some(nb));
                nb += 1;
            }
        }
        let mut rows: Vec<Vec<usize>> = vec![Vec::new(); nb];
        for f in graph.factors() {
            if let (a, Some(b)) = f.vertices()
                && let (Some(a), Some(b)) = (var[a], var[b])
                && a != b
            {
                rows[a.max(b)].push(a.min(b));
            }
        }
        let mut slot = HashMap::new();
        let mut offdiag = Vec::with_capacity(nb);
        for (c, rs) in rows.iter_mut().enumerate() {
            rs.sort_unstable();
            rs.dedup();
            for (k, &r) in rs.iter().enumerate() {
                slot.insert((r, c), k);
            }
            offdiag.push(rs.len());
        }
        let n = 6 * nb;
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::new();
        col_ptr.push(0);
        for (c, rs) in rows.iter().enumerate() {
            for jj in 0..6 {
                for &r in rs {
                    row_idx.extend(6 * r..6 * r + 6);
                }
                row_idx.extend(6 * c..=6 * c + jj);
                col_ptr.push(row_idx.len());
            }
        }
        let sym = SymbolicSparseColMatRef::new_checked(n, n, &col_ptr, None, &row_idx);
        // The fill-reducing order is computed on the block graph (one node per pose, 36× fewer
        // entries than the scalar pattern, the same fill, so a fraction of the analysis time)
        // and expanded to the six scalars of each block.
        let order = block_amd_order(&rows)?;
        let symbolic = analyse(sym, &order)?;
        let mut sys = Self {
            var,
            n,
            col_ptr,
            row_idx,
            offdiag,
            symbolic,
            order,
            places: Vec::new(),
            by_column: Vec::new(),
        };
        sys.places = graph
            .factors()
            .map(|f| {
                let (a, b) = f.vertices();
                Place {
                    a: sys.var[a],
                    b: b.and_then(|b| sys.var[b]),
                }
            })
            .collect();
        sys.by_column = vec![Vec::new(); nb];
        for (i, p) in sys.places.iter().enumerate() {
            if let Some(a) = p.a {
                sys.by_column[a].push((i, Part::A));
            }
            if let Some(b) = p.b {
                sys.by_column[b].push((i, Part::B));
            }
            // The off-diagonal block sits in the later block's column, at slot[(r, c)].
            if let (Some(a), Some(b)) = (p.a, p.b)
                && a != b
            {
                let k = slot[&(a.min(b), a.max(b))];
                sys.by_column[a.max(b)].push((i, Part::Off(k, a > b)));
            }
        }
        Ok(sys)
    }

    /// Adds a block to block column `c`, whose values are `col` (the six scalar columns of
    /// the block, contiguous in CSC order): the diagonal block's upper triangle (`k` None) or
    /// the off-diagonal block in slot `k`, transposed when the factor's first vertex is the
    /// later block.
    fn add_to_column(
        &self,
        col: &mut [f64],
        c: usize,
        k: Option<usize>,
        b: &Matrix6<f64>,
        t: bool,
    ) {
        let base = self.col_ptr[6 * c];
        for jj in 0..6 {
            let start = self.col_ptr[6 * c + jj] - base;
            match k {
                None => {
                    let start = start + 6 * self.offdiag[c];
                    for ii in 0..=jj {
                        col[start + ii] += b[(ii, jj)];
                    }
                }
                Some(k) => {
                    let start = start + 6 * k;
                    for ii in 0..6 {
                        col[start + ii] += if t { b[(jj, ii)] } else { b[(ii, jj)] };
                    }
                }
            }
        }
    }

    /// Index of the diagonal entry of scalar column j in `values`.
    pub(super) fn diag_index(&self, j: usize) -> usize {
        self.col_ptr[j + 1] - 1
    }
}

/// Linearisation: normal matrix values (upper, CSC order) and gradient. Each factor's blocks
/// are computed on its own (in parallel, into `scratch`), then each block column sums its
/// blocks in factor order, so the result does not depend on the thread count.
pub(super) fn linearize(
    graph: &PoseGraph,
    sys: &System,
    scratch: &mut Vec<Contribution>,
    values: &mut [f64],
    g: &mut [f64],
    objective: Objective,
) {
    let factors: Vec<&dyn Factor> = graph.factors().collect();
    scratch.resize(factors.len(), Contribution::default());
    scratch
        .par_iter_mut()
        .zip(factors.par_iter().zip(sys.places.par_iter()))
        .with_min_len(256)
        .for_each(|(out, (f, place))| {
            if place.a.is_none() && place.b.is_none() {
                return;
            }
            let (poses, np) = graph.poses_of(*f);
            let l = f.linearize(&poses[..np], objective);
            let r = l.residual;
            let s = (r.transpose() * l.information * r)[0];
            let (_, w) = f.robust().eval(s);
            let om = l.information * w;
            let (ja, jb) = (&l.jacobians[0], &l.jacobians[1]);
            let jao = ja.transpose() * om;
            out.haa = jao * ja;
            out.ga = jao * r;
            if place.b.is_some() {
                let jbo = jb.transpose() * om;
                out.hbb = jbo * jb;
                out.gb = jbo * r;
                out.hab = jao * jb;
            }
        });
    // Each block column's values are summed by one thread, in factor order.
    let mut columns: Vec<&mut [f64]> = Vec::with_capacity(sys.by_column.len());
    let mut rest = values;
    for c in 0..sys.by_column.len() {
        let (head, tail) = rest.split_at_mut(sys.col_ptr[6 * c + 6] - sys.col_ptr[6 * c]);
        columns.push(head);
        rest = tail;
    }
    columns
        .into_par_iter()
        .zip(g.par_chunks_mut(6))
        .zip(sys.by_column.par_iter())
        .enumerate()
        .with_min_len(64)
        .for_each(|(c, ((col, gc), parts))| {
            col.iter_mut().for_each(|v| *v = 0.0);
            gc.iter_mut().for_each(|v| *v = 0.0);
            for &(i, part) in parts {
                let x = &scratch[i];
                let (block, k, t, grad) = match part {
                    Part::A => (&x.haa, None, false, Some(&x.ga)),
                    Part::B => (&x.hbb, None, false, Some(&x.gb)),
                    Part::Off(k, t) => (&x.hab, Some(k), t, None),
                };
                sys.add_to_column(col, c, k, block, t);
                if let Some(grad) = grad {
                    gc.iter_mut().zip(grad.iter()).for_each(|(a, b)| *a += b);
                }
            }
        });
}

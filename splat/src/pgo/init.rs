//! Initial values for poor starts, and the graph's connected components.
//!
//! * [`init_odometry`]: a breadth-first spanning tree from each component's anchor (a fixed
//!   vertex, else its first vertex), edges taken in file order, poses composed along it.
//! * [`init_chordal`]: rotation first, as SE-Sync and GTSAM's `InitializePose3` do: the chordal
//!   relaxation min Σ wᵢⱼ ‖Rⱼ − Rᵢ Zᵢⱼ‖²_F with the anchors held, solved row by row (the three
//!   rows of every R decouple into the same sparse system), each 3×3 projected onto SO(3) by SVD;
//!   then translations by linear least squares on tⱼ − tᵢ = Rᵢ tᵢⱼ with those rotations.
//!   Weights are the mean diagonal of each edge's rotation and translation information.

use super::{PgoError, PoseGraph};
use crate::lie::Pose;
use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{SparseColMat, Triplet};
use faer::{Mat, Side};
use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use std::collections::{HashMap, VecDeque};

/// The connected components of the graph's two-vertex factors (vertex indices, each list in index order;
/// components ordered by their first vertex).
pub fn components(graph: &PoseGraph) -> Vec<Vec<usize>> {
    let n = graph.vertices.len();
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    for f in graph.factors() {
        if let (x, Some(y)) = f.vertices() {
            let (a, b) = (find(&mut parent, x), find(&mut parent, y));
            if a != b {
                parent[a.max(b)] = a.min(b);
            }
        }
    }
    let mut by_root: HashMap<usize, usize> = HashMap::new();
    let mut out: Vec<Vec<usize>> = Vec::new();
    for v in 0..n {
        let r = find(&mut parent, v);
        let k = *by_root.entry(r).or_insert_with(|| {
            out.push(Vec::new());
            out.len() - 1
        });
        out[k].push(v);
    }
    out
}

/// The anchor of each component: its first fixed vertex, else its first vertex.
fn anchors(graph: &PoseGraph) -> Vec<usize> {
    components(graph)
        .iter()
        .map(|c| {
            c.iter()
                .copied()
                .find(|&v| graph.vertices[v].fixed)
                .unwrap_or(c[0])
        })
        .collect()
}

/// Whether every vertex sits at the same pose (a file without initial values).
pub fn all_same_pose(graph: &PoseGraph) -> bool {
    let Some(first) = graph.vertices.first() else {
        return false;
    };
    graph.vertices.len() > 1
        && graph.vertices.iter().all(|v| {
            (v.pose.translation.vector - first.pose.translation.vector).norm() < 1e-12
                && v.pose.rotation.angle_to(&first.pose.rotation) < 1e-12
        })
}

/// Composes poses along a breadth-first spanning tree from each component's anchor.
pub fn init_odometry(graph: &mut PoseGraph) {
    let n = graph.vertices.len();
    let mut adj: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n];
    for (k, e) in graph.edges.iter().enumerate() {
        adj[e.from].push((e.to, k));
        adj[e.to].push((e.from, k));
    }
    let mut done = vec![false; n];
    for a in anchors(graph) {
        done[a] = true;
        let mut queue = VecDeque::from([a]);
        while let Some(i) = queue.pop_front() {
            for &(j, k) in &adj[i] {
                if done[j] {
                    continue;
                }
                let e = &graph.edges[k];
                // Z ≈ T_from⁻¹ T_to.
                let pose = if e.from == i {
                    graph.vertices[i].pose * e.measurement
                } else {
                    graph.vertices[i].pose * e.measurement.inverse()
                };
                graph.vertices[j].pose = pose;
                done[j] = true;
                queue.push_back(j);
            }
        }
    }
}

/// Solves the SPD system `h x = rhs` (h as summed triplets, n×n).
fn solve(n: usize, h: &HashMap<(usize, usize), f64>, rhs: Mat<f64>) -> Result<Mat<f64>, PgoError> {
    let trip: Vec<Triplet<usize, usize, f64>> = h
        .iter()
        .filter(|((r, c), _)| r >= c)
        .map(|(&(r, c), &v)| Triplet::new(r, c, v))
        .collect();
    let m = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &trip)
        .map_err(|e| PgoError::Cholesky(format!("{e:?}")))?;
    let sym = SymbolicLlt::try_new(m.symbolic(), Side::Lower)
        .map_err(|e| PgoError::Cholesky(format!("{e:?}")))?;
    let llt = Llt::try_new_with_symbolic(sym, m.as_ref(), Side::Lower)
        .map_err(|e| PgoError::Cholesky(format!("initialisation system: {e:?}")))?;
    let mut x = rhs;
    llt.solve_in_place(x.as_mut());
    Ok(x)
}

fn mean_diag(m: &nalgebra::Matrix6<f64>, off: usize) -> f64 {
    ((m[(off, off)] + m[(off + 1, off + 1)] + m[(off + 2, off + 2)]) / 3.0).max(1e-12)
}

/// The rotation of vertex `v` as a matrix.
fn rotation_of(g: &PoseGraph, v: usize) -> Matrix3<f64> {
    g.vertices[v]
        .pose
        .rotation
        .to_rotation_matrix()
        .into_inner()
}

/// The normal equations of the chordal rotation relaxation, row by row: unknown
/// x_v = (row r of R_v)ᵀ ∈ ℝ³ of each non-anchor vertex (`var`, `m` of them), residual
/// x_j − Zᵀ x_i; the three rows share the matrix and have one right-hand-side column each.
fn chordal_rotation_system(
    graph: &PoseGraph,
    var: &[usize],
    m: usize,
) -> (HashMap<(usize, usize), f64>, Mat<f64>) {
    let mut h: HashMap<(usize, usize), f64> = HashMap::new();
    let mut rhs = Mat::<f64>::zeros(3 * m, 3);
    for e in &graph.edges {
        let w = mean_diag(&e.information, 3);
        let zt = e
            .measurement
            .rotation
            .to_rotation_matrix()
            .into_inner()
            .transpose();
        // Blocks of the residual: +I on j, −Zᵀ on i.
        let blocks = [(e.to, Matrix3::identity()), (e.from, -zt)];
        for (a, ba) in &blocks {
            for (b, bb) in &blocks {
                let hab = ba.transpose() * bb * w;
                match (var[*a], var[*b]) {
                    (usize::MAX, _) => {}
                    (ia, usize::MAX) => {
                        // Known x_b moves to the right-hand side, for each row r of R_b.
                        let rb = rotation_of(graph, *b);
                        for r in 0..3 {
                            let xb = Vector3::new(rb[(r, 0)], rb[(r, 1)], rb[(r, 2)]);
                            let c = hab * xb;
                            for k in 0..3 {
                                rhs[(3 * ia + k, r)] -= c[k];
                            }
                        }
                    }
                    (ia, ib) => {
                        for p in 0..3 {
                            for q in 0..3 {
                                *h.entry((3 * ia + p, 3 * ib + q)).or_default() += hab[(p, q)];
                            }
                        }
                    }
                }
            }
        }
    }
    (h, rhs)
}

/// Every vertex's rotation: the anchors' own, the others' relaxed solution `x` projected onto
/// SO(3) by SVD.
fn project_rotations(
    graph: &PoseGraph,
    x: &Mat<f64>,
    is_anchor: &[bool],
    var: &[usize],
) -> Result<Vec<Matrix3<f64>>, PgoError> {
    let n = graph.vertices.len();
    let mut rotations = vec![Matrix3::identity(); n];
    for v in 0..n {
        if is_anchor[v] {
            rotations[v] = rotation_of(graph, v);
            continue;
        }
        let i = var[v];
        let raw = Matrix3::from_fn(|r, c| x[(3 * i + c, r)]);
        let svd = raw.svd(true, true);
        let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
            return Err(PgoError::Cholesky(
                "SVD of a chordal rotation failed".into(),
            ));
        };
        let mut d = Matrix3::identity();
        d[(2, 2)] = (u * vt).determinant().signum();
        rotations[v] = u * d * vt;
    }
    Ok(rotations)
}

/// The normal equations of the translations given the rotations: t_j − t_i = R_i t_ij, per
/// axis the same weighted Laplacian (one right-hand-side column per axis).
fn translation_system(
    graph: &PoseGraph,
    rotations: &[Matrix3<f64>],
    var: &[usize],
    m: usize,
) -> (HashMap<(usize, usize), f64>, Mat<f64>) {
    let mut h: HashMap<(usize, usize), f64> = HashMap::new();
    let mut rhs = Mat::<f64>::zeros(m, 3);
    for e in &graph.edges {
        let w = mean_diag(&e.information, 0);
        let d = rotations[e.from] * e.measurement.translation.vector;
        let (i, j) = (e.from, e.to);
        for (a, sa) in [(j, 1.0), (i, -1.0)] {
            if var[a] == usize::MAX {
                continue;
            }
            for k in 0..3 {
                rhs[(var[a], k)] += sa * w * d[k];
            }
            for (b, sb) in [(j, 1.0), (i, -1.0)] {
                if var[b] == usize::MAX {
                    let tb = graph.vertices[b].pose.translation.vector;
                    for k in 0..3 {
                        rhs[(var[a], k)] -= sa * sb * w * tb[k];
                    }
                } else {
                    *h.entry((var[a], var[b])).or_default() += sa * sb * w;
                }
            }
        }
    }
    (h, rhs)
}

/// Chordal (rotation-first) initialisation; anchors keep their poses.
pub fn init_chordal(graph: &mut PoseGraph) -> Result<(), PgoError> {
    let n = graph.vertices.len();
    let anchor_list = anchors(graph);
    let mut is_anchor = vec![false; n];
    for &a in &anchor_list {
        is_anchor[a] = true;
    }
    // Unknown index of each non-anchor vertex.
    let mut var = vec![usize::MAX; n];
    let mut m = 0;
    for v in 0..n {
        if !is_anchor[v] {
            var[v] = m;
            m += 1;
        }
    }
    if m == 0 {
        return Ok(());
    }
    let (h, rhs) = chordal_rotation_system(graph, &var, m);
    let x = solve(3 * m, &h, rhs)?;
    let rotations = project_rotations(graph, &x, &is_anchor, &var)?;
    let (h, rhs) = translation_system(graph, &rotations, &var, m);
    let t = solve(m, &h, rhs)?;
    for v in 0..n {
        if is_anchor[v] {
            continue;
        }
        let i = var[v];
        let r = Rotation3::from_matrix_unchecked(rotations[v]);
        graph.vertices[v].pose = Pose::from_parts(
            Translation3::new(t[(i, 0)], t[(i, 1)], t[(i, 2)]),
            UnitQuaternion::from_rotation_matrix(&r),
        );
    }
    Ok(())
}

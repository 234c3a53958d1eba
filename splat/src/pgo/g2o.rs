//! g2o's text format for pose graphs.
//!
//! SE(3): `VERTEX_SE3:QUAT id x y z qx qy qz qw`, `EDGE_SE3:QUAT i j x y z qx qy qz qw` followed by
//! the 21 upper-triangular entries of the 6×6 information matrix (row-major, [translation,
//! rotation] order). SE(2): `VERTEX_SE2 id x y θ`, `EDGE_SE2 i j dx dy dθ` followed by the 6
//! upper-triangular entries of the 3×3 information of [x, y, θ]; a planar graph is held in the
//! plane by information on z, roll and pitch as strong as its strongest entry, and written back
//! as SE(2). `FIX id` holds vertices. Quaternions are normalised on read; errors name the line.
//!
//! Files from public collections are read as g2o and GTSAM read them: an information matrix that
//! is not positive definite is repaired to the nearest SPD matrix (eigenvalues clamped to 1e-9 of
//! the largest) with one warning naming the lines, or refused under `strict`; duplicate edges are
//! kept as separate measurements, with a warning.

use super::{PgoError, PoseGraph, Robust};
use crate::lie::Pose;
use nalgebra::{
    Matrix3, Matrix6, Quaternion, SymmetricEigen, Translation3, UnitQuaternion, Vector3,
};
use std::collections::HashSet;
use std::fmt::Write as _;

/// A g2o parse error with its 1-based line number.
#[derive(Debug, thiserror::Error)]
#[error("g2o line {line}: {message}")]
pub struct G2oError {
    /// Line number.
    pub line: usize,
    /// What was wrong.
    pub message: String,
}

/// How to read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReadOptions {
    /// Robust kernel of every edge.
    pub robust: Robust,
    /// Refuse information matrices that are not positive definite instead of repairing them.
    pub strict: bool,
}

impl Default for ReadOptions {
    fn default() -> Self {
        Self {
            robust: Robust::None,
            strict: false,
        }
    }
}

/// What reading found besides the graph.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReadReport {
    /// The file was SE(2) (`VERTEX_SE2`/`EDGE_SE2`).
    pub planar: bool,
    /// Lines whose information matrix was repaired to the nearest SPD matrix.
    pub repaired: Vec<usize>,
    /// Lines of edges that repeat an earlier edge's vertex pair.
    pub duplicates: Vec<usize>,
    /// One sentence per kind of problem, for the user.
    pub warnings: Vec<String>,
}

fn lines_text(lines: &[usize]) -> String {
    let shown: Vec<String> = lines.iter().take(10).map(usize::to_string).collect();
    if lines.len() > 10 {
        format!("{} and {} more", shown.join(", "), lines.len() - 10)
    } else {
        shown.join(", ")
    }
}

/// The nearest symmetric positive-definite matrix to the symmetric part of `m` (Frobenius):
/// eigenvalues clamped to 1e-9 of the largest; None when no eigenvalue is positive.
pub fn nearest_spd(m: &Matrix6<f64>) -> Option<Matrix6<f64>> {
    let sym = (m + m.transpose()) * 0.5;
    let e = SymmetricEigen::new(sym);
    let top = e.eigenvalues.max();
    if !(top > 0.0 && top.is_finite()) {
        return None;
    }
    let clamped = e.eigenvalues.map(|l| l.max(1e-9 * top));
    Some(e.eigenvectors * Matrix6::from_diagonal(&clamped) * e.eigenvectors.transpose())
}

fn err(line: usize, message: impl Into<String>) -> G2oError {
    G2oError {
        line,
        message: message.into(),
    }
}

fn numbers(line: usize, parts: &[&str], n: usize, what: &str) -> Result<Vec<f64>, G2oError> {
    if parts.len() != n {
        return Err(err(
            line,
            format!("{what} needs {n} numbers, found {}", parts.len()),
        ));
    }
    parts
        .iter()
        .map(|p| {
            p.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| err(line, format!("`{p}` is not a finite number")))
        })
        .collect()
}

fn pose_from(line: usize, v: &[f64]) -> Result<Pose, G2oError> {
    let q = Quaternion::new(v[6], v[3], v[4], v[5]);
    let norm = q.norm();
    if norm < 1e-9 {
        return Err(err(line, "zero quaternion"));
    }
    // Quaternions that are unit to rounding are kept bit for bit (so write -> read is exact);
    // others are normalised.
    let q = if (norm - 1.0).abs() < 1e-12 {
        UnitQuaternion::new_unchecked(q)
    } else {
        UnitQuaternion::from_quaternion(q)
    };
    Ok(Pose::from_parts(Translation3::new(v[0], v[1], v[2]), q))
}

fn id(line: usize, s: &str) -> Result<usize, G2oError> {
    s.parse()
        .map_err(|_| err(line, format!("`{s}` is not a vertex id")))
}

/// Parses a g2o file (SE(3) or SE(2)) with default options (repairing, no warnings
/// returned). Edges get the given robust kernel.
pub fn read(text: &str, robust: Robust) -> Result<PoseGraph, G2oError> {
    read_with(
        text,
        &ReadOptions {
            robust,
            strict: false,
        },
    )
    .map(|(g, _)| g)
}

fn info_upper<const N: usize>(v: &[f64]) -> nalgebra::SMatrix<f64, N, N> {
    let mut info = nalgebra::SMatrix::<f64, N, N>::zeros();
    let mut k = 0;
    for r in 0..N {
        for c in r..N {
            info[(r, c)] = v[k];
            info[(c, r)] = v[k];
            k += 1;
        }
    }
    info
}

fn planar_pose(x: f64, y: f64, theta: f64) -> Pose {
    Pose::from_parts(
        Translation3::new(x, y, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta),
    )
}

/// The 6×6 information of a planar edge: [x, y, θ] from the file; z, roll and pitch held with
/// the strongest of its entries.
fn planar_information(i3: &Matrix3<f64>) -> Matrix6<f64> {
    let hold = i3.abs().max().max(1.0);
    let mut m = Matrix6::zeros();
    // Our order is [tx, ty, tz, rx, ry, rz]; the file's [x, y, θ] map to indices 0, 1, 5.
    let map = [0usize, 1, 5];
    for r in 0..3 {
        for c in 0..3 {
            m[(map[r], map[c])] = i3[(r, c)];
        }
    }
    for k in [2usize, 3, 4] {
        m[(k, k)] = hold;
    }
    m
}

/// An edge record as read: line, vertex ids, measurement, information.
type EdgeRecord = (usize, usize, usize, Pose, Matrix6<f64>);

/// What the first pass over the lines collects: the vertices (already in the graph), the edge
/// and FIX records (resolved once every vertex is known), and the first line of each pose
/// kind.
struct Records {
    graph: PoseGraph,
    edges: Vec<EdgeRecord>,
    fixed: Vec<(usize, usize)>,
    se3: Option<usize>,
    se2: Option<usize>,
}

impl Records {
    /// A `VERTEX_SE3:QUAT` or `VERTEX_SE2` record.
    fn vertex(&mut self, line: usize, tag: &str, rest: &[&str]) -> Result<(), G2oError> {
        let Some((&vid, rest)) = rest.split_first() else {
            return Err(err(line, format!("{tag} without an id")));
        };
        let pose = if tag == "VERTEX_SE2" {
            self.se2.get_or_insert(line);
            let v = numbers(line, rest, 3, tag)?;
            planar_pose(v[0], v[1], v[2])
        } else {
            self.se3.get_or_insert(line);
            let v = numbers(line, rest, 7, tag)?;
            pose_from(line, &v)?
        };
        self.graph
            .add_vertex(id(line, vid)?, pose)
            .map_err(|e| err(line, e.to_string()))?;
        Ok(())
    }

    /// An `EDGE_SE3:QUAT` or `EDGE_SE2` record.
    fn edge(&mut self, line: usize, tag: &str, rest: &[&str]) -> Result<(), G2oError> {
        if rest.len() < 2 {
            return Err(err(line, format!("{tag} without vertex ids")));
        }
        let (a, b) = (id(line, rest[0])?, id(line, rest[1])?);
        let (z, info) = if tag == "EDGE_SE2" {
            self.se2.get_or_insert(line);
            let v = numbers(line, &rest[2..], 9, tag)?;
            (
                planar_pose(v[0], v[1], v[2]),
                planar_information(&info_upper::<3>(&v[3..])),
            )
        } else {
            self.se3.get_or_insert(line);
            let v = numbers(line, &rest[2..], 28, tag)?;
            (pose_from(line, &v)?, info_upper::<6>(&v[7..]))
        };
        self.edges.push((line, a, b, z, info));
        Ok(())
    }
}

/// The first pass: every record of the file, vertices added to the graph.
fn parse_records(text: &str) -> Result<Records, G2oError> {
    let mut rec = Records {
        graph: PoseGraph::new(),
        edges: Vec::new(),
        fixed: Vec::new(),
        se3: None,
        se2: None,
    };
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let parts: Vec<&str> = raw.split_whitespace().collect();
        let Some((&tag, rest)) = parts.split_first() else {
            continue;
        };
        if tag.starts_with('#') {
            continue;
        }
        match tag {
            "VERTEX_SE3:QUAT" | "VERTEX_SE2" => rec.vertex(line, tag, rest)?,
            "EDGE_SE3:QUAT" | "EDGE_SE2" => rec.edge(line, tag, rest)?,
            "FIX" => {
                for s in rest {
                    rec.fixed.push((line, id(line, s)?));
                }
            }
            other => {
                return Err(err(
                    line,
                    format!("unsupported record `{other}` (SE(3) and SE(2) pose graphs are read)"),
                ));
            }
        }
    }
    Ok(rec)
}

/// Adds the edge records to `graph`, repairing (or, when strict, refusing) information
/// matrices that are not SPD and noting repeated vertex pairs.
fn add_edges(
    graph: &mut PoseGraph,
    edges: Vec<EdgeRecord>,
    opts: &ReadOptions,
    report: &mut ReadReport,
) -> Result<(), G2oError> {
    let mut seen = HashSet::new();
    for (line, a, b, z, mut info) in edges {
        let ia = graph
            .index_of(a)
            .ok_or_else(|| err(line, format!("edge to unknown vertex {a}")))?;
        let ib = graph
            .index_of(b)
            .ok_or_else(|| err(line, format!("edge to unknown vertex {b}")))?;
        if !super::is_spd(&info) {
            if opts.strict {
                return Err(err(
                    line,
                    "information matrix is not symmetric positive definite (--strict refuses it)",
                ));
            }
            info = nearest_spd(&info).ok_or_else(|| {
                err(
                    line,
                    "information matrix has no positive eigenvalue; nothing to repair",
                )
            })?;
            report.repaired.push(line);
        }
        if !seen.insert((ia.min(ib), ia.max(ib))) {
            report.duplicates.push(line);
        }
        graph
            .add_edge(ia, ib, z, info, opts.robust)
            .map_err(|e: PgoError| err(line, e.to_string()))?;
    }
    Ok(())
}

/// The report's warnings about repaired matrices and repeated edges.
fn add_warnings(report: &mut ReadReport) {
    if !report.repaired.is_empty() {
        report.warnings.push(format!(
            "{} information matrices were not positive definite (lines {}): repaired to the nearest SPD matrix by eigenvalue clamping (--strict refuses them)",
            report.repaired.len(),
            lines_text(&report.repaired)
        ));
    }
    if !report.duplicates.is_empty() {
        report.warnings.push(format!(
            "{} edges repeat an earlier edge's vertex pair (lines {}): kept as separate measurements",
            report.duplicates.len(),
            lines_text(&report.duplicates)
        ));
    }
}

/// Parses a g2o file (SE(3) or SE(2)); returns the graph and what was repaired or noticed.
pub fn read_with(text: &str, opts: &ReadOptions) -> Result<(PoseGraph, ReadReport), G2oError> {
    let mut report = ReadReport::default();
    let Records {
        mut graph,
        edges,
        fixed,
        se3,
        se2,
    } = parse_records(text)?;
    if let (Some(a), Some(b)) = (se3, se2) {
        return Err(err(
            a.max(b),
            format!("the file mixes SE(3) records (line {a}) and SE(2) records (line {b})"),
        ));
    }
    report.planar = se2.is_some();
    add_edges(&mut graph, edges, opts, &mut report)?;
    for (line, f) in fixed {
        let i = graph
            .index_of(f)
            .ok_or_else(|| err(line, format!("FIX of unknown vertex {f}")))?;
        graph.vertices[i].fixed = true;
    }
    add_warnings(&mut report);
    Ok((graph, report))
}

fn push_pose(out: &mut String, p: &Pose) {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    let _ = write!(
        out,
        "{:e} {:e} {:e} {:e} {:e} {:e} {:e}",
        t.x, t.y, t.z, q.i, q.j, q.k, q.w
    );
}

/// Writes a planar graph as SE(2): x, y and the yaw of each pose; [x, y, θ] information.
pub fn write_se2(graph: &PoseGraph) -> String {
    let mut out = String::new();
    let planar = |p: &Pose| {
        let (_, _, yaw) = p.rotation.euler_angles();
        (p.translation.vector.x, p.translation.vector.y, yaw)
    };
    for v in &graph.vertices {
        let (x, y, t) = planar(&v.pose);
        let _ = writeln!(out, "VERTEX_SE2 {} {x:e} {y:e} {t:e}", v.id);
    }
    let map = [0usize, 1, 5];
    for e in &graph.edges {
        let (x, y, t) = planar(&e.measurement);
        let _ = write!(
            out,
            "EDGE_SE2 {} {} {x:e} {y:e} {t:e}",
            graph.vertices[e.from].id, graph.vertices[e.to].id
        );
        for r in 0..3 {
            for c in r..3 {
                let _ = write!(out, " {:e}", e.information[(map[r], map[c])]);
            }
        }
        out.push('\n');
    }
    for v in graph.vertices.iter().filter(|v| v.fixed) {
        let _ = writeln!(out, "FIX {}", v.id);
    }
    out
}

/// Writes a graph in g2o format (shortest round-trip number formatting: read ∘ write = id).
pub fn write(graph: &PoseGraph) -> String {
    let mut out = String::new();
    for v in &graph.vertices {
        let _ = write!(out, "VERTEX_SE3:QUAT {} ", v.id);
        push_pose(&mut out, &v.pose);
        out.push('\n');
    }
    for e in &graph.edges {
        let _ = write!(
            out,
            "EDGE_SE3:QUAT {} {} ",
            graph.vertices[e.from].id, graph.vertices[e.to].id
        );
        push_pose(&mut out, &e.measurement);
        for r in 0..6 {
            for c in r..6 {
                let _ = write!(out, " {:e}", e.information[(r, c)]);
            }
        }
        out.push('\n');
    }
    for v in graph.vertices.iter().filter(|v| v.fixed) {
        let _ = writeln!(out, "FIX {}", v.id);
    }
    out
}

//! g2o's text format for SE(3) pose graphs: `VERTEX_SE3:QUAT id x y z qx qy qz qw`,
//! `EDGE_SE3:QUAT i j x y z qx qy qz qw` followed by the 21 upper-triangular entries of the 6×6
//! information matrix (row-major, [translation, rotation] order), and `FIX id`. Quaternions are
//! normalised on read; errors name the line.

use super::{PgoError, PoseGraph, Robust};
use crate::lie::Pose;
use nalgebra::{Matrix6, Quaternion, Translation3, UnitQuaternion};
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

/// Parses a g2o SE(3) file. Edges get the given robust kernel.
pub fn read(text: &str, robust: Robust) -> Result<PoseGraph, G2oError> {
    let mut graph = PoseGraph::new();
    let mut edges = Vec::new();
    let mut fixed = Vec::new();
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
            "VERTEX_SE3:QUAT" => {
                let Some((&vid, rest)) = rest.split_first() else {
                    return Err(err(line, "VERTEX_SE3:QUAT without an id"));
                };
                let v = numbers(line, rest, 7, "VERTEX_SE3:QUAT")?;
                graph
                    .add_vertex(id(line, vid)?, pose_from(line, &v)?)
                    .map_err(|e| err(line, e.to_string()))?;
            }
            "EDGE_SE3:QUAT" => {
                if rest.len() < 2 {
                    return Err(err(line, "EDGE_SE3:QUAT without vertex ids"));
                }
                let (a, b) = (id(line, rest[0])?, id(line, rest[1])?);
                let v = numbers(line, &rest[2..], 28, "EDGE_SE3:QUAT")?;
                let z = pose_from(line, &v)?;
                let mut info = Matrix6::zeros();
                let mut k = 7;
                for r in 0..6 {
                    for c in r..6 {
                        info[(r, c)] = v[k];
                        info[(c, r)] = v[k];
                        k += 1;
                    }
                }
                edges.push((line, a, b, z, info));
            }
            "FIX" => {
                for s in rest {
                    fixed.push((line, id(line, s)?));
                }
            }
            other => {
                return Err(err(
                    line,
                    format!("unsupported record `{other}` (only SE(3) graphs are read)"),
                ));
            }
        }
    }
    for (line, a, b, z, info) in edges {
        let ia = graph
            .index_of(a)
            .ok_or_else(|| err(line, format!("edge to unknown vertex {a}")))?;
        let ib = graph
            .index_of(b)
            .ok_or_else(|| err(line, format!("edge to unknown vertex {b}")))?;
        graph
            .add_edge(ia, ib, z, info, robust)
            .map_err(|e: PgoError| err(line, e.to_string()))?;
    }
    for (line, f) in fixed {
        let i = graph
            .index_of(f)
            .ok_or_else(|| err(line, format!("FIX of unknown vertex {f}")))?;
        graph.vertices[i].fixed = true;
    }
    Ok(graph)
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

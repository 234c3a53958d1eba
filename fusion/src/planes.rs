//! Planes of the two maps and their correspondence.
//!
//! - The Gaussian map's planes: sequential RANSAC over the Gaussian means (opaque ones only),
//!   each hypothesis from three points, scored by the inliers within `threshold`; the winner
//!   is refitted by least squares (the smallest principal axis of its inliers), its inliers
//!   are removed, and the search repeats until no plane keeps `min_inliers`. Deterministic
//!   (seeded).
//! - A virtual anchor's plane: a first-order VA v of the physical anchor a is a's mirror image
//!   in a wall, so the wall is the perpendicular bisector of a and v: normal (v − a)/‖v − a‖
//!   through (a + v)/2 ([`plane_of_va`]); a second-order VA is a's image in two walls in turn.
//! - VA refinement ([`refine_vas`]): each detected VA is matched to the nearest mirror image of
//!   its PA in one visual plane (first order) or in two in turn (second order); within the gate
//!   it moves to that image, with the plane fit's uncertainty.

use crate::align::Plane;
use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use serde::{Deserialize, Serialize};

/// Options of the plane fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneFitParams {
    /// Inlier distance, metres.
    pub threshold: f64,
    /// Fewest inliers of a plane, as a fraction of the points.
    pub min_fraction: f64,
    /// Planes at most.
    pub max_planes: usize,
    /// RANSAC hypotheses per plane.
    pub hypotheses: usize,
    /// Points used to score hypotheses at most (an even subsample).
    pub score_sample: usize,
    /// Seed.
    pub seed: u64,
}

impl Default for PlaneFitParams {
    fn default() -> Self {
        Self {
            threshold: 0.01,
            min_fraction: 0.03,
            max_planes: 8,
            hypotheses: 400,
            score_sample: 6000,
            seed: 1,
        }
    }
}

/// A plane fitted to the map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FittedPlane {
    /// Unit normal.
    pub normal: [f64; 3],
    /// Offset: normal · x = offset.
    pub offset: f64,
    /// Inlier points.
    pub inliers: usize,
    /// RMS distance of the inliers, metres.
    pub rms: f64,
    /// Centroid of the inliers.
    pub centroid: [f64; 3],
    /// Standard deviation of the normal (radians) and the offset (metres) of the least-squares
    /// fit, from the inliers' spread.
    pub normal_std: f64,
    /// See `normal_std`.
    pub offset_std: f64,
}

impl FittedPlane {
    /// As a [`Plane`].
    pub fn plane(&self) -> Plane {
        Plane {
            normal: Vector3::from(self.normal),
            offset: self.offset,
        }
    }
}

/// The RANSAC's sample draws: the workspace's LCG ([`splat::rng::Lcg`]) seeded from the fit's
/// seed, whose top 31 bits pick the points.
struct SampleDraws(splat::rng::Lcg);

impl SampleDraws {
    fn new(seed: u64) -> Self {
        Self(splat::rng::Lcg::new(
            seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1,
        ))
    }

    /// A draw in `0..k`.
    fn below(&mut self, k: u64) -> usize {
        (self.0.next_u31() % k) as usize
    }
}

/// Least-squares plane of `pts`: (plane, rms, centroid, normal std, offset std).
fn refit(pts: &[Vector3<f64>]) -> Option<(Plane, f64, Vector3<f64>, f64, f64)> {
    if pts.len() < 3 {
        return None;
    }
    let n = pts.len() as f64;
    let c = pts.iter().sum::<Vector3<f64>>() / n;
    let mut m = Matrix3::zeros();
    for p in pts {
        let d = p - c;
        m += d * d.transpose();
    }
    let e = SymmetricEigen::new(m / n);
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|a, b| e.eigenvalues[*a].total_cmp(&e.eigenvalues[*b]));
    let normal = e.eigenvectors.column(idx[0]).into_owned().normalize();
    let l0 = e.eigenvalues[idx[0]].max(0.0);
    let l1 = e.eigenvalues[idx[1]].max(1e-12);
    let rms = l0.sqrt();
    // The normal's uncertainty: residual spread over the in-plane extent, per √n.
    let normal_std = (l0 / l1).sqrt() / n.sqrt();
    let offset_std = rms / n.sqrt();
    Some((Plane::through(c, normal), rms, c, normal_std, offset_std))
}

/// Fits planes to `points` (sequential RANSAC, see the module documentation), largest first.
pub fn fit_planes(points: &[Vector3<f64>], params: &PlaneFitParams) -> Vec<FittedPlane> {
    let mut remaining: Vec<Vector3<f64>> = points.to_vec();
    let min_inliers = ((params.min_fraction * points.len() as f64).ceil() as usize).max(30);
    let mut out = Vec::new();
    let mut draws = SampleDraws::new(params.seed);
    while out.len() < params.max_planes && remaining.len() >= min_inliers {
        let step = (remaining.len() / params.score_sample.max(1)).max(1);
        let sample: Vec<&Vector3<f64>> = remaining.iter().step_by(step).collect();
        let need = (min_inliers / step).max(3);
        let mut best: Option<(usize, Plane)> = None;
        for _ in 0..params.hypotheses {
            let k = remaining.len() as u64;
            let a = remaining[draws.below(k)];
            let b = remaining[draws.below(k)];
            let c = remaining[draws.below(k)];
            let n = (b - a).cross(&(c - a));
            if n.norm() < 1e-6 {
                continue;
            }
            let pl = Plane::through(a, n);
            let score = sample
                .iter()
                .filter(|p| pl.distance(p).abs() < params.threshold)
                .count();
            if best.as_ref().is_none_or(|(s, _)| score > *s) {
                best = Some((score, pl));
            }
        }
        let Some((score, mut pl)) = best else { break };
        if score < need {
            break;
        }
        // Two refits on the full set: inliers of the hypothesis, then of the refitted plane.
        let mut fit = None;
        for _ in 0..2 {
            let inl: Vec<Vector3<f64>> = remaining
                .iter()
                .filter(|p| pl.distance(p).abs() < params.threshold)
                .copied()
                .collect();
            match refit(&inl) {
                Some(f) => {
                    pl = f.0;
                    fit = Some((f, inl.len()));
                }
                None => break,
            }
        }
        let Some(((plane, rms, c, ns, os), count)) = fit else {
            break;
        };
        if count < min_inliers {
            break;
        }
        remaining.retain(|p| plane.distance(p).abs() >= params.threshold);
        out.push(FittedPlane {
            normal: plane.normal.into(),
            offset: plane.offset,
            inliers: count,
            rms,
            centroid: c.into(),
            normal_std: ns,
            offset_std: os,
        });
    }
    out
}

/// `fp` refitted to the points of `points` within `threshold` of it, three times over (each
/// time to the inliers of the last fit): a wide RANSAC threshold takes in a thin object on the
/// plane (a painting on a wall, a rug on the floor) and tilts the fit by its share (room0
/// 160×91, wall_y0 from one keyframe: 0.4–0.9° off at 1.5 cm); a tight one, once the plane is
/// close, leaves it out. None when too few points stay.
pub fn tightened(fp: &FittedPlane, points: &[Vector3<f64>], threshold: f64) -> Option<FittedPlane> {
    let mut plane = fp.plane();
    let mut out = None;
    for _ in 0..3 {
        let inl: Vec<Vector3<f64>> = points
            .iter()
            .filter(|p| plane.distance(p).abs() < threshold)
            .copied()
            .collect();
        let (pl, rms, c, ns, os) = refit(&inl)?;
        let pl = if pl.normal.dot(&plane.normal) < 0.0 {
            pl.flipped()
        } else {
            pl
        };
        plane = pl;
        out = Some(FittedPlane {
            normal: pl.normal.into(),
            offset: pl.offset,
            inliers: inl.len(),
            rms,
            centroid: c.into(),
            normal_std: ns,
            offset_std: os,
        });
    }
    out.filter(|f| f.inliers * 2 >= fp.inliers)
}

/// Whether `plane` bounds the points seen from the origin (a camera's frame): at most one in
/// two hundred of `points` lies beyond it, further than `beyond` on the side away from the
/// origin. A wall, the floor or the ceiling bounds the room; a piece of furniture has
/// the room behind it.
pub fn is_boundary(plane: &Plane, points: &[Vector3<f64>], beyond: f64) -> bool {
    let side = -plane.offset.signum();
    let beyond = points
        .iter()
        .filter(|p| plane.distance(p) * side < -beyond)
        .count();
    !points.is_empty() && beyond * 200 <= points.len()
}

/// The wall plane that a first-order VA `va` of the physical anchor `pa` mirrors in: the
/// perpendicular bisector of pa and va, its normal pointing from pa towards va (out of the
/// room).
pub fn plane_of_va(pa: &Vector3<f64>, va: &Vector3<f64>) -> Option<Plane> {
    let d = va - pa;
    (d.norm() > 1e-9).then(|| Plane::through(0.5 * (pa + va), d))
}

/// One refined VA.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RefinedVa {
    /// Physical anchor.
    pub pa: usize,
    /// Id in the radio filter.
    pub id: u64,
    /// Existence probability.
    pub existence: f64,
    /// The radio filter's estimate.
    pub radio_position: [f64; 3],
    /// The radio filter's covariance (row-major 3×3).
    pub radio_covariance: [f64; 9],
    /// The fused position: the mirror image in the matched plane(s), or the radio estimate.
    pub position: [f64; 3],
    /// Reflection order of the match (1 or 2), None when unmatched.
    pub order: Option<usize>,
    /// Indices of the matched planes (in reflection order: a → planes[0] → planes[1]).
    pub planes: Vec<usize>,
    /// Distance between the radio estimate and the mirror image, metres.
    pub correction: f64,
}

/// Options of [`refine_vas`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineParams {
    /// Largest distance from the radio estimate to a mirror image, metres.
    pub gate: f64,
    /// ... also at most this many standard deviations of the radio estimate (the root of the
    /// covariance's largest eigenvalue).
    pub gate_sigma: f64,
    /// Consider second-order images.
    pub second_order: bool,
    /// A point inside the room (e.g. the start position): a plane mirrors a PA only when the
    /// PA lies on this point's side of it, at least 5 cm away (a wall the PA sits behind or
    /// on makes no image), and a plane with a parallel one (within 5°) at most 10 cm further
    /// out is a thin object on that wall (a rug on the floor, a painting on a wall), not the
    /// reflector. None: every plane.
    pub inside: Option<Vector3<f64>>,
}

impl Default for RefineParams {
    fn default() -> Self {
        Self {
            gate: 0.5,
            gate_sigma: f64::INFINITY,
            second_order: true,
            inside: None,
        }
    }
}

/// A VA of the radio map as the refinement takes it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RadioVa {
    /// Physical anchor index.
    pub pa: usize,
    /// Filter id.
    pub id: u64,
    /// Existence.
    pub existence: f64,
    /// Position, world frame.
    pub position: Vector3<f64>,
    /// Covariance, row-major.
    pub covariance: [f64; 9],
}

/// Whether `p` and `q` are one plane: normals within `max_angle` (radians, either sign) and
/// offsets (with `q` turned to agree with `p`) within `max_offset` metres.
pub fn same_plane(p: &Plane, q: &Plane, max_angle: f64, max_offset: f64) -> bool {
    p.angle_to(q) <= max_angle
        && (p.offset - q.offset * p.normal.dot(&q.normal).signum()).abs() <= max_offset
}

/// Planes this close in angle (degrees) ...
const SAME_WALL_DEG: f64 = 5.0;
/// ... and in offset (metres) are one wall, or a thin object on it (a rug, a painting).
const SAME_WALL_OFFSET: f64 = 0.1;

/// The index of a plane of `planes` parallel to `p` (within 5°) and at most 10 cm further from
/// the room point `inside` on the same side: the wall that `p` (a rug, a painting) lies on.
pub fn outer_parallel(p: &Plane, planes: &[Plane], inside: &Vector3<f64>) -> Option<usize> {
    let dp = p.distance(inside).abs();
    planes.iter().position(|q| {
        let dq = q.distance(inside).abs();
        let same_side = p.normal.dot(&q.normal) * p.distance(inside) * q.distance(inside) > 0.0;
        p.angle_to(q) <= SAME_WALL_DEG.to_radians()
            && same_side
            && dq > dp + 1e-3
            && dq <= dp + SAME_WALL_OFFSET
    })
}

/// Of `candidates`, the outermost plane (furthest from the room point `inside`) of the same
/// wall as `p` (within 5° and 10 cm of it), with its normal turned to agree with `p`'s: the
/// wall itself rather than a rug or a painting on it.
pub fn outermost_same_wall(
    p: &Plane,
    candidates: &[Plane],
    inside: &Vector3<f64>,
) -> Option<Plane> {
    candidates
        .iter()
        .filter(|d| d.angle_to(p) <= SAME_WALL_DEG.to_radians())
        .map(|d| {
            if d.normal.dot(&p.normal) < 0.0 {
                d.flipped()
            } else {
                *d
            }
        })
        .filter(|d| (d.offset - p.offset).abs() <= SAME_WALL_OFFSET)
        .max_by(|x, y| {
            x.distance(inside)
                .abs()
                .total_cmp(&y.distance(inside).abs())
        })
}

/// Refines each VA against the mirror images of its PA in the planes (all in the world frame).
pub fn refine_vas(
    vas: &[RadioVa],
    pas: &[Vector3<f64>],
    planes: &[Plane],
    params: &RefineParams,
) -> Vec<RefinedVa> {
    let shadowed: Vec<bool> = planes
        .iter()
        .map(|p| {
            params
                .inside
                .is_some_and(|c| outer_parallel(p, planes, &c).is_some())
        })
        .collect();
    vas.iter()
        .map(|v| {
            let a = pas[v.pa];
            // A plane reflects a source on the room's side of it (and not on it).
            let reflects = |p: &Plane, src: &Vector3<f64>| match params.inside {
                Some(c) => {
                    let d = p.distance(src);
                    d.abs() >= 0.05 && d * p.distance(&c) > 0.0
                }
                None => true,
            };
            let mut cands: Vec<(Vector3<f64>, Vec<usize>)> = Vec::new();
            for (i, p) in planes.iter().enumerate() {
                if shadowed[i] || !reflects(p, &a) {
                    continue;
                }
                let m1 = p.mirror(&a);
                cands.push((m1, vec![i]));
                if params.second_order {
                    for (j, q) in planes.iter().enumerate() {
                        // The second wall sees the first image from the room's side: the
                        // image lies behind the first wall, so the room point's side of the
                        // second wall is what the image must be away from.
                        if j != i
                            && !shadowed[j]
                            && p.angle_to(q) > 10f64.to_radians()
                            && reflects(q, &a)
                        {
                            cands.push((q.mirror(&m1), vec![i, j]));
                        }
                    }
                }
            }
            let cov = Matrix3::from_row_slice(&v.covariance);
            let sigma = SymmetricEigen::new(cov).eigenvalues.max().max(0.0).sqrt();
            let gate = params.gate.min(params.gate_sigma * sigma.max(0.05));
            let best = cands
                .iter()
                .map(|(m, idx)| ((m - v.position).norm(), m, idx))
                .filter(|(d, _, _)| *d <= gate)
                .min_by(|x, y| x.0.total_cmp(&y.0).then(x.2.len().cmp(&y.2.len())));
            match best {
                Some((d, m, idx)) => RefinedVa {
                    pa: v.pa,
                    id: v.id,
                    existence: v.existence,
                    radio_position: v.position.into(),
                    radio_covariance: v.covariance,
                    position: (*m).into(),
                    order: Some(idx.len()),
                    planes: idx.clone(),
                    correction: d,
                },
                None => RefinedVa {
                    pa: v.pa,
                    id: v.id,
                    existence: v.existence,
                    radio_position: v.position.into(),
                    radio_covariance: v.covariance,
                    position: v.position.into(),
                    order: None,
                    planes: Vec::new(),
                    correction: 0.0,
                },
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn va_plane_against_hand_computed_mirrors() {
        // PA at (1, 2, 2.5) in a room whose wall x = 4 mirrors it to (7, 2, 2.5), and whose
        // floor z = 0 mirrors it to (1, 2, -2.5).
        let pa = Vector3::new(1.0, 2.0, 2.5);
        let wall = plane_of_va(&pa, &Vector3::new(7.0, 2.0, 2.5)).expect("plane");
        assert_eq!(wall.normal, Vector3::new(1.0, 0.0, 0.0));
        assert_eq!(wall.offset, 4.0);
        let floor = plane_of_va(&pa, &Vector3::new(1.0, 2.0, -2.5)).expect("plane");
        assert_eq!(floor.normal, Vector3::new(0.0, 0.0, -1.0));
        assert_eq!(floor.offset, 0.0);
        // A slanted wall through (0, 0, 0) with normal (1, 1, 0)/√2: the mirror of (1, 2, 2.5)
        // is (-2, -1, 2.5).
        let slant = Plane::through(Vector3::zeros(), Vector3::new(1.0, 1.0, 0.0));
        let m = slant.mirror(&pa);
        assert!((m - Vector3::new(-2.0, -1.0, 2.5)).norm() < 1e-12);
        let back = plane_of_va(&pa, &m).expect("plane");
        assert!(back.angle_to(&slant) < 1e-6 && back.distance(&Vector3::zeros()).abs() < 1e-12);
        // Second order: the wall image in the floor is (7, 2, -2.5).
        assert_eq!(
            floor.mirror(&wall.mirror(&pa)),
            Vector3::new(7.0, 2.0, -2.5)
        );
        assert!(plane_of_va(&pa, &pa).is_none());
    }

    fn box_points() -> Vec<Vector3<f64>> {
        // A floor z = 0 (4×3 m), a wall y = 3 and a wall x = 4 (2.5 m high), a small box on
        // the floor, with ±3 mm of deterministic noise.
        let mut pts = Vec::new();
        let mut k = 0u64;
        let mut jit = || {
            k += 1;
            let x = ((k as f64) * 12.9898).sin() * 43758.5453;
            (x - x.floor() - 0.5) * 0.006
        };
        for i in 0..80 {
            for j in 0..60 {
                let (u, v) = (i as f64 / 20.0, j as f64 / 20.0);
                pts.push(Vector3::new(u, v, jit()));
                if j < 50 {
                    pts.push(Vector3::new(u, 3.0 + jit(), v * 0.83));
                }
                if i < 60 {
                    pts.push(Vector3::new(4.0 + jit(), v, u / 24.0));
                }
            }
        }
        for i in 0..20 {
            for j in 0..20 {
                pts.push(Vector3::new(
                    1.0 + i as f64 * 0.02,
                    1.0 + j as f64 * 0.02,
                    0.45 + jit(),
                ));
            }
        }
        pts
    }

    #[test]
    fn tightening_leaves_a_painting_out_of_the_wall() {
        // A wall x = 3 (y, z in [-1.5, 1.5]) with a painting 1 cm before it over one corner:
        // a fit at 1.5 cm takes both and tilts; tightened to 4 mm it is the wall.
        let mut pts = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                let (y, z) = (-1.5 + 0.075 * f64::from(i), -1.5 + 0.075 * f64::from(j));
                let x = if y > 0.3 && z > 0.3 { 2.99 } else { 3.0 };
                pts.push(Vector3::new(x, y, z));
            }
        }
        let wide = fit_planes(
            &pts,
            &PlaneFitParams {
                threshold: 0.015,
                ..Default::default()
            },
        );
        let tilt = |f: &FittedPlane| Vector3::from(f.normal).dot(&Vector3::x()).abs().acos();
        assert!(
            tilt(&wide[0]).to_degrees() > 0.05,
            "{}",
            tilt(&wide[0]).to_degrees()
        );
        let t = tightened(&wide[0], &pts, 0.004).unwrap();
        assert!(tilt(&t).to_degrees() < 1e-6, "{}", tilt(&t).to_degrees());
        assert!((t.offset.abs() - 3.0).abs() < 1e-9, "{}", t.offset);
        assert_eq!(t.inliers, 40 * 40 - 15 * 15);
    }

    #[test]
    fn a_wall_bounds_the_view_and_a_cabinet_front_does_not() {
        // Seen from the origin: a wall x = 3 with everything in front of it, and a cabinet
        // face x = 2 covering a third of the view with the wall behind the rest.
        let mut pts = Vec::new();
        for i in 0..30 {
            for j in 0..30 {
                let (y, z) = (-1.5 + 0.1 * f64::from(i), -1.0 + 0.07 * f64::from(j));
                let x = if i < 10 { 2.0 } else { 3.0 };
                pts.push(Vector3::new(x, y, z));
            }
        }
        let wall = Plane::through(Vector3::new(3.0, 0.0, 0.0), Vector3::x());
        let cabinet = Plane::through(Vector3::new(2.0, 0.0, 0.0), Vector3::x());
        assert!(is_boundary(&wall, &pts, 0.01));
        assert!(is_boundary(&wall.flipped(), &pts, 0.01));
        assert!(!is_boundary(&cabinet, &pts, 0.01));
        assert!(!is_boundary(&cabinet.flipped(), &pts, 0.01));
        assert!(!is_boundary(&wall, &[], 0.01));
        // A painting 2 cm before the wall over a third of the view: not the boundary at 8 mm.
        let painting: Vec<Vector3<f64>> = pts
            .iter()
            .map(|p| Vector3::new(if p.x < 2.5 { 2.98 } else { 3.0 }, p.y, p.z))
            .collect();
        let front = Plane::through(Vector3::new(2.98, 0.0, 0.0), Vector3::x());
        assert!(!is_boundary(&front, &painting, 0.008));
        assert!(is_boundary(&wall, &painting, 0.008));
    }

    #[test]
    fn ransac_finds_the_floor_and_walls() {
        let planes = fit_planes(&box_points(), &PlaneFitParams::default());
        assert!(planes.len() >= 3, "{planes:?}");
        let expect = [
            (Vector3::new(0.0, 0.0, 1.0), 0.0),
            (Vector3::new(0.0, 1.0, 0.0), 3.0),
            (Vector3::new(1.0, 0.0, 0.0), 4.0),
        ];
        for (n, d) in expect {
            let truth = Plane {
                normal: n,
                offset: d,
            };
            let hit = planes.iter().map(|p| p.plane()).find(|p| {
                p.angle_to(&truth) < 0.5f64.to_radians() && (p.distance(&(n * d)).abs()) < 0.003
            });
            assert!(hit.is_some(), "no plane near {n:?} {d}: {planes:?}");
        }
    }

    #[test]
    fn refinement_snaps_vas_to_plane_mirrors() {
        let pa = Vector3::new(1.0, 1.0, 2.0);
        let planes = [
            Plane::through(Vector3::new(4.0, 0.0, 0.0), Vector3::new(1.0, 0.0, 0.0)),
            Plane::through(Vector3::zeros(), Vector3::new(0.0, 0.0, 1.0)),
        ];
        let va = |p: Vector3<f64>, id| RadioVa {
            pa: 0,
            id,
            existence: 0.9,
            position: p,
            covariance: [0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.01],
        };
        let vas = [
            va(Vector3::new(7.2, 0.9, 2.1), 1), // first order in x = 4: (7, 1, 2)
            va(Vector3::new(6.9, 1.1, -2.2), 2), // second order: (7, 1, -2)
            va(Vector3::new(-3.0, 5.0, 1.0), 3), // nothing near: kept
        ];
        let r = refine_vas(&vas, &[pa], &planes, &RefineParams::default());
        assert_eq!(r[0].order, Some(1));
        assert!((Vector3::from(r[0].position) - Vector3::new(7.0, 1.0, 2.0)).norm() < 1e-12);
        assert_eq!(r[1].order, Some(2));
        assert!((Vector3::from(r[1].position) - Vector3::new(7.0, 1.0, -2.0)).norm() < 1e-12);
        assert_eq!(r[2].order, None);
        assert_eq!(r[2].position, [-3.0, 5.0, 1.0]);
    }

    #[test]
    fn a_plane_behind_the_pa_makes_no_image() {
        // A room 0 ≤ x ≤ 4 with the PA at x = 1 and a stray plane x = 1.5 (a table's face,
        // say) between the PA and the room point x = 3: seen from there the PA lies behind it.
        // The VA near the PA's image in the stray plane, (2, 1, 2), is a mirror only without
        // the side check.
        let pa = Vector3::new(1.0, 1.0, 2.0);
        let planes = [
            Plane::through(Vector3::new(1.5, 0.0, 0.0), Vector3::new(-1.0, 0.0, 0.0)),
            Plane::through(Vector3::new(4.0, 0.0, 0.0), Vector3::new(1.0, 0.0, 0.0)),
        ];
        let vas = [RadioVa {
            pa: 0,
            id: 1,
            existence: 0.9,
            position: Vector3::new(2.05, 1.0, 2.0),
            covariance: [0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.01],
        }];
        let blind = refine_vas(&vas, &[pa], &planes, &RefineParams::default());
        assert_eq!(blind[0].order, Some(1));
        assert!((Vector3::from(blind[0].position) - Vector3::new(2.0, 1.0, 2.0)).norm() < 1e-12);
        let sided = RefineParams {
            inside: Some(Vector3::new(3.0, 1.0, 1.0)),
            ..Default::default()
        };
        let r = refine_vas(&vas, &[pa], &planes, &sided);
        assert_eq!(r[0].order, None, "{:?}", r[0]);
        // The real wall still mirrors: a VA near (7, 1, 2) snaps to it.
        let far = [RadioVa {
            position: Vector3::new(7.1, 1.0, 2.0),
            ..vas[0]
        }];
        assert_eq!(refine_vas(&far, &[pa], &planes, &sided)[0].order, Some(1));
    }

    #[test]
    fn a_rug_on_the_floor_is_not_the_reflector() {
        // The floor z = 0 and a rug's top z = 0.01 over it, seen from the room point at
        // z = 1.5: the PA (z = 2) mirrors in the floor to z = −2; the rug would give −1.98.
        let pa = Vector3::new(1.0, 1.0, 2.0);
        let floor = Plane::through(Vector3::zeros(), Vector3::new(0.0, 0.0, -1.0));
        let rug = Plane::through(Vector3::new(0.0, 0.0, 0.01), Vector3::new(0.0, 0.0, -1.0));
        let inside = Vector3::new(1.0, 1.0, 1.5);
        assert_eq!(outer_parallel(&rug, &[floor, rug], &inside), Some(0));
        assert_eq!(outer_parallel(&floor, &[floor, rug], &inside), None);
        let vas = [RadioVa {
            pa: 0,
            id: 1,
            existence: 0.9,
            position: Vector3::new(1.0, 1.0, -1.985),
            covariance: [0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.01],
        }];
        let blind = refine_vas(&vas, &[pa], &[floor, rug], &RefineParams::default());
        assert!(
            (blind[0].position[2] + 1.98).abs() < 1e-12,
            "{:?}",
            blind[0]
        );
        let sided = RefineParams {
            inside: Some(inside),
            ..Default::default()
        };
        let r = refine_vas(&vas, &[pa], &[floor, rug], &sided);
        assert_eq!(r[0].planes, vec![0]);
        assert!((r[0].position[2] + 2.0).abs() < 1e-12, "{:?}", r[0]);
    }
}

//! The fused VA map: virtual anchors proposed by the visual walls and confirmed in the channel.
//!
//! The radio filter finds a VA only after its path has been extracted, associated and tracked
//! for many frames; the extractor merges a weak second-order path with a strong first-order one
//! inside a resolution cell (`c / B` in delay), and a far VA that the filter never confirms is
//! missing from its map. The visual map knows where the walls are. Every mirror image of a PA
//! in one wall (order 1) or in two in turn (order 2) is a VA *hypothesis*; so is every VA of
//! the filter that no mirror image explains. Per frame, each hypothesis predicts a path (its
//! distance and body-frame direction from the fused pose), and all predictions are fitted
//! jointly to the frame's channel response beside the components the extractor found that no
//! prediction explains ([`radio::mpc::Extractor::test_paths`]); a prediction is *detected*
//! when its joint amplitude's statistic exceeds [`VaMapConfig::threshold`]. A hypothesis
//! detected in at least [`VaMapConfig::min_frames`] frames is a VA of the map, at its mirror
//! position (or the filter's estimate for one no wall explains); the filter's VA nearest to it
//! (within [`VaMapConfig::merge_gate`]) lends it its id and existence.
//!
//! Dropped: hypotheses detected in fewer frames (a wall pair whose path furniture blocks, a
//! filter VA that the channel does not support). The rule is the same for the filter's VAs
//! and the walls' images: the channel decides.

use crate::align::Plane;
use crate::planes;
use nalgebra::{Isometry3, Vector3};
use radio::mpc::{Extractor, KnownPath};
use serde::{Deserialize, Serialize};

/// Options of the fused VA map (configuration section `va_map` of `mipslam fuse`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VaMapConfig {
    /// Build the map from wall hypotheses confirmed in the channel (false: the filter's VAs,
    /// each moved to the nearest mirror image within `fusion.va_gate`).
    pub enabled: bool,
    /// Highest reflection order of the wall hypotheses (1 or 2).
    pub max_order: usize,
    /// Frames in which a hypothesis must be detected to enter the map.
    pub min_frames: usize,
    /// Detection threshold of the joint-amplitude statistic (exponential with mean 1 under
    /// noise alone at a fixed path: 10 is a false-alarm probability of 4.5·10⁻⁵ per test).
    pub threshold: f64,
    /// A filter VA this close (metres) to an accepted wall hypothesis is that VA.
    pub merge_gate: f64,
    /// Two hypotheses closer than this (metres) are one (e.g. the two orders of a corner's
    /// second-order image).
    pub same_va: f64,
    /// Add the planes of the filter's first-order VAs that the visual map lacks (walls the
    /// camera never saw; see [`radio_va_planes`]).
    pub radio_planes: bool,
}

impl Default for VaMapConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            max_order: 2,
            min_frames: 30,
            threshold: 10.0,
            merge_gate: 0.3,
            same_va: 0.05,
            radio_planes: true,
        }
    }
}

/// A VA hypothesis.
#[derive(Debug, Clone, PartialEq)]
pub struct Hypothesis {
    /// Physical anchor.
    pub pa: usize,
    /// Position, world frame.
    pub position: Vector3<f64>,
    /// Planes mirrored in (reflection order: the PA → planes[0] → planes[1]); empty for a
    /// filter VA.
    pub planes: Vec<usize>,
    /// Index of the filter VA it comes from, or is merged with.
    pub radio: Option<usize>,
}

/// The mirror images of each PA in `planes` (world frame) up to `max_order`: a plane reflects a
/// source on the room's side of it (`inside` a point of the room), and of two parallel planes
/// of one wall only the outer one reflects (a rug, a painting). Images closer than `same_va`
/// are one.
pub fn mirror_hypotheses(
    pas: &[Vector3<f64>],
    planes: &[Plane],
    inside: &Vector3<f64>,
    max_order: usize,
    same_va: f64,
) -> Vec<Hypothesis> {
    let usable: Vec<bool> = planes
        .iter()
        .map(|p| planes::outer_parallel(p, planes, inside).is_none())
        .collect();
    let reflects = |p: &Plane, src: &Vector3<f64>| {
        let d = p.distance(src);
        d.abs() >= 0.05 && d * p.distance(inside) > 0.0
    };
    let mut out: Vec<Hypothesis> = Vec::new();
    let mut push = |h: Hypothesis| {
        if !out
            .iter()
            .any(|o| o.pa == h.pa && (o.position - h.position).norm() < same_va)
        {
            out.push(h);
        }
    };
    for (k, a) in pas.iter().enumerate() {
        for (i, p) in planes.iter().enumerate() {
            if !usable[i] || !reflects(p, a) || max_order < 1 {
                continue;
            }
            let m1 = p.mirror(a);
            push(Hypothesis {
                pa: k,
                position: m1,
                planes: vec![i],
                radio: None,
            });
            if max_order < 2 {
                continue;
            }
            for (j, q) in planes.iter().enumerate() {
                // The second wall reflects the first image when it lies on the room's side
                // of it (a convex room: every other wall).
                if j == i || !usable[j] || !reflects(q, &m1) {
                    continue;
                }
                push(Hypothesis {
                    pa: k,
                    position: q.mirror(&m1),
                    planes: vec![i, j],
                    radio: None,
                });
            }
        }
    }
    out
}

/// How often one hypothesis was detected.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Evidence {
    /// Frames in which it was tested (a pose and a channel response were there).
    pub tested: usize,
    /// Frames in which its path could be fitted apart from every earlier hypothesis's (see
    /// [`radio::mpc::PathTest::resolved`]).
    pub resolved: usize,
    /// Frames in which its statistic exceeded the threshold.
    pub detected: usize,
    /// Median statistic over the tested frames.
    pub median_statistic: f64,
}

/// One frame's inputs for [`evidence`]: the fused camera-to-world pose (the array's body frame
/// is the camera's), and per PA the channel response and the extracted components as
/// (distance, body-frame direction).
#[derive(Debug)]
pub struct FrameChannel<'a> {
    /// Camera-to-world pose, world frame.
    pub pose: Isometry3<f64>,
    /// Per PA: the CFR (`A × N` samples) and the extracted components.
    pub per_pa: Vec<(&'a [[f32; 2]], Vec<KnownPath>)>,
}

/// The path a VA at `v` predicts at the body pose `pose`.
pub fn predicted_path(pose: &Isometry3<f64>, v: &Vector3<f64>) -> KnownPath {
    let d = v - pose.translation.vector;
    let b = pose.rotation.inverse() * d;
    KnownPath {
        distance: d.norm(),
        direction: glam::DVec3::new(b.x, b.y, b.z),
    }
}

/// Tests every hypothesis in every frame (see the module doc); the PA itself (the
/// line-of-sight path) is fitted beside them. Frames are processed in parallel.
pub fn evidence(
    extractor: &Extractor,
    noise_variance: f64,
    pas: &[Vector3<f64>],
    hypotheses: &[Hypothesis],
    frames: &[FrameChannel<'_>],
    threshold: f64,
) -> Result<Vec<Evidence>, radio::mpc::MpcError> {
    use rayon::prelude::*;
    let per_frame: Vec<Vec<(usize, f64, bool)>> = frames
        .par_iter()
        .map(|f| {
            let mut stats = Vec::new();
            for (k, (cfr, others)) in f.per_pa.iter().enumerate() {
                let idx: Vec<usize> = (0..hypotheses.len())
                    .filter(|&i| hypotheses[i].pa == k)
                    .collect();
                if idx.is_empty() {
                    continue;
                }
                let mut paths = vec![predicted_path(&f.pose, &pas[k])];
                paths.extend(
                    idx.iter()
                        .map(|&i| predicted_path(&f.pose, &hypotheses[i].position)),
                );
                let t = extractor.test_paths(cfr, noise_variance, &paths, others)?;
                stats.extend(
                    idx.iter()
                        .zip(&t[1..])
                        .map(|(&i, t)| (i, t.statistic, t.resolved)),
                );
            }
            Ok(stats)
        })
        .collect::<Result<_, radio::mpc::MpcError>>()?;
    let mut all: Vec<Vec<f64>> = vec![Vec::new(); hypotheses.len()];
    let mut resolved = vec![0; hypotheses.len()];
    for f in per_frame {
        for (i, s, r) in f {
            all[i].push(s);
            resolved[i] += usize::from(r);
        }
    }
    Ok(all
        .into_iter()
        .zip(resolved)
        .map(|(mut s, resolved)| {
            s.sort_by(f64::total_cmp);
            Evidence {
                tested: s.len(),
                resolved,
                detected: s.iter().filter(|&&x| x > threshold).count(),
                median_statistic: if s.is_empty() { 0.0 } else { s[s.len() / 2] },
            }
        })
        .collect())
}

/// Ids of VAs that the filter does not hold start here (a filter id is far below).
pub const WALL_ID_BASE: u64 = 1 << 32;

/// One VA of the fused map.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapVa {
    /// Physical anchor.
    pub pa: usize,
    /// The filter's id of the merged filter VA, or [`WALL_ID_BASE`] + the hypothesis index for
    /// a VA that only the walls proposed.
    pub id: u64,
    /// Where it comes from: `"walls+radio"` (a wall image the filter also found), `"walls"`
    /// (a wall image the filter did not hold) or `"radio"` (a filter VA no wall image explains).
    pub source: &'static str,
    /// The filter's existence probability (None for `"walls"`).
    pub existence: Option<f64>,
    /// The filter's estimate, world frame.
    pub radio_position: Option<[f64; 3]>,
    /// The filter's covariance (row-major 3×3).
    pub radio_covariance: Option<[f64; 9]>,
    /// The fused position: the mirror image, or the filter's estimate for `"radio"`.
    pub position: [f64; 3],
    /// Reflection order of the mirror image (None for `"radio"`).
    pub order: Option<usize>,
    /// Planes mirrored in, in reflection order (indices into the fused map's planes).
    pub planes: Vec<usize>,
    /// Distance from the filter's estimate to the fused position, metres.
    pub correction: Option<f64>,
    /// The channel's evidence.
    pub evidence: Evidence,
    /// Accepted by the image method rather than detected: a second-order image of two
    /// confirmed walls whose path the channel cannot separate from another's.
    pub implied: bool,
}

/// Where a plane of the VA map comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PlaneSource {
    /// The visual map (the Gaussian map's planes, the keyframes' plane landmarks).
    Visual,
    /// The plane of a first-order VA of the filter, `(a + v) / 2` with normal `v − a`: a wall
    /// the camera never saw (index into the filter's VAs).
    RadioVa(usize),
}

/// The fused VA map and everything tested for it.
#[derive(Debug, Clone, PartialEq)]
pub struct VaMap {
    /// The accepted VAs.
    pub vas: Vec<MapVa>,
    /// Every hypothesis with its evidence (accepted or not).
    pub hypotheses: Vec<(Hypothesis, Evidence, bool)>,
    /// The planes mirrored in: the visual planes given, then those of the filter's VAs.
    pub planes: Vec<(Plane, PlaneSource)>,
}

/// Within this angle of a building axis, a VA's plane is a wall.
const AXIS_DEG: f64 = 3.0;

/// The building axes of `planes`: each plane's normal, and the cross product of each
/// non-parallel pair.
fn axes(planes: &[Plane]) -> Vec<Vector3<f64>> {
    let mut out: Vec<Vector3<f64>> = Vec::new();
    let mut add = |v: Vector3<f64>| {
        if v.norm() > 1e-6 {
            let v = v.normalize();
            if !out
                .iter()
                .any(|o| o.dot(&v).abs() > (1.0f64).to_radians().cos())
            {
                out.push(v);
            }
        }
    };
    for (i, p) in planes.iter().enumerate() {
        add(p.normal);
        for q in &planes[i + 1..] {
            if p.angle_to(q) > 30f64.to_radians() {
                add(p.normal.cross(&q.normal));
            }
        }
    }
    out
}

/// Planes of the filter's VAs that are walls the visual planes do not hold. The filter's VAs
/// are taken nearest their PA first (a first-order image lies nearer than the second-order
/// images of its wall); one that no mirror image of the planes so far explains (within
/// `config.merge_gate`) gives its plane (see [`PlaneSource::RadioVa`]) when that plane runs
/// along a building axis of `visual` (within 3°), leaves every point of `room` (the start
/// first, then the trajectory) at least 5 cm on its PA's side, and is no plane so far (5°,
/// 10 cm). A second-order image of two perpendicular walls gives a diagonal plane (no axis);
/// one of two parallel walls is explained once the nearer wall's plane is there.
pub fn radio_va_planes(
    pas: &[Vector3<f64>],
    visual: &[Plane],
    room: &[Vector3<f64>],
    radio: &[planes::RadioVa],
    config: &VaMapConfig,
) -> Vec<(Plane, PlaneSource)> {
    let ax = axes(visual);
    let inside = room.first().copied().unwrap_or_else(Vector3::zeros);
    let mut order: Vec<usize> = (0..radio.len())
        .filter(|&r| radio[r].pa < pas.len())
        .collect();
    order.sort_by(|&x, &y| {
        let dx = (radio[x].position - pas[radio[x].pa]).norm();
        let dy = (radio[y].position - pas[radio[y].pa]).norm();
        dx.total_cmp(&dy)
    });
    let mut all: Vec<Plane> = visual.to_vec();
    let mut out: Vec<(Plane, PlaneSource)> = Vec::new();
    for r in order {
        let v = &radio[r];
        let a = &pas[v.pa];
        let hyps = mirror_hypotheses(
            std::slice::from_ref(a),
            &all,
            &inside,
            config.max_order,
            config.same_va,
        );
        if hyps
            .iter()
            .any(|h| (h.position - v.position).norm() <= config.merge_gate)
        {
            continue;
        }
        let Some(p) = planes::plane_of_va(a, &v.position) else {
            continue;
        };
        let on_axis = ax
            .iter()
            .any(|x| x.dot(&p.normal).abs() >= AXIS_DEG.to_radians().cos());
        let bounds = p.distance(a) < -0.05 && room.iter().all(|x| p.distance(x) < -0.05);
        let known = all.iter().any(|q| {
            p.angle_to(q) <= 5f64.to_radians()
                && (p.offset - q.offset * p.normal.dot(&q.normal).signum()).abs() <= 0.1
        });
        if on_axis && bounds && !known {
            all.push(p);
            out.push((p, PlaneSource::RadioVa(r)));
        }
    }
    out
}

/// Builds the fused VA map (see the module doc): `visual` the visual planes in the world
/// frame, `room` points of the room (the fused trajectory), `radio` the filter's detected VAs,
/// `test` the channel test of a list of hypotheses (e.g. [`evidence`] over the sequence's
/// frames).
pub fn build<E>(
    pas: &[Vector3<f64>],
    visual: &[Plane],
    room: &[Vector3<f64>],
    radio: &[planes::RadioVa],
    config: &VaMapConfig,
    test: impl FnOnce(&[Hypothesis]) -> Result<Vec<Evidence>, E>,
) -> Result<VaMap, E> {
    let mut all_planes: Vec<(Plane, PlaneSource)> =
        visual.iter().map(|p| (*p, PlaneSource::Visual)).collect();
    if config.radio_planes {
        all_planes.extend(radio_va_planes(pas, visual, room, radio, config));
    }
    let plane_list: Vec<Plane> = all_planes.iter().map(|(p, _)| *p).collect();
    let inside = room.first().copied().unwrap_or_else(Vector3::zeros);
    let mut hyps = mirror_hypotheses(pas, &plane_list, &inside, config.max_order, config.same_va);
    let walls = hyps.len();
    // Every filter VA is tested too (after the wall images, which take a path they cannot be
    // told apart from): it stays where no accepted wall image explains it.
    for (r, v) in radio.iter().enumerate() {
        hyps.push(Hypothesis {
            pa: v.pa,
            position: v.position,
            planes: Vec::new(),
            radio: Some(r),
        });
    }
    let ev = test(&hyps)?;
    let detected = |i: usize| ev[i].detected >= config.min_frames;
    // A wall confirmed in the channel: its first-order image of some PA is detected.
    let confirmed: Vec<bool> = (0..plane_list.len())
        .map(|k| (0..walls).any(|i| hyps[i].planes == [k] && detected(i)))
        .collect();
    // A second-order image that the channel cannot test (its path never separates from an
    // earlier hypothesis's in enough frames) follows the image method: it is there when both
    // of its walls are.
    let implied = |i: usize| {
        i < walls
            && hyps[i].planes.len() == 2
            && ev[i].tested >= config.min_frames
            && ev[i].resolved < config.min_frames
            && hyps[i].planes.iter().all(|&k| confirmed[k])
    };
    let mut accepted: Vec<bool> = (0..hyps.len()).map(|i| detected(i) || implied(i)).collect();
    for i in walls..hyps.len() {
        let explained = (0..walls).any(|j| {
            accepted[j]
                && hyps[j].pa == hyps[i].pa
                && (hyps[j].position - hyps[i].position).norm() <= config.merge_gate
        });
        accepted[i] &= !explained;
    }
    // Each filter VA merges with the nearest accepted wall image within the gate.
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for i in (0..walls).filter(|&i| accepted[i]) {
        for (r, v) in radio.iter().enumerate() {
            let d = (hyps[i].position - v.position).norm();
            if v.pa == hyps[i].pa && d <= config.merge_gate {
                pairs.push((d, i, r));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (mut used_h, mut used_r) = (Vec::new(), Vec::new());
    for (_, i, r) in pairs {
        if !used_h.contains(&i) && !used_r.contains(&r) {
            hyps[i].radio = Some(r);
            used_h.push(i);
            used_r.push(r);
        }
    }
    let vas = (0..hyps.len())
        .filter(|&i| accepted[i])
        .map(|i| {
            let h = &hyps[i];
            let rv = h.radio.map(|r| &radio[r]);
            MapVa {
                pa: h.pa,
                id: rv.map_or(WALL_ID_BASE + i as u64, |v| v.id),
                source: match (h.planes.is_empty(), rv.is_some()) {
                    (true, _) => "radio",
                    (false, true) => "walls+radio",
                    (false, false) => "walls",
                },
                existence: rv.map(|v| v.existence),
                radio_position: rv.map(|v| v.position.into()),
                radio_covariance: rv.map(|v| v.covariance),
                position: h.position.into(),
                order: (!h.planes.is_empty()).then_some(h.planes.len()),
                planes: h.planes.clone(),
                correction: rv.map(|v| (v.position - h.position).norm()),
                evidence: ev[i],
                implied: !detected(i),
            }
        })
        .collect();
    Ok(VaMap {
        vas,
        hypotheses: hyps
            .into_iter()
            .zip(ev)
            .zip(accepted)
            .map(|((h, e), a)| (h, e, a))
            .collect(),
        planes: all_planes,
    })
}

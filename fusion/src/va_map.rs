//! The fused VA map: virtual anchors proposed by the walls and confirmed in the channel.
//!
//! The radio filter finds a VA only after its path has been extracted, associated and tracked
//! for many frames; the extractor merges a weak second-order path with a strong first-order one
//! inside a resolution cell (`c / B` in delay), and a far VA that the filter never confirms is
//! missing from its map. The visual map knows where the walls are. Every mirror image of a PA
//! in one wall (order 1) or in two in turn (order 2) is a VA *hypothesis*; so is every VA of
//! the filter. Per frame, each hypothesis predicts a path (its distance and body-frame
//! direction from the fused pose), and all predictions are fitted jointly to the frame's
//! channel response beside the components the extractor found that no prediction explains
//! ([`radio::mpc::Extractor::test_paths`]); a prediction is *detected* when its joint
//! amplitude's statistic exceeds [`VaMapConfig::threshold`]. A hypothesis detected in at least
//! [`VaMapConfig::min_frames`] frames is a VA of the map, at its mirror position; so is a wall
//! image whose path the statistics over the frames show present in that many (a weak path,
//! below the per-frame threshold in most frames: [`present_frames`]). The filter's
//! VA nearest to it (within [`VaMapConfig::merge_gate`]) lends it its id and existence. A
//! filter VA that no accepted image explains stays, at its own estimate, when the channel
//! supports it.
//!
//! The walls: the visual planes given (the Gaussian map's, with the keyframes' depth geometry,
//! and the plane landmarks), and walls the camera never saw, searched in the channel along the
//! building axes ([`search_walls`]: a matched filter over the plane's offset, scored by its
//! first-order images).
//!
//! Dropped: hypotheses detected in fewer frames (a wall pair whose path furniture blocks, a
//! filter VA that the channel does not support). Kept without detection: a second-order image
//! of two confirmed walls whose path never separates from another hypothesis's (the image
//! method says it is there; the channel cannot say otherwise), unless an accepted one is the
//! same VA. The rule is the same for the filter's VAs and the walls' images: the channel
//! decides.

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
    /// Smallest SNR of a path counted by the mixture estimate (see [`present_frames`]).
    pub min_snr: f64,
    /// A filter VA this close (metres) to an accepted wall hypothesis is that VA.
    pub merge_gate: f64,
    /// Two hypotheses closer than this (metres) are one (e.g. the two orders of a corner's
    /// second-order image).
    pub same_va: f64,
    /// Search the channel for walls on the sides of the room that the visual map leaves open
    /// (walls the camera never saw; see [`search_walls`]).
    pub search: bool,
    /// How far beyond the trajectory the search looks, metres.
    pub search_range: f64,
}

impl Default for VaMapConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            max_order: 2,
            min_frames: 30,
            threshold: 10.0,
            min_snr: 3.0,
            merge_gate: 0.3,
            same_va: 0.15,
            search: true,
            search_range: 6.0,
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
    /// Mean statistic over the tested frames.
    pub mean_statistic: f64,
    /// Frames in which the path is present, estimated from the resolved frames' statistics
    /// by a two-component mixture (see [`present_frames`]).
    pub present: f64,
    /// The mixture's SNR of the present component (`E[T | present] = 1 + snr`).
    pub snr: f64,
}

/// `ln I₀(x)` for `x ≥ 0` (power series below 50, the asymptotic expansion above).
fn ln_i0(x: f64) -> f64 {
    if x < 50.0 {
        let q = 0.25 * x * x;
        let (mut term, mut sum) = (1.0, 1.0);
        for k in 1..400 {
            term *= q / (k * k) as f64;
            sum += term;
            if term < 1e-17 * sum {
                break;
            }
        }
        sum.ln()
    } else {
        let r = 1.0 / x;
        x - 0.5 * (std::f64::consts::TAU * x).ln()
            + (1.0 + r * (0.125 + r * (9.0 / 128.0 + r * (225.0 / 3072.0 + r * 11025.0 / 98304.0))))
                .ln()
    }
}

/// Frames in which a path is present, from its statistics `t` over the frames: a two-component
/// mixture, absent `T ~ Exp(1)` (density `e^−t`) and present with SNR ρ (`2T` noncentral χ²₂
/// with noncentrality `2ρ`: density `e^−(t+ρ) I₀(2√(ρt))`), fitted by EM (weight and ρ by
/// moments); returns (Σ posterior of present, ρ). A weak path (SNR 3–6, below the per-frame
/// threshold in most frames) is counted in the frames it is in, where counting detections
/// misses most of them; ρ below `min_snr` is no path (a leak of a neighbour's energy). Paths
/// much stronger in some frames than others are counted low: their detections count them.
pub fn present_frames(t: &[f64], min_snr: f64) -> (f64, f64) {
    let n = t.len();
    if n == 0 {
        return (0.0, 0.0);
    }
    let mean = t.iter().sum::<f64>() / n as f64;
    let (mut pi, mut rho) = (0.5f64, (mean - 1.0).max(1.0));
    let mut w = vec![0.0; n];
    for _ in 0..100 {
        let lp = pi.clamp(1e-9, 1.0 - 1e-9).ln();
        let lq = (1.0 - pi).clamp(1e-9, 1.0 - 1e-9).ln();
        for (wk, &tk) in w.iter_mut().zip(t) {
            let a = lp + ln_i0(2.0 * (rho * tk.max(0.0)).sqrt()) - rho;
            *wk = 1.0 / (1.0 + (lq - a).exp());
        }
        let sw: f64 = w.iter().sum();
        let new_pi = sw / n as f64;
        let new_rho = if sw > 1e-12 {
            (w.iter().zip(t).map(|(w, t)| w * t).sum::<f64>() / sw - 1.0).max(0.0)
        } else {
            0.0
        };
        let done = (new_pi - pi).abs() < 1e-9 && (new_rho - rho).abs() < 1e-9 * (1.0 + rho);
        (pi, rho) = (new_pi, new_rho);
        if done {
            break;
        }
    }
    if rho < min_snr {
        (0.0, rho)
    } else {
        (w.iter().sum(), rho)
    }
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
    min_snr: f64,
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
    let mut fitted: Vec<Vec<f64>> = vec![Vec::new(); hypotheses.len()];
    let mut resolved = vec![0; hypotheses.len()];
    for f in per_frame {
        for (i, s, r) in f {
            all[i].push(s);
            if r {
                fitted[i].push(s);
            }
            resolved[i] += usize::from(r);
        }
    }
    Ok(all
        .into_iter()
        .zip(resolved)
        .zip(fitted)
        .map(|((mut s, resolved), fitted)| {
            let (present, snr) = present_frames(&fitted, min_snr);
            s.sort_by(f64::total_cmp);
            Evidence {
                present,
                snr,
                tested: s.len(),
                resolved,
                detected: s.iter().filter(|&&x| x > threshold).count(),
                median_statistic: if s.is_empty() { 0.0 } else { s[s.len() / 2] },
                mean_statistic: if s.is_empty() {
                    0.0
                } else {
                    s.iter().sum::<f64>() / s.len() as f64
                },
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
    /// A plane of the Gaussian map (with the keyframes' depth geometry where one matches).
    Visual,
    /// A plane landmark of the keyframes' measured depth that no Gaussian-map plane matches.
    Landmark,
    /// Found in the channel on a side of the room the visual map leaves open (a wall the camera
    /// never saw; see [`search_walls`]), with the frames its first-order images were
    /// detected in.
    Channel(usize),
}

/// The fused VA map and everything tested for it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct VaMap {
    /// The accepted VAs.
    pub vas: Vec<MapVa>,
    /// Every hypothesis with its evidence (accepted or not).
    pub hypotheses: Vec<(Hypothesis, Evidence, bool)>,
    /// The planes mirrored in: the visual planes given, then the walls found in the channel.
    pub planes: Vec<(Plane, PlaneSource)>,
    /// The channel's wall search, per side of the room.
    pub searched: Vec<WallSearch>,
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

/// The outcome of [`search_walls`] on one side of the room.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallSearch {
    /// The best plane found (normal into the room).
    pub plane: Plane,
    /// Its score: the sum over PAs of the mean statistic of the first-order images.
    pub mean_statistic: f64,
    /// Frames (summed over PAs) in which those images were detected.
    pub detected: usize,
    /// Whether it is taken as a wall.
    pub wall: bool,
}

/// Searches the channel for the walls of the room along its building axes: for each axis
/// direction `d` (both ways), planes `d · x = s` for `s` from 5 cm beyond the furthest room
/// point to [`VaMapConfig::search_range`] further, every 4 cm, then every 1 cm around the
/// best; each is scored by the mean statistic of the first-order images of the PAs in it over
/// the frames (`test`), a matched filter whose peak is the wall (a double bounce between two
/// parallel walls is the image of a plane further out and is weaker). The peak is a wall when
/// those images are detected in at least `min_frames` frames there and no plane of `planes`
/// is within 3° and 5 cm of it (that plane is the wall). A plane of `planes` that is no wall
/// (a table top) does not hide the wall behind it.
pub fn search_walls<E>(
    pas: &[Vector3<f64>],
    planes: &[Plane],
    room: &[Vector3<f64>],
    config: &VaMapConfig,
    test: &mut impl FnMut(&[Hypothesis]) -> Result<Vec<Evidence>, E>,
) -> Result<Vec<WallSearch>, E> {
    let mut out = Vec::new();
    for x in axes(planes) {
        for d in [x, -x] {
            let far = room
                .iter()
                .map(|p| d.dot(p))
                .fold(f64::NEG_INFINITY, f64::max)
                + 0.05;
            let plane = |s: f64| Plane {
                normal: -d,
                offset: -s,
            };
            let mut score = |s: f64| -> Result<(f64, usize), E> {
                let p = plane(s);
                let hyps: Vec<Hypothesis> = pas
                    .iter()
                    .enumerate()
                    .filter(|(_, a)| p.distance(a) > 0.05)
                    .map(|(k, a)| Hypothesis {
                        pa: k,
                        position: p.mirror(a),
                        planes: Vec::new(),
                        radio: None,
                    })
                    .collect();
                let ev = test(&hyps)?;
                Ok((
                    ev.iter().map(|e| e.mean_statistic).sum(),
                    ev.iter().map(|e| e.detected).sum(),
                ))
            };
            let coarse: Vec<f64> = (0..)
                .map(|i| far + 0.04 * i as f64)
                .take_while(|s| *s <= far + config.search_range)
                .collect();
            let scores: Vec<(f64, usize)> =
                coarse.iter().map(|&s| score(s)).collect::<Result<_, E>>()?;
            let Some(i) = (0..scores.len()).max_by(|&i, &j| scores[i].0.total_cmp(&scores[j].0))
            else {
                continue;
            };
            let (mut s_best, mut best) = (coarse[i], scores[i]);
            for k in -3..=3 {
                let s = coarse[i] + 0.01 * f64::from(k);
                if k != 0 && s >= far {
                    let c = score(s)?;
                    if c.0 > best.0 {
                        (s_best, best) = (s, c);
                    }
                }
            }
            let p = plane(s_best);
            let known = planes
                .iter()
                .any(|q| planes::same_plane(&p, q, AXIS_DEG.to_radians(), 0.05));
            out.push(WallSearch {
                plane: p,
                mean_statistic: best.0,
                detected: best.1,
                wall: best.1 >= config.min_frames && !known,
            });
        }
    }
    Ok(out)
}

/// Builds the fused VA map (see the module doc): `visual` the visual planes in the world
/// frame with their sources, `room` points of the room (the fused trajectory), `radio` the filter's detected VAs,
/// `test` the channel test of a list of hypotheses (e.g. [`evidence`] over the sequence's
/// frames).
pub fn build<E>(
    pas: &[Vector3<f64>],
    visual: &[(Plane, PlaneSource)],
    room: &[Vector3<f64>],
    radio: &[planes::RadioVa],
    config: &VaMapConfig,
    mut test: impl FnMut(&[Hypothesis]) -> Result<Vec<Evidence>, E>,
) -> Result<VaMap, E> {
    let mut all_planes = visual.to_vec();
    let visual_planes: Vec<Plane> = visual.iter().map(|(p, _)| *p).collect();
    let searched = if config.search {
        search_walls(pas, &visual_planes, room, config, &mut test)?
    } else {
        Vec::new()
    };
    all_planes.extend(
        searched
            .iter()
            .filter(|w| w.wall)
            .map(|w| (w.plane, PlaneSource::Channel(w.detected))),
    );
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
    // A wall image (the geometry proposes it) is there when its path is detected, or present
    // by the mixture estimate, in enough frames; a filter VA that no wall explains needs the
    // detections (the mixture would count a neighbour's leaking energy for it).
    let detected = |i: usize| {
        ev[i].detected >= config.min_frames
            || (i < walls && ev[i].present >= config.min_frames as f64)
    };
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
    let mut accepted: Vec<bool> = (0..hyps.len()).map(detected).collect();
    // Implied images, unless an accepted one is the same VA (within the merge gate: the two
    // orders of one corner image, apart by the walls' angle errors).
    for i in 0..walls {
        if !accepted[i] && implied(i) {
            let same = (0..walls).any(|j| {
                accepted[j]
                    && hyps[j].pa == hyps[i].pa
                    && (hyps[j].position - hyps[i].position).norm() <= config.merge_gate
            });
            accepted[i] = !same;
        }
    }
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
        searched,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use radio::mpc::{ArrayModel, MpcParams};
    use radio::rng::Rng;

    /// A 4 × 3 × 2.5 m shoebox: floor, ceiling, x0, x1, y0, y1 (normals into the room).
    fn room() -> Vec<Plane> {
        let p = |n: [f64; 3], d: f64| Plane {
            normal: Vector3::from(n),
            offset: d,
        };
        vec![
            p([0.0, 0.0, 1.0], 0.0),
            p([0.0, 0.0, -1.0], -2.5),
            p([1.0, 0.0, 0.0], 0.0),
            p([-1.0, 0.0, 0.0], -4.0),
            p([0.0, 1.0, 0.0], 0.0),
            p([0.0, -1.0, 0.0], -3.0),
        ]
    }

    fn has(h: &[Hypothesis], x: [f64; 3]) -> Option<&Hypothesis> {
        h.iter()
            .find(|h| (h.position - Vector3::from(x)).norm() < 1e-9)
    }

    #[test]
    fn mirror_images_match_hand_computed_ones() {
        let pa = Vector3::new(1.0, 0.5, 2.0);
        let inside = Vector3::new(2.0, 1.5, 1.0);
        let h = mirror_hypotheses(&[pa], &room(), &inside, 2, 0.05);
        // Order 1: floor (1, .5, −2), ceiling (1, .5, 3), x0 (−1, .5, 2), x1 (7, .5, 2),
        // y0 (1, −.5, 2), y1 (1, 5.5, 2).
        for (x, k) in [
            ([1.0, 0.5, -2.0], 0),
            ([1.0, 0.5, 3.0], 1),
            ([-1.0, 0.5, 2.0], 2),
            ([7.0, 0.5, 2.0], 3),
            ([1.0, -0.5, 2.0], 4),
            ([1.0, 5.5, 2.0], 5),
        ] {
            let v = has(&h, x).unwrap_or_else(|| panic!("no image at {x:?}"));
            assert_eq!(v.planes, vec![k]);
        }
        // Order 2: floor then ceiling: (1, .5, −2) mirrored in z = 2.5 is (1, .5, 7); ceiling
        // then floor (1, .5, −3); x0 then x1: (−1) → 9; x1 then x0: 7 → −7; a corner (x0
        // then y0) (−1, −.5, 2), the same point as y0 then x0 (one hypothesis).
        for x in [
            [1.0, 0.5, 7.0],
            [1.0, 0.5, -3.0],
            [9.0, 0.5, 2.0],
            [-7.0, 0.5, 2.0],
            [-1.0, -0.5, 2.0],
        ] {
            assert!(has(&h, x).is_some(), "no image at {x:?}");
        }
        // 6 first-order and 30 ordered pairs: the 6 parallel ones are distinct, the 24
        // perpendicular ones coincide two by two: 6 + 6 + 12 = 24 distinct images.
        assert_eq!(h.len(), 24, "{h:?}");
        // A rug 1 cm above the floor is shadowed by the floor: nothing mirrors in it.
        let mut with_rug = room();
        with_rug.push(Plane {
            normal: Vector3::z(),
            offset: 0.01,
        });
        let h2 = mirror_hypotheses(&[pa], &with_rug, &inside, 2, 0.05);
        assert_eq!(h2.len(), h.len());
        assert!(h2.iter().all(|x| !x.planes.contains(&6)));
        // Order 1 only.
        assert_eq!(mirror_hypotheses(&[pa], &room(), &inside, 1, 0.05).len(), 6);
    }

    fn radio_va(pa: usize, x: [f64; 3]) -> planes::RadioVa {
        planes::RadioVa {
            pa,
            id: 0,
            existence: 0.9,
            position: Vector3::from(x),
            covariance: [0.0; 9],
        }
    }

    #[test]
    fn the_channel_decides_and_the_image_method_fills_what_it_cannot_test() {
        let pa = Vector3::new(1.0, 0.5, 2.0);
        let inside = Vector3::new(2.0, 1.5, 1.0);
        let radio = [
            radio_va(0, [1.05, 0.5, -2.0]), // the floor image, 5 cm off
            radio_va(0, [3.0, 3.0, 3.0]),   // a VA nothing supports
        ];
        let config = VaMapConfig {
            search: false,
            ..Default::default()
        };
        let visual: Vec<(Plane, PlaneSource)> = room()
            .into_iter()
            .map(|p| (p, PlaneSource::Visual))
            .collect();
        let map = build::<()>(&[pa], &visual, &[inside], &radio, &config, |h| {
            Ok(h.iter()
                .map(|h| {
                    let first = h.planes.len() == 1;
                    // y1 (plane 5) is blocked: none of its images is seen; the floor·ceiling
                    // double bounce is never resolved; every other image is detected.
                    let blocked = h.planes.contains(&5) || h.radio.is_some();
                    let unresolvable = h.planes == [0, 1];
                    Evidence {
                        tested: 100,
                        resolved: if unresolvable { 0 } else { 100 },
                        detected: if blocked || unresolvable {
                            3
                        } else if first {
                            100
                        } else {
                            60
                        },
                        median_statistic: 0.0,
                        mean_statistic: 0.0,
                        present: 0.0,
                        snr: 0.0,
                    }
                })
                .collect())
        })
        .unwrap();
        let find = |x: [f64; 3]| {
            map.vas
                .iter()
                .find(|v| (Vector3::from(v.position) - Vector3::from(x)).norm() < 1e-9)
        };
        // The floor image is the filter's VA, moved to the mirror position.
        let floor = find([1.0, 0.5, -2.0]).expect("floor image");
        assert_eq!(floor.source, "walls+radio");
        assert!((floor.correction.unwrap() - 0.05).abs() < 1e-9);
        // Nothing of y1, nor the unsupported filter VA.
        assert!(find([1.0, 5.5, 2.0]).is_none());
        assert!(
            map.vas
                .iter()
                .all(|v| !v.planes.contains(&5) && v.source != "radio")
        );
        // The unresolvable double bounce of two confirmed walls is implied.
        let fc = find([1.0, 0.5, 7.0]).expect("floor·ceiling image");
        assert!(fc.implied && fc.source == "walls");
        // Every second-order image not involving y1 is in.
        let second = map.vas.iter().filter(|v| v.order == Some(2)).count();
        let expect = mirror_hypotheses(&[pa], &room(), &inside, 2, 0.05)
            .iter()
            .filter(|h| h.planes.len() == 2 && !h.planes.contains(&5))
            .count();
        assert_eq!(second, expect);
        assert_eq!(map.vas.iter().filter(|v| v.order == Some(1)).count(), 5);
    }

    #[test]
    fn ln_i0_matches_tabulated_values() {
        // I₀(0) = 1, I₀(1) = 1.2660658777520082, I₀(10) = 2815.716628466254,
        // I₀(20) = 4.355828255955353e7, I₀(100) = 1.0737517071310738e42.
        for (x, v) in [
            (0.0, 1.0f64),
            (1.0, 1.2660658777520082),
            (10.0, 2815.716628466254),
            (20.0, 4.355828255955353e7),
            (100.0, 1.0737517071310738e42),
        ] {
            assert!(
                (ln_i0(x) - v.ln()).abs() < 1e-9 * v.ln().abs().max(1.0),
                "{x}"
            );
        }
        // Continuous across the switch at 50.
        assert!((ln_i0(50.0 - 1e-9) - ln_i0(50.0)).abs() < 1e-8);
    }

    /// The statistic of a path of SNR `rho` in one frame: |√ρ + z|², z complex normal, E|z|² = 1.
    fn statistic(rng: &mut Rng, rho: f64) -> f64 {
        let (a, b) = (rng.normal() / 2f64.sqrt(), rng.normal() / 2f64.sqrt());
        (rho.sqrt() + a).powi(2) + b * b
    }

    #[test]
    fn the_mixture_counts_a_weak_path_where_detections_miss_it() {
        let mut rng = Rng::new(11, 0);
        // Present in 120 of 200 frames at SNR 4: a threshold of 10 detects few of them.
        let t: Vec<f64> = (0..200)
            .map(|k| statistic(&mut rng, if k % 5 < 3 { 4.0 } else { 0.0 }))
            .collect();
        let detected = t.iter().filter(|&&x| x > 10.0).count();
        let (present, snr) = present_frames(&t, 3.0);
        println!("detected {detected}, present {present:.1}, snr {snr:.2}");
        assert!(detected < 40, "{detected}");
        assert!((present - 120.0).abs() < 25.0, "{present}");
        assert!((snr - 4.0).abs() < 1.5, "{snr}");
        // Noise alone: nothing is present.
        let t0: Vec<f64> = (0..200).map(|_| statistic(&mut rng, 0.0)).collect();
        let (p0, _) = present_frames(&t0, 3.0);
        assert!(p0 < 5.0, "{p0}");
        // A path present in 25 of 200 frames at SNR 30 is counted 25 (not more).
        let t25: Vec<f64> = (0..200)
            .map(|k| statistic(&mut rng, if k < 25 { 30.0 } else { 0.0 }))
            .collect();
        let (p25, s25) = present_frames(&t25, 3.0);
        assert!(
            (p25 - 25.0).abs() < 3.0 && (s25 - 30.0).abs() < 8.0,
            "{p25} {s25}"
        );
        assert_eq!(present_frames(&[], 3.0), (0.0, 0.0));
    }

    /// The 3 × 3 × 3 half-wavelength cube at 7 GHz, 128 subcarriers over 2 GHz.
    fn cube() -> ArrayModel {
        let c = 299_792_458.0;
        let s = c / (2.0 * 7e9);
        let mut pos = Vec::new();
        for iz in 0..3 {
            for iy in 0..3 {
                for ix in 0..3 {
                    pos.push(glam::DVec3::new(
                        (ix as f64 - 1.0) * s,
                        (iy as f64 - 1.0) * s,
                        (iz as f64 - 1.0) * s,
                    ));
                }
            }
        }
        let n = 128;
        let df = 2e9 / n as f64;
        ArrayModel::uniform(pos, 7e9 - (n as f64 - 1.0) / 2.0 * df, df, n, c)
    }

    #[test]
    fn paths_in_the_channel_confirm_their_images_and_not_the_others() {
        // CFRs synthesised here (the model of radio::mpc) from the LOS and the six first-order
        // images except y1's (blocked), at 20 poses; every first-order hypothesis is tested.
        let array = cube();
        let ex = Extractor::new(&array, &MpcParams::default()).unwrap();
        let c = array.speed_of_light;
        let pa = Vector3::new(1.0, 0.5, 2.0);
        let planes = room();
        let inside = Vector3::new(2.0, 1.5, 1.0);
        let hyps = mirror_hypotheses(&[pa], &planes, &inside, 1, 0.05);
        let sigma2: f64 = 1e-6;
        let mut rng = Rng::new(5, 0);
        let mut cfrs = Vec::new();
        let mut poses = Vec::new();
        for k in 0..20 {
            let t = k as f64 / 19.0;
            let pose = Isometry3::new(
                Vector3::new(1.5 + 1.5 * t, 1.0 + 0.8 * t, 1.4),
                Vector3::new(0.1 * t, 1.0 + 0.5 * t, 0.05),
            );
            let mut sources: Vec<(Vector3<f64>, f64)> = vec![(pa, 1.0)];
            sources.extend(
                hyps.iter()
                    .filter(|h| h.planes != [5])
                    .map(|h| (h.position, 0.5)),
            );
            let mut h = Vec::new();
            for r in &array.positions_body {
                for &f in &array.frequencies {
                    let (mut re, mut im) = (0.0, 0.0);
                    for (src, gain) in &sources {
                        let p = predicted_path(&pose, src);
                        let u = p.direction.normalize();
                        // 40 dB matched-filter SNR at 1 m, falling with distance.
                        let amp = gain * (1e4 * sigma2 / (27.0 * 128.0)).sqrt() / p.distance;
                        let cycles = f * (p.distance - u.dot(*r)) / c;
                        let (s, co) = (-std::f64::consts::TAU * cycles.fract()).sin_cos();
                        re += amp * co;
                        im += amp * s;
                    }
                    let sd = (sigma2 / 2.0_f64).sqrt();
                    h.push([
                        (re + sd * rng.normal()) as f32,
                        (im + sd * rng.normal()) as f32,
                    ]);
                }
            }
            cfrs.push(h);
            poses.push(pose);
        }
        let frames: Vec<FrameChannel<'_>> = cfrs
            .iter()
            .zip(&poses)
            .map(|(h, p)| FrameChannel {
                pose: *p,
                per_pa: vec![(&h[..], Vec::new())],
            })
            .collect();
        let ev = evidence(&ex, sigma2, &[pa], &hyps, &frames, 10.0, 3.0).unwrap();
        for (h, e) in hyps.iter().zip(&ev) {
            println!("{:?}: {e:?}", h.planes);
            assert_eq!(e.tested, 20);
            if h.planes == [5] {
                assert!(e.detected <= 1, "blocked y1 detected: {e:?}");
            } else {
                assert!(e.detected >= 19, "{:?} missed: {e:?}", h.planes);
            }
        }
        // A pose 50 cm off makes the tests miss (the predictions leave the paths' cells).
        let off: Vec<FrameChannel<'_>> = cfrs
            .iter()
            .zip(&poses)
            .map(|(h, p)| FrameChannel {
                pose: Isometry3::from_parts(
                    (p.translation.vector + Vector3::new(0.5, -0.4, 0.3)).into(),
                    p.rotation,
                ),
                per_pa: vec![(&h[..], Vec::new())],
            })
            .collect();
        let ev_off = evidence(&ex, sigma2, &[pa], &hyps, &off, 10.0, 3.0).unwrap();
        let hits: usize = ev_off.iter().map(|e| e.detected).sum();
        let hits_true: usize = ev.iter().map(|e| e.detected).sum();
        assert!(hits * 2 < hits_true, "{hits} of {hits_true}");
    }
}

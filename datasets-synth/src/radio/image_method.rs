//! The geometry of specular reflections by the image method: the room's reflecting surfaces,
//! the virtual anchors (mirror images of each base station), and the back-tracing of the
//! reflection points that decides whether a path is valid and gives its length, delay, angle of
//! arrival and gain.

use super::{BaseStation, RadioConfig, RadioError};
use crate::scene::{Scene, Tracer};
use glam::{DMat3, DMat4, DVec3};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// How far (metres) a reflection point may lie outside its surface rectangle and still count.
pub const SURFACE_TOLERANCE: f64 = 1e-6;

/// A reflecting room surface (one entry of `surfaces.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReflectingSurface {
    /// Index into [`Scene::surfaces`] (and the surface index used by VAs and paths).
    pub index: usize,
    /// Surface name (`floor`, `ceiling`, `wall_x0`, …).
    pub name: String,
    /// Radio material label.
    pub label: String,
    /// Magnitude of the specular reflection coefficient, in [0, 1].
    pub reflection_coefficient: f64,
    /// Unit normal pointing into the room.
    pub normal: [f64; 3],
    /// Plane offset: points x on the surface satisfy `normal · x = offset`.
    pub offset: f64,
    /// The rectangle's corners, counter-clockwise seen from inside the room:
    /// `(c1 − c0) × (c3 − c0)` points along `normal`.
    pub corners: [[f64; 3]; 4],
}

impl ReflectingSurface {
    /// Signed distance of `p` from the plane, positive on the room side.
    pub fn signed_distance(&self, p: DVec3) -> f64 {
        DVec3::from(self.normal).dot(p) - self.offset
    }

    /// The mirror image of `p` in the plane.
    pub fn mirror(&self, p: DVec3) -> DVec3 {
        p - 2.0 * self.signed_distance(p) * DVec3::from(self.normal)
    }

    /// Whether `q` (a point on the plane) lies on the rectangle, up to `tolerance` metres.
    pub fn contains(&self, q: DVec3, tolerance: f64) -> bool {
        let c0 = DVec3::from(self.corners[0]);
        let rel = q - c0;
        [self.corners[1], self.corners[3]].iter().all(|c| {
            let e = DVec3::from(*c) - c0;
            let len = e.length();
            let s = rel.dot(e) / len;
            s >= -tolerance && s <= len + tolerance
        })
    }
}

/// The reflecting surfaces of `scene`: its six room surfaces, each the room-sized rectangle on
/// its (axis-aligned) plane, with its radio material.
pub fn reflecting_surfaces(scene: &Scene) -> Result<Vec<ReflectingSurface>, RadioError> {
    let e = scene.extent();
    scene
        .surfaces
        .iter()
        .enumerate()
        .map(|(index, s)| {
            let n = DVec3::from(s.normal);
            let axis = (0..3).find(|&k| (n[k].abs() - 1.0).abs() < 1e-9);
            let Some(k) = axis.filter(|&k| (n - n[k] * unit(k)).length() < 1e-9) else {
                return Err(RadioError::Scene {
                    scene: scene.name.clone(),
                    message: format!(
                        "surface {} has normal {:?}; only axis-aligned rooms are supported",
                        s.name, s.normal
                    ),
                });
            };
            let (u, w) = ((k + 1) % 3, (k + 2) % 3);
            let v = s.offset / n[k];
            let corner = |a: f64, b: f64| {
                let mut c = [0.0; 3];
                c[k] = v;
                c[u] = a;
                c[w] = b;
                c
            };
            let (lu, lw) = (e[u], e[w]);
            // e_u × e_w = e_k: counter-clockwise in (u, w) faces +e_k.
            let corners = if n[k] > 0.0 {
                [
                    corner(0.0, 0.0),
                    corner(lu, 0.0),
                    corner(lu, lw),
                    corner(0.0, lw),
                ]
            } else {
                [
                    corner(0.0, 0.0),
                    corner(0.0, lw),
                    corner(lu, lw),
                    corner(lu, 0.0),
                ]
            };
            Ok(ReflectingSurface {
                index,
                name: s.name.clone(),
                label: s.material.radio.label.clone(),
                reflection_coefficient: s.material.radio.reflection_coefficient,
                normal: s.normal,
                offset: s.offset,
                corners,
            })
        })
        .collect()
}

fn unit(k: usize) -> DVec3 {
    let mut v = DVec3::ZERO;
    v[k] = 1.0;
    v
}

/// A virtual anchor (one entry of `vas.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VirtualAnchor {
    /// Base station id.
    pub bs: usize,
    /// VA id within its base station: 0 for the base station itself, then order 1 in surface
    /// order, then order 2 (first surface major, second minor).
    pub id: usize,
    /// Reflection order (0 = line of sight).
    pub order: usize,
    /// Surface indices in the order the wave hits them from the base station to the UE.
    pub surfaces: Vec<usize>,
    /// World position, metres.
    pub position: [f64; 3],
    /// Number of frames in which this VA's path is valid (0 until a simulation counts them).
    pub visible_frames: usize,
}

/// The VAs of base station `bs` up to `max_order` (see [`VirtualAnchor::id`] for the order).
pub fn virtual_anchors(
    bs: &BaseStation,
    surfaces: &[ReflectingSurface],
    max_order: usize,
) -> Vec<VirtualAnchor> {
    let p = DVec3::from(bs.position);
    let mut out = vec![VirtualAnchor {
        bs: bs.id,
        id: 0,
        order: 0,
        surfaces: Vec::new(),
        position: bs.position,
        visible_frames: 0,
    }];
    if max_order >= 1 {
        for s in surfaces {
            out.push(VirtualAnchor {
                bs: bs.id,
                id: out.len(),
                order: 1,
                surfaces: vec![s.index],
                position: s.mirror(p).to_array(),
                visible_frames: 0,
            });
        }
    }
    if max_order >= 2 {
        for (i, si) in surfaces.iter().enumerate() {
            let first = si.mirror(p);
            for (j, sj) in surfaces.iter().enumerate() {
                if i == j {
                    continue;
                }
                out.push(VirtualAnchor {
                    bs: bs.id,
                    id: out.len(),
                    order: 2,
                    surfaces: vec![si.index, sj.index],
                    position: sj.mirror(first).to_array(),
                    visible_frames: 0,
                });
            }
        }
    }
    out
}

/// One specular path at one frame (an entry of `paths.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RadioPath {
    /// Base station id.
    pub bs: usize,
    /// VA id within the base station.
    pub va: usize,
    /// Reflection order.
    pub order: usize,
    /// Surface indices in the order the wave hits them.
    pub surfaces: Vec<usize>,
    /// The VA's world position, metres.
    pub va_position: [f64; 3],
    /// Reflection points in the order the wave hits them (BS side first), metres.
    pub reflection_points: Vec<[f64; 3]>,
    /// Path length ‖VA − p_UE‖, metres.
    pub distance_m: f64,
    /// Delay distance / c, seconds.
    pub delay_s: f64,
    /// Azimuth of arrival in the body frame, `atan2(u.x, u.z)`, radians (0 forward, + right).
    pub aoa_azimuth_rad: f64,
    /// Elevation of arrival in the body frame, `asin(−u.y)`, radians (+ up).
    pub aoa_elevation_rad: f64,
    /// Unit vector from the UE towards where the wave comes from (last reflection point or the
    /// base station), world frame.
    pub arrival_direction_world: [f64; 3],
    /// Complex amplitude `[re, im]` (real: Π reflection coefficients · c / (4π fc d)).
    pub gain: [f64; 2],
}

/// The true paths of one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FramePaths {
    /// Frame index.
    pub frame: usize,
    /// Timestamp, seconds (frame / fps, as in groundtruth.txt).
    pub timestamp: f64,
    /// Valid paths, base station major, VA id minor.
    pub paths: Vec<RadioPath>,
}

/// `paths.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PathsFile {
    /// One entry per frame.
    pub frames: Vec<FramePaths>,
}

/// Back-traces the reflection points of `va` (of the base station at `bs`) seen from `ue`;
/// `None` when the path is geometrically invalid or blocked (see the module doc).
pub fn trace_path(
    tracer: &Tracer<'_>,
    surfaces: &[ReflectingSurface],
    va: &VirtualAnchor,
    bs: DVec3,
    ue: DVec3,
) -> Option<Vec<DVec3>> {
    // images[k]: the source mirrored in the first k surfaces (images[order] is the VA).
    let mut images = Vec::with_capacity(va.order + 1);
    images.push(bs);
    for &s in &va.surfaces {
        let last = images[images.len() - 1];
        images.push(surfaces.get(s)?.mirror(last));
    }
    let mut points = Vec::with_capacity(va.order);
    let mut from = ue;
    for k in (0..va.order).rev() {
        let s = surfaces.get(va.surfaces[k])?;
        let target = images[k + 1];
        let (da, db) = (s.signed_distance(from), s.signed_distance(target));
        if !(da > 0.0 && db < 0.0) {
            return None;
        }
        let t = da / (da - db);
        if !(t > 1e-9 && t < 1.0 - 1e-9) {
            return None;
        }
        let q = from + (target - from) * t;
        if !s.contains(q, SURFACE_TOLERANCE) {
            return None;
        }
        points.push(q);
        from = q;
    }
    points.reverse();
    let mut prev = bs;
    for &q in points.iter().chain(std::iter::once(&ue)) {
        if tracer.occluded(prev, q) {
            return None;
        }
        prev = q;
    }
    Some(points)
}

/// The valid paths of every VA in `vas` (`bs_positions[bs id]` the base stations) for a UE with
/// pose `c2w`, in the order of `vas`.
pub fn trace_paths(
    tracer: &Tracer<'_>,
    surfaces: &[ReflectingSurface],
    vas: &[VirtualAnchor],
    bs_positions: &[[f64; 3]],
    c2w: &DMat4,
    cfg: &RadioConfig,
) -> Vec<RadioPath> {
    let rot = DMat3::from_mat4(*c2w);
    let ue = c2w.w_axis.truncate();
    let c = cfg.speed_of_light;
    vas.iter()
        .filter_map(|va| {
            let bs = DVec3::from(*bs_positions.get(va.bs)?);
            let points = trace_path(tracer, surfaces, va, bs, ue)?;
            let vp = DVec3::from(va.position);
            let distance = (vp - ue).length();
            let towards = points.last().copied().unwrap_or(bs) - ue;
            if distance < 1e-6 || towards.length() < 1e-9 {
                return None;
            }
            let u = towards.normalize();
            let ub = rot.transpose() * u;
            let coefficient: f64 = va
                .surfaces
                .iter()
                .map(|&s| surfaces[s].reflection_coefficient)
                .product();
            let gain = coefficient * c / (4.0 * PI * cfg.fc_hz * distance);
            Some(RadioPath {
                bs: va.bs,
                va: va.id,
                order: va.order,
                surfaces: va.surfaces.clone(),
                va_position: va.position,
                reflection_points: points.iter().map(|p| p.to_array()).collect(),
                distance_m: distance,
                delay_s: distance / c,
                aoa_azimuth_rad: ub.x.atan2(ub.z),
                aoa_elevation_rad: (-ub.y).clamp(-1.0, 1.0).asin(),
                arrival_direction_world: u.to_array(),
                gain: [gain, 0.0],
            })
        })
        .collect()
}

//! The analytic ground-truth scene: an axis-aligned room (floor, ceiling, four walls) with
//! furniture-like boxes, slabs and vertical cylinders, point lights, and per-surface visual and
//! radio materials. Everything the renderer, the trajectory generator and the radio simulator
//! need to know is here, and the whole scene serialises to `scene.json`.
//!
//! World frame: right-handed, z up, metres; the room spans [0, Lx] × [0, Ly] × [0, H].

use crate::texture::Texture;
use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

/// How a surface reflects radio waves (for the multipath simulation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RadioMaterial {
    /// Material label, e.g. `concrete`, `plasterboard`, `glass`, `wood`, `metal`.
    pub label: String,
    /// Magnitude of the specular reflection coefficient, in [0, 1].
    pub reflection_coefficient: f64,
}

impl RadioMaterial {
    /// A labelled material.
    pub fn new(label: &str, reflection_coefficient: f64) -> Self {
        Self {
            label: label.to_owned(),
            reflection_coefficient,
        }
    }
}

/// Visual and radio appearance of a surface.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Material {
    /// Pattern that blends `color_a` (t = 0) and `color_b` (t = 1).
    pub texture: Texture,
    /// Linear RGB albedo where the pattern is 0.
    pub color_a: [f64; 3],
    /// Linear RGB albedo where the pattern is 1.
    pub color_b: [f64; 3],
    /// Radio reflection properties.
    pub radio: RadioMaterial,
}

impl Material {
    /// Linear albedo at surface coordinates (u, v).
    pub fn albedo(&self, u: f64, v: f64) -> DVec3 {
        let t = self.texture.eval(u, v);
        DVec3::from(self.color_a).lerp(DVec3::from(self.color_b), t)
    }
}

/// One of the six bounding planes of the room.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoomSurface {
    /// `floor`, `ceiling`, `wall_x0`, `wall_x1`, `wall_y0`, `wall_y1`.
    pub name: String,
    /// Unit normal pointing into the room.
    pub normal: [f64; 3],
    /// Signed offset: points p on the plane satisfy normal · p = offset.
    pub offset: f64,
    /// Appearance.
    pub material: Material,
}

/// Shape of a piece of furniture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Shape {
    /// Box rotated by `yaw` about the vertical axis through `center`.
    Box {
        /// Centre, metres.
        center: [f64; 3],
        /// Half extents along the box's own axes, metres.
        half: [f64; 3],
        /// Rotation about z, radians.
        yaw: f64,
    },
    /// Vertical cylinder standing on `base` (centre of its bottom disc).
    Cylinder {
        /// Centre of the bottom disc, metres.
        base: [f64; 3],
        /// Radius, metres.
        radius: f64,
        /// Height, metres.
        height: f64,
    },
}

/// A piece of furniture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Object {
    /// Unique name, e.g. `table_0`.
    pub name: String,
    /// Furniture category (`table`, `cabinet`, `sofa`, `rug`, `painting`, ...).
    pub category: String,
    /// Index of the furniture item this part belongs to (a table's top and legs share one).
    pub item: usize,
    /// Geometry.
    pub shape: Shape,
    /// Appearance.
    pub material: Material,
}

/// An isotropic point light.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Light {
    /// Position, metres.
    pub position: [f64; 3],
    /// Linear RGB intensity: irradiance at 1 m on a surface facing the light.
    pub intensity: [f64; 3],
}

/// The whole ground-truth scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// Preset name.
    pub name: String,
    /// Seed the scene was generated with.
    pub seed: u64,
    /// Room extent [Lx, Ly, H], metres.
    pub size: [f64; 3],
    /// Floor, ceiling, walls.
    pub surfaces: Vec<RoomSurface>,
    /// Furniture.
    pub objects: Vec<Object>,
    /// Point lights (inside the room, so walls never shadow).
    pub lights: Vec<Light>,
    /// Ambient irradiance (linear RGB).
    pub ambient: [f64; 3],
}

/// Which surface a ray hit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SurfaceId {
    /// Index into `Scene::surfaces`.
    Room(usize),
    /// Index into `Scene::objects`.
    Object(usize),
}

/// A ray–scene intersection.
#[derive(Debug, Clone, Copy)]
pub struct Hit {
    /// Ray parameter (distance for a unit direction).
    pub t: f64,
    /// Unit geometric normal facing the ray origin.
    pub normal: DVec3,
    /// Surface coordinates in metres for texturing.
    pub uv: DVec2,
    /// What was hit.
    pub surface: SurfaceId,
}

const EPS: f64 = 1e-9;

fn rot_z(v: DVec3, yaw: f64) -> DVec3 {
    let (s, c) = yaw.sin_cos();
    DVec3::new(c * v.x - s * v.y, s * v.x + c * v.y, v.z)
}

/// Texture coordinates on an axis-aligned face with normal along `axis` (0, 1, 2).
fn face_uv(p: DVec3, axis: usize) -> DVec2 {
    match axis {
        0 => DVec2::new(p.y, p.z),
        1 => DVec2::new(p.x, p.z),
        _ => DVec2::new(p.x, p.y),
    }
}

/// First intersection with t in (t_min, t_max) of the ray o + t d with the upright cylinder of
/// `radius` and `height` standing on `base`: (t, normal, texture coordinates).
fn intersect_cylinder(
    base: DVec3,
    radius: f64,
    height: f64,
    o: DVec3,
    d: DVec3,
    t_min: f64,
    t_max: f64,
) -> Option<(f64, DVec3, DVec2)> {
    let lo = o - base;
    let mut best: Option<(f64, DVec3, DVec2)> = None;
    // Side: |(lo + t d)_xy| = r.
    let a = d.x * d.x + d.y * d.y;
    if a > EPS {
        let bb = 2.0 * (lo.x * d.x + lo.y * d.y);
        let cc = lo.x * lo.x + lo.y * lo.y - radius * radius;
        let disc = bb * bb - 4.0 * a * cc;
        if disc >= 0.0 {
            let t = (-bb - disc.sqrt()) / (2.0 * a);
            if t > t_min && t < t_max {
                let p = lo + d * t;
                if p.z >= 0.0 && p.z <= height {
                    let n = DVec3::new(p.x, p.y, 0.0) / radius;
                    let uv = DVec2::new(p.y.atan2(p.x) * radius, p.z);
                    best = Some((t, n, uv));
                }
            }
        }
    }
    // Caps.
    if d.z.abs() > EPS {
        for (z, nz) in [(0.0, -1.0), (height, 1.0)] {
            let t = (z - lo.z) / d.z;
            if t > t_min && t < t_max && best.is_none_or(|(bt, _, _)| t < bt) {
                let p = lo + d * t;
                if p.x * p.x + p.y * p.y <= radius * radius && nz * d.z < 0.0 {
                    best = Some((t, DVec3::new(0.0, 0.0, nz), DVec2::new(p.x, p.y)));
                }
            }
        }
    }
    best
}

impl Shape {
    /// First intersection with t in (t_min, t_max) of the ray o + t d.
    pub fn intersect(
        &self,
        o: DVec3,
        d: DVec3,
        t_min: f64,
        t_max: f64,
    ) -> Option<(f64, DVec3, DVec2)> {
        match *self {
            Shape::Box { center, half, yaw } => {
                let c = DVec3::from(center);
                let h = DVec3::from(half);
                let lo = rot_z(o - c, -yaw);
                let ld = rot_z(d, -yaw);
                let (mut t0, mut t1) = (t_min, t_max);
                let mut axis_in = usize::MAX;
                for a in 0..3 {
                    let (oa, da, ha) = (lo[a], ld[a], h[a]);
                    if da.abs() < EPS {
                        if oa.abs() > ha {
                            return None;
                        }
                        continue;
                    }
                    let inv = 1.0 / da;
                    let (mut ta, mut tb) = ((-ha - oa) * inv, (ha - oa) * inv);
                    if ta > tb {
                        std::mem::swap(&mut ta, &mut tb);
                    }
                    if ta > t0 {
                        t0 = ta;
                        axis_in = a;
                    }
                    t1 = t1.min(tb);
                    if t0 > t1 {
                        return None;
                    }
                }
                // Rays starting inside the box (never the case for cameras) see no entry face.
                if axis_in == usize::MAX {
                    return None;
                }
                let mut n = DVec3::ZERO;
                n[axis_in] = -ld[axis_in].signum();
                let lp = lo + ld * t0;
                // Texture coordinates relative to the box corner so patterns are box-local.
                let uv = face_uv(lp + h, axis_in);
                Some((t0, rot_z(n, yaw), uv))
            }
            Shape::Cylinder {
                base,
                radius,
                height,
            } => intersect_cylinder(DVec3::from(base), radius, height, o, d, t_min, t_max),
        }
    }

    /// Signed distance from p to the shape (negative inside).
    pub fn signed_distance(&self, p: DVec3) -> f64 {
        match *self {
            Shape::Box { center, half, yaw } => {
                let q = rot_z(p - DVec3::from(center), -yaw).abs() - DVec3::from(half);
                q.max(DVec3::ZERO).length() + q.max_element().min(0.0)
            }
            Shape::Cylinder {
                base,
                radius,
                height,
            } => {
                let l = p - DVec3::from(base);
                let dr = DVec2::new(l.x, l.y).length() - radius;
                let dz = (l.z - height / 2.0).abs() - height / 2.0;
                let q = DVec2::new(dr, dz);
                q.max(DVec2::ZERO).length() + q.max_element().min(0.0)
            }
        }
    }

    /// Axis-aligned bounding box (min, max) of the shape.
    pub fn bounds(&self) -> (DVec3, DVec3) {
        match *self {
            Shape::Box { center, half, yaw } => {
                let (s, c) = yaw.sin_cos();
                let ex = c.abs() * half[0] + s.abs() * half[1];
                let ey = s.abs() * half[0] + c.abs() * half[1];
                let e = DVec3::new(ex, ey, half[2]);
                (DVec3::from(center) - e, DVec3::from(center) + e)
            }
            Shape::Cylinder {
                base,
                radius,
                height,
            } => {
                let b = DVec3::from(base);
                (
                    b - DVec3::new(radius, radius, 0.0),
                    b + DVec3::new(radius, radius, height),
                )
            }
        }
    }
}

impl Scene {
    /// Room extent as a vector.
    pub fn extent(&self) -> DVec3 {
        DVec3::from(self.size)
    }

    /// Nearest intersection of the ray o + t d (d need not be unit) with t in (t_min, ∞).
    /// (Builds a [`Tracer`]; for many rays build one with [`Scene::tracer`] and reuse it.)
    pub fn intersect(&self, o: DVec3, d: DVec3, t_min: f64) -> Option<Hit> {
        self.tracer().intersect(o, d, t_min)
    }

    /// A ray tracer with per-object bounds and rotations precomputed.
    pub fn tracer(&self) -> Tracer<'_> {
        let prims = self
            .objects
            .iter()
            .map(|o| {
                let (lo, hi) = o.shape.bounds();
                Prim { lo, hi }
            })
            .collect();
        Tracer { scene: self, prims }
    }

    /// Material of a surface.
    pub fn material(&self, id: SurfaceId) -> &Material {
        match id {
            SurfaceId::Room(i) => &self.surfaces[i].material,
            SurfaceId::Object(i) => &self.objects[i].material,
        }
    }

    /// Distance from p to the nearest wall, floor, ceiling or object (negative when outside the
    /// room or inside an object): the free-space measure of the trajectory generator.
    pub fn clearance(&self, p: DVec3) -> f64 {
        let e = self.extent();
        let room = p.min_element().min((e - p).min_element());
        self.objects
            .iter()
            .map(|o| o.shape.signed_distance(p))
            .fold(room, f64::min)
    }

    /// Checks the scene for consistency (positive sizes, objects inside the room and apart).
    pub fn validate(&self) -> Result<(), String> {
        let e = self.extent();
        if e.min_element().is_nan() || e.min_element() <= 0.0 {
            return Err(format!("room size {:?} must be positive", self.size));
        }
        for (i, a) in self.objects.iter().enumerate() {
            let (lo, hi) = a.shape.bounds();
            if lo.min_element() < -1e-9 || (hi - e).max_element() > 1e-9 {
                return Err(format!("object {} leaves the room", a.name));
            }
            // Parts of one item (a table's top and legs) may touch; different items may not.
            for b in self.objects[i + 1..].iter().filter(|b| b.item != a.item) {
                if footprints_overlap(&a.shape, &b.shape, 0.0) {
                    return Err(format!("objects {} and {} overlap", a.name, b.name));
                }
            }
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy)]
struct Prim {
    lo: DVec3,
    hi: DVec3,
}

/// Entry and exit of the ray o + t d (with 1/d given) through the box [lo, hi], clipped to
/// (t_min, t_max); None when it misses.
fn slab(o: DVec3, inv: DVec3, lo: DVec3, hi: DVec3, t_min: f64, t_max: f64) -> Option<(f64, f64)> {
    let a = (lo - o) * inv;
    let b = (hi - o) * inv;
    // NaN from 0 × inf (ray on a slab plane) is dropped by min/max, which keep the other value.
    let t0 = a.min(b).max_element().max(t_min);
    let t1 = a.max(b).min_element().min(t_max);
    (t0 <= t1).then_some((t0, t1))
}

/// Ray queries against a scene, with each object's bounding box tested first.
#[derive(Debug)]
pub struct Tracer<'a> {
    scene: &'a Scene,
    prims: Vec<Prim>,
}

impl Tracer<'_> {
    /// Nearest intersection of the ray o + t d with t in (t_min, ∞).
    pub fn intersect(&self, o: DVec3, d: DVec3, t_min: f64) -> Option<Hit> {
        let scene = self.scene;
        let mut best: Option<Hit> = None;
        let mut t_max = f64::INFINITY;
        for (i, s) in scene.surfaces.iter().enumerate() {
            let n = DVec3::from(s.normal);
            let dn = n.dot(d);
            // Only surfaces whose inner side faces the ray.
            if dn >= -EPS {
                continue;
            }
            let t = (s.offset - n.dot(o)) / dn;
            if t > t_min && t < t_max {
                let p = o + d * t;
                let axis = if n.x.abs() > 0.5 {
                    0
                } else if n.y.abs() > 0.5 {
                    1
                } else {
                    2
                };
                t_max = t;
                best = Some(Hit {
                    t,
                    normal: n,
                    uv: face_uv(p, axis),
                    surface: SurfaceId::Room(i),
                });
            }
        }
        let inv = d.recip();
        for (i, (obj, prim)) in scene.objects.iter().zip(&self.prims).enumerate() {
            if slab(o, inv, prim.lo, prim.hi, t_min, t_max).is_none() {
                continue;
            }
            if let Some((t, n, uv)) = obj.shape.intersect(o, d, t_min, t_max) {
                t_max = t;
                best = Some(Hit {
                    t,
                    normal: n,
                    uv,
                    surface: SurfaceId::Object(i),
                });
            }
        }
        best
    }

    /// Whether the segment from p to q is blocked by an object (the room is convex, so only
    /// furniture can block a light inside it).
    pub fn occluded(&self, p: DVec3, q: DVec3) -> bool {
        let d = q - p;
        let inv = d.recip();
        let (t0, t1) = (1e-6, 1.0 - 1e-6);
        self.scene.objects.iter().zip(&self.prims).any(|(o, prim)| {
            slab(p, inv, prim.lo, prim.hi, t0, t1).is_some()
                && o.shape.intersect(p, d, t0, t1).is_some()
        })
    }

    /// Linear RGB radiance leaving the hit point towards the viewer: albedo × (ambient +
    /// Σ unshadowed Lambertian point-light irradiance). View-independent.
    pub fn shade(&self, p: DVec3, hit: &Hit) -> DVec3 {
        let scene = self.scene;
        let albedo = scene.material(hit.surface).albedo(hit.uv.x, hit.uv.y);
        let mut irradiance = DVec3::from(scene.ambient);
        // Offset the shadow-ray origin off the surface to avoid self-intersection.
        let origin = p + hit.normal * 1e-6;
        for light in &scene.lights {
            let lp = DVec3::from(light.position);
            let to_light = lp - origin;
            let dist2 = to_light.length_squared();
            let cos = hit.normal.dot(to_light) / dist2.sqrt();
            if cos <= 0.0 || self.occluded(origin, lp) {
                continue;
            }
            irradiance += DVec3::from(light.intensity) * (cos / dist2);
        }
        albedo * irradiance
    }
}

/// Whether two shapes overlap, with their 3D bounds grown by `margin` (conservative for rotated
/// boxes: their axis-aligned bounds are tested).
pub fn footprints_overlap(a: &Shape, b: &Shape, margin: f64) -> bool {
    let (alo, ahi) = a.bounds();
    let (blo, bhi) = b.bounds();
    let m = DVec3::splat(margin);
    (alo - m).cmplt(bhi).all() && (blo - m).cmplt(ahi).all()
}

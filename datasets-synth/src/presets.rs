//! Seeded, procedural Replica-like rooms. A preset fixes the room's size, its furniture list and
//! its palette; the seed places the furniture (without overlap, leaving walking space) and varies
//! the texture phases. `Scene::preset(name, seed)` is the only entry point. The presets' looks
//! and furniture lists are data (`styles::STYLES`); this module fills the seeds into them and
//! lays the furniture out.

use crate::rng::Rng;
use crate::scene::{
    Light, Material, Object, RadioMaterial, RoomSurface, Scene, Shape, footprints_overlap,
};
use crate::texture::Texture;
use glam::DVec3;
use styles::{MaterialSpec, PartsSpec, STYLES, StyleSpec};

mod styles;

/// Names of the presets, in the order `mipslam synth --list` prints them.
pub const PRESETS: &[(&str, &str)] = &[
    (
        "room0",
        "living room 6.5 x 5.0 x 2.7 m: sofa, armchair, coffee table, shelf, lamp, rug, paintings",
    ),
    (
        "room1",
        "bedroom 5.2 x 4.4 x 2.6 m: bed, nightstands, wardrobe, desk, chair, rug, posters",
    ),
    (
        "office0",
        "office 7.5 x 6.0 x 2.9 m: desks, cabinets, round table, stools, whiteboard, pillar",
    ),
];

/// Why a preset could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PresetError {
    /// The name is not a preset.
    #[error("unknown preset `{0}`; the presets are: {list}", list = PRESETS.iter().map(|p| p.0).collect::<Vec<_>>().join(", "))]
    Unknown(String),
    /// The seed left no free place for an item.
    #[error("preset {preset} with seed {seed}: no free place for the {item}; try another seed")]
    NoRoom {
        /// Preset name.
        preset: String,
        /// Seed.
        seed: u64,
        /// Furniture category.
        item: String,
    },
}

fn mat(texture: Texture, a: [f64; 3], b: [f64; 3], radio: (&str, f64)) -> Material {
    Material {
        texture,
        color_a: a,
        color_b: b,
        radio: RadioMaterial::new(radio.0, radio.1),
    }
}

const CONCRETE: (&str, f64) = ("concrete", 0.6);
const PLASTER: (&str, f64) = ("plasterboard", 0.4);
const GLASS: (&str, f64) = ("glass", 0.7);
const WOOD: (&str, f64) = ("wood", 0.3);
const METAL: (&str, f64) = ("metal", 0.9);
const FABRIC: (&str, f64) = ("fabric", 0.1);

/// Where an item may stand.
#[derive(Clone, Copy, PartialEq)]
enum Placement {
    /// Anywhere, any yaw.
    Free,
    /// Back against a wall, facing into the room.
    Wall,
    /// Hung on a wall at a height (paintings, whiteboards): a thin slab.
    OnWall { z: f64 },
}

/// A furniture item: parts in its own frame (origin on the floor at its centre, yaw 0).
struct Item {
    category: &'static str,
    placement: Placement,
    /// Half depth of the item (along its local y) for wall placement.
    half_depth: f64,
    parts: Vec<(Shape, Material)>,
}

/// An axis-aligned (yaw 0) box.
const fn boxed(center: [f64; 3], half: [f64; 3]) -> Shape {
    Shape::Box {
        center,
        half,
        yaw: 0.0,
    }
}

/// An upright cylinder of `radius` and `height` standing on `base`.
const fn cylinder(base: [f64; 3], radius: f64, height: f64) -> Shape {
    Shape::Cylinder {
        base,
        radius,
        height,
    }
}

/// The parts of a four-legged table: a top of half extents `top` (x, y) and thickness 0.06 m
/// whose upper face is at `height`, and four cylindrical legs of radius `leg_r`.
fn table_parts(
    top: [f64; 3],
    height: f64,
    leg_r: f64,
    top_m: Material,
    leg_m: Material,
) -> Vec<(Shape, Material)> {
    let th = 0.03;
    let mut parts = vec![(boxed([0.0, 0.0, height - th], [top[0], top[1], th]), top_m)];
    for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
        parts.push((
            cylinder(
                [
                    sx * (top[0] - 2.0 * leg_r),
                    sy * (top[1] - 2.0 * leg_r),
                    0.0,
                ],
                leg_r,
                height - 2.0 * th,
            ),
            leg_m.clone(),
        ));
    }
    parts
}

fn place(shape: &Shape, yaw: f64, at: DVec3) -> Shape {
    let (s, c) = yaw.sin_cos();
    let rot = |p: [f64; 3]| -> [f64; 3] {
        [
            at.x + c * p[0] - s * p[1],
            at.y + s * p[0] + c * p[1],
            at.z + p[2],
        ]
    };
    match *shape {
        Shape::Box {
            center,
            half,
            yaw: y,
        } => Shape::Box {
            center: rot(center),
            half,
            yaw: y + yaw,
        },
        Shape::Cylinder {
            base,
            radius,
            height,
        } => Shape::Cylinder {
            base: rot(base),
            radius,
            height,
        },
    }
}

/// A preset's style with its seeds filled in: what `Scene::preset` lays out.
struct Style {
    size: [f64; 3],
    walls: [Material; 4],
    floor: Material,
    ceiling: Material,
    items: Vec<Item>,
}

/// A fractal noise texture.
const fn noise(period: f64, octaves: u32, seed: u64) -> Texture {
    Texture::Noise {
        period,
        octaves,
        seed,
    }
}

/// The style of preset `name`, or `None` for an unknown name. Draws the style seed `s` and the
/// paintings' `phase` first (also for an unknown name), then fills them into the preset's
/// [`StyleSpec`].
fn style(name: &str, rng: &mut Rng) -> Option<Style> {
    let s = rng.next_u64();
    let phase = rng.range(0.0, std::f64::consts::PI);
    let spec = STYLES.iter().find(|spec| spec.name == name)?;
    Some(spec.build(s, phase))
}

/// `texture` with the style seed `s` XORed into its seed, if it has one.
fn seeded(texture: &Texture, s: u64) -> Texture {
    match *texture {
        Texture::Noise {
            period,
            octaves,
            seed,
        } => noise(period, octaves, s ^ seed),
        Texture::Glyphs { cell, seed } => Texture::Glyphs {
            cell,
            seed: s ^ seed,
        },
        ref other => other.clone(),
    }
}

impl MaterialSpec {
    /// The material, with style seed `s` and painting phase `phase`.
    fn build(&self, s: u64, phase: f64) -> Material {
        match *self {
            MaterialSpec::Plain {
                ref texture,
                color_a,
                color_b,
                radio,
            } => mat(seeded(texture, s), color_a, color_b, radio),
            MaterialSpec::Wood { seed } => mat(
                noise(0.35, 6, s ^ seed),
                [0.35, 0.2, 0.1],
                [0.6, 0.42, 0.25],
                WOOD,
            ),
            MaterialSpec::Fabric { color: c, seed } => mat(
                noise(0.12, 5, s ^ seed),
                c,
                [c[0] * 0.5, c[1] * 0.5, c[2] * 0.5],
                FABRIC,
            ),
            MaterialSpec::Painting { k_base } => mat(
                Texture::ZonePlate {
                    k: k_base + 100.0 * phase,
                    center: [0.4, 0.3],
                },
                [0.05, 0.05, 0.08],
                [0.9, 0.85, 0.7],
                GLASS,
            ),
            MaterialSpec::Rug { size } => mat(
                Texture::Checker { size },
                [0.6, 0.1, 0.1],
                [0.9, 0.8, 0.6],
                FABRIC,
            ),
        }
    }
}

impl PartsSpec {
    /// The item's shapes and materials, in its own frame.
    fn build(&self, s: u64, phase: f64) -> Vec<(Shape, Material)> {
        match self {
            PartsSpec::Pieces(pieces) => pieces
                .iter()
                .map(|(shape, m)| (shape.clone(), m.build(s, phase)))
                .collect(),
            PartsSpec::Table(t) => table_parts(
                t.top,
                t.height,
                t.leg_r,
                t.top_m.build(s, phase),
                t.leg_m.build(s, phase),
            ),
        }
    }
}

impl StyleSpec {
    /// The style, with style seed `s` and painting phase `phase`.
    fn build(&self, s: u64, phase: f64) -> Style {
        Style {
            size: self.size,
            walls: self.walls.each_ref().map(|m| m.build(s, phase)),
            floor: self.floor.build(s, phase),
            ceiling: self.ceiling.build(s, phase),
            items: self
                .items
                .iter()
                .map(|item| Item {
                    category: item.category,
                    placement: item.placement,
                    half_depth: item.half_depth,
                    parts: item.parts.build(s, phase),
                })
                .collect(),
        }
    }
}

/// Walking space kept between free-standing furniture and anything else, metres.
const WALK_MARGIN: f64 = 0.45;

/// Layout attempts before a seed is refused.
const LAYOUT_ATTEMPTS: usize = 50;

/// Places every item, or names the first that found no place.
fn layout(items: &[Item], size: DVec3, rng: &mut Rng) -> Result<Vec<Object>, String> {
    let (lx, ly) = (size.x, size.y);
    let mut objects: Vec<Object> = Vec::new();
    // Keep the room's centre free so the camera always has somewhere to walk.
    let centre_keepout = Shape::Box {
        center: [lx / 2.0, ly / 2.0, 1.0],
        half: [0.45, 0.45, 1.0],
        yaw: 0.0,
    };
    let mut counts: std::collections::BTreeMap<&str, usize> = Default::default();
    for (item_index, item) in items.iter().enumerate() {
        // Flat items (rugs) can be walked over: they need no walking margin.
        let flat = item.parts.iter().all(|(s, _)| s.bounds().1.z < 0.05);
        let mut placed = None;
        for _attempt in 0..300 {
            let (yaw, at) = match item.placement {
                Placement::Free => {
                    let yaw = rng.range(0.0, std::f64::consts::TAU);
                    let at = DVec3::new(rng.range(0.5, lx - 0.5), rng.range(0.5, ly - 0.5), 0.0);
                    (yaw, at)
                }
                Placement::Wall | Placement::OnWall { .. } => {
                    // Wall k: local +y (the item's back) points into the wall.
                    let wall = rng.below(4);
                    let z = match item.placement {
                        Placement::OnWall { z } => z,
                        _ => 0.0,
                    };
                    let d = item.half_depth + 0.002;
                    match wall {
                        0 => (
                            std::f64::consts::FRAC_PI_2,
                            DVec3::new(d, rng.range(0.8, ly - 0.8), z),
                        ),
                        1 => (
                            -std::f64::consts::FRAC_PI_2,
                            DVec3::new(lx - d, rng.range(0.8, ly - 0.8), z),
                        ),
                        2 => (
                            std::f64::consts::PI,
                            DVec3::new(rng.range(0.8, lx - 0.8), d, z),
                        ),
                        _ => (0.0, DVec3::new(rng.range(0.8, lx - 0.8), ly - d, z)),
                    }
                }
            };
            let shapes: Vec<Shape> = item.parts.iter().map(|(s, _)| place(s, yaw, at)).collect();
            let inside = shapes.iter().all(|s| {
                let (lo, hi) = s.bounds();
                lo.min_element() >= 0.0 && (hi - size).max_element() <= 0.0
            });
            let margin = match item.placement {
                Placement::OnWall { .. } => 0.05,
                _ if flat => 0.05,
                _ => WALK_MARGIN,
            };
            let clear = inside
                && shapes.iter().all(|s| {
                    (flat || !footprints_overlap(s, &centre_keepout, 0.0))
                        && objects
                            .iter()
                            .all(|o| !footprints_overlap(s, &o.shape, margin))
                });
            if clear {
                placed = Some(shapes);
                break;
            }
        }
        let shapes = placed.ok_or_else(|| item.category.to_owned())?;
        let n = counts.entry(item.category).or_default();
        for (k, (shape, (_, material))) in shapes.into_iter().zip(&item.parts).enumerate() {
            let suffix = if item.parts.len() > 1 {
                format!("_{k}")
            } else {
                String::new()
            };
            objects.push(Object {
                name: format!("{}_{}{}", item.category, n, suffix),
                category: item.category.to_owned(),
                item: item_index,
                shape,
                material: material.clone(),
            });
        }
        *n += 1;
    }
    Ok(objects)
}

impl Scene {
    /// Builds preset `name` with `seed`.
    pub fn preset(name: &str, seed: u64) -> Result<Scene, PresetError> {
        let mut rng = Rng::new(seed, 0x5CE7E);
        let style = style(name, &mut rng).ok_or_else(|| PresetError::Unknown(name.to_owned()))?;
        let [lx, ly, h] = style.size;
        let size = DVec3::from(style.size);
        let [w0, w1, w2, w3] = style.walls;
        let surfaces = vec![
            RoomSurface {
                name: "floor".into(),
                normal: [0.0, 0.0, 1.0],
                offset: 0.0,
                material: style.floor,
            },
            RoomSurface {
                name: "ceiling".into(),
                normal: [0.0, 0.0, -1.0],
                offset: -h,
                material: style.ceiling,
            },
            RoomSurface {
                name: "wall_x0".into(),
                normal: [1.0, 0.0, 0.0],
                offset: 0.0,
                material: w0,
            },
            RoomSurface {
                name: "wall_x1".into(),
                normal: [-1.0, 0.0, 0.0],
                offset: -lx,
                material: w1,
            },
            RoomSurface {
                name: "wall_y0".into(),
                normal: [0.0, 1.0, 0.0],
                offset: 0.0,
                material: w2,
            },
            RoomSurface {
                name: "wall_y1".into(),
                normal: [0.0, -1.0, 0.0],
                offset: -ly,
                material: w3,
            },
        ];

        // A seed whose random layout paints itself into a corner gets fresh draws; only when
        // every layout attempt fails is the seed refused.
        let mut objects = Err(String::new());
        for _ in 0..LAYOUT_ATTEMPTS {
            objects = layout(&style.items, size, &mut rng);
            if objects.is_ok() {
                break;
            }
        }
        let objects = objects.map_err(|item| PresetError::NoRoom {
            preset: name.to_owned(),
            seed,
            item,
        })?;

        let lights = vec![
            Light {
                position: [lx / 3.0, ly / 2.0, h - 0.35],
                intensity: [2.2, 2.1, 1.9],
            },
            Light {
                position: [2.0 * lx / 3.0, ly / 2.0 + 0.3, h - 0.35],
                intensity: [1.8, 1.9, 2.1],
            },
        ];
        Ok(Scene {
            name: name.to_owned(),
            seed,
            size: style.size,
            surfaces,
            objects,
            lights,
            ambient: [0.22, 0.22, 0.24],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_deterministic() {
        for &(name, _) in PRESETS {
            for seed in 0..8 {
                let a = Scene::preset(name, seed).unwrap();
                a.validate()
                    .unwrap_or_else(|e| panic!("{name} seed {seed}: {e}"));
                let e = a.extent();
                assert!((4.0..=8.0).contains(&e.x.max(e.y)), "{name}: {e}");
                assert!((2.5..=3.0).contains(&e.z), "{name}: {e}");
                let furniture: std::collections::BTreeSet<_> =
                    a.objects.iter().map(|o| o.item).collect();
                assert!(furniture.len() >= 6, "{name}: {furniture:?}");
                assert_eq!(a, Scene::preset(name, seed).unwrap());
                for o in &a.objects {
                    let r = o.material.radio.reflection_coefficient;
                    assert!((0.0..=1.0).contains(&r));
                }
            }
        }
        assert_ne!(
            Scene::preset("room0", 1).unwrap(),
            Scene::preset("room0", 2).unwrap()
        );
    }

    #[test]
    fn unknown_preset_names_the_choices() {
        let e = Scene::preset("kitchen9", 0).unwrap_err().to_string();
        assert!(
            e.contains("kitchen9") && e.contains("room0") && e.contains("office0"),
            "{e}"
        );
    }
}

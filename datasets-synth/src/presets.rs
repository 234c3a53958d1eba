//! Seeded, procedural Replica-like rooms. A preset fixes the room's size, its furniture list and
//! its palette; the seed places the furniture (without overlap, leaving walking space) and varies
//! the texture phases. `Scene::preset(name, seed)` is the only entry point.

use crate::rng::Rng;
use crate::scene::{
    Light, Material, Object, RadioMaterial, RoomSurface, Scene, Shape, footprints_overlap,
};
use crate::texture::Texture;
use glam::DVec3;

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

fn boxed(center: [f64; 3], half: [f64; 3]) -> Shape {
    Shape::Box {
        center,
        half,
        yaw: 0.0,
    }
}

fn table(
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
            Shape::Cylinder {
                base: [
                    sx * (top[0] - 2.0 * leg_r),
                    sy * (top[1] - 2.0 * leg_r),
                    0.0,
                ],
                radius: leg_r,
                height: height - 2.0 * th,
            },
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

struct Style {
    size: [f64; 3],
    walls: [Material; 4],
    floor: Material,
    ceiling: Material,
    items: Vec<Item>,
}

fn noise(period: f64, octaves: u32, seed: u64) -> Texture {
    Texture::Noise {
        period,
        octaves,
        seed,
    }
}

fn style(name: &str, rng: &mut Rng) -> Option<Style> {
    let s = rng.next_u64();
    let phase = rng.range(0.0, std::f64::consts::PI);
    let wood = |seed: u64| {
        mat(
            noise(0.35, 6, seed),
            [0.35, 0.2, 0.1],
            [0.6, 0.42, 0.25],
            WOOD,
        )
    };
    let fabric = |c: [f64; 3], seed: u64| {
        mat(
            noise(0.12, 5, seed),
            c,
            [c[0] * 0.5, c[1] * 0.5, c[2] * 0.5],
            FABRIC,
        )
    };
    let painting = |k: f64| {
        mat(
            Texture::ZonePlate {
                k,
                center: [0.4, 0.3],
            },
            [0.05, 0.05, 0.08],
            [0.9, 0.85, 0.7],
            GLASS,
        )
    };
    let rug = |size: f64| {
        mat(
            Texture::Checker { size },
            [0.6, 0.1, 0.1],
            [0.9, 0.8, 0.6],
            FABRIC,
        )
    };
    match name {
        "room0" => Some(Style {
            size: [6.5, 5.0, 2.7],
            walls: [
                mat(
                    noise(0.8, 7, s),
                    [0.55, 0.55, 0.5],
                    [0.8, 0.78, 0.72],
                    CONCRETE,
                ),
                mat(
                    Texture::Stripes {
                        period: 0.027,
                        angle: 0.0,
                    },
                    [0.25, 0.35, 0.55],
                    [0.75, 0.8, 0.85],
                    PLASTER,
                ),
                mat(
                    Texture::Glyphs {
                        cell: 0.04,
                        seed: s ^ 1,
                    },
                    [0.85, 0.85, 0.8],
                    [0.08, 0.08, 0.1],
                    PLASTER,
                ),
                mat(
                    Texture::Stripes {
                        period: 0.3,
                        angle: std::f64::consts::FRAC_PI_2,
                    },
                    [0.7, 0.6, 0.45],
                    [0.8, 0.72, 0.58],
                    CONCRETE,
                ),
            ],
            floor: mat(
                Texture::Checker { size: 0.3 },
                [0.3, 0.22, 0.15],
                [0.55, 0.45, 0.32],
                CONCRETE,
            ),
            ceiling: mat(
                noise(1.5, 4, s ^ 2),
                [0.85, 0.85, 0.85],
                [0.95, 0.95, 0.95],
                PLASTER,
            ),
            items: vec![
                Item {
                    category: "sofa",
                    placement: Placement::Wall,
                    half_depth: 0.45,
                    parts: vec![
                        (
                            boxed([0.0, 0.0, 0.22], [1.0, 0.45, 0.22]),
                            fabric([0.2, 0.3, 0.5], s ^ 3),
                        ),
                        (
                            boxed([0.0, 0.33, 0.6], [1.0, 0.12, 0.2]),
                            fabric([0.2, 0.3, 0.5], s ^ 4),
                        ),
                    ],
                },
                Item {
                    category: "armchair",
                    placement: Placement::Free,
                    half_depth: 0.4,
                    parts: vec![(
                        boxed([0.0, 0.0, 0.23], [0.4, 0.4, 0.23]),
                        fabric([0.6, 0.3, 0.15], s ^ 5),
                    )],
                },
                Item {
                    category: "coffee_table",
                    placement: Placement::Free,
                    half_depth: 0.35,
                    parts: table(
                        [0.6, 0.35, 0.0],
                        0.45,
                        0.025,
                        wood(s ^ 6),
                        mat(Texture::Solid, [0.1, 0.1, 0.1], [0.1, 0.1, 0.1], METAL),
                    ),
                },
                Item {
                    category: "shelf",
                    placement: Placement::Wall,
                    half_depth: 0.2,
                    parts: vec![(
                        boxed([0.0, 0.0, 0.95], [0.5, 0.2, 0.95]),
                        mat(
                            Texture::Glyphs {
                                cell: 0.05,
                                seed: s ^ 7,
                            },
                            [0.5, 0.35, 0.2],
                            [0.9, 0.85, 0.6],
                            WOOD,
                        ),
                    )],
                },
                Item {
                    category: "floor_lamp",
                    placement: Placement::Free,
                    half_depth: 0.2,
                    parts: vec![
                        (
                            Shape::Cylinder {
                                base: [0.0, 0.0, 0.0],
                                radius: 0.03,
                                height: 1.4,
                            },
                            mat(Texture::Solid, [0.7, 0.7, 0.72], [0.7, 0.7, 0.72], METAL),
                        ),
                        (
                            Shape::Cylinder {
                                base: [0.0, 0.0, 1.4],
                                radius: 0.2,
                                height: 0.3,
                            },
                            mat(
                                Texture::Stripes {
                                    period: 0.02,
                                    angle: 0.0,
                                },
                                [0.95, 0.9, 0.75],
                                [0.7, 0.6, 0.4],
                                FABRIC,
                            ),
                        ),
                    ],
                },
                Item {
                    category: "rug",
                    placement: Placement::Free,
                    half_depth: 0.6,
                    parts: vec![(boxed([0.0, 0.0, 0.005], [0.8, 0.6, 0.005]), rug(0.012))],
                },
                Item {
                    category: "plant_pot",
                    placement: Placement::Free,
                    half_depth: 0.2,
                    parts: vec![(
                        Shape::Cylinder {
                            base: [0.0, 0.0, 0.0],
                            radius: 0.18,
                            height: 0.5,
                        },
                        mat(
                            noise(0.05, 5, s ^ 8),
                            [0.6, 0.3, 0.2],
                            [0.3, 0.5, 0.2],
                            CONCRETE,
                        ),
                    )],
                },
                Item {
                    category: "painting",
                    placement: Placement::OnWall { z: 1.5 },
                    half_depth: 0.01,
                    parts: vec![(
                        boxed([0.0, 0.0, 0.0], [0.45, 0.01, 0.35]),
                        painting(400.0 + 100.0 * phase),
                    )],
                },
                Item {
                    category: "painting",
                    placement: Placement::OnWall { z: 1.6 },
                    half_depth: 0.01,
                    parts: vec![(
                        boxed([0.0, 0.0, 0.0], [0.3, 0.01, 0.4]),
                        mat(
                            Texture::Checker { size: 0.015 },
                            [0.1, 0.1, 0.1],
                            [0.9, 0.9, 0.9],
                            GLASS,
                        ),
                    )],
                },
            ],
        }),
        "room1" => Some(Style {
            size: [5.2, 4.4, 2.6],
            walls: [
                mat(
                    Texture::Stripes {
                        period: 0.04,
                        angle: 0.785,
                    },
                    [0.6, 0.5, 0.6],
                    [0.85, 0.8, 0.85],
                    PLASTER,
                ),
                mat(
                    noise(0.6, 7, s),
                    [0.5, 0.6, 0.55],
                    [0.75, 0.85, 0.8],
                    PLASTER,
                ),
                mat(
                    Texture::Checker { size: 0.1 },
                    [0.7, 0.7, 0.65],
                    [0.85, 0.85, 0.8],
                    CONCRETE,
                ),
                mat(
                    Texture::Glyphs {
                        cell: 0.06,
                        seed: s ^ 9,
                    },
                    [0.9, 0.88, 0.8],
                    [0.2, 0.15, 0.1],
                    PLASTER,
                ),
            ],
            floor: mat(
                Texture::Stripes {
                    period: 0.18,
                    angle: 0.0,
                },
                [0.45, 0.3, 0.18],
                [0.55, 0.38, 0.24],
                WOOD,
            ),
            ceiling: mat(Texture::Solid, [0.9, 0.9, 0.9], [0.9, 0.9, 0.9], PLASTER),
            items: vec![
                Item {
                    category: "bed",
                    placement: Placement::Wall,
                    half_depth: 1.0,
                    parts: vec![
                        (
                            boxed([0.0, 0.0, 0.25], [0.8, 1.0, 0.25]),
                            fabric([0.8, 0.8, 0.85], s ^ 10),
                        ),
                        (boxed([0.0, 0.95, 0.7], [0.8, 0.05, 0.2]), wood(s ^ 11)),
                    ],
                },
                Item {
                    category: "nightstand",
                    placement: Placement::Wall,
                    half_depth: 0.2,
                    parts: vec![(boxed([0.0, 0.0, 0.27], [0.22, 0.2, 0.27]), wood(s ^ 12))],
                },
                Item {
                    category: "nightstand",
                    placement: Placement::Wall,
                    half_depth: 0.2,
                    parts: vec![(boxed([0.0, 0.0, 0.27], [0.22, 0.2, 0.27]), wood(s ^ 13))],
                },
                Item {
                    category: "wardrobe",
                    placement: Placement::Wall,
                    half_depth: 0.3,
                    parts: vec![(
                        boxed([0.0, 0.0, 1.0], [0.6, 0.3, 1.0]),
                        mat(
                            Texture::Stripes {
                                period: 0.025,
                                angle: std::f64::consts::FRAC_PI_2,
                            },
                            [0.75, 0.75, 0.7],
                            [0.55, 0.5, 0.45],
                            WOOD,
                        ),
                    )],
                },
                Item {
                    category: "desk",
                    placement: Placement::Wall,
                    half_depth: 0.3,
                    parts: table(
                        [0.6, 0.3, 0.0],
                        0.75,
                        0.025,
                        mat(
                            noise(0.2, 6, s ^ 14),
                            [0.9, 0.9, 0.9],
                            [0.6, 0.6, 0.65],
                            WOOD,
                        ),
                        mat(Texture::Solid, [0.2, 0.2, 0.2], [0.2, 0.2, 0.2], METAL),
                    ),
                },
                Item {
                    category: "chair",
                    placement: Placement::Free,
                    half_depth: 0.25,
                    parts: vec![
                        (
                            boxed([0.0, 0.0, 0.23], [0.23, 0.23, 0.23]),
                            fabric([0.2, 0.5, 0.3], s ^ 15),
                        ),
                        (
                            boxed([0.0, 0.2, 0.65], [0.23, 0.03, 0.2]),
                            fabric([0.2, 0.5, 0.3], s ^ 16),
                        ),
                    ],
                },
                Item {
                    category: "rug",
                    placement: Placement::Free,
                    half_depth: 0.5,
                    parts: vec![(boxed([0.0, 0.0, 0.005], [0.7, 0.5, 0.005]), rug(0.014))],
                },
                Item {
                    category: "poster",
                    placement: Placement::OnWall { z: 1.55 },
                    half_depth: 0.01,
                    parts: vec![(
                        boxed([0.0, 0.0, 0.0], [0.35, 0.01, 0.5]),
                        painting(600.0 + 100.0 * phase),
                    )],
                },
            ],
        }),
        "office0" => Some(Style {
            size: [7.5, 6.0, 2.9],
            walls: [
                mat(
                    Texture::Checker { size: 0.02 },
                    [0.6, 0.6, 0.6],
                    [0.8, 0.8, 0.8],
                    GLASS,
                ),
                mat(
                    noise(1.0, 8, s),
                    [0.7, 0.7, 0.68],
                    [0.85, 0.85, 0.82],
                    CONCRETE,
                ),
                mat(
                    Texture::Stripes {
                        period: 0.5,
                        angle: std::f64::consts::FRAC_PI_2,
                    },
                    [0.65, 0.65, 0.7],
                    [0.8, 0.8, 0.85],
                    PLASTER,
                ),
                mat(
                    Texture::Glyphs {
                        cell: 0.035,
                        seed: s ^ 17,
                    },
                    [0.88, 0.88, 0.9],
                    [0.15, 0.2, 0.35],
                    PLASTER,
                ),
            ],
            floor: mat(
                noise(0.25, 7, s ^ 18),
                [0.25, 0.27, 0.3],
                [0.45, 0.47, 0.5],
                CONCRETE,
            ),
            ceiling: mat(
                Texture::Checker { size: 0.6 },
                [0.92, 0.92, 0.92],
                [0.8, 0.8, 0.8],
                PLASTER,
            ),
            items: vec![
                Item {
                    category: "desk",
                    placement: Placement::Wall,
                    half_depth: 0.4,
                    parts: table(
                        [0.8, 0.4, 0.0],
                        0.74,
                        0.03,
                        mat(
                            Texture::Stripes {
                                period: 0.03,
                                angle: 0.0,
                            },
                            [0.7, 0.6, 0.5],
                            [0.5, 0.4, 0.3],
                            WOOD,
                        ),
                        mat(Texture::Solid, [0.6, 0.6, 0.6], [0.6, 0.6, 0.6], METAL),
                    ),
                },
                Item {
                    category: "desk",
                    placement: Placement::Wall,
                    half_depth: 0.4,
                    parts: table(
                        [0.8, 0.4, 0.0],
                        0.74,
                        0.03,
                        mat(
                            noise(0.3, 6, s ^ 19),
                            [0.9, 0.9, 0.88],
                            [0.6, 0.6, 0.58],
                            WOOD,
                        ),
                        mat(Texture::Solid, [0.6, 0.6, 0.6], [0.6, 0.6, 0.6], METAL),
                    ),
                },
                Item {
                    category: "cabinet",
                    placement: Placement::Wall,
                    half_depth: 0.25,
                    parts: vec![(
                        boxed([0.0, 0.0, 0.65], [0.45, 0.25, 0.65]),
                        mat(
                            Texture::Stripes {
                                period: 0.022,
                                angle: 0.0,
                            },
                            [0.5, 0.52, 0.55],
                            [0.3, 0.32, 0.35],
                            METAL,
                        ),
                    )],
                },
                Item {
                    category: "cabinet",
                    placement: Placement::Wall,
                    half_depth: 0.25,
                    parts: vec![(
                        boxed([0.0, 0.0, 0.9], [0.4, 0.25, 0.9]),
                        mat(
                            Texture::Glyphs {
                                cell: 0.045,
                                seed: s ^ 20,
                            },
                            [0.8, 0.75, 0.6],
                            [0.2, 0.2, 0.2],
                            METAL,
                        ),
                    )],
                },
                Item {
                    category: "round_table",
                    placement: Placement::Free,
                    half_depth: 0.5,
                    parts: vec![
                        (
                            Shape::Cylinder {
                                base: [0.0, 0.0, 0.7],
                                radius: 0.5,
                                height: 0.04,
                            },
                            mat(
                                Texture::ZonePlate {
                                    k: 500.0,
                                    center: [0.0, 0.0],
                                },
                                [0.3, 0.2, 0.1],
                                [0.8, 0.7, 0.5],
                                WOOD,
                            ),
                        ),
                        (
                            Shape::Cylinder {
                                base: [0.0, 0.0, 0.0],
                                radius: 0.05,
                                height: 0.7,
                            },
                            mat(
                                Texture::Solid,
                                [0.15, 0.15, 0.15],
                                [0.15, 0.15, 0.15],
                                METAL,
                            ),
                        ),
                    ],
                },
                Item {
                    category: "stool",
                    placement: Placement::Free,
                    half_depth: 0.2,
                    parts: vec![(
                        Shape::Cylinder {
                            base: [0.0, 0.0, 0.0],
                            radius: 0.18,
                            height: 0.45,
                        },
                        fabric([0.7, 0.2, 0.2], s ^ 21),
                    )],
                },
                Item {
                    category: "stool",
                    placement: Placement::Free,
                    half_depth: 0.2,
                    parts: vec![(
                        Shape::Cylinder {
                            base: [0.0, 0.0, 0.0],
                            radius: 0.18,
                            height: 0.45,
                        },
                        fabric([0.2, 0.2, 0.7], s ^ 22),
                    )],
                },
                Item {
                    category: "pillar",
                    placement: Placement::Free,
                    half_depth: 0.25,
                    parts: vec![(
                        boxed([0.0, 0.0, 1.45], [0.25, 0.25, 1.45]),
                        mat(
                            noise(0.15, 6, s ^ 23),
                            [0.6, 0.6, 0.6],
                            [0.8, 0.8, 0.8],
                            CONCRETE,
                        ),
                    )],
                },
                Item {
                    category: "whiteboard",
                    placement: Placement::OnWall { z: 1.5 },
                    half_depth: 0.01,
                    parts: vec![(
                        boxed([0.0, 0.0, 0.0], [0.8, 0.01, 0.5]),
                        mat(
                            Texture::Glyphs {
                                cell: 0.025,
                                seed: s ^ 24,
                            },
                            [0.95, 0.95, 0.95],
                            [0.1, 0.1, 0.5],
                            GLASS,
                        ),
                    )],
                },
            ],
        }),
        _ => None,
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

//! The look and furniture of every preset, as data: one [`StyleSpec`] per preset with its room
//! size, the materials of its walls, floor and ceiling, and its furniture list. Seeds in this
//! table are offsets: the scene's style seed `s` (its first random draw) is XORed into them
//! when the preset is built (see `StyleSpec::build` in the parent module), and the paintings'
//! chirp rates get `100 · phase` added (`phase`, the second draw, uniform in [0, π)).

use super::{CONCRETE, FABRIC, GLASS, METAL, PLASTER, Placement, WOOD, boxed, cylinder, noise};
use crate::scene::Shape;
use crate::texture::Texture;

/// A material before the style seed is known.
pub(super) enum MaterialSpec {
    /// The texture and colours as written; the seed of a `Noise` or `Glyphs` texture is XORed
    /// with the style seed.
    Plain {
        /// Pattern (seed fields are offsets).
        texture: Texture,
        /// Albedo where the pattern is 0.
        color_a: [f64; 3],
        /// Albedo where the pattern is 1.
        color_b: [f64; 3],
        /// Radio label and reflection coefficient.
        radio: (&'static str, f64),
    },
    /// Wood grain: 6-octave noise of period 0.35 m, seed `s ^ seed`, dark to light brown.
    Wood {
        /// Seed offset.
        seed: u64,
    },
    /// Upholstery of colour `color`, shaded down to half of it by 5-octave noise of period
    /// 0.12 m, seed `s ^ seed`.
    Fabric {
        /// Colour where the noise is 0.
        color: [f64; 3],
        /// Seed offset.
        seed: u64,
    },
    /// A zone-plate picture under glass, chirp rate `k_base + 100 · phase`.
    Painting {
        /// Chirp rate before the phase is added, rad / m².
        k_base: f64,
    },
    /// A red and cream checkered rug with cells of side `size` metres.
    Rug {
        /// Cell side, metres.
        size: f64,
    },
}

/// The parts of an item, in its own frame.
pub(super) enum PartsSpec {
    /// The listed shapes, each with its material.
    Pieces(&'static [(Shape, MaterialSpec)]),
    /// A four-legged table (see the parent's `table_parts`).
    Table(TableSpec),
}

/// A four-legged table's dimensions and materials.
pub(super) struct TableSpec {
    /// Half extents of the top (x, y; z unused).
    pub top: [f64; 3],
    /// Height of the top surface, metres.
    pub height: f64,
    /// Leg radius, metres.
    pub leg_r: f64,
    /// Material of the top.
    pub top_m: &'static MaterialSpec,
    /// Material of the legs.
    pub leg_m: &'static MaterialSpec,
}

/// A furniture item of a preset.
pub(super) struct ItemSpec {
    /// Category (object names are `<category>_<n>[_<part>]`).
    pub category: &'static str,
    /// Where it may stand.
    pub placement: Placement,
    /// Half depth along its local y, for wall placement.
    pub half_depth: f64,
    /// Its parts.
    pub parts: PartsSpec,
}

/// One preset's style.
pub(super) struct StyleSpec {
    /// Preset name.
    pub name: &'static str,
    /// Room size (x, y, height), metres.
    pub size: [f64; 3],
    /// Materials of the walls x0, x1, y0, y1.
    pub walls: [MaterialSpec; 4],
    /// Floor material.
    pub floor: MaterialSpec,
    /// Ceiling material.
    pub ceiling: MaterialSpec,
    /// Furniture, in placement order.
    pub items: &'static [ItemSpec],
}

const fn mat(
    texture: Texture,
    color_a: [f64; 3],
    color_b: [f64; 3],
    radio: (&'static str, f64),
) -> MaterialSpec {
    MaterialSpec::Plain {
        texture,
        color_a,
        color_b,
        radio,
    }
}

const fn wood(seed: u64) -> MaterialSpec {
    MaterialSpec::Wood { seed }
}

const fn fabric(color: [f64; 3], seed: u64) -> MaterialSpec {
    MaterialSpec::Fabric { color, seed }
}

const fn painting(k_base: f64) -> MaterialSpec {
    MaterialSpec::Painting { k_base }
}

const fn rug(size: f64) -> MaterialSpec {
    MaterialSpec::Rug { size }
}

const fn pieces(parts: &'static [(Shape, MaterialSpec)]) -> PartsSpec {
    PartsSpec::Pieces(parts)
}

const fn table(
    top: [f64; 3],
    height: f64,
    leg_r: f64,
    top_m: &'static MaterialSpec,
    leg_m: &'static MaterialSpec,
) -> PartsSpec {
    PartsSpec::Table(TableSpec {
        top,
        height,
        leg_r,
        top_m,
        leg_m,
    })
}

/// The presets' styles, in the order of [`super::PRESETS`].
pub(super) const STYLES: &[StyleSpec] = &[
    StyleSpec {
        name: "room0",
        size: [6.5, 5.0, 2.7],
        walls: [
            mat(
                noise(0.8, 7, 0),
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
                    seed: 1,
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
            noise(1.5, 4, 2),
            [0.85, 0.85, 0.85],
            [0.95, 0.95, 0.95],
            PLASTER,
        ),
        items: &[
            ItemSpec {
                category: "sofa",
                placement: Placement::Wall,
                half_depth: 0.45,
                parts: pieces(&[
                    (
                        boxed([0.0, 0.0, 0.22], [1.0, 0.45, 0.22]),
                        fabric([0.2, 0.3, 0.5], 3),
                    ),
                    (
                        boxed([0.0, 0.33, 0.6], [1.0, 0.12, 0.2]),
                        fabric([0.2, 0.3, 0.5], 4),
                    ),
                ]),
            },
            ItemSpec {
                category: "armchair",
                placement: Placement::Free,
                half_depth: 0.4,
                parts: pieces(&[(
                    boxed([0.0, 0.0, 0.23], [0.4, 0.4, 0.23]),
                    fabric([0.6, 0.3, 0.15], 5),
                )]),
            },
            ItemSpec {
                category: "coffee_table",
                placement: Placement::Free,
                half_depth: 0.35,
                parts: table(
                    [0.6, 0.35, 0.0],
                    0.45,
                    0.025,
                    &wood(6),
                    &mat(Texture::Solid, [0.1, 0.1, 0.1], [0.1, 0.1, 0.1], METAL),
                ),
            },
            ItemSpec {
                category: "shelf",
                placement: Placement::Wall,
                half_depth: 0.2,
                parts: pieces(&[(
                    boxed([0.0, 0.0, 0.95], [0.5, 0.2, 0.95]),
                    mat(
                        Texture::Glyphs {
                            cell: 0.05,
                            seed: 7,
                        },
                        [0.5, 0.35, 0.2],
                        [0.9, 0.85, 0.6],
                        WOOD,
                    ),
                )]),
            },
            ItemSpec {
                category: "floor_lamp",
                placement: Placement::Free,
                half_depth: 0.2,
                parts: pieces(&[
                    (
                        cylinder([0.0, 0.0, 0.0], 0.03, 1.4),
                        mat(Texture::Solid, [0.7, 0.7, 0.72], [0.7, 0.7, 0.72], METAL),
                    ),
                    (
                        cylinder([0.0, 0.0, 1.4], 0.2, 0.3),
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
                ]),
            },
            ItemSpec {
                category: "rug",
                placement: Placement::Free,
                half_depth: 0.6,
                parts: pieces(&[(boxed([0.0, 0.0, 0.005], [0.8, 0.6, 0.005]), rug(0.012))]),
            },
            ItemSpec {
                category: "plant_pot",
                placement: Placement::Free,
                half_depth: 0.2,
                parts: pieces(&[(
                    cylinder([0.0, 0.0, 0.0], 0.18, 0.5),
                    mat(
                        noise(0.05, 5, 8),
                        [0.6, 0.3, 0.2],
                        [0.3, 0.5, 0.2],
                        CONCRETE,
                    ),
                )]),
            },
            ItemSpec {
                category: "painting",
                placement: Placement::OnWall { z: 1.5 },
                half_depth: 0.01,
                parts: pieces(&[(boxed([0.0, 0.0, 0.0], [0.45, 0.01, 0.35]), painting(400.0))]),
            },
            ItemSpec {
                category: "painting",
                placement: Placement::OnWall { z: 1.6 },
                half_depth: 0.01,
                parts: pieces(&[(
                    boxed([0.0, 0.0, 0.0], [0.3, 0.01, 0.4]),
                    mat(
                        Texture::Checker { size: 0.015 },
                        [0.1, 0.1, 0.1],
                        [0.9, 0.9, 0.9],
                        GLASS,
                    ),
                )]),
            },
        ],
    },
    StyleSpec {
        name: "room1",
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
                noise(0.6, 7, 0),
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
                    seed: 9,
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
        items: &[
            ItemSpec {
                category: "bed",
                placement: Placement::Wall,
                half_depth: 1.0,
                parts: pieces(&[
                    (
                        boxed([0.0, 0.0, 0.25], [0.8, 1.0, 0.25]),
                        fabric([0.8, 0.8, 0.85], 10),
                    ),
                    (boxed([0.0, 0.95, 0.7], [0.8, 0.05, 0.2]), wood(11)),
                ]),
            },
            ItemSpec {
                category: "nightstand",
                placement: Placement::Wall,
                half_depth: 0.2,
                parts: pieces(&[(boxed([0.0, 0.0, 0.27], [0.22, 0.2, 0.27]), wood(12))]),
            },
            ItemSpec {
                category: "nightstand",
                placement: Placement::Wall,
                half_depth: 0.2,
                parts: pieces(&[(boxed([0.0, 0.0, 0.27], [0.22, 0.2, 0.27]), wood(13))]),
            },
            ItemSpec {
                category: "wardrobe",
                placement: Placement::Wall,
                half_depth: 0.3,
                parts: pieces(&[(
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
                )]),
            },
            ItemSpec {
                category: "desk",
                placement: Placement::Wall,
                half_depth: 0.3,
                parts: table(
                    [0.6, 0.3, 0.0],
                    0.75,
                    0.025,
                    &mat(noise(0.2, 6, 14), [0.9, 0.9, 0.9], [0.6, 0.6, 0.65], WOOD),
                    &mat(Texture::Solid, [0.2, 0.2, 0.2], [0.2, 0.2, 0.2], METAL),
                ),
            },
            ItemSpec {
                category: "chair",
                placement: Placement::Free,
                half_depth: 0.25,
                parts: pieces(&[
                    (
                        boxed([0.0, 0.0, 0.23], [0.23, 0.23, 0.23]),
                        fabric([0.2, 0.5, 0.3], 15),
                    ),
                    (
                        boxed([0.0, 0.2, 0.65], [0.23, 0.03, 0.2]),
                        fabric([0.2, 0.5, 0.3], 16),
                    ),
                ]),
            },
            ItemSpec {
                category: "rug",
                placement: Placement::Free,
                half_depth: 0.5,
                parts: pieces(&[(boxed([0.0, 0.0, 0.005], [0.7, 0.5, 0.005]), rug(0.014))]),
            },
            ItemSpec {
                category: "poster",
                placement: Placement::OnWall { z: 1.55 },
                half_depth: 0.01,
                parts: pieces(&[(boxed([0.0, 0.0, 0.0], [0.35, 0.01, 0.5]), painting(600.0))]),
            },
        ],
    },
    StyleSpec {
        name: "office0",
        size: [7.5, 6.0, 2.9],
        walls: [
            mat(
                Texture::Checker { size: 0.02 },
                [0.6, 0.6, 0.6],
                [0.8, 0.8, 0.8],
                GLASS,
            ),
            mat(
                noise(1.0, 8, 0),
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
                    seed: 17,
                },
                [0.88, 0.88, 0.9],
                [0.15, 0.2, 0.35],
                PLASTER,
            ),
        ],
        floor: mat(
            noise(0.25, 7, 18),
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
        items: &[
            ItemSpec {
                category: "desk",
                placement: Placement::Wall,
                half_depth: 0.4,
                parts: table(
                    [0.8, 0.4, 0.0],
                    0.74,
                    0.03,
                    &mat(
                        Texture::Stripes {
                            period: 0.03,
                            angle: 0.0,
                        },
                        [0.7, 0.6, 0.5],
                        [0.5, 0.4, 0.3],
                        WOOD,
                    ),
                    &mat(Texture::Solid, [0.6, 0.6, 0.6], [0.6, 0.6, 0.6], METAL),
                ),
            },
            ItemSpec {
                category: "desk",
                placement: Placement::Wall,
                half_depth: 0.4,
                parts: table(
                    [0.8, 0.4, 0.0],
                    0.74,
                    0.03,
                    &mat(noise(0.3, 6, 19), [0.9, 0.9, 0.88], [0.6, 0.6, 0.58], WOOD),
                    &mat(Texture::Solid, [0.6, 0.6, 0.6], [0.6, 0.6, 0.6], METAL),
                ),
            },
            ItemSpec {
                category: "cabinet",
                placement: Placement::Wall,
                half_depth: 0.25,
                parts: pieces(&[(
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
                )]),
            },
            ItemSpec {
                category: "cabinet",
                placement: Placement::Wall,
                half_depth: 0.25,
                parts: pieces(&[(
                    boxed([0.0, 0.0, 0.9], [0.4, 0.25, 0.9]),
                    mat(
                        Texture::Glyphs {
                            cell: 0.045,
                            seed: 20,
                        },
                        [0.8, 0.75, 0.6],
                        [0.2, 0.2, 0.2],
                        METAL,
                    ),
                )]),
            },
            ItemSpec {
                category: "round_table",
                placement: Placement::Free,
                half_depth: 0.5,
                parts: pieces(&[
                    (
                        cylinder([0.0, 0.0, 0.7], 0.5, 0.04),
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
                        cylinder([0.0, 0.0, 0.0], 0.05, 0.7),
                        mat(
                            Texture::Solid,
                            [0.15, 0.15, 0.15],
                            [0.15, 0.15, 0.15],
                            METAL,
                        ),
                    ),
                ]),
            },
            ItemSpec {
                category: "stool",
                placement: Placement::Free,
                half_depth: 0.2,
                parts: pieces(&[(
                    cylinder([0.0, 0.0, 0.0], 0.18, 0.45),
                    fabric([0.7, 0.2, 0.2], 21),
                )]),
            },
            ItemSpec {
                category: "stool",
                placement: Placement::Free,
                half_depth: 0.2,
                parts: pieces(&[(
                    cylinder([0.0, 0.0, 0.0], 0.18, 0.45),
                    fabric([0.2, 0.2, 0.7], 22),
                )]),
            },
            ItemSpec {
                category: "pillar",
                placement: Placement::Free,
                half_depth: 0.25,
                parts: pieces(&[(
                    boxed([0.0, 0.0, 1.45], [0.25, 0.25, 1.45]),
                    mat(
                        noise(0.15, 6, 23),
                        [0.6, 0.6, 0.6],
                        [0.8, 0.8, 0.8],
                        CONCRETE,
                    ),
                )]),
            },
            ItemSpec {
                category: "whiteboard",
                placement: Placement::OnWall { z: 1.5 },
                half_depth: 0.01,
                parts: pieces(&[(
                    boxed([0.0, 0.0, 0.0], [0.8, 0.01, 0.5]),
                    mat(
                        Texture::Glyphs {
                            cell: 0.025,
                            seed: 24,
                        },
                        [0.95, 0.95, 0.95],
                        [0.1, 0.1, 0.5],
                        GLASS,
                    ),
                )]),
            },
        ],
    },
];

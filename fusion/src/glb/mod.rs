//! glTF 2.0 binary (.glb) maps with the `KHR_gaussian_splatting` extension: the writer
//! ([`write`]) and a reader ([`read`]) that also takes files written by other tools.
//!
//! **Frames.** glTF is y-up, metres; mipslam's world is z-up (DESIGN.md), and a visual-only run
//! lives in its first camera's frame (OpenCV axes: y down, z forward). The writer leaves the
//! Gaussians, trajectories and markers in the run's own frame and wraps them in one root node
//! `mipslam` whose `matrix` maps that frame into glTF's: for the z-up world
//! (x, y, z) ↦ (x, z, −y), for a first-camera frame (x, y, z) ↦ (x, −y, −z). The matrix has only
//! 0 and ±1 entries, so it is exact in f32, and the scene's `extras.mipslam.frame_to_gltf` repeats
//! it: the reader undoes it and gives back the run's own coordinates bit for bit. A file without
//! that key (another tool's) is read in glTF's scene frame converted to z-up.
//!
//! **Attributes** (extension text, release candidate of 2025): `POSITION` (VEC3 float),
//! `KHR_gaussian_splatting:ROTATION` (VEC4, x y z w, float or normalized i8/i16),
//! `:SCALE` (VEC3, linear standard deviations), `:OPACITY` (SCALAR in [0, 1], after the sigmoid),
//! `:SH_DEGREE_l_COEF_n` (VEC3 float, raw SH coefficients, n from m = −l to l, every degree up to
//! the map's), `COLOR_0` (the degree-0 colour, clamped, with the opacity as alpha) as the fallback
//! for viewers without the extension. Colours are stored as the rasterizer uses them, in linear
//! BT.709: `colorSpace` is `lin_rec709_display`.

pub mod read;
pub mod write;

use glam::DMat4;

/// The extension's name.
pub const EXTENSION: &str = "KHR_gaussian_splatting";
/// Rotation attribute (unit quaternion, x y z w).
pub const ROTATION: &str = "KHR_gaussian_splatting:ROTATION";
/// Scale attribute (linear).
pub const SCALE: &str = "KHR_gaussian_splatting:SCALE";
/// Opacity attribute (after the sigmoid).
pub const OPACITY: &str = "KHR_gaussian_splatting:OPACITY";
/// The colour space our colours are stored in.
pub const COLOR_SPACE: &str = "lin_rec709_display";
/// Highest SH degree the extension defines.
pub const MAX_SH_DEGREE: u32 = 3;

/// The attribute name of SH coefficient `coef` (0 ..= 2 degree) of `degree`.
pub fn sh_attribute(degree: u32, coef: u32) -> String {
    format!("KHR_gaussian_splatting:SH_DEGREE_{degree}_COEF_{coef}")
}

/// Which frame the exported coordinates are in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SourceFrame {
    /// A z-up world (the radio world frame of a fused run, or a run started from ground truth).
    ZUpWorld,
    /// The first camera's frame of a visual-only run (OpenCV axes).
    FirstCamera,
}

impl SourceFrame {
    /// The matrix from this frame into glTF's y-up frame.
    pub fn to_gltf(self) -> DMat4 {
        match self {
            // (x, y, z) ↦ (x, z, −y): columns are the images of the basis vectors.
            Self::ZUpWorld => DMat4::from_cols_array(&[
                1.0, 0.0, 0.0, 0.0, //
                0.0, 0.0, -1.0, 0.0, //
                0.0, 1.0, 0.0, 0.0, //
                0.0, 0.0, 0.0, 1.0,
            ]),
            // (x, y, z) ↦ (x, −y, −z).
            Self::FirstCamera => DMat4::from_cols_array(&[
                1.0, 0.0, 0.0, 0.0, //
                0.0, -1.0, 0.0, 0.0, //
                0.0, 0.0, -1.0, 0.0, //
                0.0, 0.0, 0.0, 1.0,
            ]),
        }
    }

    /// A sentence for the file's metadata.
    pub fn describe(self) -> &'static str {
        match self {
            Self::ZUpWorld => {
                "mipslam world frame (z up, metres); the root node maps it to glTF's y-up frame"
            }
            Self::FirstCamera => {
                "the first camera's frame of a visual-only run (OpenCV axes: x right, y down, z forward); the root node maps it to glTF's frame"
            }
        }
    }
}

/// OpenCV camera axes (x right, y down, z forward) to glTF's (x right, y up, looking down −z).
pub fn opencv_to_gltf_camera() -> DMat4 {
    DMat4::from_diagonal(glam::DVec4::new(1.0, -1.0, -1.0, 1.0))
}

//! The differentiable Gaussian rasterizer: projection (EWA 2D covariance), per-pixel footprint
//! under one of three anti-aliasing modes, front-to-back compositing, and the backward pass to
//! every Gaussian parameter and the camera pose.
//!
//! [`cpu`] is the plain-Rust f64 reference (the oracle, itself checked by finite differences);
//! [`footprint`] holds the per-pixel footprint integrals of the three modes and their
//! derivatives, shared by the reference and mirrored by the WGSL kernels.

pub mod cpu;
pub mod footprint;
pub mod gpu;
pub mod planar;

use crate::lie::Pose;
use nalgebra::Vector3;

/// Anti-aliasing mode: how a 2D Gaussian covers a pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AntiAliasing {
    /// Classic 3DGS: G at the pixel centre, 2D covariance dilated by 0.3 px².
    Point,
    /// Mip-Splatting's 2D filter: Σ + 0.1 I, amplitude √(det Σ / det(Σ + 0.1 I)).
    Mip,
    /// Elliptical adaptive anti-aliasing: the integral of G over the pixel box by an adaptive
    /// quadrature in the principal-axis frame (see [`footprint::eaa`]).
    Eaa,
}

impl std::str::FromStr for AntiAliasing {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "point" => Ok(Self::Point),
            "mip" => Ok(Self::Mip),
            "eaa" => Ok(Self::Eaa),
            _ => Err(format!(
                "unknown anti-aliasing mode `{s}` (point, mip, eaa)"
            )),
        }
    }
}

/// Thresholds and options of the rasterizer (the same in every implementation, except
/// [`RasterParams::eaa_quadrature_only`], which only the CPU reference reads, and
/// [`RasterParams::planar_depth`], which the bench's naive baseline kernel ignores).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RasterParams {
    /// Anti-aliasing mode.
    pub aa: AntiAliasing,
    /// Contributions with α below this are skipped (3DGS: 1/255).
    pub alpha_min: f64,
    /// α is clamped to at most this (3DGS: 0.99).
    pub alpha_max: f64,
    /// Compositing stops before transmittance would fall below this (3DGS: 1e-4).
    pub t_min: f64,
    /// Gaussians with camera depth below this are culled, metres.
    pub near: f64,
    /// CPU reference only ([`cpu`]; the WGSL kernels ignore it and always choose the EAA regime
    /// per Gaussian): evaluate every EAA footprint with the thin regime's 5-node quadrature,
    /// never the wide regime's moment-matched box, so the render has no regime switch and is
    /// smooth in every parameter (finite-difference tests). Off by default.
    pub eaa_quadrature_only: bool,
    /// Per-pixel depth of each Gaussian on its plane of highest density along the pixel ray
    /// (see [`planar`]) rather than its centre's depth for every pixel it covers.
    /// Centre depths composited front to back put the render in front of a slanted surface
    /// where blobs overlap (the nearer blob dominates), and mapping's depth loss then moves
    /// the blobs to undo it. Off by default.
    pub planar_depth: bool,
}

impl Default for RasterParams {
    fn default() -> Self {
        Self {
            aa: AntiAliasing::Eaa,
            alpha_min: 1.0 / 255.0,
            alpha_max: 0.99,
            t_min: 1e-4,
            near: 0.01,
            eaa_quadrature_only: false,
            planar_depth: false,
        }
    }
}

impl RasterParams {
    /// Parameters for finite-difference tests of the CPU reference: no thresholds and EAA by
    /// quadrature only, so the image is smooth in every parameter.
    pub fn smooth(aa: AntiAliasing) -> Self {
        Self {
            aa,
            alpha_min: 0.0,
            alpha_max: 1.0,
            t_min: 0.0,
            near: 0.01,
            eaa_quadrature_only: true,
            planar_depth: false,
        }
    }
}

/// A pinhole camera: intrinsics in pixels (pixel-centre convention) and the world-to-camera
/// transform (OpenCV camera frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Focal length x.
    pub fx: f64,
    /// Focal length y.
    pub fy: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
    /// World-to-camera transform.
    pub world_to_camera: Pose,
}

/// The camera-frame point of pixel (u, v) at z-depth `z` for intrinsics fx, fy, cx, cy
/// (pixel-centre convention: pixel (0, 0) is centred on u = v = 0): the project's one pinhole
/// back-projection.
pub fn back_project(fx: f64, fy: f64, cx: f64, cy: f64, u: f64, v: f64, z: f64) -> Vector3<f64> {
    Vector3::new((u - cx) / fx * z, (v - cy) / fy * z, z)
}

impl Camera {
    /// The camera of `factor`×`factor` pixel blocks (the last partial row and column dropped;
    /// the pixel-centre convention kept: cx' = (cx + ½)/factor − ½).
    pub fn downscaled(&self, factor: u32) -> Camera {
        let f = factor.max(1);
        let s = f64::from(f);
        Camera {
            width: (self.width / f).max(1),
            height: (self.height / f).max(1),
            fx: self.fx / s,
            fy: self.fy / s,
            cx: (self.cx + 0.5) / s - 0.5,
            cy: (self.cy + 0.5) / s - 0.5,
            world_to_camera: self.world_to_camera,
        }
    }

    /// [`back_project`] with this camera's intrinsics (camera frame).
    pub fn unproject(&self, u: f64, v: f64, z: f64) -> Vector3<f64> {
        back_project(self.fx, self.fy, self.cx, self.cy, u, v, z)
    }
}

/// Rendered outputs.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderOutput {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// Linear RGB, Σ cᵢ αᵢ Tᵢ (black background).
    pub rgb: Vec<[f32; 3]>,
    /// α-weighted depth Σ zᵢ αᵢ Tᵢ (divide by `alpha` for the expected depth).
    pub depth: Vec<f32>,
    /// Accumulated opacity (silhouette) Σ αᵢ Tᵢ = 1 − T_final.
    pub alpha: Vec<f32>,
    /// Gaussians skipped because a parameter was NaN/infinite or the quaternion was zero.
    pub invalid: usize,
}

/// Gradients of a scalar loss with respect to every parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct Gradients {
    /// ∂L/∂mean.
    pub means: Vec<[f64; 3]>,
    /// ∂L/∂log-scale.
    pub log_scales: Vec<[f64; 3]>,
    /// ∂L/∂quaternion (w, x, y, z), of the raw (unnormalised) quaternion.
    pub rotations: Vec<[f64; 4]>,
    /// ∂L/∂opacity logit.
    pub opacity_logits: Vec<f64>,
    /// ∂L/∂SH coefficient (degree 0 only are non-zero).
    pub sh: Vec<f64>,
    /// ∂L/∂ξ for a left perturbation of the world-to-camera pose, T ← exp(ξ) T, ξ = [ρ, φ].
    pub pose: [f64; 6],
}

/// Errors of the rasterizer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RasterError {
    /// The Gaussian arrays are inconsistent.
    #[error("{0}")]
    Inconsistent(String),
    /// The camera is unusable.
    #[error("camera: {0}")]
    Camera(String),
    /// Upstream gradient buffers have the wrong size.
    #[error("upstream gradients have {0} pixels, the image has {1}")]
    GradientSize(usize, usize),
    /// More Gaussians than the GPU rasterizer's records can index (they carry the index as an
    /// f32, exact up to 2²⁴).
    #[error("{0} Gaussians: the GPU rasterizer renders at most {1} at once")]
    TooManyGaussians(usize, usize),
    /// An image too large for the GPU rasterizer on lavapipe, whose per-Gaussian loops over the
    /// tiles a Gaussian covers would pass llvmpipe's limit of 65 535 loop iterations per
    /// invocation (which ends them silently).
    #[error(
        "a {0}x{1} image needs {2} loop iterations over the tiles of an image-wide Gaussian, \
         past the {3} the GPU rasterizer can take on lavapipe (llvmpipe's loop limit); render \
         it with the CPU renderer (--renderer cpu) or at a lower resolution"
    )]
    TooManyTiles(u32, u32, u64, u64),
}

impl Camera {
    /// Checks the camera.
    pub fn validate(&self) -> Result<(), RasterError> {
        if self.width == 0 || self.height == 0 {
            return Err(RasterError::Camera(format!(
                "empty image {}x{}",
                self.width, self.height
            )));
        }
        let ok = [self.fx, self.fy].iter().all(|f| f.is_finite() && *f > 0.0)
            && [self.cx, self.cy].iter().all(|c| c.is_finite());
        if !ok {
            return Err(RasterError::Camera(
                "intrinsics must be finite with positive focal lengths".into(),
            ));
        }
        Ok(())
    }
}

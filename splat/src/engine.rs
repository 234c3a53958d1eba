//! One handle on "a rasterizer" for tracking and mapping: the WGSL kernels through wgpu (the
//! default) or the f64 CPU reference (small problems, tests, machines without a Vulkan driver).
//! Both give the same images and gradients to f32 precision.

use crate::gaussians::Gaussians;
use crate::gpu::GpuContext;
use crate::raster::gpu::{ForwardState, GpuRasterError, GpuRasterizer, PoseJacobian};
use crate::raster::{Camera, Gradients, RasterParams, RenderOutput, cpu};

/// Which implementation renders.
#[derive(Debug, Clone, Copy)]
pub enum Engine<'a> {
    /// The WGSL rasterizer on a wgpu device.
    Gpu {
        /// Device.
        ctx: &'a GpuContext,
        /// Compiled pipelines.
        raster: &'a GpuRasterizer,
    },
    /// The f64 reference.
    Cpu,
}

/// Upstream gradients of a loss with respect to a render, and the loss.
#[derive(Debug, Clone, Default)]
pub struct Upstream {
    /// ∂L/∂rgb per pixel.
    pub d_rgb: Vec<[f32; 3]>,
    /// ∂L/∂(α-weighted depth) per pixel.
    pub d_depth: Vec<f32>,
    /// ∂L/∂α per pixel.
    pub d_alpha: Vec<f32>,
    /// The loss value.
    pub loss: f64,
}

fn to_f32(r: cpu::Render64, cam: &Camera, g: &Gaussians) -> RenderOutput {
    RenderOutput {
        width: cam.width,
        height: cam.height,
        rgb: r.rgb.iter().map(|c| c.map(|v| v as f32)).collect(),
        depth: r.depth.iter().map(|v| *v as f32).collect(),
        alpha: r.alpha.iter().map(|v| *v as f32).collect(),
        invalid: g.invalid_count(),
    }
}

/// A render whose per-pixel pose Jacobian can follow ([`Engine::render_for_pose`]).
pub enum PoseRender<'a> {
    /// The forward pass's buffers, from which the Jacobian kernels run.
    Gpu {
        /// Device.
        ctx: &'a GpuContext,
        /// Compiled pipelines.
        raster: &'a GpuRasterizer,
        /// The forward pass's buffers.
        state: Box<ForwardState>,
    },
    /// The reference computes the render and its Jacobian in one pass.
    Cpu(Vec<PoseJacobian>),
}

impl std::fmt::Debug for PoseRender<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            PoseRender::Gpu { .. } => "PoseRender::Gpu",
            PoseRender::Cpu(_) => "PoseRender::Cpu",
        })
    }
}

impl PoseRender<'_> {
    /// The per-pixel pose Jacobian of the render (the same as
    /// [`Engine::render_pose_jacobian`]'s).
    pub fn jacobian(self) -> Result<Vec<PoseJacobian>, GpuRasterError> {
        match self {
            PoseRender::Gpu { ctx, raster, state } => raster.pose_jacobian(ctx, &state),
            PoseRender::Cpu(jac) => Ok(jac),
        }
    }
}

impl Engine<'_> {
    /// Renders.
    pub fn render(
        &self,
        g: &Gaussians,
        cam: &Camera,
        p: &RasterParams,
    ) -> Result<RenderOutput, GpuRasterError> {
        match self {
            Engine::Gpu { ctx, raster } => raster.render(ctx, g, cam, p),
            Engine::Cpu => Ok(cpu::render(g, cam, p)?),
        }
    }

    /// Renders with the per-pixel pose Jacobian.
    pub fn render_pose_jacobian(
        &self,
        g: &Gaussians,
        cam: &Camera,
        p: &RasterParams,
    ) -> Result<(RenderOutput, Vec<PoseJacobian>), GpuRasterError> {
        let (out, pending) = self.render_for_pose(g, cam, p)?;
        Ok((out, pending.jacobian()?))
    }

    /// Renders and keeps what the per-pixel pose Jacobian of this render needs, so that it can
    /// be asked for afterwards ([`PoseRender::jacobian`]) or not at all: a tracking step that
    /// is refused, or one that ends the iterations, needs only the image.
    pub fn render_for_pose<'s>(
        &'s self,
        g: &Gaussians,
        cam: &Camera,
        p: &RasterParams,
    ) -> Result<(RenderOutput, PoseRender<'s>), GpuRasterError> {
        match self {
            Engine::Gpu { ctx, raster } => {
                let (out, _, state) = raster.forward(ctx, g, cam, p, false)?;
                let state = Box::new(state);
                Ok((out, PoseRender::Gpu { ctx, raster, state }))
            }
            Engine::Cpu => {
                let (r, jac) = cpu::pose_jacobian(g, cam, p)?;
                let jac = jac
                    .iter()
                    .map(|j| j.map(|row| row.map(|v| v as f32)))
                    .collect();
                Ok((to_f32(r, cam, g), PoseRender::Cpu(jac)))
            }
        }
    }

    /// Renders, asks `loss` for the upstream gradients of the render, and back-propagates them.
    pub fn render_backward(
        &self,
        g: &Gaussians,
        cam: &Camera,
        p: &RasterParams,
        loss: impl FnOnce(&RenderOutput) -> Upstream,
    ) -> Result<(RenderOutput, Gradients, f64), GpuRasterError> {
        match self {
            Engine::Gpu { ctx, raster } => {
                let (out, _, state) = raster.forward(ctx, g, cam, p, false)?;
                let up = loss(&out);
                let grads = raster.backward(ctx, &state, &up.d_rgb, &up.d_depth, &up.d_alpha)?;
                Ok((out, grads, up.loss))
            }
            Engine::Cpu => {
                let out = cpu::render(g, cam, p)?;
                let up = loss(&out);
                let grads = cpu::backward(g, cam, p, &up.d_rgb, &up.d_depth, &up.d_alpha)?;
                Ok((out, grads, up.loss))
            }
        }
    }
}

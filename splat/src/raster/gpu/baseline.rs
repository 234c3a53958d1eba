//! The naive same-run baseline of `mipslam bench raster`: the forward pass with its compositing
//! kernel replaced by `rasterize_naive` (`raster_forward.wgsl`), the textbook per-pixel loop that
//! evaluates the Point footprint for every (pixel, entry) pair of its tile, with no culling and
//! no stop at saturation. It reads the same sorted entries as the real kernel, so the two
//! compositing times are over the same pairs, and their ratio says how far the rasterizer's
//! loop is from the plainest form of the work on this adapter. Not used to render a map.

use super::{ForwardTimings, GpuRasterError, GpuRasterizer, RenderOutput};
use crate::gaussians::Gaussians;
use crate::gpu::GpuContext;
use crate::raster::{Camera, RasterParams};

impl GpuRasterizer {
    /// Renders `g` at `cam` with the naive compositing loop (entries binned as for
    /// `params.aa`); the timings, when `timed`, are stage by stage as in [`Self::forward`]. With
    /// `params.aa` = Point, `params.t_min` = 0 (no stop at saturation) and centre depths (it
    /// ignores `params.planar_depth`) the image is the one [`Self::render`] gives, up to
    /// rounding. The pipeline is compiled on each call.
    pub fn render_naive_baseline(
        &self,
        ctx: &GpuContext,
        g: &Gaussians,
        cam: &Camera,
        params: &RasterParams,
        timed: bool,
    ) -> Result<(RenderOutput, ForwardTimings), GpuRasterError> {
        let module = ctx.shader_module(shaders::RASTER_FORWARD);
        let naive = ctx.compute_pipeline_with(
            &module,
            "rasterize_naive",
            &[
                &self.layout0,
                &self.layout1,
                &self.layout2,
                &self.layout_window,
            ],
        );
        self.forward_with(ctx, g, cam, params, timed, &naive)
            .map(|(out, tm, _)| (out, tm))
    }
}

//! The WGSL rasterizer driven through wgpu: the forward pass (`raster_forward.wgsl`), the
//! backward pass (`raster_backward.wgsl`) and the forward-mode pose Jacobian
//! (`raster_jacobian.wgsl`).
//!
//! project (counting the entries of every tile with atomics) → prefix sums of the per-Gaussian
//! and the per-tile counts (one read-back: the entry count sizes the entry buffer, the tile
//! starts give every tile's range) → emit (tile, f32 depth bits, emit position, Gaussian)
//! entries straight into their tile's segment → sort every segment by (depth, emit position)
//! with a parallel merge sort (`raster_sort.wgsl`: one invocation per entry and pass, ranks by
//! binary search; keys are unique, so the order is deterministic whatever order the atomics
//! gave) → pack each sorted entry's Gaussian into a record of five vec4s, copied into a texture
//! ([`rows_texture`]) → composite, one workgroup per 8×8 tile. The per-pixel kernels are
//! compiled once per anti-aliasing mode and depth rule (`override` constants, [`variant`]), so
//! each carries only its own footprint and depth code.
//!
//! No invocation loops without bound: llvmpipe ends the loops of an invocation after 65 535
//! iterations in all, silently (`Window` in raster_common.wgsli). So the sort runs a bounded
//! number of iterations per invocation, the per-pixel kernels (compositing, backward, pose
//! Jacobian) run once per window of a tile's entries ([`FORWARD_WINDOW`], [`BACKWARD_WINDOW`],
//! [`JACOBIAN_WINDOW`]) carrying their state between dispatches, and images whose tile loops
//! could pass the limit are refused on CPU adapters ([`MAX_TILE_LOOP`]). Results match
//! [`super::cpu`] (f64) to f32 precision. The backward pass and the pose Jacobian reuse the
//! sorted entries and records.

use super::{Camera, RasterError, RasterParams, RenderOutput};
use crate::gaussians::Gaussians;
use crate::gpu::{GpuContext, GpuError, PrefixSum, dispatch_grid};

mod baseline;
mod records;
mod rows_texture;

pub use records::{
    CAMERA_BYTES, ENTRY_BYTES, GAUSSIAN_BYTES, GRAD_FLOATS, GRAD2D_FLOATS, GROUP_1D, PIXEL_BYTES,
    PIXEL_JACOBIAN_ROWS, POSE_JACOBIAN_ROWS, PROJECTED_BYTES, RECORD_BYTES, TILE, camera_layout,
    gaussian_layout,
};
use records::{CameraUniform, mode_index, pack_gaussians};
pub use rows_texture::TEX_WIDTH;
use rows_texture::{RowsTexture, padded_bytes};

/// Errors of the GPU rasterizer.
#[derive(Debug, thiserror::Error)]
pub enum GpuRasterError {
    /// Bad input.
    #[error(transparent)]
    Raster(#[from] RasterError),
    /// The device failed or cannot hold the scene.
    #[error(transparent)]
    Gpu(#[from] GpuError),
}

/// Wall time of each forward stage (with a wait after each, so the stages do not overlap).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ForwardTimings {
    /// Uploads and projection.
    pub project_ms: f64,
    /// Prefix sums, the read-back of the entry count and the tile starts, and the tile ranges'
    /// upload.
    pub scan_ms: f64,
    /// Emit, the per-tile sort, the records and their copy into the records texture.
    pub sort_ms: f64,
    /// Compositing (all its windows).
    pub raster_ms: f64,
    /// Reading the images back.
    pub readback_ms: f64,
    /// Tile entries (Gaussian–tile pairs).
    pub entries: u32,
    /// Dispatches of emit, the sort's passes and the records' gather.
    pub sort_dispatches: usize,
    /// Entries of the longest tile segment (what sets the sort's pass count and the number of
    /// compositing windows).
    pub longest_tile: u32,
    /// Dispatches of the compositing kernel, one per window of [`FORWARD_WINDOW`] entries.
    pub raster_windows: u32,
}

/// The most Gaussians one render takes: the records carry each entry's Gaussian index as an f32,
/// exact up to 2²⁴.
pub const MAX_GAUSSIANS: usize = 1 << 24;

/// The most loop iterations over one Gaussian's tiles the GPU rasterizer takes on a CPU
/// adapter ([`tile_loop_iterations`]): llvmpipe ends an invocation's loops after 65 535
/// iterations in all (see `Window` in raster_common.wgsli), and the per-Gaussian kernels keep a
/// margin for their other loops. 2560 × 1440 (58 141) is within it, 3840 × 2160 is not.
pub const MAX_TILE_LOOP: u64 = 64_000;

/// Loop iterations of `project`'s (and `emit`'s) nested loops over the tiles of a Gaussian
/// that covers the whole `tiles` grid (columns, rows): rows × (columns + 1) for the inner loop
/// and its ends, rows + 1 for the outer.
pub fn tile_loop_iterations(tiles: (u32, u32)) -> u64 {
    let (c, r) = (u64::from(tiles.0), u64::from(tiles.1));
    r * (c + 2) + 1
}

/// Compiled forward pipelines.
#[derive(Debug)]
pub struct GpuRasterizer {
    layout0: wgpu::BindGroupLayout,
    layout1: wgpu::BindGroupLayout,
    /// Group 2 of the compositing kernels: the records texture.
    layout2: wgpu::BindGroupLayout,
    /// A one-row texture bound where a pass does not read its rows texture.
    placeholder_tex: RowsTexture,
    project: wgpu::ComputePipeline,
    emit: wgpu::ComputePipeline,
    /// The depth sort's pipelines (raster_sort.wgsl) and their group layouts: the entry
    /// buffers and ranges, and the per-pass uniform (a dynamic offset into one buffer).
    sort_runs: wgpu::ComputePipeline,
    merge_pass: wgpu::ComputePipeline,
    layout_sort: wgpu::BindGroupLayout,
    layout_sort_pass: wgpu::BindGroupLayout,
    gather_records: wgpu::ComputePipeline,
    rasterize: [wgpu::ComputePipeline; 6],
    /// The window group of the per-pixel kernels (`Window`, raster_common.wgsli): the window
    /// uniform at a dynamic offset; for `backward_tiles` also the carried per-pixel state.
    layout_window: wgpu::BindGroupLayout,
    layout_bwd_window: wgpu::BindGroupLayout,
    layout_bwd: wgpu::BindGroupLayout,
    backward_tiles: [wgpu::ComputePipeline; 6],
    reduce_entries: wgpu::ComputePipeline,
    project_backward: wgpu::ComputePipeline,
    layout_jac: wgpu::BindGroupLayout,
    project_pose_jacobian: wgpu::ComputePipeline,
    rasterize_pose_jacobian: [wgpu::ComputePipeline; 6],
    scan: PrefixSum,
}

/// Per-pixel pose Jacobian of a render (rows r, g, b, α-weighted depth, α; columns [ρ, φ], the
/// convention of [`super::cpu::pose_jacobian64`]).
pub type PoseJacobian = [[f32; 6]; 5];

/// What the backward pass needs from a forward pass.
#[derive(Debug)]
pub struct ForwardState {
    cam_buf: wgpu::Buffer,
    gauss_buf: wgpu::Buffer,
    proj_buf: wgpu::Buffer,
    counts_buf: wgpu::Buffer,
    entries_buf: wgpu::Buffer,
    ranges_buf: wgpu::Buffer,
    aux_buf: wgpu::Buffer,
    records: RowsTexture,
    /// Entries of the longest tile segment (sets the per-pixel kernels' window counts).
    longest_tile: u32,
    /// The per-pixel pipelines' index ([`variant`]).
    mode: u32,
    n: u32,
    entries: u32,
    tiles: (u32, u32),
    pixels: u64,
    sh_len: usize,
    sh_total: usize,
}

impl ForwardState {
    /// The sorted tile entries (tile, f32 depth bits, emit position, Gaussian), read back: for
    /// checks of the sort.
    pub fn sorted_entries(&self, ctx: &GpuContext) -> Result<Vec<[u32; 4]>, GpuError> {
        if self.entries == 0 {
            return Ok(Vec::new());
        }
        let bytes = ctx.read_buffer(&self.entries_buf, u64::from(self.entries) * ENTRY_BYTES)?;
        Ok(bytemuck::cast_slice::<u8, [u32; 4]>(&bytes).to_vec())
    }
}

/// The workgroup grid of a kernel with one invocation per item of `count` items, in groups of
/// `GROUP_1D` (at least one group).
fn groups_1d(ctx: &GpuContext, count: u32) -> (u32, u32) {
    let max_dim = ctx.limits.max_compute_workgroups_per_dimension;
    dispatch_grid(count.div_ceil(GROUP_1D).max(1), max_dim)
}

/// Bytes of raster_common.wgsl's `Window` uniform.
pub const WINDOW_BYTES: u64 = 16;

/// Entries per dispatch of the forward compositing kernels (`rasterize`, `rasterize_naive`).
/// llvmpipe ends the loops of an invocation (one SIMD batch of them) after 65 535 iterations
/// in all, counting one per pass through any loop's end (see `Window` in raster_common.wgsli).
/// Counted with no loop unrolled and one extra pass per loop, the EAA footprint's longest path
/// is about 22 iterations per entry: 45 000 per window, and the deep-tile tests pass with
/// windows four times as long.
pub const FORWARD_WINDOW: u32 = 2048;

/// Entries per dispatch of `rasterize_pose_jacobian` (EAA's footprint gradient: about 40 loop
/// iterations per entry counted the same way, 41 000 per window).
pub const JACOBIAN_WINDOW: u32 = 1024;

/// Entries per dispatch of `backward_tiles` (a multiple of its chunk of 8: four pixels per
/// invocation through the footprint gradient, the twelve partials' stores and the chunk's share
/// of the workgroup sums, about 190 loop iterations per entry, 48 000 per window).
pub const BACKWARD_WINDOW: u32 = 256;

/// Dispatches of a per-pixel kernel with windows of `size` entries over tiles of at most
/// `longest` entries (at least one: the first window also writes the empty tiles).
pub fn window_count(longest: u32, size: u32) -> u32 {
    longest.div_ceil(size).max(1)
}

/// A uniform buffer of one 16-byte slot per dispatch (the first two u32 of each from `slots`,
/// the rest zero), at the device's uniform offset alignment (the returned stride), bound at a
/// dynamic offset.
fn uniform_slots(ctx: &GpuContext, label: &str, slots: &[[u32; 2]]) -> (wgpu::Buffer, u64) {
    let stride = u64::from(ctx.limits.min_uniform_buffer_offset_alignment)
        .max(WINDOW_BYTES.max(SORT_PASS_BYTES));
    let mut bytes = vec![0u8; (stride * slots.len() as u64) as usize];
    for (i, [a, b]) in slots.iter().enumerate() {
        let o = i * stride as usize;
        bytes[o..o + 4].copy_from_slice(&a.to_le_bytes());
        bytes[o + 4..o + 8].copy_from_slice(&b.to_le_bytes());
    }
    let buf = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: bytes.len() as u64,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    ctx.queue.write_buffer(&buf, 0, &bytes);
    (buf, stride)
}

/// The uniform slots of `count` windows of `size` entries (`Window`: index, size), one per
/// dispatch.
fn window_slots(ctx: &GpuContext, size: u32, count: u32) -> (wgpu::Buffer, u64) {
    let slots: Vec<[u32; 2]> = (0..count).map(|w| [w, size]).collect();
    uniform_slots(ctx, "compositing windows", &slots)
}

/// The binding of one window slot of `buf` (bound at a dynamic offset).
fn window_binding(buf: &wgpu::Buffer) -> wgpu::BindingResource<'_> {
    wgpu::BindingResource::Buffer(wgpu::BufferBinding {
        buffer: buf,
        offset: 0,
        size: wgpu::BufferSize::new(WINDOW_BYTES),
    })
}

/// Records one compute pass that binds `groups` from slot 0, then dispatches `pipeline` over
/// the `tiles` grid once per window (the window group at slot `groups.len()`, at each slot's
/// offset), then `after` in order; and submits it.
#[allow(clippy::too_many_arguments)]
fn submit_windowed(
    ctx: &GpuContext,
    label: &str,
    groups: &[&wgpu::BindGroup],
    pipeline: &wgpu::ComputePipeline,
    tiles: (u32, u32),
    window: (&wgpu::BindGroup, u64, u32),
    after: &[(&wgpu::ComputePipeline, (u32, u32))],
) {
    let (window_group, stride, count) = window;
    submit_pass(ctx, label, groups, |pass| {
        pass.set_pipeline(pipeline);
        for w in 0..count {
            let offset = (u64::from(w) * stride) as u32;
            pass.set_bind_group(groups.len() as u32, window_group, &[offset]);
            pass.dispatch_workgroups(tiles.0, tiles.1, 1);
        }
        dispatch_all(pass, after);
    });
}

/// Dispatches `dispatches` in order (pipeline, workgroups x × y).
fn dispatch_all(
    pass: &mut wgpu::ComputePass<'_>,
    dispatches: &[(&wgpu::ComputePipeline, (u32, u32))],
) {
    for (pipeline, (x, y)) in dispatches {
        pass.set_pipeline(pipeline);
        pass.dispatch_workgroups(*x, *y, 1);
    }
}

/// Records one compute pass with `groups` bound from slot 0 and what `record` adds, and
/// submits it.
fn submit_pass(
    ctx: &GpuContext,
    label: &str,
    groups: &[&wgpu::BindGroup],
    record: impl FnOnce(&mut wgpu::ComputePass<'_>),
) {
    let mut enc = ctx
        .device
        .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(label) });
    {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some(label),
            timestamp_writes: None,
        });
        for (i, g) in groups.iter().enumerate() {
            pass.set_bind_group(i as u32, *g, &[]);
        }
        record(&mut pass);
    }
    ctx.queue.submit([enc.finish()]);
}

/// Bytes of raster_sort.wgsl's `SortPass` uniform.
pub const SORT_PASS_BYTES: u64 = 16;

/// Entries per run sorted by `sort_runs` (raster_sort.wgsl's `RUN`).
pub const SORT_RUN: u32 = 8;

/// Every tile's `[start, end)` from the segments' starts (the exclusive scan of the per-tile
/// counts) and the entry total, and the longest segment's length.
pub fn tile_ranges(starts: &[u32], total: u32) -> (Vec<[u32; 2]>, u32) {
    let mut longest = 0;
    let ranges = (0..starts.len())
        .map(|t| {
            let end = starts.get(t + 1).copied().unwrap_or(total);
            longest = longest.max(end - starts[t]);
            [starts[t], end]
        })
        .collect();
    (ranges, longest)
}

/// The run widths of the sort's merge passes for a longest segment of `longest` entries:
/// SORT_RUN, 2·SORT_RUN, ... while shorter than the segment.
pub fn merge_widths(longest: u32) -> Vec<u32> {
    std::iter::successors(Some(SORT_RUN), |w| w.checked_mul(2))
        .take_while(|&w| w < longest)
        .collect()
}

/// Records one compute pass with `groups` bound from slot 0 and the dispatches in order
/// (pipeline, workgroups x × y), and submits it.
fn submit_passes(
    ctx: &GpuContext,
    label: &str,
    groups: &[&wgpu::BindGroup],
    dispatches: &[(&wgpu::ComputePipeline, (u32, u32))],
) {
    submit_pass(ctx, label, groups, |pass| dispatch_all(pass, dispatches));
}

/// Stage timing of the forward pass: when `timed`, waits for the device after each stage and
/// records the wall time since the previous stage ended.
struct StageClock {
    timed: bool,
    clock: std::time::Instant,
}

impl StageClock {
    fn start(timed: bool) -> Self {
        Self {
            timed,
            clock: std::time::Instant::now(),
        }
    }

    /// Ends a stage, writing its milliseconds into `slot` (when timed).
    fn lap(&mut self, slot: &mut f64, ctx: &GpuContext) -> Result<(), GpuError> {
        if self.timed {
            ctx.wait()?;
            *slot = self.clock.elapsed().as_secs_f64() * 1e3;
            self.clock = std::time::Instant::now();
        }
        Ok(())
    }
}

/// The buffers of a forward pass that exist before the entry count is known.
struct FrameBuffers {
    cam: wgpu::Buffer,
    gauss: wgpu::Buffer,
    proj: wgpu::Buffer,
    counts: wgpu::Buffer,
    ranges: wgpu::Buffer,
    rgba: wgpu::Buffer,
    aux: wgpu::Buffer,
    tile_count: wgpu::Buffer,
    tile_fill: wgpu::Buffer,
    /// Stands in for the entry and record buffers before they exist.
    placeholder: wgpu::Buffer,
    n_tiles: usize,
}

impl FrameBuffers {
    /// Uploads the uniform and the Gaussians and allocates the per-Gaussian, per-tile and
    /// per-pixel buffers of `n` Gaussians on a `tiles` grid of `pixels` pixels.
    fn new(
        ctx: &GpuContext,
        uni: &CameraUniform,
        gpu_g: &[records::GaussianGpu],
        n: u32,
        tiles: (u32, u32),
        pixels: u64,
    ) -> Result<Self, GpuError> {
        let n_tiles = tiles.0 as usize * tiles.1 as usize;
        let cam = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("camera"),
            size: std::mem::size_of::<CameraUniform>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        ctx.queue.write_buffer(&cam, 0, bytemuck::bytes_of(uni));
        let gauss = ctx.storage_buffer("gaussians", gpu_g)?;
        ctx.check_binding("projected Gaussians", u64::from(n.max(1)) * PROJECTED_BYTES)?;
        let proj = ctx.storage_buffer::<u8>(
            "projected",
            &vec![0u8; (u64::from(n.max(1)) * PROJECTED_BYTES) as usize],
        )?;
        let counts = ctx.storage_buffer::<u32>("tile counts", &vec![0; n.max(1) as usize])?;
        let ranges = ctx.storage_buffer::<u32>("tile ranges", &vec![0; 2 * n_tiles])?;
        ctx.check_binding("output image", pixels * PIXEL_BYTES)?;
        let rgba = ctx.storage_buffer::<f32>("rgba", &vec![0.0; 4 * pixels as usize])?;
        let aux = ctx.storage_buffer::<f32>("aux", &vec![0.0; 4 * pixels as usize])?;
        let tile_count = ctx.storage_buffer::<u32>("tile counts", &vec![0; n_tiles])?;
        let tile_fill = ctx.storage_buffer::<u32>("tile fill", &vec![0; n_tiles])?;
        let placeholder = ctx.storage_buffer::<u32>("entries", &[0; 4])?;
        Ok(Self {
            cam,
            gauss,
            proj,
            counts,
            ranges,
            rgba,
            aux,
            tile_count,
            tile_fill,
            placeholder,
            n_tiles,
        })
    }
}

/// The sorted entries, their records and the bind groups that composite them.
struct SortedEntries {
    entries: wgpu::Buffer,
    records: RowsTexture,
    bind0: wgpu::BindGroup,
    bind1: wgpu::BindGroup,
    bind2: wgpu::BindGroup,
}

/// Reads the composited images (rgba, aux) back, as bytes, in one round trip.
fn read_images(
    ctx: &GpuContext,
    b: &FrameBuffers,
    pixels: u64,
) -> Result<(Vec<u8>, Vec<u8>), GpuError> {
    let size = pixels * PIXEL_BYTES;
    let mut both = ctx.read_buffers(&[(&b.rgba, size), (&b.aux, size)])?;
    let aux = both.pop().unwrap_or_default();
    let rgba = both.pop().unwrap_or_default();
    Ok((rgba, aux))
}

/// The render from the read-back rgba and aux images.
fn render_output(
    rgba: &[u8],
    aux: &[u8],
    w: u32,
    h: u32,
    pixels: u64,
    invalid: usize,
) -> RenderOutput {
    let rgba: &[f32] = bytemuck::cast_slice(rgba);
    let aux: &[f32] = bytemuck::cast_slice(aux);
    let p = pixels as usize;
    RenderOutput {
        width: w,
        height: h,
        rgb: (0..p)
            .map(|i| [rgba[4 * i], rgba[4 * i + 1], rgba[4 * i + 2]])
            .collect(),
        depth: (0..p).map(|i| aux[4 * i]).collect(),
        alpha: (0..p).map(|i| rgba[4 * i + 3]).collect(),
        invalid,
    }
}

impl GpuRasterizer {
    /// Builds the pipelines.
    pub fn new(ctx: &GpuContext) -> Self {
        use crate::gpu::{TEXTURE_F32, buffer_binding};
        use wgpu::BufferBindingType::{Storage, Uniform};
        let rw = Storage { read_only: false };
        let layout0 = ctx.bind_group_layout(
            "raster-forward",
            &[
                Uniform,
                Storage { read_only: true },
                rw,
                rw,
                rw,
                Storage { read_only: true },
                rw,
                rw,
                rw,
            ],
        );
        let layout1 = ctx.bind_group_layout("raster-tiles", &[rw, rw]);
        let ro = Storage { read_only: true };
        let layout_sort = ctx.bind_group_layout("raster-sort", &[ro, rw, ro]);
        let layout_sort_pass = ctx.bind_group_layout_of(
            "raster-sort-pass",
            &[wgpu::BindingType::Buffer {
                ty: Uniform,
                has_dynamic_offset: true,
                min_binding_size: wgpu::BufferSize::new(SORT_PASS_BYTES),
            }],
        );
        let sort = ctx.shader_module(shaders::RASTER_SORT);
        let sort_layouts = [&layout_sort, &layout_sort_pass];
        let layout2 = ctx.bind_group_layout_of("raster-records", &[TEXTURE_F32]);
        let window_uniform = wgpu::BindingType::Buffer {
            ty: Uniform,
            has_dynamic_offset: true,
            min_binding_size: wgpu::BufferSize::new(WINDOW_BYTES),
        };
        let layout_window = ctx.bind_group_layout_of("raster-window", &[window_uniform]);
        let layout_bwd_window = ctx.bind_group_layout_of(
            "raster-backward-window",
            &[window_uniform, buffer_binding(rw)],
        );
        let module = ctx.shader_module(shaders::RASTER_FORWARD);
        let layouts = [&layout0, &layout1];
        let composite_layouts = [&layout0, &layout1, &layout2, &layout_window];
        let mut bwd_types: Vec<wgpu::BindingType> =
            [Uniform, ro, ro, ro, ro, ro, ro, ro, ro, rw, rw, rw]
                .map(buffer_binding)
                .into();
        bwd_types.push(TEXTURE_F32);
        let layout_bwd = ctx.bind_group_layout_of("raster-backward", &bwd_types);
        let bwd = ctx.shader_module(shaders::RASTER_BACKWARD);
        let bl = [&layout_bwd];
        let bl_tiles = [&layout_bwd, &layout_bwd_window];
        // One pipeline per anti-aliasing mode and depth rule ([`variant`]).
        let per_mode = |m: &wgpu::ShaderModule, entry: &str, l: &[&wgpu::BindGroupLayout]| {
            std::array::from_fn::<_, 6, _>(|v| {
                let constants = [("AA_MODE", (v % 3) as f64), ("PLANAR", (v / 3) as f64)];
                ctx.compute_pipeline_specialized(m, entry, l, &constants)
            })
        };
        let mut jac_types: Vec<wgpu::BindingType> =
            [Uniform, ro, ro, ro, rw, rw].map(buffer_binding).into();
        jac_types.extend([TEXTURE_F32, TEXTURE_F32]);
        let placeholder_tex = RowsTexture::placeholder(ctx);
        let layout_jac = ctx.bind_group_layout_of("raster-jacobian", &jac_types);
        let jac = ctx.shader_module(shaders::RASTER_JACOBIAN);
        let jl = [&layout_jac];
        let jl_tiles = [&layout_jac, &layout_window];
        Self {
            project_pose_jacobian: ctx.compute_pipeline_with(&jac, "project_pose_jacobian", &jl),
            rasterize_pose_jacobian: per_mode(&jac, "rasterize_pose_jacobian", &jl_tiles),
            layout_jac,
            backward_tiles: per_mode(&bwd, "backward_tiles", &bl_tiles),
            reduce_entries: ctx.compute_pipeline_with(&bwd, "reduce_entries", &bl),
            project_backward: ctx.compute_pipeline_with(&bwd, "project_backward", &bl),
            layout_bwd,
            project: ctx.compute_pipeline_with(&module, "project", &layouts),
            emit: ctx.compute_pipeline_with(&module, "emit", &layouts),
            sort_runs: ctx.compute_pipeline_with(&sort, "sort_runs", &sort_layouts),
            merge_pass: ctx.compute_pipeline_with(&sort, "merge_pass", &sort_layouts),
            layout_sort,
            layout_sort_pass,
            gather_records: ctx.compute_pipeline_with(&module, "gather_records", &layouts),
            rasterize: per_mode(&module, "rasterize", &composite_layouts),
            scan: PrefixSum::new(ctx),
            layout0,
            layout1,
            layout2,
            layout_window,
            layout_bwd_window,
            placeholder_tex,
        }
    }

    /// Renders on the GPU.
    pub fn render(
        &self,
        ctx: &GpuContext,
        g: &Gaussians,
        cam: &Camera,
        params: &RasterParams,
    ) -> Result<RenderOutput, GpuRasterError> {
        self.forward(ctx, g, cam, params, false).map(|r| r.0)
    }

    /// Renders and, when `timed`, waits after each stage to measure it.
    pub fn render_timed(
        &self,
        ctx: &GpuContext,
        g: &Gaussians,
        cam: &Camera,
        params: &RasterParams,
        timed: bool,
    ) -> Result<(RenderOutput, ForwardTimings), GpuRasterError> {
        self.forward(ctx, g, cam, params, timed).map(|r| (r.0, r.1))
    }

    /// The forward pass, keeping what the backward pass needs.
    pub fn forward(
        &self,
        ctx: &GpuContext,
        g: &Gaussians,
        cam: &Camera,
        params: &RasterParams,
        timed: bool,
    ) -> Result<(RenderOutput, ForwardTimings, ForwardState), GpuRasterError> {
        let composite = &self.rasterize[variant(params)];
        self.forward_with(ctx, g, cam, params, timed, composite)
    }

    /// [`Self::forward`] with `composite` as the compositing kernel.
    fn forward_with(
        &self,
        ctx: &GpuContext,
        g: &Gaussians,
        cam: &Camera,
        params: &RasterParams,
        timed: bool,
        composite: &wgpu::ComputePipeline,
    ) -> Result<(RenderOutput, ForwardTimings, ForwardState), GpuRasterError> {
        let mut tm = ForwardTimings::default();
        let mut clock = StageClock::start(timed);
        g.validate().map_err(RasterError::Inconsistent)?;
        cam.validate()?;
        // The records carry each entry's Gaussian index as an f32 (exact up to 2^24).
        if g.len() > MAX_GAUSSIANS {
            return Err(RasterError::TooManyGaussians(g.len(), MAX_GAUSSIANS).into());
        }
        let n = g.len() as u32;
        let (w, h) = (cam.width, cam.height);
        let tiles = (w.div_ceil(TILE), h.div_ceil(TILE));
        // `project` and `emit` loop over a Gaussian's tiles (rows × (columns + 1) iterations at
        // most), `reduce_entries` over its entries.
        let tile_loop = tile_loop_iterations(tiles);
        if ctx.info.device_type == wgpu::DeviceType::Cpu && tile_loop > MAX_TILE_LOOP {
            return Err(RasterError::TooManyTiles(w, h, tile_loop, MAX_TILE_LOOP).into());
        }
        let pixels = u64::from(w) * u64::from(h);
        let mut uni = CameraUniform::new(cam, params, n, tiles);
        let gpu_g = pack_gaussians(g);
        let bufs = FrameBuffers::new(ctx, &uni, &gpu_g, n, tiles, pixels)?;

        // 1. Project and count the entries of every Gaussian and every tile.
        let k = self.project_and_count(ctx, &bufs, n, &mut clock, &mut tm)?;

        // 2. Emit into the tile segments, sort every segment, composite.
        let sorted = self.sort_entries(ctx, &bufs, &mut uni, n, k, &mut clock, &mut tm)?;
        // One dispatch per window of FORWARD_WINDOW entries (llvmpipe's loop limit).
        tm.raster_windows = window_count(tm.longest_tile, FORWARD_WINDOW);
        let (slots, stride) = window_slots(ctx, FORWARD_WINDOW, tm.raster_windows);
        let window = ctx.bind_resources(
            "raster window",
            &self.layout_window,
            &[window_binding(&slots)],
        );
        submit_windowed(
            ctx,
            "raster",
            &[&sorted.bind0, &sorted.bind1, &sorted.bind2],
            composite,
            tiles,
            (&window, stride, tm.raster_windows),
            &[],
        );
        clock.lap(&mut tm.raster_ms, ctx)?;
        let (rgba, aux) = read_images(ctx, &bufs, pixels)?;
        clock.lap(&mut tm.readback_ms, ctx)?;
        let out = render_output(&rgba, &aux, w, h, pixels, g.invalid_count());
        let state = ForwardState {
            cam_buf: bufs.cam,
            gauss_buf: bufs.gauss,
            proj_buf: bufs.proj,
            counts_buf: bufs.counts,
            entries_buf: sorted.entries,
            ranges_buf: bufs.ranges,
            aux_buf: bufs.aux,
            records: sorted.records,
            longest_tile: tm.longest_tile,
            mode: variant(params) as u32,
            n,
            entries: k,
            tiles,
            pixels,
            sh_len: g.sh_len(),
            sh_total: g.sh.len(),
        };
        Ok((out, tm, state))
    }

    /// The forward bind group (group 0) over `b` with `entries` and `records`.
    fn bind_forward(
        &self,
        ctx: &GpuContext,
        b: &FrameBuffers,
        entries: &wgpu::Buffer,
        records: &wgpu::Buffer,
    ) -> wgpu::BindGroup {
        let bufs = [
            &b.cam, &b.gauss, &b.proj, &b.counts, entries, &b.ranges, &b.rgba, &b.aux, records,
        ];
        ctx.bind_buffers("raster", &self.layout0, &bufs)
    }

    /// The tile bind group (group 1) over `b`.
    fn bind_tiles(&self, ctx: &GpuContext, b: &FrameBuffers) -> wgpu::BindGroup {
        ctx.bind_buffers(
            "raster tiles",
            &self.layout1,
            &[&b.tile_count, &b.tile_fill],
        )
    }

    /// Projects the Gaussians, counting the entries of every Gaussian and every tile, and turns
    /// both counts into offsets by prefix sums; reads back the entry count and the tile
    /// segments' starts, writes every tile's range and returns the entry count (the longest
    /// segment in `tm`).
    fn project_and_count(
        &self,
        ctx: &GpuContext,
        b: &FrameBuffers,
        n: u32,
        clock: &mut StageClock,
        tm: &mut ForwardTimings,
    ) -> Result<u32, GpuRasterError> {
        let b1 = self.bind_tiles(ctx, b);
        let b0 = self.bind_forward(ctx, b, &b.placeholder, &b.placeholder);
        submit_passes(
            ctx,
            "project",
            &[&b0, &b1],
            &[(&self.project, groups_1d(ctx, n))],
        );
        clock.lap(&mut tm.project_ms, ctx)?;
        let total = self.scan.scan_in_place(ctx, &b.counts, n.max(1))?;
        self.scan
            .scan_in_place(ctx, &b.tile_count, b.n_tiles as u32)?;
        // One read-back for both: the entry count and the tile starts.
        let read = ctx.read_buffers(&[(&total, 4), (&b.tile_count, 4 * b.n_tiles as u64)])?;
        let k = u32::from_le_bytes(read[0][..4].try_into().unwrap_or([0; 4]));
        let starts: Vec<u32> = read[1]
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        let (ranges, longest) = tile_ranges(&starts, k);
        ctx.queue
            .write_buffer(&b.ranges, 0, bytemuck::cast_slice(&ranges));
        clock.lap(&mut tm.scan_ms, ctx)?;
        tm.entries = k;
        tm.longest_tile = longest;
        Ok(k)
    }

    /// Emits the `k` entries into their tile segments, sorts every segment (raster_sort.wgsl:
    /// runs by rank, then merge passes up to the longest segment, ping-ponging between two
    /// buffers) and gathers each entry's record (after updating the uniform's entry count).
    #[allow(clippy::too_many_arguments)]
    fn sort_entries(
        &self,
        ctx: &GpuContext,
        b: &FrameBuffers,
        uni: &mut CameraUniform,
        n: u32,
        k: u32,
        clock: &mut StageClock,
        tm: &mut ForwardTimings,
    ) -> Result<SortedEntries, GpuRasterError> {
        let dev = &ctx.device;
        ctx.check_binding("tile entries", u64::from(k.max(1)) * ENTRY_BYTES)?;
        let entry_buffer = |label: &str| {
            dev.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: u64::from(k.max(1)) * ENTRY_BYTES,
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            })
        };
        // Emit writes `first`; the passes alternate first → second → first ...
        let first = entry_buffer("entries");
        let second = entry_buffer("entries (sort ping-pong)");
        // The records buffer is padded to whole rows of the texture it is copied into.
        let record_rows = u64::from(k.max(1)) * RECORD_BYTES / 16;
        ctx.check_binding("entry records", padded_bytes(record_rows))?;
        let records = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("records"),
            size: padded_bytes(record_rows),
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        uni.counts[2] = 0;
        uni.counts[3] = k;
        ctx.queue.write_buffer(&b.cam, 0, bytemuck::bytes_of(uni));
        let widths = merge_widths(tm.longest_tile);
        let passes = 1 + widths.len();
        tm.sort_dispatches = passes + 2;
        // One uniform slot per pass (`SortPass`: width, count).
        let slots: Vec<[u32; 2]> = std::iter::once(0)
            .chain(widths.iter().copied())
            .map(|w| [w, k])
            .collect();
        let (pass_buf, stride) = uniform_slots(ctx, "sort passes", &slots);
        let pass_bind = ctx.bind_resources(
            "sort pass",
            &self.layout_sort_pass,
            &[wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer: &pass_buf,
                offset: 0,
                size: wgpu::BufferSize::new(SORT_PASS_BYTES),
            })],
        );
        let sort_bind = |src: &wgpu::Buffer, dst: &wgpu::Buffer| {
            ctx.bind_buffers("raster sort", &self.layout_sort, &[src, dst, &b.ranges])
        };
        let forward_to_second = sort_bind(&first, &second);
        let second_to_first = sort_bind(&second, &first);
        let emit_bind = self.bind_forward(ctx, b, &first, &records);
        // An odd number of passes leaves the sorted entries in `second`.
        let entries = if passes % 2 == 1 { second } else { first };
        let bind0 = self.bind_forward(ctx, b, &entries, &records);
        let bind1 = self.bind_tiles(ctx, b);
        let groups_n = groups_1d(ctx, n);
        let groups_k = groups_1d(ctx, k);
        let mut enc = dev.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("sort"),
        });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("sort"),
                timestamp_writes: None,
            });
            pass.set_pipeline(&self.emit);
            pass.set_bind_group(0, &emit_bind, &[]);
            pass.set_bind_group(1, &bind1, &[]);
            pass.dispatch_workgroups(groups_n.0, groups_n.1, 1);
            for p in 0..passes {
                pass.set_pipeline(if p == 0 {
                    &self.sort_runs
                } else {
                    &self.merge_pass
                });
                let ping = if p % 2 == 0 {
                    &forward_to_second
                } else {
                    &second_to_first
                };
                pass.set_bind_group(0, ping, &[]);
                pass.set_bind_group(1, &pass_bind, &[(p as u64 * stride) as u32]);
                pass.dispatch_workgroups(groups_k.0, groups_k.1, 1);
            }
            pass.set_pipeline(&self.gather_records);
            pass.set_bind_group(0, &bind0, &[]);
            pass.set_bind_group(1, &bind1, &[]);
            pass.dispatch_workgroups(groups_k.0, groups_k.1, 1);
        }
        ctx.queue.submit([enc.finish()]);
        let records_tex = RowsTexture::copy_from(ctx, "entry records", &records, record_rows)?;
        clock.lap(&mut tm.sort_ms, ctx)?;
        let bind2 = ctx.bind_resources(
            "raster records",
            &self.layout2,
            &[wgpu::BindingResource::TextureView(&records_tex.view)],
        );
        Ok(SortedEntries {
            entries,
            records: records_tex,
            bind0,
            bind1,
            bind2,
        })
    }

    /// Gradients of L given ∂L/∂rgb, ∂L/∂depth and ∂L/∂alpha per pixel, for the scene and camera
    /// of `state`'s forward pass.
    pub fn backward(
        &self,
        ctx: &GpuContext,
        state: &ForwardState,
        d_rgb: &[[f32; 3]],
        d_depth: &[f32],
        d_alpha: &[f32],
    ) -> Result<super::Gradients, GpuRasterError> {
        let p = state.pixels as usize;
        for len in [d_rgb.len(), d_depth.len(), d_alpha.len()] {
            if len != p {
                return Err(RasterError::GradientSize(len, p).into());
            }
        }
        let up: Vec<[f32; 4]> = (0..p)
            .map(|i| [d_rgb[i][0], d_rgb[i][1], d_rgb[i][2], d_depth[i]])
            .collect();
        let up_buf = ctx.storage_buffer("upstream", &up)?;
        let upa_buf = ctx.storage_buffer("upstream alpha", d_alpha)?;
        let nv = GRAD2D_FLOATS as u64;
        ctx.check_binding("entry partials", u64::from(state.entries.max(1)) * nv * 4)?;
        let partials = ctx.storage_buffer::<f32>(
            "partials",
            &vec![0.0; (u64::from(state.entries.max(1)) * nv) as usize],
        )?;
        let n1 = state.n.max(1) as usize;
        let grads2d = ctx.storage_buffer::<f32>("grads2d", &vec![0.0; n1 * GRAD2D_FLOATS])?;
        let grads_out = ctx.storage_buffer::<f32>("grads", &vec![0.0; n1 * GRAD_FLOATS])?;
        let bufs = [
            &state.cam_buf,
            &state.gauss_buf,
            &state.proj_buf,
            &state.counts_buf,
            &state.entries_buf,
            &state.ranges_buf,
            &state.aux_buf,
            &up_buf,
            &upa_buf,
            &partials,
            &grads2d,
            &grads_out,
        ];
        let mut resources: Vec<wgpu::BindingResource> =
            bufs.iter().map(|b| b.as_entire_binding()).collect();
        resources.push(wgpu::BindingResource::TextureView(&state.records.view));
        let bind = ctx.bind_resources("raster-backward", &self.layout_bwd, &resources);
        let groups_n = groups_1d(ctx, state.n);
        // One dispatch of the per-tile pass per window of BACKWARD_WINDOW entries, carrying
        // each pixel's state (two vec4) from one to the next.
        let windows = window_count(state.longest_tile, BACKWARD_WINDOW);
        let (slots, stride) = window_slots(ctx, BACKWARD_WINDOW, windows);
        let carry_bytes = if windows > 1 { state.pixels * 32 } else { 16 };
        ctx.check_binding("backward window state", carry_bytes)?;
        let carry = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("backward window state"),
            size: carry_bytes,
            usage: wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        });
        let window = ctx.bind_resources(
            "backward window",
            &self.layout_bwd_window,
            &[window_binding(&slots), carry.as_entire_binding()],
        );
        submit_windowed(
            ctx,
            "backward",
            &[&bind],
            &self.backward_tiles[state.mode as usize],
            state.tiles,
            (&window, stride, windows),
            &[
                (&self.reduce_entries, groups_n),
                (&self.project_backward, groups_n),
            ],
        );
        let bytes = ctx.read_buffer(&grads_out, (n1 * GRAD_FLOATS * 4) as u64)?;
        let v: &[f32] = bytemuck::cast_slice(&bytes);
        let n = state.n as usize;
        let mut grads = super::Gradients {
            means: vec![[0.0; 3]; n],
            log_scales: vec![[0.0; 3]; n],
            rotations: vec![[0.0; 4]; n],
            opacity_logits: vec![0.0; n],
            sh: vec![0.0; state.sh_total],
            pose: [0.0; 6],
        };
        for i in 0..n {
            let o = &v[i * GRAD_FLOATS..(i + 1) * GRAD_FLOATS];
            let f = |k: usize| f64::from(o[k]);
            grads.means[i] = [f(0), f(1), f(2)];
            grads.log_scales[i] = [f(3), f(4), f(5)];
            grads.rotations[i] = [f(6), f(7), f(8), f(9)];
            grads.opacity_logits[i] = f(10);
            for c in 0..3 {
                grads.sh[i * state.sh_len + c] = f(11 + c);
            }
            // The pose gradient: per-Gaussian shares summed in f64, in index order.
            for k in 0..6 {
                grads.pose[k] += f(14 + k);
            }
        }
        Ok(grads)
    }

    /// The per-pixel pose Jacobian of the render of `state`'s forward pass (Gauss–Newton
    /// tracking), by forward-mode differentiation of the compositing.
    pub fn pose_jacobian(
        &self,
        ctx: &GpuContext,
        state: &ForwardState,
    ) -> Result<Vec<PoseJacobian>, GpuRasterError> {
        let n1 = u64::from(state.n.max(1));
        // Padded to whole rows of the texture the per-pixel kernel reads it from.
        let pose_rows = n1 * POSE_JACOBIAN_ROWS;
        ctx.check_binding("pose Jacobian of the projections", padded_bytes(pose_rows))?;
        ctx.check_binding(
            "per-pixel pose Jacobian",
            state.pixels * PIXEL_JACOBIAN_ROWS * 16,
        )?;
        // Every row of every Gaussian is written by the projection pass (zeros for the invalid
        // ones) and the padding is never read, so nothing is uploaded.
        let pose_jac = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("pose jacobian"),
            size: padded_bytes(pose_rows),
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let out = ctx.storage_buffer::<f32>(
            "pixel jacobian",
            &vec![0.0; (state.pixels * PIXEL_JACOBIAN_ROWS * 4) as usize],
        )?;
        let bufs = [
            &state.cam_buf,
            &state.gauss_buf,
            &state.proj_buf,
            &state.ranges_buf,
            &pose_jac,
            &out,
        ];
        let pose_tex = RowsTexture::empty(ctx, "pose jacobian", pose_rows)?;
        let bind_with = |pose: &wgpu::TextureView| {
            let mut resources: Vec<wgpu::BindingResource> =
                bufs.iter().map(|b| b.as_entire_binding()).collect();
            resources.push(wgpu::BindingResource::TextureView(&state.records.view));
            resources.push(wgpu::BindingResource::TextureView(pose));
            ctx.bind_resources("raster-jacobian", &self.layout_jac, &resources)
        };
        // The projection pass binds a one-row placeholder in the pose texture's place: bound
        // before the copy fills it, the texture itself would first be cleared for nothing.
        submit_passes(
            ctx,
            "pose jacobian of the projections",
            &[&bind_with(&self.placeholder_tex.view)],
            &[(&self.project_pose_jacobian, groups_1d(ctx, state.n))],
        );
        let bind = bind_with(&pose_tex.view);
        pose_tex.copy(ctx, &pose_jac);
        let windows = window_count(state.longest_tile, JACOBIAN_WINDOW);
        let (slots, stride) = window_slots(ctx, JACOBIAN_WINDOW, windows);
        let window = ctx.bind_resources(
            "pose jacobian window",
            &self.layout_window,
            &[window_binding(&slots)],
        );
        submit_windowed(
            ctx,
            "pose jacobian",
            &[&bind],
            &self.rasterize_pose_jacobian[state.mode as usize],
            state.tiles,
            (&window, stride, windows),
            &[],
        );
        let bytes = ctx.read_buffer(&out, state.pixels * PIXEL_JACOBIAN_ROWS * 16)?;
        let v: &[f32] = bytemuck::cast_slice(&bytes);
        let row = (PIXEL_JACOBIAN_ROWS * 4) as usize;
        Ok((0..state.pixels as usize)
            .map(|i| {
                let o = &v[i * row..i * row + row];
                std::array::from_fn(|r| std::array::from_fn(|k| o[(2 * r + k / 3) * 4 + k % 3]))
            })
            .collect())
    }
}

/// The index of the per-pixel pipelines for `params`: the anti-aliasing mode, plus 3 with
/// planar depth.
fn variant(params: &RasterParams) -> usize {
    mode_index(params.aa) as usize + if params.planar_depth { 3 } else { 0 }
}

//! The WGSL rasterizer driven through wgpu: the forward pass (`raster_forward.wgsl`), the
//! backward pass (`raster_backward.wgsl`) and the forward-mode pose Jacobian
//! (`raster_jacobian.wgsl`).
//!
//! project (counting the entries of every tile with atomics) → prefix sums of the per-Gaussian
//! and the per-tile counts (one read-back: the entry count sizes the entry buffer) → emit
//! (tile, f32 depth bits, emit position, Gaussian) entries straight into their tile's segment →
//! sort every segment by (depth, emit position) with a merge sort, one invocation per tile in
//! one dispatch (keys are unique, so the order is deterministic whatever order the atomics gave)
//! → pack each sorted entry's Gaussian into three vec4 records → composite, one workgroup per
//! 8×8 tile. The per-pixel kernels are compiled once per anti-aliasing mode (an `override`
//! constant), so each carries only its own footprint code. Results match [`super::cpu`] (f64) to
//! f32 precision. The backward pass and the pose Jacobian reuse the sorted entries and records.

use super::{AntiAliasing, Camera, RasterError, RasterParams, RenderOutput};
use crate::gaussians::Gaussians;
use crate::gpu::{GpuContext, GpuError, PrefixSum, dispatch_grid};

// The host side of the shaders' constants and records: `splat/tests/shader_constants.rs` checks
// every one against naga's reflection of the WGSL (constants, struct sizes, workgroup sizes).

/// Tile side in pixels (`TILE` of `raster_common.wgsli`).
pub const TILE: u32 = 8;
/// Workgroup size of the one-dimensional kernels (project, emit, tile_sort, gather_records,
/// reduce_entries, project_backward, project_pose_jacobian).
pub const GROUP_1D: u32 = 64;
/// Floats of one entry's 2D gradient (`NV` of `raster_backward.wgsl`).
pub const GRAD2D_FLOATS: usize = 10;
/// Floats of one Gaussian's gradient (`NOUT` of `raster_backward.wgsl`).
pub const GRAD_FLOATS: usize = 20;
/// Bytes of the camera uniform (`struct Camera`).
pub const CAMERA_BYTES: usize = std::mem::size_of::<CameraUniform>();
/// Bytes of one Gaussian record (`struct Gaussian`).
pub const GAUSSIAN_BYTES: usize = std::mem::size_of::<GaussianGpu>();

#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct CameraUniform {
    r0: [f32; 4],
    r1: [f32; 4],
    r2: [f32; 4],
    t: [f32; 4],
    intr: [f32; 4],
    size: [u32; 4],
    counts: [u32; 4],
    thresholds: [f32; 4],
    lims: [f32; 4],
}

#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GaussianGpu {
    mean: [f32; 3],
    opacity_logit: f32,
    log_scale: [f32; 3],
    _pad0: f32,
    rot: [f32; 4],
    dc: [f32; 3],
    _pad1: f32,
}

/// Bytes of one projected Gaussian (`struct Projected`).
pub const PROJECTED_BYTES: u64 = 64;
/// Bytes of one sorted entry's record (`RECORD_VEC4S` vec4 of f32 in the shaders: position and
/// eigenframe, culling frame and opacity, covariance, colour and depth).
pub const RECORD_BYTES: u64 = 64;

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
    /// Prefix sum and the read-back of the entry count.
    pub scan_ms: f64,
    /// Emit and the per-tile sort.
    pub sort_ms: f64,
    /// Tile ranges and compositing.
    pub raster_ms: f64,
    /// Reading the images back.
    pub readback_ms: f64,
    /// Tile entries (Gaussian–tile pairs).
    pub entries: u32,
    /// Dispatches of emit and sort.
    pub sort_dispatches: usize,
}

/// Compiled forward pipelines.
#[derive(Debug)]
pub struct GpuRasterizer {
    layout0: wgpu::BindGroupLayout,
    layout1: wgpu::BindGroupLayout,
    project: wgpu::ComputePipeline,
    emit: wgpu::ComputePipeline,
    tile_sort: wgpu::ComputePipeline,
    gather_records: wgpu::ComputePipeline,
    rasterize: [wgpu::ComputePipeline; 3],
    layout_bwd: wgpu::BindGroupLayout,
    backward_tiles: [wgpu::ComputePipeline; 3],
    reduce_entries: wgpu::ComputePipeline,
    project_backward: wgpu::ComputePipeline,
    layout_jac: wgpu::BindGroupLayout,
    project_pose_jacobian: wgpu::ComputePipeline,
    rasterize_pose_jacobian: [wgpu::ComputePipeline; 3],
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
    records_buf: wgpu::Buffer,
    mode: u32,
    n: u32,
    entries: u32,
    tiles: (u32, u32),
    pixels: u64,
    sh_len: usize,
    sh_total: usize,
}

/// Records one compute pass with `groups` bound from slot 0 and the dispatches in order
/// (pipeline, workgroups x × y), and submits it.
fn submit_passes(
    ctx: &GpuContext,
    label: &str,
    groups: &[&wgpu::BindGroup],
    dispatches: &[(&wgpu::ComputePipeline, (u32, u32))],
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
        for (pipeline, (x, y)) in dispatches {
            pass.set_pipeline(pipeline);
            pass.dispatch_workgroups(*x, *y, 1);
        }
    }
    ctx.queue.submit([enc.finish()]);
}

fn mode_index(aa: AntiAliasing) -> u32 {
    match aa {
        AntiAliasing::Point => 0,
        AntiAliasing::Mip => 1,
        AntiAliasing::Eaa => 2,
    }
}

impl GpuRasterizer {
    /// Builds the pipelines.
    pub fn new(ctx: &GpuContext) -> Self {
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
                rw,
                rw,
                rw,
                rw,
            ],
        );
        let layout1 = ctx.bind_group_layout("raster-tiles", &[rw, rw, rw]);
        let module = ctx.shader_module(shaders::RASTER_FORWARD);
        let layouts = [&layout0, &layout1];
        let ro = Storage { read_only: true };
        let layout_bwd = ctx.bind_group_layout(
            "raster-backward",
            &[Uniform, ro, ro, ro, ro, ro, ro, ro, ro, rw, rw, rw, ro],
        );
        let bwd = ctx.shader_module(shaders::RASTER_BACKWARD);
        let bl = [&layout_bwd];
        let per_mode = |m: &wgpu::ShaderModule, entry: &str, l: &[&wgpu::BindGroupLayout]| {
            [0.0, 1.0, 2.0]
                .map(|mode| ctx.compute_pipeline_specialized(m, entry, l, &[("AA_MODE", mode)]))
        };
        let layout_jac =
            ctx.bind_group_layout("raster-jacobian", &[Uniform, ro, ro, ro, ro, rw, rw, ro]);
        let jac = ctx.shader_module(shaders::RASTER_JACOBIAN);
        let jl = [&layout_jac];
        Self {
            project_pose_jacobian: ctx.compute_pipeline_with(&jac, "project_pose_jacobian", &jl),
            rasterize_pose_jacobian: per_mode(&jac, "rasterize_pose_jacobian", &jl),
            layout_jac,
            backward_tiles: per_mode(&bwd, "backward_tiles", &bl),
            reduce_entries: ctx.compute_pipeline_with(&bwd, "reduce_entries", &bl),
            project_backward: ctx.compute_pipeline_with(&bwd, "project_backward", &bl),
            layout_bwd,
            project: ctx.compute_pipeline_with(&module, "project", &layouts),
            emit: ctx.compute_pipeline_with(&module, "emit", &layouts),
            tile_sort: ctx.compute_pipeline_with(&module, "tile_sort", &layouts),
            gather_records: ctx.compute_pipeline_with(&module, "gather_records", &layouts),
            rasterize: per_mode(&module, "rasterize", &layouts),
            scan: PrefixSum::new(ctx),
            layout0,
            layout1,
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
        let mut tm = ForwardTimings::default();
        let mut clock = std::time::Instant::now();
        let mut lap = |slot: &mut f64, ctx: &GpuContext| -> Result<(), GpuError> {
            if timed {
                ctx.wait()?;
                *slot = clock.elapsed().as_secs_f64() * 1e3;
                clock = std::time::Instant::now();
            }
            Ok(())
        };
        g.validate().map_err(RasterError::Inconsistent)?;
        cam.validate()?;
        let n = g.len() as u32;
        let (w, h) = (cam.width, cam.height);
        let (tiles_x, tiles_y) = (w.div_ceil(TILE), h.div_ceil(TILE));
        let pixels = u64::from(w) * u64::from(h);
        let rot = cam
            .world_to_camera
            .rotation
            .to_rotation_matrix()
            .into_inner();
        let t = cam.world_to_camera.translation.vector;
        let row = |i: usize| {
            [
                rot[(i, 0)] as f32,
                rot[(i, 1)] as f32,
                rot[(i, 2)] as f32,
                0.0,
            ]
        };
        let mut uni = CameraUniform {
            r0: row(0),
            r1: row(1),
            r2: row(2),
            t: [t.x as f32, t.y as f32, t.z as f32, 0.0],
            intr: [cam.fx as f32, cam.fy as f32, cam.cx as f32, cam.cy as f32],
            size: [w, h, tiles_x, tiles_y],
            counts: [mode_index(params.aa), n, 0, 0],
            thresholds: [
                params.alpha_min as f32,
                params.alpha_max as f32,
                params.t_min as f32,
                params.near as f32,
            ],
            lims: [
                (1.3 * 0.5 * f64::from(w) / cam.fx) as f32,
                (1.3 * 0.5 * f64::from(h) / cam.fy) as f32,
                0.0,
                0.0,
            ],
        };
        let sl = g.sh_len();
        let mut gpu_g: Vec<GaussianGpu> = (0..g.len())
            .map(|i| GaussianGpu {
                mean: g.means[i],
                opacity_logit: g.opacity_logits[i],
                log_scale: g.log_scales[i],
                _pad0: 0.0,
                rot: g.rotations[i],
                dc: [g.sh[i * sl], g.sh[i * sl + 1], g.sh[i * sl + 2]],
                _pad1: 0.0,
            })
            .collect();
        if gpu_g.is_empty() {
            // Bindings must hold at least one element; `n = 0` keeps it unused.
            gpu_g.push(bytemuck::Zeroable::zeroed());
        }
        let dev = &ctx.device;
        let cam_buf = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("camera"),
            size: std::mem::size_of::<CameraUniform>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        ctx.queue
            .write_buffer(&cam_buf, 0, bytemuck::bytes_of(&uni));
        let gauss_buf = ctx.storage_buffer("gaussians", &gpu_g)?;
        ctx.check_binding("projected Gaussians", u64::from(n.max(1)) * PROJECTED_BYTES)?;
        let proj_buf = ctx.storage_buffer::<u8>(
            "projected",
            &vec![0u8; (u64::from(n.max(1)) * PROJECTED_BYTES) as usize],
        )?;
        let counts_buf = ctx.storage_buffer::<u32>("tile counts", &vec![0; n.max(1) as usize])?;
        let ranges_buf =
            ctx.storage_buffer::<u32>("tile ranges", &vec![0; 2 * (tiles_x * tiles_y) as usize])?;
        ctx.check_binding("output image", pixels * 16)?;
        let rgba_buf = ctx.storage_buffer::<f32>("rgba", &vec![0.0; 4 * pixels as usize])?;
        let aux_buf = ctx.storage_buffer::<f32>("aux", &vec![0.0; 4 * pixels as usize])?;
        let n_tiles = (tiles_x * tiles_y) as usize;
        let tile_count_buf = ctx.storage_buffer::<u32>("tile counts", &vec![0; n_tiles])?;
        let tile_fill_buf = ctx.storage_buffer::<u32>("tile fill", &vec![0; n_tiles])?;
        let bind0 = |entries: &wgpu::Buffer, records: &wgpu::Buffer| {
            let bufs = [
                &cam_buf,
                &gauss_buf,
                &proj_buf,
                &counts_buf,
                entries,
                &ranges_buf,
                &rgba_buf,
                &aux_buf,
                records,
            ];
            ctx.bind_buffers("raster", &self.layout0, &bufs)
        };
        let placeholder = ctx.storage_buffer::<u32>("entries", &[0; 4])?;
        let b1_with = |scratch: &wgpu::Buffer| {
            ctx.bind_buffers(
                "raster tiles",
                &self.layout1,
                &[&tile_count_buf, &tile_fill_buf, scratch],
            )
        };
        let b1 = b1_with(&placeholder);
        let max_dim = ctx.limits.max_compute_workgroups_per_dimension;

        // 1. Project and count the entries of every Gaussian and every tile.
        let b0 = bind0(&placeholder, &placeholder);
        let groups_n = dispatch_grid(n.div_ceil(GROUP_1D).max(1), max_dim);
        submit_passes(ctx, "project", &[&b0, &b1], &[(&self.project, groups_n)]);
        lap(&mut tm.project_ms, ctx)?;
        let total = self.scan.scan_in_place(ctx, &counts_buf, n.max(1))?;
        let k = u32::from_le_bytes(
            ctx.read_buffer(&total, 4)?[..4]
                .try_into()
                .unwrap_or([0; 4]),
        );
        self.scan
            .scan_in_place(ctx, &tile_count_buf, n_tiles as u32)?;
        lap(&mut tm.scan_ms, ctx)?;
        tm.entries = k;

        // 2. Emit into the tile segments, sort every segment, composite.
        ctx.check_binding("tile entries", u64::from(k.max(1)) * 16)?;
        let entries_buf = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("entries"),
            size: u64::from(k.max(1)) * 16,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        ctx.check_binding("entry records", u64::from(k.max(1)) * RECORD_BYTES)?;
        let records_buf = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("records"),
            size: u64::from(k.max(1)) * RECORD_BYTES,
            usage: wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        });
        uni.counts[2] = 0;
        uni.counts[3] = k;
        ctx.queue
            .write_buffer(&cam_buf, 0, bytemuck::bytes_of(&uni));
        tm.sort_dispatches = 3;
        let scratch_buf = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("sort scratch"),
            size: u64::from(k.max(1)) * 16,
            usage: wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        });
        let b0 = bind0(&entries_buf, &records_buf);
        let b1 = b1_with(&scratch_buf);
        let groups_t = dispatch_grid(n_tiles.div_ceil(GROUP_1D as usize).max(1) as u32, max_dim);
        let groups_k = dispatch_grid(k.div_ceil(GROUP_1D).max(1), max_dim);
        submit_passes(
            ctx,
            "sort",
            &[&b0, &b1],
            &[
                (&self.emit, groups_n),
                (&self.tile_sort, groups_t),
                (&self.gather_records, groups_k),
            ],
        );
        lap(&mut tm.sort_ms, ctx)?;
        submit_passes(
            ctx,
            "raster",
            &[&b0, &b1],
            &[(
                &self.rasterize[mode_index(params.aa) as usize],
                (tiles_x, tiles_y),
            )],
        );
        lap(&mut tm.raster_ms, ctx)?;
        let rgba = ctx.read_buffer(&rgba_buf, pixels * 16)?;
        let aux = ctx.read_buffer(&aux_buf, pixels * 16)?;
        lap(&mut tm.readback_ms, ctx)?;
        let rgba: &[f32] = bytemuck::cast_slice(&rgba);
        let aux: &[f32] = bytemuck::cast_slice(&aux);
        let p = pixels as usize;
        let invalid = g.invalid_count();
        let out = RenderOutput {
            width: w,
            height: h,
            rgb: (0..p)
                .map(|i| [rgba[4 * i], rgba[4 * i + 1], rgba[4 * i + 2]])
                .collect(),
            depth: (0..p).map(|i| aux[4 * i]).collect(),
            alpha: (0..p).map(|i| rgba[4 * i + 3]).collect(),
            invalid,
        };
        let state = ForwardState {
            cam_buf,
            gauss_buf,
            proj_buf,
            counts_buf,
            entries_buf,
            ranges_buf,
            aux_buf,
            records_buf,
            mode: mode_index(params.aa),
            n,
            entries: k,
            tiles: (tiles_x, tiles_y),
            pixels,
            sh_len: sl,
            sh_total: g.sh.len(),
        };
        Ok((out, tm, state))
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
        let nv = 10u64;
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
            &state.records_buf,
        ];
        let bind = ctx.bind_buffers("raster-backward", &self.layout_bwd, &bufs);
        let max_dim = ctx.limits.max_compute_workgroups_per_dimension;
        let groups_n = dispatch_grid(state.n.div_ceil(GROUP_1D).max(1), max_dim);
        let mut enc = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("backward"),
            });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("backward"),
                timestamp_writes: None,
            });
            pass.set_bind_group(0, &bind, &[]);
            pass.set_pipeline(&self.backward_tiles[state.mode as usize]);
            pass.dispatch_workgroups(state.tiles.0, state.tiles.1, 1);
            pass.set_pipeline(&self.reduce_entries);
            pass.dispatch_workgroups(groups_n.0, groups_n.1, 1);
            pass.set_pipeline(&self.project_backward);
            pass.dispatch_workgroups(groups_n.0, groups_n.1, 1);
        }
        ctx.queue.submit([enc.finish()]);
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
        ctx.check_binding("pose Jacobian of the projections", n1 * 12 * 16)?;
        ctx.check_binding("per-pixel pose Jacobian", state.pixels * 10 * 16)?;
        let pose_jac =
            ctx.storage_buffer::<f32>("pose jacobian", &vec![0.0; (n1 * 48) as usize])?;
        let out =
            ctx.storage_buffer::<f32>("pixel jacobian", &vec![0.0; (state.pixels * 40) as usize])?;
        let bufs = [
            &state.cam_buf,
            &state.gauss_buf,
            &state.proj_buf,
            &state.entries_buf,
            &state.ranges_buf,
            &pose_jac,
            &out,
            &state.records_buf,
        ];
        let bind = ctx.bind_buffers("raster-jacobian", &self.layout_jac, &bufs);
        let max_dim = ctx.limits.max_compute_workgroups_per_dimension;
        let groups_n = dispatch_grid(state.n.div_ceil(GROUP_1D).max(1), max_dim);
        submit_passes(
            ctx,
            "pose jacobian",
            &[&bind],
            &[
                (&self.project_pose_jacobian, groups_n),
                (
                    &self.rasterize_pose_jacobian[state.mode as usize],
                    state.tiles,
                ),
            ],
        );
        let bytes = ctx.read_buffer(&out, state.pixels * 160)?;
        let v: &[f32] = bytemuck::cast_slice(&bytes);
        Ok((0..state.pixels as usize)
            .map(|i| {
                let o = &v[i * 40..i * 40 + 40];
                std::array::from_fn(|r| std::array::from_fn(|k| o[(2 * r + k / 3) * 4 + k % 3]))
            })
            .collect())
    }
}

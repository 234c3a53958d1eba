//! The host side of what the rasterizer kernels and the host exchange: tile and workgroup sizes,
//! the per-record float and vec4 counts, and the `#[repr(C)]` camera uniform and Gaussian record
//! with their packing from [`Camera`], [`RasterParams`] and [`Gaussians`].
//! `splat/tests/shader_constants.rs` checks every constant here against naga's reflection of the
//! WGSL (constants, workgroup sizes, struct sizes and field offsets).

use crate::gaussians::Gaussians;
use crate::gpu::FieldLayout;
use crate::gpu::layout::field_layouts;
use crate::raster::{AntiAliasing, Camera, RasterParams};

/// Tile side in pixels (`TILE` of `raster_common.wgsli`).
pub const TILE: u32 = 8;
/// Workgroup size of the one-dimensional kernels (project, emit, sort_runs, merge_pass,
/// gather_records, reduce_entries, project_backward, project_pose_jacobian).
pub const GROUP_1D: u32 = 64;
/// Floats of one entry's 2D gradient partials and of one Gaussian's sum of them (`NV` of
/// `raster_backward.wgsl`).
pub const GRAD2D_FLOATS: usize = 12;
/// Floats of one Gaussian's gradient (`NOUT` of `raster_backward.wgsl`).
pub const GRAD_FLOATS: usize = 20;
/// Bytes of the camera uniform (`struct Camera`).
pub const CAMERA_BYTES: usize = std::mem::size_of::<CameraUniform>();
/// Bytes of one Gaussian record (`struct Gaussian`).
pub const GAUSSIAN_BYTES: usize = std::mem::size_of::<GaussianGpu>();
/// Bytes of one projected Gaussian (`struct Projected`).
pub const PROJECTED_BYTES: u64 = 80;
/// Bytes of one sorted entry's record (`RECORD_VEC4S` vec4 of f32 in the shaders: position and
/// eigenframe, culling frame and opacity, covariance, colour and depth, depth slope and the
/// Gaussian's index as an f32).
pub const RECORD_BYTES: u64 = 80;
/// Bytes of one tile entry (a `vec4<u32>`: tile, depth bits, emit position, Gaussian) in the
/// two entry buffers the sort ping-pongs between.
pub const ENTRY_BYTES: u64 = 16;
/// Bytes of one pixel of the output images (`out_rgba`, `out_aux`: one `vec4<f32>` each).
pub const PIXEL_BYTES: u64 = 16;
/// vec4 rows of one Gaussian's projection pose Jacobian (`PJ_ROWS` of `raster_jacobian.wgsl`).
pub const POSE_JACOBIAN_ROWS: u64 = 16;
/// vec4 rows of one pixel's pose Jacobian (`OUT_ROWS` of `raster_jacobian.wgsl`).
pub const PIXEL_JACOBIAN_ROWS: u64 = 10;

/// The camera uniform (`struct Camera` of `raster_common.wgsli`).
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct CameraUniform {
    pub(super) r0: [f32; 4],
    pub(super) r1: [f32; 4],
    pub(super) r2: [f32; 4],
    pub(super) t: [f32; 4],
    pub(super) intr: [f32; 4],
    pub(super) size: [u32; 4],
    pub(super) counts: [u32; 4],
    pub(super) thresholds: [f32; 4],
    pub(super) lims: [f32; 4],
}

/// One Gaussian as the kernels read it (`struct Gaussian` of `raster_common.wgsli`).
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct GaussianGpu {
    mean: [f32; 3],
    opacity_logit: f32,
    log_scale: [f32; 3],
    _pad0: f32,
    rot: [f32; 4],
    dc: [f32; 3],
    _pad1: f32,
}

/// The layout of the camera uniform (`struct Camera`).
pub fn camera_layout() -> Vec<FieldLayout> {
    field_layouts!(CameraUniform; r0, r1, r2, t, intr, size, counts, thresholds, lims)
}

/// The layout of one Gaussian record (`struct Gaussian`).
pub fn gaussian_layout() -> Vec<FieldLayout> {
    field_layouts!(GaussianGpu; mean, opacity_logit, log_scale, _pad0, rot, dc, _pad1)
}

/// The mode index of `aa` in `Camera.counts.x` and the `AA_MODE` override.
pub(super) fn mode_index(aa: AntiAliasing) -> u32 {
    match aa {
        AntiAliasing::Point => 0,
        AntiAliasing::Mip => 1,
        AntiAliasing::Eaa => 2,
    }
}

impl CameraUniform {
    /// The uniform of a render of `n` Gaussians by `cam` on a `tiles` grid, before the entry
    /// count is known (`counts.z`, `counts.w` zero).
    pub(super) fn new(cam: &Camera, params: &RasterParams, n: u32, tiles: (u32, u32)) -> Self {
        let (w, h) = (cam.width, cam.height);
        let (tiles_x, tiles_y) = tiles;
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
        CameraUniform {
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
                if params.planar_depth { 1.0 } else { 0.0 },
                0.0,
            ],
        }
    }
}

/// The Gaussians as GPU records (at least one: bindings must hold an element; `n = 0` keeps it
/// unused).
pub(super) fn pack_gaussians(g: &Gaussians) -> Vec<GaussianGpu> {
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
        gpu_g.push(bytemuck::Zeroable::zeroed());
    }
    gpu_g
}

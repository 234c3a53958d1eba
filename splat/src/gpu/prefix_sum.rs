//! Exclusive prefix sum of `u32` on the GPU (`prefix_sum.wgsl`): block scans of 512 elements,
//! recursively scanned block totals, then the totals added back. Used by the rasterizer to turn
//! per-Gaussian tile counts into write offsets.

use super::{GpuContext, GpuError, dispatch_grid};
use shaders::PREFIX_SUM_BLOCK;

#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    n: u32,
    groups_x: u32,
    _pad0: u32,
    _pad1: u32,
}

/// The layout of the scan's uniform (`struct Params` of `prefix_sum.wgsl`).
pub fn params_layout() -> (usize, Vec<super::FieldLayout>) {
    let fields = super::layout::field_layouts!(Params; n, groups_x, _pad0, _pad1);
    (std::mem::size_of::<Params>(), fields)
}

/// Compiled prefix-sum pipelines.
#[derive(Debug)]
pub struct PrefixSum {
    layout: wgpu::BindGroupLayout,
    scan_blocks: wgpu::ComputePipeline,
    add_offsets: wgpu::ComputePipeline,
}

struct Level {
    n: u32,
    groups: (u32, u32),
    bind: wgpu::BindGroup,
}

impl PrefixSum {
    /// Builds the two pipelines.
    pub fn new(ctx: &GpuContext) -> Self {
        use wgpu::BufferBindingType::{Storage, Uniform};
        // Both kernels share one explicit layout, so one bind group per level serves both.
        let layout = ctx.bind_group_layout(
            "prefix-sum",
            &[
                Storage { read_only: false },
                Storage { read_only: false },
                Uniform,
            ],
        );
        let module = ctx.shader_module(shaders::PREFIX_SUM);
        Self {
            scan_blocks: ctx.compute_pipeline_with(&module, "scan_blocks", &[&layout]),
            add_offsets: ctx.compute_pipeline_with(&module, "add_offsets", &[&layout]),
            layout,
        }
    }

    /// Replaces the first `n` values of `data` by their exclusive prefix sum and returns a
    /// buffer holding the total (one `u32`). `data` needs `STORAGE` usage and room for `n` values.
    pub fn scan_in_place(
        &self,
        ctx: &GpuContext,
        data: &wgpu::Buffer,
        n: u32,
    ) -> Result<wgpu::Buffer, GpuError> {
        let max_dim = ctx.limits.max_compute_workgroups_per_dimension;
        // Level l scans `sizes[l]` values into `sizes[l+1]` block totals; the last level has
        // one block and writes the grand total.
        let mut sizes = vec![n];
        while *sizes.last().unwrap_or(&1) > PREFIX_SUM_BLOCK {
            let last = *sizes.last().unwrap_or(&1);
            sizes.push(last.div_ceil(PREFIX_SUM_BLOCK));
        }
        let mut buffers: Vec<wgpu::Buffer> = Vec::new();
        for (l, &size) in sizes.iter().enumerate().skip(1) {
            buffers.push(ctx.storage_buffer::<u32>(
                &format!("prefix-sum level {l}"),
                &vec![0; size as usize],
            )?);
        }
        let total = ctx.storage_buffer::<u32>("prefix-sum total", &[0])?;
        buffers.push(total.clone());

        let mut levels = Vec::new();
        for (l, &size) in sizes.iter().enumerate() {
            let blocks = size.div_ceil(PREFIX_SUM_BLOCK).max(1);
            let groups = dispatch_grid(blocks, max_dim);
            let params = Params {
                n: size,
                groups_x: groups.0,
                _pad0: 0,
                _pad1: 0,
            };
            let uniform = ctx.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("prefix-sum params"),
                size: std::mem::size_of::<Params>() as u64,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            ctx.queue
                .write_buffer(&uniform, 0, bytemuck::bytes_of(&params));
            let src = if l == 0 { data } else { &buffers[l - 1] };
            let sums = &buffers[l];
            let bind = ctx.bind_buffers("prefix-sum", &self.layout, &[src, sums, &uniform]);
            levels.push(Level {
                n: size,
                groups,
                bind,
            });
        }

        let mut encoder = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("prefix-sum"),
            });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("prefix-sum"),
                timestamp_writes: None,
            });
            pass.set_pipeline(&self.scan_blocks);
            for level in &levels {
                pass.set_bind_group(0, &level.bind, &[]);
                pass.dispatch_workgroups(level.groups.0, level.groups.1, 1);
            }
            pass.set_pipeline(&self.add_offsets);
            for level in levels.iter().rev().skip(1) {
                debug_assert!(level.n > 0);
                pass.set_bind_group(0, &level.bind, &[]);
                pass.dispatch_workgroups(level.groups.0, level.groups.1, 1);
            }
        }
        ctx.queue.submit([encoder.finish()]);
        Ok(total)
    }
}

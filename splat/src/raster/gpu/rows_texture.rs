//! Read-only vec4 rows that the per-pixel kernels read per entry (the sorted entries' records,
//! the projections' pose Jacobian) as a 2D `Rgba32Float` texture. On lavapipe a storage-buffer
//! load is a loop over the SIMD lanes with a bounds test and a branch for every component, and a
//! texel fetch is one vector gather: on room0's final map at 300×170 (`mipslam bench raster
//! --map`) the EAA compositing loop ran 2.1× faster reading its records as texels, the naive
//! baseline's 5.2×. The kernels that write the rows still write a storage buffer; a copy moves
//! it into the texture.
//! Row `i` is texel `(i mod TEX_WIDTH, i / TEX_WIDTH)` (`row_texel` of `raster_common.wgsli`).

use crate::gpu::{GpuContext, GpuError};

/// Texels per texture row (`TEX_WIDTH` of `raster_common.wgsli`); a row is 64 KiB, a multiple
/// of the 256 bytes a buffer-to-texture copy needs per row.
pub const TEX_WIDTH: u32 = 4096;

/// Bytes of a buffer of `rows` vec4 rows padded to whole texture rows (what the copy reads).
pub(super) fn padded_bytes(rows: u64) -> u64 {
    rows.max(1).div_ceil(u64::from(TEX_WIDTH)) * u64::from(TEX_WIDTH) * 16
}

/// A texture of vec4 rows and its view.
#[derive(Debug)]
pub(super) struct RowsTexture {
    texture: wgpu::Texture,
    size: wgpu::Extent3d,
    pub(super) view: wgpu::TextureView,
}

impl RowsTexture {
    /// A texture for `rows` vec4 rows (uninitialised until [`Self::copy`]); fails when it
    /// would need more texture rows than the device allows.
    pub(super) fn empty(ctx: &GpuContext, what: &str, rows: u64) -> Result<Self, GpuError> {
        let width = u64::from(TEX_WIDTH);
        let height = rows.max(1).div_ceil(width);
        let limit = u64::from(ctx.limits.max_texture_dimension_2d);
        if height > limit || width > limit {
            return Err(GpuError::TextureTooLarge {
                what: format!("{what} ({rows} rows of 16 bytes)"),
                width,
                height,
                limit,
            });
        }
        let size = wgpu::Extent3d {
            width: TEX_WIDTH,
            height: height as u32,
            depth_or_array_layers: 1,
        };
        let texture = ctx.device.create_texture(&wgpu::TextureDescriptor {
            label: Some(what),
            size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Rgba32Float,
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
            view_formats: &[],
        });
        let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
        Ok(Self {
            texture,
            size,
            view,
        })
    }

    /// Submits the copy of `src` (a buffer of [`padded_bytes`] of the rows, with `COPY_SRC`)
    /// into the texture, after the work already submitted.
    pub(super) fn copy(&self, ctx: &GpuContext, src: &wgpu::Buffer) {
        debug_assert!(
            src.size() >= u64::from(self.size.height) * u64::from(TEX_WIDTH) * 16,
            "the source buffer is padded to whole texture rows"
        );
        let mut enc = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("rows to texture"),
            });
        enc.copy_buffer_to_texture(
            wgpu::TexelCopyBufferInfo {
                buffer: src,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(TEX_WIDTH * 16),
                    rows_per_image: Some(self.size.height),
                },
            },
            self.texture.as_image_copy(),
            self.size,
        );
        ctx.queue.submit([enc.finish()]);
    }

    /// A one-row texture to bind where a pass reads no rows (zeros; never written).
    pub(super) fn placeholder(ctx: &GpuContext) -> Self {
        let size = wgpu::Extent3d {
            width: 1,
            height: 1,
            depth_or_array_layers: 1,
        };
        let texture = ctx.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("rows placeholder"),
            size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Rgba32Float,
            usage: wgpu::TextureUsages::TEXTURE_BINDING,
            view_formats: &[],
        });
        let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
        Self {
            texture,
            size,
            view,
        }
    }

    /// [`Self::empty`] then [`Self::copy`] from `src`.
    pub(super) fn copy_from(
        ctx: &GpuContext,
        what: &str,
        src: &wgpu::Buffer,
        rows: u64,
    ) -> Result<Self, GpuError> {
        let t = Self::empty(ctx, what, rows)?;
        t.copy(ctx, src);
        Ok(t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn padding_rounds_up_to_whole_texture_rows() {
        assert_eq!(padded_bytes(0), 4096 * 16);
        assert_eq!(padded_bytes(1), 4096 * 16);
        assert_eq!(padded_bytes(4096), 4096 * 16);
        assert_eq!(padded_bytes(4097), 2 * 4096 * 16);
    }

    #[test]
    fn too_many_rows_for_the_device_is_an_error_naming_the_texture() {
        let ctx = GpuContext::shared_cpu().expect("lavapipe (apt-get install mesa-vulkan-drivers)");
        let limit = u64::from(ctx.limits.max_texture_dimension_2d);
        let rows = (limit + 1) * u64::from(TEX_WIDTH);
        let err = RowsTexture::empty(ctx, "entry records", rows).unwrap_err();
        let msg = err.to_string();
        assert!(
            matches!(err, GpuError::TextureTooLarge { height, .. } if height == limit + 1),
            "{msg}"
        );
        assert!(
            msg.contains("entry records") && msg.contains(&limit.to_string()),
            "{msg}"
        );
        // A small one is accepted.
        assert!(RowsTexture::empty(ctx, "small", 3 * u64::from(TEX_WIDTH)).is_ok());
    }
}

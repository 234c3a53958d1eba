//! Every WGSL kernel of mipslam, in one folder (`shaders/wgsl/`), loaded from one place.
//!
//! This crate owns shader *source* only: no wgpu, no pipelines. `splat` builds pipelines from the
//! strings here. Each kernel is a `Shader` with a stable name; [`ALL`] lists every one, and the
//! validation test checks that the list and the folder agree, so a new `.wgsl` file cannot be
//! forgotten by the naga validator. Files ending in `.wgsli` are fragments prepended to the
//! kernels that need them (`raster_common.wgsli` to the rasterizer kernels, `raster_footprint_grad.wgsli` to those that
//! differentiate the footprints).

/// One WGSL source file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shader {
    /// File name inside `shaders/wgsl/`, e.g. `prefix_sum.wgsl`.
    pub file: &'static str,
    /// The WGSL source text.
    pub source: &'static str,
}

macro_rules! shader {
    ($name:ident, $file:literal, $doc:literal) => {
        #[doc = $doc]
        pub const $name: Shader = Shader {
            file: $file,
            source: include_str!(concat!("../wgsl/", $file)),
        };
    };
}

shader!(
    PREFIX_SUM,
    "prefix_sum.wgsl",
    "Work-efficient exclusive prefix sum of `u32` (block scan, block-sum scan, add back)."
);

/// A rasterizer kernel file with fragments (`.wgsli`) prepended in the order given:
/// `raster_common.wgsli` (records, projection, footprints) for every one, and
/// `raster_footprint_grad.wgsli` for those that differentiate the footprints.
macro_rules! raster_shader {
    ($name:ident, $file:literal, [$($frag:literal),+], $doc:literal) => {
        #[doc = $doc]
        pub const $name: Shader = Shader {
            file: $file,
            source: concat!(
                $(include_str!(concat!("../wgsl/", $frag)),)+
                include_str!(concat!("../wgsl/", $file))
            ),
        };
    };
}

raster_shader!(
    RASTER_FORWARD,
    "raster_forward.wgsl",
    ["raster_common.wgsli"],
    "Forward Gaussian rasterizer: project and count tiles, emit entries into tile segments, gather the sorted entries' records, composite (by windows of entries)."
);

raster_shader!(
    RASTER_BACKWARD,
    "raster_backward.wgsl",
    ["raster_common.wgsli", "raster_footprint_grad.wgsli"],
    "Backward Gaussian rasterizer: per-tile partials, per-Gaussian reduction, projection chain rule."
);

raster_shader!(
    RASTER_JACOBIAN,
    "raster_jacobian.wgsl",
    ["raster_common.wgsli", "raster_footprint_grad.wgsli"],
    "Forward-mode per-pixel pose Jacobian of the render (Gauss–Newton tracking)."
);

shader!(
    RASTER_SORT,
    "raster_sort.wgsl",
    "Depth sort of every tile's entries: runs sorted by rank, then merge passes by binary search (bounded loops per invocation)."
);

/// Every shader of the project, in file-name order.
pub const ALL: &[Shader] = &[
    PREFIX_SUM,
    RASTER_BACKWARD,
    RASTER_FORWARD,
    RASTER_JACOBIAN,
    RASTER_SORT,
];

/// Workgroup size of the prefix-sum kernels (`WG` and `@workgroup_size` of `prefix_sum.wgsl`,
/// checked by `splat/tests/shader_constants.rs`).
pub const PREFIX_SUM_WORKGROUP: u32 = 256;
/// Elements scanned by one prefix-sum workgroup (each invocation scans two).
pub const PREFIX_SUM_BLOCK: u32 = 2 * PREFIX_SUM_WORKGROUP;

/// Looks a shader up by its file name.
pub fn by_file(file: &str) -> Option<Shader> {
    ALL.iter().copied().find(|s| s.file == file)
}

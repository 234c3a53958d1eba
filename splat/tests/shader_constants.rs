//! The host and the shaders agree: every constant, record layout and workgroup size that the
//! Rust side relies on is read from naga's reflection of the WGSL and compared with the host's
//! definition, so that changing one side alone fails here instead of corrupting a render.
//!
//! Covered: the rasterizer's constants (tile size, footprint constants, gradient and Jacobian
//! record lengths), the `#[repr(C)]` structs uploaded to the shaders (size, and every field's
//! name, offset and size against naga's layout of the WGSL struct), the element strides of the
//! buffers the host sizes, and the workgroup size of every entry point of every kernel (an entry
//! point this test does not know fails it).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use naga::{Expression, Literal, Module, TypeInner};
use splat::gpu::FieldLayout;
use splat::raster::footprint;
use splat::raster::gpu;

fn module(s: &shaders::Shader) -> Module {
    naga::front::wgsl::parse_str(s.source).unwrap_or_else(|e| panic!("{}: {e}", s.file))
}

/// The value of the module-scope constant `name`, as f64.
fn constant(m: &Module, file: &str, name: &str) -> f64 {
    let c = m
        .constants
        .iter()
        .find(|(_, c)| c.name.as_deref() == Some(name))
        .unwrap_or_else(|| panic!("{file}: no constant {name}"))
        .1;
    match m.global_expressions[c.init] {
        Expression::Literal(Literal::U32(v)) => f64::from(v),
        Expression::Literal(Literal::I32(v)) => f64::from(v),
        Expression::Literal(Literal::F32(v)) => f64::from(v),
        Expression::Literal(Literal::AbstractInt(v)) => v as f64,
        Expression::Literal(Literal::AbstractFloat(v)) => v,
        ref e => panic!("{file}: {name} is not a literal: {e:?}"),
    }
}

/// The byte size and the members (name, offset, size) of the struct `name`.
fn struct_layout(m: &Module, file: &str, name: &str) -> (u32, Vec<(String, u32, u32)>) {
    let (members, span) = m
        .types
        .iter()
        .find_map(|(_, t)| match (&t.name, &t.inner) {
            (Some(n), TypeInner::Struct { members, span }) if n == name => Some((members, *span)),
            _ => None,
        })
        .unwrap_or_else(|| panic!("{file}: no struct {name}"));
    let fields = members
        .iter()
        .map(|f| {
            (
                f.name.clone().unwrap_or_default(),
                f.offset,
                m.types[f.ty].inner.size(m.to_ctx()),
            )
        })
        .collect();
    (span, fields)
}

/// The byte size of the struct `name`.
fn struct_size(m: &Module, file: &str, name: &str) -> u32 {
    struct_layout(m, file, name).0
}

/// The host record (`size` bytes, `fields`) has the layout of the WGSL struct `name`: the same
/// size and the same fields, in order, at the same offsets with the same sizes.
fn assert_layout(m: &Module, file: &str, name: &str, size: usize, fields: &[FieldLayout]) {
    let (span, wgsl) = struct_layout(m, file, name);
    assert_eq!(span as usize, size, "{file}: size of {name}");
    let host: Vec<(String, u32, u32)> = fields
        .iter()
        .map(|f| (f.name.to_string(), f.offset as u32, f.size as u32))
        .collect();
    assert_eq!(
        host, wgsl,
        "{file}: fields (name, offset, size) of {name}, host then WGSL"
    );
}

/// The element stride of the module-scope array variable `name`.
fn array_stride(m: &Module, file: &str, name: &str) -> u32 {
    let v = m
        .global_variables
        .iter()
        .find(|(_, v)| v.name.as_deref() == Some(name))
        .unwrap_or_else(|| panic!("{file}: no variable {name}"))
        .1;
    match m.types[v.ty].inner {
        TypeInner::Array { stride, .. } => stride,
        ref t => panic!("{file}: {name} is not an array: {t:?}"),
    }
}

fn workgroup(m: &Module, file: &str, entry: &str) -> [u32; 3] {
    m.entry_points
        .iter()
        .find(|e| e.name == entry)
        .unwrap_or_else(|| panic!("{file}: no entry point {entry}"))
        .workgroup_size
}

const RASTER: [shaders::Shader; 3] = [
    shaders::RASTER_FORWARD,
    shaders::RASTER_BACKWARD,
    shaders::RASTER_JACOBIAN,
];

#[test]
fn rasterizer_constants_match_the_host() {
    for s in RASTER {
        let m = module(&s);
        let f = s.file;
        assert_eq!(constant(&m, f, "TILE"), f64::from(gpu::TILE), "{f}: TILE");
        let f32_eq = |name: &str, host: f64| {
            let v = constant(&m, f, name);
            assert_eq!(v as f32, host as f32, "{f}: {name} = {v}, host {host}");
        };
        f32_eq("POINT_DILATION", footprint::POINT_DILATION);
        f32_eq("MIP_FILTER", footprint::MIP_FILTER);
        f32_eq("BOX_VARIANCE", footprint::BOX_VARIANCE);
        f32_eq("EAA_WIDE2", footprint::EAA_WIDE * footprint::EAA_WIDE);
        f32_eq("EAA_MIN_H2", footprint::EAA_MIN_H * footprint::EAA_MIN_H);
        f32_eq("SH_C0", splat::gaussians::SH_C0);
        // The host specialises the per-pixel pipelines through this override.
        assert!(
            m.overrides
                .iter()
                .any(|(_, o)| o.name.as_deref() == Some("AA_MODE")),
            "{f}: override AA_MODE"
        );
        assert_eq!(
            constant(&m, f, "RECORD_VEC4S") * 16.0,
            gpu::RECORD_BYTES as f64,
            "{f}: entry records"
        );
        assert_eq!(
            constant(&m, f, "TEX_WIDTH"),
            f64::from(gpu::TEX_WIDTH),
            "{f}: row texture width"
        );
        assert_eq!(
            u64::from(struct_size(&m, f, "Window")),
            gpu::WINDOW_BYTES,
            "{f}: Window"
        );
    }
    let bwd = module(&shaders::RASTER_BACKWARD);
    let f = "raster_backward.wgsl";
    assert_eq!(constant(&bwd, f, "NV"), gpu::GRAD2D_FLOATS as f64, "NV");
    // The backward windows hold whole chunks.
    assert_eq!(
        f64::from(gpu::BACKWARD_WINDOW) % constant(&bwd, f, "CHUNK"),
        0.0,
        "BACKWARD_WINDOW in chunks"
    );
    assert_eq!(constant(&bwd, f, "NOUT"), gpu::GRAD_FLOATS as f64, "NOUT");
    let jac = module(&shaders::RASTER_JACOBIAN);
    let f = "raster_jacobian.wgsl";
    assert_eq!(
        constant(&jac, f, "PJ_ROWS"),
        gpu::POSE_JACOBIAN_ROWS as f64,
        "PJ_ROWS"
    );
    assert_eq!(
        constant(&jac, f, "OUT_ROWS"),
        gpu::PIXEL_JACOBIAN_ROWS as f64,
        "OUT_ROWS"
    );
    let sort = module(&shaders::RASTER_SORT);
    let f = "raster_sort.wgsl";
    assert_eq!(constant(&sort, f, "RUN"), f64::from(gpu::SORT_RUN), "RUN");
    assert_eq!(
        u64::from(struct_size(&sort, f, "SortPass")),
        gpu::SORT_PASS_BYTES,
        "SortPass"
    );
}

#[test]
fn uploaded_records_have_the_shaders_layout() {
    for s in RASTER {
        let m = module(&s);
        let f = s.file;
        assert_layout(&m, f, "Camera", gpu::CAMERA_BYTES, &gpu::camera_layout());
        assert_layout(
            &m,
            f,
            "Gaussian",
            gpu::GAUSSIAN_BYTES,
            &gpu::gaussian_layout(),
        );
        assert_eq!(
            u64::from(struct_size(&m, f, "Projected")),
            gpu::PROJECTED_BYTES,
            "{f}: Projected"
        );
    }
    let m = module(&shaders::PREFIX_SUM);
    let (size, fields) = splat::gpu::prefix_sum_params_layout();
    assert_layout(&m, "prefix_sum.wgsl", "Params", size, &fields);
}

#[test]
fn host_sized_buffers_have_the_shaders_strides() {
    let stride =
        |s: &shaders::Shader, name: &str| u64::from(array_stride(&module(s), s.file, name));
    for s in [shaders::RASTER_FORWARD, shaders::RASTER_BACKWARD] {
        assert_eq!(
            stride(&s, "entries"),
            gpu::ENTRY_BYTES,
            "{}: entries",
            s.file
        );
    }
    for s in RASTER {
        assert_eq!(
            stride(&s, "projected"),
            gpu::PROJECTED_BYTES,
            "{}: projected",
            s.file
        );
        assert_eq!(
            stride(&s, "gaussians"),
            gpu::GAUSSIAN_BYTES as u64,
            "{}: gaussians",
            s.file
        );
    }
    let fwd = shaders::RASTER_FORWARD;
    // Written as a buffer of vec4 rows, copied into the records texture the others read.
    assert_eq!(stride(&fwd, "records"), 16, "records (vec4)");
    let sort = shaders::RASTER_SORT;
    assert_eq!(stride(&sort, "src"), gpu::ENTRY_BYTES, "sort src");
    assert_eq!(stride(&sort, "dst"), gpu::ENTRY_BYTES, "sort dst");
    assert_eq!(stride(&fwd, "out_rgba"), gpu::PIXEL_BYTES, "out_rgba");
    assert_eq!(stride(&fwd, "out_aux"), gpu::PIXEL_BYTES, "out_aux");
    let bwd = shaders::RASTER_BACKWARD;
    assert_eq!(stride(&bwd, "aux"), gpu::PIXEL_BYTES, "aux");
    assert_eq!(stride(&bwd, "upstream"), 16, "upstream (rgb, depth)");
    for name in ["partials", "grads2d", "grads_out", "upstream_alpha"] {
        assert_eq!(stride(&bwd, name), 4, "{name} (f32)");
    }
    let jac = shaders::RASTER_JACOBIAN;
    assert_eq!(stride(&jac, "pose_jac"), 16, "pose_jac (vec4 rows)");
    assert_eq!(stride(&jac, "out_jac"), 16, "out_jac (vec4 rows)");
}

#[test]
fn every_entry_point_has_the_hosts_workgroup_size() {
    let one_d = [gpu::GROUP_1D, 1, 1];
    let tile = [gpu::TILE, gpu::TILE, 1];
    let scan = [shaders::PREFIX_SUM_WORKGROUP, 1, 1];
    // (file, entry point, workgroup size; None: checked below).
    let expected: &[(&str, &str, Option<[u32; 3]>)] = &[
        ("prefix_sum.wgsl", "scan_blocks", Some(scan)),
        ("prefix_sum.wgsl", "add_offsets", Some(scan)),
        ("raster_forward.wgsl", "project", Some(one_d)),
        ("raster_forward.wgsl", "emit", Some(one_d)),
        ("raster_sort.wgsl", "sort_runs", Some(one_d)),
        ("raster_sort.wgsl", "merge_pass", Some(one_d)),
        ("raster_forward.wgsl", "gather_records", Some(one_d)),
        ("raster_forward.wgsl", "rasterize", Some(tile)),
        ("raster_forward.wgsl", "rasterize_naive", Some(tile)),
        ("raster_backward.wgsl", "backward_tiles", None),
        ("raster_backward.wgsl", "reduce_entries", Some(one_d)),
        ("raster_backward.wgsl", "project_backward", Some(one_d)),
        ("raster_jacobian.wgsl", "project_pose_jacobian", Some(one_d)),
        (
            "raster_jacobian.wgsl",
            "rasterize_pose_jacobian",
            Some(tile),
        ),
    ];
    for s in shaders::ALL {
        let m = module(s);
        for e in &m.entry_points {
            let known = expected
                .iter()
                .find(|(f, name, _)| *f == s.file && *name == e.name)
                .unwrap_or_else(|| panic!("{}: entry point {} is not checked", s.file, e.name));
            if let Some(size) = known.2 {
                assert_eq!(e.workgroup_size, size, "{}: {}", s.file, e.name);
            }
        }
    }
    for (f, name, _) in expected {
        let s = shaders::by_file(f).unwrap();
        workgroup(&module(&s), f, name);
    }
    // One workgroup per tile, each of its LANES invocations a PIX-pixel block of it.
    let bwd = module(&shaders::RASTER_BACKWARD);
    let f = "raster_backward.wgsl";
    let w = workgroup(&bwd, f, "backward_tiles");
    assert_eq!(
        f64::from(w[0] * w[1] * w[2]),
        constant(&bwd, f, "LANES"),
        "backward_tiles has LANES invocations"
    );
    assert_eq!(
        f64::from(w[0] * w[1] * w[2]) * constant(&bwd, f, "PIX"),
        f64::from(gpu::TILE * gpu::TILE),
        "backward_tiles covers a tile"
    );
}

#[test]
fn prefix_sum_sizes_match_the_host() {
    let m = module(&shaders::PREFIX_SUM);
    let f = "prefix_sum.wgsl";
    assert_eq!(
        constant(&m, f, "WG"),
        f64::from(shaders::PREFIX_SUM_WORKGROUP)
    );
    assert_eq!(
        constant(&m, f, "BLOCK"),
        f64::from(shaders::PREFIX_SUM_BLOCK)
    );
    assert_eq!(array_stride(&m, f, "data"), 4, "data (u32)");
    assert_eq!(array_stride(&m, f, "sums"), 4, "sums (u32)");
}

#[test]
fn a_changed_constant_is_caught() {
    // The reflection sees an edit: TILE = 16 in a copy of the forward kernel.
    let src = shaders::RASTER_FORWARD.source.replacen(
        "const TILE: u32 = 8u;",
        "const TILE: u32 = 16u;",
        1,
    );
    let m = naga::front::wgsl::parse_str(&src).unwrap();
    assert_eq!(constant(&m, "edited", "TILE"), 16.0);
    assert_ne!(constant(&m, "edited", "TILE"), f64::from(gpu::TILE));
}

#[test]
fn a_moved_field_is_caught() {
    // The layout check sees an edit that keeps the struct's size and every offset: the first
    // two Camera rows swapped in a copy of the forward kernel.
    let original = shaders::RASTER_FORWARD.source;
    let src = original.replacen(
        "    r0: vec4<f32>,\n    r1: vec4<f32>,\n",
        "    r1: vec4<f32>,\n    r0: vec4<f32>,\n",
        1,
    );
    assert_ne!(src, original, "the edit applies");
    let m = naga::front::wgsl::parse_str(&src).unwrap();
    let (span, wgsl) = struct_layout(&m, "edited", "Camera");
    assert_eq!(span as usize, gpu::CAMERA_BYTES);
    let host: Vec<(String, u32, u32)> = gpu::camera_layout()
        .iter()
        .map(|f| (f.name.to_string(), f.offset as u32, f.size as u32))
        .collect();
    assert_ne!(host, wgsl);
}

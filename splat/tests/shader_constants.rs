//! The host and the shaders agree: every constant, record size and workgroup size that the
//! Rust side relies on is read from naga's reflection of the WGSL and compared with the host's
//! definition, so that changing one side alone fails here instead of corrupting a render.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use naga::{Expression, Literal, Module, TypeInner};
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

/// The byte size of the struct `name`.
fn struct_size(m: &Module, file: &str, name: &str) -> u32 {
    m.types
        .iter()
        .find_map(|(_, t)| match (&t.name, &t.inner) {
            (Some(n), TypeInner::Struct { span, .. }) if n == name => Some(*span),
            _ => None,
        })
        .unwrap_or_else(|| panic!("{file}: no struct {name}"))
}

fn workgroup(m: &Module, file: &str, entry: &str) -> [u32; 3] {
    m.entry_points
        .iter()
        .find(|e| e.name == entry)
        .unwrap_or_else(|| panic!("{file}: no entry point {entry}"))
        .workgroup_size
}

#[test]
fn rasterizer_constants_and_records_match_the_host() {
    for s in [
        shaders::RASTER_FORWARD,
        shaders::RASTER_BACKWARD,
        shaders::RASTER_JACOBIAN,
    ] {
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
        assert_eq!(
            struct_size(&m, f, "Camera") as usize,
            gpu::CAMERA_BYTES,
            "{f}: Camera"
        );
        assert_eq!(
            struct_size(&m, f, "Gaussian") as usize,
            gpu::GAUSSIAN_BYTES,
            "{f}: Gaussian"
        );
        assert_eq!(
            u64::from(struct_size(&m, f, "Projected")),
            gpu::PROJECTED_BYTES,
            "{f}: Projected"
        );
        assert_eq!(
            constant(&m, f, "RECORD_VEC4S") * 16.0,
            gpu::RECORD_BYTES as f64,
            "{f}: entry records"
        );
    }
    let one_d = [gpu::GROUP_1D, 1, 1];
    let tile = [gpu::TILE, gpu::TILE, 1];
    let fwd = module(&shaders::RASTER_FORWARD);
    for e in ["project", "emit", "tile_sort", "gather_records"] {
        assert_eq!(workgroup(&fwd, "raster_forward.wgsl", e), one_d, "{e}");
    }
    assert_eq!(workgroup(&fwd, "raster_forward.wgsl", "rasterize"), tile);
    let jac = module(&shaders::RASTER_JACOBIAN);
    assert_eq!(
        workgroup(&jac, "raster_jacobian.wgsl", "project_pose_jacobian"),
        one_d
    );
    assert_eq!(
        workgroup(&jac, "raster_jacobian.wgsl", "rasterize_pose_jacobian"),
        tile
    );
    let bwd = module(&shaders::RASTER_BACKWARD);
    let f = "raster_backward.wgsl";
    for e in ["reduce_entries", "project_backward"] {
        assert_eq!(workgroup(&bwd, f, e), one_d, "{e}");
    }
    // One workgroup per tile, each invocation a PIX-pixel block of it.
    let w = workgroup(&bwd, f, "backward_tiles");
    assert_eq!(
        f64::from(w[0] * w[1] * w[2]) * constant(&bwd, f, "PIX"),
        f64::from(gpu::TILE * gpu::TILE),
        "backward_tiles covers a tile"
    );
    assert_eq!(constant(&bwd, f, "NV"), gpu::GRAD2D_FLOATS as f64, "NV");
    assert_eq!(constant(&bwd, f, "NOUT"), gpu::GRAD_FLOATS as f64, "NOUT");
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
    for e in ["scan_blocks", "add_offsets"] {
        assert_eq!(
            workgroup(&m, f, e),
            [shaders::PREFIX_SUM_WORKGROUP, 1, 1],
            "{e}"
        );
    }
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

//! Deep tiles: the GPU kernels against the CPU reference on tiles of tens of thousands of
//! entries, where llvmpipe's limit of 65 535 loop iterations per invocation (see `Window` in
//! raster_common.wgsli) cut the per-tile sort and the per-pixel loops short before they were
//! split into windows: faint Gaussians that never saturate a pixel, so every entry of the
//! tile is composited, at every anti-aliasing mode and depth rule.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use nalgebra::Point3;
use splat::gaussians::Gaussians;
use splat::gpu::GpuContext;
use splat::raster::gpu::{
    BACKWARD_WINDOW, FORWARD_WINDOW, ForwardState, GpuRasterizer, JACOBIAN_WINDOW,
};
use splat::raster::{AntiAliasing, Camera, RasterParams, cpu};
use splat::rng::Lcg as Rng;

mod common;
use common::{context, max_diff, rel};

/// The test camera, 8 px focal length (wide: many Gaussians per tile).
fn camera(w: u32, h: u32) -> Camera {
    common::camera(w, h, 8.0)
}

/// `n` Gaussians over a 16 × 8 image (two tiles), `sizes` pixels across (standard deviation at
/// their depth) and with opacity logits in `logits`.
fn scene(
    n: usize,
    cam: &Camera,
    sizes: (f64, f64),
    logits: (f64, f64),
    rng: &mut Rng,
) -> Gaussians {
    let c2w = cam.world_to_camera.inverse();
    let mut g = Gaussians::default();
    for _ in 0..n {
        let z = rng.range(1.0, 6.0);
        let u = rng.range(0.0, f64::from(cam.width));
        let v = rng.range(0.0, f64::from(cam.height));
        let pw = c2w * Point3::from(cam.unproject(u, v, z));
        let s = rng.range(sizes.0, sizes.1) * z / cam.fx;
        g.push(
            [pw.x as f32, pw.y as f32, pw.z as f32],
            [
                (s * rng.range(0.8, 1.2)).ln() as f32,
                s.ln() as f32,
                (0.5 * s).ln() as f32,
            ],
            [
                1.0,
                rng.range(-0.3, 0.3) as f32,
                rng.range(-0.3, 0.3) as f32,
                0.0,
            ],
            rng.range(logits.0, logits.1) as f32,
            [
                rng.uniform() as f32 * 3.0,
                rng.uniform() as f32 * 3.0,
                rng.uniform() as f32 * 3.0,
            ],
        );
    }
    g
}

/// `n` faint Gaussians from a fifth of a pixel to two pixels across (both of EAA's paths), each
/// reaching most pixels: no pixel saturates, every entry is composited.
fn deep_scene(n: usize, cam: &Camera, rng: &mut Rng) -> Gaussians {
    scene(n, cam, (0.2, 2.0), (-9.0, -7.0), rng)
}

/// Every tile's segment of the sorted entries is in (depth, emit position) order, and the emit
/// positions are a permutation of 0..k (nothing lost or doubled by the sort's passes).
fn assert_sorted(entries: &[[u32; 4]], k: u32, what: &str) {
    assert_eq!(entries.len(), k as usize, "{what}: entries");
    for (i, pair) in entries.windows(2).enumerate() {
        let (a, b) = (pair[0], pair[1]);
        assert!(a[0] <= b[0], "{what}: tiles out of order at {i}");
        if a[0] == b[0] {
            assert!(
                (a[1], a[2]) < (b[1], b[2]),
                "{what}: entry {i} of tile {} out of depth order",
                a[0]
            );
        }
    }
    let mut seen = vec![false; k as usize];
    for e in entries {
        assert!(
            !std::mem::replace(&mut seen[e[2] as usize], true),
            "{what}: emit position {} twice",
            e[2]
        );
    }
}

/// The backward pass (random upstream gradients from `seed`) and the pose Jacobian of
/// `state`'s forward pass against the CPU reference: relative errors of the opacity and SH
/// gradients, of the mean gradients and of every Jacobian row under `tol`.
#[allow(clippy::too_many_arguments)]
fn assert_gradients(
    ctx: &GpuContext,
    r: &GpuRasterizer,
    g: &Gaussians,
    cam: &Camera,
    p: &RasterParams,
    state: &ForwardState,
    seed: u64,
    tol: (f64, f64, f64),
    what: &str,
) {
    let np = (cam.width * cam.height) as usize;
    let mut rng = Rng::new(seed);
    let mut unit = || rng.range(-1.0, 1.0) as f32;
    let d_rgb: Vec<[f32; 3]> = (0..np).map(|_| [unit(), unit(), unit()]).collect();
    let d_depth: Vec<f32> = (0..np).map(|_| 0.2 * unit()).collect();
    let d_alpha: Vec<f32> = (0..np).map(|_| unit()).collect();
    let cb = cpu::backward(g, cam, p, &d_rgb, &d_depth, &d_alpha).unwrap();
    let ob = r.backward(ctx, state, &d_rgb, &d_depth, &d_alpha).unwrap();
    let e_op = rel(&ob.opacity_logits, &cb.opacity_logits);
    let e_sh = rel(&ob.sh, &cb.sh);
    let e_mean = rel(ob.means.as_flattened(), cb.means.as_flattened());
    assert!(
        e_op < tol.0 && e_sh < tol.0 && e_mean < tol.1,
        "{what}: backward rel. error opacity {e_op:.2e} sh {e_sh:.2e} means {e_mean:.2e}"
    );
    let (_, cj) = cpu::pose_jacobian(g, cam, p).unwrap();
    let oj = r.pose_jacobian(ctx, state).unwrap();
    for row in 0..5 {
        let a: Vec<f64> = oj.iter().flat_map(|j| j[row].map(f64::from)).collect();
        let b: Vec<f64> = cj.iter().flat_map(|j| j[row]).collect();
        let e = rel(&a, &b);
        assert!(
            e < tol.2,
            "{what}: pose Jacobian row {row} rel. error {e:.2e}"
        );
    }
}

/// Forward, backward and pose Jacobian of `n` Gaussians on two tiles against the CPU.
fn check(n: usize, aa: AntiAliasing, planar_depth: bool) {
    let ctx = context();
    let r = GpuRasterizer::new(ctx);
    let cam = camera(16, 8);
    let g = deep_scene(n, &cam, &mut Rng::new(n as u64));
    let p = RasterParams {
        aa,
        alpha_min: 1e-7,
        t_min: 0.0,
        planar_depth,
        ..Default::default()
    };
    let what = format!("{n} Gaussians, {aa:?}, planar depth {planar_depth}");

    let (o, tm, state) = r.forward(ctx, &g, &cam, &p, false).unwrap();
    assert_sorted(&state.sorted_entries(ctx).unwrap(), tm.entries, &what);
    // Deep enough that every per-pixel kernel runs several windows.
    assert!(
        tm.longest_tile > 2 * FORWARD_WINDOW.max(JACOBIAN_WINDOW).max(BACKWARD_WINDOW),
        "{what}: longest tile {}",
        tm.longest_tile
    );
    assert_eq!(tm.raster_windows, tm.longest_tile.div_ceil(FORWARD_WINDOW));
    let c = cpu::render(&g, &cam, &p).unwrap();
    let mean_alpha = c.alpha.iter().sum::<f32>() / c.alpha.len() as f32;
    assert!(
        mean_alpha > 0.3 && mean_alpha < 0.95,
        "{what}: mean α {mean_alpha} (not saturated)"
    );
    let d_rgb = max_diff(o.rgb.as_flattened(), c.rgb.as_flattened());
    let d_alpha = max_diff(&o.alpha, &c.alpha);
    let d_depth = max_diff(&o.depth, &c.depth);
    assert!(
        d_rgb < 3e-4 && d_alpha < 3e-4 && d_depth < 1e-3,
        "{what}: forward |Δ| rgb {d_rgb:.2e} α {d_alpha:.2e} depth {d_depth:.2e}"
    );

    assert_gradients(ctx, &r, &g, &cam, &p, &state, 7, (3e-3, 1e-2, 2e-3), &what);
}

/// Denser Gaussians, every one over the whole image, with the default stop at saturation: every
/// pixel stops after the first window (FORWARD_WINDOW entries) and before the middle of its
/// tile, so the stopped pixels are carried through the later windows, in every kernel; the order
/// of the entries shows in every pixel.
#[test]
fn saturating_deep_tiles_match_the_cpu() {
    let ctx = context();
    let r = GpuRasterizer::new(ctx);
    let cam = camera(16, 8);
    let n = 12_000;
    let g = scene(n, &cam, (8.0, 12.0), (-5.7, -5.2), &mut Rng::new(5));
    // Faint entries kept (alpha_min), the default stop at saturation.
    let p = RasterParams {
        aa: AntiAliasing::Eaa,
        alpha_min: 1e-7,
        ..Default::default()
    };
    assert!(p.t_min > 0.0);
    // The nearest FORWARD_WINDOW Gaussians leave every pixel above the stop; the nearest half
    // take every pixel below it.
    let nearest = |m: usize| {
        let mut idx: Vec<usize> = (0..n).collect();
        let depth = |i: usize| (cam.world_to_camera * Point3::from(g.means[i].map(f64::from))).z;
        idx.sort_by(|&a, &b| depth(a).total_cmp(&depth(b)));
        let mut keep = vec![false; n];
        for &i in &idx[..m] {
            keep[i] = true;
        }
        g.select(&keep)
    };
    let open = RasterParams { t_min: 0.0, ..p };
    let first = cpu::render(&nearest(FORWARD_WINDOW as usize), &cam, &open).unwrap();
    let t_first = first
        .alpha
        .iter()
        .map(|a| 1.0 - f64::from(*a))
        .fold(1.0, f64::min);
    assert!(
        t_first > 2.0 * p.t_min,
        "a pixel stops in the first window: T {t_first:.2e}"
    );
    let half = cpu::render(&nearest(n / 2), &cam, &open).unwrap();
    let t_half = half
        .alpha
        .iter()
        .map(|a| 1.0 - f64::from(*a))
        .fold(0.0, f64::max);
    assert!(
        t_half < 0.5 * p.t_min,
        "a pixel does not stop in the first half: T {t_half:.2e}"
    );

    let (o, tm, state) = r.forward(ctx, &g, &cam, &p, false).unwrap();
    assert!(tm.raster_windows >= 5, "{} windows", tm.raster_windows);
    assert_sorted(
        &state.sorted_entries(ctx).unwrap(),
        tm.entries,
        "saturating",
    );
    let c = cpu::render(&g, &cam, &p).unwrap();
    let d = max_diff(o.rgb.as_flattened(), c.rgb.as_flattened());
    let dd = max_diff(&o.depth, &c.depth);
    assert!(
        d < 1e-4 && dd < 1e-4,
        "forward max |Δrgb| {d:.2e} |Δdepth| {dd:.2e}"
    );

    assert_gradients(
        ctx,
        &r,
        &g,
        &cam,
        &p,
        &state,
        11,
        (1e-3, 3e-3, 1e-3),
        "saturating",
    );
}

#[test]
fn deep_tiles_eaa_match_the_cpu() {
    check(40_000, AntiAliasing::Eaa, false);
}

#[test]
fn deep_tiles_eaa_planar_match_the_cpu() {
    check(70_000, AntiAliasing::Eaa, true);
}

#[test]
fn deep_tiles_point_and_mip_match_the_cpu() {
    check(70_000, AntiAliasing::Point, false);
    check(70_000, AntiAliasing::Mip, true);
}

/// A Gaussian over every tile of a 2560 × 1440 image (57 600 tiles: `project`, `emit` and
/// `reduce_entries` loop over all of them in one invocation) renders and differentiates as on
/// the CPU; a 3840 × 2160 image, past what those loops can take on lavapipe, is refused with an
/// error naming the way out.
#[test]
fn wide_gaussians_on_large_images() {
    let ctx = context();
    let r = GpuRasterizer::new(ctx);
    let mut cam = camera(2560, 1440);
    cam.fx = 1200.0;
    cam.fy = 1200.0;
    let c2w = cam.world_to_camera.inverse();
    let mut g = Gaussians::default();
    for (u, v, z, s, logit) in [
        (1280.0, 720.0, 4.0, 3.0, -1.0),
        (400.0, 300.0, 2.0, 0.01, 1.0),
        (2000.0, 1000.0, 3.0, 0.02, 0.5),
    ] {
        let pw = c2w * Point3::from(cam.unproject(u, v, z));
        let ls = (s as f32).ln();
        g.push(
            [pw.x as f32, pw.y as f32, pw.z as f32],
            [ls, ls * 1.1, ls],
            [1.0, 0.1, -0.2, 0.05],
            logit,
            [0.8, -0.4, 0.3],
        );
    }
    let p = RasterParams {
        aa: AntiAliasing::Eaa,
        ..Default::default()
    };
    let (o, tm, state) = r.forward(ctx, &g, &cam, &p, false).unwrap();
    assert!(
        tm.entries > 57_000,
        "the wide Gaussian covers {} tiles",
        tm.entries
    );
    let c = cpu::render(&g, &cam, &p).unwrap();
    let d = max_diff(o.rgb.as_flattened(), c.rgb.as_flattened());
    assert!(d < 1e-4, "forward max |Δrgb| {d:.2e}");
    let np = (cam.width * cam.height) as usize;
    let d_rgb = vec![[1.0f32, -0.5, 0.25]; np];
    let d_depth = vec![0.1f32; np];
    let d_alpha = vec![-0.2f32; np];
    let cb = cpu::backward(&g, &cam, &p, &d_rgb, &d_depth, &d_alpha).unwrap();
    let ob = r.backward(ctx, &state, &d_rgb, &d_depth, &d_alpha).unwrap();
    let e = rel(&ob.opacity_logits, &cb.opacity_logits);
    let e_sh = rel(&ob.sh, &cb.sh);
    assert!(
        e < 1e-3 && e_sh < 1e-3,
        "backward rel. error opacity {e:.2e} sh {e_sh:.2e}"
    );

    let big = camera(3840, 2160);
    let err = r.render(ctx, &g, &big, &p).unwrap_err().to_string();
    assert!(
        err.contains("3840x2160") && err.contains("--renderer cpu"),
        "{err}"
    );
}

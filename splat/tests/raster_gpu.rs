//! The WGSL forward rasterizer on lavapipe against the f64 CPU reference: colour, α-weighted
//! depth and α agree to 1e-4 (max abs) in all three anti-aliasing modes on a 10k-Gaussian scene
//! with sub-pixel, 20:1 and off-screen Gaussians; empty scenes and 1×1 images work.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use nalgebra::{Point3, UnitQuaternion};
use splat::gaussians::Gaussians;
use splat::raster::gpu::GpuRasterizer;
use splat::raster::{AntiAliasing, Camera, RasterParams, cpu};

use splat::rng::Lcg as Rng;

mod common;
use common::{context, max_diff, rel};

/// The test camera, its focal length 0.9 × the width.
fn camera(w: u32, h: u32) -> Camera {
    common::camera(w, h, 0.9 * f64::from(w))
}

fn scene(n: usize, cam: &Camera, rng: &mut Rng) -> Gaussians {
    let c2w = cam.world_to_camera.inverse();
    let mut g = Gaussians::default();
    for i in 0..n {
        let z = rng.range(1.0, 6.0);
        let u = rng.range(-10.0, f64::from(cam.width) + 10.0);
        let v = rng.range(-10.0, f64::from(cam.height) + 10.0);
        let pc = cam.unproject(u, v, z);
        let pw = c2w * Point3::from(pc);
        let base = [0.002, 0.01, 0.03][i % 3] * z;
        let aniso = if i % 7 == 0 {
            20.0
        } else {
            rng.range(1.0, 3.0)
        };
        let ls = [
            (base * aniso).ln(),
            (base * rng.range(0.7, 1.3)).ln(),
            (base * 0.5).ln(),
        ];
        let q = [
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
        ];
        g.push(
            [pw.x as f32, pw.y as f32, pw.z as f32],
            ls.map(|x| x as f32),
            q.map(|x| x as f32),
            rng.range(-2.0, 3.0) as f32,
            [
                rng.uniform() as f32,
                rng.uniform() as f32,
                rng.uniform() as f32,
            ],
        );
    }
    g
}

/// Every anti-aliasing mode with centre depths, and EAA (the default) with planar depths
/// ([`RasterParams::planar_depth`]).
fn modes() -> [(AntiAliasing, bool); 4] {
    [
        (AntiAliasing::Point, false),
        (AntiAliasing::Mip, false),
        (AntiAliasing::Eaa, false),
        (AntiAliasing::Eaa, true),
    ]
}

/// Largest |difference| of two renders: (rgb, depth, alpha).
fn image_diffs(
    a: &splat::raster::RenderOutput,
    b: &splat::raster::RenderOutput,
) -> (f32, f32, f32) {
    let rgb =
        |r: &splat::raster::RenderOutput| r.rgb.iter().flatten().copied().collect::<Vec<f32>>();
    (
        max_diff(&rgb(a), &rgb(b)),
        max_diff(&a.depth, &b.depth),
        max_diff(&a.alpha, &b.alpha),
    )
}

#[test]
fn gpu_forward_matches_the_cpu_reference_in_every_mode() {
    let ctx = context();
    let r = GpuRasterizer::new(ctx);
    let cam = camera(96, 64);
    let g = scene(10_000, &cam, &mut Rng::new(3));
    for (aa, planar) in modes() {
        let p = RasterParams {
            aa,
            planar_depth: planar,
            ..Default::default()
        };
        let c = cpu::render(&g, &cam, &p).unwrap();
        // The first call per mode includes lavapipe's lazy shader compilation; time the second.
        let _ = r.render(ctx, &g, &cam, &p).unwrap();
        let t = std::time::Instant::now();
        let o = r.render(ctx, &g, &cam, &p).unwrap();
        let gpu_ms = t.elapsed().as_secs_f64() * 1e3;
        let (_, tm) = r.render_timed(ctx, &g, &cam, &p, true).unwrap();
        println!("{aa:?} planar {planar} stages: {tm:?}");
        let (dc, dd, da) = image_diffs(&c, &o);
        println!(
            "{aa:?} planar {planar}: max |diff| rgb {dc:.2e}, depth {dd:.2e}, alpha {da:.2e}; GPU {gpu_ms:.1} ms"
        );
        let mean_alpha: f32 = c.alpha.iter().sum::<f32>() / c.alpha.len() as f32;
        assert!(
            mean_alpha > 0.3,
            "the scene should cover the image: {mean_alpha}"
        );
        assert!(
            dc < 1e-4 && da < 1e-4,
            "{aa:?} planar {planar}: rgb {dc}, alpha {da}"
        );
        // Depth is α-weighted metres (up to 6): the same relative precision.
        assert!(dd < 6e-4, "{aa:?} planar {planar}: depth {dd}");
    }
}

#[test]
fn naive_baseline_kernel_matches_the_cpu_reference() {
    // The bench's yardstick (every pair evaluated, no culling, no stop at saturation) renders
    // the Point image of the f64 reference without the saturation stop; with the stop on, it
    // evaluates every pair the real kernel skips and so it stays the slower of the two loops.
    let ctx = context();
    let r = GpuRasterizer::new(ctx);
    let cam = camera(96, 64);
    let g = scene(10_000, &cam, &mut Rng::new(21));
    let p = RasterParams {
        aa: AntiAliasing::Point,
        t_min: 0.0,
        ..Default::default()
    };
    let c = cpu::render(&g, &cam, &p).unwrap();
    let (o, tm) = r.render_naive_baseline(ctx, &g, &cam, &p, true).unwrap();
    let (dc, dd, da) = image_diffs(&c, &o);
    println!("naive baseline: rgb {dc:.2e}, depth {dd:.2e}, alpha {da:.2e}; {tm:?}");
    assert!(tm.entries > 0 && tm.raster_ms > 0.0, "{tm:?}");
    assert!(dc < 1e-4 && da < 1e-4, "rgb {dc}, alpha {da}");
    assert!(dd < 6e-4, "depth {dd}");
}

#[test]
fn gpu_handles_empty_scenes_and_tiny_images() {
    let ctx = context();
    let r = GpuRasterizer::new(ctx);
    let cam = camera(1, 1);
    let out = r
        .render(ctx, &Gaussians::default(), &cam, &RasterParams::default())
        .unwrap();
    assert_eq!(out.rgb, vec![[0.0; 3]]);
    let mut g = scene(50, &camera(8, 8), &mut Rng::new(9));
    g.means[0] = [f32::NAN, 0.0, 0.0];
    g.rotations[1] = [0.0; 4];
    let out = r.render(ctx, &g, &cam, &RasterParams::default()).unwrap();
    assert_eq!(out.invalid, 2);
    assert!(
        out.rgb
            .iter()
            .flatten()
            .chain(&out.depth)
            .chain(&out.alpha)
            .all(|v| v.is_finite())
    );
}

#[test]
fn gpu_backward_matches_the_cpu_reference_in_every_mode() {
    let ctx = context();
    let r = GpuRasterizer::new(ctx);
    let cam = camera(96, 64);
    let g = scene(10_000, &cam, &mut Rng::new(5));
    let np = (cam.width * cam.height) as usize;
    let mut rng = Rng::new(77);
    let d_rgb: Vec<[f32; 3]> = (0..np)
        .map(|_| {
            [
                rng.range(-1.0, 1.0) as f32,
                rng.range(-1.0, 1.0) as f32,
                rng.range(-1.0, 1.0) as f32,
            ]
        })
        .collect();
    let d_depth: Vec<f32> = (0..np).map(|_| rng.range(-0.2, 0.2) as f32).collect();
    let d_alpha: Vec<f32> = (0..np).map(|_| rng.range(-1.0, 1.0) as f32).collect();
    for (aa, planar) in modes() {
        let p = RasterParams {
            aa,
            planar_depth: planar,
            ..Default::default()
        };
        let c = cpu::backward(&g, &cam, &p, &d_rgb, &d_depth, &d_alpha).unwrap();
        let (_, _, state) = r.forward(ctx, &g, &cam, &p, false).unwrap();
        let t = std::time::Instant::now();
        let o = r.backward(ctx, &state, &d_rgb, &d_depth, &d_alpha).unwrap();
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let flat3 = |v: &[[f64; 3]]| v.iter().flatten().copied().collect::<Vec<f64>>();
        let flat4 = |v: &[[f64; 4]]| v.iter().flatten().copied().collect::<Vec<f64>>();
        let groups = [
            ("means", rel(&flat3(&o.means), &flat3(&c.means))),
            (
                "log-scales",
                rel(&flat3(&o.log_scales), &flat3(&c.log_scales)),
            ),
            ("rotations", rel(&flat4(&o.rotations), &flat4(&c.rotations))),
            ("opacity", rel(&o.opacity_logits, &c.opacity_logits)),
            ("colour", rel(&o.sh, &c.sh)),
            ("pose", rel(&o.pose, &c.pose)),
        ];
        println!("{aa:?} planar {planar} backward (GPU {ms:.1} ms): {groups:?}");
        for (name, e) in groups {
            assert!(
                e < 1e-3,
                "{aa:?} planar {planar} {name}: relative error {e:.2e}"
            );
        }
    }
}

/// The WGSL forward-mode pose Jacobian against the f64 reference, per output channel (norm-wise
/// over all pixels and the six pose components), on the 10k scene in every mode.
#[test]
fn gpu_pose_jacobian_matches_the_cpu_reference_in_every_mode() {
    let ctx = context();
    let r = GpuRasterizer::new(ctx);
    let cam = camera(96, 64);
    let g = scene(10_000, &cam, &mut Rng::new(11));
    for (aa, planar) in modes() {
        let p = RasterParams {
            aa,
            planar_depth: planar,
            ..Default::default()
        };
        let (_, c) = cpu::pose_jacobian(&g, &cam, &p).unwrap();
        let (_, _, state) = r.forward(ctx, &g, &cam, &p, false).unwrap();
        let t = std::time::Instant::now();
        let o = r.pose_jacobian(ctx, &state).unwrap();
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let mut errs = vec![];
        for (row, name) in ["r", "g", "b", "depth", "alpha"].iter().enumerate() {
            let a: Vec<f64> = o.iter().flat_map(|j| j[row].map(f64::from)).collect();
            let b: Vec<f64> = c.iter().flat_map(|j| j[row]).collect();
            errs.push((*name, rel(&a, &b)));
        }
        println!("{aa:?} planar {planar} pose Jacobian (GPU {ms:.1} ms): {errs:?}");
        for (name, e) in errs {
            assert!(
                e < 1e-3,
                "{aa:?} planar {planar} {name}: relative error {e:.2e}"
            );
        }
    }
}

/// Planar depth on surfels: the 10k scene with every Gaussian flattened 300:1 along its third
/// axis, and opacities up to sigmoid(6) so that many contributions are clamped at α_max, with
/// depth alone upstream. The slope's derivatives go through P = A S⁻² Aᵀ, whose entries are
/// 10⁵ times those of the rest here; the GPU's f32 gradients and pose Jacobian must follow the
/// f64 reference as closely with planar depth as with centre depths on the same scene (whose
/// f32 error is itself 1e-3 to 5e-3 on these flat, saturated blobs).
#[test]
fn gpu_planar_depth_follows_the_reference_on_flat_gaussians() {
    let ctx = context();
    let r = GpuRasterizer::new(ctx);
    let cam = camera(96, 64);
    let mut g = scene(10_000, &cam, &mut Rng::new(13));
    for (i, ls) in g.log_scales.iter_mut().enumerate() {
        ls[2] = ls[1] - 300f32.ln();
        g.opacity_logits[i] = g.opacity_logits[i].abs() * 2.0;
    }
    let np = (cam.width * cam.height) as usize;
    let mut rng = Rng::new(79);
    let d_rgb: Vec<[f32; 3]> = vec![[0.0; 3]; np];
    let d_depth: Vec<f32> = (0..np).map(|_| rng.range(-1.0, 1.0) as f32).collect();
    let d_alpha: Vec<f32> = vec![0.0; np];
    let errors = |planar: bool| {
        let p = RasterParams {
            planar_depth: planar,
            ..Default::default()
        };
        let c = cpu::backward(&g, &cam, &p, &d_rgb, &d_depth, &d_alpha).unwrap();
        let (_, _, state) = r.forward(ctx, &g, &cam, &p, false).unwrap();
        let o = r.backward(ctx, &state, &d_rgb, &d_depth, &d_alpha).unwrap();
        let flat3 = |v: &[[f64; 3]]| v.iter().flatten().copied().collect::<Vec<f64>>();
        let flat4 = |v: &[[f64; 4]]| v.iter().flatten().copied().collect::<Vec<f64>>();
        let (_, cj) = cpu::pose_jacobian(&g, &cam, &p).unwrap();
        let oj = r.pose_jacobian(ctx, &state).unwrap();
        let a: Vec<f64> = oj.iter().flat_map(|j| j[3].map(f64::from)).collect();
        let b: Vec<f64> = cj.iter().flat_map(|j| j[3]).collect();
        [
            ("means", rel(&flat3(&o.means), &flat3(&c.means))),
            (
                "log-scales",
                rel(&flat3(&o.log_scales), &flat3(&c.log_scales)),
            ),
            ("rotations", rel(&flat4(&o.rotations), &flat4(&c.rotations))),
            ("pose", rel(&o.pose, &c.pose)),
            ("depth pose Jacobian", rel(&a, &b)),
        ]
    };
    let centre = errors(false);
    let planar = errors(true);
    println!("flat: centre depths {centre:?}\nflat: planar depths {planar:?}");
    for ((name, ec), (_, ep)) in centre.iter().zip(&planar) {
        assert!(
            *ep < 2.0 * ec + 1e-4 && *ep < 1e-2,
            "flat {name}: relative error {ep:.2e} with planar depth, {ec:.2e} without"
        );
    }
}

/// Sub-pixel and thin Gaussians whose whole mass lies in one pixel, with o · 2π√det Σ₂ (the
/// most EAA's footprint can give them) from a half to three times alpha_min: the per-entry
/// culling keeps every one the reference renders. (Its bound for EAA's thin regime was a
/// quarter of that mass: room0's detail Gaussians at ¼ scale were dropped.)
#[test]
fn gpu_keeps_sub_pixel_gaussians_near_alpha_min() {
    let ctx = context();
    let r = GpuRasterizer::new(ctx);
    let cam = camera(48, 40);
    let c2w = cam.world_to_camera.inverse();
    let p = RasterParams {
        aa: AntiAliasing::Eaa,
        ..Default::default()
    };
    let mut rng = Rng::new(3);
    let mut g = Gaussians::default();
    let mut masses = Vec::new();
    for j in 0..8 {
        for i in 0..9 {
            let z = rng.range(1.0, 4.0);
            // Inside the pixel (5i + 3, 5j + 2), away from its edges.
            let (u, v) = (
                f64::from(5 * i + 3) + rng.range(-0.2, 0.2),
                f64::from(5 * j + 2) + rng.range(-0.2, 0.2),
            );
            let pw = c2w * Point3::from(cam.unproject(u, v, z));
            // Standard deviations in pixels: up to a tenth of a pixel, some flat.
            let s = [
                rng.range(0.03, 0.1),
                rng.range(0.005, 0.1),
                rng.range(0.005, 0.05),
            ];
            let q = UnitQuaternion::from_euler_angles(
                rng.range(-0.3, 0.3),
                rng.range(-0.3, 0.3),
                rng.range(-3.1, 3.1),
            );
            // The projected covariance is about that of the two larger in-plane axes: pick the
            // opacity from the target mass with the camera-plane extents.
            let mass_rel = rng.range(0.5, 3.0);
            let approx = 2.0 * std::f64::consts::PI * s[0] * s[1];
            let opacity = (mass_rel * p.alpha_min / approx).min(0.99);
            masses.push(opacity * approx / p.alpha_min);
            let c = q.coords;
            g.push(
                [pw.x as f32, pw.y as f32, pw.z as f32],
                s.map(|x| (x * z / cam.fx).ln() as f32),
                [c.w as f32, c.x as f32, c.y as f32, c.z as f32],
                (opacity / (1.0 - opacity)).ln() as f32,
                [0.9, 0.6, 0.3],
            );
        }
    }
    let cpu = cpu::render(&g, &cam, &p).unwrap();
    let gpu = r.render(ctx, &g, &cam, &p).unwrap();
    let kept = cpu.alpha.iter().filter(|a| **a > 0.0).count();
    assert!(kept > 20, "the reference renders {kept} of them");
    let (d_rgb, d_depth, d_alpha) = image_diffs(&gpu, &cpu);
    assert!(
        d_rgb < 1e-5 && d_depth < 1e-5 && d_alpha < 1e-5,
        "max |Δ| rgb {d_rgb:.2e} depth {d_depth:.2e} α {d_alpha:.2e} (masses {:.2}–{:.2} × alpha_min)",
        masses.iter().copied().fold(f64::INFINITY, f64::min),
        masses.iter().copied().fold(0.0, f64::max)
    );
}

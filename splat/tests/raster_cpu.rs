//! The f64 CPU reference rasterizer against central finite differences, for every parameter
//! group and the camera pose, in all three anti-aliasing modes, on small random scenes with
//! sub-pixel, very anisotropic (20:1) and partly off-screen Gaussians; plus robustness to bad
//! parameters and the EAA accuracy table against a dense quadrature.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::needless_range_loop)]

use nalgebra::{Translation3, UnitQuaternion, Vector3};
use splat::gaussians::Gaussians;
use splat::lie::Pose;
use splat::raster::cpu::{Gaussians64, backward64, pose_jacobian64, render64};
use splat::raster::footprint::{dense_box_integral, footprint};
use splat::raster::{AntiAliasing, Camera, RasterParams};

use splat::rng::Lcg as Rng;

mod common;
use common::rel;

fn camera() -> Camera {
    Camera {
        width: 32,
        height: 24,
        fx: 30.0,
        fy: 31.0,
        cx: 15.7,
        cy: 11.4,
        world_to_camera: Pose::from_parts(
            Translation3::new(0.1, -0.05, 0.2),
            UnitQuaternion::from_euler_angles(0.05, -0.08, 0.1),
        ),
    }
}

/// Random Gaussians in front of the camera: sub-pixel ones, 20:1 ones, some straddling the border.
fn scene(rng: &mut Rng, n: usize) -> Gaussians64 {
    let cam = camera();
    let c2w = cam.world_to_camera.inverse();
    let mut g = Gaussians::default();
    for i in 0..n {
        let z = rng.range(1.5, 3.0);
        // Pixel position; every 4th Gaussian near or over the image border.
        let (u, v) = if i % 4 == 3 {
            (
                rng.range(-3.0, 3.0) + if rng.uniform() < 0.5 { 0.0 } else { 32.0 },
                rng.range(0.0, 24.0),
            )
        } else {
            (rng.range(2.0, 30.0), rng.range(2.0, 22.0))
        };
        let pc = cam.unproject(u, v, z);
        let pw = c2w * nalgebra::Point3::from(pc);
        let base = match i % 3 {
            0 => 0.006, // about 0.1 px
            1 => 0.03,
            _ => 0.08,
        };
        let aniso = if i % 5 == 0 {
            20.0
        } else {
            rng.range(1.0, 3.0)
        };
        let ls = [
            (base * aniso).ln(),
            (base * rng.range(0.8, 1.2)).ln(),
            (base * 0.7).ln(),
        ];
        let q = [
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
        ];
        g.push(
            [pw.x as f32, pw.y as f32, pw.z as f32],
            ls.map(|v| v as f32),
            q.map(|v| v as f32),
            rng.range(-0.5, 2.0) as f32,
            [
                rng.uniform() as f32,
                rng.uniform() as f32,
                rng.uniform() as f32,
            ],
        );
    }
    Gaussians64::from(&g)
}

/// Every anti-aliasing mode, with centre depths and with planar depths
/// ([`RasterParams::planar_depth`]).
fn modes() -> Vec<(AntiAliasing, bool)> {
    [false, true]
        .into_iter()
        .flat_map(|planar| {
            [AntiAliasing::Point, AntiAliasing::Mip, AntiAliasing::Eaa].map(|aa| (aa, planar))
        })
        .collect()
}

struct Upstream {
    rgb: Vec<[f64; 3]>,
    depth: Vec<f64>,
    alpha: Vec<f64>,
}

fn loss(g: &Gaussians64, cam: &Camera, p: &RasterParams, up: &Upstream) -> f64 {
    let r = render64(g, cam, p).unwrap();
    let mut l = 0.0;
    for i in 0..r.rgb.len() {
        for c in 0..3 {
            l += up.rgb[i][c] * r.rgb[i][c];
        }
        l += up.depth[i] * r.depth[i] + up.alpha[i] * r.alpha[i];
    }
    l
}

#[test]
fn cpu_backward_matches_finite_differences_in_every_mode() {
    let cam = camera();
    let npix = (cam.width * cam.height) as usize;
    for (aa, planar) in modes() {
        let mut rng = Rng::new(42);
        let g = scene(&mut rng, 12);
        let up = Upstream {
            rgb: (0..npix)
                .map(|_| {
                    [
                        rng.range(-1.0, 1.0),
                        rng.range(-1.0, 1.0),
                        rng.range(-1.0, 1.0),
                    ]
                })
                .collect(),
            depth: (0..npix).map(|_| rng.range(-1.0, 1.0)).collect(),
            alpha: (0..npix).map(|_| rng.range(-1.0, 1.0)).collect(),
        };
        let p = RasterParams {
            planar_depth: planar,
            ..RasterParams::smooth(aa)
        };
        let grads = backward64(&g, &cam, &p, &up.rgb, &up.depth, &up.alpha).unwrap();
        let h = 1e-6;
        let fd = |f: &dyn Fn(&mut Gaussians64, f64)| -> f64 {
            let (mut gp, mut gm) = (g.clone(), g.clone());
            f(&mut gp, h);
            f(&mut gm, -h);
            (loss(&gp, &cam, &p, &up) - loss(&gm, &cam, &p, &up)) / (2.0 * h)
        };
        let n = g.means.len();
        let (mut a_m, mut f_m, mut a_s, mut f_s, mut a_q, mut f_q) =
            (vec![], vec![], vec![], vec![], vec![], vec![]);
        let (mut a_o, mut f_o, mut a_c, mut f_c) = (vec![], vec![], vec![], vec![]);
        for i in 0..n {
            for k in 0..3 {
                a_m.push(grads.means[i][k]);
                f_m.push(fd(&|g, d| g.means[i][k] += d));
                a_s.push(grads.log_scales[i][k]);
                f_s.push(fd(&|g, d| g.log_scales[i][k] += d));
                a_c.push(grads.sh[3 * i + k]);
                f_c.push(fd(&|g, d| g.sh[3 * i + k] += d));
            }
            for k in 0..4 {
                a_q.push(grads.rotations[i][k]);
                f_q.push(fd(&|g, d| g.rotations[i][k] += d));
            }
            a_o.push(grads.opacity_logits[i]);
            f_o.push(fd(&|g, d| g.opacity_logits[i] += d));
        }
        let f_pose: Vec<f64> = (0..6)
            .map(|k| {
                (loss(&g, &shifted_camera(&cam, k, h), &p, &up)
                    - loss(&g, &shifted_camera(&cam, k, -h), &p, &up))
                    / (2.0 * h)
            })
            .collect();
        let groups = [
            ("means", rel(&a_m, &f_m)),
            ("log-scales", rel(&a_s, &f_s)),
            ("rotations", rel(&a_q, &f_q)),
            ("opacity", rel(&a_o, &f_o)),
            ("colour", rel(&a_c, &f_c)),
            ("pose", rel(&grads.pose, &f_pose)),
        ];
        println!("{aa:?} planar {planar}: {groups:?}");
        for (name, e) in groups {
            assert!(
                e < 1e-3,
                "{aa:?} planar {planar} {name}: relative error {e:.2e}"
            );
        }
    }
}

fn shifted_camera(cam: &Camera, k: usize, d: f64) -> Camera {
    let mut xi = [0.0; 6];
    xi[k] = d;
    let step = Pose::from_parts(
        Translation3::new(xi[0], xi[1], xi[2]),
        UnitQuaternion::from_scaled_axis(Vector3::new(xi[3], xi[4], xi[5])),
    );
    Camera {
        world_to_camera: step * cam.world_to_camera,
        ..*cam
    }
}

/// The forward-mode pose Jacobian (Gauss–Newton tracking) against central differences of the
/// render, output by output, and against the backward pass: Σ_pixels Jᵀ u = ∂(u · render)/∂ξ.
#[test]
fn pose_jacobian_matches_finite_differences_and_the_backward_pass() {
    let cam = camera();
    let npix = (cam.width * cam.height) as usize;
    for (aa, planar) in modes() {
        let mut rng = Rng::new(7);
        let g = scene(&mut rng, 12);
        let p = RasterParams {
            planar_depth: planar,
            ..RasterParams::smooth(aa)
        };
        let (_, jac) = pose_jacobian64(&g, &cam, &p).unwrap();
        assert_eq!(jac.len(), npix);
        let h = 1e-6;
        for k in 0..6 {
            let rp = render64(&g, &shifted_camera(&cam, k, h), &p).unwrap();
            let rm = render64(&g, &shifted_camera(&cam, k, -h), &p).unwrap();
            let (mut a, mut f) = (vec![], vec![]);
            for i in 0..npix {
                for c in 0..3 {
                    a.push(jac[i][c][k]);
                    f.push((rp.rgb[i][c] - rm.rgb[i][c]) / (2.0 * h));
                }
                a.push(jac[i][3][k]);
                f.push((rp.depth[i] - rm.depth[i]) / (2.0 * h));
                a.push(jac[i][4][k]);
                f.push((rp.alpha[i] - rm.alpha[i]) / (2.0 * h));
            }
            let e = rel(&a, &f);
            assert!(
                e < 1e-3,
                "{aa:?} planar {planar} ξ[{k}]: relative error {e:.2e}"
            );
        }
        let up: Vec<[f64; 5]> = (0..npix)
            .map(|_| std::array::from_fn(|_| rng.range(-1.0, 1.0)))
            .collect();
        let grads = backward64(
            &g,
            &cam,
            &p,
            &up.iter().map(|u| [u[0], u[1], u[2]]).collect::<Vec<_>>(),
            &up.iter().map(|u| u[3]).collect::<Vec<_>>(),
            &up.iter().map(|u| u[4]).collect::<Vec<_>>(),
        )
        .unwrap();
        let jt_u: Vec<f64> = (0..6)
            .map(|k| {
                (0..npix)
                    .map(|i| (0..5).map(|r| jac[i][r][k] * up[i][r]).sum::<f64>())
                    .sum()
            })
            .collect();
        let e = rel(&jt_u, &grads.pose);
        assert!(
            e < 1e-9,
            "{aa:?} planar {planar}: Jᵀu against the backward pose gradient: {e:.2e}"
        );
    }
}

#[test]
fn bad_parameters_give_finite_outputs() {
    let cam = Camera {
        width: 1,
        height: 1,
        fx: 1.0,
        fy: 1.0,
        cx: 0.0,
        cy: 0.0,
        world_to_camera: Pose::identity(),
    };
    let mut g = Gaussians::default();
    g.push(
        [0.0, 0.0, 1.0],
        [0.0; 3],
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        [0.5; 3],
    );
    g.push(
        [f32::NAN, 0.0, 1.0],
        [0.0; 3],
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        [0.5; 3],
    );
    g.push(
        [0.0, 0.0, 1.0],
        [f32::INFINITY, 0.0, 0.0],
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        [0.5; 3],
    );
    g.push([0.0, 0.0, 1.0], [0.0; 3], [0.0; 4], 0.0, [0.5; 3]);
    g.push(
        [0.0, 0.0, 1.0],
        [-80.0; 3],
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        [0.5; 3],
    ); // zero scale
    g.push(
        [0.0, 0.0, -1.0],
        [0.0; 3],
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        [0.5; 3],
    ); // behind
    g.push(
        [0.0, 0.0, 0.0],
        [0.0; 3],
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        [0.5; 3],
    ); // on the camera plane
    for aa in [AntiAliasing::Point, AntiAliasing::Mip, AntiAliasing::Eaa] {
        let p = RasterParams {
            aa,
            ..Default::default()
        };
        let out = splat::raster::cpu::render(&g, &cam, &p).unwrap();
        assert_eq!(out.invalid, 3);
        assert!(
            out.rgb
                .iter()
                .flatten()
                .chain(&out.depth)
                .chain(&out.alpha)
                .all(|v| v.is_finite())
        );
        let gr = splat::raster::cpu::backward(&g, &cam, &p, &[[1.0; 3]], &[1.0], &[1.0]).unwrap();
        let all = gr
            .means
            .iter()
            .flatten()
            .chain(gr.log_scales.iter().flatten())
            .chain(gr.rotations.iter().flatten());
        assert!(
            all.chain(&gr.opacity_logits)
                .chain(&gr.sh)
                .chain(&gr.pose)
                .all(|v| v.is_finite())
        );
        // Empty scene.
        let e = splat::raster::cpu::render(&Gaussians::default(), &cam, &p).unwrap();
        assert_eq!(e.rgb, vec![[0.0; 3]]);
    }
    let bad = Camera { width: 0, ..cam };
    assert!(splat::raster::cpu::render(&g, &bad, &RasterParams::default()).is_err());
}

#[test]
fn eaa_accuracy_table_against_dense_quadrature() {
    // 300 random 2D Gaussians: σ 0.1–10 px (major), anisotropy up to 20:1, random angle and
    // sub-pixel offset; error = Σ|approx − truth| over the Gaussian's pixels / Σ truth.
    let mut rng = Rng::new(7);
    let modes = [AntiAliasing::Point, AntiAliasing::Mip, AntiAliasing::Eaa];
    let bins = [(0.1, 1.0), (1.0, 3.0), (3.0, 10.0)];
    let mut err = [[0.0f64; 3]; 3];
    let mut count = [0usize; 3];
    for _ in 0..300 {
        let sigma = (rng.range(0.1f64.ln(), 10f64.ln())).exp();
        let aniso = rng.range(1.0, 20.0);
        let theta = rng.range(0.0, std::f64::consts::PI);
        let (s1, s2) = (sigma, (sigma / aniso).max(0.02));
        let (c, s) = (theta.cos(), theta.sin());
        let cov = [
            c * c * s1 * s1 + s * s * s2 * s2,
            c * s * (s1 * s1 - s2 * s2),
            s * s * s1 * s1 + c * c * s2 * s2,
        ];
        let off = [rng.range(-0.5, 0.5), rng.range(-0.5, 0.5)];
        let reach = (3.5 * s1 + 2.0).ceil() as i64;
        let bin = bins
            .iter()
            .position(|(lo, hi)| sigma >= *lo && sigma < *hi)
            .unwrap_or(2);
        let mut sums = [0.0f64; 3];
        let mut truth_sum = 0.0;
        let n = if s2 < 0.3 { 96 } else { 64 };
        for y in -reach..=reach {
            for x in -reach..=reach {
                let d = [x as f64 - off[0], y as f64 - off[1]];
                let truth = dense_box_integral(d, cov, n);
                truth_sum += truth;
                for (m, aa) in modes.iter().enumerate() {
                    sums[m] += (footprint(*aa, d, cov, false).value - truth).abs();
                }
            }
        }
        for m in 0..3 {
            err[bin][m] += sums[m] / truth_sum;
        }
        count[bin] += 1;
    }
    println!("EAA accuracy (mean relative L1 error vs dense quadrature):");
    println!("  sigma range     n    Point      Mip       Eaa");
    for (b, (lo, hi)) in bins.iter().enumerate() {
        let e: Vec<f64> = err[b].iter().map(|v| v / count[b].max(1) as f64).collect();
        println!(
            "  [{lo:>4}, {hi:>4})  {:>4}  {:>8.4}  {:>8.4}  {:>8.4}",
            count[b], e[0], e[1], e[2]
        );
        err[b] = [e[0], e[1], e[2]];
    }
    let [point, mip, eaa] = err[0];
    assert!(eaa * 4.0 <= point, "sigma < 1: Eaa {eaa} vs Point {point}");
    assert!(eaa * 2.0 <= mip, "sigma < 1: Eaa {eaa} vs Mip {mip}");
    assert!(
        err[2][2] <= err[2][0],
        "sigma > 3: Eaa {} vs Point {}",
        err[2][2],
        err[2][0]
    );
}

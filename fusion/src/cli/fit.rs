//! `mipslam fit`: the smallest end-to-end proof that the rasterizer's gradients are right.
//! Optimises randomly initialised Gaussians (Adam) to ground-truth views of a synthetic scene
//! with known poses, printing PSNR as it goes; then perturbs one camera by a known amount and
//! recovers it by pose-only optimisation on the fitted map.

use anyhow::{Context, bail};
use clap::Args;
use datasets_synth::{Intrinsics, RenderOptions, Scene, trajectory};
use fusion::eval::{
    camera_at,
    image::{psnr, psnr8, stored},
    to_pose,
};
use splat::gaussians::Gaussians;
use splat::gpu::GpuContext;
use splat::lie::Pose;
use splat::optim::{GaussianAdam, LearningRates, PoseAdam};
use splat::raster::gpu::GpuRasterizer;
use splat::raster::{AntiAliasing, Camera, RasterParams};
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `mipslam fit`.
#[derive(Debug, Args)]
pub struct FitArgs {
    /// Scene preset.
    #[arg(long, default_value = "room0")]
    pub preset: String,
    /// Seed of the scene, the views and the initialisation.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Training views (spread over a synthetic trajectory).
    #[arg(long, default_value_t = 10)]
    pub views: usize,
    /// Gaussians, randomly initialised along the views' rays.
    #[arg(long, default_value_t = 30_000)]
    pub gaussians: usize,
    /// Optimisation steps (one view per step, round robin).
    #[arg(long, default_value_t = 2000)]
    pub iterations: usize,
    /// Resolution scale relative to Replica (0.25 gives 300x170).
    #[arg(long, default_value_t = 0.25)]
    pub scale: f64,
    /// Anti-aliasing: eaa, mip or point.
    #[arg(long, default_value = "eaa")]
    pub aa: String,
    /// Pose-only refinement steps after fitting (0 to skip).
    #[arg(long, default_value_t = 300)]
    pub pose_iterations: usize,
    /// Initial learning rate of the pose refinement (Adam on se(3): metres and radians).
    #[arg(long, default_value_t = 1e-3)]
    pub pose_lr: f32,
    /// Factor by which the pose learning rate decays (exponentially) over the refinement.
    #[arg(long, default_value_t = 0.01)]
    pub pose_lr_decay: f32,
    /// Write the fitted map here (PLY).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Start from this map (INRIA PLY) instead of a random initialisation; with
    /// `--iterations 0`, only the pose refinement runs on it.
    #[arg(long)]
    pub map: Option<PathBuf>,
    /// Weight of the depth L1 term (metres) beside the colour L1 term, in fitting and in the
    /// pose refinement (0: colour only).
    #[arg(long, default_value_t = 1.0)]
    pub depth_weight: f32,
    /// Pose solver of the refinement: `gn` (Levenberg–Marquardt on the rasterizer's per-pixel
    /// pose Jacobian, what `mipslam slam` tracks with; `--pose-iterations` caps its renders) or
    /// `adam` (first-order, on the L1 loss's pose gradient).
    #[arg(long, default_value = "gn")]
    pub pose_solver: String,
    /// Tracking parameters for `--pose-solver gn`, as JSON overriding the defaults of
    /// [`fit_track_params`] (e.g. `{"depth_sigma": 0.02}`).
    #[arg(long)]
    pub track_config: Option<String>,
    /// Print every N steps.
    #[arg(long, default_value_t = 100)]
    pub every: usize,
}

/// Tracking parameters of the GN pose refinement on a fitted map: `mipslam slam`'s, but on
/// colour alone (σ 0.02) and on every pixel the map covers to α ≥ 0.5; `overrides` (a JSON
/// object) replaces fields.
///
/// Why not SLAM's: a map fitted from a random initialisation to 10 views renders the right
/// colours on a surface that is only roughly in place, so its depth residuals pull the pose
/// towards the misplaced surface. On the 30k-Gaussian, 1000-step room0 map at 300×170 (the
/// 2 cm / 2° test) SLAM's defaults end 6.1 mm off; colour only with α ≥ 0.95, 1.03 mm; with
/// α ≥ 0.8, 0.95 mm; with α ≥ 0.5, 0.68 mm and 0.033°, in 25 renders.
pub fn fit_track_params(overrides: Option<&str>) -> anyhow::Result<splat::track::TrackParams> {
    let base = splat::track::TrackParams {
        // Depth off (a residual scaled by 1e-9 weighs nothing); JSON has no infinity.
        depth_sigma: 1e9,
        color_sigma: 0.02,
        min_alpha: 0.5,
        ..Default::default()
    };
    let Some(j) = overrides else {
        return Ok(base);
    };
    let over: serde_json::Value = serde_json::from_str(j).context("--track-config: not JSON")?;
    let serde_json::Value::Object(over) = over else {
        bail!("--track-config: expected a JSON object, e.g. {{\"depth_sigma\": 0.02}}");
    };
    let mut v = serde_json::to_value(&base)?;
    for (k, x) in over {
        v[k] = x;
    }
    serde_json::from_value(v).context("--track-config")
}

/// What a fit achieved.
#[derive(Debug, Clone)]
pub struct FitReport {
    /// Mean PSNR over the training views before and after.
    pub psnr_before: f64,
    /// After.
    pub psnr_after: f64,
    /// Pose error after refinement: translation (m) and rotation (deg), and their start values.
    pub pose_error: Option<(f64, f64, f64, f64)>,
    /// Seconds per step.
    pub seconds_per_step: f64,
}

/// Gradient of `weight` · Σ |depth − gt| over pixels with a valid ground truth (the rendered
/// depth is α-weighted; the room is closed, so α → 1 where the map is complete).
fn depth_grad(depth: &[f32], gt: &[f32], weight: f32) -> Vec<f32> {
    depth
        .iter()
        .zip(gt)
        .map(|(d, t)| {
            if *t > 0.0 && weight != 0.0 {
                (d - t).signum() * weight
            } else {
                0.0
            }
        })
        .collect()
}

fn lcg(s: &mut u64) -> f64 {
    *s = s
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*s >> 11) as f64) / (1u64 << 53) as f64
}

/// Runs the fit and prints progress; returns the figures.
pub fn fit(a: &FitArgs) -> anyhow::Result<FitReport> {
    let aa: AntiAliasing = a.aa.parse().map_err(anyhow::Error::msg)?;
    if a.views == 0 || a.gaussians == 0 {
        bail!("--views and --gaussians must be positive");
    }
    let scene = Scene::preset(&a.preset, a.seed)?;
    let k = Intrinsics::replica_scaled(a.scale);
    let frames = 20 * a.views;
    let traj = trajectory::generate(&scene, frames, a.seed, &Default::default())?;
    let poses: Vec<Pose> = traj.iter().step_by(20).map(to_pose).collect();
    let views: Vec<datasets_synth::View> = traj
        .iter()
        .step_by(20)
        .map(|p| {
            datasets_synth::render(
                &scene,
                &k,
                p,
                &RenderOptions {
                    spp: 4,
                    seed: a.seed,
                    jitter: true,
                },
            )
        })
        .collect();
    let gts: Vec<&[[f32; 3]]> = views.iter().map(|v| v.rgb.as_slice()).collect();
    let gt_depths: Vec<&[f32]> = views.iter().map(|v| v.depth.as_slice()).collect();
    // Random initialisation: a random pixel of a random view, a random depth in [0.5, 6] m.
    let mut s = a.seed ^ 0x5EED;
    let mut g = Gaussians::default();
    let n_init = if a.map.is_some() { 0 } else { a.gaussians };
    for _ in 0..n_init {
        let v = (lcg(&mut s) * poses.len() as f64) as usize % poses.len();
        let (u, w) = (
            lcg(&mut s) * f64::from(k.width),
            lcg(&mut s) * f64::from(k.height),
        );
        let z = 0.5 + 5.5 * lcg(&mut s);
        let pc =
            nalgebra::Point3::from(splat::raster::back_project(k.fx, k.fy, k.cx, k.cy, u, w, z));
        let pw = poses[v] * pc;
        let ls = (2.0 * z / k.fx).ln() as f32;
        g.push(
            [pw.x as f32, pw.y as f32, pw.z as f32],
            [ls; 3],
            [1.0, 0.0, 0.0, 0.0],
            -1.0,
            [lcg(&mut s) as f32, lcg(&mut s) as f32, lcg(&mut s) as f32],
        );
    }
    if let Some(path) = &a.map {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        g = splat::ply::read(&bytes).with_context(|| format!("parsing {}", path.display()))?;
    }
    let ctx = GpuContext::for_process().context("GPU context for fitting")?;
    let r = GpuRasterizer::new(&ctx);
    let params = RasterParams {
        aa,
        ..Default::default()
    };
    let mean_psnr = |g: &Gaussians| -> anyhow::Result<f64> {
        let mut sum = 0.0;
        for (p, gt) in poses.iter().zip(&gts) {
            let out = r.render(&ctx, g, &camera_at(&k, p), &params)?;
            sum += psnr8(&stored(&out.rgb), &stored(gt), None);
        }
        Ok(sum / poses.len() as f64)
    };
    let psnr_before = mean_psnr(&g)?;
    println!(
        "fit: {} Gaussians, {} views {}x{}, {aa:?}; start PSNR {psnr_before:.2} dB (8-bit sRGB)",
        g.len(),
        poses.len(),
        k.width,
        k.height
    );
    let lr = LearningRates {
        means: 2e-3,
        log_scales: 5e-3,
        rotations: 2e-3,
        opacity: 0.05,
        color: 1e-2,
    };
    let mut adam = GaussianAdam::new(&g, lr);
    let np = k.pixels();
    let start = Instant::now();
    let mut running = 0.0;
    for it in 0..a.iterations {
        let v = it % poses.len();
        let cam = camera_at(&k, &poses[v]);
        let (out, _, state) = r.forward(&ctx, &g, &cam, &params, false)?;
        // L1 on colour, mean over pixels and channels.
        let scale = 1.0 / (3 * np) as f32;
        let d_rgb: Vec<[f32; 3]> = out
            .rgb
            .iter()
            .zip(gts[v])
            .map(|(o, t)| std::array::from_fn(|c| (o[c] - t[c]).signum() * scale))
            .collect();
        let d_depth = depth_grad(&out.depth, gt_depths[v], a.depth_weight / np as f32);
        let grads = r.backward(&ctx, &state, &d_rgb, &d_depth, &vec![0.0; np])?;
        adam.step(&mut g, &grads);
        running += psnr(&out.rgb, gts[v], None);
        if (it + 1) % a.every.max(1) == 0 {
            println!(
                "fit: step {:>5}  PSNR {:.2} dB linear light (mean of the last {} steps)  {:.0} ms/step",
                it + 1,
                running / a.every.max(1) as f64,
                a.every,
                1e3 * start.elapsed().as_secs_f64() / (it + 1) as f64
            );
            running = 0.0;
        }
    }
    let seconds_per_step = start.elapsed().as_secs_f64() / a.iterations.max(1) as f64;
    let psnr_after = mean_psnr(&g)?;
    println!(
        "fit: mean PSNR (8-bit sRGB) over the {} views {psnr_before:.2} -> {psnr_after:.2} dB in {} steps ({:.0} ms/step)",
        poses.len(),
        a.iterations,
        1e3 * seconds_per_step
    );
    if let Some(out) = &a.out {
        datasets_synth::files::write_atomic(out, &splat::ply::write(&g))?;
        println!("fit: wrote {}", out.display());
    }

    let mut pose_error = None;
    if a.pose_iterations > 0 {
        // Perturb view 0 by 2 cm and 2 degrees and recover it on the fitted map.
        let truth = poses[0];
        let delta = Pose::from_parts(
            nalgebra::Translation3::new(
                0.02 / 3f64.sqrt(),
                -0.02 / 3f64.sqrt(),
                0.02 / 3f64.sqrt(),
            ),
            nalgebra::UnitQuaternion::from_scaled_axis(
                nalgebra::Vector3::new(1.0, 1.0, -1.0).normalize() * 2f64.to_radians(),
            ),
        );
        let mut w2c = delta * truth.inverse();
        // Camera-centre distance and relative rotation angle to the truth.
        let err = |w2c: &Pose| {
            let c2w = w2c.inverse();
            (
                (c2w.translation.vector - truth.translation.vector).norm(),
                (truth.inverse() * c2w).rotation.angle().to_degrees(),
            )
        };
        let (t0, r0) = err(&w2c);
        let mut steps = a.pose_iterations;
        if a.pose_solver == "gn" {
            let engine = splat::engine::Engine::Gpu {
                ctx: &ctx,
                raster: &r,
            };
            let mut tp = fit_track_params(a.track_config.as_deref())?;
            tp.max_iterations = a.pose_iterations;
            let t = Instant::now();
            let res = splat::track::track(
                &engine,
                &g,
                &camera_at(&k, &truth),
                &params,
                &splat::track::Observation {
                    rgb: gts[0],
                    depth: gt_depths[0],
                },
                &w2c,
                &tp,
            )?;
            println!(
                "fit: Gauss-Newton tracking: {} renders, cost {:.4} -> {:.4}, {:.1}% of pixels used, converged {}, {:.0} ms",
                res.iterations,
                res.initial_cost,
                res.final_cost,
                100.0 * res.valid_fraction,
                res.converged,
                t.elapsed().as_secs_f64() * 1e3
            );
            w2c = res.world_to_camera;
            steps = res.iterations;
        } else if a.pose_solver != "adam" {
            bail!("--pose-solver must be gn or adam, not `{}`", a.pose_solver);
        }
        let adam_steps = if a.pose_solver == "adam" {
            a.pose_iterations
        } else {
            0
        };
        let mut opt = PoseAdam::new(a.pose_lr, a.pose_lr);
        for it in 0..adam_steps {
            // Exponential decay over the run: big steps first, fine convergence last.
            let decay = a.pose_lr_decay.powf(it as f32 / a.pose_iterations as f32);
            opt.lr = [a.pose_lr * decay, a.pose_lr * decay];
            let cam = Camera {
                world_to_camera: w2c,
                ..camera_at(&k, &truth)
            };
            let (out, _, state) = r.forward(&ctx, &g, &cam, &params, false)?;
            let scale = 1.0 / (3 * np) as f32;
            let d_rgb: Vec<[f32; 3]> = out
                .rgb
                .iter()
                .zip(gts[0])
                .map(|(o, t)| std::array::from_fn(|c| (o[c] - t[c]).signum() * scale))
                .collect();
            let d_depth = depth_grad(&out.depth, gt_depths[0], a.depth_weight / np as f32);
            let grads = r.backward(&ctx, &state, &d_rgb, &d_depth, &vec![0.0; np])?;
            // Adam returns the descent step ξ; apply it on the left, T_cw ← exp(ξ) T_cw.
            let xi = opt.step(&grads.pose);
            let step = Pose::from_parts(
                nalgebra::Translation3::new(xi[0], xi[1], xi[2]),
                nalgebra::UnitQuaternion::from_scaled_axis(nalgebra::Vector3::new(
                    xi[3], xi[4], xi[5],
                )),
            );
            w2c = step * w2c;
        }
        let (t1, r1) = err(&w2c);
        println!(
            "fit: pose refinement {:.2} cm / {:.3} deg -> {:.3} mm / {:.4} deg in {} steps",
            100.0 * t0,
            r0,
            1000.0 * t1,
            r1,
            steps
        );
        pose_error = Some((t1, r1, t0, r0));
    }
    Ok(FitReport {
        psnr_before,
        psnr_after,
        pose_error,
        seconds_per_step,
    })
}

/// Runs `mipslam fit`.
pub fn run(a: FitArgs) -> anyhow::Result<()> {
    let r = fit(&a)?;
    let pose = r.pose_error.map(|(t1, r1, t0, r0)| serde_json::json!({"start_m": t0, "start_deg": r0, "final_m": t1, "final_deg": r1}));
    println!(
        "{}",
        serde_json::json!({"psnr_before": r.psnr_before, "psnr_after": r.psnr_after, "seconds_per_step": r.seconds_per_step, "pose": pose})
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::fit_track_params;

    #[test]
    fn track_config_overrides_the_fit_defaults_field_by_field() {
        let base = fit_track_params(None).unwrap();
        assert_eq!((base.color_sigma, base.min_alpha), (0.02, 0.5));
        assert!(base.depth_sigma >= 1e9, "depth is off by default");
        let p = fit_track_params(Some(r#"{"depth_sigma": 0.02}"#)).unwrap();
        assert_eq!(p.depth_sigma, 0.02);
        assert_eq!((p.color_sigma, p.min_alpha), (0.02, 0.5), "the rest stays");
        let e = fit_track_params(Some(r#"{"depht_sigma": 0.02}"#)).unwrap_err();
        assert!(format!("{e:#}").contains("depht_sigma"), "{e:#}");
        assert!(fit_track_params(Some("[1]")).is_err());
        assert!(fit_track_params(Some("{")).is_err());
    }
}

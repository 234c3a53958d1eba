//! The fit: the smallest end-to-end proof that the rasterizer's gradients are right.
//! Optimises randomly initialised Gaussians (Adam) to ground-truth views of a synthetic scene
//! with known poses, reporting PSNR as it goes; then perturbs one camera by a known amount and
//! recovers it by pose-only optimisation on the fitted map.

use crate::eval::{
    camera_at,
    image::{psnr, psnr8, stored},
    to_pose,
};
use anyhow::{Context, bail};
use datasets_synth::{Intrinsics, RenderOptions, Scene, trajectory};
use splat::gaussians::Gaussians;
use splat::gpu::GpuContext;
use splat::lie::Pose;
use splat::optim::{GaussianAdam, LearningRates, PoseAdam};
use splat::raster::gpu::GpuRasterizer;
use splat::raster::{AntiAliasing, Camera, RasterParams};
use std::path::PathBuf;
use std::time::Instant;

/// What a fit is given (`mipslam fit`'s flags).
#[derive(Debug, Clone)]
pub struct FitOptions {
    /// Scene preset.
    pub preset: String,
    /// Seed of the scene, the views and the initialisation.
    pub seed: u64,
    /// Training views (spread over a synthetic trajectory).
    pub views: usize,
    /// Gaussians, randomly initialised along the views' rays.
    pub gaussians: usize,
    /// Optimisation steps (one view per step, round robin).
    pub iterations: usize,
    /// Resolution scale relative to Replica.
    pub scale: f64,
    /// Anti-aliasing: eaa, mip or point.
    pub aa: String,
    /// Pose-only refinement steps after fitting (0 to skip).
    pub pose_iterations: usize,
    /// Initial learning rate of the pose refinement (Adam on se(3)).
    pub pose_lr: f32,
    /// Factor by which the pose learning rate decays (exponentially) over the refinement.
    pub pose_lr_decay: f32,
    /// Write the fitted map here (PLY).
    pub out: Option<PathBuf>,
    /// Start from this map (INRIA PLY) instead of a random initialisation.
    pub map: Option<PathBuf>,
    /// Weight of the depth L1 term (metres) beside the colour L1 term.
    pub depth_weight: f32,
    /// Pose solver of the refinement: `gn` or `adam`.
    pub pose_solver: String,
    /// Tracking parameters for `gn`, as JSON overriding [`fit_track_params`]' defaults.
    pub track_config: Option<String>,
    /// Report every N steps.
    pub every: usize,
}

/// Tracking parameters of the GN pose refinement on a fitted map: `mipslam slam`'s, but on
/// colour alone (σ 0.02) and on every pixel the map covers to α ≥ 0.5; `overrides` (a JSON
/// object) replaces fields.
///
/// Why not SLAM's: a map fitted from a random initialisation to 10 views renders the right
/// colours on a surface that is only roughly in place, so its depth residuals pull the pose
/// towards the misplaced surface. On the 30k-Gaussian, 1000-step room0 map at 300×170 (the
/// 2 cm / 2° test) colour only with α ≥ 0.5 ends closest (0.68 mm and 0.033°, in 25 renders;
/// SLAM's defaults end 6.1 mm off).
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
    crate::overrides::with_overrides(&base, &over, "--track-config")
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

/// Gradient of the colour L1 loss (mean over pixels and channels) of `rgb` against `gt`.
fn color_grad(rgb: &[[f32; 3]], gt: &[[f32; 3]], np: usize) -> Vec<[f32; 3]> {
    let scale = 1.0 / (3 * np) as f32;
    rgb.iter()
        .zip(gt)
        .map(|(o, t)| std::array::from_fn(|c| (o[c] - t[c]).signum() * scale))
        .collect()
}

/// The training views: poses and ground-truth renders of every 20th frame of a trajectory.
struct Views {
    k: Intrinsics,
    poses: Vec<Pose>,
    views: Vec<datasets_synth::View>,
}

fn training_views(a: &FitOptions) -> anyhow::Result<Views> {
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
    Ok(Views { k, poses, views })
}

/// The starting map: `a.map` when given, else random Gaussians (a random pixel of a random
/// view, a random depth in [0.5, 6] m).
fn initial_map(a: &FitOptions, v: &Views) -> anyhow::Result<Gaussians> {
    let (k, poses) = (&v.k, &v.poses);
    let mut s = splat::rng::Lcg::new(a.seed ^ 0x5EED);
    let mut g = Gaussians::default();
    let n_init = if a.map.is_some() { 0 } else { a.gaussians };
    for _ in 0..n_init {
        let v = (s.uniform() * poses.len() as f64) as usize % poses.len();
        let (u, w) = (
            s.uniform() * f64::from(k.width),
            s.uniform() * f64::from(k.height),
        );
        let z = 0.5 + 5.5 * s.uniform();
        let pc =
            nalgebra::Point3::from(splat::raster::back_project(k.fx, k.fy, k.cx, k.cy, u, w, z));
        let pw = poses[v] * pc;
        let ls = (2.0 * z / k.fx).ln() as f32;
        g.push(
            [pw.x as f32, pw.y as f32, pw.z as f32],
            [ls; 3],
            [1.0, 0.0, 0.0, 0.0],
            -1.0,
            [s.uniform() as f32, s.uniform() as f32, s.uniform() as f32],
        );
    }
    if let Some(path) = &a.map {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        g = splat::ply::read(&bytes).with_context(|| format!("parsing {}", path.display()))?;
    }
    Ok(g)
}

/// The views with the GPU rasterizer that renders the map at them.
struct Fitter<'o> {
    a: &'o FitOptions,
    v: Views,
    ctx: GpuContext,
    r: GpuRasterizer,
    params: RasterParams,
}

impl Fitter<'_> {
    /// Mean 8-bit sRGB PSNR of `g` over the views.
    fn mean_psnr(&self, g: &Gaussians) -> anyhow::Result<f64> {
        let mut sum = 0.0;
        for (p, view) in self.v.poses.iter().zip(&self.v.views) {
            let out = self
                .r
                .render(&self.ctx, g, &camera_at(&self.v.k, p), &self.params)?;
            sum += psnr8(&stored(&out.rgb), &stored(&view.rgb), None);
        }
        Ok(sum / self.v.poses.len() as f64)
    }

    /// `a.iterations` Adam steps on the map, one view per step; returns seconds per step.
    fn optimise(&self, g: &mut Gaussians, say: &mut dyn FnMut(&str)) -> anyhow::Result<f64> {
        let (a, k, poses) = (self.a, &self.v.k, &self.v.poses);
        let (ctx, r) = (&self.ctx, &self.r);
        let lr = LearningRates {
            means: 2e-3,
            log_scales: 5e-3,
            rotations: 2e-3,
            opacity: 0.05,
            color: 1e-2,
        };
        let mut adam = GaussianAdam::new(g, lr);
        let np = k.pixels();
        let start = Instant::now();
        let mut running = 0.0;
        for it in 0..a.iterations {
            let v = it % poses.len();
            let cam = camera_at(k, &poses[v]);
            let (out, _, state) = r.forward(ctx, g, &cam, &self.params, false)?;
            let gt = &self.v.views[v];
            // L1 on colour, mean over pixels and channels.
            let d_rgb = color_grad(&out.rgb, &gt.rgb, np);
            let d_depth = depth_grad(&out.depth, &gt.depth, a.depth_weight / np as f32);
            let grads = r.backward(ctx, &state, &d_rgb, &d_depth, &vec![0.0; np])?;
            adam.step(g, &grads);
            running += psnr(&out.rgb, &gt.rgb, None);
            if (it + 1) % a.every.max(1) == 0 {
                say(&format!(
                    "fit: step {:>5}  PSNR {:.2} dB linear light (mean of the last {} steps)  {:.0} ms/step",
                    it + 1,
                    running / a.every.max(1) as f64,
                    a.every,
                    1e3 * start.elapsed().as_secs_f64() / (it + 1) as f64
                ));
                running = 0.0;
            }
        }
        Ok(start.elapsed().as_secs_f64() / a.iterations.max(1) as f64)
    }

    /// Perturbs view 0 by 2 cm and 2 degrees and recovers it on the fitted map; returns the
    /// final and start errors (m, deg, m, deg).
    fn recover_pose(
        &self,
        g: &Gaussians,
        say: &mut dyn FnMut(&str),
    ) -> anyhow::Result<(f64, f64, f64, f64)> {
        let a = self.a;
        let truth = self.v.poses[0];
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
            (w2c, steps) = self.track_gn(g, &truth, &w2c, say)?;
        } else if a.pose_solver != "adam" {
            bail!("--pose-solver must be gn or adam, not `{}`", a.pose_solver);
        }
        let adam_steps = if a.pose_solver == "adam" {
            a.pose_iterations
        } else {
            0
        };
        self.track_adam(g, &truth, &mut w2c, adam_steps)?;
        let (t1, r1) = err(&w2c);
        say(&format!(
            "fit: pose refinement {:.2} cm / {:.3} deg -> {:.3} mm / {:.4} deg in {} steps",
            100.0 * t0,
            r0,
            1000.0 * t1,
            r1,
            steps
        ));
        Ok((t1, r1, t0, r0))
    }

    /// Gauss–Newton tracking of view 0 from `w2c`: the tracked pose and its renders.
    fn track_gn(
        &self,
        g: &Gaussians,
        truth: &Pose,
        w2c: &Pose,
        say: &mut dyn FnMut(&str),
    ) -> anyhow::Result<(Pose, usize)> {
        let a = self.a;
        let engine = splat::engine::Engine::Gpu {
            ctx: &self.ctx,
            raster: &self.r,
        };
        let mut tp = fit_track_params(a.track_config.as_deref())?;
        tp.max_iterations = a.pose_iterations;
        let t = Instant::now();
        let res = splat::track::track(
            &engine,
            g,
            &camera_at(&self.v.k, truth),
            &self.params,
            &splat::track::Observation {
                rgb: &self.v.views[0].rgb,
                depth: &self.v.views[0].depth,
            },
            w2c,
            &tp,
        )?;
        say(&format!(
            "fit: Gauss-Newton tracking: {} renders, cost {:.4} -> {:.4}, {:.1}% of pixels used, converged {}, {:.0} ms",
            res.iterations,
            res.initial_cost,
            res.final_cost,
            100.0 * res.valid_fraction,
            res.converged,
            t.elapsed().as_secs_f64() * 1e3
        ));
        Ok((res.world_to_camera, res.iterations))
    }

    /// `steps` Adam steps on the pose of view 0 (the L1 loss's pose gradient).
    fn track_adam(
        &self,
        g: &Gaussians,
        truth: &Pose,
        w2c: &mut Pose,
        steps: usize,
    ) -> anyhow::Result<()> {
        let (a, k) = (self.a, &self.v.k);
        let (ctx, r) = (&self.ctx, &self.r);
        let np = k.pixels();
        let gt = &self.v.views[0];
        let mut opt = PoseAdam::new(a.pose_lr, a.pose_lr);
        for it in 0..steps {
            // Exponential decay over the run: big steps first, fine convergence last.
            let decay = a.pose_lr_decay.powf(it as f32 / a.pose_iterations as f32);
            opt.lr = [a.pose_lr * decay, a.pose_lr * decay];
            let cam = Camera {
                world_to_camera: *w2c,
                ..camera_at(k, truth)
            };
            let (out, _, state) = r.forward(ctx, g, &cam, &self.params, false)?;
            let d_rgb = color_grad(&out.rgb, &gt.rgb, np);
            let d_depth = depth_grad(&out.depth, &gt.depth, a.depth_weight / np as f32);
            let grads = r.backward(ctx, &state, &d_rgb, &d_depth, &vec![0.0; np])?;
            // Adam returns the descent step ξ; apply it on the left, T_cw ← exp(ξ) T_cw.
            let xi = opt.step(&grads.pose);
            let step = Pose::from_parts(
                nalgebra::Translation3::new(xi[0], xi[1], xi[2]),
                nalgebra::UnitQuaternion::from_scaled_axis(nalgebra::Vector3::new(
                    xi[3], xi[4], xi[5],
                )),
            );
            *w2c = step * *w2c;
        }
        Ok(())
    }
}

/// Runs the fit; `say` gets the lines it prints on standard output as it goes. Returns the
/// figures.
pub fn fit(a: &FitOptions, say: &mut dyn FnMut(&str)) -> anyhow::Result<FitReport> {
    let aa: AntiAliasing = a.aa.parse().map_err(anyhow::Error::msg)?;
    if a.views == 0 || a.gaussians == 0 {
        bail!("--views and --gaussians must be positive");
    }
    let v = training_views(a)?;
    let mut g = initial_map(a, &v)?;
    let ctx = GpuContext::for_process().context("GPU context for fitting")?;
    let r = GpuRasterizer::new(&ctx);
    let params = RasterParams {
        aa,
        ..Default::default()
    };
    let f = Fitter {
        a,
        v,
        ctx,
        r,
        params,
    };
    let psnr_before = f.mean_psnr(&g)?;
    say(&format!(
        "fit: {} Gaussians, {} views {}x{}, {aa:?}; start PSNR {psnr_before:.2} dB (8-bit sRGB)",
        g.len(),
        f.v.poses.len(),
        f.v.k.width,
        f.v.k.height
    ));
    let seconds_per_step = f.optimise(&mut g, say)?;
    let psnr_after = f.mean_psnr(&g)?;
    say(&format!(
        "fit: mean PSNR (8-bit sRGB) over the {} views {psnr_before:.2} -> {psnr_after:.2} dB in {} steps ({:.0} ms/step)",
        f.v.poses.len(),
        a.iterations,
        1e3 * seconds_per_step
    ));
    if let Some(out) = &a.out {
        datasets_synth::files::write_atomic(out, &splat::ply::write(&g))?;
        say(&format!("fit: wrote {}", out.display()));
    }
    let pose_error = if a.pose_iterations > 0 {
        Some(f.recover_pose(&g, say)?)
    } else {
        None
    };
    Ok(FitReport {
        psnr_before,
        psnr_after,
        pose_error,
        seconds_per_step,
    })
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

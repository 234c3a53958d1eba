//! `mipslam fit`: the Gaussian fit and pose recovery of [`fusion::run::fit`] (the smallest
//! end-to-end proof that the rasterizer's gradients are right); this module parses the flags
//! and prints the figures.

use clap::Args;
use fusion::run::fit::FitOptions;
use std::path::PathBuf;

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
    /// `fusion::run::fit::fit_track_params` (e.g. `{"depth_sigma": 0.02}`).
    #[arg(long)]
    pub track_config: Option<String>,
    /// Print every N steps.
    #[arg(long, default_value_t = 100)]
    pub every: usize,
}

impl FitArgs {
    /// The driver's options.
    fn options(&self) -> FitOptions {
        FitOptions {
            preset: self.preset.clone(),
            seed: self.seed,
            views: self.views,
            gaussians: self.gaussians,
            iterations: self.iterations,
            scale: self.scale,
            aa: self.aa.clone(),
            pose_iterations: self.pose_iterations,
            pose_lr: self.pose_lr,
            pose_lr_decay: self.pose_lr_decay,
            out: self.out.clone(),
            map: self.map.clone(),
            depth_weight: self.depth_weight,
            pose_solver: self.pose_solver.clone(),
            track_config: self.track_config.clone(),
            every: self.every,
        }
    }
}

/// Runs `mipslam fit`.
pub fn run(a: FitArgs) -> anyhow::Result<()> {
    let r = fusion::run::fit::fit(&a.options(), &mut |line| println!("{line}"))?;
    let pose = r.pose_error.map(|(t1, r1, t0, r0)| serde_json::json!({"start_m": t0, "start_deg": r0, "final_m": t1, "final_deg": r1}));
    println!(
        "{}",
        serde_json::json!({"psnr_before": r.psnr_before, "psnr_after": r.psnr_after, "seconds_per_step": r.seconds_per_step, "pose": pose})
    );
    Ok(())
}

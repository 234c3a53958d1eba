//! The image metrics of an evaluation: the map (`map.ply`) rendered at the estimated poses
//! against the ground truth, re-rendered from `scene.json` at each resolution scale (or the
//! stored frames at scale 1), with a comparison grid per scale.

use super::trajectory::Similarity;
use super::{
    Estimate, EvalOptions, FrameMetrics, ScaleMetrics, camera_at, image, plot, scaled_intrinsics,
};
use anyhow::{Context, bail};
use datasets_synth::sequence::Sequence;
use datasets_synth::{Intrinsics, RenderOptions, Scene};
use splat::gaussians::Gaussians;
use splat::raster::RasterParams;
use std::path::Path;

/// An image's linear RGB colours, row-major.
type Colours = Vec<[f32; 3]>;

/// The renders of one evaluation: the map, the scene the ground truth is re-rendered from
/// (None: the stored frames), and the GPU rasterizer when the GPU renders.
struct MapRenders<'a> {
    seq: &'a Sequence,
    est: &'a Estimate,
    sim: &'a Similarity,
    opts: &'a EvalOptions,
    map: Gaussians,
    scene: Option<Scene>,
    gpu: Option<(splat::gpu::GpuContext, splat::raster::gpu::GpuRasterizer)>,
}

/// The image metrics at every scale of `opts` over the `rendered_frames` (estimate index,
/// ground-truth index); each scale's comparison grid goes into `plots`.
pub(super) fn render_metrics(
    seq: &Sequence,
    map: Gaussians,
    est: &Estimate,
    sim: &Similarity,
    rendered_frames: &[(usize, usize)],
    opts: &EvalOptions,
    plots: &mut Vec<(String, Vec<u8>)>,
) -> anyhow::Result<Vec<ScaleMetrics>> {
    let renders = MapRenders::open(seq, map, est, sim, opts)?;
    let mut rendering = Vec::new();
    for &s in &opts.scales {
        let (metrics, grid) = renders.scale_metrics(s, rendered_frames)?;
        plots.push(grid);
        rendering.push(metrics);
    }
    Ok(rendering)
}

/// The run's map: RUN/map.ply, or map.ply beside a trajectory file.
pub(super) fn read_map(run: &Path) -> anyhow::Result<Gaussians> {
    let map_path = if run.is_dir() {
        run.join("map.ply")
    } else {
        run.with_file_name("map.ply")
    };
    if !map_path.is_file() {
        bail!(
            "{} not found (use --trajectory-only to evaluate the trajectory alone)",
            map_path.display()
        );
    }
    let bytes =
        std::fs::read(&map_path).with_context(|| format!("reading {}", map_path.display()))?;
    splat::ply::read(&bytes).with_context(|| format!("parsing {}", map_path.display()))
}

impl<'a> MapRenders<'a> {
    /// Takes the run's map, reads the sequence's scene and sets up the rasterizer.
    fn open(
        seq: &'a Sequence,
        map: Gaussians,
        est: &'a Estimate,
        sim: &'a Similarity,
        opts: &'a EvalOptions,
    ) -> anyhow::Result<Self> {
        let scene = seq.scene()?;
        let gpu = if opts.gpu {
            let ctx = splat::gpu::GpuContext::for_process()
                .context("GPU context for the map renders (--renderer cpu avoids it)")?;
            let r = splat::raster::gpu::GpuRasterizer::new(&ctx);
            Some((ctx, r))
        } else {
            None
        };
        if scene.is_none() && opts.scales.iter().any(|s| (*s - 1.0).abs() > 1e-12) {
            bail!(
                "{}: no scene.json, so ground truth exists only at scale 1 (use --scales 1)",
                seq.root.display()
            );
        }
        Ok(Self {
            seq,
            est,
            sim,
            opts,
            map,
            scene,
            gpu,
        })
    }

    /// The metrics at scale `s`, with its comparison grid (file name, PNG bytes).
    fn scale_metrics(
        &self,
        s: f64,
        rendered_frames: &[(usize, usize)],
    ) -> anyhow::Result<(ScaleMetrics, (String, Vec<u8>))> {
        let k = scaled_intrinsics(&self.seq.intrinsics, s);
        let mut frames = Vec::new();
        let mut grid_rows = Vec::new();
        for &(ei, gi) in rendered_frames {
            let (metrics, gt_rgb, rgb) = self.frame_metrics(&k, ei, gi)?;
            frames.push(metrics);
            if grid_rows.len() < 3 {
                grid_rows.push((format!("frame {gi}"), gt_rgb, rgb));
            }
        }
        let mean = |f: &dyn Fn(&FrameMetrics) -> f64| {
            let v: Vec<f64> = frames.iter().map(f).filter(|x| x.is_finite()).collect();
            if v.is_empty() {
                f64::NAN
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        let grid = (
            format!("renders_scale{s}.png"),
            plot::png(&plot::comparison_grid(
                &format!(
                    "Renders at scale {s} ({}x{} px, {:?}) against ground truth",
                    k.width, k.height, self.opts.aa
                ),
                &grid_rows,
                k.width,
                k.height,
            )),
        );
        let metrics = ScaleMetrics {
            scale: s,
            width: k.width,
            height: k.height,
            psnr: mean(&|f| f.psnr),
            psnr_masked: mean(&|f| f.psnr_masked),
            ssim: mean(&|f| f.ssim),
            psnr_linear: mean(&|f| f.psnr_linear),
            ssim_linear: mean(&|f| f.ssim_linear),
            depth_l1_cm: mean(&|f| f.depth_l1_cm),
            frames,
        };
        Ok((metrics, grid))
    }

    /// The ground truth of frame `gi` at intrinsics `k`: re-rendered from the scene, else the
    /// stored frame.
    fn ground_truth(&self, k: &Intrinsics, gi: usize) -> anyhow::Result<(Colours, Vec<f32>)> {
        Ok(match &self.scene {
            Some(sc) => {
                let v = datasets_synth::render(
                    sc,
                    k,
                    &self.seq.frames[gi].c2w.unwrap_or_default(),
                    &RenderOptions {
                        spp: self.opts.spp,
                        seed: sc.seed,
                        jitter: true,
                    },
                );
                (v.rgb, v.depth)
            }
            None => {
                let f = self.seq.frame(gi)?;
                (f.rgb, f.depth)
            }
        })
    }

    /// The metrics of estimate pose `ei` against ground-truth frame `gi` at intrinsics `k`,
    /// with the ground-truth and rendered colours.
    fn frame_metrics(
        &self,
        k: &Intrinsics,
        ei: usize,
        gi: usize,
    ) -> anyhow::Result<(FrameMetrics, Colours, Colours)> {
        let (gt_rgb, gt_depth) = self.ground_truth(k, gi)?;
        let cam = camera_at(k, &self.est.trajectory.poses[ei]);
        let params = RasterParams {
            aa: self.opts.aa,
            planar_depth: self.opts.planar_depth,
            ..Default::default()
        };
        let out = match &self.gpu {
            Some((ctx, r)) => r.render(ctx, &self.map, &cam, &params)?,
            None => splat::raster::cpu::render(&self.map, &cam, &params)?,
        };
        let depth: Vec<f32> = out
            .depth
            .iter()
            .zip(&out.alpha)
            .map(|(d, a)| {
                if *a > 1e-6 {
                    d / a * self.sim.scale as f32
                } else {
                    0.0
                }
            })
            .collect();
        let mask: Vec<bool> = gt_depth.iter().map(|d| *d > 0.0).collect();
        let (w, h) = (k.width as usize, k.height as usize);
        let (est8, gt8) = (image::stored(&out.rgb), image::stored(&gt_rgb));
        let metrics = FrameMetrics {
            frame: gi,
            psnr: image::psnr8(&est8, &gt8, None),
            psnr_masked: image::psnr8(&est8, &gt8, Some(&mask)),
            ssim: image::ssim8(&est8, &gt8, w, h).unwrap_or(f64::NAN),
            psnr_linear: image::psnr(&out.rgb, &gt_rgb, None),
            ssim_linear: image::ssim(&out.rgb, &gt_rgb, w, h).unwrap_or(f64::NAN),
            depth_l1_cm: image::depth_l1_cm(&depth, &gt_depth).0,
        };
        Ok((metrics, gt_rgb, out.rgb))
    }
}

//! `mipslam bench raster`: the rasterizer's forward, backward and pose Jacobian on the GPU
//! path beside the f64 CPU reference, on synthetic Gaussians on room0's surfaces or on a real
//! map at a sequence's camera.

use anyhow::{Context, bail};
use clap::Args;
use splat::gaussians::Gaussians;
use splat::raster::{AntiAliasing, Camera, RasterParams, cpu, gpu::GpuRasterizer};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, Args)]
pub(super) struct RasterBench {
    /// Gaussian counts.
    #[arg(long, value_delimiter = ',', default_value = "10000,50000,200000")]
    gaussians: Vec<usize>,
    /// Image sizes WxH.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "300x170,600x340,1200x680"
    )]
    sizes: Vec<String>,
    /// Anti-aliasing modes.
    #[arg(long, value_delimiter = ',', default_value = "point,mip,eaa")]
    modes: Vec<String>,
    /// Run the CPU reference only up to this many Gaussian-pixel products (it is slow).
    #[arg(long, default_value_t = 3e9)]
    cpu_budget: f64,
    /// Repetitions of each GPU measurement (the median is printed).
    #[arg(long, default_value_t = 3)]
    repeat: usize,
    /// Also print the stages of one forward pass (project, scan, emit + sort, composite,
    /// read-back), each waited for.
    #[arg(long)]
    breakdown: bool,
    /// A real map (PLY or .glb) instead of the synthetic Gaussians: rendered with the
    /// intrinsics of `--sequence` at the ground-truth pose of `--frame` (`--gaussians` and
    /// `--sizes` are then ignored).
    #[arg(long, requires = "sequence")]
    map: Option<PathBuf>,
    /// The sequence whose camera renders `--map`.
    #[arg(long, requires = "map")]
    sequence: Option<PathBuf>,
    /// The frame of `--sequence` whose ground-truth pose renders `--map`.
    #[arg(long, default_value_t = 0)]
    frame: usize,
    /// With `--map`: resolution scales of the sequence's camera to render at.
    #[arg(long, value_delimiter = ',', default_value = "1")]
    scales: Vec<f64>,
    /// Take the pose of `--frame` from this trajectory (Replica traj.txt layout, e.g. a run's
    /// traj_est.txt, whose frame a checkpoint's map shares) instead of the ground truth.
    #[arg(long, requires = "map")]
    trajectory: Option<PathBuf>,
    /// Also composite each case with these saturation thresholds (`RasterParams::t_min`, the
    /// transmittance below which a pixel stops; 3DGS and our default: 1e-4) and print the
    /// composite time beside the default's, with how far the image moves (the lever "tiles
    /// that stop at saturation").
    #[arg(long, value_delimiter = ',')]
    t_min: Vec<f64>,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// One map rendered at one camera, named by its size.
type Case = (Gaussians, Camera, String);

pub(super) fn bench_raster(b: &RasterBench) -> anyhow::Result<()> {
    if let Some(t) = b.t_min.iter().find(|t| !(**t > 0.0 && **t < 1.0)) {
        bail!("--t-min {t}: a transmittance threshold lies in (0, 1)");
    }
    let ctx = splat::gpu::GpuContext::for_process()?;
    let r = GpuRasterizer::new(&ctx);
    println!(
        "bench raster on {} (GPU path) and the f64 CPU reference (rayon off, one thread)",
        ctx.describe()
    );
    println!(
        "{:>8} {:>10} {:>6} {:>9} {:>10} {:>11} {:>11} {:>10} {:>11} {:>8}",
        "N",
        "size",
        "mode",
        "entries",
        "gpu fwd",
        "gpu bwd",
        "gpu pose J",
        "cpu fwd",
        "cpu bwd",
        "cpu/gpu"
    );
    let mut point_cost = std::collections::BTreeMap::new();
    // Either the synthetic maps at every size, or one real map at its sequence's camera.
    let mut cases: Vec<Case> = Vec::new();
    if let (Some(map), Some(seq)) = (&b.map, &b.sequence) {
        map_cases(b, map, seq, &mut cases)?;
    }
    let synthetic = if b.map.is_some() {
        &[][..]
    } else {
        &b.gaussians[..]
    };
    for &n in synthetic {
        synthetic_cases(b, n, &mut cases)?;
    }
    let bench = Bench {
        b,
        ctx: &ctx,
        r: &r,
    };
    for (g, cam, size) in &cases {
        for m in &b.modes {
            bench.case(g, cam, size, m, &mut point_cost)?;
        }
    }
    Ok(())
}

/// The cases of `--map` rendered at `--sequence`'s camera, one per `--scales` entry.
fn map_cases(
    b: &RasterBench,
    map: &std::path::Path,
    seq: &std::path::Path,
    cases: &mut Vec<Case>,
) -> anyhow::Result<()> {
    let g = crate::cli::render::read_map(map)?;
    let seq = datasets_synth::Sequence::open(seq)?;
    let fr = seq
        .frames
        .get(b.frame)
        .with_context(|| format!("--frame {}: the sequence has {} frames", b.frame, seq.len()))?;
    let c2w = match &b.trajectory {
        Some(t) => *datasets_synth::sequence::read_traj(t)?
            .get(b.frame)
            .with_context(|| format!("{}: no pose for frame {}", t.display(), b.frame))?,
        None => fr.c2w.with_context(|| {
            format!(
                "--frame {}: the sequence has no ground-truth pose there",
                b.frame
            )
        })?,
    };
    let full = fusion::eval::camera_at(&seq.intrinsics, &fusion::eval::to_pose(&c2w));
    for &sc in &b.scales {
        if !(sc > 0.0 && sc <= 16.0) {
            bail!("--scales: {sc} is not in (0, 16]");
        }
        // Pixel-centre convention: cx' = (cx + ½) s − ½.
        let cam = Camera {
            width: ((f64::from(full.width) * sc).round() as u32).max(1),
            height: ((f64::from(full.height) * sc).round() as u32).max(1),
            fx: full.fx * sc,
            fy: full.fy * sc,
            cx: (full.cx + 0.5) * sc - 0.5,
            cy: (full.cy + 0.5) * sc - 0.5,
            ..full
        };
        cases.push((g.clone(), cam, format!("{}x{}", cam.width, cam.height)));
    }
    Ok(())
}

/// The cases of `n` synthetic Gaussians on room0's surfaces at every `--sizes` entry.
fn synthetic_cases(b: &RasterBench, n: usize, cases: &mut Vec<Case>) -> anyhow::Result<()> {
    let (g, c2w) = super::room_gaussians(n)?;
    let w2c = fusion::eval::to_pose(&c2w).inverse();
    for size in &b.sizes {
        let (w, h) = size
            .split_once('x')
            .and_then(|(a, c)| Some((a.parse::<u32>().ok()?, c.parse::<u32>().ok()?)))
            .with_context(|| format!("--sizes: `{size}` is not WxH"))?;
        // 16384 × 16384 is the largest image the rasterizer's buffers address.
        if w == 0 || h == 0 || w.checked_mul(h).is_none_or(|p| p > 16384 * 16384) {
            bail!("--sizes: `{size}`: width and height must be positive and w·h at most 16384²");
        }
        let s = f64::from(w) / 300.0;
        let cam = Camera {
            width: w,
            height: h,
            fx: 150.0 * s,
            fy: 150.0 * s,
            cx: (f64::from(w) - 1.0) / 2.0,
            cy: (f64::from(h) - 1.0) / 2.0,
            world_to_camera: w2c,
        };
        cases.push((g.clone(), cam, size.clone()));
    }
    Ok(())
}

/// Median GPU times (ms) of one case: forward, backward, pose Jacobian; and the entries.
struct GpuTimes {
    fwd: f64,
    bwd: f64,
    jac: f64,
    entries: u32,
}

/// The benchmark's flags with the GPU rasterizer.
struct Bench<'a> {
    b: &'a RasterBench,
    ctx: &'a splat::gpu::GpuContext,
    r: &'a GpuRasterizer,
}

impl Bench<'_> {
    /// Measures and prints one case in mode `m` (its Eaa/Point ratio once both are in
    /// `point_cost`).
    fn case(
        &self,
        g: &Gaussians,
        cam: &Camera,
        size: &str,
        m: &str,
        point_cost: &mut std::collections::BTreeMap<(usize, String), f64>,
    ) -> anyhow::Result<()> {
        let (cam, n) = (*cam, g.len());
        let aa: AntiAliasing = m.parse().map_err(anyhow::Error::msg)?;
        let p = RasterParams {
            aa,
            ..Default::default()
        };
        // A configuration the device cannot hold is reported and skipped.
        let t = match self.gpu_times(g, &cam, &p) {
            Ok(t) => t,
            Err(e) => {
                println!("{n:>8} {size:>10} {m:>6}  does not fit the device: {e}");
                return Ok(());
            }
        };
        let (gf, gb, gj, entries) = (t.fwd, t.bwd, t.jac, t.entries);
        let (cf, cb) = self.cpu_times(g, &cam, &p)?;
        let fmt = |v: Option<f64>| {
            v.map(|x| format!("{x:.1} ms"))
                .unwrap_or_else(|| "skipped".into())
        };
        let ratio = match (cf, cb) {
            (Some(a), Some(c)) => format!("{:.2}x", (a + c) / (gf + gb)),
            _ => "-".into(),
        };
        println!(
            "{n:>8} {size:>10} {m:>6} {entries:>9} {gf:>7.1} ms {gb:>8.1} ms {gj:>8.1} ms {:>10} {:>11} {ratio:>8}",
            fmt(cf),
            fmt(cb)
        );
        if self.b.breakdown {
            self.breakdown(g, &cam, &p)?;
        }
        if !self.b.t_min.is_empty() {
            self.saturation(g, &cam, &p)?;
        }
        if aa == AntiAliasing::Point {
            point_cost.insert((n, size.to_string()), gf + gb);
        } else if aa == AntiAliasing::Eaa
            && let Some(pc) = point_cost.get(&(n, size.to_string()))
        {
            println!(
                "{n:>8} {size:>10}  Eaa/Point cost (fwd+bwd): {:.2}",
                (gf + gb) / pc
            );
        }
        Ok(())
    }

    /// The GPU forward, backward and pose Jacobian, `--repeat` times after a warm-up render.
    fn gpu_times(
        &self,
        g: &Gaussians,
        cam: &Camera,
        p: &RasterParams,
    ) -> Result<GpuTimes, splat::raster::gpu::GpuRasterError> {
        let (ctx, r) = (self.ctx, self.r);
        let np = (cam.width * cam.height) as usize;
        let d_rgb = vec![[1e-3f32; 3]; np];
        let zeros = vec![0.0f32; np];
        let (mut fwd, mut bwd, mut jac, mut entries) = (Vec::new(), Vec::new(), Vec::new(), 0);
        let _ = r.render(ctx, g, cam, p)?;
        for _ in 0..self.b.repeat.max(1) {
            let t = Instant::now();
            let (_, tm, state) = r.forward(ctx, g, cam, p, false)?;
            fwd.push(t.elapsed().as_secs_f64() * 1e3);
            entries = tm.entries;
            let t = Instant::now();
            r.backward(ctx, &state, &d_rgb, &zeros, &zeros)?;
            bwd.push(t.elapsed().as_secs_f64() * 1e3);
            let t = Instant::now();
            r.pose_jacobian(ctx, &state)?;
            jac.push(t.elapsed().as_secs_f64() * 1e3);
        }
        Ok(GpuTimes {
            fwd: median(fwd),
            bwd: median(bwd),
            jac: median(jac),
            entries,
        })
    }

    /// The CPU reference's forward and backward (ms), within `--cpu-budget` only.
    fn cpu_times(
        &self,
        g: &Gaussians,
        cam: &Camera,
        p: &RasterParams,
    ) -> anyhow::Result<(Option<f64>, Option<f64>)> {
        let np = (cam.width * cam.height) as usize;
        if (g.len() as f64) * (np as f64) > self.b.cpu_budget {
            return Ok((None, None));
        }
        let d_rgb = vec![[1e-3f32; 3]; np];
        let zeros = vec![0.0f32; np];
        let t = Instant::now();
        cpu::render(g, cam, p)?;
        let cf = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        cpu::backward(g, cam, p, &d_rgb, &zeros, &zeros)?;
        Ok((Some(cf), Some(t.elapsed().as_secs_f64() * 1e3)))
    }

    /// The composite at each `--t-min` beside the default threshold's (median of `--repeat`
    /// timed forward passes each), with the largest and the mean change of the image's colour
    /// (linear RGB) and α.
    fn saturation(&self, g: &Gaussians, cam: &Camera, p: &RasterParams) -> anyhow::Result<()> {
        let composite = |q: &RasterParams| -> anyhow::Result<(f64, splat::raster::RenderOutput)> {
            let mut times = Vec::new();
            let mut out = None;
            for _ in 0..self.b.repeat.max(1) {
                let (o, tm, _) = self.r.forward(self.ctx, g, cam, q, true)?;
                times.push(tm.raster_ms);
                out = Some(o);
            }
            let out = out.context("no forward pass ran")?;
            Ok((median(times), out))
        };
        let (base_ms, base) = composite(p)?;
        for &t in &self.b.t_min {
            let (ms, out) = composite(&RasterParams { t_min: t, ..*p })?;
            let (mut max_c, mut sum_c, mut max_a) = (0.0f32, 0.0f64, 0.0f32);
            for (i, (c, c0)) in out.rgb.iter().zip(&base.rgb).enumerate() {
                for k in 0..3 {
                    let d = (c[k] - c0[k]).abs();
                    max_c = max_c.max(d);
                    sum_c += f64::from(d);
                }
                max_a = max_a.max((out.alpha[i] - base.alpha[i]).abs());
            }
            println!(
                "{:>27} t_min {t:e}: composite {ms:.1} ms against {base_ms:.1} ms at {:e} ({:.2}x); colour change max {max_c:.4}, mean {:.5}; alpha change max {max_a:.4}",
                "",
                p.t_min,
                base_ms / ms.max(1e-9),
                sum_c / (3 * out.rgb.len().max(1)) as f64
            );
        }
        Ok(())
    }

    /// The stages of one forward pass, each waited for, and the compositing loop's rate.
    fn breakdown(&self, g: &Gaussians, cam: &Camera, p: &RasterParams) -> anyhow::Result<()> {
        let (_, tm, _) = self.r.forward(self.ctx, g, cam, p, true)?;
        println!(
            "{:>27} forward stages: project {:.1} ms, scan {:.1} ms, emit+sort {:.1} ms ({} dispatches), composite {:.1} ms, read-back {:.1} ms",
            "",
            tm.project_ms,
            tm.scan_ms,
            tm.sort_ms,
            tm.sort_dispatches,
            tm.raster_ms,
            tm.readback_ms
        );
        // Every pixel of a tile visits every entry of its tile: the compositing loop's rate
        // in (pixel, entry) pairs, most of them culled before the footprint.
        let tile = f64::from(splat::raster::gpu::TILE).powi(2);
        let pairs = f64::from(tm.entries) * tile;
        println!(
            "{:>27} compositing: {:.1} M (pixel, entry) pairs, {:.0} M pairs/s",
            "",
            pairs / 1e6,
            pairs / (tm.raster_ms.max(1e-9) * 1e3)
        );
        // The naive loop over the same entries (its first call compiles the kernel).
        self.r.render_naive_baseline(self.ctx, g, cam, p, false)?;
        let (_, nb) = self.r.render_naive_baseline(self.ctx, g, cam, p, true)?;
        println!(
            "{:>27} naive baseline (Point footprint on every pair, no culling, no saturation stop): composite {:.1} ms, {:.0} M pairs/s; the kernel's loop {:.2}x its time",
            "",
            nb.raster_ms,
            pairs / (nb.raster_ms.max(1e-9) * 1e3),
            tm.raster_ms / nb.raster_ms.max(1e-9)
        );
        Ok(())
    }
}

//! `mipslam bench`: benchmarks that print their figures with the problem size and a baseline
//! measured in the same run (a ratio is stable on a noisy machine; an absolute time is not).

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use splat::pgo::{self, LmParams, Robust};
use splat::spectral::{self, LanczosParams, WeightedGraph};
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `mipslam bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    what: BenchWhat,
}

#[derive(Debug, Subcommand)]
enum BenchWhat {
    /// Levenberg–Marquardt on g2o benchmark graphs, and the Fiedler value of a 10k-vertex graph.
    Pgo(PgoBench),
    /// Rasterizer forward and backward, WGSL (lavapipe or GPU) beside the CPU reference.
    Raster(RasterBench),
    /// 2D BP-SLAM on the reference implementation's own scenario and measurements, beside the
    /// reference's published figures and our filter in the reference's algorithmic mode.
    Radio(crate::cli::bench_radio::RadioBench),
    /// RSS fingerprinting on synthetic sequences: sweeps of grid spacing, shadowing σ, the
    /// number of base stations and k.
    Fingerprint(crate::cli::bench_radio::FingerprintBench),
    /// The .glb writer and reader on N Gaussians on room0's surfaces, beside the PLY writer.
    Export(ExportBench),
    /// Mutation fuzzing of every file reader (PLY, .glb, g2o, TUM, Replica, cam_params.json,
    /// depth PNG, the radio channel files, measurements, EXR, SLAM config and checkpoint):
    /// every input must give Ok or a clear error, never a panic, a hang or a memory blow-up.
    Fuzz(FuzzBench),
}

#[derive(Debug, Args)]
struct FuzzBench {
    /// Total time, seconds (shared evenly between the targets).
    #[arg(long, default_value_t = 60.0)]
    seconds: f64,
    /// Seed of the mutations.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Only the targets whose name contains this.
    #[arg(long)]
    only: Option<String>,
    /// Longest time one input may take, milliseconds.
    #[arg(long, default_value_t = 2000.0)]
    max_input_ms: f64,
    /// Largest peak resident memory of the process, MiB.
    #[arg(long, default_value_t = 2048)]
    max_rss_mib: u64,
    /// Folder for the seeds and any failing inputs (default: a temporary folder, kept only
    /// when something failed).
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct ExportBench {
    /// Gaussian counts.
    #[arg(long, value_delimiter = ',', default_value = "100000")]
    gaussians: Vec<usize>,
    /// Also write the largest map here (with one keyframe camera inside the room), e.g. for
    /// timing `mipslam view` on it.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct RasterBench {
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
}

#[derive(Debug, Args)]
struct PgoBench {
    /// Folder with the g2o files (sphere2500.g2o, parking-garage.g2o).
    #[arg(long, default_value = "../shared/datasets/g2o")]
    dir: PathBuf,
    /// GTSAM's results on the same files, from `python3 splat/benches/gtsam_pgo.py DIR OUT`
    /// (OUT/gtsam.json and OUT/gtsam_*.g2o), printed beside ours in both objectives.
    #[arg(long)]
    gtsam: Option<PathBuf>,
    /// Vertices of the synthetic graph for the Fiedler benchmark.
    #[arg(long, default_value_t = 10_000)]
    fiedler_vertices: usize,
}

/// Runs `mipslam bench`.
pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    match args.what {
        BenchWhat::Pgo(b) => bench_pgo(&b),
        BenchWhat::Raster(b) => bench_raster(&b),
        BenchWhat::Radio(b) => crate::cli::bench_radio::run(&b),
        BenchWhat::Fingerprint(b) => crate::cli::bench_radio::run_fingerprint(&b),
        BenchWhat::Export(b) => bench_export(&b),
        BenchWhat::Fuzz(b) => bench_fuzz(&b),
    }
}

fn bench_fuzz(b: &FuzzBench) -> anyhow::Result<()> {
    anyhow::ensure!(
        b.seconds.is_finite() && b.seconds > 0.0,
        "--seconds must be a positive number"
    );
    let tmp;
    let out = match &b.out {
        Some(o) => o.clone(),
        None => {
            tmp = tempfile_dir()?;
            tmp.clone()
        }
    };
    let t0 = Instant::now();
    let targets = fusion::fuzz::targets(&out.join("seeds"))?;
    println!(
        "fuzz: {} targets, seeds made in {:.1} s; {:.0} s in all, seed {}; failing inputs go to {}",
        targets.len(),
        t0.elapsed().as_secs_f64(),
        b.seconds,
        b.seed,
        out.display()
    );
    println!("| target | seed bytes | inputs | accepted | refused | slowest (ms) | failures |");
    println!("|---|---|---|---|---|---|---|");
    let opts = fusion::fuzz::FuzzOptions {
        seconds: b.seconds,
        seed: b.seed,
        max_input_ms: b.max_input_ms,
        max_rss_mib: b.max_rss_mib,
        only: b.only.clone(),
        out: out.join("failures"),
    };
    let seed_bytes: std::collections::HashMap<&str, usize> =
        targets.iter().map(|t| (t.name, t.seed.len())).collect();
    let reports = fusion::fuzz::run(&targets, &opts, |r| {
        println!(
            "| {} | {} | {} | {} | {} | {:.1} | {} |",
            r.target,
            seed_bytes.get(r.target.as_str()).copied().unwrap_or(0),
            r.inputs,
            r.accepted,
            r.refused,
            r.slowest_ms,
            r.failures.len()
        );
    })?;
    let failures: Vec<&fusion::fuzz::Failure> =
        reports.iter().flat_map(|r| r.failures.iter()).collect();
    for r in &reports {
        for e in &r.sample_errors {
            println!(
                "fuzz: {} refused e.g.: {}",
                r.target,
                e.lines().next().unwrap_or("")
            );
        }
    }
    let total: u64 = reports.iter().map(|r| r.inputs).sum();
    let peak = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .map(|l| l.trim_start_matches("VmHWM:").trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    println!(
        "fuzz: {total} inputs in {:.1} s, {} failure(s), peak resident memory {peak}",
        t0.elapsed().as_secs_f64(),
        failures.len()
    );
    if failures.is_empty() {
        if b.out.is_none() {
            let _ = std::fs::remove_dir_all(&out);
        }
        return Ok(());
    }
    for f in &failures {
        println!("fuzz: {} {}: {}", f.kind, f.input.display(), f.message);
    }
    anyhow::bail!(
        "{} failing input(s), kept in {}",
        failures.len(),
        out.display()
    )
}

/// A fresh folder under the system's temporary directory.
fn tempfile_dir() -> anyhow::Result<PathBuf> {
    let d = std::env::temp_dir().join(format!(
        "mipslam-fuzz-{}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0)
    ));
    std::fs::create_dir_all(&d)?;
    Ok(d)
}

fn bench_export(b: &ExportBench) -> anyhow::Result<()> {
    use fusion::glb::{SourceFrame, read, write};
    println!(
        "| Gaussians | .glb write | bytes/Gaussian | .glb read | PLY write (baseline) | PLY bytes/Gaussian |"
    );
    println!("|---|---|---|---|---|---|");
    let mut last = None;
    for &n in &b.gaussians {
        // The raster benchmark's map: Gaussians on room0's surfaces seen from its first camera.
        let (g, c2w) = room_gaussians(n)?;
        let scene = write::MapScene {
            gaussians: g.clone(),
            frame: SourceFrame::ZUpWorld,
            polylines: Vec::new(),
            cameras: vec![write::KeyframeCamera {
                name: "keyframe/000000".into(),
                frame: 0,
                c2w,
                intrinsics: datasets_synth::Intrinsics::replica_scaled(0.25),
            }],
            markers: Vec::new(),
            walls: Vec::new(),
            extras: serde_json::Map::new(),
        };
        let median = |f: &mut dyn FnMut() -> f64| {
            let mut t: Vec<f64> = (0..3).map(|_| f()).collect();
            t.sort_by(f64::total_cmp);
            t[1]
        };
        let mut bytes = Vec::new();
        let tw = median(&mut || {
            let s = Instant::now();
            bytes = write::write(&scene).unwrap_or_default();
            s.elapsed().as_secs_f64()
        });
        if bytes.is_empty() {
            bail!("the .glb writer failed on the synthetic room");
        }
        let tr = median(&mut || {
            let s = Instant::now();
            let ok = read::read(&bytes).is_ok();
            if ok {
                s.elapsed().as_secs_f64()
            } else {
                f64::NAN
            }
        });
        let mut ply = Vec::new();
        let tp = median(&mut || {
            let s = Instant::now();
            ply = splat::ply::write(&g);
            s.elapsed().as_secs_f64()
        });
        println!(
            "| {n} | {:.3} s | {:.1} | {:.3} s | {:.3} s | {:.1} |",
            tw,
            bytes.len() as f64 / n as f64,
            tr,
            tp,
            ply.len() as f64 / n as f64
        );
        last = Some(bytes);
    }
    println!(
        "(.glb at SH degree 0, float attributes: POSITION 12 + ROTATION 16 + SCALE 12 + OPACITY 4 + SH0 12 + COLOR_0 16 bytes, plus the JSON)"
    );
    if let (Some(path), Some(bytes)) = (&b.out, last) {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        datasets_synth::files::write_atomic(path, &bytes)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

fn bench_pgo(b: &PgoBench) -> anyhow::Result<()> {
    let files = ["sphere2500.g2o", "parking-garage.g2o"];
    let gtsam_json: Option<serde_json::Value> = match &b.gtsam {
        Some(dir) => {
            let p = dir.join("gtsam.json");
            let text = std::fs::read_to_string(&p).with_context(|| {
                format!(
                    "reading {} (run splat/benches/gtsam_pgo.py first)",
                    p.display()
                )
            })?;
            Some(serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))?)
        }
        None => None,
    };
    println!(
        "Objectives: g2o = chi2 of [t, q_xyz] (g2o's, what the files mean); logmap = chi2 of [t, Log R] (GTSAM's; its reported error is half of it). Both under the file's information."
    );
    println!(
        "| file | solver | minimises | iterations | seconds | chi2 g2o | chi2 logmap | stop |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for name in files {
        let path = b.dir.join(name);
        if !path.is_file() {
            bail!(
                "{} not found (set --dir to the folder holding the g2o benchmarks)",
                path.display()
            );
        }
        let graph = super::pgo::read_graph(&path, Robust::None)?;
        for objective in [pgo::Objective::G2o, pgo::Objective::LogMap] {
            // Median of 3 runs, as the GTSAM script does (the machine's timing noise is ±30 %).
            let mut runs = Vec::new();
            for _ in 0..3 {
                let mut g = graph.clone();
                let r = pgo::optimize(
                    &mut g,
                    &LmParams {
                        objective,
                        ..Default::default()
                    },
                )?;
                runs.push((r, g));
            }
            runs.sort_by(|a, b| a.0.seconds.total_cmp(&b.0.seconds));
            let (r, g) = &runs[1];
            println!(
                "| {name} | mipslam LM (median of 3) | {objective:?} | {} | {:.3} | {:.4} | {:.4} | {} |",
                r.iterations,
                r.seconds,
                g.chi2(),
                g.chi2_with(pgo::Objective::LogMap),
                r.stop
            );
        }
        // Baseline in the same run: the same solver redoing the symbolic analysis every iteration.
        let mut g2 = graph.clone();
        let cold = pgo::optimize(
            &mut g2,
            &LmParams {
                reuse_symbolic: false,
                ..Default::default()
            },
        )?;
        println!(
            "| {name} | mipslam LM, symbolic analysis every iteration (baseline) | G2o | {} | {:.3} | {:.4} | {:.4} | {} |",
            cold.iterations,
            cold.seconds,
            g2.chi2(),
            g2.chi2_with(pgo::Objective::LogMap),
            cold.stop
        );
        if let (Some(dir), Some(j)) = (&b.gtsam, &gtsam_json) {
            let sol = dir.join(format!("gtsam_{name}"));
            let gs = super::pgo::read_graph(&sol, Robust::None)?;
            let e = &j[name];
            // GTSAM writes the solution's vertices with the input's edges: same objectives.
            println!(
                "| {name} | GTSAM {} LM (median of 3, same machine, splat/benches/gtsam_pgo.py) | LogMap | {} | {:.3} | {:.4} | {:.4} | relative/absolute error decrease 1e-5 |",
                j["gtsam_version"].as_str().unwrap_or("?"),
                e["iterations"],
                e["seconds_median_of_3"].as_f64().unwrap_or(f64::NAN),
                gs.chi2(),
                gs.chi2_with(pgo::Objective::LogMap),
            );
        }
    }
    // Fiedler value of a large pose-graph-like graph: a random walk with odometry links to the
    // next 3 keyframes and loop closures between nearby revisits.
    let n = b.fiedler_vertices;
    let g = synthetic_graph(n);
    let t = Instant::now();
    let f = spectral::fiedler_lanczos(&g, &LanczosParams::default()).context("Lanczos")?;
    let lanczos_s = t.elapsed().as_secs_f64();
    println!(
        "bench fiedler: {n} vertices, {} edges: lambda2 {:.6e} by shift-invert Lanczos in {:.3} s ({} solves)",
        g.edges.len(),
        f.value,
        lanczos_s,
        f.iterations
    );
    let m = 1000.min(n);
    let small = synthetic_graph(m);
    let t = Instant::now();
    let fd = spectral::fiedler_dense(&small)?;
    let dense_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let fl = spectral::fiedler_lanczos(&small, &LanczosParams::default())?;
    let lanczos_small = t.elapsed().as_secs_f64();
    println!(
        "bench fiedler baseline: {m} vertices: dense {:.3} s vs Lanczos {:.3} s ({:.1}x), |lambda2 difference| {:.1e}",
        dense_s,
        lanczos_small,
        dense_s / lanczos_small.max(1e-12),
        (fd.value - fl.value).abs()
    );
    Ok(())
}

/// A deterministic pose-graph-like weighted graph with n vertices.
pub fn synthetic_graph(n: usize) -> WeightedGraph {
    let mut edges = Vec::new();
    for i in 0..n {
        for k in 1..=3 {
            if i + k < n {
                edges.push((i, i + k, 1.0 / k as f64));
            }
        }
    }
    // Revisits: the walk comes back every 500 keyframes.
    let mut i = 500;
    while i < n {
        for k in (0..20).step_by(5) {
            edges.push((i + k.min(n - 1 - i), k, 0.5));
        }
        i += 500;
    }
    WeightedGraph { n, edges }
}

/// Gaussians on the surfaces of room0 seen from one camera: positions from the ground-truth
/// depth of a 300×170 view (random pixels, sub-pixel jitter), colours from its image, σ about
/// 1.5 px at 300×170, random orientation, anisotropy and opacity. Deterministic.
fn room_gaussians(n: usize) -> anyhow::Result<(splat::gaussians::Gaussians, glam::DMat4)> {
    let scene = datasets_synth::Scene::preset("room0", 1)?;
    let poses = datasets_synth::trajectory::generate(&scene, 1, 1, &Default::default())?;
    let c2w = poses[0];
    let k = datasets_synth::Intrinsics::replica_scaled(0.25);
    let view = datasets_synth::render(
        &scene,
        &k,
        &c2w,
        &datasets_synth::RenderOptions {
            spp: 1,
            seed: 1,
            jitter: false,
        },
    );
    let pose = fusion::eval::to_pose(&c2w);
    let mut s = 12345u64;
    let mut rnd = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 11) as f64) / (1u64 << 53) as f64
    };
    let mut g = splat::gaussians::Gaussians::default();
    for _ in 0..n {
        let (u, v) = (rnd() * f64::from(k.width), rnd() * f64::from(k.height));
        let i = (v as usize).min(k.height as usize - 1) * k.width as usize
            + (u as usize).min(k.width as usize - 1);
        let z = f64::from(view.depth[i]);
        let pc =
            nalgebra::Point3::from(splat::raster::back_project(k.fx, k.fy, k.cx, k.cy, u, v, z));
        let pw = pose * pc;
        let sigma = 1.5 * z / k.fx;
        let an = 1.0 + 3.0 * rnd();
        let ls = [
            (sigma * an).ln() as f32,
            (sigma).ln() as f32,
            (sigma / an).ln() as f32,
        ];
        let q = [
            rnd() as f32 - 0.5,
            rnd() as f32 - 0.5,
            rnd() as f32 - 0.5,
            rnd() as f32 - 0.5,
        ];
        g.push(
            [pw.x as f32, pw.y as f32, pw.z as f32],
            ls,
            q,
            (4.0 * rnd() - 1.0) as f32,
            view.rgb[i],
        );
    }
    Ok((g, c2w))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn bench_raster(b: &RasterBench) -> anyhow::Result<()> {
    use splat::raster::{AntiAliasing, Camera, RasterParams, cpu, gpu::GpuRasterizer};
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
    let mut cases: Vec<(splat::gaussians::Gaussians, Camera, String)> = Vec::new();
    if let (Some(map), Some(seq)) = (&b.map, &b.sequence) {
        let g = super::render::read_map(map)?;
        let seq = datasets_synth::Sequence::open(seq)?;
        let fr = seq.frames.get(b.frame).with_context(|| {
            format!("--frame {}: the sequence has {} frames", b.frame, seq.len())
        })?;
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
    }
    let synthetic = if b.map.is_some() {
        &[][..]
    } else {
        &b.gaussians[..]
    };
    for &n in synthetic {
        let (g, c2w) = room_gaussians(n)?;
        let w2c = fusion::eval::to_pose(&c2w).inverse();
        for size in &b.sizes {
            let (w, h) = size
                .split_once('x')
                .and_then(|(a, c)| Some((a.parse::<u32>().ok()?, c.parse::<u32>().ok()?)))
                .with_context(|| format!("--sizes: `{size}` is not WxH"))?;
            // 16384 × 16384 is the largest image the rasterizer's buffers address.
            if w == 0 || h == 0 || w.checked_mul(h).is_none_or(|p| p > 16384 * 16384) {
                bail!(
                    "--sizes: `{size}`: width and height must be positive and w·h at most 16384²"
                );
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
    }
    for (g, cam, size) in &cases {
        let (cam, n) = (*cam, g.len());
        let (w, h) = (cam.width, cam.height);
        let np = (w * h) as usize;
        let d_rgb = vec![[1e-3f32; 3]; np];
        let zeros = vec![0.0f32; np];
        for m in &b.modes {
            let aa: AntiAliasing = m.parse().map_err(anyhow::Error::msg)?;
            let p = RasterParams {
                aa,
                ..Default::default()
            };
            let (mut fwd, mut bwd, mut jac, mut entries) = (Vec::new(), Vec::new(), Vec::new(), 0);
            // A configuration the device cannot hold is reported and skipped.
            let measured = (|| -> Result<(), splat::raster::gpu::GpuRasterError> {
                let _ = r.render(&ctx, g, &cam, &p)?;
                for _ in 0..b.repeat.max(1) {
                    let t = Instant::now();
                    let (_, tm, state) = r.forward(&ctx, g, &cam, &p, false)?;
                    fwd.push(t.elapsed().as_secs_f64() * 1e3);
                    entries = tm.entries;
                    let t = Instant::now();
                    r.backward(&ctx, &state, &d_rgb, &zeros, &zeros)?;
                    bwd.push(t.elapsed().as_secs_f64() * 1e3);
                    let t = Instant::now();
                    r.pose_jacobian(&ctx, &state)?;
                    jac.push(t.elapsed().as_secs_f64() * 1e3);
                }
                Ok(())
            })();
            if let Err(e) = measured {
                println!("{n:>8} {size:>10} {m:>6}  does not fit the device: {e}");
                continue;
            }
            let (gf, gb, gj) = (median(fwd), median(bwd), median(jac));
            let (cf, cb) = if (n as f64) * (np as f64) <= b.cpu_budget {
                let t = Instant::now();
                cpu::render(g, &cam, &p)?;
                let cf = t.elapsed().as_secs_f64() * 1e3;
                let t = Instant::now();
                cpu::backward(g, &cam, &p, &d_rgb, &zeros, &zeros)?;
                (Some(cf), Some(t.elapsed().as_secs_f64() * 1e3))
            } else {
                (None, None)
            };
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
            if b.breakdown {
                let (_, tm, _) = r.forward(&ctx, g, &cam, &p, true)?;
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
                // Every pixel of a tile visits every entry of its tile: the compositing
                // loop's rate in (pixel, entry) pairs, most of them culled before the
                // footprint.
                let tile = f64::from(splat::raster::gpu::TILE).powi(2);
                println!(
                    "{:>27} compositing: {:.1} M (pixel, entry) pairs, {:.0} M pairs/s",
                    "",
                    f64::from(tm.entries) * tile / 1e6,
                    f64::from(tm.entries) * tile / (tm.raster_ms.max(1e-9) * 1e3)
                );
            }
            if aa == AntiAliasing::Point {
                point_cost.insert((n, size.clone()), gf + gb);
            } else if aa == AntiAliasing::Eaa
                && let Some(pc) = point_cost.get(&(n, size.clone()))
            {
                println!(
                    "{n:>8} {size:>10}  Eaa/Point cost (fwd+bwd): {:.2}",
                    (gf + gb) / pc
                );
            }
        }
    }
    Ok(())
}

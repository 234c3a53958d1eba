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
}

#[derive(Debug, Args)]
struct PgoBench {
    /// Folder with the g2o files (sphere2500.g2o, parking-garage.g2o).
    #[arg(long, default_value = "../shared/datasets/g2o")]
    dir: PathBuf,
    /// Vertices of the synthetic graph for the Fiedler benchmark.
    #[arg(long, default_value_t = 10_000)]
    fiedler_vertices: usize,
}

/// Runs `mipslam bench`.
pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    match args.what {
        BenchWhat::Pgo(b) => bench_pgo(&b),
    }
}

fn bench_pgo(b: &PgoBench) -> anyhow::Result<()> {
    let files = ["sphere2500.g2o", "parking-garage.g2o"];
    for name in files {
        let path = b.dir.join(name);
        if !path.is_file() {
            bail!(
                "{} not found (set --dir to the folder holding the g2o benchmarks)",
                path.display()
            );
        }
        let graph = super::pgo::read_graph(&path, Robust::None)?;
        let (v, e) = (graph.vertices.len(), graph.edges.len());
        let mut g = graph.clone();
        let r = pgo::optimize(&mut g, &LmParams::default())?;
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
            "bench pgo {name}: {v} vertices, {e} edges, {} unknowns, {} nnz(H upper): {} iterations ({} accepted), {:.3} s total, {:.1} ms/iter; chi2 {:.6e} -> {:.6e} ({}); baseline without symbolic reuse {:.3} s ({:.2}x)",
            r.unknowns,
            r.nonzeros,
            r.iterations,
            r.accepted,
            r.seconds,
            1e3 * r.seconds / r.iterations.max(1) as f64,
            r.initial_chi2,
            r.final_chi2,
            r.stop,
            cold.seconds,
            cold.seconds / r.seconds.max(1e-12)
        );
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

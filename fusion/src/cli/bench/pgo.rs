//! `mipslam bench pgo`: Levenberg–Marquardt on the g2o benchmark graphs (beside the same
//! solver without symbolic reuse, and GTSAM's results when given), and the Fiedler value of a
//! large synthetic graph by Lanczos beside the dense solver.

use anyhow::{Context, bail};
use clap::Args;
use splat::pgo::{self, LmParams, Robust};
use splat::spectral::{self, LanczosParams, WeightedGraph};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, Args)]
pub(super) struct PgoBench {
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

pub(super) fn bench_pgo(b: &PgoBench) -> anyhow::Result<()> {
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
        let graph = crate::cli::pgo::read_graph(&path, Robust::None)?;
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
            let gs = crate::cli::pgo::read_graph(&sol, Robust::None)?;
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

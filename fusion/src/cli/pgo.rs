//! `mipslam pgo`: optimise a g2o pose graph (SE(3) or SE(2); optionally with the spectral
//! connectivity check of SA-PGO) and write the result as g2o in the same dimension. Files from
//! public collections are read as g2o and GTSAM read them (non-SPD information repaired with a
//! warning, duplicate edges kept, several components each anchored), and a file without initial
//! values gets an odometry or chordal initialisation.

use anyhow::{Context, bail};
use clap::Args;
use splat::pgo::{self, LmParams, Robust, g2o};
use std::path::{Path, PathBuf};

/// Arguments of `mipslam pgo`.
#[derive(Debug, Args)]
pub struct PgoArgs {
    /// Input pose graph (g2o: VERTEX_SE3:QUAT / EDGE_SE3:QUAT, or VERTEX_SE2 / EDGE_SE2).
    input: PathBuf,
    /// Where to write the optimised graph (g2o).
    #[arg(long)]
    out: PathBuf,
    /// Robust kernel on every edge: none, huber:DELTA or cauchy:C.
    #[arg(long, default_value = "none")]
    robust: String,
    /// Iteration limit of Levenberg–Marquardt.
    #[arg(long, default_value_t = 100)]
    max_iterations: usize,
    /// Rotation error minimised: g2o (the quaternion vector, what SE(3) g2o files mean), logmap
    /// (the rotation vector, as GTSAM applies the file's information; what SE(2) files mean), or
    /// auto (g2o for SE(3) files, logmap for SE(2)).
    #[arg(long, default_value = "auto")]
    objective: String,
    /// Initial values: file (the file's own), odometry (poses composed along a spanning tree of
    /// the edges), chordal (rotations first, then translations, by linear least squares), or
    /// auto (the file's, unless all its poses are the same: then chordal).
    #[arg(long, default_value = "auto")]
    init: String,
    /// Refuse information matrices that are not positive definite (default: repair them to the
    /// nearest SPD matrix, with a warning naming the lines).
    #[arg(long)]
    strict: bool,
    /// Run the spectral connectivity check (SA-PGO) first and weight edges by spectral confidence.
    #[arg(long)]
    spectral: bool,
    /// Threshold of the connectivity check on κ = λ₂ / λ₂(evenly weighted chain of the same
    /// size): 1 is as connected as a fully trusted odometry chain, whatever the graph's size.
    #[arg(long, default_value_t = 0.8)]
    tau: f64,
}

/// Parses `none`, `huber:1.0`, `cauchy:2`.
pub fn parse_robust(s: &str) -> anyhow::Result<Robust> {
    let (kind, value) = s.split_once(':').unwrap_or((s, ""));
    let v = || -> anyhow::Result<f64> {
        let x: f64 = value
            .parse()
            .with_context(|| format!("--robust {s}: bad parameter"))?;
        if !(x.is_finite() && x > 0.0) {
            bail!("--robust {s}: the parameter must be positive");
        }
        Ok(x)
    };
    Ok(match kind {
        "none" => Robust::None,
        "huber" => Robust::Huber(v()?),
        "cauchy" => Robust::Cauchy(v()?),
        _ => bail!("--robust {s}: expected none, huber:DELTA or cauchy:C"),
    })
}

/// Reads a g2o file with a clear error naming it.
pub fn read_graph(path: &Path, robust: Robust) -> anyhow::Result<pgo::PoseGraph> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    g2o::read(&text, robust).with_context(|| format!("parsing {}", path.display()))
}

/// Reads a g2o file with options, printing its warnings (each naming the file).
pub fn read_graph_with(
    path: &Path,
    opts: &g2o::ReadOptions,
) -> anyhow::Result<(pgo::PoseGraph, g2o::ReadReport)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let (g, report) =
        g2o::read_with(&text, opts).with_context(|| format!("parsing {}", path.display()))?;
    for w in &report.warnings {
        eprintln!("warning: {}: {w}", path.display());
    }
    Ok((g, report))
}

/// Runs `mipslam pgo`.
pub fn run(args: PgoArgs) -> anyhow::Result<()> {
    let robust = parse_robust(&args.robust)?;
    let (mut graph, read) = read_graph_with(
        &args.input,
        &g2o::ReadOptions {
            robust,
            strict: args.strict,
        },
    )?;
    let objective = match args.objective.as_str() {
        "auto" if read.planar => pgo::Objective::LogMap,
        "auto" => pgo::Objective::G2o,
        o => o.parse().map_err(anyhow::Error::msg)?,
    };
    let same = pgo::init::all_same_pose(&graph);
    let init = match args.init.as_str() {
        "auto" if same => {
            eprintln!(
                "warning: {}: all {} vertices start at the same pose (no initial values): chordal initialisation (--init file keeps them)",
                args.input.display(),
                graph.vertices.len()
            );
            "chordal"
        }
        "auto" => "file",
        other => other,
    };
    match init {
        "file" => {}
        "odometry" => pgo::init::init_odometry(&mut graph),
        "chordal" => pgo::init::init_chordal(&mut graph).context("chordal initialisation")?,
        other => bail!("--init {other}: expected auto, file, odometry or chordal"),
    }
    let comps = pgo::init::components(&graph);
    if comps.len() > 1 {
        eprintln!(
            "warning: {}: the edges form {} disconnected components (missing odometry edges?), of {} vertices; each is anchored at its first vertex",
            args.input.display(),
            comps.len(),
            comps
                .iter()
                .map(|c| c.len().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let params = LmParams {
        max_iterations: args.max_iterations,
        objective,
        ..Default::default()
    };
    println!(
        "pgo: {} vertices, {} edges ({}), init {init}, minimising the {objective:?} objective",
        graph.vertices.len(),
        graph.edges.len(),
        if read.planar { "SE(2)" } else { "SE(3)" }
    );
    if args.spectral {
        let sp = splat::spectral::SaPgoParams {
            tau: args.tau,
            ..Default::default()
        };
        // A file carries no sensor data to verify new loop closures with, so candidates across
        // the Fiedler cut are reported, not added.
        let (lm, conn) = splat::spectral::sa_pgo(&mut graph, &sp, &params, &mut |_, _, _| None)?;
        for line in &conn.log {
            println!("sa-pgo: {line}");
        }
        match lm {
            Some(r) => print_report(&r),
            None => println!(
                "sa-pgo: graph not optimised (kappa {:.3} below tau {}; lambda2 {:.3e})",
                conn.lambda_after / conn.reference,
                args.tau,
                conn.lambda_after
            ),
        }
    } else {
        let r = pgo::optimize(&mut graph, &params)?;
        print_report(&r);
    }
    let text = if read.planar {
        g2o::write_se2(&graph)
    } else {
        g2o::write(&graph)
    };
    datasets_synth::files::write_atomic(&args.out, text.as_bytes())?;
    println!("pgo: wrote {}", args.out.display());
    Ok(())
}

/// Prints the one-line LM summary.
pub fn print_report(r: &pgo::LmReport) {
    println!("pgo: {}", report_line(r));
}

/// The LM summary: problem size, iterations, time, χ² and why it stopped.
pub fn report_line(r: &pgo::LmReport) -> String {
    format!(
        "{} unknowns, {} nonzeros, gauge held at vertex {}; {} iterations ({} accepted) in {:.3} s ({:.1} ms/iter); chi2 {:.6e} -> {:.6e}; stop: {}",
        r.unknowns,
        r.nonzeros,
        if r.gauge_held.is_empty() {
            "none (fixed vertices or priors anchor it)".to_string()
        } else {
            r.gauge_held
                .iter()
                .map(|v| v.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        },
        r.iterations,
        r.accepted,
        r.seconds,
        1e3 * r.seconds / r.iterations.max(1) as f64,
        r.initial_chi2,
        r.final_chi2,
        r.stop
    )
}

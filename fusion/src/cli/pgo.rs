//! `mipslam pgo`: optimise a g2o SE(3) pose graph (optionally with the spectral connectivity
//! check of SA-PGO) and write the result as g2o.

use anyhow::{Context, bail};
use clap::Args;
use splat::pgo::{self, LmParams, Robust, g2o};
use std::path::{Path, PathBuf};

/// Arguments of `mipslam pgo`.
#[derive(Debug, Args)]
pub struct PgoArgs {
    /// Input pose graph (g2o, VERTEX_SE3:QUAT / EDGE_SE3:QUAT).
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
    /// Run the spectral connectivity check (SA-PGO) first and weight edges by spectral confidence.
    #[arg(long)]
    spectral: bool,
    /// Fiedler-value threshold of the connectivity check.
    #[arg(long, default_value_t = 1e-4)]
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

/// Runs `mipslam pgo`.
pub fn run(args: PgoArgs) -> anyhow::Result<()> {
    let robust = parse_robust(&args.robust)?;
    let mut graph = read_graph(&args.input, robust)?;
    let params = LmParams {
        max_iterations: args.max_iterations,
        ..Default::default()
    };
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
                "sa-pgo: graph not optimised (lambda2 {:.3e} below tau {:.1e})",
                conn.lambda_after, args.tau
            ),
        }
    } else {
        let r = pgo::optimize(&mut graph, &params)?;
        print_report(&r);
    }
    datasets_synth::files::write_atomic(&args.out, g2o::write(&graph).as_bytes())?;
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
        "{} unknowns, {} nonzeros; {} iterations ({} accepted) in {:.3} s ({:.1} ms/iter); chi2 {:.6e} -> {:.6e}; stop: {}",
        r.unknowns,
        r.nonzeros,
        r.iterations,
        r.accepted,
        r.seconds,
        1e3 * r.seconds / r.iterations.max(1) as f64,
        r.initial_chi2,
        r.final_chi2,
        r.stop
    )
}

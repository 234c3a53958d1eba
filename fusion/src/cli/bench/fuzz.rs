//! `mipslam bench fuzz`: mutation fuzzing of every file reader ([`fusion::fuzz`]), one table
//! row per target, the failing inputs kept.

use clap::Args;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, Args)]
pub(super) struct FuzzBench {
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

pub(super) fn bench_fuzz(b: &FuzzBench) -> anyhow::Result<()> {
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

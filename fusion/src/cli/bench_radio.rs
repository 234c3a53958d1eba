//! `mipslam bench radio`: the 2D BP-SLAM filter on the reference implementation's own scenario
//! and measurements, beside the reference's published figures and our filter in the reference's
//! algorithmic mode; over several filter seeds; and on fresh draws of the scenario's measurements
//! with the scenario's own statistics (the robustness table).

use anyhow::Context;
use clap::Args;
use radio::bp::BpParams;
use radio::scenario::{RunSummary, Scenario};
use std::path::PathBuf;

/// Arguments of `mipslam bench radio`.
#[derive(Debug, Args)]
pub struct RadioBench {
    /// Folder with scenario.json and reference_results.json.
    #[arg(long, default_value = "../shared/datasets/bp-slam-2d")]
    dir: PathBuf,
    /// Particles per belief (default: the filter's own default).
    #[arg(long)]
    particles: Option<usize>,
    /// Steps (the scenario has 900).
    #[arg(long, default_value_t = 900)]
    steps: usize,
    /// Skip the reference-mode baseline run.
    #[arg(long)]
    no_baseline: bool,
    /// Filter seeds 1..=K on the given measurements; the table gives the mean over them.
    #[arg(long, default_value_t = 1)]
    seeds: u64,
    /// Also run the default configuration on N fresh draws of the measurements (same
    /// trajectory, VAs and statistics), one row per draw.
    #[arg(long, default_value_t = 0)]
    draws: u64,
    /// Seed of the first draw (draws use seeds S, S+1, ...).
    #[arg(long, default_value_t = 1)]
    draw_seed: u64,
    /// Override a filter parameter of the default configuration, e.g. `--param
    /// agent_message_samples=1` (repeatable; names as in `BpParams`).
    #[arg(long = "param", value_name = "NAME=VALUE")]
    params: Vec<String>,
}

/// A draw is lost when the agent ends further than this from the truth, metres.
const LOST_AGENT_M: f64 = 0.5;
/// A true VA is found when a detected VA of its PA lies within this distance, metres.
const FOUND_VA_M: f64 = 0.5;

/// Applies `NAME=VALUE` overrides to `p` (values as JSON: numbers, booleans, null).
fn apply_overrides(p: &BpParams, overrides: &[String]) -> anyhow::Result<BpParams> {
    let mut map = serde_json::Map::new();
    for o in overrides {
        let (name, value) = o
            .split_once('=')
            .with_context(|| format!("--param {o}: expected NAME=VALUE"))?;
        let parsed: serde_json::Value = serde_json::from_str(value)
            .with_context(|| format!("--param {o}: {value:?} is not a number or boolean"))?;
        map.insert(name.to_string(), parsed);
    }
    fusion::overrides::with_overrides(p, &map, "--param")
}

/// OSPA per PA in the reference's convention: c, p, against all true VAs including the PA, with
/// the (known) PA among the estimates.
fn reference_ospa(summary: &RunSummary, scenario: &Scenario) -> Vec<f64> {
    scenario
        .vas
        .iter()
        .enumerate()
        .map(|(j, truth)| {
            let mut est: Vec<glam::DVec3> = vec![scenario.pas[j]];
            est.extend(summary.final_vas[j].iter().map(|p| glam::DVec3::from(*p)));
            radio::metrics::ospa(&est, truth, 10.0, 1.0)
        })
        .collect()
}

/// Per PA: how many true VAs (PA excluded) have a detected VA within [`FOUND_VA_M`].
fn found_vas(summary: &RunSummary, scenario: &Scenario) -> Vec<usize> {
    scenario
        .vas
        .iter()
        .enumerate()
        .map(|(j, truth)| {
            truth[1..]
                .iter()
                .filter(|t| {
                    summary.final_vas[j]
                        .iter()
                        .any(|e| glam::DVec3::from(*e).distance(**t) < FOUND_VA_M)
                })
                .count()
        })
        .collect()
}

fn sorted(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    v
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn round3(v: &[f64]) -> Vec<f64> {
    v.iter().map(|x| (x * 1000.0).round() / 1000.0).collect()
}

/// The figures of one configuration over `seeds` filter seeds.
struct Figures {
    ms_median: f64,
    ms_mean: f64,
    err_mean: f64,
    err_median: f64,
    rmse: f64,
    last: f64,
    max: f64,
    detected: Vec<usize>,
    ospa: Vec<f64>,
    rmse_per_seed: Vec<f64>,
}

fn figures(scenario: &Scenario, p: &BpParams, steps: usize, seeds: u64) -> anyhow::Result<Figures> {
    let mut runs = Vec::new();
    for seed in 1..=seeds {
        let p = BpParams { seed, ..p.clone() };
        let r = radio::scenario::run(scenario, &p, Some(steps), [10.0, 1.0])?;
        let ospa = reference_ospa(&r, scenario);
        runs.push((r, ospa));
    }
    let avg =
        |f: &dyn Fn(&RunSummary) -> f64| mean(&runs.iter().map(|(r, _)| f(r)).collect::<Vec<_>>());
    let npa = scenario.pas.len();
    Ok(Figures {
        ms_median: avg(&|r| r.step_ms_median),
        ms_mean: avg(&|r| r.step_ms_mean),
        err_mean: avg(&|r| r.mean),
        err_median: avg(&|r| {
            let e = sorted(r.errors.clone());
            e[e.len() / 2]
        }),
        rmse: avg(&|r| r.rmse),
        last: avg(&|r| r.last),
        max: avg(&|r| sorted(r.errors.clone()).last().copied().unwrap_or(0.0)),
        detected: runs[0].0.detected.iter().map(|d| d + 1).collect(),
        ospa: (0..npa)
            .map(|j| mean(&runs.iter().map(|(_, o)| o[j]).collect::<Vec<_>>()))
            .collect(),
        rmse_per_seed: runs.iter().map(|(r, _)| r.rmse).collect(),
    })
}

const HEADER: [&str; 9] = [
    "ms/step",
    "(mean)",
    "err mean",
    "median",
    "rmse",
    "final",
    "max",
    "VAs (with PA)",
    "MiB",
];

fn print_header() {
    println!(
        "{:<34} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>10} {:>16} {:>9}",
        "",
        HEADER[0],
        HEADER[1],
        HEADER[2],
        HEADER[3],
        HEADER[4],
        HEADER[5],
        HEADER[6],
        HEADER[7],
        HEADER[8]
    );
}

/// Runs `mipslam bench radio`.
pub fn run(b: &RadioBench) -> anyhow::Result<()> {
    let path = b.dir.join("scenario.json");
    let particles = b.particles.unwrap_or(BpParams::default().particles);
    let (scenario, params) = radio::scenario::load_reference(&path, particles)
        .with_context(|| format!("loading {}", path.display()))?;
    let params = apply_overrides(&params, &b.params)?;
    let reference: Option<serde_json::Value> =
        std::fs::read_to_string(b.dir.join("reference_results.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
    let steps = b.steps.min(scenario.trajectory.len());
    println!(
        "BP-SLAM 2D, reference scenario: {} PAs, {} true VAs (with PAs), {steps} steps, {} particles, filter seeds 1..={}{}",
        scenario.pas.len(),
        scenario.vas.iter().map(Vec::len).sum::<usize>(),
        params.particles,
        b.seeds,
        if b.params.is_empty() {
            String::new()
        } else {
            format!(", overrides {}", b.params.join(" "))
        }
    );
    print_header();
    let mut configs = vec![("mipslam", params.clone())];
    if !b.no_baseline {
        configs.push(("mipslam, reference mode", params.clone().reference_mode()));
    }
    for (name, p) in &configs {
        let f = figures(&scenario, p, steps, b.seeds)?;
        println!(
            "{:<34} {:>9.1} {:>9.1} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>10.4} {:>16} {:>9.0}",
            name,
            f.ms_median,
            f.ms_mean,
            f.err_mean,
            f.err_median,
            f.rmse,
            f.last,
            f.max,
            format!("{:?}", f.detected),
            crate::cli::radio::peak_rss_mib().unwrap_or(f64::NAN),
        );
        println!(
            "{:<34} OSPA(c=10, p=1, with PA) final {:?}{}",
            "",
            round3(&f.ospa),
            if b.seeds > 1 {
                format!("; RMSE per seed {:?}", round3(&f.rmse_per_seed))
            } else {
                String::new()
            }
        );
    }
    if let Some(r) = reference {
        print_reference(&r);
    }
    println!(
        "(peak memory is the process's high-water mark after each run; the reference's is its own process)"
    );
    if b.draws > 0 {
        run_draws(b, &scenario, &params, steps)?;
    }
    Ok(())
}

fn print_reference(r: &serde_json::Value) {
    for key in ["100k_particles_900_steps", "10k_particles_200_steps"] {
        let v = &r[key];
        if v.is_null() {
            continue;
        }
        let f = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "{:<34} {:>9.1} {:>9.1} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>10.4} {:>16} {:>9.0}",
            format!("reference (Octave), {key}"),
            f("time_per_step_median_s") * 1e3,
            f("time_per_step_mean_s") * 1e3,
            f("agent_err_mean"),
            f("agent_err_median"),
            f("agent_err_rmse"),
            f("agent_err_final"),
            f("agent_err_max"),
            v["detected_va_final"].to_string(),
            f("peak_rss_MiB"),
        );
        println!(
            "{:<34} OSPA(c=10, p=1, with PA) final {}",
            "", v["ospa_final"]
        );
    }
}

/// The robustness table: the default configuration (filter seed 1) on fresh draws.
fn run_draws(
    b: &RadioBench,
    scenario: &Scenario,
    params: &BpParams,
    steps: usize,
) -> anyhow::Result<()> {
    let stats = scenario
        .stats
        .context("the scenario file does not state its measurement statistics")?;
    println!();
    println!(
        "Fresh draws: range σ {} m, P_d {}, Poisson({}) clutter on [0, {}] m, reported variances {} / {} m² (true / clutter); lost = final agent error ≥ {LOST_AGENT_M} m or a true VA without a detected VA within {FOUND_VA_M} m",
        stats.range_std,
        stats.detection_probability,
        stats.clutter_mean,
        stats.max_distance,
        stats.var_true,
        stats.var_clutter
    );
    println!(
        "{:>6} {:>9} {:>9} {:>9} {:>9} {:>14} {:>18} {:>6}",
        "draw", "ms/step", "rmse", "final", "max", "VAs found", "OSPA (with PA)", "lost"
    );
    let mut rmses = Vec::new();
    let mut lost = 0;
    for d in 0..b.draws {
        let seed = b.draw_seed + d;
        let draw = scenario.redraw(&stats, seed);
        let r = radio::scenario::run(&draw, params, Some(steps), [10.0, 1.0])?;
        let found = found_vas(&r, &draw);
        let all_found = found.iter().zip(&draw.vas).all(|(f, t)| *f == t.len() - 1);
        let max = sorted(r.errors.clone()).last().copied().unwrap_or(0.0);
        let is_lost = r.last >= LOST_AGENT_M || !all_found;
        lost += usize::from(is_lost);
        rmses.push(r.rmse);
        println!(
            "{:>6} {:>9.1} {:>9.4} {:>9.4} {:>9.4} {:>14} {:>18} {:>6}",
            seed,
            r.step_ms_mean,
            r.rmse,
            r.last,
            max,
            format!(
                "{:?}/{:?}",
                found,
                draw.vas.iter().map(|t| t.len() - 1).collect::<Vec<_>>()
            ),
            format!("{:?}", round3(&reference_ospa(&r, &draw))),
            if is_lost { "LOST" } else { "" }
        );
    }
    let s = sorted(rmses.clone());
    println!(
        "{} draws: agent RMSE mean {:.4} m, median {:.4}, worst {:.4}; {lost} lost",
        b.draws,
        mean(&rmses),
        s[s.len() / 2],
        s.last().copied().unwrap_or(0.0)
    );
    Ok(())
}

/// Arguments of `mipslam bench fingerprint`.
#[derive(Debug, Args)]
pub struct FingerprintBench {
    /// Synthetic sequences with a radio/ folder (one column each).
    #[arg(required = true)]
    seqs: Vec<PathBuf>,
    /// Grid spacings swept, metres (the others at their defaults).
    #[arg(long, value_delimiter = ',', default_value = "0.1,0.25,0.5,1")]
    spacings: Vec<f64>,
    /// Shadowing σ swept, dB.
    #[arg(long, value_delimiter = ',', default_value = "0,2,4,8")]
    shadowing: Vec<f64>,
    /// Neighbour counts swept.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16")]
    k: Vec<usize>,
    /// Shadowing seeds averaged per setting.
    #[arg(long, default_value_t = 3)]
    seeds: u64,
}

/// Runs `mipslam bench fingerprint`: one-at-a-time sweeps of grid spacing, shadowing σ, the
/// number of base stations (1..=the sequence's) and k around the defaults (0.25 m, 4 dB, all
/// base stations, k 4 weighted), the agent RMSE of each sequence in a column.
pub fn run_fingerprint(b: &FingerprintBench) -> anyhow::Result<()> {
    use fusion::radio_baselines::{FingerprintOptions, fingerprint};
    struct Seq {
        name: String,
        scene: datasets_synth::scene::Scene,
        ds: datasets_synth::radio::RadioDataset,
        poses: Vec<glam::DMat4>,
    }
    let mut seqs = Vec::new();
    for path in &b.seqs {
        let seq = datasets_synth::Sequence::open(path)
            .with_context(|| format!("opening {}", path.display()))?;
        let scene = seq
            .scene()?
            .with_context(|| format!("{}: no scene.json", path.display()))?;
        let ds = datasets_synth::radio::RadioDataset::read(path)
            .with_context(|| format!("{}: no readable radio/ folder", path.display()))?;
        seqs.push(Seq {
            name: path.file_name().map_or_else(
                || path.display().to_string(),
                |n| n.to_string_lossy().into(),
            ),
            poses: seq
                .poses()
                .with_context(|| format!("{}: no ground-truth poses", path.display()))?,
            scene,
            ds,
        });
    }
    let base = FingerprintOptions::default();
    println!(
        "RSS fingerprinting, agent RMSE [m], mean of {} shadowing seeds; defaults: spacing {} m, σ {} dB, all base stations, k {} weighted",
        b.seeds, base.spacing, base.shadowing_db, base.k
    );
    print!("{:<28}", "setting");
    for s in &seqs {
        print!(" {:>16}", s.name);
    }
    println!(" {:>12}", "survey pts");
    let max_bs = seqs
        .iter()
        .map(|s| s.ds.config.base_stations.len())
        .max()
        .unwrap_or(1);
    let mut rows: Vec<(String, FingerprintOptions)> = Vec::new();
    for &sp in &b.spacings {
        rows.push((
            format!("spacing {sp} m"),
            FingerprintOptions {
                spacing: sp,
                ..base
            },
        ));
    }
    for &sh in &b.shadowing {
        rows.push((
            format!("shadowing {sh} dB"),
            FingerprintOptions {
                shadowing_db: sh,
                ..base
            },
        ));
    }
    for n in 1..=max_bs {
        rows.push((
            format!("{n} base station(s)"),
            FingerprintOptions {
                base_stations: Some(n),
                ..base
            },
        ));
    }
    for &k in &b.k {
        rows.push((format!("k {k} weighted"), FingerprintOptions { k, ..base }));
        rows.push((
            format!("k {k} plain"),
            FingerprintOptions {
                k,
                weighted: false,
                ..base
            },
        ));
    }
    for (label, opts) in rows {
        print!("{label:<28}");
        let mut points = 0;
        for s in &seqs {
            let nbs = s.ds.config.base_stations.len();
            if opts.base_stations.is_some_and(|n| n > nbs) {
                print!(" {:>16}", "-");
                continue;
            }
            let mut rmse = Vec::new();
            for seed in 1..=b.seeds {
                let r = fingerprint(
                    &s.scene,
                    &s.ds,
                    &s.poses,
                    &FingerprintOptions { seed, ..opts },
                )?;
                points = r.grid_points;
                rmse.push(r.agent_rmse);
            }
            print!(" {:>16.3}", mean(&rmse));
        }
        println!(" {points:>12}");
    }
    Ok(())
}

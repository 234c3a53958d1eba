//! `mipslam radio`: multipath-based SLAM on a sequence's radio channel. Measurements come from
//! the MPC extractor run on the simulated CFR (`--extract`, the default), from the true paths
//! plus noise (`--true-mpcs`), or from a measurement file (`--measurements`, the format of
//! `radio::measurement`). Writes `radio_map.json`, `traj_radio_tum.txt`, `measurements.json`,
//! `metrics.json`, `timings.json` and `plots/radio_top.png` into the run directory.

use crate::cli::progress_bar;
use anyhow::{Context, bail};
use clap::Args;
use datasets_synth::radio::RadioDataset;
use fusion::radio_run::{
    RadioMetrics, RunOptions, evaluate, extracted_measurements, extraction_stats, rotation_of,
    run_filter, true_path_measurements, true_vas,
};
use glam::DMat4;
use radio::BpParams;
use radio::measurement::{Measurements, write_atomic};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `mipslam radio`.
#[derive(Debug, Args)]
pub struct RadioArgs {
    /// Sequence folder with a `radio/` channel simulation (written by `mipslam synth`).
    pub(crate) seq: PathBuf,
    /// Run directory to write.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Particles per belief.
    #[arg(long)]
    particles: Option<usize>,
    /// Measurements from the true paths plus noise instead of the extractor.
    #[arg(long, conflicts_with = "measurements")]
    true_mpcs: bool,
    /// Measurements from a file (mipslam-radio-measurements JSON) instead of the extractor.
    #[arg(long)]
    measurements: Option<PathBuf>,
    /// With --true-mpcs: standard deviation of the distance noise, metres.
    #[arg(long, default_value_t = 0.01)]
    true_range_std: f64,
    /// With --true-mpcs: standard deviation of the angle noise, degrees.
    #[arg(long, default_value_t = 1.0)]
    true_angle_std_deg: f64,
    /// Noise on the true camera orientation given to the filter, degrees (per axis, per frame;
    /// a visual tracker's orientation error is of this order or below).
    #[arg(long, default_value_t = 0.5)]
    orientation_noise_deg: f64,
    /// Extractor: false-alarm probability per frame and base station.
    #[arg(long, default_value_t = 1e-3)]
    pfa: f64,
    /// Only the first N frames.
    #[arg(long)]
    pub(crate) frames: Option<usize>,
    /// Filter parameters (JSON object with any BpParams fields; the rest default to
    /// BpParams::indoor_3d).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Radius of the uniform position prior around the first true position, metres.
    #[arg(long, default_value_t = 0.3)]
    prior_radius: f64,
    /// Frames excluded from the "after convergence" agent RMSE.
    #[arg(long, default_value_t = 20)]
    pub(crate) skip: usize,
    /// True VAs visible in fewer frames are not counted in the map metrics.
    #[arg(long, default_value_t = 30)]
    min_visible: usize,
    /// OSPA / GOSPA cut-off, metres.
    #[arg(long, default_value_t = 1.0)]
    ospa_c: f64,
    /// OSPA / GOSPA order.
    #[arg(long, default_value_t = 2.0)]
    ospa_p: f64,
    /// Seed of the measurement and orientation noise and of the filter.
    #[arg(long, default_value_t = 1)]
    pub(crate) seed: u64,
    /// The method: MP-SLAM (the BP filter) or the RSS fingerprinting baseline.
    #[arg(long, value_enum, default_value_t = Method::MpSlam)]
    pub(crate) method: Method,
    /// Fingerprinting: survey grid spacing, metres.
    #[arg(long, default_value_t = 0.25)]
    pub(crate) grid_spacing: f64,
    /// Fingerprinting: log-normal shadowing σ on every surveyed and measured power, dB.
    #[arg(long, default_value_t = 4.0)]
    pub(crate) shadowing_db: f64,
    /// Fingerprinting: neighbours in RSS space.
    #[arg(long, default_value_t = 4)]
    pub(crate) knn: usize,
    /// Fingerprinting: the plain mean of the k neighbours instead of inverse-distance weights.
    #[arg(long)]
    pub(crate) unweighted: bool,
    /// Fingerprinting: only the first N base stations of the sequence.
    #[arg(long)]
    pub(crate) base_stations: Option<usize>,
}

/// Which radio positioning method `mipslam radio` runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Method {
    /// Multipath-based SLAM: belief propagation over the agent and the virtual anchors.
    MpSlam,
    /// RSS fingerprinting: an offline radio map on a grid and kNN matching in RSS space.
    Fingerprint,
}

/// Reads the filter parameters: indoor_3d defaults overridden by the fields of a JSON file.
pub fn read_params(path: Option<&Path>) -> anyhow::Result<BpParams> {
    let Some(path) = path else {
        return Ok(BpParams::indoor_3d());
    };
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let user: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let Some(u) = user.as_object() else {
        bail!(
            "{}: expected a JSON object of filter parameters",
            path.display()
        );
    };
    with_overrides(&BpParams::indoor_3d(), u, &path.display().to_string())
}

/// `base` with the fields of `overrides` replaced, each by its `BpParams` name; an unknown
/// name or a value of the wrong type is refused, naming `source`.
pub fn with_overrides(
    base: &BpParams,
    overrides: &serde_json::Map<String, serde_json::Value>,
    source: &str,
) -> anyhow::Result<BpParams> {
    let serde_json::Value::Object(mut merged) = serde_json::to_value(base)? else {
        bail!("internal: BpParams does not serialise to an object");
    };
    for (k, v) in overrides {
        if !merged.contains_key(k) {
            bail!(
                "{source}: unknown parameter {k:?} (known: {})",
                merged.keys().cloned().collect::<Vec<_>>().join(", ")
            );
        }
        merged.insert(k.clone(), v.clone());
    }
    serde_json::from_value(serde_json::Value::Object(merged))
        .with_context(|| format!("{source}: bad parameter value"))
}

/// `mipslam radio SEQ --out RUN` with every other flag at its default.
pub fn default_args(seq: &Path, out: &Path) -> anyhow::Result<RadioArgs> {
    #[derive(clap::Parser)]
    struct Wrapper {
        #[command(flatten)]
        args: RadioArgs,
    }
    use clap::Parser;
    let (seq, out) = (seq.as_os_str(), out.as_os_str());
    Ok(Wrapper::try_parse_from([std::ffi::OsStr::new("radio"), seq, "--out".as_ref(), out])?.args)
}

/// Runs `mipslam radio` and returns its metrics.
pub fn run(args: RadioArgs) -> anyhow::Result<()> {
    if args.method == Method::Fingerprint {
        return crate::cli::fingerprint::run(&args);
    }
    run_with_metrics(args).map(|_| ())
}

/// Runs `mipslam radio`, returning the metrics it wrote.
pub fn run_with_metrics(args: RadioArgs) -> anyhow::Result<RadioMetrics> {
    if args.method == Method::Fingerprint {
        bail!("internal: run_with_metrics is MP-SLAM's; fingerprinting has its own metrics");
    }
    let t_all = Instant::now();
    let seq = datasets_synth::Sequence::open(&args.seq)
        .with_context(|| format!("opening {}", args.seq.display()))?;
    let poses: Vec<DMat4> = seq.poses().with_context(|| {
        format!(
            "{}: the radio run needs ground-truth poses (orientation input, metrics)",
            args.seq.display()
        )
    })?;
    let ds = RadioDataset::read(&args.seq).with_context(|| {
        format!(
            "{}: no readable radio/ folder (synthesise the sequence with radio, the default of `mipslam synth`)",
            args.seq.display()
        )
    })?;
    let mut params = read_params(args.config.as_deref())?;
    if let Some(n) = args.particles {
        params.particles = n;
    }
    params.seed = args.seed;
    let t_meas = Instant::now();
    let (mut meas, source) = if let Some(path) = &args.measurements {
        (
            Measurements::read(path)?,
            format!("file {}", path.display()),
        )
    } else if args.true_mpcs {
        (
            true_path_measurements(
                &ds,
                &poses,
                args.true_range_std,
                args.true_angle_std_deg.to_radians(),
                args.seed,
            ),
            format!(
                "true paths + noise (σ_d {} m, σ_angle {}°)",
                args.true_range_std, args.true_angle_std_deg
            ),
        )
    } else {
        let mp = radio::mpc::MpcParams {
            pfa: args.pfa,
            ..Default::default()
        };
        (
            extracted_measurements(&ds, &poses, &mp, args.frames)?,
            format!("MPC extractor on the CFR (pfa {} per frame)", args.pfa),
        )
    };
    let meas_s = t_meas.elapsed().as_secs_f64();
    if let Some(n) = args.frames {
        meas.frames.truncate(n);
    }
    let extraction = (args.measurements.is_none()).then(|| extraction_stats(&meas, &ds));
    if let Some(x) = &extraction {
        for o in &x.orders {
            eprintln!(
                "radio: order {} paths: detected {:.3} of {}, distance RMSE {:.2} cm, az {:.2}°, el {:.2}°",
                o.order,
                o.detection_rate,
                o.true_paths,
                100.0 * o.distance_rmse,
                o.az_rmse_deg,
                o.el_rmse_deg
            );
        }
        eprintln!(
            "radio: {:.1} components per frame, {:.2} false per frame ({:.2} s)",
            x.components_per_frame, x.false_per_frame, meas_s
        );
    }
    // The orientation input: true rotation (the file's when given), perturbed in run_filter.
    for (i, f) in meas.frames.iter_mut().enumerate() {
        if f.orientation.is_none() {
            f.orientation = poses.get(i).map(rotation_of);
        }
    }
    std::fs::create_dir_all(args.out.join("plots"))
        .with_context(|| format!("creating {}", args.out.display()))?;
    meas.write(&args.out.join("measurements.json"))?;
    let opts = RunOptions {
        params: params.clone(),
        prior_radius: args.prior_radius,
        orientation_noise: args.orientation_noise_deg.to_radians(),
        seed: args.seed,
    };
    let n = meas.frames.len();
    eprintln!(
        "radio: {} frames, {} base station(s), {} particles, measurements: {source}",
        n,
        meas.anchors.len(),
        params.particles
    );
    let bar = progress_bar(n as u64, "radio");
    let t_filter = Instant::now();
    let filter = run_filter(&meas, &poses, &opts, |i, rep| {
        bar.set_position(i as u64 + 1);
        if i % 10 == 0 {
            let err = glam::DVec3::from(rep.position).distance(poses[i].w_axis.truncate());
            bar.set_message(format!("radio: error {:.3} m, VAs {:?}", err, rep.detected));
        }
    })?;
    bar.finish_and_clear();
    let filter_s = t_filter.elapsed().as_secs_f64();
    let truth = true_vas(&ds, args.min_visible);
    let mut metrics = evaluate(
        &filter,
        &poses,
        &truth,
        args.min_visible,
        args.skip,
        args.ospa_c,
        args.ospa_p,
    );
    metrics.particles = params.particles;
    write_run(
        &args.out,
        &ds,
        &meas,
        &filter,
        &poses,
        &truth,
        &metrics,
        &params,
        &source,
        extraction.as_ref(),
    )?;
    let timings = json!({
        "measurements_s": meas_s,
        "filter_s": filter_s,
        "step_ms_median": metrics.step_ms_median,
        "step_ms_mean": metrics.step_ms_mean,
        "total_s": t_all.elapsed().as_secs_f64(),
        "peak_rss_mib": peak_rss_mib(),
    });
    write_atomic(
        &args.out.join("timings.json"),
        serde_json::to_string_pretty(&timings)?.as_bytes(),
    )?;
    print_summary(&metrics);
    println!("wrote {}", args.out.display());
    Ok(metrics)
}

/// Peak resident memory of this process (Linux `VmHWM`), MiB.
pub fn peak_rss_mib() -> Option<f64> {
    status_mib("VmHWM:")
}

/// Resident memory of this process now, MiB (Linux; None elsewhere).
pub fn rss_mib() -> Option<f64> {
    status_mib("VmRSS:")
}

fn status_mib(key: &str) -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with(key))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

fn print_summary(m: &RadioMetrics) {
    println!(
        "agent RMSE {:.3} m (after frame {}: {:.3} m, max {:.3} m) over {} frames",
        m.agent_rmse, m.skip, m.agent_rmse_after_skip, m.agent_max_after_skip, m.frames
    );
    println!(
        "VA map: {} detected, {} true (visible ≥ {} frames); OSPA(c={}, p={}) {:.3} m, first order {:.3} m; GOSPA {:.3} (missed {}, false {})",
        m.detected,
        m.true_vas,
        m.min_visible,
        m.ospa_c,
        m.ospa_p,
        m.ospa,
        m.ospa_first_order,
        m.gospa.distance,
        m.gospa.missed,
        m.gospa.false_
    );
    let fo: Vec<String> = m
        .first_order
        .iter()
        .map(|f| match f.error {
            Some(e) => format!("VA{} {:.3} m", f.id, e),
            None => format!("VA{} missed", f.id),
        })
        .collect();
    println!("first-order VAs: {}", fo.join(", "));
    println!(
        "{:.2} ms per step median ({:.2} mean) at {} particles",
        m.step_ms_median, m.step_ms_mean, m.particles
    );
}

#[allow(clippy::too_many_arguments)]
fn write_run(
    dir: &Path,
    ds: &RadioDataset,
    meas: &Measurements,
    filter: &fusion::radio_run::FilterRun,
    poses: &[DMat4],
    truth: &[fusion::radio_run::TrueVa],
    metrics: &RadioMetrics,
    params: &BpParams,
    source: &str,
    extraction: Option<&fusion::radio_run::ExtractionStats>,
) -> anyhow::Result<()> {
    let bounds = fusion::radio_baselines::peb_per_frame(ds, &poses[..metrics.agent_error.len()]);
    let peb = fusion::radio_baselines::peb_summary(&bounds, &metrics.agent_error);
    println!(
        "position error bound: RMS {:.2} cm over the frames ({} unbounded); agent RMSE / PEB {:.1}",
        100.0 * peb.peb_rms,
        peb.unbounded_frames,
        peb.rmse_over_peb
    );
    write_atomic(
        &dir.join("plots").join("peb.png"),
        &fusion::radio_baselines::error_and_peb_plot(
            "MP-SLAM agent error and the position error bound",
            &meas.frames.iter().map(|f| f.timestamp).collect::<Vec<_>>(),
            &metrics.agent_error,
            &peb,
        ),
    )?;
    // radio_map.json: every PVA above the pruning threshold, flagged when detected.
    let thr = params.detection_threshold;
    let vas: Vec<serde_json::Value> = filter
        .pvas
        .iter()
        .filter(|v| !v.is_pa)
        .map(|v| {
            json!({
                "pa": meas.anchors[v.pa].id,
                "id": v.id,
                "position": v.position,
                "covariance": v.covariance,
                "existence": v.existence,
                "detected": v.existence > thr,
                "born_frame": meas.frames.get(v.born).map(|f| f.frame),
            })
        })
        .collect();
    let map = json!({
        "format": "mipslam-radio-map",
        "version": 1,
        "frame": "world (the sequence's ground-truth frame), metres",
        "anchors": meas.anchors.iter().map(|a| json!({"id": a.id, "position": a.position.to_array()})).collect::<Vec<_>>(),
        "detection_threshold": thr,
        "vas": vas,
    });
    write_atomic(
        &dir.join("radio_map.json"),
        serde_json::to_string_pretty(&map)?.as_bytes(),
    )?;
    // Trajectory (TUM): estimated position, the orientation the filter was given.
    let mut tum = String::from(
        "# mipslam radio: timestamp tx ty tz qx qy qz qw (orientation = filter input)\n",
    );
    for ((f, r), q) in meas
        .frames
        .iter()
        .zip(&filter.reports)
        .zip(&filter.orientations)
    {
        let p = r.position;
        tum.push_str(&datasets_synth::dataset::tum_record(
            f.timestamp,
            p,
            [q.x, q.y, q.z, q.w],
        ));
        tum.push('\n');
    }
    write_atomic(&dir.join("traj_radio_tum.txt"), tum.as_bytes())?;
    let out = json!({
        "protocol": {
            "agent": "Euclidean error of the filter's weighted-mean position against the ground-truth camera centre, per frame; RMSE over all frames and after the first `skip` frames. No alignment: the radio map is in the world frame of the base stations.",
            "map": format!("the detected VAs (existence > {thr}) at the end against the true VAs (PAs excluded) visible in ≥ {} frames, coincident order-2 VAs merged; OSPA and GOSPA (α = 2) with cut-off c = {} m and order p = {}", metrics.min_visible, metrics.ospa_c, metrics.ospa_p),
            "measurements": source,
        },
        "params": params,
        "metrics": metrics,
        "extraction": extraction,
        "peb": &peb,
        "true_vas": truth,
    });
    write_atomic(
        &dir.join("metrics.json"),
        serde_json::to_string_pretty(&out)?.as_bytes(),
    )?;
    let png = top_view(ds, filter, poses, truth);
    write_atomic(&dir.join("plots").join("radio_top.png"), &png)?;
    Ok(())
}

/// Top view (x right, y up) with a legend: walls (grey), true trajectory (black), estimate
/// (red), true VAs (black crosses), detected VAs (red crosses), base stations (blue squares).
fn top_view(
    ds: &RadioDataset,
    filter: &fusion::radio_run::FilterRun,
    poses: &[DMat4],
    truth: &[fusion::radio_run::TrueVa],
) -> Vec<u8> {
    use fusion::eval::plot::{self, Mark, Series};
    let mut series: Vec<Series> = Vec::new();
    for s in &ds.surfaces {
        if s.normal[2].abs() > 0.5 {
            continue;
        }
        let mut c: Vec<(f64, f64)> = s.corners.iter().map(|c| (c[0], c[1])).collect();
        if let Some(&first) = c.first() {
            c.push(first);
        }
        series.push(Series::line("walls", c, [150, 150, 150]));
    }
    let n = filter.reports.len();
    series.push(Series::line(
        "true trajectory",
        poses[..n]
            .iter()
            .map(|p| (p.w_axis.x, p.w_axis.y))
            .collect(),
        plot::COLORS[0],
    ));
    series.push(Series::line(
        "radio estimate",
        filter
            .reports
            .iter()
            .map(|r| (r.position[0], r.position[1]))
            .collect(),
        plot::COLORS[1],
    ));
    series.push(Series {
        label: Some("true VAs".into()),
        points: truth
            .iter()
            .map(|t| (t.position[0], t.position[1]))
            .collect(),
        color: plot::COLORS[0],
        mark: Mark::Cross,
    });
    if let Some(d) = filter.detected_over_time.last() {
        series.push(Series {
            label: Some("detected VAs".into()),
            points: d.iter().map(|v| (v.position[0], v.position[1])).collect(),
            color: plot::COLORS[1],
            mark: Mark::Cross,
        });
    }
    series.push(Series {
        label: Some("base stations".into()),
        points: ds
            .config
            .base_stations
            .iter()
            .map(|b| (b.position[0], b.position[1]))
            .collect(),
        color: plot::COLORS[2],
        mark: Mark::Square,
    });
    plot::png(&plot::chart(
        &plot::Chart {
            title: "Radio SLAM, top view: trajectory and virtual anchors",
            x_label: "x [m]",
            y_label: "y [m]",
            equal_aspect: true,
            log_y: false,
        },
        &series,
        900,
        900,
    ))
}

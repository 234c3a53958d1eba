//! The radio MP-SLAM run on a sequence's radio channel ([`crate::radio_run`]). Measurements
//! come from the MPC extractor run on the simulated CFR (the default), from the true paths
//! plus noise, or from a measurement file (the format of `radio::measurement`). Writes
//! `radio_map.json`, `traj_radio_tum.txt`, `measurements.json`, `metrics.json`,
//! `timings.json`, `plots/radio_top.png` and `plots/peb.png` into the run directory, and,
//! unless turned off, the wall-image VA map `wall_map.json` ([`filter_va_map`]: the walls the
//! filter's VAs propose, placed by the channel, and their mirror images tested in every
//! frame's channel response).

use super::memory::peak_rss_mib;
use crate::radio_run::{
    ExtractionStats, FilterRun, RadioMetrics, RunOptions, TrueVa, WallMapMetrics, evaluate,
    extracted_measurements, extraction_stats, filter_va_map, radio_extractor, rotation_of,
    run_filter, true_path_measurements, true_vas,
};
use crate::va_map::{PlaneSource, VaMap, VaMapConfig};
use anyhow::{Context, bail};
use datasets_synth::files::write_atomic;
use datasets_synth::radio::RadioDataset;
use glam::DMat4;
use radio::BpParams;
use radio::measurement::Measurements;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What a radio MP-SLAM run is given (`mipslam radio`'s flags).
#[derive(Debug, Clone)]
pub struct RadioOptions {
    /// Sequence folder with a `radio/` channel simulation.
    pub seq: PathBuf,
    /// Run directory to write.
    pub out: PathBuf,
    /// Particles per belief (overrides the parameters).
    pub particles: Option<usize>,
    /// Measurements from the true paths plus noise instead of the extractor.
    pub true_mpcs: bool,
    /// Measurements from a file instead of the extractor.
    pub measurements: Option<PathBuf>,
    /// With `true_mpcs`: standard deviation of the distance noise, metres.
    pub true_range_std: f64,
    /// With `true_mpcs`: standard deviation of the angle noise, degrees.
    pub true_angle_std_deg: f64,
    /// Noise on the true camera orientation given to the filter, degrees.
    pub orientation_noise_deg: f64,
    /// Extractor: false-alarm probability per frame and base station.
    pub pfa: f64,
    /// Only the first N frames.
    pub frames: Option<usize>,
    /// Filter parameters (JSON object with any BpParams fields over BpParams::indoor_3d).
    pub config: Option<PathBuf>,
    /// Radius of the uniform position prior around the first true position, metres.
    pub prior_radius: f64,
    /// Half width per axis of the uniform velocity prior about rest, m/s.
    pub prior_speed: f64,
    /// Frames excluded from the "after convergence" agent RMSE.
    pub skip: usize,
    /// True VAs visible in fewer frames are not counted in the map metrics.
    pub min_visible: usize,
    /// OSPA / GOSPA cut-off, metres.
    pub ospa_c: f64,
    /// OSPA / GOSPA order.
    pub ospa_p: f64,
    /// Seed of the measurement and orientation noise and of the filter.
    pub seed: u64,
    /// Build the wall-image VA map ([`filter_va_map`]: `wall_map.json`) after the filter.
    pub wall_map: bool,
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
    crate::overrides::with_overrides(&BpParams::indoor_3d(), u, &path.display().to_string())
}

/// The sequence's ground-truth poses and its radio channel.
fn open_inputs(args: &RadioOptions) -> anyhow::Result<(Vec<DMat4>, RadioDataset)> {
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
    Ok((poses, ds))
}

/// The measurements and a sentence saying where they came from.
fn measurements(
    args: &RadioOptions,
    ds: &RadioDataset,
    poses: &[DMat4],
) -> anyhow::Result<(Measurements, String)> {
    Ok(if let Some(path) = &args.measurements {
        (
            Measurements::read(path)?,
            format!("file {}", path.display()),
        )
    } else if args.true_mpcs {
        (
            true_path_measurements(
                ds,
                poses,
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
            extracted_measurements(ds, poses, &mp, args.frames)?,
            format!("MPC extractor on the CFR (pfa {} per frame)", args.pfa),
        )
    })
}

fn print_extraction(x: &ExtractionStats, meas_s: f64) {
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

/// Runs the BP filter over `meas` with a progress bar; returns it and its seconds.
fn filter(
    meas: &Measurements,
    poses: &[DMat4],
    opts: &RunOptions,
    source: &str,
) -> anyhow::Result<(FilterRun, f64)> {
    let n = meas.frames.len();
    eprintln!(
        "radio: {} frames, {} base station(s), {} particles, measurements: {source}",
        n,
        meas.anchors.len(),
        opts.params.particles
    );
    let bar = super::progress_bar(n as u64, "radio");
    let t_filter = Instant::now();
    let filter = run_filter(meas, poses, opts, |i, rep| {
        bar.set_position(i as u64 + 1);
        if i % 10 == 0 {
            let err = glam::DVec3::from(rep.position).distance(poses[i].w_axis.truncate());
            bar.set_message(format!("radio: error {:.3} m, VAs {:?}", err, rep.detected));
        }
    })?;
    bar.finish_and_clear();
    Ok((filter, t_filter.elapsed().as_secs_f64()))
}

/// Runs radio MP-SLAM, writing the run directory; returns the metrics. `say` gets the line it
/// prints on standard output as it goes (the position error bound).
pub fn run(args: &RadioOptions, say: &mut dyn FnMut(&str)) -> anyhow::Result<RadioMetrics> {
    let t_all = Instant::now();
    let (poses, ds) = open_inputs(args)?;
    let mut params = read_params(args.config.as_deref())?;
    if let Some(n) = args.particles {
        params.particles = n;
    }
    params.seed = args.seed;
    let t_meas = Instant::now();
    let (mut meas, source) = measurements(args, &ds, &poses)?;
    let meas_s = t_meas.elapsed().as_secs_f64();
    if let Some(n) = args.frames {
        meas.frames.truncate(n);
    }
    let extraction = (args.measurements.is_none()).then(|| extraction_stats(&meas, &ds));
    if let Some(x) = &extraction {
        print_extraction(x, meas_s);
    }
    // The orientation input: true rotation (the file's when given), perturbed in run_filter.
    for (i, f) in meas.frames.iter_mut().enumerate() {
        if f.orientation.is_none() {
            f.orientation = poses.get(i).map(rotation_of);
        }
    }
    std::fs::create_dir_all(args.out.join("plots"))
        .with_context(|| format!("creating {}", args.out.display()))?;
    let meas_path = args.out.join("measurements.json");
    write_atomic(&meas_path, meas.to_json().as_bytes())
        .with_context(|| meas_path.display().to_string())?;
    let opts = RunOptions {
        params: params.clone(),
        prior_radius: args.prior_radius,
        prior_speed: args.prior_speed,
        orientation_noise: args.orientation_noise_deg.to_radians(),
        seed: args.seed,
    };
    let (filter, filter_s) = filter(&meas, &poses, &opts, &source)?;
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
    let wall_map = if args.wall_map {
        let t = Instant::now();
        eprintln!(
            "radio: wall-image VA map (the filter's walls and their images tested in the channel)"
        );
        let mp = radio::mpc::MpcParams {
            pfa: args.pfa,
            ..Default::default()
        };
        let ex = radio_extractor(&ds, &mp)?;
        let map = filter_va_map(&ds, &meas, &filter, &ex, &VaMapConfig::default())?;
        metrics.wall_map = Some(WallMapMetrics::score(
            &map,
            &truth,
            args.ospa_c,
            args.ospa_p,
            t.elapsed().as_secs_f64(),
        ));
        Some(map)
    } else {
        None
    };
    let run = Run {
        ds: &ds,
        meas: &meas,
        filter: &filter,
        poses: &poses,
        truth: &truth,
        metrics: &metrics,
        wall_map: wall_map.as_ref(),
    };
    run.write(&args.out, &params, &source, extraction.as_ref(), say)?;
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
    Ok(metrics)
}

/// What a finished run writes from.
struct Run<'a> {
    ds: &'a RadioDataset,
    meas: &'a Measurements,
    filter: &'a FilterRun,
    poses: &'a [DMat4],
    truth: &'a [TrueVa],
    metrics: &'a RadioMetrics,
    wall_map: Option<&'a VaMap>,
}

impl Run<'_> {
    /// The position error bound (plot and figures), the map, the trajectory, the metrics and
    /// the top view.
    fn write(
        &self,
        dir: &Path,
        params: &BpParams,
        source: &str,
        extraction: Option<&ExtractionStats>,
        say: &mut dyn FnMut(&str),
    ) -> anyhow::Result<()> {
        let (ds, meas, metrics) = (self.ds, self.meas, self.metrics);
        let bounds =
            crate::radio_baselines::peb_per_frame(ds, &self.poses[..metrics.agent_error.len()]);
        let peb = crate::radio_baselines::peb_summary(&bounds, &metrics.agent_error);
        say(&format!(
            "position error bound: RMS {:.2} cm over the frames ({} unbounded); agent RMSE / PEB {:.1}",
            100.0 * peb.peb_rms,
            peb.unbounded_frames,
            peb.rmse_over_peb
        ));
        write_atomic(
            &dir.join("plots").join("peb.png"),
            &crate::radio_baselines::error_and_peb_plot(
                "MP-SLAM agent error and the position error bound",
                &meas.frames.iter().map(|f| f.timestamp).collect::<Vec<_>>(),
                &metrics.agent_error,
                &peb,
            ),
        )?;
        self.write_map(dir, params.detection_threshold)?;
        if let Some(map) = self.wall_map {
            write_atomic(
                &dir.join("wall_map.json"),
                serde_json::to_string_pretty(&wall_map_json(meas, map))?.as_bytes(),
            )?;
        }
        self.write_trajectory(dir)?;
        let thr = params.detection_threshold;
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
            "true_vas": self.truth,
        });
        write_atomic(
            &dir.join("metrics.json"),
            serde_json::to_string_pretty(&out)?.as_bytes(),
        )?;
        let png = top_view(ds, self.filter, self.poses, self.truth, self.wall_map);
        write_atomic(&dir.join("plots").join("radio_top.png"), &png)?;
        Ok(())
    }

    /// radio_map.json: every PVA above the pruning threshold, flagged when detected.
    fn write_map(&self, dir: &Path, thr: f64) -> anyhow::Result<()> {
        let meas = self.meas;
        let vas: Vec<serde_json::Value> = self
            .filter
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
                    "retired": v.retired,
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
        Ok(())
    }

    /// Trajectory (TUM): estimated position, the orientation the filter was given.
    fn write_trajectory(&self, dir: &Path) -> anyhow::Result<()> {
        let mut tum = String::from(
            "# mipslam radio: timestamp tx ty tz qx qy qz qw (orientation = filter input)\n",
        );
        for ((f, r), q) in self
            .meas
            .frames
            .iter()
            .zip(&self.filter.reports)
            .zip(&self.filter.orientations)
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
        Ok(())
    }
}

/// `wall_map.json`: the PAs, the walls (from the filter's VAs, placed by the channel), the
/// map's VAs and every hypothesis tested, in the world frame.
fn wall_map_json(meas: &Measurements, map: &VaMap) -> serde_json::Value {
    let walls: Vec<serde_json::Value> = map
        .planes
        .iter()
        .enumerate()
        .map(|(i, (p, src))| {
            let detected = match src {
                PlaneSource::Filter(n) | PlaneSource::Channel(n) => Some(*n),
                PlaneSource::Visual | PlaneSource::Landmark => None,
            };
            json!({
                "index": i,
                "normal": [p.normal.x, p.normal.y, p.normal.z],
                "offset": p.offset,
                "first_order_detections": detected,
                "va_support": map.vas.iter().filter(|v| v.planes.contains(&i)).map(|v| v.id).collect::<Vec<_>>(),
            })
        })
        .collect();
    let hypotheses = map.hypotheses_json();
    json!({
        "format": "mipslam-radio-wall-map",
        "version": 1,
        "frame": "world (the sequence's ground-truth frame), metres; a plane is the points x with normal · x = offset, its normal into the room",
        "rule": "walls: the bisector planes of the filter's detected VAs and their PAs along the building axes, the innermost on each side, each moved by the matched filter of its PAs' first-order images over the frames; VAs: every mirror image of a PA in one wall or two in turn, and every filter VA, tested jointly in every frame's channel response at the filter's position beside the extracted components (see fusion::va_map)",
        "pas": meas.anchors.iter().map(|a| [a.position.x, a.position.y, a.position.z]).collect::<Vec<_>>(),
        "walls": walls,
        "vas": map.vas,
        "hypotheses": hypotheses,
    })
}

/// Top view (x right, y up) with a legend: walls (grey), true trajectory (black), estimate
/// (red), true VAs (black crosses), detected VAs (red crosses), retired VAs kept after leaving
/// view (green crosses), the wall-image map's VAs (purple squares), base stations (blue
/// squares).
fn top_view(
    ds: &RadioDataset,
    filter: &FilterRun,
    poses: &[DMat4],
    truth: &[TrueVa],
    wall_map: Option<&VaMap>,
) -> Vec<u8> {
    use crate::eval::plot::{self, Mark, Series};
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
        // Detected VAs in view, and those kept in the map after leaving it (retired).
        for (retired, label, color) in [
            (false, "detected VAs", plot::COLORS[1]),
            (true, "retired VAs (left view)", plot::COLORS[3]),
        ] {
            let points: Vec<(f64, f64)> = d
                .iter()
                .filter(|v| v.retired == retired)
                .map(|v| (v.position[0], v.position[1]))
                .collect();
            if !points.is_empty() {
                series.push(Series {
                    label: Some(label.into()),
                    points,
                    color,
                    mark: Mark::Cross,
                });
            }
        }
    }
    if let Some(map) = wall_map.filter(|m| !m.vas.is_empty()) {
        series.push(Series {
            label: Some("wall-image map VAs".into()),
            points: map
                .vas
                .iter()
                .map(|v| (v.position[0], v.position[1]))
                .collect(),
            color: [150, 60, 200],
            mark: Mark::Square,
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

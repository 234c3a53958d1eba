//! `mipslam radio`: multipath-based SLAM on a sequence's radio channel ([`fusion::run::radio`]
//! runs it and describes the run directory), or the RSS fingerprinting baseline
//! ([`crate::cli::fingerprint`]); this module parses the flags and prints the summary.

use anyhow::bail;
use clap::Args;
use fusion::radio_run::RadioMetrics;
use fusion::run::radio::RadioOptions;
use std::path::{Path, PathBuf};

pub use fusion::run::memory::peak_rss_mib;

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
    /// Half width per axis of the uniform velocity prior about rest, m/s (wider priors were
    /// worse on room0 and room1: the driving noise learns a velocity slowly, and until then the
    /// position drifts with it)
    #[arg(long, default_value_t = 0.1)]
    prior_speed: f64,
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
    /// No wall-image VA map after the filter (`wall_map.json`: the walls the filter's VAs
    /// propose, placed by the channel, and their mirror images tested in every frame).
    #[arg(long)]
    no_wall_map: bool,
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

impl RadioArgs {
    /// The MP-SLAM driver's options.
    fn options(&self) -> RadioOptions {
        RadioOptions {
            seq: self.seq.clone(),
            out: self.out.clone(),
            particles: self.particles,
            true_mpcs: self.true_mpcs,
            measurements: self.measurements.clone(),
            true_range_std: self.true_range_std,
            true_angle_std_deg: self.true_angle_std_deg,
            orientation_noise_deg: self.orientation_noise_deg,
            pfa: self.pfa,
            frames: self.frames,
            config: self.config.clone(),
            prior_radius: self.prior_radius,
            prior_speed: self.prior_speed,
            skip: self.skip,
            min_visible: self.min_visible,
            ospa_c: self.ospa_c,
            ospa_p: self.ospa_p,
            seed: self.seed,
            wall_map: !self.no_wall_map,
        }
    }
}

/// Runs `mipslam radio`, returning the metrics it wrote.
pub fn run_with_metrics(args: RadioArgs) -> anyhow::Result<RadioMetrics> {
    if args.method == Method::Fingerprint {
        bail!("internal: run_with_metrics is MP-SLAM's; fingerprinting has its own metrics");
    }
    let metrics = fusion::run::radio::run(&args.options(), &mut |line| println!("{line}"))?;
    print_summary(&metrics);
    println!("wrote {}", args.out.display());
    Ok(metrics)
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
    if let Some(w) = &m.wall_map {
        println!(
            "wall-image VA map: {} VAs on {} walls; OSPA(c={}, p={}) {:.3} m; GOSPA {:.3} (missed {}, false {}); {:.1} s",
            w.vas,
            w.walls,
            m.ospa_c,
            m.ospa_p,
            w.ospa,
            w.gospa.distance,
            w.gospa.missed,
            w.gospa.false_,
            w.seconds
        );
    }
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

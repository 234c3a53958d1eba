//! The radio baselines and bounds of a sequence, set beside MP-SLAM: RSS fingerprinting (an
//! offline radio map surveyed on a grid from the channel simulator plus log-normal shadowing,
//! online kNN in RSS space) and the per-frame multipath position error bound (PEB) of the
//! simulated channel.

use datasets_synth::radio::{RadioDataset, RadioPath, trace_paths};
use datasets_synth::scene::Scene;
use glam::{DMat3, DMat4, DVec3};
use radio::fingerprint::{Knn, RadioMap};
use radio::peb::{Bound, PathSource, Receiver};
use radio::rng::Rng;
use rayon::prelude::*;
use serde::Serialize;

/// Settings of the fingerprinting baseline.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FingerprintOptions {
    /// Grid spacing of the survey, metres (x, y and height).
    pub spacing: f64,
    /// Log-normal shadowing: standard deviation of the dB noise on every surveyed and every
    /// measured power (independent draws).
    pub shadowing_db: f64,
    /// Neighbours.
    pub k: usize,
    /// Inverse-distance weights in RSS space (false: plain mean of the k).
    pub weighted: bool,
    /// Use only the first N base stations of the sequence (None: all).
    pub base_stations: Option<usize>,
    /// Survey points keep this distance from the walls, floor and ceiling, metres.
    pub margin: f64,
    /// Seed of the shadowing draws.
    pub seed: u64,
}

impl Default for FingerprintOptions {
    fn default() -> Self {
        Self {
            spacing: 0.25,
            shadowing_db: 4.0,
            k: 4,
            weighted: true,
            base_stations: None,
            margin: 0.2,
            seed: 1,
        }
    }
}

/// Received power of base station `bs` in dB: 10 log10(Σ |g|² + σ²) over its valid paths, the
/// wideband power a receiver averages over the band (path phases average out over 2 GHz), with
/// the noise power as the floor of a fully blocked position.
pub fn rss_db(paths: &[RadioPath], bs: usize, noise_variance: f64) -> f64 {
    let p: f64 = paths
        .iter()
        .filter(|p| p.bs == bs)
        .map(|p| p.gain[0] * p.gain[0] + p.gain[1] * p.gain[1])
        .sum();
    10.0 * (p + noise_variance).log10()
}

/// The survey grid: inside the room's box by `margin`, x and y every `spacing`, and heights
/// every `spacing` over [z_min, z_max] (the heights the device is carried at; one level at the
/// middle when the range is shorter than the spacing).
pub fn survey_grid(scene: &Scene, spacing: f64, margin: f64, z_range: [f64; 2]) -> Vec<DVec3> {
    let e = scene.extent();
    let axis = |lo: f64, hi: f64| -> Vec<f64> {
        if hi - lo < spacing {
            return vec![0.5 * (lo + hi)];
        }
        let n = ((hi - lo) / spacing).floor() as usize;
        let start = 0.5 * (lo + hi) - 0.5 * n as f64 * spacing;
        (0..=n).map(|i| start + i as f64 * spacing).collect()
    };
    let (xs, ys) = (axis(margin, e.x - margin), axis(margin, e.y - margin));
    let zs = axis(
        z_range[0].max(margin),
        z_range[1].min(e.z - margin).max(z_range[0].max(margin)),
    );
    let mut out = Vec::with_capacity(xs.len() * ys.len() * zs.len());
    for &z in &zs {
        for &y in &ys {
            for &x in &xs {
                out.push(DVec3::new(x, y, z));
            }
        }
    }
    out
}

/// The outcome of a fingerprinting run.
#[derive(Debug, Clone, Serialize)]
pub struct FingerprintRun {
    /// The settings.
    pub options: FingerprintOptions,
    /// Survey points.
    pub grid_points: usize,
    /// Base stations used.
    pub base_stations: usize,
    /// Estimated position per frame.
    pub positions: Vec<[f64; 3]>,
    /// Error per frame, metres.
    pub agent_error: Vec<f64>,
    /// RMSE over all frames, metres.
    pub agent_rmse: f64,
    /// Median error, metres.
    pub agent_median: f64,
    /// Largest error, metres.
    pub agent_max: f64,
    /// Survey time (tracing every grid point), seconds.
    pub survey_s: f64,
    /// Matching time per frame, milliseconds.
    pub locate_ms: f64,
}

/// Runs the fingerprinting baseline on a sequence: survey the grid (the simulator's paths at
/// each grid point, shadowing added), then locate every frame from its own paths' powers
/// (shadowing added) by kNN.
pub fn fingerprint(
    scene: &Scene,
    ds: &RadioDataset,
    poses: &[DMat4],
    opts: &FingerprintOptions,
) -> anyhow::Result<FingerprintRun> {
    anyhow::ensure!(
        opts.spacing.is_finite() && opts.spacing > 0.0,
        "grid spacing {} must be positive",
        opts.spacing
    );
    anyhow::ensure!(
        opts.shadowing_db.is_finite() && opts.shadowing_db >= 0.0,
        "shadowing σ {} dB must be ≥ 0",
        opts.shadowing_db
    );
    anyhow::ensure!(opts.k >= 1, "k must be at least 1");
    anyhow::ensure!(!poses.is_empty(), "the sequence has no frames");
    let total_bs = ds.config.base_stations.len();
    let nbs = opts.base_stations.unwrap_or(total_bs);
    anyhow::ensure!(
        (1..=total_bs).contains(&nbs),
        "{nbs} base stations asked for; the sequence has {total_bs}"
    );
    let zs: Vec<f64> = poses.iter().map(|p| p.w_axis.z).collect();
    let z_range = [
        zs.iter().copied().fold(f64::INFINITY, f64::min),
        zs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    ];
    let grid = survey_grid(scene, opts.spacing, opts.margin, z_range);
    anyhow::ensure!(
        grid.len() <= 4_000_000,
        "the survey grid would have {} points; use a coarser --grid-spacing",
        grid.len()
    );
    let t0 = std::time::Instant::now();
    let tracer = scene.tracer();
    let bs_positions: Vec<[f64; 3]> = ds.config.base_stations.iter().map(|b| b.position).collect();
    let nv = ds.noise_variance;
    let fingerprints: Vec<Vec<f64>> = grid
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            let pose = DMat4::from_translation(*p);
            let paths = trace_paths(
                &tracer,
                &ds.surfaces,
                &ds.vas,
                &bs_positions,
                &pose,
                &ds.config,
            );
            let mut rng = Rng::new(opts.seed, 0x5_0000_0000 + i as u64);
            (0..nbs)
                .map(|b| rss_db(&paths, b, nv) + opts.shadowing_db * rng.normal())
                .collect()
        })
        .collect();
    let survey_s = t0.elapsed().as_secs_f64();
    let map = RadioMap::new(grid, fingerprints)?;
    let knn = Knn {
        k: opts.k,
        weighted: opts.weighted,
    };
    let t1 = std::time::Instant::now();
    let mut rng = Rng::new(opts.seed, 0xF1_9E12);
    let mut positions = Vec::with_capacity(poses.len());
    let mut errors = Vec::with_capacity(poses.len());
    for (i, pose) in poses.iter().enumerate() {
        let paths = &ds
            .frames
            .get(i)
            .ok_or_else(|| {
                anyhow::anyhow!("frame {i}: the radio folder has {} frames", ds.frames.len())
            })?
            .paths;
        let q: Vec<f64> = (0..nbs)
            .map(|b| rss_db(paths, b, nv) + opts.shadowing_db * rng.normal())
            .collect();
        let p = map.locate(&q, knn)?;
        errors.push(p.distance(pose.w_axis.truncate()));
        positions.push(p.to_array());
    }
    let locate_ms = t1.elapsed().as_secs_f64() * 1e3 / poses.len() as f64;
    let mut sorted = errors.clone();
    sorted.sort_by(f64::total_cmp);
    Ok(FingerprintRun {
        options: *opts,
        grid_points: map.points().len(),
        base_stations: nbs,
        agent_rmse: (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt(),
        agent_median: sorted[sorted.len() / 2],
        agent_max: *sorted.last().expect("at least one frame"),
        positions,
        agent_error: errors,
        survey_s,
        locate_ms,
    })
}

/// The receiver of a radio folder (its array, band and noise) for the PEB.
pub fn receiver_of(ds: &RadioDataset) -> Receiver {
    Receiver {
        elements: ds
            .config
            .array
            .positions_body
            .iter()
            .map(|r| DVec3::from(*r))
            .collect(),
        frequencies: ds.config.frequencies(),
        noise_variance: ds.noise_variance,
        speed_of_light: ds.config.speed_of_light,
    }
}

/// The multipath PEB of every frame: all valid paths of every base station (their VAs and
/// powers from the simulation), the true pose's position and orientation, the map known.
pub fn peb_per_frame(ds: &RadioDataset, poses: &[DMat4]) -> Vec<Bound> {
    let rx = receiver_of(ds);
    poses
        .par_iter()
        .zip(&ds.frames)
        .map(|(pose, f)| {
            let paths: Vec<PathSource> = f
                .paths
                .iter()
                .map(|p| PathSource {
                    source: DVec3::from(p.va_position),
                    power: p.gain[0] * p.gain[0] + p.gain[1] * p.gain[1],
                })
                .collect();
            rx.bound(pose.w_axis.truncate(), DMat3::from_mat4(*pose), &paths)
        })
        .collect()
}

/// PEB figures of a run: the bound per frame, its RMS, and the ratio of the run's RMSE to it.
#[derive(Debug, Clone, Serialize)]
pub struct PebSummary {
    /// What the bound assumes.
    pub protocol: &'static str,
    /// PEB per frame (delays and angles), metres; null where it is infinite.
    pub peb: Vec<Option<f64>>,
    /// PEB per frame from the delays alone, metres; null where infinite.
    pub peb_delay_only: Vec<Option<f64>>,
    /// √(mean PEB²) over the frames with a finite bound, metres.
    pub peb_rms: f64,
    /// Agent RMSE of the run over the same frames / peb_rms.
    pub rmse_over_peb: f64,
    /// Frames whose bound is infinite (too few paths).
    pub unbounded_frames: usize,
}

/// Summarises `bounds` against a run's per-frame errors.
pub fn peb_summary(bounds: &[Bound], errors: &[f64]) -> PebSummary {
    let finite = |v: f64| v.is_finite().then_some(v);
    let mut se = 0.0;
    let mut sb = 0.0;
    let mut n = 0usize;
    for (b, e) in bounds.iter().zip(errors) {
        if b.peb.is_finite() {
            se += e * e;
            sb += b.peb * b.peb;
            n += 1;
        }
    }
    let peb_rms = (sb / n.max(1) as f64).sqrt();
    PebSummary {
        protocol: "snapshot bound per frame: √tr(J⁻¹) of the position from the delays and angles of arrival of every valid path (VA positions and orientation known, paths resolvable, SINR |α|²MN/σ²); a filter with a motion model may go below a snapshot bound",
        peb: bounds.iter().map(|b| finite(b.peb)).collect(),
        peb_delay_only: bounds.iter().map(|b| finite(b.peb_delay_only)).collect(),
        peb_rms,
        rmse_over_peb: (se / n.max(1) as f64).sqrt() / peb_rms,
        unbounded_frames: bounds.len() - n,
    }
}

/// Error over time beside the PEB, both in centimetres on a logarithmic axis (they differ by
/// orders of magnitude).
pub fn error_and_peb_plot(title: &str, t: &[f64], err: &[f64], peb: &PebSummary) -> Vec<u8> {
    use crate::eval::plot::{self, Series};
    let series = vec![
        Series::line(
            "position error",
            t.iter().zip(err).map(|(t, e)| (*t, 100.0 * e)).collect(),
            plot::COLORS[1],
        ),
        Series::line(
            "position error bound (delays + angles)",
            t.iter()
                .zip(&peb.peb)
                .filter_map(|(t, b)| b.map(|b| (*t, 100.0 * b)))
                .collect(),
            plot::COLORS[2],
        ),
        Series::line(
            "position error bound (delays only)",
            t.iter()
                .zip(&peb.peb_delay_only)
                .filter_map(|(t, b)| b.map(|b| (*t, 100.0 * b)))
                .collect(),
            plot::COLORS[3],
        ),
    ];
    plot::png(&plot::chart(
        &plot::Chart {
            title,
            x_label: "time [s]",
            y_label: "error [cm], log scale",
            equal_aspect: false,
            log_y: true,
        },
        &series,
        900,
        500,
    ))
}

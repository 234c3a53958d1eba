//! Radio MP-SLAM on a sequence: measurements (extracted from the simulated channel, true paths
//! plus noise, or a measurement file), the BP filter with the camera orientation as input, and
//! the metrics of the run (agent position RMSE over time, OSPA and GOSPA of the VA map against
//! the true VAs, detected / missed / false VAs).

use anyhow::Context;
use datasets_synth::radio::RadioDataset;
use glam::{DMat3, DMat4, DQuat, DVec3};
use radio::measurement::{Anchor, Aoa, Frame, Measurement, Measurements};
use radio::metrics::{Gospa, gospa, ospa};
use radio::rng::Rng;
use radio::{AgentPrior, BpParams, BpSlam, StepInput, StepReport, VaEstimate};
use serde::Serialize;
use std::time::Instant;

/// Measurements from the true paths of the simulation: every valid path, its distance and
/// angles perturbed by white Gaussian noise of the given standard deviations (metres, radians),
/// with those variances reported. Orientation: the true camera rotation.
pub fn true_path_measurements(
    ds: &RadioDataset,
    poses: &[DMat4],
    range_std: f64,
    angle_std: f64,
    seed: u64,
) -> Measurements {
    let mut rng = Rng::new(seed, 0x7A7E);
    let frames = ds
        .frames
        .iter()
        .enumerate()
        .map(|(i, f)| Frame {
            frame: f.frame,
            timestamp: f.timestamp,
            orientation: poses.get(i).map(rotation_of),
            measurements: f
                .paths
                .iter()
                .map(|p| Measurement {
                    pa: p.bs,
                    distance: (p.distance_m + range_std * rng.normal()).max(0.0),
                    var_distance: range_std * range_std,
                    aoa: Some(Aoa {
                        az: p.aoa_azimuth_rad + angle_std * rng.normal(),
                        el: (p.aoa_elevation_rad + angle_std * rng.normal())
                            .clamp(-std::f64::consts::FRAC_PI_2, std::f64::consts::FRAC_PI_2),
                        var_az: angle_std * angle_std,
                        var_el: angle_std * angle_std,
                    }),
                    amplitude: Some(p.gain[0].hypot(p.gain[1])),
                })
                .collect(),
        })
        .collect();
    Measurements {
        dimension: 3,
        anchors: anchors_of(ds),
        frames,
    }
}

/// The physical anchors (base stations) of a simulated dataset.
pub fn anchors_of(ds: &RadioDataset) -> Vec<Anchor> {
    ds.config
        .base_stations
        .iter()
        .map(|b| Anchor {
            id: b.id,
            position: DVec3::from(b.position),
        })
        .collect()
}

/// Rotation (body to world) of a c2w pose.
pub fn rotation_of(c2w: &DMat4) -> DQuat {
    DQuat::from_mat3(&DMat3::from_mat4(*c2w)).normalize()
}

/// `q` perturbed by a random rotation whose axis-angle components are N(0, std²) (radians).
pub fn perturb_rotation(q: DQuat, std: f64, rng: &mut Rng) -> DQuat {
    let v = DVec3::new(rng.normal(), rng.normal(), rng.normal()) * std;
    if v.length() == 0.0 {
        return q;
    }
    (DQuat::from_scaled_axis(v) * q).normalize()
}

/// Options of a filter run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOptions {
    /// Filter parameters.
    pub params: BpParams,
    /// Radius of the uniform prior ball around the first true position, metres.
    pub prior_radius: f64,
    /// Half width per axis of the uniform velocity prior about rest, m/s.
    pub prior_speed: f64,
    /// Standard deviation of the noise put on the true orientation fed to the filter, radians
    /// (the visual tracker's orientation later).
    pub orientation_noise: f64,
    /// Seed of the orientation noise.
    pub seed: u64,
}

/// The result of a filter run.
#[derive(Debug, Clone)]
pub struct FilterRun {
    /// One report per frame.
    pub reports: Vec<StepReport>,
    /// Every PVA at the end.
    pub pvas: Vec<VaEstimate>,
    /// Detected VAs after each frame (existence above the threshold, PAs excluded).
    pub detected_over_time: Vec<Vec<VaEstimate>>,
    /// The orientations the filter was given.
    pub orientations: Vec<DQuat>,
    /// Wall time per step, milliseconds.
    pub step_ms: Vec<f64>,
}

/// Runs the filter over every frame of `meas`. Frame orientations come from the file when
/// present (perturbed by `orientation_noise` when `perturb`), else from `poses`.
pub fn run_filter(
    meas: &Measurements,
    poses: &[DMat4],
    opts: &RunOptions,
    mut progress: impl FnMut(usize, &StepReport),
) -> anyhow::Result<FilterRun> {
    anyhow::ensure!(!meas.frames.is_empty(), "no frames to filter");
    anyhow::ensure!(
        poses.len() >= meas.frames.len(),
        "{} measurement frames but {} ground-truth poses",
        meas.frames.len(),
        poses.len()
    );
    let pas: Vec<DVec3> = meas.anchors.iter().map(|a| a.position).collect();
    let start = poses[0].w_axis.truncate();
    let prior = AgentPrior {
        position: start,
        position_radius: opts.prior_radius,
        velocity: DVec3::ZERO,
        velocity_radius: opts.prior_speed,
    };
    // The orientation input is uncertain by `orientation_noise`: every angle measurement inherits
    // it (added in quadrature to the filter's angle floor), or the filter trusts the angles too
    // much and locks onto an early offset.
    let mut params = opts.params.clone();
    params.angle_std_floor = params.angle_std_floor.hypot(opts.orientation_noise);
    let mut filter = BpSlam::new(params, meas.dimension, &pas, prior)?;
    let mut rng = Rng::new(opts.seed, 0x0C1E);
    let mut reports = Vec::with_capacity(meas.frames.len());
    let mut detected_over_time = Vec::with_capacity(meas.frames.len());
    let mut orientations = Vec::with_capacity(meas.frames.len());
    let mut step_ms = Vec::with_capacity(meas.frames.len());
    let mut last_t = meas.frames[0].timestamp;
    for (i, f) in meas.frames.iter().enumerate() {
        let q = f
            .orientation
            .unwrap_or_else(|| rotation_of(&poses[i.min(poses.len() - 1)]));
        let q = perturb_rotation(q, opts.orientation_noise, &mut rng);
        orientations.push(q);
        let t0 = Instant::now();
        let rep = filter
            .step(&StepInput {
                dt: f.timestamp - last_t,
                orientation: Some(DMat3::from_quat(q)),
                measurements: &f.measurements,
                displacement: None,
            })
            .with_context(|| format!("frame {}", f.frame))?;
        step_ms.push(t0.elapsed().as_secs_f64() * 1e3);
        last_t = f.timestamp;
        progress(i, &rep);
        detected_over_time.push(filter.detected());
        reports.push(rep);
    }
    Ok(FilterRun {
        reports,
        pvas: filter.pvas(),
        detected_over_time,
        orientations,
        step_ms,
    })
}

/// A true VA for the metrics.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrueVa {
    /// Base station.
    pub bs: usize,
    /// VA ids of the simulation sharing this position (mirror images in perpendicular walls
    /// commute, so two order-2 VAs can coincide).
    pub ids: Vec<usize>,
    /// Reflection order.
    pub order: usize,
    /// Position, metres.
    pub position: [f64; 3],
    /// Frames in which its path is valid.
    pub visible_frames: usize,
}

/// True VAs (PAs excluded) of every base station visible in at least `min_visible` frames,
/// duplicates merged.
pub fn true_vas(ds: &RadioDataset, min_visible: usize) -> Vec<TrueVa> {
    let mut out: Vec<TrueVa> = Vec::new();
    for v in &ds.vas {
        if v.order == 0 || v.visible_frames < min_visible {
            continue;
        }
        let p = DVec3::from(v.position);
        if let Some(t) = out
            .iter_mut()
            .find(|t| t.bs == v.bs && DVec3::from(t.position).distance(p) < 1e-6)
        {
            t.ids.push(v.id);
            t.visible_frames = t.visible_frames.max(v.visible_frames);
            t.order = t.order.min(v.order);
        } else {
            out.push(TrueVa {
                bs: v.bs,
                ids: vec![v.id],
                order: v.order,
                position: v.position,
                visible_frames: v.visible_frames,
            });
        }
    }
    out
}

/// Metrics of a run.
#[derive(Debug, Clone, Serialize)]
pub struct RadioMetrics {
    /// Frames filtered.
    pub frames: usize,
    /// Agent position error per frame, metres.
    pub agent_error: Vec<f64>,
    /// RMSE over all frames.
    pub agent_rmse: f64,
    /// RMSE after the first `skip` frames.
    pub agent_rmse_after_skip: f64,
    /// The number of frames skipped for `agent_rmse_after_skip`.
    pub skip: usize,
    /// Largest error after the skip.
    pub agent_max_after_skip: f64,
    /// OSPA of the final map (every detected VA) against the true VAs visible ≥ min_visible
    /// frames (all orders), with `ospa_c`, `ospa_p`.
    pub ospa: f64,
    /// OSPA against the first-order true VAs and the detected VAs assigned to them or to nothing
    /// (detections matching higher-order VAs are left out).
    pub ospa_first_order: f64,
    /// OSPA cut-off, metres.
    pub ospa_c: f64,
    /// OSPA order.
    pub ospa_p: f64,
    /// OSPA of the map after every frame.
    pub ospa_over_time: Vec<f64>,
    /// GOSPA (α = 2, same c and p) of the final map.
    pub gospa: Gospa,
    /// Detected VAs at the end (PAs excluded).
    pub detected: usize,
    /// True VAs counted (visible ≥ min_visible frames).
    pub true_vas: usize,
    /// Minimum visibility of a counted true VA.
    pub min_visible: usize,
    /// First-order true VAs and whether each was detected (an estimate within `ospa_c` in the
    /// optimal assignment).
    pub first_order: Vec<FirstOrder>,
    /// Median and mean time per step, milliseconds.
    pub step_ms_median: f64,
    /// Mean time per step.
    pub step_ms_mean: f64,
    /// Particles.
    pub particles: usize,
    /// The wall-image VA map ([`filter_va_map`]), when it was built.
    pub wall_map: Option<WallMapMetrics>,
}

/// Scores of the wall-image VA map of a radio run ([`filter_va_map`]) against the same true
/// VAs as the filter's map.
#[derive(Debug, Clone, Serialize)]
pub struct WallMapMetrics {
    /// VAs in the map.
    pub vas: usize,
    /// Walls the map's images are mirrored in.
    pub walls: usize,
    /// OSPA (the run's `ospa_c`, `ospa_p`).
    pub ospa: f64,
    /// GOSPA (α = 2, same c and p).
    pub gospa: Gospa,
    /// Seconds to build it (the channel tests).
    pub seconds: f64,
}

impl WallMapMetrics {
    /// Scores `map` against `truth` with cut-off `c` and order `p`.
    pub fn score(
        map: &crate::va_map::VaMap,
        truth: &[TrueVa],
        c: f64,
        p: f64,
        seconds: f64,
    ) -> Self {
        let est: Vec<DVec3> = map.vas.iter().map(|v| DVec3::from(v.position)).collect();
        let truth_pts: Vec<DVec3> = truth.iter().map(|t| DVec3::from(t.position)).collect();
        Self {
            vas: est.len(),
            walls: map.planes.len(),
            ospa: ospa(&est, &truth_pts, c, p),
            gospa: gospa(&est, &truth_pts, c, p),
            seconds,
        }
    }
}

/// Detection of one first-order VA.
#[derive(Debug, Clone, Serialize)]
pub struct FirstOrder {
    /// Base station.
    pub bs: usize,
    /// Surface the VA mirrors in (its id in vas.json).
    pub id: usize,
    /// True position.
    pub position: [f64; 3],
    /// Frames visible.
    pub visible_frames: usize,
    /// Distance to the assigned estimate, metres, if one is within `ospa_c`.
    pub error: Option<f64>,
}

/// Scores a run against the simulation's truth.
pub fn evaluate(
    run: &FilterRun,
    poses: &[DMat4],
    truth: &[TrueVa],
    min_visible: usize,
    skip: usize,
    ospa_c: f64,
    ospa_p: f64,
) -> RadioMetrics {
    let agent_error: Vec<f64> = run
        .reports
        .iter()
        .zip(poses)
        .map(|(r, p)| DVec3::from(r.position).distance(p.w_axis.truncate()))
        .collect();
    let rms = |v: &[f64]| (v.iter().map(|e| e * e).sum::<f64>() / v.len().max(1) as f64).sqrt();
    let late = &agent_error[skip.min(agent_error.len())..];
    let truth_pts: Vec<DVec3> = truth.iter().map(|t| DVec3::from(t.position)).collect();
    let map_of = |d: &[VaEstimate]| {
        d.iter()
            .map(|v| DVec3::from(v.position))
            .collect::<Vec<_>>()
    };
    let final_map = map_of(
        run.detected_over_time
            .last()
            .map(Vec::as_slice)
            .unwrap_or(&[]),
    );
    let ospa_over_time = run
        .detected_over_time
        .iter()
        .map(|d| ospa(&map_of(d), &truth_pts, ospa_c, ospa_p))
        .collect();
    // First-order detection: optimal assignment of the final map to all true VAs, then the
    // first-order ones read off.
    let n = final_map.len().max(truth_pts.len());
    let mut first_order = Vec::new();
    let mut fo_est = Vec::new();
    let mut fo_truth = Vec::new();
    if n > 0 {
        let big = 1e6;
        let mut cost = vec![big; n * n];
        for (r, t) in truth_pts.iter().enumerate() {
            for (k, e) in final_map.iter().enumerate() {
                cost[r * n + k] = t.distance(*e).min(big);
            }
        }
        let assign = radio::metrics::hungarian(&cost, n, n);
        for (r, t) in truth.iter().enumerate() {
            let k = assign[r];
            let err = (k < final_map.len())
                .then(|| truth_pts[r].distance(final_map[k]))
                .filter(|d| *d < ospa_c);
            if t.order == 1 {
                first_order.push(FirstOrder {
                    bs: t.bs,
                    id: t.ids[0],
                    position: t.position,
                    visible_frames: t.visible_frames,
                    error: err,
                });
                fo_truth.push(truth_pts[r]);
                if err.is_some() {
                    fo_est.push(final_map[k]);
                }
            }
        }
        // Detections not assigned to any true VA within c count against the first-order map.
        for (k, e) in final_map.iter().enumerate() {
            let r = assign.iter().position(|&a| a == k);
            let matched =
                r.is_some_and(|r| r < truth_pts.len() && truth_pts[r].distance(*e) < ospa_c);
            if !matched {
                fo_est.push(*e);
            }
        }
    }
    let mut sorted = run.step_ms.clone();
    sorted.sort_by(f64::total_cmp);
    RadioMetrics {
        frames: run.reports.len(),
        agent_rmse: rms(&agent_error),
        agent_rmse_after_skip: rms(late),
        agent_max_after_skip: late.iter().copied().fold(0.0, f64::max),
        skip,
        agent_error,
        ospa: ospa(&final_map, &truth_pts, ospa_c, ospa_p),
        ospa_first_order: ospa(&fo_est, &fo_truth, ospa_c, ospa_p),
        ospa_c,
        ospa_p,
        ospa_over_time,
        gospa: gospa(&final_map, &truth_pts, ospa_c, ospa_p),
        detected: final_map.len(),
        true_vas: truth.len(),
        min_visible,
        first_order,
        step_ms_median: sorted.get(sorted.len() / 2).copied().unwrap_or(0.0),
        step_ms_mean: run.step_ms.iter().sum::<f64>() / run.step_ms.len().max(1) as f64,
        particles: 0,
        wall_map: None,
    }
}

/// How the extracted components of one path order compare with the true paths.
#[derive(Debug, Clone, Default, Serialize)]
pub struct OrderStats {
    /// Reflection order (0: line of sight).
    pub order: usize,
    /// True paths over all frames.
    pub true_paths: usize,
    /// Of those, matched by an extracted component.
    pub detected: usize,
    /// detected / true_paths.
    pub detection_rate: f64,
    /// RMSE of the distance c·τ of the matched components, metres.
    pub distance_rmse: f64,
    /// RMSE of the azimuth, degrees (wrapped).
    pub az_rmse_deg: f64,
    /// RMSE of the elevation, degrees.
    pub el_rmse_deg: f64,
    /// Mean of the reported standard deviation of the distance, metres (CRLB of the extractor).
    pub reported_distance_std: f64,
}

/// Extraction quality against the true paths.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ExtractionStats {
    /// Per order 0, 1, 2.
    pub orders: Vec<OrderStats>,
    /// Components that matched no true path, per frame (mean).
    pub false_per_frame: f64,
    /// Components per frame (mean).
    pub components_per_frame: f64,
    /// The matching rule.
    pub rule: String,
}

/// Matches the measured components of each frame to its true paths (optimal assignment on
/// |Δd|/0.05 m + angle/3°, pairs further than 0.15 m or 10° apart not allowed) and scores them
/// per path order.
pub fn extraction_stats(meas: &Measurements, ds: &RadioDataset) -> ExtractionStats {
    let max_order = ds
        .frames
        .iter()
        .flat_map(|f| f.paths.iter().map(|p| p.order))
        .max()
        .unwrap_or(0);
    let mut acc: Vec<(usize, usize, f64, f64, f64, f64)> =
        vec![(0, 0, 0.0, 0.0, 0.0, 0.0); max_order + 1];
    let (mut false_total, mut comps) = (0usize, 0usize);
    for (f, truth) in meas.frames.iter().zip(&ds.frames) {
        for bs in 0..meas.anchors.len() {
            let est: Vec<&Measurement> = f.measurements.iter().filter(|m| m.pa == bs).collect();
            let tru: Vec<&datasets_synth::radio::RadioPath> =
                truth.paths.iter().filter(|p| p.bs == bs).collect();
            comps += est.len();
            for p in &tru {
                acc[p.order].0 += 1;
            }
            let n = est.len().max(tru.len());
            if n == 0 {
                continue;
            }
            let big = 1e9;
            let mut cost = vec![big; n * n];
            for (r, p) in tru.iter().enumerate() {
                let u = radio::measurement::aoa_direction(p.aoa_azimuth_rad, p.aoa_elevation_rad);
                for (k, m) in est.iter().enumerate() {
                    let dd = (m.distance - p.distance_m).abs();
                    let ang = m
                        .aoa
                        .map(|a| radio::measurement::aoa_direction(a.az, a.el).angle_between(u))
                        .unwrap_or(0.0);
                    if dd < 0.15 && ang < 10f64.to_radians() {
                        cost[r * n + k] = dd / 0.05 + ang / 3f64.to_radians();
                    }
                }
            }
            let assign = radio::metrics::hungarian(&cost, n, n);
            let mut used = vec![false; est.len()];
            for (r, p) in tru.iter().enumerate() {
                let k = assign[r];
                if k >= est.len() || cost[r * n + k] >= big {
                    continue;
                }
                used[k] = true;
                let m = est[k];
                let a = &mut acc[p.order];
                a.1 += 1;
                a.2 += (m.distance - p.distance_m).powi(2);
                if let Some(o) = m.aoa {
                    let daz = (o.az - p.aoa_azimuth_rad + std::f64::consts::PI)
                        .rem_euclid(std::f64::consts::TAU)
                        - std::f64::consts::PI;
                    a.3 += daz.to_degrees().powi(2);
                    a.4 += (o.el - p.aoa_elevation_rad).to_degrees().powi(2);
                }
                a.5 += m.var_distance.sqrt();
            }
            false_total += used.iter().filter(|u| !**u).count();
        }
    }
    let frames = meas.frames.len().max(1) as f64;
    ExtractionStats {
        orders: acc
            .iter()
            .enumerate()
            .map(|(order, a)| {
                let d = a.1.max(1) as f64;
                OrderStats {
                    order,
                    true_paths: a.0,
                    detected: a.1,
                    detection_rate: a.1 as f64 / a.0.max(1) as f64,
                    distance_rmse: (a.2 / d).sqrt(),
                    az_rmse_deg: (a.3 / d).sqrt(),
                    el_rmse_deg: (a.4 / d).sqrt(),
                    reported_distance_std: a.5 / d,
                }
            })
            .collect(),
        false_per_frame: false_total as f64 / frames,
        components_per_frame: comps as f64 / frames,
        rule: "per frame and base station, optimal assignment of components to true paths on |Δd|/0.05 m + angle/3°, pairs ≥ 0.15 m or ≥ 10° apart excluded; unmatched components are false".into(),
    }
}

/// The MPC extractor for the array and subcarriers of `ds`.
pub fn radio_extractor(
    ds: &RadioDataset,
    params: &radio::mpc::MpcParams,
) -> anyhow::Result<radio::mpc::Extractor> {
    let array = radio::mpc::ArrayModel {
        positions_body: ds
            .config
            .array
            .positions_body
            .iter()
            .map(|p| DVec3::from(*p))
            .collect(),
        frequencies: ds.frequencies(),
        speed_of_light: ds.config.speed_of_light,
    };
    Ok(radio::mpc::Extractor::new(&array, params)?)
}

/// Measurements extracted from the simulated CFR by [`radio::mpc`]: every frame and base
/// station, orientation the true camera rotation.
pub fn extracted_measurements(
    ds: &RadioDataset,
    poses: &[DMat4],
    params: &radio::mpc::MpcParams,
    frames: Option<usize>,
) -> anyhow::Result<Measurements> {
    let extractor = radio_extractor(ds, params)?;
    let nf = frames.unwrap_or(ds.frames.len()).min(ds.frames.len());
    let nb = ds.config.base_stations.len();
    let mut per_frame: Vec<Vec<Measurement>> = vec![Vec::new(); nf];
    for bs in 0..nb {
        let cfr: Vec<[f32; 2]> = (0..nf)
            .flat_map(|f| ds.cfr(f, bs).iter().copied())
            .collect();
        let mpcs = extractor
            .extract_frames(&cfr, ds.noise_variance)
            .with_context(|| format!("base station {bs}"))?;
        for (f, list) in mpcs.into_iter().enumerate() {
            per_frame[f].extend(list.iter().map(|m| m.to_measurement(bs)));
        }
    }
    Ok(Measurements {
        dimension: 3,
        anchors: anchors_of(ds),
        frames: per_frame
            .into_iter()
            .enumerate()
            .map(|(i, measurements)| Frame {
                frame: ds.frames[i].frame,
                timestamp: ds.frames[i].timestamp,
                orientation: poses.get(i).map(rotation_of),
                measurements,
            })
            .collect(),
    })
}

/// The VA map of a radio-only run: the walls its filter's VAs propose, placed by the channel
/// ([`crate::va_map::walls_from_filter`]), their mirror images and the filter's detected VAs,
/// each tested in every frame's channel response at the filter's position and the orientation
/// it was given ([`crate::va_map::build`] without the wall search: a side no filter VA
/// proposes stays open). `meas` gives the extracted components the tests fit beside the
/// hypotheses. A run shorter than twice `config.min_frames` frames asks for detections in
/// half its frames instead.
pub fn filter_va_map(
    ds: &RadioDataset,
    meas: &Measurements,
    run: &FilterRun,
    extractor: &radio::mpc::Extractor,
    config: &crate::va_map::VaMapConfig,
) -> anyhow::Result<crate::va_map::VaMap> {
    use crate::va_map::{self, FrameChannel};
    use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
    let nb = ds.config.base_stations.len();
    let pas: Vec<Vector3<f64>> = meas
        .anchors
        .iter()
        .map(|a| Vector3::new(a.position.x, a.position.y, a.position.z))
        .collect();
    anyhow::ensure!(
        pas.len() == nb,
        "{} anchors in the measurements but {nb} base stations in the channel simulation",
        pas.len()
    );
    let frames: Vec<FrameChannel<'_>> = run
        .reports
        .iter()
        .zip(&run.orientations)
        .enumerate()
        .filter(|(i, _)| *i < ds.frames.len() && *i < meas.frames.len())
        .map(|(i, (r, q))| FrameChannel {
            pose: Isometry3::from_parts(
                Translation3::new(r.position[0], r.position[1], r.position[2]),
                UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z)),
            ),
            per_pa: (0..nb)
                .map(|bs| {
                    let others = va_map::extracted_paths(&meas.frames[i].measurements, bs);
                    (ds.cfr(i, bs), others)
                })
                .collect(),
        })
        .collect();
    let room: Vec<Vector3<f64>> = frames.iter().map(|f| f.pose.translation.vector).collect();
    let vas: Vec<crate::planes::RadioVa> = run
        .detected_over_time
        .last()
        .map(Vec::as_slice)
        .unwrap_or(&[])
        .iter()
        .map(|v| crate::planes::RadioVa {
            pa: v.pa,
            id: v.id,
            existence: v.existence,
            position: Vector3::from(v.position),
            covariance: v.covariance,
        })
        .collect();
    let config = crate::va_map::VaMapConfig {
        min_frames: config.min_frames.min(frames.len().div_ceil(2)).max(1),
        ..*config
    };
    let mut test = |h: &[va_map::Hypothesis]| {
        va_map::evidence(
            extractor,
            ds.noise_variance,
            &pas,
            h,
            &frames,
            config.threshold,
            config.min_snr,
        )
    };
    let walls = va_map::walls_from_filter(&pas, &vas, &room, &config, &mut test)
        .context("placing the filter's walls in the channel")?;
    let config = crate::va_map::VaMapConfig {
        search: false,
        ..config
    };
    va_map::build(&pas, &walls, &room, &vas, &config, test)
        .context("testing the radio VA map in the channel")
}

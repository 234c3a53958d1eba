//! 2D range-only scenarios: a generated rectangular room with physical anchors and their
//! first-order virtual anchors, the reference implementation's own scenario (read from its JSON
//! export), and a runner that feeds a scenario through [`BpSlam`] and scores it.

use crate::bp::{AgentPrior, BpError, BpParams, BpSlam, StepInput};
use crate::measurement::Measurement;
use crate::metrics::ospa;
use crate::rng::Rng;
use glam::DVec3;
use serde::Serialize;
use std::path::Path;
use std::time::Instant;

/// A 2D scenario: anchors, true VAs, the true trajectory and the measurements of every step.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// Physical anchors.
    pub pas: Vec<DVec3>,
    /// True VAs per PA (the PA itself first).
    pub vas: Vec<Vec<DVec3>>,
    /// True agent position per step.
    pub trajectory: Vec<DVec3>,
    /// Measurements per step (all PAs).
    pub measurements: Vec<Vec<Measurement>>,
    /// Prior of the agent at step 0.
    pub prior: AgentPrior,
    /// Time between steps, seconds.
    pub dt: f64,
    /// The statistics its measurements were drawn with, where known (for [`Scenario::redraw`]).
    pub stats: Option<MeasurementStats>,
}

/// How a scenario's range measurements are drawn: every VA (the PA included) is visible at every
/// step and detected with probability `detection_probability`, its range the true distance plus
/// N(0, `range_std`²); Poisson(`clutter_mean`) clutter ranges per step per PA, uniform on
/// [0, `max_distance`]; the list of each PA in random order. The filter is told `var_true` for a
/// true range and `var_clutter` for a clutter one (the reference reports 0.0225 and 0.01 m²).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MeasurementStats {
    /// Standard deviation of the generated ranges, metres.
    pub range_std: f64,
    /// Detection probability of every VA.
    pub detection_probability: f64,
    /// Mean clutter count per step per PA.
    pub clutter_mean: f64,
    /// Clutter range limit, metres.
    pub max_distance: f64,
    /// Variance reported with a true range, m².
    pub var_true: f64,
    /// Variance reported with a clutter range, m².
    pub var_clutter: f64,
}

impl Scenario {
    /// The same scenario (anchors, VAs, trajectory, prior) with fresh measurements drawn from
    /// `stats` with `seed`: the draws of the robustness table. Step 0 (the prior step,
    /// never filtered) is drawn too, so that step k of every draw is comparable.
    pub fn redraw(&self, stats: &MeasurementStats, seed: u64) -> Scenario {
        let mut rng = Rng::new(seed, 0xD2A3);
        let measurements = self
            .trajectory
            .iter()
            .map(|x| draw_ranges(x, &self.vas, stats, &mut rng))
            .collect();
        Scenario {
            measurements,
            stats: Some(*stats),
            ..self.clone()
        }
    }
}

/// One step's ranges of every PA from agent position `x` (see [`MeasurementStats`]).
fn draw_ranges(
    x: &DVec3,
    vas: &[Vec<DVec3>],
    s: &MeasurementStats,
    rng: &mut Rng,
) -> Vec<Measurement> {
    let mut list = Vec::new();
    for (j, vs) in vas.iter().enumerate() {
        let mut per: Vec<(f64, f64)> = Vec::new();
        for v in vs {
            if rng.uniform() < s.detection_probability {
                per.push((x.distance(*v) + s.range_std * rng.normal(), s.var_true));
            }
        }
        for _ in 0..rng.poisson(s.clutter_mean) {
            per.push((rng.range(0.0, s.max_distance), s.var_clutter));
        }
        // Shuffle so that order carries no information.
        for i in (1..per.len()).rev() {
            let k = (rng.uniform() * (i + 1) as f64) as usize;
            per.swap(i, k.min(i));
        }
        list.extend(per.into_iter().map(|(d, var)| Measurement {
            pa: j,
            distance: d.max(0.0),
            var_distance: var,
            aoa: None,
            amplitude: None,
        }));
    }
    list
}

/// Settings of [`rectangular_room`].
#[derive(Debug, Clone, PartialEq)]
pub struct RoomSettings {
    /// Room extent (x, y), metres; walls at 0 and the extent.
    pub size: [f64; 2],
    /// Physical anchors inside the room.
    pub pas: Vec<[f64; 2]>,
    /// Steps.
    pub steps: usize,
    /// Standard deviation of the generated ranges, metres.
    pub range_std: f64,
    /// Detection probability of every VA.
    pub detection_probability: f64,
    /// Mean clutter count per step per PA (uniform ranges on [0, max_distance]).
    pub clutter_mean: f64,
    /// Clutter range limit, metres.
    pub max_distance: f64,
    /// Distance walked per step, metres.
    pub step_length: f64,
    /// Seed.
    pub seed: u64,
}

impl Default for RoomSettings {
    fn default() -> Self {
        Self {
            size: [10.0, 8.0],
            pas: vec![[2.0, 6.0], [7.5, 2.0]],
            steps: 200,
            range_std: 0.1,
            detection_probability: 0.95,
            clutter_mean: 1.0,
            max_distance: 30.0,
            step_length: 0.05,
            seed: 1,
        }
    }
}

/// A rectangular room with its PAs and their first-order VAs (mirror images in the four walls),
/// an agent walking an ellipse at `step_length` per step, and range measurements with missed
/// detections and Poisson clutter.
pub fn rectangular_room(s: &RoomSettings) -> Scenario {
    let [lx, ly] = s.size;
    let mut rng = Rng::new(s.seed, 0x5CE7);
    let pas: Vec<DVec3> = s.pas.iter().map(|p| DVec3::new(p[0], p[1], 0.0)).collect();
    let vas: Vec<Vec<DVec3>> = pas
        .iter()
        .map(|a| {
            vec![
                *a,
                DVec3::new(-a.x, a.y, 0.0),
                DVec3::new(2.0 * lx - a.x, a.y, 0.0),
                DVec3::new(a.x, -a.y, 0.0),
                DVec3::new(a.x, 2.0 * ly - a.y, 0.0),
            ]
        })
        .collect();
    let (cx, cy, rx, ry) = (lx / 2.0, ly / 2.0, lx * 0.3, ly * 0.3);
    let perimeter =
        std::f64::consts::PI * (3.0 * (rx + ry) - ((3.0 * rx + ry) * (rx + 3.0 * ry)).sqrt());
    let dphi = std::f64::consts::TAU * s.step_length / perimeter;
    let trajectory: Vec<DVec3> = (0..s.steps)
        .map(|k| {
            let t = k as f64 * dphi;
            DVec3::new(cx + rx * t.cos(), cy + ry * t.sin(), 0.0)
        })
        .collect();
    let stats = MeasurementStats {
        range_std: s.range_std,
        detection_probability: s.detection_probability,
        clutter_mean: s.clutter_mean,
        max_distance: s.max_distance,
        var_true: s.range_std * s.range_std,
        var_clutter: s.range_std * s.range_std,
    };
    let measurements = trajectory
        .iter()
        .map(|x| draw_ranges(x, &vas, &stats, &mut rng))
        .collect();
    let v0 = (trajectory.get(1).copied().unwrap_or(trajectory[0]) - trajectory[0]) / 1.0;
    Scenario {
        pas,
        vas,
        prior: AgentPrior {
            position: trajectory[0],
            position_radius: 0.5,
            velocity: v0,
            velocity_radius: 0.05,
        },
        trajectory,
        measurements,
        dt: 1.0,
        stats: Some(stats),
    }
}

/// Why a scenario file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// Reading failed.
    #[error("{path}: {message}")]
    File {
        /// File.
        path: String,
        /// What.
        message: String,
    },
}

/// Reads the reference implementation's 2D scenario export (`datasets/bp-slam-2d/scenario.json`):
/// PAs, VAs, the 900-step trajectory, its range measurements with their reported variances and
/// its prior (`parameters.priorMean`, uniform radii). Also returns the reference parameters as
/// [`BpParams`] (with `particles` as given).
pub fn load_reference(
    path: &Path,
    particles: usize,
) -> Result<(Scenario, BpParams), ScenarioError> {
    let r = ReferenceFile::read(path)?;
    let (pas, vas) = r.anchors()?;
    let trajectory = r.trajectory()?;
    let measurements = r.measurements(trajectory.len())?;
    let pm = r.prior_mean()?;
    let roi = r.param("regionOfInterestSize")?;
    let stats = r.stats(roi)?;
    let params = r.params(particles, roi)?;
    let scenario = Scenario {
        pas,
        vas,
        prior: AgentPrior {
            position: DVec3::new(pm[0], pm[1], 0.0),
            position_radius: r.param("UniformRadius_pos")?,
            velocity: DVec3::new(pm[2], pm[3], 0.0),
            velocity_radius: r.param("UniformRadius_vel")?,
        },
        trajectory,
        measurements,
        dt: r.param("scanTime")?,
        stats: Some(stats),
    };
    Ok((scenario, params))
}

/// The parsed JSON of a reference scenario export, with the accessors of its parts (each error
/// names the file and the field).
struct ReferenceFile {
    path: String,
    v: serde_json::Value,
}

impl ReferenceFile {
    fn read(path: &Path) -> Result<Self, ScenarioError> {
        let mut r = Self {
            path: path.display().to_string(),
            v: serde_json::Value::Null,
        };
        let text = std::fs::read_to_string(path).map_err(|e| r.err(e.to_string()))?;
        r.v = serde_json::from_str(&text).map_err(|e| r.err(e.to_string()))?;
        Ok(r)
    }

    fn err(&self, message: String) -> ScenarioError {
        ScenarioError::File {
            path: self.path.clone(),
            message,
        }
    }

    fn num(&self, x: &serde_json::Value, what: &str) -> Result<f64, ScenarioError> {
        x.as_f64()
            .ok_or_else(|| self.err(format!("{what} is not a number")))
    }

    /// A 2D point `[x, y, ...]` (z = 0).
    fn point(&self, x: &serde_json::Value, what: &str) -> Result<DVec3, ScenarioError> {
        let a = x
            .as_array()
            .ok_or_else(|| self.err(format!("{what} is not an array")))?;
        if a.len() < 2 {
            return Err(self.err(format!("{what} has {} components", a.len())));
        }
        Ok(DVec3::new(
            self.num(&a[0], what)?,
            self.num(&a[1], what)?,
            0.0,
        ))
    }

    /// `parameters.<name>`.
    fn param(&self, name: &str) -> Result<f64, ScenarioError> {
        self.num(&self.v["parameters"][name], &format!("parameters.{name}"))
    }

    /// The PAs and their VAs (`sensors[s].pa`, `sensors[s].vas[i].pos`).
    fn anchors(&self) -> Result<(Vec<DVec3>, Vec<Vec<DVec3>>), ScenarioError> {
        let sensors = self.v["sensors"]
            .as_array()
            .ok_or_else(|| self.err("no sensors".into()))?;
        let mut pas = Vec::new();
        let mut vas = Vec::new();
        for (s, sensor) in sensors.iter().enumerate() {
            pas.push(self.point(&sensor["pa"], &format!("sensors[{s}].pa"))?);
            let list = sensor["vas"]
                .as_array()
                .ok_or_else(|| self.err(format!("sensors[{s}].vas")))?;
            vas.push(
                list.iter()
                    .enumerate()
                    .map(|(i, va)| self.point(&va["pos"], &format!("sensors[{s}].vas[{i}].pos")))
                    .collect::<Result<Vec<_>, _>>()?,
            );
        }
        Ok((pas, vas))
    }

    /// `true_trajectory`.
    fn trajectory(&self) -> Result<Vec<DVec3>, ScenarioError> {
        let traj = self.v["true_trajectory"]
            .as_array()
            .ok_or_else(|| self.err("no true_trajectory".into()))?;
        traj.iter()
            .enumerate()
            .map(|(k, p)| self.point(p, &format!("true_trajectory[{k}]")))
            .collect::<Result<Vec<_>, _>>()
    }

    /// The range measurements of every step (`measurements.ranges[k][j]` with
    /// `measurements.variances[k][j]`, PA `j`), as many steps as the trajectory.
    fn measurements(&self, steps: usize) -> Result<Vec<Vec<Measurement>>, ScenarioError> {
        let v = &self.v;
        let ranges = v["measurements"]["ranges"]
            .as_array()
            .ok_or_else(|| self.err("no ranges".into()))?;
        let vars = v["measurements"]["variances"]
            .as_array()
            .ok_or_else(|| self.err("no variances".into()))?;
        if ranges.len() != steps || vars.len() != steps {
            return Err(self.err(format!(
                "{} range steps, {} variance steps, {} trajectory steps",
                ranges.len(),
                vars.len(),
                steps
            )));
        }
        let mut measurements = Vec::with_capacity(ranges.len());
        for (k, (rs, vs)) in ranges.iter().zip(vars).enumerate() {
            measurements.push(self.step_measurements(k, rs, vs)?);
        }
        Ok(measurements)
    }

    /// Step `k`'s ranges `rs` and variances `vs`, one list per PA.
    fn step_measurements(
        &self,
        k: usize,
        rs: &serde_json::Value,
        vs: &serde_json::Value,
    ) -> Result<Vec<Measurement>, ScenarioError> {
        let rs = rs
            .as_array()
            .ok_or_else(|| self.err(format!("ranges[{k}]")))?;
        let vs = vs
            .as_array()
            .ok_or_else(|| self.err(format!("variances[{k}]")))?;
        let mut list = Vec::new();
        for (j, (r, var)) in rs.iter().zip(vs).enumerate() {
            let empty = Vec::new();
            let r = r.as_array().unwrap_or(&empty);
            let var = var.as_array().unwrap_or(&empty);
            if r.len() != var.len() {
                return Err(self.err(format!(
                    "step {k}, PA {j}: ranges and variances differ in length"
                )));
            }
            for (d, vv) in r.iter().zip(var) {
                list.push(Measurement {
                    pa: j,
                    distance: self.num(d, &format!("ranges[{k}][{j}]"))?,
                    var_distance: self.num(vv, &format!("variances[{k}][{j}]"))?,
                    aoa: None,
                    amplitude: None,
                });
            }
        }
        Ok(list)
    }

    /// `parameters.priorMean`: at least 4 numbers (position x, y, velocity x, y), each a number
    /// or a one-element array.
    fn prior_mean(&self) -> Result<Vec<f64>, ScenarioError> {
        let prior_mean = self.v["parameters"]["priorMean"]
            .as_array()
            .ok_or_else(|| self.err("no priorMean".into()))?;
        let pm: Vec<f64> = prior_mean
            .iter()
            .map(|x| {
                x.as_f64()
                    .or_else(|| x.as_array().and_then(|a| a.first()?.as_f64()))
            })
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| self.err("priorMean is not numeric".into()))?;
        if pm.len() < 4 {
            return Err(self.err("priorMean needs 4 numbers".into()));
        }
        Ok(pm)
    }

    /// How the reference drew its measurements (clutter up to the region of interest `roi`).
    fn stats(&self, roi: f64) -> Result<MeasurementStats, ScenarioError> {
        let model = &self.v["measurement_model"];
        Ok(MeasurementStats {
            range_std: self.num(
                &model["range_noise_std_generation"],
                "measurement_model.range_noise_std_generation",
            )?,
            detection_probability: self.param("detectionProbability")?,
            clutter_mean: self.param("meanNumberOfClutter")?,
            max_distance: roi,
            var_true: self.param("measurementVarianceLHF")?,
            var_clutter: self.param("measurementVariance")?,
        })
    }

    /// The reference's filter parameters, with `particles` per belief.
    fn params(&self, particles: usize, roi: f64) -> Result<BpParams, ScenarioError> {
        let f = |name: &str| self.param(name);
        Ok(BpParams {
            particles,
            detection_probability: f("detectionProbability")?,
            survival_probability: f("survivalProbability")?,
            clutter_mean: f("meanNumberOfClutter")?,
            max_distance: roi,
            roi_half_size: roi,
            undetected_mean: f("meanNumberOfUndetectedAnchors")?,
            birth_mean: f("meanNumberOfBirth")?,
            driving_noise_std: f("drivingNoiseVariance")?.sqrt(),
            anchor_noise_std: f("anchorRegularNoiseVariance")?.sqrt(),
            detection_threshold: f("detectionThreshold")?,
            prune_threshold: f("unreliabilityThreshold")?,
            ..BpParams::default()
        })
    }
}

/// Scores of a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunSummary {
    /// Steps processed (the first is the prior step and is not filtered).
    pub steps: usize,
    /// Agent position error per step, metres.
    pub errors: Vec<f64>,
    /// RMSE of the errors over all steps.
    pub rmse: f64,
    /// Mean error.
    pub mean: f64,
    /// Error of the last step.
    pub last: f64,
    /// Detected VAs per PA at the end (existence above the threshold; PAs excluded).
    pub detected: Vec<usize>,
    /// True VAs per PA (PA excluded).
    pub true_vas: Vec<usize>,
    /// OSPA per PA at the end against the true VAs (PA excluded), with the given c and p.
    pub ospa: Vec<f64>,
    /// OSPA cut-off and order.
    pub ospa_c_p: [f64; 2],
    /// Detected VA positions per PA at the end.
    pub final_vas: Vec<Vec<[f64; 3]>>,
    /// Median wall time per step, milliseconds.
    pub step_ms_median: f64,
    /// Mean wall time per step, milliseconds.
    pub step_ms_mean: f64,
}

/// Runs the filter over the first `steps` steps of `scenario` (all when `None`), the way the
/// reference does: step 0 is the prior, steps 1.. are filtered.
pub fn run(
    scenario: &Scenario,
    params: &BpParams,
    steps: Option<usize>,
    ospa_c_p: [f64; 2],
) -> Result<RunSummary, BpError> {
    let total = steps
        .unwrap_or(scenario.trajectory.len())
        .min(scenario.trajectory.len());
    let mut filter = BpSlam::new(params.clone(), 2, &scenario.pas, scenario.prior)?;
    let mut errors = vec![filter.position().distance(scenario.trajectory[0])];
    let mut times = Vec::with_capacity(total);
    for k in 1..total {
        let t0 = Instant::now();
        let rep = filter.step(&StepInput {
            dt: scenario.dt,
            orientation: None,
            measurements: &scenario.measurements[k],
            displacement: None,
        })?;
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        errors.push(DVec3::from(rep.position).distance(scenario.trajectory[k]));
    }
    let detected_all = filter.detected();
    let mut detected = Vec::new();
    let mut ospas = Vec::new();
    let mut true_vas = Vec::new();
    let mut final_vas = Vec::new();
    for j in 0..scenario.pas.len() {
        let est: Vec<DVec3> = detected_all
            .iter()
            .filter(|v| v.pa == j)
            .map(|v| DVec3::from(v.position))
            .collect();
        detected.push(est.len());
        final_vas.push(est.iter().map(|p| p.to_array()).collect());
        let truth = &scenario.vas[j][1..];
        true_vas.push(truth.len());
        ospas.push(ospa(&est, truth, ospa_c_p[0], ospa_c_p[1]));
    }
    let n = errors.len() as f64;
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    Ok(RunSummary {
        steps: total,
        rmse: (errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt(),
        mean: errors.iter().sum::<f64>() / n,
        last: errors.last().copied().unwrap_or(0.0),
        errors,
        detected,
        true_vas,
        ospa: ospas,
        ospa_c_p,
        final_vas,
        step_ms_median: sorted.get(sorted.len() / 2).copied().unwrap_or(0.0),
        step_ms_mean: times.iter().sum::<f64>() / times.len().max(1) as f64,
    })
}

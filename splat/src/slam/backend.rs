//! The back end: each new keyframe joins the pose graph by an odometry edge; older keyframes
//! close in pose and covisible with it are loop candidates, verified by render-and-compare
//! against the old part of the map, or where that is refused against the old keyframe's own
//! map; a verified loop (or external fixes) runs SA-PGO on the
//! keyframe graph, and the corrected keyframe poses move their Gaussians and frames.
//!
//! One method per step: [`Slam::loop_candidates`] (detection), [`Slam::verify_loop`] and
//! [`Slam::verify_candidates`] (verification), [`Slam::build_graph`] (the graph),
//! [`Slam::solve`] (SA-PGO), [`Slam::record_connectivity`] (its report) and
//! [`Slam::apply_correction`] (moving the map and the frames).

use super::{Edge, FrameLog, Slam, SlamError, pose_from_array, pose_to_array};
use crate::engine::Engine;
use crate::gaussians::Gaussians;
use crate::lie::Pose;
use crate::map;
use crate::pgo::{LmParams, LmReport, PgoError, PoseGraph, Robust};
use crate::spectral::{ConnectivityReport, SaPgoParams, sa_pgo};
use crate::track::{self, Observation, TrackError, TrackParams};
use nalgebra::Matrix6;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// The information matrix of standard deviations `sigma`: translation (m), rotation (degrees).
fn diag_information(sigma: [f64; 2]) -> Matrix6<f64> {
    let (it, ir) = (
        1.0 / (sigma[0] * sigma[0]),
        1.0 / sigma[1].to_radians().powi(2),
    );
    Matrix6::from_diagonal(&nalgebra::Vector6::new(it, it, it, ir, ir, ir))
}

/// The keyframe maps last built for loop verification ([`Slam::keyframe_map`]), the most
/// recently used first: derived state, not checkpointed, and a clone of the pipeline starts
/// without them.
#[derive(Debug, Default)]
pub(super) struct KeyframeMaps(Mutex<VecDeque<(usize, Arc<Gaussians>)>>);

impl KeyframeMaps {
    /// How many are kept.
    const CAPACITY: usize = 4;

    fn get(&self, keyframe: usize) -> Option<Arc<Gaussians>> {
        let mut q = self.0.lock().unwrap_or_else(|e| e.into_inner());
        let at = q.iter().position(|(k, _)| *k == keyframe)?;
        let hit = q.remove(at)?;
        let m = hit.1.clone();
        q.push_front(hit);
        Some(m)
    }

    fn put(&self, keyframe: usize, map: Arc<Gaussians>) {
        let mut q = self.0.lock().unwrap_or_else(|e| e.into_inner());
        q.push_front((keyframe, map));
        q.truncate(Self::CAPACITY);
    }
}

impl Clone for KeyframeMaps {
    fn clone(&self) -> Self {
        Self::default()
    }
}

/// A failure while building the pose graph.
fn graph_error(error: PgoError) -> SlamError {
    SlamError::PoseGraph {
        stage: "pose graph",
        error,
    }
}

impl Slam {
    /// Adds keyframe `index` (> 0, at `c2w`) to the pose graph by its odometry edge from the
    /// previous keyframe, and runs the back end on it when enabled.
    pub(super) fn add_to_graph(
        &mut self,
        engine: &Engine,
        index: usize,
        c2w: &Pose,
        log: &mut FrameLog,
    ) -> Result<(), SlamError> {
        let z = self.keyframes.pose(index - 1).inverse() * c2w;
        self.edges.push(Edge {
            from: index - 1,
            to: index,
            measurement: pose_to_array(&z),
            is_loop: false,
        });
        if self.config.backend.enabled {
            let t1 = Instant::now();
            self.backend(engine, index, log)?;
            log.backend_ms = t1.elapsed().as_secs_f64() * 1e3;
        }
        Ok(())
    }

    /// The back end on new keyframe `j`: loop detection and verification, and SA-PGO when a
    /// loop was verified.
    fn backend(&mut self, engine: &Engine, j: usize, log: &mut FrameLog) -> Result<(), SlamError> {
        let poses: Vec<Pose> = self.keyframes.poses().to_vec();
        let found = self.loop_candidates(j, &poses)?;
        if !self.verify_candidates(engine, j, &found, &poses, log)? {
            return Ok(());
        }
        self.optimise(engine, j, log, &poses)
    }

    /// Loop candidates of keyframe `j`: the keyframes at least `loop_min_gap` older, within
    /// `loop_max_distance` and `loop_max_angle_deg` of it and at least `loop_min_overlap`
    /// covisible, as (covisibility, keyframe), most covisible first (ties: the older first).
    fn loop_candidates(&self, j: usize, poses: &[Pose]) -> Result<Vec<(f64, usize)>, SlamError> {
        let b = &self.config.backend;
        let mut found = Vec::new();
        let kj = self.keyframe(j)?;
        for i in 0..j.saturating_sub(b.loop_min_gap.max(1) - 1) {
            if j - i < b.loop_min_gap {
                continue;
            }
            let rel = poses[i].inverse() * poses[j];
            if rel.translation.vector.norm() > b.loop_max_distance
                || rel.rotation.angle().to_degrees() > b.loop_max_angle_deg
            {
                continue;
            }
            let ov = map::overlap(&kj.c2w, kj.depth(), &self.keyframe(i)?, &self.cam);
            if ov < b.loop_min_overlap {
                continue;
            }
            found.push((ov, i));
        }
        found.sort_by(|a, c| c.0.total_cmp(&a.0).then(a.1.cmp(&c.1)));
        Ok(found)
    }

    /// Verifies the two best loop candidates of keyframe `j`, logging each verdict and adding
    /// a loop edge for each verified one; returns whether any was.
    fn verify_candidates(
        &mut self,
        engine: &Engine,
        j: usize,
        found: &[(f64, usize)],
        poses: &[Pose],
        log: &mut FrameLog,
    ) -> Result<bool, SlamError> {
        let mut closed = false;
        for &(ov, i) in found.iter().take(2) {
            let (verdict, msg) = self.verify_loop(engine, i, j, poses, log.track_cost_used)?;
            let msg = format!("keyframe {j}: {msg} (covisibility {ov:.2})");
            self.backend_log.push(msg.clone());
            log.notes.push(msg);
            if let Some(z) = verdict {
                self.edges.push(Edge {
                    from: i,
                    to: j,
                    measurement: pose_to_array(&z),
                    is_loop: true,
                });
                closed = true;
            }
        }
        Ok(closed)
    }

    /// Render-and-compare verification of a loop between keyframes `i` (old) and `j` (new),
    /// tracking `j`'s observation from the current estimate; `own` is `j`'s own tracking cost,
    /// the scale of the cost limit. Returns the measured T_i⁻¹ T_j and the log line.
    ///
    /// First against the submap: the Gaussians anchored to keyframes up to i + `submap_lead`
    /// (the old map without what was added since). Where that is refused, against keyframe
    /// i's own map ([`Slam::keyframe_map`]; `verify_keyframe_iterations` 0 turns it off): the
    /// old submap is the current map cut by anchors, so after a long walk the Gaussians of the
    /// old place have been pruned, re-added under later anchors or fitted again from drifted
    /// poses, and the cut covers 10-20% of the new view at a cost of 10-25 even from the true
    /// pose (2000-frame room1 walk at 80x45), where the keyframe's own map still matches.
    pub fn verify_loop(
        &self,
        engine: &Engine,
        i: usize,
        j: usize,
        poses: &[Pose],
        own: f64,
    ) -> Result<(Option<Pose>, String), SlamError> {
        let b = &self.config.backend;
        let kf = self.keyframe(j)?;
        let obs = Observation {
            rgb: kf.rgb(),
            depth: kf.depth(),
        };
        let hi = (i + b.submap_lead) as u32;
        let keep: Vec<bool> = self.map.anchors.iter().map(|a| *a <= hi).collect();
        let sub = self.map.gaussians.select(&keep);
        // The submap lives in the world frame as currently estimated: j's current estimate.
        let (w2c, msg) = self.verify_against(engine, &sub, &obs, &poses[j].inverse(), own)?;
        let msg = format!("loop {i}-{j}: submap {msg}");
        if let Some(w2c) = w2c {
            return Ok((Some(poses[i].inverse() * w2c.inverse()), msg));
        }
        if b.verify_keyframe_iterations == 0 {
            return Ok((None, msg));
        }
        // Keyframe i's map lives in its camera frame: j's current estimate relative to i.
        let own_map = self.keyframe_map(engine, i)?;
        let rel = poses[i].inverse() * poses[j];
        let (w2c, msg2) = self.verify_against(engine, &own_map, &obs, &rel.inverse(), own)?;
        Ok((
            w2c.map(|w| w.inverse()),
            format!("{msg}; keyframe {i}'s own map {msg2}"),
        ))
    }

    /// Tracks `obs` against `map` from world-to-camera `init` and judges the result by the
    /// tracked fraction and the cost limit (`own`: the new keyframe's own tracking cost).
    /// Returns the tracked world-to-camera when verified, and the verdict's text.
    fn verify_against(
        &self,
        engine: &Engine,
        map: &Gaussians,
        obs: &Observation,
        init: &Pose,
        own: f64,
    ) -> Result<(Option<Pose>, String), SlamError> {
        let b = &self.config.backend;
        if map.is_empty() {
            return Ok((None, "is empty: refused".into()));
        }
        // The guess of a loop is the pose graph's, not a motion prediction: no motion prior
        // holds the pose near it, and a deeper pyramid widens the basin it converges from.
        let params = TrackParams {
            coarse_levels: self.config.track.coarse_levels.max(1),
            coarse_max_width: b.verify_coarse_max_width,
            coarse_iterations: b.verify_coarse_iterations,
            ..self.config.tracking_params(false)
        };
        match track::track(engine, map, &self.cam, &self.raster, obs, init, &params) {
            Ok(r) => {
                let limit = b.verify_max_cost.max(b.verify_cost_ratio * own);
                let ok = r.valid_fraction >= b.verify_min_valid && r.final_cost_used <= limit;
                let msg = format!(
                    "of {} Gaussians, tracked {:.0}% of the image, cost per used pixel {:.3} (limit {:.2}): {}",
                    map.len(),
                    100.0 * r.valid_fraction,
                    r.final_cost_used,
                    limit,
                    if ok { "verified" } else { "refused" }
                );
                Ok((ok.then_some(r.world_to_camera), msg))
            }
            Err(TrackError::Render(e)) => Err(e.into()),
            Err(e) => Ok((None, format!("not tracked ({e})"))),
        }
    }

    /// Keyframe `i`'s own map, in its camera frame: its colour and depth back-projected (every
    /// `init_stride`-th pixel, as the first keyframe) and fitted to its images for
    /// `verify_keyframe_iterations` steps. It depends on nothing but the keyframe's images
    /// and the configuration, so the few kept for the next loops (consecutive keyframes test
    /// the same old ones) are what a fresh build would give, and a resumed run builds them
    /// again to the same bits.
    fn keyframe_map(&self, engine: &Engine, i: usize) -> Result<Arc<Gaussians>, SlamError> {
        if let Some(m) = self.keyframe_maps.get(i) {
            return Ok(m);
        }
        let mut kf = self.keyframe(i)?;
        kf.c2w = Pose::identity();
        let mut p = self.config.map.clone();
        p.densify_stride = self.config.init_stride;
        let mut m = map::GaussianMap::default();
        map::densify(&mut m, 0, &kf, None, &self.cam, &p);
        let iterations = self.config.backend.verify_keyframe_iterations;
        map::optimize_window(
            engine,
            &mut m,
            &[&kf],
            &self.cam,
            &self.raster,
            &p,
            iterations,
        )?;
        let m = Arc::new(m.gaussians);
        self.keyframe_maps.put(i, m.clone());
        Ok(m)
    }

    /// SA-PGO on the keyframe graph (odometry and loop edges, and the external position fixes
    /// as unary factors, which the connectivity check counts as edges to a ground node); the
    /// corrected keyframe poses move their Gaussians and frames.
    fn optimise(
        &mut self,
        engine: &Engine,
        j: usize,
        log: &mut FrameLog,
        poses: &[Pose],
    ) -> Result<(), SlamError> {
        let mut graph = self.build_graph(poses)?;
        let (lm, report) = self.solve(engine, j, log.track_cost_used, poses, &mut graph)?;
        self.record_connectivity(j, &graph, &report, log);
        if lm.is_none() {
            return Ok(());
        }
        self.apply_correction(&graph, poses);
        Ok(())
    }

    /// The keyframe graph at `poses` (keyframe 0 fixed): the stored odometry and loop edges,
    /// and the external position fixes and plane observations of those keyframes.
    fn build_graph(&self, poses: &[Pose]) -> Result<PoseGraph, SlamError> {
        let b = &self.config.backend;
        let mut graph = PoseGraph::new();
        for (k, p) in poses.iter().enumerate() {
            graph.add_vertex(k, *p).map_err(graph_error)?;
        }
        graph.vertices[0].fixed = true;
        for e in &self.edges {
            let info = diag_information(if e.is_loop {
                b.loop_sigma
            } else {
                b.odometry_sigma
            });
            graph
                .add_edge(
                    e.from,
                    e.to,
                    pose_from_array(&e.measurement),
                    info,
                    if e.is_loop {
                        Robust::Huber(1.0)
                    } else {
                        Robust::None
                    },
                )
                .map_err(graph_error)?;
        }
        for p in self.priors.iter().filter(|p| p.keyframe < poses.len()) {
            let c = nalgebra::Matrix3::from_row_slice(&p.covariance);
            graph
                .add_position_prior(
                    p.keyframe,
                    nalgebra::Vector3::from_row_slice(&p.position),
                    c,
                    Robust::Huber(b.prior_huber),
                )
                .map_err(graph_error)?;
        }
        for p in self.planes.iter().filter(|p| p.keyframe < poses.len()) {
            graph
                .add_factor(std::sync::Arc::new(
                    p.factor(p.keyframe, Robust::Huber(b.prior_huber)),
                ))
                .map_err(graph_error)?;
        }
        Ok(graph)
    }

    /// Runs SA-PGO on `graph`; loop edges its connectivity check asks for are verified by
    /// render-and-compare ([`Slam::verify_loop`]; `current_cost` is keyframe `j`'s own tracking
    /// cost) and the verified ones kept as loop edges.
    fn solve(
        &mut self,
        engine: &Engine,
        j: usize,
        current_cost: f64,
        poses: &[Pose],
        graph: &mut PoseGraph,
    ) -> Result<(Option<LmReport>, ConnectivityReport), SlamError> {
        let b = self.config.backend.clone();
        let params = SaPgoParams {
            tau: b.tau,
            ..Default::default()
        };
        let mut extra: Vec<(usize, usize, Pose)> = Vec::new();
        let mut verify = |i: usize, k: usize, _g: &PoseGraph| -> Option<(Pose, Matrix6<f64>)> {
            let (old, new) = (i.min(k), i.max(k));
            let own = if new == j {
                current_cost
            } else {
                self.tracking_cost(new)
            };
            match self.verify_loop(engine, old, new, poses, own) {
                Ok((Some(z), _)) => {
                    extra.push((old, new, z));
                    Some((
                        if old == i { z } else { z.inverse() },
                        diag_information(b.loop_sigma),
                    ))
                }
                _ => None,
            }
        };
        let result =
            sa_pgo(graph, &params, &LmParams::default(), &mut verify).map_err(|error| {
                SlamError::PoseGraph {
                    stage: "SA-PGO",
                    error,
                }
            })?;
        for (i, k, z) in extra {
            self.edges.push(Edge {
                from: i,
                to: k,
                measurement: pose_to_array(&z),
                is_loop: true,
            });
        }
        Ok(result)
    }

    /// Logs SA-PGO's connectivity decisions on keyframe `j` to the back-end log and `log`.
    fn record_connectivity(
        &mut self,
        j: usize,
        graph: &PoseGraph,
        report: &ConnectivityReport,
        log: &mut FrameLog,
    ) {
        for l in &report.log {
            self.backend_log.push(format!("keyframe {j}: {l}"));
        }
        if let Some(l0) = report.lambda_without_priors {
            let msg = format!(
                "keyframe {j}: lambda2 without the {} position priors {l0:.6e}, with them {:.6e}",
                graph.position_priors.len(),
                report.lambda_before
            );
            self.backend_log.push(msg);
        }
        log.notes.push(format!(
            "SA-PGO: lambda2 {:.3e} -> {:.3e}, kappa {:.3} -> {:.3} (tau {}), {}",
            report.lambda_before,
            report.lambda_after,
            report.lambda_before / report.reference,
            report.lambda_after / report.reference,
            self.config.backend.tau,
            if report.passed {
                "optimised"
            } else {
                "not optimised"
            }
        ));
    }

    /// Moves the keyframes from `poses` to the optimised `graph`'s poses, their anchored
    /// Gaussians with them, and every frame with its keyframe.
    fn apply_correction(&mut self, graph: &PoseGraph, poses: &[Pose]) {
        let new: Vec<Pose> = graph.vertices.iter().map(|v| v.pose).collect();
        map::apply_corrections(&mut self.map, poses, &new);
        for (k, p) in self.keyframes.poses_mut().iter_mut().zip(&new) {
            *k = track::renormalized(p);
        }
        for (f, (a, rel)) in self.attach.iter().enumerate() {
            self.poses[f] = track::renormalized(&(new[*a] * rel));
        }
    }

    /// Keyframe `k`'s own tracking cost per used pixel (0 when it was not tracked).
    fn tracking_cost(&self, k: usize) -> f64 {
        let frame = self.keyframes.frame(k);
        self.log
            .iter()
            .find(|l| l.frame == frame)
            .map_or(0.0, |l| l.track_cost_used)
    }

    /// Optimises the keyframe graph with the external position fixes and plane observations
    /// now (SA-PGO: the connectivity check counts the fixes as edges to a ground node), moving
    /// the Gaussians and frames with their keyframes; the decisions go to the back-end log and
    /// to the last frame's log. Nothing happens before two keyframes or without external
    /// factors.
    pub fn optimise_with_priors(&mut self, engine: &Engine) -> Result<(), SlamError> {
        if self.keyframes.len() < 2 || (self.priors.is_empty() && self.planes.is_empty()) {
            return Ok(());
        }
        let Some(mut log) = self.log.last().cloned() else {
            return Ok(());
        };
        let j = self.keyframes.len() - 1;
        let poses: Vec<Pose> = self.keyframes.poses().to_vec();
        let t0 = Instant::now();
        self.optimise(engine, j, &mut log, &poses)?;
        log.backend_ms += t0.elapsed().as_secs_f64() * 1e3;
        *self.log.last_mut().expect("cloned from it") = log;
        Ok(())
    }
}

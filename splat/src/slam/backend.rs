//! The back end: each new keyframe joins the pose graph by an odometry edge; older keyframes
//! close in pose and covisible with it are loop candidates, verified by render-and-compare
//! against the old part of the map; a verified loop (or external fixes) runs SA-PGO on the
//! keyframe graph, and the corrected keyframe poses move their Gaussians and frames.
//!
//! One method per step: [`Slam::loop_candidates`] (detection), [`Slam::verify_loop`] and
//! [`Slam::verify_candidates`] (verification), [`Slam::build_graph`] (the graph),
//! [`Slam::solve`] (SA-PGO), [`Slam::record_connectivity`] (its report) and
//! [`Slam::apply_correction`] (moving the map and the frames).

use super::{Edge, FrameLog, Slam, SlamError, pose_from_array, pose_to_array};
use crate::engine::Engine;
use crate::lie::Pose;
use crate::map;
use crate::pgo::{LmParams, LmReport, PgoError, PoseGraph, Robust};
use crate::spectral::{ConnectivityReport, SaPgoParams, sa_pgo};
use crate::track::{self, Observation, TrackError};
use nalgebra::Matrix6;
use std::time::Instant;

/// The information matrix of standard deviations `sigma`: translation (m), rotation (degrees).
fn diag_information(sigma: [f64; 2]) -> Matrix6<f64> {
    let (it, ir) = (
        1.0 / (sigma[0] * sigma[0]),
        1.0 / sigma[1].to_radians().powi(2),
    );
    Matrix6::from_diagonal(&nalgebra::Vector6::new(it, it, it, ir, ir, ir))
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

    /// Render-and-compare verification of a loop between keyframes `i` (old) and `j` (new):
    /// track `j`'s observation against the Gaussians anchored to keyframes up to
    /// i + `submap_lead` (the old map, without what was added since); `own` is `j`'s own
    /// tracking cost, the scale of the cost limit. Returns the measured T_i⁻¹ T_j.
    fn verify_loop(
        &self,
        engine: &Engine,
        i: usize,
        j: usize,
        poses: &[Pose],
        own: f64,
    ) -> Result<(Option<Pose>, String), SlamError> {
        let b = &self.config.backend;
        let hi = (i + b.submap_lead) as u32;
        let keep: Vec<bool> = self.map.anchors.iter().map(|a| *a <= hi).collect();
        let sub = self.map.gaussians.select(&keep);
        if sub.is_empty() {
            return Ok((None, format!("loop {i}-{j}: empty submap")));
        }
        let kf = self.keyframe(j)?;
        let obs = Observation {
            rgb: kf.rgb(),
            depth: kf.depth(),
        };
        // The submap lives in keyframe i's frame as currently estimated: express j's current
        // estimate there through the stored poses.
        let init = poses[j].inverse();
        match track::track(
            engine,
            &sub,
            &self.cam,
            &self.raster,
            &obs,
            &init,
            &self.config.track,
        ) {
            Ok(r) => {
                let limit = b.verify_max_cost.max(b.verify_cost_ratio * own);
                let ok = r.valid_fraction >= b.verify_min_valid && r.final_cost_used <= limit;
                let msg = format!(
                    "loop {i}-{j}: submap of {} Gaussians, tracked {:.0}% of the image, cost per used pixel {:.3} (limit {:.2}): {}",
                    sub.len(),
                    100.0 * r.valid_fraction,
                    r.final_cost_used,
                    limit,
                    if ok { "verified" } else { "refused" }
                );
                if !ok {
                    return Ok((None, msg));
                }
                let j_in_i = r.world_to_camera.inverse();
                Ok((Some(poses[i].inverse() * j_in_i), msg))
            }
            Err(TrackError::Render(e)) => Err(e.into()),
            Err(e) => Ok((None, format!("loop {i}-{j}: not tracked ({e})"))),
        }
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

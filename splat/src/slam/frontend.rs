//! The front end: every frame is checked, tracked against the map from the constant-velocity
//! prediction (or held when it cannot be), attached to the last keyframe, and made a keyframe
//! when it is due or its covisibility with the last keyframe drops; a keyframe densifies the
//! map, optimises the window of the keyframes that overlap it most, and prunes.

use super::{FrameLog, KeyframeCorrection, Slam, SlamError, zero_invalid_depth};
use crate::engine::Engine;
use crate::lie::Pose;
use crate::map::{self, Keyframe};
use crate::track::{self, Observation, TrackError, TrackResult};
use std::time::Instant;

/// Poses before a frame (besides the constant-velocity prediction) that it is also tracked
/// from after a lost, poor or held frame.
const RECOVERY_STARTS: usize = 3;

/// The log of frame `frame` before anything happened to it.
fn empty_log(frame: usize) -> FrameLog {
    FrameLog {
        frame,
        keyframe: false,
        track_iterations: 0,
        track_cost: [0.0; 2],
        track_levels: Vec::new(),
        track_valid: 0.0,
        converged: false,
        track_conditioning: 0.0,
        track_held_directions: 0,
        track_ms: 0.0,
        map_ms: 0.0,
        backend_ms: 0.0,
        gaussians: 0,
        mapping: None,
        notes: Vec::new(),
        tracked: false,
        poor: false,
        track_cost_used: 0.0,
        held: false,
    }
}

/// `pose` as `correct` corrects it (a finite correction, renormalised, noted in `log`), or
/// `pose` itself.
fn corrected(
    pose: Pose,
    depth: &[f32],
    correct: &mut KeyframeCorrection<'_>,
    log: &mut FrameLog,
) -> Pose {
    let Some(p) = correct(&pose, depth).filter(|p| {
        p.translation.vector.iter().all(|v| v.is_finite())
            && p.rotation.coords.iter().all(|v| v.is_finite())
    }) else {
        return pose;
    };
    let p = track::renormalized(&p);
    let d = pose.inverse() * p;
    log.notes.push(format!(
        "pose corrected by {:.2} mm, {:.3} deg",
        1e3 * d.translation.vector.norm(),
        d.rotation.angle().to_degrees()
    ));
    p
}

impl Slam {
    /// Processes the next frame (sequence index `frame`).
    pub fn process(
        &mut self,
        engine: &Engine,
        frame: usize,
        rgb: &[[f32; 3]],
        depth: &[f32],
    ) -> Result<&FrameLog, SlamError> {
        self.process_corrected(engine, frame, rgb, depth, &mut |_, _| None)
    }

    /// [`Slam::process`], with `correct` asked for every tracked frame's pose before it is
    /// kept: given the tracked camera-to-world pose and the frame's depth (0 where invalid),
    /// an outside source (e.g. planes known in the SLAM frame) may return a better pose. A
    /// keyframe's Gaussians are then placed, and the window optimised, from that pose; a
    /// correction made only after mapping would leave the map where the tracker put it, and
    /// the frames tracked against the map would follow the map, not the keyframes. Frames
    /// that are not mapped (between keyframes, or poorly tracked, as in the dark) are held by
    /// it too.
    pub fn process_corrected(
        &mut self,
        engine: &Engine,
        frame: usize,
        rgb: &[[f32; 3]],
        depth: &[f32],
        correct: &mut KeyframeCorrection<'_>,
    ) -> Result<&FrameLog, SlamError> {
        let bound = self.config.map.max_keyframe_images;
        if bound > 0 && !self.keyframes.has_source() {
            return Err(SlamError::Config(format!(
                "map.max_keyframe_images {bound} needs a source to read the keyframe images it gives up again (Slam::set_image_source)"
            )));
        }
        let depth = self.checked_depth(frame, rgb, depth)?;
        let np = (self.cam.width * self.cam.height) as usize;
        let valid_depth = depth.iter().filter(|z| **z > 0.0).count() as f64 / np as f64;
        let mut log = empty_log(frame);
        let obs_ok = valid_depth >= self.config.min_valid_depth;
        if self.poses.is_empty() {
            if !obs_ok {
                return Err(SlamError::Frame {
                    frame,
                    message: format!(
                        "the first frame needs valid depth ({:.1}% valid)",
                        100.0 * valid_depth
                    ),
                });
            }
            self.poses.push(self.origin);
            self.frame_ids.push(frame);
            self.attach.push((0, Pose::identity()));
            self.add_keyframe(engine, frame, rgb, &depth, &mut log)?;
            log.gaussians = self.map.gaussians.len();
            log.tracked = true;
            self.log.push(log);
            return Ok(self.log.last().expect("just pushed"));
        }

        // Tracking from the constant-velocity prediction.
        let n = self.poses.len();
        // A pose held by an outside fix is not a motion: the velocity between it and its
        // neighbour is the fix's noise (a radio-held rotation can be degrees off, which the
        // extrapolation would double), so after one the prediction is the last pose.
        let held = self.log.iter().rev().take(2).any(|l| l.held);
        let pred = if n >= 2 && !held {
            track::predict_constant_velocity(&self.poses[n - 2], &self.poses[n - 1])
        } else {
            self.poses[n - 1]
        };
        let t0 = Instant::now();
        let (pose, tracked) = if obs_ok {
            self.track_frame(engine, rgb, &depth, &pred, correct, &mut log)?
        } else {
            log.notes.push(format!(
                "only {:.1}% valid depth: kept the prediction, not mapped",
                100.0 * valid_depth
            ));
            (pred, false)
        };
        log.track_ms = t0.elapsed().as_secs_f64() * 1e3;
        self.poses.push(pose);
        self.frame_ids.push(frame);
        let last_kf = self.keyframes.len() - 1;
        self.attach.push((
            last_kf,
            track::renormalized(&(self.keyframes.pose(last_kf).inverse() * pose)),
        ));

        log.tracked = tracked;
        if tracked && !log.poor && self.is_keyframe_due(frame, &pose, &depth, &mut log)? {
            self.add_keyframe(engine, frame, rgb, &depth, &mut log)?;
            let kf = self.keyframes.len() - 1;
            *self.attach.last_mut().expect("pushed") = (kf, Pose::identity());
        }
        log.gaussians = self.map.gaussians.len();
        self.log.push(log);
        Ok(self.log.last().expect("just pushed"))
    }

    /// Checks frame `frame`'s sizes and colours; returns its depth with every invalid value
    /// (non-finite or not positive) set to 0.
    fn checked_depth(
        &self,
        frame: usize,
        rgb: &[[f32; 3]],
        depth: &[f32],
    ) -> Result<Vec<f32>, SlamError> {
        let np = (self.cam.width * self.cam.height) as usize;
        let bad = |message: String| SlamError::Frame { frame, message };
        if rgb.len() != np || depth.len() != np {
            return Err(bad(format!(
                "{} colour and {} depth pixels, the camera has {np}",
                rgb.len(),
                depth.len()
            )));
        }
        if let Some(i) = rgb.iter().position(|c| !c.iter().all(|v| v.is_finite())) {
            return Err(bad(format!("non-finite colour at pixel {i}")));
        }
        let mut depth = depth.to_vec();
        zero_invalid_depth(&mut depth);
        Ok(depth)
    }

    /// Tracks a frame against the map from the prediction `pred`, applies `correct` and judges
    /// the result (poor tracking is marked in `log`); returns the pose and whether tracking
    /// produced it (a lost frame holds the last pose: extrapolating a lost camera only takes it
    /// further).
    fn track_frame(
        &self,
        engine: &Engine,
        rgb: &[[f32; 3]],
        depth: &[f32],
        pred: &Pose,
        correct: &mut KeyframeCorrection<'_>,
        log: &mut FrameLog,
    ) -> Result<(Pose, bool), SlamError> {
        let obs = Observation { rgb, depth };
        let params = self.config.tracking_params(self.velocity_is_tracked());
        // After a lost, poor or externally held frame the velocity is not to be trusted (a
        // held frame's rotation can be degrees off, and the prediction doubles that): the
        // frame is tracked from each of the last `RECOVERY_STARTS` poses too (each held one
        // an independent fix, each lost one a further extrapolation), and the start that fits
        // the image better (lower mean cost over all observed pixels) wins.
        let recovering = self.log.last().is_some_and(|l| !l.fixed_by_tracking());
        let mut starts = vec![(*pred, 0)];
        if recovering {
            for (back, p) in self.poses.iter().rev().take(RECOVERY_STARTS).enumerate() {
                if starts.iter().all(|(s, _)| s != p) {
                    starts.push((*p, back + 1));
                }
            }
        }
        // The best result so far, the start it came from (frames back; 0: the prediction),
        // and the renders of every start that tracked.
        let mut best: Option<(TrackResult, usize)> = None;
        let mut first_error = None;
        let mut prediction_cost = None;
        let mut renders = 0;
        for (start, back) in &starts {
            match track::track(
                engine,
                &self.map.gaussians,
                &self.cam,
                &self.raster,
                &obs,
                &start.inverse(),
                &params,
            ) {
                Err(TrackError::Render(e)) => return Err(e.into()),
                Err(e) => {
                    first_error.get_or_insert(e);
                }
                Ok(r) => {
                    renders += r.iterations;
                    if *back == 0 {
                        prediction_cost = Some(r.final_cost);
                    }
                    if best
                        .as_ref()
                        .is_none_or(|(b, _)| r.final_cost < b.final_cost)
                    {
                        best = Some((r, *back));
                    }
                }
            }
        }
        if let Some((r, back)) = &best
            && *back > 0
        {
            let against = prediction_cost.map_or_else(
                || "; tracking from the prediction failed".to_string(),
                |c| format!(" against {c:.3}"),
            );
            log.notes.push(format!(
                "tracked from the pose {back} frame(s) back rather than the prediction (cost {:.3}{against})",
                r.final_cost
            ));
        }
        let result = match (best, first_error) {
            (Some((r, _)), _) => Ok(TrackResult {
                iterations: renders,
                ..r
            }),
            (None, Some(e)) => Err(e),
            (None, None) => unreachable!("at least one start"),
        };
        match result {
            Ok(r) => {
                let tracked = track::renormalized(&r.world_to_camera.inverse());
                let pose = corrected(tracked, depth, correct, log);
                log.track_iterations = r.iterations;
                log.track_cost = [r.initial_cost, r.final_cost];
                log.track_levels = r.levels.iter().map(|l| [l.0, l.1, l.2 as f64]).collect();
                log.track_valid = r.valid_fraction;
                log.converged = r.converged;
                log.track_conditioning = r.conditioning;
                log.track_held_directions = r.held_directions;
                log.track_cost_used = r.final_cost_used;
                let limit = self.poor_track_limit();
                if r.final_cost_used > limit || r.valid_fraction < self.config.poor_track_valid {
                    log.poor = true;
                    log.notes.push(format!(
                        "poor tracking (cost per used pixel {:.2}, limit {:.2}; {:.0}% of the image used): not mapped",
                        r.final_cost_used,
                        limit,
                        100.0 * r.valid_fraction
                    ));
                }
                Ok((pose, true))
            }
            Err(TrackError::Render(e)) => Err(e.into()),
            Err(e) => {
                log.notes
                    .push(format!("not tracked ({e}); kept the last pose"));
                Ok((*self.poses.last().expect("a frame before"), false))
            }
        }
    }

    /// Whether the constant-velocity prediction comes from two frames that tracking fixed
    /// (tracked, not poor). Only then does the motion prior hold the next pose near it: the
    /// second frame starts from the first's pose, with no velocity to predict from, and a
    /// velocity taken from a lost frame (kept at a prediction) or one held by an outside
    /// position (a radio fix, centimetres off) would hold the camera where it is not.
    fn velocity_is_tracked(&self) -> bool {
        let n = self.log.len();
        n >= 2 && self.log[n - 2..].iter().all(FrameLog::fixed_by_tracking)
    }

    /// The final cost per used pixel above which a tracked frame is poor: `poor_track_factor`
    /// times the median of the last ten good frames' (at least `poor_track_min`; none before
    /// there are good frames).
    fn poor_track_limit(&self) -> f64 {
        let mut recent: Vec<f64> = self
            .log
            .iter()
            .rev()
            .filter(|l| l.tracked && !l.poor && l.track_cost_used > 0.0)
            .take(10)
            .map(|l| l.track_cost_used)
            .collect();
        recent.sort_by(f64::total_cmp);
        recent.get(recent.len() / 2).map_or(f64::INFINITY, |m| {
            (m * self.config.poor_track_factor).max(self.config.poor_track_min)
        })
    }

    /// The keyframe decision for a well tracked frame at `pose`: `keyframe_every` frames after
    /// the last keyframe, or sooner when its covisibility with it drops below
    /// `keyframe_min_overlap` (noted in `log`).
    fn is_keyframe_due(
        &self,
        frame: usize,
        pose: &Pose,
        depth: &[f32],
        log: &mut FrameLog,
    ) -> Result<bool, SlamError> {
        let last = self.keyframes.len() - 1;
        if frame.saturating_sub(self.keyframes.frame(last)) >= self.config.keyframe_every {
            return Ok(true);
        }
        if self.config.keyframe_min_overlap > 0.0 {
            let ov = map::overlap(pose, depth, &self.keyframe(last)?, &self.cam);
            if ov < self.config.keyframe_min_overlap {
                log.notes
                    .push(format!("keyframe by covisibility ({ov:.2} with the last)"));
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// The earlier keyframes by their covisibility with `kf`, most first (ties: the most
    /// recent first): the candidates of its mapping window.
    fn window_candidates(&self, kf: &Keyframe) -> Result<Vec<(f64, usize)>, SlamError> {
        let mut scored = Vec::with_capacity(self.keyframes.len());
        for i in 0..self.keyframes.len() {
            let k = self.keyframe(i)?;
            scored.push((map::overlap(&kf.c2w, kf.depth(), &k, &self.cam), i));
        }
        scored.sort_by(|a, b| b.0.total_cmp(&a.0).then(b.1.cmp(&a.1)));
        Ok(scored)
    }

    /// Makes the frame just pushed (pose last in `poses`) keyframe `keyframes.len()`: densifies
    /// the map where it misses the frame, optimises the window, prunes, and adds the keyframe to
    /// the pose graph (which runs the back end).
    fn add_keyframe(
        &mut self,
        engine: &Engine,
        frame: usize,
        rgb: &[[f32; 3]],
        depth: &[f32],
        log: &mut FrameLog,
    ) -> Result<(), SlamError> {
        let t0 = Instant::now();
        let c2w = *self.poses.last().expect("pose pushed first");
        let kf = Keyframe::new(frame, c2w, rgb.to_vec(), depth.to_vec());
        let index = self.keyframes.len();
        let p = self.config.map.clone();
        let first = index == 0;
        let render = if first {
            None
        } else {
            Some(engine.render(
                &self.map.gaussians,
                &map::camera_at(&self.cam, &c2w),
                &self.raster,
            )?)
        };
        let mut dp = p.clone();
        if first {
            dp.densify_stride = self.config.init_stride;
        }
        let added = map::densify(
            &mut self.map,
            index as u32,
            &kf,
            render.as_ref(),
            &self.cam,
            &dp,
        );
        // The window: this keyframe and the earlier ones that overlap it most (ties: recent).
        let scored = self.window_candidates(&kf)?;
        self.keyframes.push(kf.clone());
        let mut window: Vec<Keyframe> = vec![kf];
        for (_, i) in scored.iter().take(p.window.saturating_sub(1)) {
            window.push(self.keyframe(*i)?);
        }
        let window: Vec<&Keyframe> = window.iter().collect();
        let iterations = if first {
            p.first_iterations
        } else {
            p.iterations
        };
        let (first_loss, last_loss) = map::optimize_window(
            engine,
            &mut self.map,
            &window,
            &self.cam,
            &self.raster,
            &p,
            iterations,
        )?;
        let wlen = window.len();
        let pruned = map::prune(&mut self.map, &p);
        log.keyframe = true;
        log.mapping = Some(map::MapReport {
            added,
            pruned,
            iterations,
            first_loss,
            last_loss,
            window: wlen,
        });
        log.map_ms = t0.elapsed().as_secs_f64() * 1e3;
        if index > 0 {
            self.add_to_graph(engine, index, &c2w, log)?;
        }
        Ok(())
    }
}

//! Smooth, seeded, handheld-like 6-DoF camera paths through the free space of a room.
//!
//! The position follows a centripetal Catmull–Rom spline through random waypoints (each pair
//! joined by a collision-free straight segment), walked at a slowly varying speed; the camera
//! looks at a target that glides between furniture and wall points; a small multi-sine jitter in
//! position and roll imitates a hand. Every frame is checked: camera height, clearance from walls
//! and furniture, speed, turn rate, and distance to what it looks at. A path that fails is
//! redrawn with the next sub-seed.

use crate::camera::{look_at, rotation_angle_between, translation};
use crate::rng::Rng;
use crate::scene::Scene;
use glam::{DMat4, DVec3};

/// Limits of a generated trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajectoryOptions {
    /// Frames per second of the sequence.
    pub fps: f64,
    /// Mean walking speed, m/s (Replica sequences move at roughly 0.1–0.4 m/s).
    pub speed: f64,
    /// Camera height range, metres.
    pub height: (f64, f64),
    /// Minimum distance from the camera centre to any surface, metres.
    pub clearance: f64,
    /// Largest rotation between consecutive frames, radians per second.
    pub max_turn_rate: f64,
    /// Smallest distance to the surface hit by the optical axis, metres.
    pub min_view_depth: f64,
    /// Out and back: the first ⌈n/2⌉ frames walk the path, the rest walk it back (frame
    /// n − 1 − f at the place of frame f, looking at the same targets), so the sequence
    /// revisits where it started.
    pub revisit: bool,
    /// A circuit: the path returns to its first waypoint along a different way, looking at
    /// its first target again, so the end sees what the start saw after a tour of the room
    /// (the sequence on which a tracker's drift accumulates and a loop closure can remove it;
    /// an out-and-back `revisit` is tracked against the map it built on the way out).
    pub closed: bool,
}

impl Default for TrajectoryOptions {
    fn default() -> Self {
        Self {
            fps: 30.0,
            speed: 0.25,
            height: (1.0, 1.8),
            clearance: 0.3,
            max_turn_rate: 50f64.to_radians(),
            min_view_depth: 0.6,
            revisit: false,
            closed: false,
        }
    }
}

/// Why no trajectory could be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("no valid {frames}-frame trajectory in scene {scene} after {attempts} attempts: {last}")]
pub struct TrajectoryError {
    /// Scene name.
    pub scene: String,
    /// Frames asked for.
    pub frames: usize,
    /// Attempts made.
    pub attempts: usize,
    /// Why the last attempt failed.
    pub last: String,
}

fn catmull_rom(p: [DVec3; 4], t: f64) -> DVec3 {
    // Centripetal parametrisation (alpha = 1/2): no cusps or self-intersections within a segment.
    let knot = |a: DVec3, b: DVec3| (b - a).length().sqrt().max(1e-6);
    let t0 = 0.0;
    let t1 = t0 + knot(p[0], p[1]);
    let t2 = t1 + knot(p[1], p[2]);
    let t3 = t2 + knot(p[2], p[3]);
    let u = t1 + (t2 - t1) * t;
    let a1 = p[0] * ((t1 - u) / (t1 - t0)) + p[1] * ((u - t0) / (t1 - t0));
    let a2 = p[1] * ((t2 - u) / (t2 - t1)) + p[2] * ((u - t1) / (t2 - t1));
    let a3 = p[2] * ((t3 - u) / (t3 - t2)) + p[3] * ((u - t2) / (t3 - t2));
    let b1 = a1 * ((t2 - u) / (t2 - t0)) + a2 * ((u - t0) / (t2 - t0));
    let b2 = a2 * ((t3 - u) / (t3 - t1)) + a3 * ((u - t1) / (t3 - t1));
    b1 * ((t2 - u) / (t2 - t1)) + b2 * ((u - t1) / (t2 - t1))
}

/// Samples a spline through `pts` (with mirrored end points) at `per_segment` steps per segment.
fn spline(pts: &[DVec3], per_segment: usize) -> Vec<DVec3> {
    let n = pts.len();
    let at = |i: isize| -> DVec3 {
        if i < 0 {
            pts[0] * 2.0 - pts[1]
        } else if i as usize >= n {
            pts[n - 1] * 2.0 - pts[n - 2]
        } else {
            pts[i as usize]
        }
    };
    let mut out = Vec::with_capacity(n * per_segment);
    for s in 0..n - 1 {
        let i = s as isize;
        let quad = [at(i - 1), at(i), at(i + 1), at(i + 2)];
        for k in 0..per_segment {
            out.push(catmull_rom(quad, k as f64 / per_segment as f64));
        }
    }
    out.push(pts[n - 1]);
    out
}

/// A point of the dense curve at arc length `s`.
fn at_arc_length(curve: &[DVec3], cum: &[f64], s: f64) -> DVec3 {
    let i = cum.partition_point(|&c| c <= s).clamp(1, curve.len() - 1);
    let (s0, s1) = (cum[i - 1], cum[i]);
    let t = if s1 > s0 { (s - s0) / (s1 - s0) } else { 0.0 };
    curve[i - 1].lerp(curve[i], t.clamp(0.0, 1.0))
}

fn segment_clear(scene: &Scene, a: DVec3, b: DVec3, clearance: f64) -> bool {
    let steps = ((b - a).length() / 0.05).ceil().max(1.0) as usize;
    (0..=steps).all(|k| scene.clearance(a.lerp(b, k as f64 / steps as f64)) >= clearance)
}

/// Multi-sine jitter: three incommensurate frequencies with random phases.
struct Jitter {
    terms: Vec<(f64, f64, f64)>,
}

impl Jitter {
    fn new(rng: &mut Rng, amplitude: f64, freqs: [f64; 3]) -> Self {
        let terms = freqs
            .iter()
            .map(|&f| {
                (
                    amplitude * rng.range(0.5, 1.0) / 3.0,
                    std::f64::consts::TAU * f * rng.range(0.8, 1.25),
                    rng.range(0.0, std::f64::consts::TAU),
                )
            })
            .collect();
        Self { terms }
    }
    fn at(&self, t: f64) -> f64 {
        self.terms
            .iter()
            .map(|&(a, w, p)| a * (w * t + p).sin())
            .sum()
    }
}

/// Generates `frames` camera-to-world poses for `scene`.
pub fn generate(
    scene: &Scene,
    frames: usize,
    seed: u64,
    opts: &TrajectoryOptions,
) -> Result<Vec<DMat4>, TrajectoryError> {
    let attempts = 200;
    let mut last = String::from("no attempt");
    // The plain draws first (every sequence they can make stays as it was); a long walk that
    // none of them gets through (each extra leg is another chance of a dead end or a gaze
    // swing faster than the turn-rate limit) is drawn again by patient walks: a dead end
    // backs off one waypoint, and the gaze follows its target at most at 3/4 of the limit.
    for patient in [false, true] {
        for attempt in 0..attempts {
            let stream = if patient { 0x9A71_0000 } else { 0x7_4A1 } + attempt as u64;
            let mut rng = Rng::new(seed, stream);
            match attempt_path(scene, frames, &mut rng, opts, patient) {
                Ok(poses) => match check(scene, &poses, opts) {
                    Ok(()) => return Ok(poses),
                    Err(e) => last = e,
                },
                Err(e) => last = e,
            }
        }
    }
    Err(TrajectoryError {
        scene: scene.name.clone(),
        frames,
        attempts: 2 * attempts,
        last,
    })
}

/// The look direction of every frame of a patient walk: turning from the last towards its
/// target by at most `rate` radians per frame.
fn gaze(positions: &[DVec3], targets: &[DVec3], rate: f64) -> Vec<DVec3> {
    let mut out: Vec<DVec3> = Vec::with_capacity(positions.len());
    for (p, t) in positions.iter().zip(targets) {
        let want = (*t - *p).normalize();
        let dir = match out.last() {
            Some(prev) => {
                let angle = prev.angle_between(want);
                if angle > rate {
                    let axis = prev.cross(want);
                    if axis.length() > 1e-12 {
                        glam::DQuat::from_axis_angle(axis.normalize(), rate) * *prev
                    } else {
                        want
                    }
                } else {
                    want
                }
            }
            None => want,
        };
        out.push(dir.normalize());
    }
    out
}

fn free_point(scene: &Scene, rng: &mut Rng, opts: &TrajectoryOptions) -> Option<DVec3> {
    let e = scene.extent();
    let (zlo, zhi) = (opts.height.0 + 0.15, opts.height.1 - 0.15);
    for _ in 0..500 {
        let p = DVec3::new(
            rng.range(0.0, e.x),
            rng.range(0.0, e.y),
            rng.range(zlo, zhi),
        );
        if scene.clearance(p) >= opts.clearance + 0.3 {
            return Some(p);
        }
    }
    None
}

/// A point worth looking at: a furniture centre or a point on a wall, at seated-eye height.
fn interest_point(scene: &Scene, rng: &mut Rng) -> DVec3 {
    let e = scene.extent();
    if !scene.objects.is_empty() && rng.uniform() < 0.6 {
        let (lo, hi) = scene.objects[rng.below(scene.objects.len())].shape.bounds();
        (lo + hi) / 2.0
    } else {
        let z = rng.range(0.3, e.z - 0.4);
        match rng.below(4) {
            0 => DVec3::new(0.0, rng.range(0.5, e.y - 0.5), z),
            1 => DVec3::new(e.x, rng.range(0.5, e.y - 0.5), z),
            2 => DVec3::new(rng.range(0.5, e.x - 0.5), 0.0, z),
            _ => DVec3::new(rng.range(0.5, e.x - 0.5), e.y, z),
        }
    }
}

fn attempt_path(
    scene: &Scene,
    frames: usize,
    rng: &mut Rng,
    opts: &TrajectoryOptions,
    patient: bool,
) -> Result<Vec<DMat4>, String> {
    let forward = if opts.revisit {
        frames.div_ceil(2)
    } else {
        frames
    };
    let duration = forward as f64 / opts.fps;
    let length = duration * opts.speed;
    // Waypoints joined by clear straight segments, until the polyline is long enough (with
    // slack for the speed variation).
    // A circuit of three or four legs fits the walk's length; an open path takes 0.8–2 m legs.
    let spacing = if opts.closed {
        (0.2 * length).clamp(0.3, 0.8)..=(0.45 * length).clamp(0.5, 2.0)
    } else {
        0.8..=2.0
    };
    let mut way = vec![free_point(scene, rng, opts).ok_or("no free start point")?];
    let mut total = 0.0;
    // A circuit's length includes the way back to the start; it is walked exactly (below).
    let unfinished = |way: &[DVec3], total: f64| {
        if opts.closed {
            let back = (way[0] - way[way.len() - 1]).length();
            total + back < length || way.len() < 3
        } else {
            total < length * 1.3 + 0.5 || way.len() < 4
        }
    };
    let mut backoffs = 0;
    while unfinished(&way, total) {
        let last = *way.last().unwrap_or(&DVec3::ZERO);
        let mut next = None;
        for _ in 0..200 {
            let Some(p) = free_point(scene, rng, opts) else {
                break;
            };
            let d = (p - last).length();
            if !spacing.contains(&d) || !segment_clear(scene, last, p, opts.clearance + 0.1) {
                continue;
            }
            // Avoid hairpins: turn by less than 100 degrees at a waypoint.
            if way.len() >= 2 {
                let prev = way[way.len() - 2];
                if (last - prev).normalize().dot((p - last).normalize()) < -0.17 {
                    continue;
                }
            }
            next = Some(p);
            break;
        }
        let Some(p) = next else {
            if patient && way.len() > 1 && backoffs < 1000 {
                backoffs += 1;
                let dropped = way.pop().unwrap_or(last);
                total -= (dropped - way[way.len() - 1]).length();
                continue;
            }
            return Err("no reachable next waypoint".into());
        };
        total += (p - last).length();
        way.push(p);
        if way.len() > 10_000 {
            return Err("path does not grow".into());
        }
    }
    if opts.closed {
        let (first, last) = (way[0], way[way.len() - 1]);
        if !segment_clear(scene, last, first, opts.clearance + 0.1) {
            return Err("the way back to the start is blocked".into());
        }
        way.push(first);
    }
    let curve = spline(&way, 64);
    let mut cum = vec![0.0];
    for w in curve.windows(2) {
        let c = cum.last().copied().unwrap_or(0.0);
        cum.push(c + (w[1] - w[0]).length());
    }
    // Targets: one per waypoint, splined over the same parameter so the gaze glides.
    let mut targets: Vec<DVec3> = (0..way.len()).map(|_| interest_point(scene, rng)).collect();
    if opts.closed {
        let n = targets.len();
        targets[n - 1] = targets[0];
    }
    let target_curve = spline(&targets, 64);

    let jx = Jitter::new(rng, 0.012, [0.7, 1.3, 2.1]);
    let jy = Jitter::new(rng, 0.012, [0.6, 1.1, 1.9]);
    let jz = Jitter::new(rng, 0.008, [0.5, 1.2, 2.3]);
    let jroll = Jitter::new(rng, 3f64.to_radians(), [0.2, 0.45, 0.9]);
    let speed_mod = Jitter::new(rng, 0.45, [0.05, 0.11, 0.17]);

    let mut s = 0.0;
    let mut poses = Vec::with_capacity(frames);
    let dt = 1.0 / opts.fps;
    let total_len = cum.last().copied().unwrap_or(0.0);
    // Arc length of every forward frame; a revisit walks them back.
    let mut arc = Vec::with_capacity(forward);
    for f in 0..forward {
        arc.push(s);
        s += opts.speed * (1.0 + speed_mod.at(f as f64 * dt)) * dt;
        if s > total_len && !opts.closed {
            return Err("path too short".into());
        }
    }
    if opts.closed {
        // Walk the whole circuit: the last frame stands at the start (the speed limits of
        // `check` refuse a circuit that this stretches too far).
        let end = arc[forward - 1].max(1e-9);
        arc.iter_mut().for_each(|a| *a *= total_len / end);
    }
    let (mut positions, mut looked_at) = (Vec::with_capacity(frames), Vec::with_capacity(frames));
    for f in 0..frames {
        let t = f as f64 * dt;
        let s = arc[if f < forward { f } else { frames - 1 - f }];
        let p = at_arc_length(&curve, &cum, s) + DVec3::new(jx.at(t), jy.at(t), jz.at(t));
        // The target moves along its curve with the same parameter as the position, and
        // between the samples as the position does: taking the nearest sample instead held the
        // gaze and then jumped it by a sample (0.4–1° every 2–4 frames at 30 fps on room0), a
        // stutter that no camera has and that the constant-velocity prediction misses.
        let target = at_arc_length(&target_curve, &cum, s);
        if (target - p).length() < 0.3 {
            return Err(format!("frame {f}: target too close"));
        }
        positions.push(p);
        looked_at.push(target);
    }
    if patient {
        let dirs = gaze(&positions, &looked_at, 0.75 * opts.max_turn_rate * dt);
        looked_at = positions.iter().zip(dirs).map(|(p, d)| *p + d).collect();
    }
    for (f, (p, target)) in positions.iter().zip(&looked_at).enumerate() {
        poses.push(look_at(*p, *target, DVec3::Z, jroll.at(f as f64 * dt)));
    }
    Ok(poses)
}

/// Checks every frame of a trajectory against the limits; the error names the first bad frame.
pub fn check(scene: &Scene, poses: &[DMat4], opts: &TrajectoryOptions) -> Result<(), String> {
    for (f, pose) in poses.iter().enumerate() {
        let p = translation(pose);
        if !(opts.height.0..=opts.height.1).contains(&p.z) {
            return Err(format!(
                "frame {f}: camera height {:.3} m out of range",
                p.z
            ));
        }
        let c = scene.clearance(p);
        if c < opts.clearance {
            return Err(format!(
                "frame {f}: clearance {c:.3} m below {}",
                opts.clearance
            ));
        }
        let axis = pose.z_axis.truncate();
        match scene.intersect(p, axis, 1e-9) {
            Some(h) if h.t >= opts.min_view_depth => {}
            Some(h) => return Err(format!("frame {f}: looks at a surface {:.2} m away", h.t)),
            None => return Err(format!("frame {f}: looks at nothing")),
        }
        if f > 0 {
            let prev = &poses[f - 1];
            let v = (p - translation(prev)).length() * opts.fps;
            if v > 4.0 * opts.speed {
                return Err(format!("frame {f}: speed {v:.2} m/s"));
            }
            let w = rotation_angle_between(prev, pose) * opts.fps;
            if w > opts.max_turn_rate {
                return Err(format!("frame {f}: turn rate {:.1} deg/s", w.to_degrees()));
            }
        }
    }
    Ok(())
}

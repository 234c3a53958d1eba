//! Camera tracking: the pose of a new RGB-D frame against the Gaussian map, by
//! Levenberg–Marquardt on the photometric and geometric residuals of the render, with the
//! rasterizer's per-pixel pose Jacobian (forward-mode, [`crate::raster::cpu::pose_jacobian64`]).
//!
//! Residuals, on pixels where the render's silhouette α exceeds `min_alpha` (the map is known
//! there) and the observed depth is valid:
//! - colour, 3 per pixel: C − C_obs, scaled by 1/`color_sigma`;
//! - depth, 1 per pixel: D/α − z_obs (the expected depth, so the partly transparent border of
//!   the map does not pull the pose towards the camera), scaled by 1/`depth_sigma`.
//!
//! Each residual gets a Huber weight (threshold `huber` in σ units, iteratively reweighted),
//! the 6×6 normal equations are summed in f64 and solved with Marquardt damping
//! (H + λ diag H) δ = −g, shortened to at most `max_step`; the step is taken on the left,
//! T_cw ← exp(δ) T_cw. A step that raises the robust cost over the pixels both poses use (or
//! loses more than a tenth of them) is refused and λ grows tenfold; an accepted one shrinks it.
//! Tracking stops when a step falls below `tol_translation` and `tol_rotation` (converged:
//! an accepted one, or an undamped one proposed from the current pose, which is then taken
//! without a render), or after `max_iterations` renders.
//!
//! Gauss–Newton instead of Adam (the usual 3DGS-SLAM choice): a handful of renders instead of
//! 40–200 per frame, and no learning rate; the measured comparison is in the session note of the
//! SLAM issue and in `fusion`'s `fit --pose-solver`.

use crate::engine::Engine;
use crate::gaussians::Gaussians;
use crate::lie::Pose;
use crate::raster::gpu::{GpuRasterError, PoseJacobian};
use crate::raster::{Camera, RasterParams, RenderOutput};
use nalgebra::{Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

/// Tracking parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackParams {
    /// Most renders per frame (each gives the cost at a candidate pose and the next Jacobian).
    pub max_iterations: usize,
    /// Colour noise scale (linear RGB units).
    pub color_sigma: f64,
    /// Depth noise scale, metres.
    pub depth_sigma: f64,
    /// Huber threshold, in σ units.
    pub huber: f64,
    /// Pixels whose rendered silhouette is below this are not used.
    pub min_alpha: f64,
    /// Initial Marquardt damping.
    pub lambda: f64,
    /// Convergence: translation step, metres.
    pub tol_translation: f64,
    /// Convergence: rotation step, radians.
    pub tol_rotation: f64,
    /// Minimum fraction of the image that must be usable.
    pub min_valid_fraction: f64,
    /// Coarse-to-fine: this many half-resolution levels are tracked first (0: full resolution
    /// only). The observation is 2×2 box-averaged per level (what a pixel footprint integrates),
    /// so the anti-aliased render and the coarse image agree.
    pub coarse_levels: usize,
    /// Renders per coarse level.
    pub coarse_iterations: usize,
    /// Largest step per iteration: translation (m) and rotation (rad); longer steps are
    /// scaled down (a trust region against leaps into another basin).
    pub max_step: [f64; 2],
}

impl Default for TrackParams {
    fn default() -> Self {
        Self {
            max_iterations: 12,
            color_sigma: 0.05,
            depth_sigma: 0.01,
            huber: 2.0,
            min_alpha: 0.95,
            lambda: 1e-4,
            tol_translation: 1e-4,
            tol_rotation: 1e-4,
            min_valid_fraction: 0.05,
            coarse_levels: 1,
            coarse_iterations: 5,
            max_step: [0.02, 0.035],
        }
    }
}

/// An observed RGB-D frame at the camera's resolution.
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    /// Linear RGB.
    pub rgb: &'a [[f32; 3]],
    /// z-depth, metres (≤ 0 or non-finite: invalid).
    pub depth: &'a [f32],
}

/// What tracking did.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackResult {
    /// The estimated world-to-camera transform.
    pub world_to_camera: Pose,
    /// Renders made.
    pub iterations: usize,
    /// Mean robust cost per used pixel at the initial pose, on the first (coarsest) level.
    pub initial_cost: f64,
    /// Mean robust cost at the final pose, full resolution (over the observed pixels, a pixel
    /// the map does not cover counted at the Huber threshold).
    pub final_cost: f64,
    /// Mean robust cost over the pixels used at the final pose.
    pub final_cost_used: f64,
    /// Per level, coarsest first: (cost at the level's start, cost at its end, renders).
    pub levels: Vec<(f64, f64, usize)>,
    /// Fraction of pixels used at the final pose.
    pub valid_fraction: f64,
    /// Whether the step tolerance was reached.
    pub converged: bool,
    /// Every candidate step after the first render.
    pub history: Vec<TrackStep>,
}

/// One Levenberg–Marquardt candidate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackStep {
    /// Mean robust cost at the candidate.
    pub cost: f64,
    /// Whether it was taken.
    pub accepted: bool,
    /// Step length, metres.
    pub step_translation: f64,
    /// Step angle, radians.
    pub step_rotation: f64,
}

/// Errors of tracking.
#[derive(Debug, thiserror::Error)]
pub enum TrackError {
    /// The renderer failed.
    #[error(transparent)]
    Render(#[from] GpuRasterError),
    /// The observation does not match the camera.
    #[error("observation has {0} pixels, the camera {1}")]
    Size(usize, usize),
    /// Too little of the map is visible to track against.
    #[error("only {0:.1}% of the image shows the map (need {1:.1}%)")]
    NotEnoughOverlap(f64, f64),
}

/// The left step exp(δ) with δ = [ρ, φ].
pub fn left_step(delta: &Vector6<f64>) -> Pose {
    Pose::from_parts(
        Translation3::new(delta[0], delta[1], delta[2]),
        UnitQuaternion::from_scaled_axis(Vector3::new(delta[3], delta[4], delta[5])),
    )
}

/// The pose with its quaternion renormalised. nalgebra composes unit quaternions without
/// renormalising; the constant-velocity product last · prev⁻¹ · last feeds each frame's rounding
/// error back into the next (measured: the norm drifts by ×2.4 per frame, 1 + 10⁻⁸ by frame 24,
/// 1.02 by frame 40, and the trajectory explodes), so every pose that is composed and kept goes
/// through here.
pub fn renormalized(p: &Pose) -> Pose {
    Pose::from_parts(
        p.translation,
        UnitQuaternion::new_normalize(p.rotation.into_inner()),
    )
}

/// Constant-velocity prediction of the next camera-to-world pose from the last two.
pub fn predict_constant_velocity(prev: &Pose, last: &Pose) -> Pose {
    renormalized(&(last * (prev.inverse() * last)))
}

struct Normal {
    h: Matrix6<f64>,
    g: Vector6<f64>,
    cost: f64,
    used: usize,
    /// Observed pixels with valid depth (fixed per frame and level).
    observed: usize,
    /// Robust cost of every pixel (negative: not used).
    pixel_cost: Vec<f32>,
}

/// Whether `next` improves on `cur`: the mean robust cost over the pixels both use must not
/// rise, and `next` must keep at least 90 % of `cur`'s pixels (the pixel sets differ between
/// poses, so their own means are not comparable: the silhouette border moves with the pose).
fn improves(cur: &Normal, next: &Normal) -> bool {
    let (mut a, mut b, mut n) = (0.0f64, 0.0f64, 0usize);
    for (x, y) in cur.pixel_cost.iter().zip(&next.pixel_cost) {
        if *x >= 0.0 && *y >= 0.0 {
            a += f64::from(*x);
            b += f64::from(*y);
            n += 1;
        }
    }
    n > 0 && b <= a && (next.used as f64) >= 0.9 * cur.used as f64
}

impl Normal {
    /// Mean robust cost over the observed pixels, a pixel the map does not cover costing what a
    /// pixel with every residual at the Huber threshold costs (so losing coverage never looks
    /// like an improvement).
    fn mean(&self, huber: f64) -> f64 {
        let miss = 4.0 * 0.5 * huber * huber;
        (self.cost + miss * (self.observed - self.used) as f64) / self.observed.max(1) as f64
    }
}

fn huber_weight(e: f64, k: f64) -> (f64, f64) {
    let a = e.abs();
    if a <= k {
        (1.0, 0.5 * e * e)
    } else {
        (k / a, k * (a - 0.5 * k))
    }
}

fn normal_equations(
    out: &crate::raster::RenderOutput,
    jac: &[crate::raster::gpu::PoseJacobian],
    obs: &Observation,
    p: &TrackParams,
) -> Normal {
    let mut n = Normal {
        h: Matrix6::zeros(),
        g: Vector6::zeros(),
        cost: 0.0,
        used: 0,
        pixel_cost: vec![-1.0; out.alpha.len()],
        observed: obs
            .depth
            .iter()
            .filter(|z| z.is_finite() && **z > 0.0)
            .count(),
    };
    let (ic, id) = (1.0 / p.color_sigma, 1.0 / p.depth_sigma);
    let add = |row: Vector6<f64>, r: f64, s: f64, n: &mut Normal| {
        let e = r * s;
        let (w, rho) = huber_weight(e, p.huber);
        let js = row * s;
        n.h += w * js * js.transpose();
        n.g += w * js * e;
        n.cost += rho;
        rho
    };
    for i in 0..out.alpha.len() {
        let a = f64::from(out.alpha[i]);
        let z = f64::from(obs.depth[i]);
        if a < p.min_alpha || !(z.is_finite() && z > 0.0) {
            continue;
        }
        let jm = &jac[i];
        let row = |r: usize| Vector6::from_fn(|k, _| f64::from(jm[r][k]));
        let mut pc = 0.0;
        for c in 0..3 {
            let r = f64::from(out.rgb[i][c]) - f64::from(obs.rgb[i][c]);
            pc += add(row(c), r, ic, &mut n);
        }
        let d = f64::from(out.depth[i]);
        let dhat = d / a;
        let jd = (row(3) - dhat * row(4)) / a;
        pc += add(jd, dhat - z, id, &mut n);
        n.pixel_cost[i] = pc as f32;
        n.used += 1;
    }
    n
}

/// Halves a camera (pixel-centre convention: cx' = (cx + ½)/2 − ½).
pub fn half_camera(cam: &Camera) -> Camera {
    cam.downscaled(2)
}

/// 2×2 box average of colour, and of the valid depths (0 where none of the four is valid).
pub fn downsample(
    rgb: &[[f32; 3]],
    depth: &[f32],
    width: u32,
    height: u32,
) -> (Vec<[f32; 3]>, Vec<f32>) {
    let (w, h) = (width as usize, height as usize);
    let (w2, h2) = ((w / 2).max(1), (h / 2).max(1));
    let mut c = Vec::with_capacity(w2 * h2);
    let mut d = Vec::with_capacity(w2 * h2);
    for y in 0..h2 {
        for x in 0..w2 {
            let mut acc = [0.0f32; 3];
            let (mut zs, mut nz) = (0.0f32, 0u32);
            let mut n = 0u32;
            for (dy, dx) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                let (yy, xx) = ((2 * y + dy).min(h - 1), (2 * x + dx).min(w - 1));
                let i = yy * w + xx;
                for k in 0..3 {
                    acc[k] += rgb[i][k];
                }
                n += 1;
                if depth[i] > 0.0 && depth[i].is_finite() {
                    zs += depth[i];
                    nz += 1;
                }
            }
            c.push(acc.map(|v| v / n as f32));
            d.push(if nz > 0 { zs / nz as f32 } else { 0.0 });
        }
    }
    (c, d)
}

/// Tracks one frame from `init` (world-to-camera); `cam` gives the intrinsics. With
/// `coarse_levels` > 0 the pose is first refined on the half-resolution pyramid.
pub fn track(
    engine: &Engine,
    g: &Gaussians,
    cam: &Camera,
    raster: &RasterParams,
    obs: &Observation,
    init: &Pose,
    p: &TrackParams,
) -> Result<TrackResult, TrackError> {
    let np = (cam.width * cam.height) as usize;
    if obs.rgb.len() != np || obs.depth.len() != np {
        return Err(TrackError::Size(obs.rgb.len().min(obs.depth.len()), np));
    }
    // The half-resolution pyramid, finest first (level 0 is the observation itself).
    let mut coarse: Vec<(Camera, Vec<[f32; 3]>, Vec<f32>)> = Vec::new();
    for _ in 0..p.coarse_levels {
        let (c, rgb, depth) = match coarse.last() {
            Some((c, r, d)) => (*c, r.as_slice(), d.as_slice()),
            None => (*cam, obs.rgb, obs.depth),
        };
        // Every level keeps at least 16 × 16 pixels: a smaller image holds too few for six
        // unknowns once the map's border is excluded.
        if c.width / 2 < 16 || c.height / 2 < 16 {
            break;
        }
        let (r2, d2) = downsample(rgb, depth, c.width, c.height);
        coarse.push((half_camera(&c), r2, d2));
    }
    let map = MapRender { engine, g, raster };
    let mut pose = *init;
    let mut renders = 0;
    let mut first_cost = None;
    let mut history = Vec::new();
    let mut level_costs = Vec::new();
    let mut run = |c: &Camera, o: &Observation, max_iterations: usize, pose: &Pose| {
        let lp = TrackParams {
            max_iterations,
            ..p.clone()
        };
        let r = track_level(&map, c, o, pose, &lp)?;
        renders += r.iterations;
        first_cost.get_or_insert(r.initial_cost);
        level_costs.push((r.initial_cost, r.final_cost, r.iterations));
        history.extend(r.history.iter().copied());
        Ok::<_, TrackError>(r)
    };
    for (c, rgb, depth) in coarse.iter().rev() {
        let o = Observation { rgb, depth };
        // A coarse level that sees too little of the map is skipped: the finer one decides.
        match run(c, &o, p.coarse_iterations, &pose) {
            Ok(r) => pose = r.world_to_camera,
            Err(TrackError::NotEnoughOverlap(..)) => {}
            Err(e) => return Err(e),
        }
    }
    let r = run(cam, obs, p.max_iterations, &pose)?;
    Ok(TrackResult {
        iterations: renders,
        initial_cost: first_cost.unwrap_or(r.initial_cost),
        levels: level_costs,
        history,
        ..r
    })
}

/// What every pyramid level is tracked against: the map and the rasterizer that renders it.
struct MapRender<'a> {
    engine: &'a Engine<'a>,
    g: &'a Gaussians,
    raster: &'a RasterParams,
}

impl MapRender<'_> {
    /// The render seen by `cam` and its per-pixel pose Jacobian.
    fn render(&self, cam: &Camera) -> Result<(RenderOutput, Vec<PoseJacobian>), GpuRasterError> {
        self.engine.render_pose_jacobian(self.g, cam, self.raster)
    }
}

/// Tracks at one resolution.
fn track_level(
    map: &MapRender,
    cam: &Camera,
    obs: &Observation,
    init: &Pose,
    p: &TrackParams,
) -> Result<TrackResult, TrackError> {
    let np = (cam.width * cam.height) as usize;
    let at = |pose: &Pose| Camera {
        world_to_camera: *pose,
        ..*cam
    };
    let mut pose = *init;
    let (out, jac) = map.render(&at(&pose))?;
    let mut cur = normal_equations(&out, &jac, obs, p);
    let need = p.min_valid_fraction * np as f64;
    if (cur.used as f64) < need {
        return Err(TrackError::NotEnoughOverlap(
            100.0 * cur.used as f64 / np as f64,
            100.0 * p.min_valid_fraction,
        ));
    }
    let mean = |n: &Normal| n.mean(p.huber);
    let initial_cost = mean(&cur);
    let mut lambda = p.lambda;
    let mut iterations = 1;
    let mut converged = false;
    let mut history = Vec::new();
    while iterations < p.max_iterations {
        let mut a = cur.h;
        for k in 0..6 {
            a[(k, k)] += lambda * cur.h[(k, k)].max(1e-9);
        }
        let Some(mut delta) = a.cholesky().map(|c| -c.solve(&cur.g)) else {
            lambda *= 10.0;
            iterations += 1;
            continue;
        };
        let shrink = (delta.fixed_rows::<3>(0).norm() / p.max_step[0])
            .max(delta.fixed_rows::<3>(3).norm() / p.max_step[1]);
        if shrink > 1.0 {
            delta /= shrink;
        }
        let cand = renormalized(&(left_step(&delta) * pose));
        let small = delta.fixed_rows::<3>(0).norm() < p.tol_translation
            && delta.fixed_rows::<3>(3).norm() < p.tol_rotation;
        if small && lambda <= 10.0 * p.lambda {
            // The (barely damped) Gauss–Newton step from an accepted pose is already below
            // the tolerance: the pose is converged, and rendering the step to verify a change
            // smaller than the tolerance would cost a render for nothing.
            pose = cand;
            converged = true;
            break;
        }
        let (out, jac) = map.render(&at(&cand))?;
        iterations += 1;
        let next = normal_equations(&out, &jac, obs, p);
        history.push(TrackStep {
            cost: mean(&next),
            accepted: false,
            step_translation: delta.fixed_rows::<3>(0).norm(),
            step_rotation: delta.fixed_rows::<3>(3).norm(),
        });
        if (next.used as f64) >= need && improves(&cur, &next) {
            pose = cand;
            cur = next;
            if let Some(h) = history.last_mut() {
                h.accepted = true;
            }
            lambda = (lambda * 0.1).max(1e-7);
            if small {
                converged = true;
                break;
            }
        } else {
            lambda *= 10.0;
        }
    }
    Ok(TrackResult {
        world_to_camera: pose,
        iterations,
        initial_cost,
        final_cost: mean(&cur),
        final_cost_used: cur.cost / cur.used.max(1) as f64,
        valid_fraction: cur.used as f64 / np as f64,
        converged,
        levels: Vec::new(),
        history,
    })
}

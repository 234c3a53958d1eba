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
//! T_cw ← exp(δ) T_cw. A step is refused, and λ grows tenfold, when it raises the robust cost
//! over the pixels both poses use or loses more than a tenth of them; with `full_mean_test`,
//! also when it raises the mean over all observed pixels with an uncovered one counted at the
//! Huber threshold (a step can buy a better fit of the pixels it keeps by pushing the ones that
//! fit badly out of the map's silhouette). An accepted step shrinks λ.
//!
//! Three options (off in [`TrackParams::default`]) hold the directions the images leave open
//! (a wall seen alone fixes its distance and the orientation, not the slide along it):
//! - `rotation_iterations` renders at the coarsest level step the orientation alone first. The
//!   constant-velocity prediction is far better in position than in orientation (a hand turns
//!   the camera by a degree between frames and hardly moves it), and an orientation error seen
//!   on a plain wall looks like a slide: six-DoF steps from it take the slide as well.
//! - An optional motion prior (`prior_sigma`) on the camera centre and orientation about the
//!   prediction (in SLAM, `SlamConfig::motion_prior`).
//! - Degeneracy-aware steps (`degenerate_ratio`): a step loses its components along the
//!   normal matrix's weakest eigenvectors, so that those directions stay at the start. Every
//!   result gives the conditioning of the last step's matrix either way.
//!
//! Tracking stops when a step falls below `tol_translation` and `tol_rotation` (converged:
//! an accepted one, or an undamped one proposed from the current pose, which is then taken
//! without a render), or after `max_iterations` renders.
//!
//! A candidate's render is judged by its image alone (the step test needs the costs, not the
//! Jacobian); the pose Jacobian (about 60 % of a render's time on lavapipe) is computed from the
//! same forward pass only when the step is taken and another step follows. The results are
//! those of computing it at every render (with `coarse_jacobian_reuse` at 0, the default). It
//! saves little: a level usually ends with a step computed below the tolerance, which is taken
//! without a render, so the Jacobians before it were all needed.
//!
//! Gauss–Newton instead of Adam (the usual 3DGS-SLAM choice): a handful of renders instead of
//! 40–200 per frame, and no learning rate; the measured comparison is in the session note of the
//! SLAM issue and in `fusion`'s `fit --pose-solver`.

use crate::engine::{Engine, PoseRender};
use crate::gaussians::Gaussians;
use crate::lie::Pose;
use crate::raster::gpu::GpuRasterError;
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
    /// With `coarse_levels` > 0, further half-resolution levels are added until the coarsest
    /// is at most this many pixels wide (0: exactly `coarse_levels`), so that a frame's motion
    /// spans as many coarse pixels at any resolution. The default, 160, leaves 300×170 and
    /// 160×91 at one level. At 600×340 one level (300 wide) left the motion outside the basin
    /// the level's 5 steps reach: room0 seed 1's frames 11–14 and 16 tracked 1.3–1.8 cm off
    /// and were flagged poor, so not mapped; with two levels (150 wide) no frame of the first
    /// 17 is poor and their ATE is 0.027 cm.
    pub coarse_max_width: u32,
    /// Renders per coarse level.
    pub coarse_iterations: usize,
    /// Largest step per iteration: translation (m) and rotation (rad); longer steps are
    /// scaled down (a trust region against leaps into another basin).
    pub max_step: [f64; 2],
    /// Motion prior: the standard deviation (m, 0: no prior) of the camera centre about the
    /// predicted one, and (rad, 0: none) of the orientation about the predicted one. It holds the
    /// directions the images leave open (a plain wall seen alone fixes its distance and the
    /// orientation, not the slide along it) at the prediction. The back end's loop
    /// verification, whose starting pose is a guess and not a prediction, tracks without it.
    pub prior_sigma: [f64; 2],
    /// Renders at the coarsest level (the full resolution without one) that step the
    /// orientation alone, before the six-DoF steps (0: none).
    pub rotation_iterations: usize,
    /// Refuse a step that raises the mean robust cost over all observed pixels, a pixel the
    /// map does not cover counted at the Huber threshold, as well (not only the cost over the
    /// pixels both poses use).
    pub full_mean_test: bool,
    /// The coarse levels' convergence tolerances, as a multiple of `tol_translation` and
    /// `tol_rotation` (a coarse level only has to bring the pose into the finer level's basin).
    pub coarse_tolerance: f64,
    /// At the coarse levels, accepted steps that reuse the last computed pose Jacobian (with
    /// the new pose's residuals) before it is computed again (0: a new one after every step).
    pub coarse_jacobian_reuse: usize,
    /// Degeneracy-aware steps (0: off): each step loses its components along the eigenvectors
    /// of the Gauss–Newton normal matrix whose eigenvalue is below this fraction of the
    /// largest, the matrix taken in units where a translation of the mean observed depth and a
    /// rotation of one radian move the image alike. Those directions stay where the start (the
    /// prediction) put them instead of wandering with the noise and a texture's aliases: a wall
    /// seen alone leaves the slide along it open (Zhang, Kaess and Singh, "On degeneracy of
    /// optimization-based state estimation problems", ICRA 2016, call this solution remapping).
    /// SLAM applies it only from a motion prediction. Off by default: on room0 seed 2 (160×91,
    /// gliding gaze), whose frames 84–99 see a faintly striped wall alone and track up to 11 cm
    /// off, the conditioning there is 1.1–1.5·10⁻² against 1.4–4.4·10⁻² over the other frames:
    /// the stripes' aliases are local minima, not a weak direction, so no ratio holds those
    /// frames and leaves the others free.
    pub degenerate_ratio: f64,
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
            coarse_max_width: 160,
            coarse_iterations: 5,
            max_step: [0.02, 0.035],
            prior_sigma: [0.0, 0.0],
            rotation_iterations: 0,
            full_mean_test: false,
            coarse_tolerance: 1.0,
            coarse_jacobian_reuse: 0,
            degenerate_ratio: 0.0,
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
    /// The smallest eigenvalue of the last step's scaled normal matrix over its largest (see
    /// `degenerate_ratio`; 1: every direction fixed alike, near 0: one left open), at the
    /// finest level.
    pub conditioning: f64,
    /// Directions the last step held (below `degenerate_ratio`).
    pub held_directions: usize,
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
    /// The motion prior's cost (0 without one).
    prior_cost: f64,
}

/// Whether `next` improves on `cur`: the robust cost over the pixels both use (the pixel sets
/// differ between poses, so their own means are not comparable: the silhouette border moves
/// with the pose) must not rise, nor, with `full_mean_test`, the mean over the observed pixels
/// with an uncovered one at the Huber threshold (each with the motion prior's cost); and `next`
/// must keep at least 90 % of `cur`'s pixels.
fn improves(cur: &Normal, next: &Normal, p: &TrackParams) -> bool {
    let (mut a, mut b, mut n) = (0.0f64, 0.0f64, 0usize);
    for (x, y) in cur.pixel_cost.iter().zip(&next.pixel_cost) {
        if *x >= 0.0 && *y >= 0.0 {
            a += f64::from(*x);
            b += f64::from(*y);
            n += 1;
        }
    }
    n > 0
        && b + next.prior_cost <= a + cur.prior_cost
        && (next.used as f64) >= 0.9 * cur.used as f64
        && (!p.full_mean_test || next.mean_with_prior(p.huber) <= cur.mean_with_prior(p.huber))
}

/// Adds the motion prior at `pose` about `prior` (both world-to-camera) to the normal
/// equations. With the step taken on the left, T ← exp(δ) T, δ = [ρ, φ]: the camera centre
/// moves by −Rᵀρ, so its offset from the predicted centre, in the camera frame, e_t = R (c −
/// c_pred), has the residual e_t − ρ; the orientation's, e_r = log(R R_predᵀ), has φ + e_r.
fn add_prior(n: &mut Normal, pose: &Pose, prior: &Pose, p: &TrackParams) {
    let [st, sr] = p.prior_sigma;
    let centre = |q: &Pose| -(q.rotation.inverse() * q.translation.vector);
    if st > 0.0 {
        let e = pose.rotation * (centre(pose) - centre(prior));
        let w = 1.0 / (st * st);
        for k in 0..3 {
            n.h[(k, k)] += w;
            n.g[k] -= w * e[k];
        }
        n.prior_cost += 0.5 * w * e.norm_squared();
    }
    if sr > 0.0 {
        let e = (pose.rotation * prior.rotation.inverse()).scaled_axis();
        let w = 1.0 / (sr * sr);
        for k in 0..3 {
            n.h[(k + 3, k + 3)] += w;
            n.g[k + 3] += w * e[k];
        }
        n.prior_cost += 0.5 * w * e.norm_squared();
    }
}

impl Normal {
    /// Mean robust cost over the observed pixels, a pixel the map does not cover costing what a
    /// pixel with every residual at the Huber threshold costs (so losing coverage never looks
    /// like an improvement).
    fn mean(&self, huber: f64) -> f64 {
        let miss = 4.0 * 0.5 * huber * huber;
        (self.cost + miss * (self.observed - self.used) as f64) / self.observed.max(1) as f64
    }

    /// [`Normal::mean`] with the motion prior's cost spread over the observed pixels.
    fn mean_with_prior(&self, huber: f64) -> f64 {
        self.mean(huber) + self.prior_cost / self.observed.max(1) as f64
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

/// Whether an observed depth is a measurement (≤ 0 or non-finite: invalid).
pub(crate) fn valid_depth(z: f32) -> bool {
    z.is_finite() && z > 0.0
}

/// The observed pixels with valid depth and their mean depth (1 m when there are none), fixed
/// per frame and level: computed once per level, not per render.
fn observed_depth(obs: &Observation) -> (usize, f64) {
    let (sum, count) = obs
        .depth
        .iter()
        .filter(|z| valid_depth(**z))
        .fold((0.0f64, 0usize), |(s, n), z| (s + f64::from(*z), n + 1));
    (count, if count > 0 { sum / count as f64 } else { 1.0 })
}

/// The robust cost of the render against the observation (`observed` of its pixels with valid
/// depth, [`observed_depth`]) and, with the render's pose Jacobian, the normal equations
/// (without it `h` and `g` stay zero: the cost is all a step test needs).
fn normal_equations(
    out: &crate::raster::RenderOutput,
    jac: Option<&[crate::raster::gpu::PoseJacobian]>,
    obs: &Observation,
    observed: usize,
    p: &TrackParams,
) -> Normal {
    let mut n = Normal {
        h: Matrix6::zeros(),
        g: Vector6::zeros(),
        cost: 0.0,
        used: 0,
        pixel_cost: vec![-1.0; out.alpha.len()],
        prior_cost: 0.0,
        observed,
    };
    let (ic, id) = (1.0 / p.color_sigma, 1.0 / p.depth_sigma);
    let add = |row: Option<Vector6<f64>>, r: f64, s: f64, n: &mut Normal| {
        let e = r * s;
        let (w, rho) = huber_weight(e, p.huber);
        if let Some(row) = row {
            let js = row * s;
            n.h += w * js * js.transpose();
            n.g += w * js * e;
        }
        n.cost += rho;
        rho
    };
    for i in 0..out.alpha.len() {
        let a = f64::from(out.alpha[i]);
        if a < p.min_alpha || !valid_depth(obs.depth[i]) {
            continue;
        }
        let z = f64::from(obs.depth[i]);
        let row = |r: usize| jac.map(|j| Vector6::from_fn(|k, _| f64::from(j[i][r][k])));
        let mut pc = 0.0;
        for c in 0..3 {
            let r = f64::from(out.rgb[i][c]) - f64::from(obs.rgb[i][c]);
            pc += add(row(c), r, ic, &mut n);
        }
        let d = f64::from(out.depth[i]);
        let dhat = d / a;
        let jd = row(3).zip(row(4)).map(|(j3, j4)| (j3 - dhat * j4) / a);
        pc += add(jd, dhat - z, id, &mut n);
        n.pixel_cost[i] = pc as f32;
        n.used += 1;
    }
    n
}

/// The step `delta` without its components along the directions `h` leaves open (eigenvalue
/// below `ratio` times the largest; none with `ratio` 0), with the conditioning (smallest
/// eigenvalue over the largest) and the number of directions held. The eigenvalues are taken in
/// units where a translation of `depth` metres and a rotation of one radian move the image
/// alike (δ = S u with S = diag(depth, depth, depth, 1, 1, 1): the matrix S h S).
fn remap_degenerate(
    delta: &Vector6<f64>,
    h: &Matrix6<f64>,
    depth: f64,
    ratio: f64,
) -> (Vector6<f64>, f64, usize) {
    let s = Vector6::new(depth, depth, depth, 1.0, 1.0, 1.0);
    let eig = Matrix6::from_fn(|i, j| h[(i, j)] * s[i] * s[j]).symmetric_eigen();
    let max = eig.eigenvalues.max();
    if max.is_nan() || max <= 0.0 {
        return (*delta, 0.0, 0);
    }
    let conditioning = (eig.eigenvalues.min() / max).max(0.0);
    if ratio <= 0.0 || conditioning >= ratio {
        return (*delta, conditioning, 0);
    }
    let u = delta.component_div(&s);
    let mut kept = Vector6::zeros();
    let mut held = 0;
    for k in 0..6 {
        let v = eig.eigenvectors.column(k);
        if eig.eigenvalues[k] < ratio * max {
            held += 1;
        } else {
            kept += v * v.dot(&u);
        }
    }
    (kept.component_mul(&s), conditioning, held)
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

/// The coarse levels tracking uses on an image `width` pixels wide: `coarse_levels`, and with
/// at least one, more until the coarsest is at most `coarse_max_width` wide (each level
/// halves the width, rounding down).
pub fn coarse_level_count(p: &TrackParams, width: u32) -> usize {
    let mut levels = p.coarse_levels;
    if levels == 0 || p.coarse_max_width == 0 {
        return levels;
    }
    while levels < 16 && (width >> levels) > p.coarse_max_width {
        levels += 1;
    }
    levels
}

/// Tracks one frame from `init` (world-to-camera); `cam` gives the intrinsics. With
/// `coarse_levels` > 0 the pose is first refined on the half-resolution pyramid (see
/// [`coarse_level_count`]).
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
    for _ in 0..coarse_level_count(p, cam.width) {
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
    let mut run = |c: &Camera, o: &Observation, max_iterations: usize, pose: &Pose, rot: bool| {
        let coarse = c.width != cam.width;
        let f = if coarse { p.coarse_tolerance } else { 1.0 };
        let lp = TrackParams {
            max_iterations,
            tol_translation: p.tol_translation * f,
            tol_rotation: p.tol_rotation * f,
            coarse_jacobian_reuse: if coarse { p.coarse_jacobian_reuse } else { 0 },
            ..p.clone()
        };
        let r = track_level(&map, c, o, pose, init, &lp, rot)?;
        renders += r.iterations;
        first_cost.get_or_insert(r.initial_cost);
        level_costs.push((r.initial_cost, r.final_cost, r.iterations));
        history.extend(r.history.iter().copied());
        Ok::<_, TrackError>(r)
    };
    // The levels, coarsest first; the finest is the observation itself.
    let levels: Vec<(&Camera, Observation)> = coarse
        .iter()
        .rev()
        .map(|(c, rgb, depth)| (c, Observation { rgb, depth }))
        .chain(std::iter::once((cam, *obs)))
        .collect();
    // Before the finest level's steps: the orientation alone at the coarsest level, then each
    // coarse level. A stage that sees too little of the map is skipped: the finer one decides.
    let rotation = (p.rotation_iterations > 0).then_some((0, p.rotation_iterations, true));
    let coarse_stages = (0..levels.len() - 1).map(|k| (k, p.coarse_iterations, false));
    for (k, iterations, rot) in rotation.into_iter().chain(coarse_stages) {
        let (c, o) = &levels[k];
        match run(c, o, iterations, &pose, rot) {
            Ok(r) => pose = r.world_to_camera,
            Err(TrackError::NotEnoughOverlap(..)) => {}
            Err(e) => return Err(e),
        }
    }
    let r = run(cam, obs, p.max_iterations, &pose, false)?;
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
    /// The render seen by `cam`, its pose Jacobian to follow on demand.
    fn render(&self, cam: &Camera) -> Result<(RenderOutput, PoseRender<'_>), GpuRasterError> {
        self.engine.render_for_pose(self.g, cam, self.raster)
    }
}

/// Tracks at one resolution.
fn track_level(
    map: &MapRender,
    cam: &Camera,
    obs: &Observation,
    init: &Pose,
    prior: &Pose,
    p: &TrackParams,
    rotation_only: bool,
) -> Result<TrackResult, TrackError> {
    let np = (cam.width * cam.height) as usize;
    let at = |pose: &Pose| Camera {
        world_to_camera: *pose,
        ..*cam
    };
    let mut pose = *init;
    let (out, pending) = map.render(&at(&pose))?;
    let mut jac = pending.jacobian()?;
    let mut reused = 0;
    // The mean observed depth weighs a translation against a rotation (`degenerate_ratio`).
    let (observed, depth_scale) = observed_depth(obs);
    let mut cur = normal_equations(&out, Some(&jac), obs, observed, p);
    add_prior(&mut cur, &pose, prior, p);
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
    let (mut conditioning, mut held_directions) = (0.0, 0);
    while iterations < p.max_iterations {
        let mut a = cur.h;
        for k in 0..6 {
            a[(k, k)] += lambda * cur.h[(k, k)].max(1e-9);
        }
        let solved = if rotation_only {
            let (ar, gr) = (
                a.fixed_view::<3, 3>(3, 3).into_owned(),
                cur.g.fixed_rows::<3>(3).into_owned(),
            );
            ar.cholesky().map(|c| {
                let d = -c.solve(&gr);
                Vector6::new(0.0, 0.0, 0.0, d[0], d[1], d[2])
            })
        } else {
            a.cholesky().map(|c| -c.solve(&cur.g))
        };
        let Some(mut delta) = solved else {
            lambda *= 10.0;
            iterations += 1;
            continue;
        };
        if !rotation_only {
            (delta, conditioning, held_directions) =
                remap_degenerate(&delta, &cur.h, depth_scale, p.degenerate_ratio);
        }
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
        // The candidate's image decides the step test; its Jacobian is computed only when the
        // step is taken and another one follows (a refused step, a step that converges and the
        // last render of the level need none).
        let (out, pending) = map.render(&at(&cand))?;
        iterations += 1;
        let mut next = normal_equations(&out, None, obs, observed, p);
        add_prior(&mut next, &cand, prior, p);
        history.push(TrackStep {
            cost: mean(&next),
            accepted: false,
            step_translation: delta.fixed_rows::<3>(0).norm(),
            step_rotation: delta.fixed_rows::<3>(3).norm(),
        });
        if (next.used as f64) >= need && improves(&cur, &next, p) {
            if !small && iterations < p.max_iterations {
                if reused < p.coarse_jacobian_reuse {
                    reused += 1;
                } else {
                    jac = pending.jacobian()?;
                    reused = 0;
                }
                next = normal_equations(&out, Some(&jac), obs, observed, p);
                add_prior(&mut next, &cand, prior, p);
            }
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
        conditioning,
        held_directions,
        levels: Vec::new(),
        history,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The mapping tests' 40 × 30 camera at `world_to_camera`.
    fn camera(world_to_camera: Pose) -> Camera {
        Camera {
            world_to_camera,
            ..crate::map::tests::camera()
        }
    }

    /// An n × n grid of overlapping Gaussians on the plane z = 2 (up to `relief` behind it),
    /// wider than the view from near the origin, coloured by `colour(i, j)`.
    fn wall(n: usize, relief: f32, colour: impl Fn(usize, usize) -> [f32; 3]) -> Gaussians {
        let mut g = Gaussians::default();
        let s = 3.0 / (n - 1) as f32;
        for i in 0..n {
            for j in 0..n {
                let (x, y) = (-1.5 + i as f32 * s, -1.1 + j as f32 * s * 0.75);
                // Distinct depths: overlapping Gaussians at one depth would swap their order
                // with any step, and the composite with it.
                let z = 2.0 + relief * ((7 * i + 3 * j) % 11) as f32 / 10.0;
                g.push(
                    [x, y, z],
                    [(0.6 * s).ln(), (0.45 * s).ln(), (0.01f32).ln()],
                    [1.0, 0.0, 0.0, 0.0],
                    6.0,
                    colour(i, j),
                );
            }
        }
        g
    }

    /// A wall with 3 cm of relief and 2 × 2-Gaussian cells of two colours.
    fn checkered_wall() -> Gaussians {
        wall(25, 0.03, |i, j| {
            if (i / 2 + j / 2) % 2 == 0 {
                [0.9, 0.8, 0.2]
            } else {
                [0.1, 0.2, 0.7]
            }
        })
    }

    fn offset(x: f64, y: f64, z: f64) -> Pose {
        Pose::from_parts(Translation3::new(x, y, z), UnitQuaternion::identity())
    }

    /// Tracks the render of `g` at the camera-to-world pose `truth` from the prediction
    /// `pred` (camera-to-world).
    fn track_render(g: &Gaussians, truth: &Pose, pred: &Pose, p: &TrackParams) -> TrackResult {
        track_render_by(&camera(Pose::identity()), g, truth, pred, p)
    }

    /// [`track_render`] with the intrinsics of `cam`.
    fn track_render_by(
        cam: &Camera,
        g: &Gaussians,
        truth: &Pose,
        pred: &Pose,
        p: &TrackParams,
    ) -> TrackResult {
        let at = |pose: Pose| Camera {
            world_to_camera: pose,
            ..*cam
        };
        let raster = RasterParams::default();
        let out = Engine::Cpu
            .render(g, &at(truth.inverse()), &raster)
            .unwrap();
        let depth: Vec<f32> = (0..out.alpha.len())
            .map(|i| out.depth[i] / out.alpha[i].max(1e-6))
            .collect();
        let obs = Observation {
            rgb: &out.rgb,
            depth: &depth,
        };
        track(
            &Engine::Cpu,
            g,
            &at(Pose::identity()),
            &raster,
            &obs,
            &pred.inverse(),
            p,
        )
        .unwrap()
    }

    #[test]
    fn the_cost_without_a_jacobian_is_the_cost_with_one() {
        // A refused candidate is judged by its image alone: the same robust cost, pixel set and
        // per-pixel costs as the normal equations give, and no normal equations.
        let g = checkered_wall();
        let raster = RasterParams::default();
        let cam = camera(offset(0.05, 0.02, 0.0).inverse());
        let (out, jac) = Engine::Cpu.render_pose_jacobian(&g, &cam, &raster).unwrap();
        let obs_cam = camera(offset(0.052, 0.02, 0.003).inverse());
        let seen = Engine::Cpu.render(&g, &obs_cam, &raster).unwrap();
        let depth: Vec<f32> = (0..seen.alpha.len())
            .map(|i| seen.depth[i] / seen.alpha[i].max(1e-6))
            .collect();
        let obs = Observation {
            rgb: &seen.rgb,
            depth: &depth,
        };
        let p = TrackParams::default();
        let (observed, _) = observed_depth(&obs);
        let full = normal_equations(&out, Some(&jac), &obs, observed, &p);
        let cost = normal_equations(&out, None, &obs, observed, &p);
        assert!(
            full.used > 100 && full.cost > 0.0,
            "the test needs residuals"
        );
        assert_eq!(full.cost.to_bits(), cost.cost.to_bits());
        assert_eq!((full.used, full.observed), (cost.used, cost.observed));
        assert_eq!(full.pixel_cost, cost.pixel_cost);
        assert!(full.h.norm() > 0.0 && full.g.norm() > 0.0);
        assert_eq!((cost.h.norm(), cost.g.norm()), (0.0, 0.0));
    }

    #[test]
    fn coarse_levels_grow_with_the_resolution() {
        let p = TrackParams::default();
        // 300×170 and 160×91 keep their one level; 600×340 and 1200×680 reach 150 wide.
        assert_eq!(coarse_level_count(&p, 160), 1);
        assert_eq!(coarse_level_count(&p, 300), 1);
        assert_eq!(coarse_level_count(&p, 320), 1);
        assert_eq!(coarse_level_count(&p, 600), 2);
        assert_eq!(coarse_level_count(&p, 1200), 3);
        // Full resolution only stays so; 0 turns the growth off.
        let none = TrackParams {
            coarse_levels: 0,
            ..p.clone()
        };
        assert_eq!(coarse_level_count(&none, 1200), 0);
        let fixed = TrackParams {
            coarse_max_width: 0,
            ..p
        };
        assert_eq!(coarse_level_count(&fixed, 1200), 1);
    }

    #[test]
    fn the_coarse_levels_shortcuts_keep_the_pose() {
        // 64 × 48 keeps a 32 × 24 coarse level. From a prediction 8 mm and 0.2° off, with the
        // coarse level's tolerance ten times looser and its Jacobian reused, tracking ends at
        // a cost no higher than without them, within 5 mm of the truth (this little wall's
        // cost is flat over a few millimetres), and the coarse level renders no more.
        let cam = Camera {
            width: 64,
            height: 48,
            fx: 64.0,
            fy: 64.0,
            cx: 32.0,
            cy: 24.0,
            world_to_camera: Pose::identity(),
        };
        let g = checkered_wall();
        let truth = offset(0.05, 0.02, 0.0);
        let pred = Pose::from_parts(
            Translation3::new(0.058, 0.02, 0.004),
            UnitQuaternion::from_euler_angles(0.0, 0.2f64.to_radians(), 0.0),
        );
        let plain = TrackParams {
            max_iterations: 20,
            coarse_iterations: 8,
            ..TrackParams::default()
        };
        let fast = TrackParams {
            coarse_tolerance: 10.0,
            coarse_jacobian_reuse: 10,
            ..plain.clone()
        };
        let runs: Vec<TrackResult> = [&plain, &fast]
            .iter()
            .map(|p| track_render_by(&cam, &g, &truth, &pred, p))
            .collect();
        for r in &runs {
            assert_eq!(r.levels.len(), 2, "a coarse level and the full one");
            let e = truth.inverse() * r.world_to_camera.inverse();
            assert!(e.translation.vector.norm() < 5e-3, "{:?}", r.levels);
        }
        assert!(
            runs[1].final_cost <= 1.01 * runs[0].final_cost,
            "final cost {} against {}",
            runs[1].final_cost,
            runs[0].final_cost
        );
        assert!(
            runs[1].levels[0].2 <= runs[0].levels[0].2,
            "coarse renders {:?} against {:?}",
            runs[1].levels,
            runs[0].levels
        );
    }

    #[test]
    fn the_motion_priors_gradient_and_hessian_match_finite_differences() {
        let pose = Pose::from_parts(
            Translation3::new(0.3, -0.2, 0.5),
            UnitQuaternion::from_euler_angles(0.2, -0.1, 0.3),
        );
        let prior = Pose::from_parts(
            Translation3::new(0.31, -0.195, 0.49),
            UnitQuaternion::from_euler_angles(0.21, -0.11, 0.29),
        );
        let p = TrackParams {
            prior_sigma: [0.004, 0.01],
            ..TrackParams::default()
        };
        let at = |d: &Vector6<f64>| {
            let mut n = Normal {
                h: Matrix6::zeros(),
                g: Vector6::zeros(),
                cost: 0.0,
                used: 0,
                observed: 0,
                pixel_cost: Vec::new(),
                prior_cost: 0.0,
            };
            add_prior(&mut n, &renormalized(&(left_step(d) * pose)), &prior, &p);
            n
        };
        let n0 = at(&Vector6::zeros());
        assert!(n0.prior_cost > 1.0, "the test needs a prior that costs");
        let eps = 1e-6;
        for k in 0..6 {
            let mut d = Vector6::zeros();
            d[k] = eps;
            let (up, down) = (at(&d), at(&-d));
            let fd = (up.prior_cost - down.prior_cost) / (2.0 * eps);
            let tol = 1e-4 * n0.g.norm();
            assert!(
                (fd - n0.g[k]).abs() < tol,
                "gradient {k}: {fd} by differences, {} analytic",
                n0.g[k]
            );
            // Gauss–Newton: the Hessian is JᵀWJ, the gradient's derivative up to terms in the
            // residual (small here: the offsets are millimetres and hundredths of a radian).
            let fd_h = (up.g - down.g) / (2.0 * eps);
            for m in 0..6 {
                let h = n0.h[(m, k)];
                assert!(
                    (fd_h[m] - h).abs() < 0.02 * n0.h[(k, k)].max(n0.h[(m, m)]),
                    "H[{m},{k}]: {} by differences, {h} analytic",
                    fd_h[m]
                );
            }
        }
    }

    #[test]
    fn the_motion_prior_holds_the_slide_a_plain_wall_leaves_open() {
        // A plain wall fixes the distance to it, not the slide along it.
        let g = wall(31, 0.0, |_, _| [0.5, 0.4, 0.3]);
        let truth = Pose::identity();
        let pred = offset(0.01, -0.005, 0.02);
        let p = TrackParams {
            prior_sigma: [0.002, 0.0],
            max_iterations: 20,
            ..TrackParams::default()
        };
        let est = track_render(&g, &truth, &pred, &p)
            .world_to_camera
            .inverse();
        let t = est.translation.vector;
        assert!(
            t.z.abs() < 1e-3,
            "distance to the wall not corrected: {t:?}"
        );
        assert!(
            (t.x - 0.01).abs() < 1e-3 && (t.y + 0.005).abs() < 1e-3,
            "the slide along the wall left the prediction: {t:?}"
        );
    }

    #[test]
    fn the_motion_prior_gives_way_where_the_images_fix_the_pose() {
        // A checkered wall fixes the slide as well: a prediction 8 mm off along the wall comes
        // back to the truth, the prior costing under a millimetre.
        let g = checkered_wall();
        let truth = offset(0.05, 0.02, 0.0);
        let pred = offset(0.058, 0.02, 0.004);
        for prior in [0.0, 0.002] {
            let p = TrackParams {
                prior_sigma: [prior, 0.0],
                max_iterations: 20,
                ..TrackParams::default()
            };
            let est = track_render(&g, &truth, &pred, &p)
                .world_to_camera
                .inverse();
            let e = (est.translation.vector - truth.translation.vector).norm();
            assert!(e < 1e-3, "prior {prior}: {e} m from the truth");
        }
    }

    #[test]
    fn degeneracy_aware_steps_hold_what_a_plain_wall_leaves_open() {
        // A plain wall fixes its distance and the tilt. The slide along it and the roll about
        // the optical axis are seen only through the faint ripple of its 10 cm grid of blobs
        // (conditioning about 3·10⁻⁷): plain steps follow the ripple to the truth, remapped
        // ones keep the prediction there, without a prior's weight to choose.
        let g = wall(31, 0.0, |_, _| [0.5, 0.4, 0.3]);
        let truth = Pose::identity();
        let pred = offset(0.01, -0.005, 0.02);
        let run = |ratio: f64| {
            let p = TrackParams {
                degenerate_ratio: ratio,
                max_iterations: 20,
                ..TrackParams::default()
            };
            let r = track_render(&g, &truth, &pred, &p);
            let t = r.world_to_camera.inverse().translation.vector;
            assert!(
                t.z.abs() < 1e-3,
                "ratio {ratio}: distance not corrected: {t:?}"
            );
            assert!(r.converged, "ratio {ratio}: not converged");
            (r, t)
        };
        let (plain, t) = run(0.0);
        assert!(t.x.abs() < 1e-3 && t.y.abs() < 1e-3, "plain steps: {t:?}");
        assert!(
            plain.conditioning < 1e-5,
            "conditioning {}",
            plain.conditioning
        );
        assert_eq!(plain.held_directions, 0);
        let (held, t) = run(1e-2);
        assert!(
            (t.x - 0.01).abs() < 5e-4 && (t.y + 0.005).abs() < 5e-4,
            "the slide along the wall left the prediction: {t:?}"
        );
        assert_eq!(
            held.held_directions, 3,
            "conditioning {}",
            held.conditioning
        );
    }

    #[test]
    fn degeneracy_aware_steps_leave_a_textured_wall_free() {
        // The checkered wall fixes every direction: an 8 mm error along it is corrected.
        let g = checkered_wall();
        let truth = offset(0.05, 0.02, 0.0);
        let pred = offset(0.058, 0.02, 0.004);
        let p = TrackParams {
            degenerate_ratio: 1e-2,
            max_iterations: 20,
            ..TrackParams::default()
        };
        let r = track_render(&g, &truth, &pred, &p);
        let e = (r.world_to_camera.inverse().translation.vector - truth.translation.vector).norm();
        assert!(
            e < 1e-3,
            "{e} m from the truth (conditioning {})",
            r.conditioning
        );
        assert_eq!(r.held_directions, 0, "conditioning {}", r.conditioning);
    }

    #[test]
    fn remapping_drops_only_the_weak_directions_components() {
        // A normal matrix with the x translation 10⁻⁶ as informative as the rest (at 2 m
        // depth): the step keeps everything but its x component; at ratio 0 it is untouched.
        let depth = 2.0;
        let mut h = Matrix6::identity();
        for k in 0..3 {
            h[(k, k)] = 1.0 / (depth * depth);
        }
        h[(0, 0)] *= 1e-6;
        let delta = Vector6::new(0.3, -0.2, 0.1, 0.01, 0.02, -0.03);
        let (kept, conditioning, held) = remap_degenerate(&delta, &h, depth, 1e-3);
        assert_eq!(held, 1);
        assert!((conditioning - 1e-6).abs() < 1e-12, "{conditioning}");
        let want = Vector6::new(0.0, -0.2, 0.1, 0.01, 0.02, -0.03);
        assert!((kept - want).norm() < 1e-12, "{kept:?}");
        assert_eq!(remap_degenerate(&delta, &h, depth, 0.0).0, delta);
        assert_eq!(remap_degenerate(&delta, &h, depth, 1e-7).0, delta);
    }

    #[test]
    fn the_full_mean_test_refuses_a_step_that_sheds_badly_fitting_pixels() {
        // 20 observed pixels; the step lowers the 18 it keeps a little and drops the two
        // that cost most out of the silhouette.
        let normal = |costs: &[f32]| Normal {
            h: Matrix6::zeros(),
            g: Vector6::zeros(),
            cost: costs
                .iter()
                .filter(|c| **c >= 0.0)
                .map(|c| f64::from(*c))
                .sum(),
            used: costs.iter().filter(|c| **c >= 0.0).count(),
            observed: 20,
            pixel_cost: costs.to_vec(),
            prior_cost: 0.0,
        };
        let mut a = vec![0.5f32; 20];
        a[0] = 3.0;
        a[1] = 3.0;
        let mut b = vec![0.45f32; 20];
        b[0] = -1.0;
        b[1] = -1.0;
        let (cur, next) = (normal(&a), normal(&b));
        let plain = TrackParams::default();
        assert!(improves(&cur, &next, &plain), "the common pixels improve");
        let full = TrackParams {
            full_mean_test: true,
            ..plain
        };
        assert!(!improves(&cur, &next, &full), "coverage was bought");
        // A step that keeps every pixel and lowers them passes both.
        let c = normal(&[0.4f32; 20]);
        assert!(improves(&cur, &c, &full));
    }

    #[test]
    fn rotation_steps_come_first_and_hold_the_position() {
        // A prediction off by 1.5 degrees of yaw, the error a hand makes: the orientation is
        // stepped alone first (no translation in those steps), then six-DoF steps finish.
        let g = checkered_wall();
        let truth = offset(0.02, 0.0, 0.0);
        let pred = Pose::from_parts(
            Translation3::new(0.02, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 1.5f64.to_radians(), 0.0),
        );
        let p = TrackParams {
            rotation_iterations: 3,
            coarse_levels: 0,
            max_iterations: 20,
            ..TrackParams::default()
        };
        // Without a coarse level the rotation steps run at full resolution.
        let r = track_render(&g, &truth, &pred, &p);
        assert_eq!(r.levels.len(), 2, "a rotation stage and the six-DoF level");
        let rot = r.levels[0].2 - 1;
        assert!(rot >= 1, "the rotation stage stepped");
        assert!(
            r.history[..rot].iter().all(|h| h.step_translation == 0.0),
            "{:?}",
            r.history
        );
        assert!(
            r.levels[0].1 < r.levels[0].0,
            "the rotation steps lowered the cost"
        );
        let est = r.world_to_camera.inverse();
        let e = truth.inverse() * est;
        assert!(
            e.translation.vector.norm() < 5e-4 && e.rotation.angle() < 0.02f64.to_radians(),
            "{} m, {} deg from the truth",
            e.translation.vector.norm(),
            e.rotation.angle().to_degrees()
        );
    }
}

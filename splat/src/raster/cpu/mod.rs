//! The f64 CPU reference of the rasterizer: forward and backward, every anti-aliasing mode, the
//! camera-pose gradient. Plain loops, no tiling: clear enough to be the oracle, and itself
//! checked by central finite differences in the tests.
//!
//! Pose gradient convention: a left perturbation of the world-to-camera transform,
//! T_cw ← exp(ξ) T_cw with ξ = [ρ, φ] (translation, rotation), so a point's camera coordinates
//! move by ρ + φ × p_c.

mod pose_jacobian;

pub use pose_jacobian::{PoseJacobian64, pose_jacobian, pose_jacobian64};

use super::footprint::{Footprint, footprint, radius};
use super::planar::{self, DepthSlope};
use super::{Camera, Gradients, RasterError, RasterParams, RenderOutput};
use crate::gaussians::{Gaussians, SH_C0};
use nalgebra::{Matrix2x3, Matrix3, Vector3};

/// The reference's own f64 copy of the parameters (finite differences need f64 inputs).
#[derive(Debug, Clone, PartialEq)]
pub struct Gaussians64 {
    /// Means.
    pub means: Vec<[f64; 3]>,
    /// Log-scales.
    pub log_scales: Vec<[f64; 3]>,
    /// Quaternions (w, x, y, z), unnormalised.
    pub rotations: Vec<[f64; 4]>,
    /// Opacity logits.
    pub opacity_logits: Vec<f64>,
    /// SH degree.
    pub sh_degree: u32,
    /// SH coefficients (layout of [`Gaussians::sh`]).
    pub sh: Vec<f64>,
}

impl From<&Gaussians> for Gaussians64 {
    fn from(g: &Gaussians) -> Self {
        Self {
            means: g.means.iter().map(|v| v.map(f64::from)).collect(),
            log_scales: g.log_scales.iter().map(|v| v.map(f64::from)).collect(),
            rotations: g.rotations.iter().map(|v| v.map(f64::from)).collect(),
            opacity_logits: g.opacity_logits.iter().map(|v| f64::from(*v)).collect(),
            sh_degree: g.sh_degree,
            sh: g.sh.iter().map(|v| f64::from(*v)).collect(),
        }
    }
}

impl Gaussians64 {
    fn len(&self) -> usize {
        self.means.len()
    }
    fn sh_len(&self) -> usize {
        3 * ((self.sh_degree as usize + 1).pow(2))
    }
    fn validate(&self) -> Result<(), String> {
        let n = self.len();
        let ok = self.log_scales.len() == n
            && self.rotations.len() == n
            && self.opacity_logits.len() == n
            && self.sh.len() == n * self.sh_len();
        if ok {
            Ok(())
        } else {
            Err(format!("inconsistent Gaussian arrays for {n} means"))
        }
    }
    fn color(&self, i: usize) -> [f64; 3] {
        let b = i * self.sh_len();
        [
            0.5 + SH_C0 * self.sh[b],
            0.5 + SH_C0 * self.sh[b + 1],
            0.5 + SH_C0 * self.sh[b + 2],
        ]
    }
}

/// f64 outputs of the reference.
#[derive(Debug, Clone, PartialEq)]
pub struct Render64 {
    /// Σ c α T.
    pub rgb: Vec<[f64; 3]>,
    /// Σ z α T.
    pub depth: Vec<f64>,
    /// Σ α T.
    pub alpha: Vec<f64>,
}

/// One projected Gaussian with what the backward pass needs.
#[derive(Debug, Clone)]
struct Projected {
    index: usize,
    mean2: [f64; 2],
    cov: [f64; 3],
    depth: f64,
    color: [f64; 3],
    color_clamped: [bool; 3],
    opacity: f64,
    p_cam: Vector3<f64>,
    q_unit: [f64; 4],
    q_norm: f64,
    scale: [f64; 3],
    rot: Matrix3<f64>,
    sigma3: Matrix3<f64>,
    j: Matrix2x3<f64>,
    clamp: [bool; 2],
    lim: [f64; 2],
    rect: [i64; 4],
    /// The depth slope with [`RasterParams::planar_depth`] (`None`: the centre's depth).
    slope: Option<DepthSlope>,
}

impl Projected {
    /// The Gaussian's depth at pixel offset `off` from its projected mean.
    fn depth_at(&self, off: [f64; 2]) -> f64 {
        match &self.slope {
            Some(s) => self.depth + s.slope[0] * off[0] + s.slope[1] * off[1],
            None => self.depth,
        }
    }
}

fn rotation_matrix(q: [f64; 4]) -> Matrix3<f64> {
    let [w, x, y, z] = q;
    Matrix3::new(
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    )
}

/// ∂R/∂(w, x, y, z) at a unit quaternion.
fn rotation_derivatives(q: [f64; 4]) -> [Matrix3<f64>; 4] {
    let [w, x, y, z] = q;
    let t = 2.0;
    [
        Matrix3::new(0.0, -t * z, t * y, t * z, 0.0, -t * x, -t * y, t * x, 0.0),
        Matrix3::new(
            0.0,
            t * y,
            t * z,
            t * y,
            -2.0 * t * x,
            -t * w,
            t * z,
            t * w,
            -2.0 * t * x,
        ),
        Matrix3::new(
            -2.0 * t * y,
            t * x,
            t * w,
            t * x,
            0.0,
            t * z,
            -t * w,
            t * z,
            -2.0 * t * y,
        ),
        Matrix3::new(
            -2.0 * t * z,
            -t * w,
            t * x,
            t * w,
            -2.0 * t * z,
            t * y,
            t * x,
            t * y,
            0.0,
        ),
    ]
}

fn project(g: &Gaussians64, i: usize, cam: &Camera, params: &RasterParams) -> Option<Projected> {
    let m = g.means[i];
    let ls = g.log_scales[i];
    let qr = g.rotations[i];
    let ol = g.opacity_logits[i];
    let color = g.color(i);
    if !(m
        .iter()
        .chain(&ls)
        .chain(&qr)
        .chain(&color)
        .all(|v| v.is_finite())
        && ol.is_finite())
    {
        return None;
    }
    let q_norm = qr.iter().map(|v| v * v).sum::<f64>().sqrt();
    if q_norm < 1e-12 {
        return None;
    }
    let q_unit = qr.map(|v| v / q_norm);
    let w = cam
        .world_to_camera
        .rotation
        .to_rotation_matrix()
        .into_inner();
    let p_cam = w * Vector3::from(m) + cam.world_to_camera.translation.vector;
    let z = p_cam.z;
    if z < params.near {
        return None;
    }
    let scale = ls.map(f64::exp);
    let rot = rotation_matrix(q_unit);
    let mm = rot * Matrix3::from_diagonal(&Vector3::from(scale));
    let sigma3 = mm * mm.transpose();
    let lim = [
        1.3 * 0.5 * f64::from(cam.width) / cam.fx,
        1.3 * 0.5 * f64::from(cam.height) / cam.fy,
    ];
    let (ux, uy) = (p_cam.x / z, p_cam.y / z);
    let clamp = [ux.abs() > lim[0], uy.abs() > lim[1]];
    let tx = ux.clamp(-lim[0], lim[0]) * z;
    let ty = uy.clamp(-lim[1], lim[1]) * z;
    let j = Matrix2x3::new(
        cam.fx / z,
        0.0,
        -cam.fx * tx / (z * z),
        0.0,
        cam.fy / z,
        -cam.fy * ty / (z * z),
    );
    let t = j * w;
    let s2 = t * sigma3 * t.transpose();
    let cov = [s2[(0, 0)], 0.5 * (s2[(0, 1)] + s2[(1, 0)]), s2[(1, 1)]];
    let mean2 = [cam.fx * ux + cam.cx, cam.fy * uy + cam.cy];
    if !(cov.iter().chain(&mean2).all(|v| v.is_finite())) {
        return None;
    }
    let slope = if params.planar_depth {
        DepthSlope::new(
            &p_cam,
            &planar::precision(&(w * rot), &scale),
            cam.fx,
            cam.fy,
        )
    } else {
        None
    };
    let opacity = 1.0 / (1.0 + (-ol).exp());
    let color_clamped = color.map(|c| c < 0.0);
    let color = color.map(|c| c.max(0.0));
    let rect = if params.alpha_min > 0.0 {
        match radius(params.aa, cov, opacity, params.alpha_min) {
            Some(r) => [
                (mean2[0] - r).floor() as i64,
                (mean2[1] - r).floor() as i64,
                (mean2[0] + r).ceil() as i64,
                (mean2[1] + r).ceil() as i64,
            ],
            None => [0, 0, 0, 0],
        }
    } else {
        [0, 0, i64::from(cam.width), i64::from(cam.height)]
    };
    Some(Projected {
        index: i,
        mean2,
        cov,
        depth: z,
        color,
        color_clamped,
        opacity,
        p_cam,
        q_unit,
        q_norm,
        scale,
        rot,
        sigma3,
        j,
        clamp,
        lim,
        rect,
        slope,
    })
}

/// One accepted contribution at a pixel.
#[derive(Debug, Clone, Copy)]
struct Contribution {
    proj: usize,
    alpha: f64,
    transmittance: f64,
    clamped: bool,
    fp: Footprint,
    /// The pixel's offset from the projected mean.
    offset: [f64; 2],
    /// The Gaussian's depth at the pixel.
    depth: f64,
}

struct Forward {
    projected: Vec<Projected>,
    pixels: Vec<Vec<Contribution>>,
    out: Render64,
}

fn forward(g: &Gaussians64, cam: &Camera, params: &RasterParams) -> Result<Forward, RasterError> {
    g.validate().map_err(RasterError::Inconsistent)?;
    cam.validate()?;
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut projected: Vec<Projected> = (0..g.len())
        .filter_map(|i| project(g, i, cam, params))
        .collect();

    // Sorted by f32 depth (the key the GPU sorts by), then index: both paths agree on ties.
    projected.sort_by(|a, b| {
        (a.depth as f32)
            .total_cmp(&(b.depth as f32))
            .then(a.index.cmp(&b.index))
    });
    let mut lists: Vec<Vec<usize>> = vec![Vec::new(); w * h];
    for (k, p) in projected.iter().enumerate() {
        let [x0, y0, x1, y1] = p.rect;
        for y in y0.max(0)..y1.min(h as i64) {
            for x in x0.max(0)..x1.min(w as i64) {
                lists[y as usize * w + x as usize].push(k);
            }
        }
    }
    let mut out = Render64 {
        rgb: vec![[0.0; 3]; w * h],
        depth: vec![0.0; w * h],
        alpha: vec![0.0; w * h],
    };
    let mut pixels = Vec::with_capacity(w * h);
    for (pix, list) in lists.iter().enumerate() {
        let (px, py) = ((pix % w) as f64, (pix / w) as f64);
        let mut t = 1.0;
        let (mut c, mut d, mut a) = ([0.0; 3], 0.0, 0.0);
        let mut contribs = Vec::new();
        for &k in list {
            let p = &projected[k];
            let offset = [px - p.mean2[0], py - p.mean2[1]];
            let fp = footprint(params.aa, offset, p.cov, params.eaa_quadrature_only);
            let raw = p.opacity * fp.value;
            if raw.is_nan() || raw < params.alpha_min || raw <= 0.0 {
                continue;
            }
            let clamped = raw > params.alpha_max;
            let alpha = raw.min(params.alpha_max);
            let t_next = t * (1.0 - alpha);
            if params.t_min > 0.0 && t_next < params.t_min {
                break;
            }
            for ch in 0..3 {
                c[ch] += p.color[ch] * alpha * t;
            }
            let depth = p.depth_at(offset);
            d += depth * alpha * t;
            a += alpha * t;
            contribs.push(Contribution {
                proj: k,
                alpha,
                transmittance: t,
                clamped,
                fp,
                offset,
                depth,
            });
            t = t_next;
        }
        out.rgb[pix] = c;
        out.depth[pix] = d;
        out.alpha[pix] = a;
        pixels.push(contribs);
    }
    Ok(Forward {
        projected,
        pixels,
        out,
    })
}

/// Renders with the reference (f64 inside, f32 outputs).
pub fn render(
    g: &Gaussians,
    cam: &Camera,
    params: &RasterParams,
) -> Result<RenderOutput, RasterError> {
    let f = forward(&Gaussians64::from(g), cam, params)?;
    Ok(RenderOutput {
        width: cam.width,
        height: cam.height,
        rgb: f.out.rgb.iter().map(|c| c.map(|v| v as f32)).collect(),
        depth: f.out.depth.iter().map(|v| *v as f32).collect(),
        alpha: f.out.alpha.iter().map(|v| *v as f32).collect(),
        invalid: g.invalid_count(),
    })
}

/// Renders f64 parameters to f64 images.
pub fn render64(
    g: &Gaussians64,
    cam: &Camera,
    params: &RasterParams,
) -> Result<Render64, RasterError> {
    forward(g, cam, params).map(|f| f.out)
}

/// Gradients of L given ∂L/∂rgb, ∂L/∂depth and ∂L/∂alpha per pixel.
pub fn backward(
    g: &Gaussians,
    cam: &Camera,
    params: &RasterParams,
    d_rgb: &[[f32; 3]],
    d_depth: &[f32],
    d_alpha: &[f32],
) -> Result<Gradients, RasterError> {
    let d_rgb: Vec<[f64; 3]> = d_rgb.iter().map(|c| c.map(f64::from)).collect();
    let d_depth: Vec<f64> = d_depth.iter().map(|v| f64::from(*v)).collect();
    let d_alpha: Vec<f64> = d_alpha.iter().map(|v| f64::from(*v)).collect();
    backward64(
        &Gaussians64::from(g),
        cam,
        params,
        &d_rgb,
        &d_depth,
        &d_alpha,
    )
}

/// Per projected Gaussian: ∂L/∂mean2, ∂L/∂cov, ∂L/∂depth, ∂L/∂slope, ∂L/∂color, ∂L/∂opacity.
struct Grads2d {
    mean2: Vec<[f64; 2]>,
    cov: Vec<[f64; 3]>,
    depth: Vec<f64>,
    slope: Vec<[f64; 2]>,
    color: Vec<[f64; 3]>,
    opacity: Vec<f64>,
}

/// The compositing's backward pass: every pixel's contributions back to front, into the
/// gradients of the projected Gaussians' 2D parameters.
fn composite_backward(
    fwd: &Forward,
    d_rgb: &[[f64; 3]],
    d_depth: &[f64],
    d_alpha: &[f64],
) -> Grads2d {
    let np = fwd.projected.len();
    let mut g_mean2 = vec![[0.0f64; 2]; np];
    let mut g_cov = vec![[0.0f64; 3]; np];
    let mut g_depth = vec![0.0f64; np];
    let mut g_slope = vec![[0.0f64; 2]; np];
    let mut g_color = vec![[0.0f64; 3]; np];
    let mut g_opacity = vec![0.0f64; np];
    for (pix, contribs) in fwd.pixels.iter().enumerate() {
        let gc = d_rgb[pix];
        let (gd, ga) = (d_depth[pix], d_alpha[pix]);
        let (mut sc, mut sd, mut sa) = ([0.0f64; 3], 0.0f64, 0.0f64);
        for ct in contribs.iter().rev() {
            let p = &fwd.projected[ct.proj];
            let (al, t) = (ct.alpha, ct.transmittance);
            let inv = 1.0 / (1.0 - al).max(1e-12);
            let mut g_alpha = 0.0;
            for ch in 0..3 {
                g_alpha += gc[ch] * (p.color[ch] * t - sc[ch] * inv);
                g_color[ct.proj][ch] += gc[ch] * al * t;
            }
            g_alpha += gd * (ct.depth * t - sd * inv) + ga * (t - sa * inv);
            let gz = gd * al * t;
            g_depth[ct.proj] += gz;
            if let Some(s) = &p.slope {
                // z = depth + slope · (pixel − mean2).
                g_slope[ct.proj][0] += gz * ct.offset[0];
                g_slope[ct.proj][1] += gz * ct.offset[1];
                g_mean2[ct.proj][0] -= gz * s.slope[0];
                g_mean2[ct.proj][1] -= gz * s.slope[1];
            }
            for ch in 0..3 {
                sc[ch] += p.color[ch] * al * t;
            }
            sd += ct.depth * al * t;
            sa += al * t;
            if ct.clamped {
                continue;
            }
            // α = o · f.
            g_opacity[ct.proj] += g_alpha * ct.fp.value;
            let gf = g_alpha * p.opacity;
            g_mean2[ct.proj][0] -= gf * ct.fp.d_offset[0];
            g_mean2[ct.proj][1] -= gf * ct.fp.d_offset[1];
            for k in 0..3 {
                g_cov[ct.proj][k] += gf * ct.fp.d_cov[k];
            }
        }
    }

    Grads2d {
        mean2: g_mean2,
        cov: g_cov,
        depth: g_depth,
        slope: g_slope,
        color: g_color,
        opacity: g_opacity,
    }
}

/// ∂L/∂p_cam of one projected Gaussian from ∂L/∂J (`g_j`), the projected mean (`gm`) and the
/// depth (`g_depth`).
fn camera_point_grad(
    p: &Projected,
    cam: &Camera,
    g_j: &Matrix2x3<f64>,
    gm: [f64; 2],
    g_depth: f64,
) -> Vector3<f64> {
    let (x, y, z) = (p.p_cam.x, p.p_cam.y, p.p_cam.z);
    let (fx, fy) = (cam.fx, cam.fy);
    let mut gp = Vector3::zeros();
    gp.z += g_j[(0, 0)] * (-fx / (z * z)) + g_j[(1, 1)] * (-fy / (z * z));
    if p.clamp[0] {
        let tx = (x / z).clamp(-p.lim[0], p.lim[0]);
        gp.z += g_j[(0, 2)] * (fx * tx / (z * z));
    } else {
        gp.x += g_j[(0, 2)] * (-fx / (z * z));
        gp.z += g_j[(0, 2)] * (2.0 * fx * x / (z * z * z));
    }
    if p.clamp[1] {
        let ty = (y / z).clamp(-p.lim[1], p.lim[1]);
        gp.z += g_j[(1, 2)] * (fy * ty / (z * z));
    } else {
        gp.y += g_j[(1, 2)] * (-fy / (z * z));
        gp.z += g_j[(1, 2)] * (2.0 * fy * y / (z * z * z));
    }
    gp.x += gm[0] * fx / z;
    gp.y += gm[1] * fy / z;
    gp.z += -gm[0] * fx * x / (z * z) - gm[1] * fy * y / (z * z);
    gp.z += g_depth;
    gp
}

/// ∂L/∂log-scale and ∂L/∂(raw quaternion) of one Gaussian from ∂L/∂Σ₃, through
/// Σ₃ = M Mᵀ, M = R S.
fn scale_rotation_grads(p: &Projected, g_sigma3: &Matrix3<f64>) -> ([f64; 3], [f64; 4]) {
    let mut g_log_scale = [0.0; 3];
    let mut g_rotation = [0.0; 4];
    let mm = p.rot * Matrix3::from_diagonal(&Vector3::from(p.scale));
    let g_m = 2.0 * g_sigma3 * mm;
    for a in 0..3 {
        let gs: f64 = (0..3).map(|r| g_m[(r, a)] * p.rot[(r, a)]).sum();
        g_log_scale[a] = gs * p.scale[a];
    }
    let g_r = g_m * Matrix3::from_diagonal(&Vector3::from(p.scale));
    let dr = rotation_derivatives(p.q_unit);
    let gq: [f64; 4] = std::array::from_fn(|c| g_r.component_mul(&dr[c]).sum());
    let dot: f64 = (0..4).map(|c| gq[c] * p.q_unit[c]).sum();
    for c in 0..4 {
        g_rotation[c] = (gq[c] - p.q_unit[c] * dot) / p.q_norm;
    }
    (g_log_scale, g_rotation)
}

/// [`backward`] on f64 parameters and upstream gradients.
pub fn backward64(
    g: &Gaussians64,
    cam: &Camera,
    params: &RasterParams,
    d_rgb: &[[f64; 3]],
    d_depth: &[f64],
    d_alpha: &[f64],
) -> Result<Gradients, RasterError> {
    let fwd = forward(g, cam, params)?;
    let npix = fwd.pixels.len();
    for len in [d_rgb.len(), d_depth.len(), d_alpha.len()] {
        if len != npix {
            return Err(RasterError::GradientSize(len, npix));
        }
    }
    let Grads2d {
        mean2: g_mean2,
        cov: g_cov,
        depth: g_depth,
        slope: g_slope,
        color: g_color,
        opacity: g_opacity,
    } = composite_backward(&fwd, d_rgb, d_depth, d_alpha);

    let n = g.len();
    let mut grads = Gradients {
        means: vec![[0.0; 3]; n],
        log_scales: vec![[0.0; 3]; n],
        rotations: vec![[0.0; 4]; n],
        opacity_logits: vec![0.0; n],
        sh: vec![0.0; g.sh.len()],
        pose: [0.0; 6],
    };
    let w = cam
        .world_to_camera
        .rotation
        .to_rotation_matrix()
        .into_inner();
    let mut g_w_total = Matrix3::zeros();
    let mut g_rho = Vector3::zeros();
    let mut g_phi = Vector3::zeros();
    for (k, p) in fwd.projected.iter().enumerate() {
        let i = p.index;
        // Colour (SH degree 0) and opacity logit.
        let base = i * g.sh_len();
        for ch in 0..3 {
            if !p.color_clamped[ch] {
                grads.sh[base + ch] += g_color[k][ch] * SH_C0;
            }
        }
        grads.opacity_logits[i] += g_opacity[k] * p.opacity * (1.0 - p.opacity);

        // Σ₂ = T Σ₃ Tᵀ, T = J W.
        let gs2 = nalgebra::Matrix2::new(
            g_cov[k][0],
            0.5 * g_cov[k][1],
            0.5 * g_cov[k][1],
            g_cov[k][2],
        );
        let t = p.j * w;
        let mut g_sigma3 = t.transpose() * gs2 * t;
        let g_t = 2.0 * gs2 * t * p.sigma3;
        let g_j = g_t * w.transpose();
        g_w_total += p.j.transpose() * g_t;

        let mut gp = camera_point_grad(p, cam, &g_j, g_mean2[k], g_depth[k]);
        if let Some(s) = &p.slope {
            // The slope's μ and P = W Σ₃⁻¹ Wᵀ: ∂L/∂Σ₃ = −Σ₃⁻¹ Wᵀ (∂L/∂P) W Σ₃⁻¹, and
            // ∂L/∂W = −2 P (∂L/∂P) W (from P W Σ₃ = W).
            let (g_mu, g_p) = s.backward(g_slope[k]);
            gp += g_mu;
            let pm = s.precision();
            g_sigma3 -= w.transpose() * pm * g_p * pm * w;
            g_w_total -= 2.0 * pm * g_p * w;
        }
        let g_mean = w.transpose() * gp;
        grads.means[i] = [g_mean.x, g_mean.y, g_mean.z];
        g_rho += gp;
        g_phi += p.p_cam.cross(&gp);

        (grads.log_scales[i], grads.rotations[i]) = scale_rotation_grads(p, &g_sigma3);
    }
    // Rotation of the camera through the covariance: W ← exp(φ) W.
    let gw = g_w_total * w.transpose();
    g_phi += Vector3::new(
        gw[(2, 1)] - gw[(1, 2)],
        gw[(0, 2)] - gw[(2, 0)],
        gw[(1, 0)] - gw[(0, 1)],
    );
    grads.pose = [g_rho.x, g_rho.y, g_rho.z, g_phi.x, g_phi.y, g_phi.z];
    Ok(grads)
}

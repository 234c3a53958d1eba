//! The reference's per-pixel pose Jacobian: forward-mode differentiation of the projection
//! and the front-to-back compositing with respect to a left perturbation of the camera pose
//! (Gauss–Newton tracking's oracle).

use super::{Gaussians64, Projected, Render64, forward};
use crate::gaussians::Gaussians;
use crate::raster::{Camera, RasterError, RasterParams};
use nalgebra::{Matrix2x3, Matrix3, Vector3};

/// Per-pixel Jacobian of the rendered outputs with respect to the camera pose (the convention
/// of [`super::backward`]: T_cw ← exp(ξ) T_cw): rows r, g, b, α-weighted depth, α; columns
/// [ρ, φ].
pub type PoseJacobian64 = [[f64; 6]; 5];

/// ∂(mean2.x, mean2.y, cov.a, cov.b, cov.c, depth, slope.x, slope.y)/∂ξ of one projected
/// Gaussian (the slope rows zero without [`RasterParams::planar_depth`]).
fn projection_pose_jacobian(p: &Projected, cam: &Camera) -> [[f64; 6]; 8] {
    let w = cam
        .world_to_camera
        .rotation
        .to_rotation_matrix()
        .into_inner();
    let pc = p.p_cam;
    let (x, y, z) = (pc.x, pc.y, pc.z);
    let (fx, fy) = (cam.fx, cam.fy);
    let t = p.j * w;
    let mut out = [[0.0; 6]; 8];
    for k in 0..6 {
        let (dpc, dw) = if k < 3 {
            (Vector3::ith(k, 1.0), Matrix3::zeros())
        } else {
            let e = Vector3::ith(k - 3, 1.0);
            (e.cross(&pc), crate::lie::skew(&e) * w)
        };
        let dz = dpc.z;
        let mut dj = Matrix2x3::zeros();
        dj[(0, 0)] = -fx * dz / (z * z);
        dj[(1, 1)] = -fy * dz / (z * z);
        dj[(0, 2)] = if p.clamp[0] {
            fx * (x / z).clamp(-p.lim[0], p.lim[0]) * dz / (z * z)
        } else {
            -fx * (dpc.x * z - 2.0 * x * dz) / (z * z * z)
        };
        dj[(1, 2)] = if p.clamp[1] {
            fy * (y / z).clamp(-p.lim[1], p.lim[1]) * dz / (z * z)
        } else {
            -fy * (dpc.y * z - 2.0 * y * dz) / (z * z * z)
        };
        let dt = dj * w + p.j * dw;
        let ds = dt * p.sigma3 * t.transpose() + t * p.sigma3 * dt.transpose();
        out[0][k] = fx * (dpc.x * z - x * dz) / (z * z);
        out[1][k] = fy * (dpc.y * z - y * dz) / (z * z);
        out[2][k] = ds[(0, 0)];
        out[3][k] = 0.5 * (ds[(0, 1)] + ds[(1, 0)]);
        out[4][k] = ds[(1, 1)];
        out[5][k] = dz;
        if let Some(s) = &p.slope {
            // P = W Σ₃⁻¹ Wᵀ turns with the camera: [e]×P − P[e]× (none under a translation).
            let dp = if k < 3 {
                Matrix3::zeros()
            } else {
                let ex = crate::lie::skew(&Vector3::ith(k - 3, 1.0));
                ex * s.precision() - s.precision() * ex
            };
            let d = s.differential(&dpc, &dp);
            out[6][k] = d[0];
            out[7][k] = d[1];
        }
    }
    out
}

/// The render and its per-pixel pose Jacobian by forward-mode differentiation of the
/// front-to-back compositing: with α_k and T_k as composited,
/// ∂C = Σ c_k ∂(α_k T_k), ∂D = Σ z_k ∂(α_k T_k) + ∂z_k α_k T_k, ∂A = Σ ∂(α_k T_k)
/// (z_k the Gaussian's depth at the pixel, planar with [`RasterParams::planar_depth`]),
/// ∂T_{k+1} = ∂T_k (1 − α_k) − T_k ∂α_k. Used by Gauss–Newton tracking; the oracle of the
/// WGSL `rasterize_pose_jacobian`.
pub fn pose_jacobian64(
    g: &Gaussians64,
    cam: &Camera,
    params: &RasterParams,
) -> Result<(Render64, Vec<PoseJacobian64>), RasterError> {
    let fwd = forward(g, cam, params)?;
    let pj: Vec<[[f64; 6]; 8]> = fwd
        .projected
        .iter()
        .map(|p| projection_pose_jacobian(p, cam))
        .collect();
    let jac = fwd
        .pixels
        .iter()
        .map(|contribs| {
            let mut jm = [[0.0f64; 6]; 5];
            let mut dt = [0.0f64; 6];
            for ct in contribs {
                let p = &fwd.projected[ct.proj];
                let pg = &pj[ct.proj];
                let (al, t) = (ct.alpha, ct.transmittance);
                for m in 0..6 {
                    let da = if ct.clamped {
                        0.0
                    } else {
                        p.opacity
                            * (-ct.fp.d_offset[0] * pg[0][m] - ct.fp.d_offset[1] * pg[1][m]
                                + ct.fp.d_cov[0] * pg[2][m]
                                + ct.fp.d_cov[1] * pg[3][m]
                                + ct.fp.d_cov[2] * pg[4][m])
                    };
                    let dw = da * t + al * dt[m];
                    for ch in 0..3 {
                        jm[ch][m] += p.color[ch] * dw;
                    }
                    // z = depth + slope · (pixel − mean2).
                    let dz = pg[5][m] + pg[6][m] * ct.offset[0] + pg[7][m] * ct.offset[1]
                        - p.slope
                            .as_ref()
                            .map_or(0.0, |s| s.slope[0] * pg[0][m] + s.slope[1] * pg[1][m]);
                    jm[3][m] += ct.depth * dw + dz * al * t;
                    jm[4][m] += dw;
                    dt[m] = dt[m] * (1.0 - al) - t * da;
                }
            }
            jm
        })
        .collect();
    Ok((fwd.out, jac))
}

/// [`pose_jacobian64`] on f32 parameters.
pub fn pose_jacobian(
    g: &Gaussians,
    cam: &Camera,
    params: &RasterParams,
) -> Result<(Render64, Vec<PoseJacobian64>), RasterError> {
    pose_jacobian64(&Gaussians64::from(g), cam, params)
}

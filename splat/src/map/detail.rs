//! Detail densification (the final refinement's): one small Gaussian per pixel where the
//! rendered colour is still off and no Gaussian centre lies on that pixel's surface, flattened
//! along the surface normal estimated from the neighbouring depths.

use super::{GaussianMap, Keyframe, MapParams, unproject, within_room};
use crate::loss;
use crate::raster::{Camera, RenderOutput};
use nalgebra::{Point3, UnitQuaternion, Vector3};

/// Detail densification (the final refinement's): one new Gaussian, anchored to `anchor`, on
/// each pixel of keyframe `kf` with measured depth where `render` (the map at the keyframe's
/// pose) is off the keyframe's colour by more than `detail_error` and no Gaussian centre
/// projects within 5 % of the measured depth (the map already spends a Gaussian there). It sits
/// at the measured depth with the pixel's colour, opacity `new_opacity` and σ `detail_scale`
/// pixel footprints across the surface, `detail_flatten` times that along the normal estimated from
/// the neighbouring depths (isotropic where they are missing or disagree). Returns how many.
///
/// The mapping back-projects every `densify_stride`-th pixel, so where a texture varies from
/// pixel to pixel the map can only blur it: room0's noise-textured walls cost SSIM there while
/// PSNR is already high. This adds the missing samples where, and only where, the error shows.
///
/// The defaults (colour error 0.03, σ 0.35 px flattened to 0.2, no SSIM criterion) are where
/// room0 at 300×170 stopped gaining: one round lifts its refined map from 30.98 to 34.45 dB
/// (SSIM 0.847 → 0.902) for 77k more Gaussians; the SSIM criterion adds Gaussians for little.
/// At ¼ resolution the many small Gaussians cost PSNR instead.
pub fn densify_detail(
    map: &mut GaussianMap,
    anchor: u32,
    kf: &Keyframe,
    render: &RenderOutput,
    cam: &Camera,
    p: &MapParams,
) -> usize {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let np = w * h;
    if kf.depth().len() != np || render.rgb.len() != np {
        return 0;
    }
    let z_at = |u: usize, v: usize| {
        let z = kf.depth()[v * w + u];
        (z.is_finite() && z > 0.0).then_some(f64::from(z))
    };
    let back = |u: usize, v: usize, z: f64| unproject(cam, u, v, z);
    // Pixels some Gaussian centre already lands on, near the measured surface.
    let w2c = kf.c2w.inverse();
    let mut taken = vec![false; np];
    for m in &map.gaussians.means {
        let q = w2c * Point3::new(f64::from(m[0]), f64::from(m[1]), f64::from(m[2]));
        if q.z <= 0.0 {
            continue;
        }
        let (x, y) = (
            (cam.fx * q.x / q.z + cam.cx).round(),
            (cam.fy * q.y / q.z + cam.cy).round(),
        );
        if x < 0.0 || y < 0.0 || x >= w as f64 || y >= h as f64 {
            continue;
        }
        let (u, v) = (x as usize, y as usize);
        if z_at(u, v).is_some_and(|z| (q.z - z).abs() < 0.05 * z) {
            taken[v * w + u] = true;
        }
    }
    let local = (p.detail_ssim > 0.0 && w >= 11 && h >= 11)
        .then(|| loss::ssim_map(&render.rgb, kf.rgb(), w, h));
    let logit = (p.new_opacity / (1.0 - p.new_opacity)).ln();
    let rot = kf.c2w.rotation;
    let before = map.gaussians.len();
    // The pixels that ask for a Gaussian, with their measured depth.
    let wanted: Vec<(usize, f64)> = (0..np)
        .filter_map(|i| {
            let err = (0..3)
                .map(|c| (render.rgb[i][c] - kf.rgb()[i][c]).abs())
                .sum::<f32>()
                / 3.0;
            let faint = local
                .as_ref()
                .is_some_and(|m| m[i] < f64::from(p.detail_ssim));
            let z = z_at(i % w, i / w)?;
            (!taken[i] && (err > p.detail_error || faint)).then_some((i, z))
        })
        .collect();
    for (i, z) in within_room(wanted, p.room(before)) {
        let (u, v) = (i % w, i / w);
        let pc = back(u, v, z);
        let pw = kf.c2w * Point3::from(pc);
        let s = z / cam.fx.min(cam.fy) * f64::from(p.detail_scale);
        let mut scales = [s.ln() as f32; 3];
        let mut q = [1.0f32, 0.0, 0.0, 0.0];
        if p.detail_flatten != 1.0 && u > 0 && v > 0 && u + 1 < w && v + 1 < h {
            let near = |a: Option<f64>| a.filter(|za| (za - z).abs() < 0.05 * z);
            if let (Some(zl), Some(zr), Some(zu), Some(zd)) = (
                near(z_at(u - 1, v)),
                near(z_at(u + 1, v)),
                near(z_at(u, v - 1)),
                near(z_at(u, v + 1)),
            ) {
                let dx = back(u + 1, v, zr) - back(u - 1, v, zl);
                let dy = back(u, v + 1, zd) - back(u, v - 1, zu);
                let n = rot * dx.cross(&dy);
                // The normal's sign does not matter; nalgebra finds no rotation onto −z.
                if let Some(r) = UnitQuaternion::rotation_between(&Vector3::z(), &n)
                    .or_else(|| UnitQuaternion::rotation_between(&Vector3::z(), &-n))
                {
                    scales[2] = (s * f64::from(p.detail_flatten)).ln() as f32;
                    q = [r.w as f32, r.i as f32, r.j as f32, r.k as f32];
                }
            }
        }
        map.gaussians.push(
            [pw.x as f32, pw.y as f32, pw.z as f32],
            scales,
            q,
            logit,
            kf.rgb()[i],
        );
    }
    let added = map.gaussians.len() - before;
    map.anchors.extend(std::iter::repeat_n(anchor, added));
    added
}

//! Densification at a keyframe: new Gaussians back-projected from the keyframe's depth where
//! the map misses it (its render is too transparent there, or lies too far behind the measured
//! surface), so that each keyframe adds what it sees of the scene that the map lacks.

use super::{GaussianMap, Keyframe, MapParams, unproject, within_room};
use crate::raster::{Camera, RenderOutput};
use nalgebra::Point3;

fn median(mut v: Vec<f32>) -> f32 {
    if v.is_empty() {
        return 0.0;
    }
    let m = v.len() / 2;
    let (_, x, _) = v.select_nth_unstable_by(m, f32::total_cmp);
    *x
}

/// Adds Gaussians where the map misses the keyframe (see the module notes); returns how many.
pub fn densify(
    map: &mut GaussianMap,
    anchor: u32,
    kf: &Keyframe,
    render: Option<&RenderOutput>,
    cam: &Camera,
    p: &MapParams,
) -> usize {
    let np = kf.depth().len();
    let valid = |i: usize| kf.depth()[i].is_finite() && kf.depth()[i] > 0.0;
    let mask: Vec<bool> = match render {
        None => (0..np).map(valid).collect(),
        Some(r) => {
            let expected = |i: usize| r.depth[i] / r.alpha[i].max(1e-6);
            let errors: Vec<f32> = (0..np)
                .filter(|&i| valid(i) && r.alpha[i] >= p.densify_alpha)
                .map(|i| (expected(i) - kf.depth()[i]).abs())
                .collect();
            let thr = p
                .densify_depth_error
                .max(p.densify_depth_median * median(errors));
            (0..np)
                .map(|i| {
                    valid(i) && (r.alpha[i] < p.densify_alpha || expected(i) - kf.depth()[i] > thr)
                })
                .collect()
        }
    };
    let w = cam.width as usize;
    let stride = p.densify_stride.max(1) as usize;
    let logit = (p.new_opacity / (1.0 - p.new_opacity)).ln();
    let before = map.gaussians.len();
    let candidates: Vec<usize> = mask
        .iter()
        .enumerate()
        .filter(|&(i, m)| *m && (i % w).is_multiple_of(stride) && (i / w).is_multiple_of(stride))
        .map(|(i, _)| i)
        .collect();
    for i in within_room(candidates, p.room(before)) {
        let (u, v) = (i % w, i / w);
        let z = f64::from(kf.depth()[i]);
        let pw = kf.c2w * Point3::from(unproject(cam, u, v, z));
        let s = (z / cam.fx.min(cam.fy) * stride as f64 * f64::from(p.init_scale)).ln() as f32;
        map.gaussians.push(
            [pw.x as f32, pw.y as f32, pw.z as f32],
            [s; 3],
            [1.0, 0.0, 0.0, 0.0],
            logit,
            kf.rgb()[i],
        );
    }
    let added = map.gaussians.len() - before;
    map.anchors.extend(std::iter::repeat_n(anchor, added));
    added
}

//! Where the map's Gaussians sit relative to the measured surface: every Gaussian whose centre
//! projects into a frame's image (at the estimated pose) is compared along its own ray with the
//! frame's measured depth there, (μ_z − z) / z, z bilinear between the four nearest pixels and
//! the Gaussian left out where those four differ by more than 5 % (a depth edge) or one is
//! invalid. Positive: the centre lies behind the surface.
//!
//! Why it is reported: a map whose centres lie behind the surface shows less parallax than the
//! scene, so a tracker aligned to it overestimates lateral motion. Expected depth composites
//! each Gaussian's centre depth front to back, so on a slanted surface the nearer of two
//! overlapping blobs dominates and the render comes out in front of the surface; the depth
//! loss then pushes the centres back until the render matches. Measured on office0 seed 2,
//! 40 frames at 160×91, tracked against the first keyframe's map alone: offset +1.05 % with a
//! trajectory scale error of 3.3 %, +0.58 % and 0.8 % with half the Gaussian spacing, +1.63 %
//! and 4.8 % with that map optimised 400 steps instead of 60. (It is one mechanism of the
//! low-resolution scale error, not all of it: the final maps of whole runs, refined over every
//! keyframe, do not order their runs' scale errors this way.)

use datasets_synth::Intrinsics;
use nalgebra::Point3;
use serde::Serialize;
use splat::gaussians::Gaussians;
use splat::lie::Pose;

/// The offsets of the Gaussians seen by one frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapDepthOffset {
    /// Sequence frame compared.
    pub frame: usize,
    /// Gaussians compared.
    pub gaussians: usize,
    /// Median of (μ_z − z) / z.
    pub median: f64,
    /// Its 25th percentile.
    pub p25: f64,
    /// Its 75th percentile.
    pub p75: f64,
}

/// The offsets of `map`'s Gaussians seen from camera-to-world pose `c2w` of frame `frame`,
/// whose measured depth (metres, ≤ 0 invalid, row-major) is `depth`; None when none projects
/// onto a smooth part of it.
pub fn map_depth_offset(
    map: &Gaussians,
    c2w: &Pose,
    k: &Intrinsics,
    depth: &[f32],
    frame: usize,
) -> Option<MapDepthOffset> {
    let (w, h) = (k.width as usize, k.height as usize);
    if depth.len() != w * h || w < 2 || h < 2 {
        return None;
    }
    let w2c = c2w.inverse();
    let at = |u: usize, v: usize| f64::from(depth[v * w + u]);
    let mut offsets: Vec<f64> = Vec::new();
    for m in &map.means {
        let q = w2c * Point3::new(f64::from(m[0]), f64::from(m[1]), f64::from(m[2]));
        if q.z.is_nan() || q.z <= 0.0 {
            continue;
        }
        let (u, v) = (k.fx * q.x / q.z + k.cx, k.fy * q.y / q.z + k.cy);
        if !(u >= 0.0 && v >= 0.0 && u < (w - 1) as f64 && v < (h - 1) as f64) {
            continue;
        }
        let (u0, v0) = (u.floor() as usize, v.floor() as usize);
        let (fu, fv) = (u - u0 as f64, v - v0 as f64);
        let quad = [
            at(u0, v0),
            at(u0 + 1, v0),
            at(u0, v0 + 1),
            at(u0 + 1, v0 + 1),
        ];
        let (lo, hi) = quad
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(a, b), z| (a.min(*z), b.max(*z)));
        let mean = quad.iter().sum::<f64>() / 4.0;
        if !(lo > 0.0 && hi.is_finite()) || hi - lo > 0.05 * mean {
            continue;
        }
        let z = (quad[0] * (1.0 - fu) + quad[1] * fu) * (1.0 - fv)
            + (quad[2] * (1.0 - fu) + quad[3] * fu) * fv;
        offsets.push((q.z - z) / z);
    }
    if offsets.is_empty() {
        return None;
    }
    offsets.sort_by(f64::total_cmp);
    let pick = |p: f64| offsets[((offsets.len() - 1) as f64 * p).round() as usize];
    Some(MapDepthOffset {
        frame,
        gaussians: offsets.len(),
        median: pick(0.5),
        p25: pick(0.25),
        p75: pick(0.75),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centres_behind_a_slanted_wall_read_as_their_relative_offset() {
        // A wall slanted in x (z = 2 + 0.5 x), 40×30 pixels, fx 40; Gaussians on the rays of
        // pixel centres at 1 % behind it, and one across an edge that is left out.
        let k = Intrinsics {
            width: 40,
            height: 30,
            fx: 40.0,
            fy: 40.0,
            cx: 19.5,
            cy: 14.5,
        };
        let surface = |u: f64| 2.0 / (1.0 - 0.5 * (u - k.cx) / k.fx);
        let mut depth: Vec<f32> = (0..30)
            .flat_map(|_| (0..40).map(|u| surface(f64::from(u)) as f32))
            .collect::<Vec<_>>();
        depth[10 * 40 + 30] = 0.0;
        let mut g = Gaussians::default();
        for (u, v) in [(5.0, 5.0), (12.0, 20.0), (25.0, 8.0), (30.3, 10.4)] {
            let z = surface(u) * 1.01;
            let (x, y) = ((u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z);
            g.push(
                [x as f32, y as f32, z as f32],
                [-3.0; 3],
                [1.0, 0.0, 0.0, 0.0],
                2.0,
                [0.5; 3],
            );
        }
        let o = map_depth_offset(&g, &Pose::identity(), &k, &depth, 7).unwrap();
        assert_eq!((o.frame, o.gaussians), (7, 3));
        assert!((o.median - 0.01).abs() < 2e-4, "{o:?}");
        // Moved by a pose, the same map seen from the moved camera reads the same.
        let t = Pose::from_parts(
            nalgebra::Translation3::new(0.3, -0.2, 1.0),
            nalgebra::UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
        );
        let mut moved = g.clone();
        for m in &mut moved.means {
            let p = t * Point3::new(f64::from(m[0]), f64::from(m[1]), f64::from(m[2]));
            *m = [p.x as f32, p.y as f32, p.z as f32];
        }
        let o2 = map_depth_offset(&moved, &t, &k, &depth, 7).unwrap();
        assert_eq!(o2.gaussians, 3);
        assert!((o2.median - o.median).abs() < 1e-5);
        assert!(map_depth_offset(&g, &Pose::identity(), &k, &depth[1..], 7).is_none());
    }
}

//! The fused run's radio map in the world frame: the filter's VAs, the planes they mirror in,
//! and the VAs refined against those planes.

use super::Fusion;
use crate::align::Plane;
use crate::planes::{self, RadioVa, RefineParams, RefinedVa};
use nalgebra::Vector3;

impl Fusion<'_> {
    /// Each plane of the Gaussian map (visual frame), with the geometry of the matching plane
    /// of the keyframes' measured depth where there is one: the Gaussian means sit off grazing
    /// surfaces (office0 160×91: the far wall's Gaussian plane 7.5 cm off, doubled in its mirror
    /// image). Of the matching depth planes the outermost, seen from the first camera (inside
    /// the room): the wall rather than a rug or a painting on it.
    pub fn wall_planes(&self) -> Vec<(Plane, Option<Plane>)> {
        let depth: Vec<Plane> = self.all_depth_planes.iter().map(|d| d.plane()).collect();
        let origin = Vector3::zeros();
        self.planes
            .iter()
            .map(|p| {
                let g = p.plane();
                (g, planes::outermost_same_wall(&g, &depth, &origin))
            })
            .collect()
    }

    /// The filter's detected VAs (world frame).
    pub fn radio_vas(&self) -> Vec<RadioVa> {
        self.filter
            .as_ref()
            .map(|f| {
                f.detected()
                    .iter()
                    .map(|v| RadioVa {
                        pa: v.pa,
                        id: v.id,
                        existence: v.existence,
                        position: Vector3::from(v.position),
                        covariance: v.covariance,
                    })
                    .collect()
            })
            .unwrap_or_default()
    }

    /// The planes the VA map mirrors in (world frame): each Gaussian-map plane with its
    /// keyframe-depth geometry where there is one (see [`Self::wall_planes`]), then each plane
    /// landmark that none of those is (a wall the Gaussian map's fit missed, e.g. a floor under
    /// furniture), with its source.
    pub fn va_planes(&self) -> Vec<(Plane, crate::va_map::PlaneSource)> {
        use crate::va_map::PlaneSource;
        let Some(a) = &self.alignment else {
            return Vec::new();
        };
        let mut out: Vec<(Plane, PlaneSource)> = self
            .wall_planes()
            .iter()
            .map(|(g, d)| {
                (
                    d.unwrap_or(*g).transformed(&a.transform),
                    PlaneSource::Visual,
                )
            })
            .collect();
        for l in &self.plane_landmarks {
            let p = l.plane().transformed(&a.transform);
            let known = out
                .iter()
                .any(|(q, _)| planes::same_plane(&p, q, 5f64.to_radians(), 0.1));
            if !known {
                out.push((p, PlaneSource::Landmark));
            }
        }
        out
    }

    /// The VA map refined against the map's planes (world frame).
    pub fn refined_vas(&self) -> Vec<RefinedVa> {
        let (Some(_), Some(a)) = (&self.filter, &self.alignment) else {
            return Vec::new();
        };
        let world_planes: Vec<Plane> = self
            .wall_planes()
            .iter()
            .map(|(g, d)| d.unwrap_or(*g).transformed(&a.transform))
            .collect();
        let vas = self.radio_vas();
        planes::refine_vas(
            &vas,
            &self.pas,
            &world_planes,
            &RefineParams {
                gate: self.config.va_gate,
                inside: Some(self.start),
                ..Default::default()
            },
        )
    }
}

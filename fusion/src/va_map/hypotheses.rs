//! The VA hypotheses the walls propose: the mirror images of each PA in one wall, or in two
//! in turn (the image method).

use super::Hypothesis;
use crate::align::Plane;
use crate::planes;
use nalgebra::Vector3;

/// The mirror images of each PA in `planes` (world frame) up to `max_order`: a plane reflects a
/// source on the room's side of it (`inside` a point of the room), and of two parallel planes
/// of one wall only the outer one reflects (a rug, a painting). Images closer than `same_va`
/// are one.
pub fn mirror_hypotheses(
    pas: &[Vector3<f64>],
    planes: &[Plane],
    inside: &Vector3<f64>,
    max_order: usize,
    same_va: f64,
) -> Vec<Hypothesis> {
    let usable: Vec<bool> = planes
        .iter()
        .map(|p| planes::outer_parallel(p, planes, inside).is_none())
        .collect();
    let reflects = |p: &Plane, src: &Vector3<f64>| {
        let d = p.distance(src);
        d.abs() >= 0.05 && d * p.distance(inside) > 0.0
    };
    let mut out: Vec<Hypothesis> = Vec::new();
    let mut push = |h: Hypothesis| {
        if !out
            .iter()
            .any(|o| o.pa == h.pa && (o.position - h.position).norm() < same_va)
        {
            out.push(h);
        }
    };
    for (k, a) in pas.iter().enumerate() {
        for (i, p) in planes.iter().enumerate() {
            if !usable[i] || !reflects(p, a) || max_order < 1 {
                continue;
            }
            let m1 = p.mirror(a);
            push(Hypothesis {
                pa: k,
                position: m1,
                planes: vec![i],
                radio: None,
            });
            if max_order < 2 {
                continue;
            }
            for (j, q) in planes.iter().enumerate() {
                // The second wall reflects the first image when it lies on the room's side
                // of it (a convex room: every other wall).
                if j == i || !usable[j] || !reflects(q, &m1) {
                    continue;
                }
                push(Hypothesis {
                    pa: k,
                    position: q.mirror(&m1),
                    planes: vec![i, j],
                    radio: None,
                });
            }
        }
    }
    out
}

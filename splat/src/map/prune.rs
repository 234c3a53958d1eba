//! Pruning: removes transparent, oversized or non-finite Gaussians (and their anchors), which
//! cost render time and would spoil the optimisation.

use super::{GaussianMap, MapParams};

/// Removes transparent, huge or broken Gaussians; returns how many.
pub fn prune(map: &mut GaussianMap, p: &MapParams) -> usize {
    let g = &map.gaussians;
    let logit_min = (p.prune_opacity / (1.0 - p.prune_opacity)).ln();
    let ls_max = p.prune_max_scale.ln();
    let keep: Vec<bool> = (0..g.len())
        .map(|i| {
            let finite = g.means[i].iter().all(|v| v.is_finite())
                && g.log_scales[i].iter().all(|v| v.is_finite())
                && g.rotations[i].iter().all(|v| v.is_finite())
                && g.opacity_logits[i].is_finite();
            finite
                && g.opacity_logits[i] >= logit_min
                && g.log_scales[i].iter().all(|v| *v <= ls_max)
        })
        .collect();
    let removed = keep.iter().filter(|k| !**k).count();
    if removed > 0 {
        map.gaussians.retain(&keep);
        map.anchors = map
            .anchors
            .iter()
            .zip(&keep)
            .filter(|(_, k)| **k)
            .map(|(a, _)| *a)
            .collect();
    }
    removed
}

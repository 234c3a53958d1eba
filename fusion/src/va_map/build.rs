//! Assembling the fused VA map: the walls (visual and found in the channel), their mirror
//! images and the filter's VAs tested in the channel, the verdict on each, and the merge of the
//! filter's VAs with the accepted images.

use super::{
    Evidence, Hypothesis, MapVa, PlaneSource, VaMap, VaMapConfig, WALL_ID_BASE, WallSearch,
    mirror_hypotheses, search_walls,
};
use crate::align::Plane;
use crate::planes;
use nalgebra::Vector3;

/// Builds the fused VA map (see the module doc): `visual` the visual planes in the world
/// frame with their sources, `room` points of the room (the fused trajectory), `radio` the
/// filter's detected VAs, `test` the channel test of a list of hypotheses (e.g.
/// [`super::evidence()`] over the sequence's frames).
pub fn build<E>(
    pas: &[Vector3<f64>],
    visual: &[(Plane, PlaneSource)],
    room: &[Vector3<f64>],
    radio: &[planes::RadioVa],
    config: &VaMapConfig,
    mut test: impl FnMut(&[Hypothesis]) -> Result<Vec<Evidence>, E>,
) -> Result<VaMap, E> {
    let (all_planes, searched) = map_planes(pas, visual, room, config, &mut test)?;
    let plane_list: Vec<Plane> = all_planes.iter().map(|(p, _)| *p).collect();
    let (mut hyps, walls) = hypotheses(pas, &plane_list, room, radio, config);
    let ev = test(&hyps)?;
    let verdict = Verdict {
        hyps: &hyps,
        ev: &ev,
        walls,
        config,
    };
    let accepted = verdict.accepted(plane_list.len());
    let implied: Vec<bool> = (0..hyps.len()).map(|i| !verdict.detected(i)).collect();
    merge_radio(&mut hyps, &accepted, walls, radio, config);
    let vas = (0..hyps.len())
        .filter(|&i| accepted[i])
        .map(|i| map_va(i, &hyps[i], radio, ev[i], implied[i]))
        .collect();
    Ok(VaMap {
        vas,
        hypotheses: hyps
            .into_iter()
            .zip(ev)
            .zip(accepted)
            .map(|((h, e), a)| (h, e, a))
            .collect(),
        planes: all_planes,
        searched,
    })
}

/// The planes of the map with their sources, and the channel's wall search on every side.
type MapPlanes = (Vec<(Plane, PlaneSource)>, Vec<WallSearch>);

/// The planes of the map: the visual ones given, then the walls the channel search found
/// (with the search's outcome on every side).
fn map_planes<E>(
    pas: &[Vector3<f64>],
    visual: &[(Plane, PlaneSource)],
    room: &[Vector3<f64>],
    config: &VaMapConfig,
    test: &mut impl FnMut(&[Hypothesis]) -> Result<Vec<Evidence>, E>,
) -> Result<MapPlanes, E> {
    let mut all_planes = visual.to_vec();
    let visual_planes: Vec<Plane> = visual.iter().map(|(p, _)| *p).collect();
    let searched = if config.search {
        search_walls(pas, &visual_planes, room, config, test)?
    } else {
        Vec::new()
    };
    all_planes.extend(
        searched
            .iter()
            .filter(|w| w.wall)
            .map(|w| (w.plane, PlaneSource::Channel(w.detected))),
    );
    Ok((all_planes, searched))
}

/// The hypotheses to test: the wall images, then every filter VA; with the number of wall
/// images.
fn hypotheses(
    pas: &[Vector3<f64>],
    plane_list: &[Plane],
    room: &[Vector3<f64>],
    radio: &[planes::RadioVa],
    config: &VaMapConfig,
) -> (Vec<Hypothesis>, usize) {
    let inside = room.first().copied().unwrap_or_else(Vector3::zeros);
    let mut hyps = mirror_hypotheses(pas, plane_list, &inside, config.max_order, config.same_va);
    let walls = hyps.len();
    // Every filter VA is tested too (after the wall images, which take a path they cannot be
    // told apart from): it stays where no accepted wall image explains it.
    for (r, v) in radio.iter().enumerate() {
        hyps.push(Hypothesis {
            pa: v.pa,
            position: v.position,
            planes: Vec::new(),
            radio: Some(r),
        });
    }
    (hyps, walls)
}

/// The channel's verdict on the hypotheses: the first `walls` are wall images, the rest the
/// filter's VAs.
struct Verdict<'a> {
    hyps: &'a [Hypothesis],
    ev: &'a [Evidence],
    walls: usize,
    config: &'a VaMapConfig,
}

impl Verdict<'_> {
    /// A wall image (the geometry proposes it) is there when its path is detected, or present
    /// by the mixture estimate, in enough frames; a filter VA that no wall explains needs the
    /// detections (the mixture would count a neighbour's leaking energy for it).
    fn detected(&self, i: usize) -> bool {
        let (ev, config) = (self.ev, self.config);
        ev[i].detected >= config.min_frames
            || (i < self.walls && ev[i].present >= config.min_frames as f64)
    }

    /// A second-order image that the channel cannot test (its path never separates from an
    /// earlier hypothesis's in enough frames) follows the image method: it is there when both
    /// of its walls are (`confirmed`).
    fn implied(&self, i: usize, confirmed: &[bool]) -> bool {
        let (hyps, ev, config) = (self.hyps, self.ev, self.config);
        i < self.walls
            && hyps[i].planes.len() == 2
            && ev[i].tested >= config.min_frames
            && ev[i].resolved < config.min_frames
            && hyps[i].planes.iter().all(|&k| confirmed[k])
    }

    /// Whether an accepted wall image of the same PA lies within the merge gate of
    /// hypothesis `i`.
    fn near_accepted(&self, i: usize, accepted: &[bool]) -> bool {
        let hyps = self.hyps;
        (0..self.walls).any(|j| {
            accepted[j]
                && hyps[j].pa == hyps[i].pa
                && (hyps[j].position - hyps[i].position).norm() <= self.config.merge_gate
        })
    }

    /// Which hypotheses enter the map (`n_planes` planes mirrored in).
    fn accepted(&self, n_planes: usize) -> Vec<bool> {
        let (hyps, walls) = (self.hyps, self.walls);
        // A wall confirmed in the channel: its first-order image of some PA is detected.
        let confirmed: Vec<bool> = (0..n_planes)
            .map(|k| (0..walls).any(|i| hyps[i].planes == [k] && self.detected(i)))
            .collect();
        let mut accepted: Vec<bool> = (0..hyps.len()).map(|i| self.detected(i)).collect();
        // Implied images, unless an accepted one is the same VA (within the merge gate: the two
        // orders of one corner image, apart by the walls' angle errors).
        for i in 0..walls {
            if !accepted[i] && self.implied(i, &confirmed) {
                let same = self.near_accepted(i, &accepted);
                accepted[i] = !same;
            }
        }
        for i in walls..hyps.len() {
            let explained = self.near_accepted(i, &accepted);
            accepted[i] &= !explained;
        }
        accepted
    }
}

/// Each filter VA merges with the nearest accepted wall image within the gate.
fn merge_radio(
    hyps: &mut [Hypothesis],
    accepted: &[bool],
    walls: usize,
    radio: &[planes::RadioVa],
    config: &VaMapConfig,
) {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for i in (0..walls).filter(|&i| accepted[i]) {
        for (r, v) in radio.iter().enumerate() {
            let d = (hyps[i].position - v.position).norm();
            if v.pa == hyps[i].pa && d <= config.merge_gate {
                pairs.push((d, i, r));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (mut used_h, mut used_r) = (Vec::new(), Vec::new());
    for (_, i, r) in pairs {
        if !used_h.contains(&i) && !used_r.contains(&r) {
            hyps[i].radio = Some(r);
            used_h.push(i);
            used_r.push(r);
        }
    }
}

/// The map's VA of accepted hypothesis `i` (`implied`: accepted without detection).
fn map_va(
    i: usize,
    h: &Hypothesis,
    radio: &[planes::RadioVa],
    evidence: Evidence,
    implied: bool,
) -> MapVa {
    let rv = h.radio.map(|r| &radio[r]);
    MapVa {
        pa: h.pa,
        id: rv.map_or(WALL_ID_BASE + i as u64, |v| v.id),
        source: match (h.planes.is_empty(), rv.is_some()) {
            (true, _) => "radio",
            (false, true) => "walls+radio",
            (false, false) => "walls",
        },
        existence: rv.map(|v| v.existence),
        radio_position: rv.map(|v| v.position.into()),
        radio_covariance: rv.map(|v| v.covariance),
        position: h.position.into(),
        order: (!h.planes.is_empty()).then_some(h.planes.len()),
        planes: h.planes.clone(),
        correction: rv.map(|v| (v.position - h.position).norm()),
        evidence,
        implied,
    }
}

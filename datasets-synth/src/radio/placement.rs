//! Where base stations may stand: the clearance check of a given position against the room and
//! its furniture, and the default position near a room corner.

use super::RadioError;
use crate::scene::Scene;
use glam::DVec3;

/// Smallest distance from a base station to any wall, floor, ceiling or object, metres.
pub const MIN_BS_CLEARANCE: f64 = 0.3;
/// Default base station: distance from each of the two walls of its corner, metres (the first
/// try; see [`default_base_station`]).
pub const DEFAULT_BS_INSET: f64 = 0.5;
/// Default base station height as a fraction of the room height.
pub const DEFAULT_BS_HEIGHT_FRACTION: f64 = 0.8;

fn fmt_point(p: DVec3) -> String {
    format!("({:.3}, {:.3}, {:.3})", p.x, p.y, p.z)
}

/// Checks that a base station position is usable in `scene`: inside the room, not inside an
/// object, and at least [`MIN_BS_CLEARANCE`] from every wall, the floor, the ceiling and every
/// object. The error message names the position and the offending surface or object.
pub fn check_base_station(scene: &Scene, position: [f64; 3]) -> Result<(), String> {
    let p = DVec3::from(position);
    let e = scene.extent();
    let at = fmt_point(p);
    if !position.iter().all(|v| v.is_finite()) {
        return Err(format!("position {position:?} must be finite"));
    }
    if p.cmplt(DVec3::ZERO).any() || p.cmpgt(e).any() {
        return Err(format!(
            "{at} is outside the room [0, {}] x [0, {}] x [0, {}] m",
            e.x, e.y, e.z
        ));
    }
    if let Some(o) = scene
        .objects
        .iter()
        .find(|o| o.shape.signed_distance(p) < 0.0)
    {
        return Err(format!("{at} is inside object {}", o.name));
    }
    for s in &scene.surfaces {
        let d = DVec3::from(s.normal).dot(p) - s.offset;
        if d < MIN_BS_CLEARANCE {
            return Err(format!(
                "{at} is {d:.3} m from the {}; at least {MIN_BS_CLEARANCE} m is needed",
                s.name
            ));
        }
    }
    for o in &scene.objects {
        let d = o.shape.signed_distance(p);
        if d < MIN_BS_CLEARANCE {
            return Err(format!(
                "{at} is {d:.3} m from object {}; at least {MIN_BS_CLEARANCE} m is needed",
                o.name
            ));
        }
    }
    Ok(())
}

/// The default base station position of a scene. Rule: height `0.8 H`; horizontally
/// [`DEFAULT_BS_INSET`] = 0.5 m from the two walls of a corner, corners tried in the order
/// (x0, y0), (x1, y0), (x1, y1), (x0, y1); the first position that passes
/// [`check_base_station`] wins. If none does, the inset grows by 0.25 m steps (up to 2 m, and
/// never past the room's middle) and the corners are tried again.
pub fn default_base_station(scene: &Scene) -> Result<[f64; 3], RadioError> {
    let e = scene.extent();
    let z = DEFAULT_BS_HEIGHT_FRACTION * e.z;
    let mut last = String::from("the room is too small");
    for step in 0..7 {
        let inset = DEFAULT_BS_INSET + 0.25 * f64::from(step);
        if 2.0 * inset > e.x.min(e.y) {
            break;
        }
        for (cx, cy) in [(false, false), (true, false), (true, true), (false, true)] {
            let x = if cx { e.x - inset } else { inset };
            let y = if cy { e.y - inset } else { inset };
            match check_base_station(scene, [x, y, z]) {
                Ok(()) => return Ok([x, y, z]),
                Err(m) => last = m,
            }
        }
    }
    Err(RadioError::Scene {
        scene: scene.name.clone(),
        message: format!("no default base station position near a corner ({last})"),
    })
}

//! The channel's wall search: walls the camera never saw, found along the building axes by a
//! matched filter over a plane's offset scored by its first-order images.

use super::{Evidence, Hypothesis, VaMapConfig};
use crate::align::Plane;
use crate::planes;
use nalgebra::Vector3;

/// Within this angle of a building axis, a VA's plane is a wall.
const AXIS_DEG: f64 = 3.0;

/// The building axes of `planes`: each plane's normal, and the cross product of each
/// non-parallel pair.
fn axes(planes: &[Plane]) -> Vec<Vector3<f64>> {
    let mut out: Vec<Vector3<f64>> = Vec::new();
    let mut add = |v: Vector3<f64>| {
        if v.norm() > 1e-6 {
            let v = v.normalize();
            if !out
                .iter()
                .any(|o| o.dot(&v).abs() > (1.0f64).to_radians().cos())
            {
                out.push(v);
            }
        }
    };
    for (i, p) in planes.iter().enumerate() {
        add(p.normal);
        for q in &planes[i + 1..] {
            if p.angle_to(q) > 30f64.to_radians() {
                add(p.normal.cross(&q.normal));
            }
        }
    }
    out
}

/// The outcome of [`search_walls`] on one side of the room.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallSearch {
    /// The best plane found (normal into the room).
    pub plane: Plane,
    /// Its score: the sum over PAs of the mean statistic of the first-order images.
    pub mean_statistic: f64,
    /// Frames (summed over PAs) in which those images were detected.
    pub detected: usize,
    /// Whether it is taken as a wall.
    pub wall: bool,
}

/// Searches the channel for the walls of the room along its building axes: for each axis
/// direction `d` (both ways), planes `d · x = s` for `s` from 5 cm beyond the furthest room
/// point to [`VaMapConfig::search_range`] further, every 4 cm, then every 1 cm around the
/// best; each is scored by the mean statistic of the first-order images of the PAs in it over
/// the frames (`test`), a matched filter whose peak is the wall (a double bounce between two
/// parallel walls is the image of a plane further out and is weaker). The peak is a wall when
/// those images are detected in at least `min_frames` frames there and no plane of `planes`
/// is within 3° and 5 cm of it (that plane is the wall). A plane of `planes` that is no wall
/// (a table top) does not hide the wall behind it.
pub fn search_walls<E>(
    pas: &[Vector3<f64>],
    planes: &[Plane],
    room: &[Vector3<f64>],
    config: &VaMapConfig,
    test: &mut impl FnMut(&[Hypothesis]) -> Result<Vec<Evidence>, E>,
) -> Result<Vec<WallSearch>, E> {
    let mut out = Vec::new();
    for x in axes(planes) {
        for d in [x, -x] {
            let far = furthest(room, d) + 0.05;
            let plane = |s: f64| Plane {
                normal: -d,
                offset: -s,
            };
            let mut score =
                |s: f64| wall_score(pas, d, s, test).map(|w| (w.mean_statistic, w.detected));
            let coarse: Vec<f64> = (0..)
                .map(|i| far + 0.04 * i as f64)
                .take_while(|s| *s <= far + config.search_range)
                .collect();
            let scores: Vec<(f64, usize)> =
                coarse.iter().map(|&s| score(s)).collect::<Result<_, E>>()?;
            let Some(i) = (0..scores.len()).max_by(|&i, &j| scores[i].0.total_cmp(&scores[j].0))
            else {
                continue;
            };
            let (mut s_best, mut best) = (coarse[i], scores[i]);
            for k in -3..=3 {
                let s = coarse[i] + 0.01 * f64::from(k);
                if k != 0 && s >= far {
                    let c = score(s)?;
                    if c.0 > best.0 {
                        (s_best, best) = (s, c);
                    }
                }
            }
            let p = plane(s_best);
            let known = planes
                .iter()
                .any(|q| planes::same_plane(&p, q, AXIS_DEG.to_radians(), 0.05));
            out.push(WallSearch {
                plane: p,
                mean_statistic: best.0,
                detected: best.1,
                wall: best.1 >= config.min_frames && !known,
            });
        }
    }
    Ok(out)
}

/// How the first-order images of the PAs in one plane fare in the channel, summed over PAs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct WallScore {
    /// The sum of their mean statistics over the frames (the matched filter of
    /// [`search_walls`]).
    pub(super) mean_statistic: f64,
    /// The sum over the PAs in front of the plane of `ln(1 + mean statistic)` (their number
    /// times the log of the geometric mean of their evidence), so that a plane must explain
    /// every PA's image rather than set one of them on a strong path.
    pub(super) log_mean: f64,
    /// Frames (summed over PAs) in which they were detected.
    pub(super) detected: usize,
}

/// The first-order images of the PAs in the plane `d · x = s` (normal `−d` into the room)
/// tested in the channel (`test`).
pub(super) fn wall_score<E>(
    pas: &[Vector3<f64>],
    d: Vector3<f64>,
    s: f64,
    test: &mut impl FnMut(&[Hypothesis]) -> Result<Vec<Evidence>, E>,
) -> Result<WallScore, E> {
    let p = Plane {
        normal: -d,
        offset: -s,
    };
    let hyps: Vec<Hypothesis> = pas
        .iter()
        .enumerate()
        .filter(|(_, a)| p.distance(a) > 0.05)
        .map(|(k, a)| Hypothesis {
            pa: k,
            position: p.mirror(a),
            planes: Vec::new(),
            radio: None,
        })
        .collect();
    let ev = test(&hyps)?;
    Ok(WallScore {
        mean_statistic: ev.iter().map(|e| e.mean_statistic).sum(),
        log_mean: ev.iter().map(|e| e.mean_statistic.max(0.0).ln_1p()).sum(),
        detected: ev.iter().map(|e| e.detected).sum(),
    })
}

/// The furthest extent of the room points along `d` (`max d · p`; −∞ without points).
pub(super) fn furthest(room: &[Vector3<f64>], d: Vector3<f64>) -> f64 {
    room.iter()
        .map(|p| d.dot(p))
        .fold(f64::NEG_INFINITY, f64::max)
}

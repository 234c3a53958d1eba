//! Walls from the radio filter's own VAs, for a VA map without a camera (`mipslam radio`).
//!
//! A first-order VA is the mirror image of its PA in a wall, so the wall is the perpendicular
//! bisector of the two, with its normal towards the PA (into the room). The filter's VAs
//! propose such planes; most of them are not walls (second-order images, a ghost between
//! merged paths). What picks the walls out:
//! - **The building axes.** The walls of a room are parallel or perpendicular to one another
//!   (a Manhattan room, the assumption [`super::search_walls`] makes for the fused map). The
//!   axis most proposals are parallel or perpendicular to (within [`AXIS_DEG`]) is the first;
//!   the best supported proposal perpendicular to it the second; their cross product the
//!   third. The first two start as the means of the proposals along them (the second made
//!   orthogonal to the first); the three are then fitted as
//!   one rotation to the walls chosen below ([`fit_axes`]: a far VA merged with its
//!   neighbours tilts its wall by up to a degree). A corner's second-order image (a diagonal
//!   bisector) and a ghost of a path merged with its neighbour (a bisector tilted by the
//!   merge) lie off the axes.
//! - **The innermost plane per side.** A double bounce between two parallel walls is the
//!   image in a plane further out; the wall is the proposal nearest the room on each side,
//!   with every point of the room (the trajectory) inside it.
//! - **The channel.** The side's offset is then scanned from [`SCAN_IN`] inside the proposal
//!   to [`SCAN`] beyond it, every 2 cm, then 1 cm either side of the best and the vertex of
//!   the parabola through the three, scored by the PAs' first-order images in the plane: the
//!   sum over the PAs in front of the plane of `ln(1 + mean statistic over the frames)`
//!   (their number times the log of the geometric mean of their evidence). A far VA merged with its neighbours is biased by decimetres, the
//!   wall's first-order path in every frame is not. With several PAs a plane off the wall can
//!   set one PA's image on another strong path; the plain sum of the mean statistics then
//!   outscores the wall that explains them all (room0 with two base stations: the far wall
//!   11 cm inside), the geometric mean does not (the medians, the detections and a count of
//!   the PAs explained each misplaced a wall by 2–30 cm on some runs of room0, room1 and
//!   office0 with one, two and four base stations where this did not).
//! - **A wall whose VA merged off the axes.** A first-order VA merged with a neighbour tilts
//!   its bisector by up to tens of degrees (office0 seed 5: 0.44 m off in height, 24°), and
//!   the side's innermost proposal on the axes is then a double bounce's bisector, a room's
//!   width out. The innermost proposal within [`TURNED_DEG`] of the side, turned onto the axis
//!   about its midpoint (the midpoint is off by half the merge, along the wall), is scanned
//!   too when it lies [`TURNED_GAP`] further in, and the channel keeps the better scan of
//!   those that are walls (detected in `min_frames`).
//! - **A side without its first-order VA.** Where the filter holds no VA of a wall at all
//!   (its first-order path blocked in every frame), the side's innermost proposal is a double
//!   bounce's bisector, metres out. The channel then confirms that plane's one image, the
//!   double bounce, which is a true VA at the right place; but the plane is no wall (room1
//!   seeds 4 and 5, y0).
//!
//! A side is a wall when its first-order images are detected in at least `min_frames` frames
//! (summed over PAs) at the best offset.

use super::{Evidence, Hypothesis, PlaneSource, VaMapConfig, walls};
use crate::align::Plane;
use crate::planes::RadioVa;
use nalgebra::Vector3;

/// Within this angle (degrees) a proposal is along an axis, or perpendicular to one.
pub const AXIS_DEG: f64 = 3.0;
/// How far beyond the proposal the channel scan looks, metres.
pub const SCAN: f64 = 0.3;
/// How far inside the proposal (towards the room) the channel scan looks, metres: a merged
/// VA's bias moves its bisector by half the VA's error (up to 0.1 m on room0, room1 and
/// office0). Further in, a plane between a PA and its wall puts the PA's image beside its
/// line of sight, whose residual (the filter's position is a centimetre off, the line of
/// sight tens of dB above the noise) such an image collects in every frame: scanned from the
/// room out, the y0 wall of room0 seed 2 landed 28 cm inside.
pub const SCAN_IN: f64 = 0.15;
/// Least distance (metres) of every room point inside a wall.
const INSIDE: f64 = 0.05;
/// Within this angle (degrees) of a side's direction, a proposal off the axes is a candidate
/// for that side's wall, turned onto the axis about its midpoint: a first-order VA merged
/// with a neighbour 0.44 m off in height, 1 m from its PA, tilts its bisector by 24°
/// (office0 seed 5, x0). A corner's image may fall within it (its bisector's angle is that
/// of the two wall distances), but its bisector runs through the corner's edge, so turned
/// about its midpoint it lands on the wall's own offset and never opens [`TURNED_GAP`].
const TURNED_DEG: f64 = 30.0;
/// A turned candidate is scanned beside the side's innermost proposal on the axes when it lies
/// at least this much further in (metres): the proposal on the axes is then a double
/// bounce's bisector, a room's width out. A side without a proposal on the axes stays open.
const TURNED_GAP: f64 = 2.0;

/// A wall proposed by a filter VA.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Proposal {
    /// The bisector of the PA and the VA, normal towards the PA.
    pub plane: Plane,
    /// The midpoint of the PA and the VA (on the plane).
    pub midpoint: Vector3<f64>,
    /// The filter id of the VA.
    pub va: u64,
}

/// The bisector plane of each filter VA and its PA (normal towards the PA); VAs that coincide
/// with their PA propose nothing.
pub fn proposals(pas: &[Vector3<f64>], vas: &[RadioVa]) -> Vec<Proposal> {
    vas.iter()
        .filter_map(|v| {
            let a = pas.get(v.pa)?;
            let d = a - v.position;
            let midpoint = 0.5 * (a + v.position);
            (d.norm() > 2.0 * INSIDE).then(|| Proposal {
                plane: Plane::through(midpoint, d),
                midpoint,
                va: v.id,
            })
        })
        .collect()
}

/// The building axes of the proposals (see the module doc): up to three orthonormal
/// directions, the best supported first; empty without proposals.
pub fn building_axes(proposals: &[Proposal]) -> Vec<Vector3<f64>> {
    let tol = AXIS_DEG.to_radians();
    let normals: Vec<Vector3<f64>> = proposals.iter().map(|p| p.plane.normal).collect();
    let along = |a: &Vector3<f64>, n: &Vector3<f64>| a.dot(n).abs() >= tol.cos();
    let across = |a: &Vector3<f64>, n: &Vector3<f64>| a.dot(n).abs() <= tol.sin();
    let support = |a: &Vector3<f64>| {
        normals
            .iter()
            .filter(|n| along(a, n) || across(a, n))
            .count()
    };
    // The mean of the normals along `a`, each turned to agree with it.
    let mean_along = |a: &Vector3<f64>| {
        let s: Vector3<f64> = normals
            .iter()
            .filter(|n| along(a, n))
            .map(|n| n * a.dot(n).signum())
            .sum();
        s.normalize()
    };
    let Some(first) = normals.iter().max_by_key(|n| support(n)) else {
        return Vec::new();
    };
    let x = mean_along(first);
    let Some(second) = normals
        .iter()
        .filter(|n| across(&x, n))
        .max_by_key(|n| support(n))
    else {
        return vec![x];
    };
    let y = mean_along(second);
    let y = (y - x * x.dot(&y)).normalize();
    vec![x, y, x.cross(&y)]
}

/// The walls of the room from the filter's VAs (see the module doc), with the frames their
/// first-order images were detected in: `room` points of the room (the trajectory), `test`
/// the channel test of a list of hypotheses. Sides without a proposal stay open.
pub fn walls_from_filter<E>(
    pas: &[Vector3<f64>],
    vas: &[RadioVa],
    room: &[Vector3<f64>],
    config: &VaMapConfig,
    test: &mut impl FnMut(&[Hypothesis]) -> Result<Vec<Evidence>, E>,
) -> Result<Vec<(Plane, PlaneSource)>, E> {
    let props = proposals(pas, vas);
    let axes = building_axes(&props);
    let sides = innermost(&props, &axes, room);
    let axes = fit_axes(&axes, &sides);
    let mut out = Vec::new();
    // Between two starts: a wall (detected in `min_frames`) over none, then the better score.
    let rank = |detected: usize, score: f64| (detected >= config.min_frames, score);
    for side in &sides {
        let d = side.sign * axes[side.axis];
        let far = walls::furthest(room, d);
        // Each start is a proposal turned onto the fitted axis about the midpoint of its PA
        // and VA.
        let mut best: Option<(f64, usize, f64)> = None;
        for point in scan_starts(&props, side.point, d, far) {
            let (s, detected, score) = scan_offset(pas, d, d.dot(&point), far + INSIDE, test)?;
            if best.is_none_or(|b| rank(detected, score) > rank(b.1, b.2)) {
                best = Some((s, detected, score));
            }
        }
        let Some((s, detected, _)) = best else {
            continue;
        };
        if detected >= config.min_frames {
            out.push((
                Plane {
                    normal: -d,
                    offset: -s,
                },
                PlaneSource::Filter(detected),
            ));
        }
    }
    Ok(out)
}

/// The innermost proposal on one side of the room.
#[derive(Debug, Clone, Copy)]
struct Side {
    /// Index of the axis.
    axis: usize,
    /// +1 or −1: the side lies along `sign · axis` from the room.
    sign: f64,
    /// Its proposal's normal turned to agree with the axis.
    on_axis: Vector3<f64>,
    /// A point of its plane (the midpoint of the PA and the VA).
    point: Vector3<f64>,
}

/// The innermost proposal on each side of the room along `axes`: its normal within
/// [`AXIS_DEG`] of the side's direction `d` (pointing back into the room), every room point
/// at least [`INSIDE`] inside it (both as it is and turned onto `d` about its midpoint), and
/// the smallest offset `d · midpoint` of those.
fn innermost(props: &[Proposal], axes: &[Vector3<f64>], room: &[Vector3<f64>]) -> Vec<Side> {
    let tol = AXIS_DEG.to_radians();
    let mut out = Vec::new();
    for (k, axis) in axes.iter().enumerate() {
        for sign in [1.0, -1.0] {
            let d = sign * axis;
            let far = walls::furthest(room, d);
            // Offsets along `d` through the proposal's midpoint (as the scan takes them): a
            // proposal's own offset is measured along its normal, up to 3° off `d`.
            let best = props
                .iter()
                .filter(|p| (-p.plane.normal).dot(&d) >= tol.cos())
                .map(|p| (d.dot(&p.midpoint), p))
                .filter(|(s, p)| {
                    *s >= far + INSIDE && room.iter().all(|r| p.plane.distance(r) >= INSIDE)
                })
                .min_by(|a, b| a.0.total_cmp(&b.0));
            if let Some((_, p)) = best {
                out.push(Side {
                    axis: k,
                    sign,
                    on_axis: -sign * p.plane.normal,
                    point: p.midpoint,
                });
            }
        }
    }
    out
}

/// The points a side's wall scans start from, the side lying along `d` from the room (whose
/// furthest point along it is `far`): its innermost proposal on the axes (`on_axes`, from
/// [`innermost`]), and the innermost proposal within [`TURNED_DEG`] of `d`, turned onto it
/// about its midpoint, where that lies [`TURNED_GAP`] further in (see [`TURNED_DEG`]).
fn scan_starts(
    props: &[Proposal],
    on_axes: Vector3<f64>,
    d: Vector3<f64>,
    far: f64,
) -> Vec<Vector3<f64>> {
    let tol = TURNED_DEG.to_radians();
    let turned = props
        .iter()
        .filter(|p| (-p.plane.normal).dot(&d) >= tol.cos())
        .map(|p| (d.dot(&p.midpoint), p.midpoint))
        .filter(|(s, _)| *s >= far + INSIDE)
        .min_by(|a, b| a.0.total_cmp(&b.0));
    let mut starts = vec![on_axes];
    if let Some((s, point)) = turned
        && d.dot(&on_axes) - s >= TURNED_GAP
    {
        starts.push(point);
    }
    starts
}

/// Angular scale (degrees) of the robust weights in [`fit_axes`].
const AXIS_SCALE_DEG: f64 = 0.2;

/// The three axes as one rotation fitted to the walls' normals (Wahba's problem by SVD,
/// iteratively reweighted with Cauchy weights of scale [`AXIS_SCALE_DEG`]): a far VA merged
/// with its neighbours tilts its wall by up to a degree, the near walls' VAs hold theirs to
/// a tenth of that. Fewer than three axes, or fewer than two walls on different axes, are
/// returned as they are.
fn fit_axes(axes: &[Vector3<f64>], sides: &[Side]) -> Vec<Vector3<f64>> {
    let distinct = sides.iter().any(|s| s.axis != sides[0].axis);
    if axes.len() < 3 || !distinct {
        return axes.to_vec();
    }
    let mut r = nalgebra::Matrix3::from_columns(&[axes[0], axes[1], axes[2]]);
    let scale = AXIS_SCALE_DEG.to_radians();
    for _ in 0..20 {
        let mut b = nalgebra::Matrix3::zeros();
        for s in sides {
            let e = Vector3::ith(s.axis, 1.0);
            let n = s.on_axis;
            let angle = (r * e).angle(&n);
            let w = 1.0 / (1.0 + (angle / scale).powi(2));
            b += w * n * e.transpose();
        }
        let svd = b.svd(true, true);
        let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
            break;
        };
        let flip = (u * v_t).determinant().signum();
        let next = u * nalgebra::Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, flip)) * v_t;
        let done = (next - r).norm() < 1e-12;
        r = next;
        if done {
            break;
        }
    }
    (0..3).map(|k| r.column(k).into_owned()).collect()
}

/// The offset `s` of the plane `d · x = s` from [`SCAN_IN`] inside the proposal's `s0` (but
/// not below `least`, just outside the room) to [`SCAN`] beyond it, every [`COARSE_STEP`],
/// then 1 cm either side of the best and the vertex of the parabola through the three, where
/// its first-order images score best ([`walls::WallScore::log_mean`]), with their detections
/// and the score there.
fn scan_offset<E>(
    pas: &[Vector3<f64>],
    d: Vector3<f64>,
    s0: f64,
    least: f64,
    test: &mut impl FnMut(&[Hypothesis]) -> Result<Vec<Evidence>, E>,
) -> Result<(f64, usize, f64), E> {
    let mut score = |s: f64| walls::wall_score(pas, d, s, test);
    let (lo, hi) = (least.max(s0 - SCAN_IN), s0.max(least) + SCAN);
    let coarse = ((hi - lo) / COARSE_STEP).floor() as i32;
    let mut best: Option<(f64, walls::WallScore)> = None;
    for k in 0..=coarse {
        let s = lo + COARSE_STEP * f64::from(k);
        let w = score(s)?;
        if best.is_none_or(|b| w.log_mean > b.1.log_mean) {
            best = Some((s, w));
        }
    }
    let Some((s_c, w_c)) = best else {
        return Ok((s0, 0, f64::NEG_INFINITY));
    };
    let (below, above) = (score(s_c - 0.01)?, score(s_c + 0.01)?);
    let mut best = (s_c, w_c);
    for (s, w) in [(s_c - 0.01, below), (s_c + 0.01, above)] {
        if s >= least && w.log_mean > best.1.log_mean {
            best = (s, w);
        }
    }
    // The vertex of the parabola through the three, where they bracket a maximum.
    let (f0, f1, f2) = (below.log_mean, w_c.log_mean, above.log_mean);
    let curvature = f0 - 2.0 * f1 + f2;
    if best.0 == s_c && curvature < 0.0 {
        let s = s_c + 0.005 * (f0 - f2) / curvature;
        if s >= least {
            let w = score(s)?;
            if w.log_mean > best.1.log_mean {
                best = (s, w);
            }
        }
    }
    Ok((best.0, best.1.detected, best.1.log_mean))
}

/// Step of the coarse scan of [`scan_offset`], metres: a wall's peak in the score is 3–5 cm
/// wide (room0 with two base stations: the x0 wall's score falls by half 4 cm off).
const COARSE_STEP: f64 = 0.02;

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    /// A 6 × 4 × 2.5 m box turned by `yaw` about z (walls x0, x1, y0, y1, floor, ceiling;
    /// normals into the room) and the rotation.
    fn turned_box(yaw: f64) -> (Vec<Plane>, Rotation3<f64>) {
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
        let p = |n: [f64; 3], d: f64| Plane {
            normal: r * Vector3::from(n),
            offset: d,
        };
        (
            vec![
                p([1.0, 0.0, 0.0], 0.0),
                p([-1.0, 0.0, 0.0], -6.0),
                p([0.0, 1.0, 0.0], 0.0),
                p([0.0, -1.0, 0.0], -4.0),
                p([0.0, 0.0, 1.0], 0.0),
                p([0.0, 0.0, -1.0], -2.5),
            ],
            r,
        )
    }

    fn va(pa: usize, id: u64, x: Vector3<f64>) -> RadioVa {
        RadioVa {
            pa,
            id,
            existence: 0.99,
            position: x,
            covariance: [0.0; 9],
        }
    }

    /// The filter's VAs of a PA in the box: the six first-order images (the far x1 image
    /// `far_error` off, sideways), a corner image, the floor-then-ceiling double bounce and a
    /// ghost between merged paths.
    fn filter_vas(
        walls: &[Plane],
        pa: Vector3<f64>,
        r: &Rotation3<f64>,
        far_error: f64,
    ) -> Vec<RadioVa> {
        let mut out: Vec<RadioVa> = walls
            .iter()
            .enumerate()
            .map(|(k, w)| va(0, k as u64, w.mirror(&pa)))
            .collect();
        out[1].position += r * Vector3::new(0.0, far_error, 0.0);
        out.push(va(0, 10, walls[2].mirror(&walls[0].mirror(&pa))));
        out.push(va(0, 11, walls[5].mirror(&walls[4].mirror(&pa))));
        out.push(va(0, 12, pa + r * Vector3::new(-0.7, -0.4, -4.3)));
        out
    }

    fn close_to_axis(a: &Vector3<f64>, b: &Vector3<f64>, deg: f64) -> bool {
        a.dot(b).abs() >= deg.to_radians().cos()
    }

    #[test]
    fn the_building_axes_come_from_the_walls_not_the_corner_images_or_the_ghost() {
        let yaw = 20f64.to_radians();
        let (walls, r) = turned_box(yaw);
        let pa = r * Vector3::new(0.5, 0.5, 2.0);
        let vas = filter_vas(&walls, pa, &r, 0.0);
        let axes = building_axes(&proposals(&[pa], &vas));
        assert_eq!(axes.len(), 3);
        for e in [Vector3::x(), Vector3::y(), Vector3::z()] {
            let truth = r * e;
            assert!(
                axes.iter().any(|a| close_to_axis(a, &truth, 1e-4)),
                "{truth:?} not among {axes:?}"
            );
        }
    }

    #[test]
    fn a_far_wall_tilted_by_its_merged_va_does_not_tilt_the_axes() {
        let (walls, r) = turned_box(0.3);
        let pa = r * Vector3::new(0.5, 0.5, 2.0);
        // The far image (11.5 m from the PA) 0.2 m sideways: its bisector is 1° off.
        let mut vas = filter_vas(&walls, pa, &r, 0.2);
        // Two corner images across y and z (their bisectors are perpendicular to x), so that
        // x is the best supported axis and the first guess averages the two x walls.
        vas.push(va(0, 13, walls[4].mirror(&walls[2].mirror(&pa))));
        vas.push(va(0, 14, walls[5].mirror(&walls[2].mirror(&pa))));
        let props = proposals(&[pa], &vas);
        let room = [
            r * Vector3::new(2.0, 2.0, 1.2),
            r * Vector3::new(4.0, 1.0, 1.5),
        ];
        let axes0 = building_axes(&props);
        let sides = innermost(&props, &axes0, &room);
        assert_eq!(sides.len(), 6, "one wall per side");
        let axes = fit_axes(&axes0, &sides);
        for e in [Vector3::x(), Vector3::y(), Vector3::z()] {
            let truth = r * e;
            let a = axes.iter().find(|a| close_to_axis(a, &truth, 1.0)).unwrap();
            let err = a.dot(&truth).abs().min(1.0).acos().to_degrees();
            assert!(err < 0.02, "axis {truth:?} off by {err}°");
        }
        // The premise: the far wall's own proposal is tilted by about 1°.
        let x = r * Vector3::x();
        let far = sides
            .iter()
            .find(|s| close_to_axis(&s.on_axis, &x, 3.0) && s.sign * s.on_axis.dot(&x) > 0.0)
            .expect("the far wall's side");
        let tilt = far.on_axis.dot(&x).abs().min(1.0).acos().to_degrees();
        assert!(tilt > 0.9, "far wall proposal tilted by {tilt}°");
        // The first guess (the mean of the normals along the axis) is tilted by it; the
        // robust fit is what removes the tilt.
        let a0 = axes0.iter().find(|a| close_to_axis(a, &x, 3.0)).unwrap();
        let tilt0 = a0.dot(&x).abs().min(1.0).acos().to_degrees();
        assert!(tilt0 > 0.3, "first guess tilted by {tilt0}°");
    }

    /// A fake channel: a hypothesis of PA `k` is detected in every frame where it lies within
    /// 1 cm of one of `paths[k]`, with a statistic that falls off over 3 cm.
    fn fake_channel(
        paths: Vec<Vec<(Vector3<f64>, f64)>>,
    ) -> impl FnMut(&[Hypothesis]) -> Result<Vec<Evidence>, ()> {
        move |h: &[Hypothesis]| {
            Ok(h.iter()
                .map(|h| {
                    let (stat, near) = paths[h.pa]
                        .iter()
                        .map(|(x, s)| {
                            let e = (h.position - x).norm();
                            (s * (-(e / 0.03).powi(2)).exp(), e < 0.01)
                        })
                        .fold((0.0, false), |a, b| (a.0 + b.0, a.1 || b.1));
                    Evidence {
                        tested: 100,
                        resolved: 100,
                        detected: if near { 100 } else { 0 },
                        median_statistic: stat,
                        mean_statistic: stat + 1.0,
                        present: 0.0,
                        snr: 0.0,
                    }
                })
                .collect())
        }
    }

    #[test]
    fn the_channel_moves_each_wall_to_its_first_order_paths() {
        let (walls, r) = turned_box(0.0);
        let pa = r * Vector3::new(0.5, 0.5, 2.0);
        // The far image 0.25 m too far out, 0.05 m sideways: its wall is 12.5 cm out.
        let mut vas = filter_vas(&walls, pa, &r, 0.05);
        vas[1].position.x += 0.25;
        // The channel has every first-order path except the ceiling's (blocked).
        let paths: Vec<(Vector3<f64>, f64)> = walls
            .iter()
            .take(5)
            .map(|w| (w.mirror(&pa), 50.0))
            .collect();
        let room = [Vector3::new(2.0, 2.0, 1.2), Vector3::new(4.0, 1.0, 1.5)];
        let config = VaMapConfig::default();
        let found =
            walls_from_filter(&[pa], &vas, &room, &config, &mut fake_channel(vec![paths])).unwrap();
        assert_eq!(found.len(), 5, "the ceiling is no wall: {found:?}");
        for (w, source) in &found {
            let truth = walls
                .iter()
                .find(|t| t.normal.dot(&w.normal) > 0.999)
                .expect("a wall of the box");
            assert!(
                (w.offset - truth.offset).abs() <= 0.006,
                "{w:?} against {truth:?}"
            );
            assert!(matches!(source, PlaneSource::Filter(100)), "{source:?}");
        }
    }

    #[test]
    fn a_wall_whose_va_merged_off_the_axes_is_found_rather_than_its_double_bounce() {
        let (walls, r) = turned_box(0.0);
        let pa = r * Vector3::new(0.5, 0.5, 2.0);
        let mut vas = filter_vas(&walls, pa, &r, 0.0);
        // The x0 image merged with a neighbour 0.44 m up: its bisector tilts by 24°. The
        // filter also holds the x1-then-x0 double bounce, whose bisector (x = −5.5) is the
        // innermost proposal on the axes on that side.
        vas[0].position.z += 0.44;
        let double = walls[0].mirror(&walls[1].mirror(&pa));
        vas.push(va(0, 13, double));
        let mut paths: Vec<(Vector3<f64>, f64)> =
            walls.iter().map(|w| (w.mirror(&pa), 50.0)).collect();
        paths.push((double, 10.0));
        let room = [Vector3::new(2.0, 2.0, 1.2), Vector3::new(4.0, 1.0, 1.5)];
        let found = walls_from_filter(
            &[pa],
            &vas,
            &room,
            &VaMapConfig::default(),
            &mut fake_channel(vec![paths]),
        )
        .unwrap();
        let x0 = found
            .iter()
            .find(|(w, _)| w.normal.x > 0.999)
            .expect("the x0 wall");
        assert!(x0.0.offset.abs() <= 0.006, "{x0:?}");
        assert_eq!(found.len(), 6, "{found:?}");
    }

    #[test]
    fn with_two_pas_the_wall_explains_both_rather_than_one_strong_path() {
        let (walls, _) = turned_box(0.0);
        let pas = [Vector3::new(0.5, 0.5, 2.0), Vector3::new(5.5, 3.5, 2.0)];
        let vas: Vec<RadioVa> = walls
            .iter()
            .enumerate()
            .map(|(k, w)| va(0, k as u64, w.mirror(&pas[0])))
            .collect();
        // Both first-order paths of every wall, weak; plus a path five times as strong that
        // the second PA's image in the far wall (x1, x = 6) meets when that wall is put at
        // x = 5.9 (the sum of the statistics would pick that).
        let mut paths: Vec<Vec<(Vector3<f64>, f64)>> = pas
            .iter()
            .map(|a| walls.iter().map(|w| (w.mirror(a), 20.0)).collect())
            .collect();
        let strong = Plane {
            normal: -Vector3::x(),
            offset: -5.9,
        };
        paths[1].push((strong.mirror(&pas[1]), 100.0));
        let room = [Vector3::new(2.0, 2.0, 1.2), Vector3::new(4.0, 1.0, 1.5)];
        let found = walls_from_filter(
            &pas,
            &vas,
            &room,
            &VaMapConfig::default(),
            &mut fake_channel(paths),
        )
        .unwrap();
        let far = found
            .iter()
            .find(|(w, _)| w.normal.x < -0.999)
            .expect("the far wall");
        assert!((far.0.offset + 6.0).abs() <= 0.006, "{far:?}");
    }
}

//! Re-estimating the alignment T_world←visual from everything seen so far: the start, the
//! base stations located from line-of-sight paths, the radio positions, up, the walls and the
//! VA ↔ plane pairs.

use super::{FuseError, Fusion, Located, RadioFix, mat3, weighted_robust_mean};
use crate::align::{
    self, AlignError, AlignOptions, Alignment, DirectionPair, PairKind, PlanePair, PointPair,
};
use nalgebra::{Matrix3, Vector3};
use splat::lie::Pose;
use std::time::Instant;

/// The visual frame is the first camera's: a pose's error against it grows with the path
/// travelled `s` (drift, `rate` per metre), as this variance per axis.
fn drift_variance(rate: f64, s: f64) -> f64 {
    (rate * s).powi(2)
}

/// The visual-frame up of an alignment, with its standard deviation (radians) and whether a
/// depth plane gave it (else the current alignment or the first camera).
struct Up {
    visual: Vector3<f64>,
    std: f64,
    from_map: bool,
}

impl Fusion<'_> {
    /// Re-estimates the alignment from everything so far (the first call bootstraps it and
    /// starts the filter).
    pub(super) fn realign(&mut self, frame: usize) -> Result<(), FuseError> {
        let t0 = Instant::now();
        self.refit_planes()?;
        // The start: the visual origin of frame 0 is the known start position.
        let c = &self.config;
        let mut points = vec![PointPair {
            visual: self.slam.poses()[0].translation.vector,
            world: self.start,
            covariance: Matrix3::identity() * c.start_std * c.start_std,
            label: PairKind::Start,
        }];
        let located = self.base_station_pairs(&mut points);
        self.bs_visual.push((frame, located));
        self.trajectory_pairs(&mut points);
        let up = self.up();
        let plane_pairs = match &self.alignment {
            Some(a) => self.va_plane_pairs(&a.transform),
            None => Vec::new(),
        };
        let (est, snapped) = self.solve_alignment(&points, &plane_pairs, &up);
        self.timings.align_ms.push(t0.elapsed().as_secs_f64() * 1e3);
        match est {
            Ok(a) => self.accept_alignment(frame, a, &points, &plane_pairs, &up, snapped),
            Err(e) => {
                self.log
                    .push(format!("frame {frame}: no alignment yet ({e})"));
                Ok(())
            }
        }
    }

    /// Refits the map's planes, and the depth planes of the start window when its keyframes
    /// (or their poses) changed.
    fn refit_planes(&mut self) -> Result<(), FuseError> {
        self.fit_map_planes();
        let kfs = self.slam.keyframes();
        let window: Vec<(usize, Pose)> = self
            .window_keyframes(self.config.plane_window)
            .map(|k| (kfs.frame(k), kfs.pose(k)))
            .collect();
        if window != self.depth_planes_of {
            self.depth_planes = self.fit_depth_planes(self.config.plane_window)?;
            self.depth_planes_of = window;
        }
        Ok(())
    }

    /// The base stations located from line-of-sight paths: a point pair for each located from
    /// at least three frames; returns every PA's location (for `bs_visual`).
    fn base_station_pairs(&self, points: &mut Vec<PointPair>) -> Vec<Option<Located>> {
        let c = &self.config;
        let mut located = Vec::new();
        // Later line-of-sight locations weigh less (drift).
        for (j, list) in self.los.iter().enumerate() {
            let weighted: Vec<(Vector3<f64>, f64)> = list
                .iter()
                .map(|(p, s)| (*p, 1.0 / (2.5e-5 + drift_variance(c.visual_drift_rate, *s))))
                .collect();
            let loc = weighted_robust_mean(&weighted);
            located.push(loc.map(|(m, _, n)| ([m.x, m.y, m.z], n)));
            if let Some((m, cov, n)) = loc
                && n >= 3
            {
                // The spread of a per-frame location is dominated by the angle error; a
                // floor of 5 mm keeps a short burst from claiming too much.
                let cov = cov + Matrix3::identity() * 2.5e-5;
                let w_cov = match &self.alignment {
                    Some(a) => {
                        let r = a.transform.rotation.to_rotation_matrix().into_inner();
                        r * cov * r.transpose()
                    }
                    None => cov,
                };
                points.push(PointPair {
                    visual: m,
                    world: self.pas[j],
                    covariance: w_cov,
                    label: PairKind::BaseStation,
                });
            }
        }
        located
    }

    /// The time-synchronised positions: a point pair for each well-tracked frame's usable
    /// radio fix after the settling frames, its covariance floored, grown by the drift and
    /// inflated for the fixes' correlation.
    fn trajectory_pairs(&self, points: &mut Vec<PointPair>) {
        let c = &self.config;
        let usable: Vec<(usize, RadioFix)> = self
            .fixes
            .iter()
            .enumerate()
            .filter_map(|(k, f)| f.map(|f| (k, f)))
            .filter(|(k, f)| {
                *k >= c.settle_frames
                    && f.std() <= c.max_fix_std
                    && self
                        .slam
                        .log()
                        .get(*k)
                        .is_some_and(|l| l.tracked && !l.poor)
            })
            .collect();
        let inflate = (usable.len() as f64 / c.trajectory_effective.max(1.0)).max(1.0);
        for (k, fix) in &usable {
            let cov = mat3(&fix.covariance);
            let floor = c.trajectory_std * c.trajectory_std;
            let cov = if cov.trace() / 3.0 < floor {
                Matrix3::identity() * floor
            } else {
                cov
            } + Matrix3::identity() * drift_variance(c.visual_drift_rate, self.path[*k]);
            points.push(PointPair {
                visual: self.slam.poses()[*k].translation.vector,
                world: Vector3::from(fix.position),
                covariance: cov * inflate,
                label: PairKind::Trajectory,
            });
        }
    }

    /// Up: from the depth planes near the current guess (the current alignment's, or the
    /// first camera's −y), else the guess itself.
    fn up(&self) -> Up {
        let up_guess = match &self.alignment {
            Some(a) => a.transform.rotation.inverse() * Vector3::z(),
            None => self.slam.poses()[0].rotation * Vector3::new(0.0, -1.0, 0.0),
        };
        match self.map_up(&up_guess) {
            Some((n, s)) => Up {
                visual: n,
                std: s,
                from_map: true,
            },
            None => Up {
                visual: up_guess,
                std: self.config.upright_std_deg.to_radians(),
                from_map: false,
            },
        }
    }

    /// Solves the alignment, then (with `wall_axes`) again with the walls snapped to the
    /// building axes under the first solution; with the walls' count and mean yaw change.
    fn solve_alignment(
        &self,
        points: &[PointPair],
        plane_pairs: &[PlanePair],
        up: &Up,
    ) -> (Result<Alignment, AlignError>, Option<(usize, f64)>) {
        let c = &self.config;
        let mut dirs = vec![DirectionPair {
            visual: up.visual,
            world: Vector3::z(),
            std: up.std,
        }];
        // With the tracker's orientation in the filter, the radio positions and VAs inherit the
        // current alignment's rotation (with one PA, rotating everything about it changes no
        // measurement): they cannot inform the rotation, only the translation. The rotation
        // then comes from the start, the base station(s) and up alone.
        let opts = AlignOptions::default();
        let solve = |dirs: &[DirectionPair]| {
            if c.visual_orientation {
                let anchors: Vec<PointPair> = points
                    .iter()
                    .filter(|p| p.label != PairKind::Trajectory)
                    .copied()
                    .collect();
                align::estimate(&anchors, &[], dirs, &opts)
                    .and_then(|r| align::refine_translation(&r, points, plane_pairs, &opts))
            } else {
                align::estimate(points, plane_pairs, dirs, &opts)
            }
        };
        let mut est = solve(&dirs);
        let mut snapped = None;
        if c.wall_axes
            && let Ok(first) = &est
            && let Some(d) = self.wall_directions(&first.transform, &up.visual)
        {
            snapped = Some((d.0.len(), d.1));
            dirs.extend(d.0);
            est = solve(&dirs);
        }
        (est, snapped)
    }

    /// Logs and keeps the new alignment `a`; starts the filter once the rotation is known well
    /// enough (or the bootstrap has run out of frames).
    fn accept_alignment(
        &mut self,
        frame: usize,
        a: Alignment,
        points: &[PointPair],
        plane_pairs: &[PlanePair],
        up: &Up,
        snapped: Option<(usize, f64)>,
    ) -> Result<(), FuseError> {
        let (st, sr) = a.std();
        let counts = |k: PairKind| {
            points
                .iter()
                .zip(&a.inliers)
                .filter(|(p, i)| p.label == k && **i)
                .count()
        };
        self.log.push(format!(
            "frame {frame}: alignment from {} trajectory pairs, {} base station(s), start, up from {} ({:.2} deg), {}, {}/{} VA-plane pairs: std {:.2} mm / {:.3} deg, reduced chi2 {:.2}",
            counts(PairKind::Trajectory),
            counts(PairKind::BaseStation),
            if up.from_map { "a depth plane" } else { "the first camera" },
            up.std.to_degrees(),
            match snapped {
                Some((n, y)) => format!("yaw from {n} wall(s) on the axes ({y:+.2} deg)"),
                None => "no wall axis".into(),
            },
            a.plane_inliers,
            plane_pairs.len(),
            1e3 * (st[0] * st[0] + st[1] * st[1] + st[2] * st[2]).sqrt(),
            (sr[0] * sr[0] + sr[1] * sr[1] + sr[2] * sr[2]).sqrt().to_degrees(),
            a.reduced_chi2
        ));
        let rot_std = a.rotation_covariance().trace().max(0.0).sqrt();
        self.alignment = Some(a.clone());
        self.alignment_history.push((frame, a));
        let c = &self.config;
        if self.filter.is_none()
            && (rot_std <= c.boot_rotation_std_deg.to_radians() || frame + 1 >= c.boot_max_frames)
        {
            self.start_filter()?;
        }
        Ok(())
    }
}

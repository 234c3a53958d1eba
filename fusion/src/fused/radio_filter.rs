//! The fused run's radio side: starting the filter, stepping it with the tracker's orientation
//! and odometry mapped into the world, the line-of-sight base-station locations, and holding a
//! lost frame at the radio position.

use super::{FuseError, Fusion, RadioFix, to_v};
use crate::align;
use nalgebra::{Point3, Vector3};
use radio::measurement::aoa_direction;
use radio::{AgentPrior, BpSlam, Displacement, StepInput};
use std::time::Instant;

impl Fusion<'_> {
    pub(super) fn hold_by_radio(&mut self, frame: usize, tracked: bool) {
        let (Some(a), Some(Some(fix))) = (&self.alignment, self.fixes.get(frame)) else {
            return;
        };
        if fix.std() > self.config.max_fix_std {
            return;
        }
        let a = a.transform;
        let pw = Vector3::from(fix.position);
        let p = a.inverse() * Point3::from(pw);
        let rot = self.radio_rotation(frame, &pw).map(|r_wc| {
            let q = a.rotation.inverse() * r_wc;
            [q.i, q.j, q.k, q.w]
        });
        if self.slam.hold_last_frame([p.x, p.y, p.z], rot) {
            self.held.push(frame);
            self.log.push(format!(
                "frame {frame}: tracking {}; held at the radio position ({:.1} cm std), rotation {}",
                if tracked { "poor" } else { "lost" },
                100.0 * fix.std(),
                if rot.is_some() {
                    "from the angles of arrival"
                } else {
                    "kept (too few paths)"
                }
            ));
        }
    }

    /// The camera rotation (body → world) from frame `frame`'s angles of arrival: each
    /// component is matched to the PA or detected VA whose distance from `p` best explains its
    /// range, and Wahba's problem is solved over the directions.
    pub fn radio_rotation(
        &self,
        frame: usize,
        p: &Vector3<f64>,
    ) -> Option<nalgebra::UnitQuaternion<f64>> {
        let f = self.filter.as_ref()?;
        let vas = f.detected();
        let mut pairs = Vec::new();
        for m in &self.meas.frames[frame].measurements {
            let Some(aoa) = m.aoa else { continue };
            let mut cands: Vec<Vector3<f64>> = vec![self.pas[m.pa]];
            cands.extend(
                vas.iter()
                    .filter(|v| v.pa == m.pa)
                    .map(|v| Vector3::from(v.position)),
            );
            let best = cands
                .iter()
                .map(|c| ((c - p).norm() - m.distance, c))
                .min_by(|x, y| x.0.abs().total_cmp(&y.0.abs()));
            if let Some((e, c)) = best {
                let tol = 3.0 * m.var_distance.sqrt() + 0.05;
                if e.abs() <= tol {
                    let u = to_v(aoa_direction(aoa.az, aoa.el));
                    let w = 1.0 / (aoa.var_az + aoa.var_el + 1e-6);
                    pairs.push((u, (c - p).normalize(), w));
                }
            }
        }
        align::wahba(&pairs)
    }

    /// The LOS path of each PA in this frame (its shortest component with an angle) locates
    /// the PA in the visual frame: a_v = c_v + d·R_vc·u.
    pub(super) fn collect_los(&mut self, frame: usize) {
        let pose = self.slam.poses()[frame];
        for (j, list) in self.los.iter_mut().enumerate() {
            let los = self.meas.frames[frame]
                .measurements
                .iter()
                .filter(|m| m.pa == j && m.aoa.is_some())
                .min_by(|a, b| a.distance.total_cmp(&b.distance));
            if let Some(m) = los {
                let a = m.aoa.expect("filtered");
                let u = to_v(aoa_direction(a.az, a.el));
                list.push((
                    pose.translation.vector + pose.rotation * u * m.distance,
                    self.path[frame],
                ));
            }
        }
    }

    pub(super) fn start_filter(&mut self) -> Result<(), FuseError> {
        let s = self.start;
        let prior = AgentPrior {
            position: glam::DVec3::new(s.x, s.y, s.z),
            position_radius: self.config.prior_radius,
            velocity: glam::DVec3::ZERO,
            velocity_radius: 0.1,
        };
        let mut params = self.params.clone();
        // The orientation input's uncertainty goes into the angle floor.
        let o = if self.config.visual_orientation {
            let rot = self
                .alignment
                .as_ref()
                .map(|a| a.rotation_covariance().trace().max(0.0).sqrt())
                .unwrap_or(0.0);
            rot.hypot(self.config.orientation_std_deg.to_radians())
        } else {
            self.config.orientation_noise_deg.to_radians()
        };
        params.angle_std_floor = params.angle_std_floor.hypot(o);
        let pas: Vec<glam::DVec3> = self
            .pas
            .iter()
            .map(|p| glam::DVec3::new(p.x, p.y, p.z))
            .collect();
        let f = BpSlam::new(params, 3, &pas, prior).map_err(|e| FuseError::Radio {
            frame: 0,
            message: e.to_string(),
        })?;
        self.log.push(format!(
            "radio filter started ({} particles, angle floor {:.3} deg)",
            f.params().particles,
            f.params().angle_std_floor.to_degrees()
        ));
        self.filter = Some(f);
        Ok(())
    }

    pub(super) fn radio_step(&mut self, k: usize) -> Result<(), FuseError> {
        let mf = &self.meas.frames[k];
        let dt = if k == 0 {
            0.0
        } else {
            mf.timestamp - self.meas.frames[k - 1].timestamp
        };
        let good = |i: usize| {
            self.slam
                .log()
                .get(i)
                .is_some_and(|l| l.fixed_by_tracking())
        };
        // A frame the tracker lost has no orientation to give: the filter takes its ranges only.
        let lost =
            self.config.visual_orientation && self.slam.log().get(k).is_some_and(|l| !l.tracked);
        let (orientation, displacement) = match &self.alignment {
            Some(a) => {
                let r = a.transform.rotation;
                let disp = (k > 0 && good(k) && good(k - 1)).then(|| {
                    let d = r
                        * (self.slam.poses()[k].translation.vector
                            - self.slam.poses()[k - 1].translation.vector);
                    Displacement {
                        delta: glam::DVec3::new(d.x, d.y, d.z),
                        std: self.config.odometry_std,
                    }
                });
                let q = if self.config.visual_orientation {
                    r * self.slam.poses()[k].rotation
                } else {
                    self.noisy_truth(k)
                };
                (q, disp)
            }
            None => (self.noisy_truth(k), None),
        };
        let m = orientation.to_rotation_matrix();
        let m = m.matrix();
        let rot = glam::DMat3::from_cols_array(&[
            m[(0, 0)],
            m[(1, 0)],
            m[(2, 0)],
            m[(0, 1)],
            m[(1, 1)],
            m[(2, 1)],
            m[(0, 2)],
            m[(1, 2)],
            m[(2, 2)],
        ]);
        let ranges: Vec<radio::Measurement>;
        let measurements = if lost {
            ranges = mf
                .measurements
                .iter()
                .map(|m| radio::Measurement { aoa: None, ..*m })
                .collect();
            &ranges[..]
        } else {
            &mf.measurements[..]
        };
        let filter = self.filter.as_mut().expect("started");
        let t0 = Instant::now();
        let rep = filter
            .step(&StepInput {
                dt,
                orientation: (!lost).then_some(rot),
                measurements,
                displacement,
            })
            .map_err(|e| FuseError::Radio {
                frame: k,
                message: e.to_string(),
            })?;
        self.timings
            .radio_step_ms
            .push(t0.elapsed().as_secs_f64() * 1e3);
        let fix = RadioFix {
            position: rep.position,
            covariance: rep.covariance,
        };
        if self.fixes.len() <= k {
            self.fixes.resize(k + 1, None);
        }
        self.fixes[k] = Some(fix);
        let q = orientation.quaternion();
        self.orientations.push([q.i, q.j, q.k, q.w]);
        self.detected_over_time.push(filter.detected());
        self.filtered = k + 1;
        Ok(())
    }

    pub(super) fn noisy_truth(&mut self, k: usize) -> nalgebra::UnitQuaternion<f64> {
        let q = self
            .truth_rotations
            .as_ref()
            .and_then(|t| t.get(k).copied())
            .unwrap_or_else(nalgebra::UnitQuaternion::identity);
        let s = self.config.orientation_noise_deg.to_radians();
        let v = Vector3::new(self.rng.normal(), self.rng.normal(), self.rng.normal()) * s;
        nalgebra::UnitQuaternion::from_scaled_axis(v) * q
    }
}

//! The channel's evidence for VA hypotheses: each hypothesis's predicted path fitted in every
//! frame's channel response, with the detection counts and the mixture estimate of the frames
//! its path is present in.

use super::Hypothesis;
use nalgebra::{Isometry3, Vector3};
use radio::mpc::{Extractor, KnownPath};
use serde::Serialize;

/// How often one hypothesis was detected.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Evidence {
    /// Frames in which it was tested (a pose and a channel response were there).
    pub tested: usize,
    /// Frames in which its path could be fitted apart from every earlier hypothesis's (see
    /// [`radio::mpc::PathTest::resolved`]).
    pub resolved: usize,
    /// Frames in which its statistic exceeded the threshold.
    pub detected: usize,
    /// Median statistic over the tested frames.
    pub median_statistic: f64,
    /// Mean statistic over the tested frames.
    pub mean_statistic: f64,
    /// Frames in which the path is present, estimated from the resolved frames' statistics
    /// by a two-component mixture (see [`present_frames`]).
    pub present: f64,
    /// The mixture's SNR of the present component (`E[T | present] = 1 + snr`).
    pub snr: f64,
}

/// `ln I₀(x)` for `x ≥ 0` (power series below 50, the asymptotic expansion above).
pub(super) fn ln_i0(x: f64) -> f64 {
    if x < 50.0 {
        let q = 0.25 * x * x;
        let (mut term, mut sum) = (1.0, 1.0);
        for k in 1..400 {
            term *= q / (k * k) as f64;
            sum += term;
            if term < 1e-17 * sum {
                break;
            }
        }
        sum.ln()
    } else {
        let r = 1.0 / x;
        x - 0.5 * (std::f64::consts::TAU * x).ln()
            + (1.0 + r * (0.125 + r * (9.0 / 128.0 + r * (225.0 / 3072.0 + r * 11025.0 / 98304.0))))
                .ln()
    }
}

/// Frames in which a path is present, from its statistics `t` over the frames: a two-component
/// mixture, absent `T ~ Exp(1)` (density `e^−t`) and present with SNR ρ (`2T` noncentral χ²₂
/// with noncentrality `2ρ`: density `e^−(t+ρ) I₀(2√(ρt))`), fitted by EM (weight and ρ by
/// moments); returns (Σ posterior of present, ρ). A weak path (SNR 3–6, below the per-frame
/// threshold in most frames) is counted in the frames it is in, where counting detections
/// misses most of them; ρ below `min_snr` is no path (a leak of a neighbour's energy). Paths
/// much stronger in some frames than others are counted low: their detections count them.
pub fn present_frames(t: &[f64], min_snr: f64) -> (f64, f64) {
    let n = t.len();
    if n == 0 {
        return (0.0, 0.0);
    }
    let mean = t.iter().sum::<f64>() / n as f64;
    let (mut pi, mut rho) = (0.5f64, (mean - 1.0).max(1.0));
    let mut w = vec![0.0; n];
    for _ in 0..100 {
        let lp = pi.clamp(1e-9, 1.0 - 1e-9).ln();
        let lq = (1.0 - pi).clamp(1e-9, 1.0 - 1e-9).ln();
        for (wk, &tk) in w.iter_mut().zip(t) {
            let a = lp + ln_i0(2.0 * (rho * tk.max(0.0)).sqrt()) - rho;
            *wk = 1.0 / (1.0 + (lq - a).exp());
        }
        let sw: f64 = w.iter().sum();
        let new_pi = sw / n as f64;
        let new_rho = if sw > 1e-12 {
            (w.iter().zip(t).map(|(w, t)| w * t).sum::<f64>() / sw - 1.0).max(0.0)
        } else {
            0.0
        };
        let done = (new_pi - pi).abs() < 1e-9 && (new_rho - rho).abs() < 1e-9 * (1.0 + rho);
        (pi, rho) = (new_pi, new_rho);
        if done {
            break;
        }
    }
    if rho < min_snr {
        (0.0, rho)
    } else {
        (w.iter().sum(), rho)
    }
}

/// One frame's inputs for [`evidence`]: the fused camera-to-world pose (the array's body frame
/// is the camera's), and per PA the channel response and the extracted components as
/// (distance, body-frame direction).
#[derive(Debug)]
pub struct FrameChannel<'a> {
    /// Camera-to-world pose, world frame.
    pub pose: Isometry3<f64>,
    /// Per PA: the CFR (`A × N` samples) and the extracted components.
    pub per_pa: Vec<(&'a [[f32; 2]], Vec<KnownPath>)>,
}

/// The extracted components of PA `pa` among `measurements` (those with an angle of
/// arrival) as [`KnownPath`]s: the `others` of [`FrameChannel::per_pa`].
pub fn extracted_paths(
    measurements: &[radio::measurement::Measurement],
    pa: usize,
) -> Vec<KnownPath> {
    measurements
        .iter()
        .filter(|m| m.pa == pa)
        .filter_map(|m| {
            m.aoa.map(|a| KnownPath {
                distance: m.distance,
                direction: radio::measurement::aoa_direction(a.az, a.el),
            })
        })
        .collect()
}

/// The path a VA at `v` predicts at the body pose `pose`.
pub fn predicted_path(pose: &Isometry3<f64>, v: &Vector3<f64>) -> KnownPath {
    let d = v - pose.translation.vector;
    let b = pose.rotation.inverse() * d;
    KnownPath {
        distance: d.norm(),
        direction: glam::DVec3::new(b.x, b.y, b.z),
    }
}

/// Tests every hypothesis in every frame (see the module doc); the PA itself (the
/// line-of-sight path) is fitted beside them. Frames are processed in parallel.
pub fn evidence(
    extractor: &Extractor,
    noise_variance: f64,
    pas: &[Vector3<f64>],
    hypotheses: &[Hypothesis],
    frames: &[FrameChannel<'_>],
    threshold: f64,
    min_snr: f64,
) -> Result<Vec<Evidence>, radio::mpc::MpcError> {
    use rayon::prelude::*;
    let per_frame: Vec<Vec<(usize, f64, bool)>> = frames
        .par_iter()
        .map(|f| {
            let mut stats = Vec::new();
            for (k, (cfr, others)) in f.per_pa.iter().enumerate() {
                let idx: Vec<usize> = (0..hypotheses.len())
                    .filter(|&i| hypotheses[i].pa == k)
                    .collect();
                if idx.is_empty() {
                    continue;
                }
                let mut paths = vec![predicted_path(&f.pose, &pas[k])];
                paths.extend(
                    idx.iter()
                        .map(|&i| predicted_path(&f.pose, &hypotheses[i].position)),
                );
                let t = extractor.test_paths(cfr, noise_variance, &paths, others)?;
                stats.extend(
                    idx.iter()
                        .zip(&t[1..])
                        .map(|(&i, t)| (i, t.statistic, t.resolved)),
                );
            }
            Ok(stats)
        })
        .collect::<Result<_, radio::mpc::MpcError>>()?;
    let mut all: Vec<Vec<f64>> = vec![Vec::new(); hypotheses.len()];
    let mut fitted: Vec<Vec<f64>> = vec![Vec::new(); hypotheses.len()];
    let mut resolved = vec![0; hypotheses.len()];
    for f in per_frame {
        for (i, s, r) in f {
            all[i].push(s);
            if r {
                fitted[i].push(s);
            }
            resolved[i] += usize::from(r);
        }
    }
    Ok(all
        .into_iter()
        .zip(resolved)
        .zip(fitted)
        .map(|((mut s, resolved), fitted)| {
            let (present, snr) = present_frames(&fitted, min_snr);
            s.sort_by(f64::total_cmp);
            Evidence {
                present,
                snr,
                tested: s.len(),
                resolved,
                detected: s.iter().filter(|&&x| x > threshold).count(),
                median_statistic: if s.is_empty() { 0.0 } else { s[s.len() / 2] },
                mean_statistic: if s.is_empty() {
                    0.0
                } else {
                    s.iter().sum::<f64>() / s.len() as f64
                },
            }
        })
        .collect())
}

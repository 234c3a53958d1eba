//! The simulation of a whole sequence: for every camera pose, the valid paths of every virtual
//! anchor and the noisy CFR of every base station, gathered into a [`RadioDataset`] (with the
//! accessors of its CFR layout and its one-line summary).

use super::{
    FramePaths, RadioConfig, RadioError, RadioPath, ReflectingSurface, VirtualAnchor,
    channel_response, effective_config, reflecting_surfaces, trace_paths, virtual_anchors,
};
use crate::rng::{Rng, hash};
use crate::scene::Scene;
use glam::DMat4;
use rayon::prelude::*;

/// Largest CFR (bytes of cfr.bin) a simulation may produce.
pub const MAX_CFR_BYTES: u64 = 4 << 30;

/// What the radio part of a synthesis produced (for the one-line report).
#[derive(Debug, Clone, PartialEq)]
pub struct RadioSummary {
    /// Number of base stations.
    pub base_stations: usize,
    /// Number of VAs per order (index = order), over all base stations.
    pub vas_per_order: Vec<usize>,
    /// Mean number of valid paths per frame, over all base stations.
    pub mean_paths_per_frame: f64,
    /// Size of cfr.bin, bytes.
    pub cfr_bytes: u64,
    /// Simulation time, seconds.
    pub simulate_seconds: f64,
    /// Writing time, seconds.
    pub write_seconds: f64,
}

/// A simulated (or read back) radio folder.
#[derive(Debug, Clone, PartialEq)]
pub struct RadioDataset {
    /// The effective configuration.
    pub config: RadioConfig,
    /// Noise variance per complex CFR sample.
    pub noise_variance: f64,
    /// The reflecting surfaces.
    pub surfaces: Vec<ReflectingSurface>,
    /// Every VA of every base station (base station major, id minor), with visible_frames.
    pub vas: Vec<VirtualAnchor>,
    /// The true paths per frame.
    pub frames: Vec<FramePaths>,
    /// The CFR, `[frame][bs][antenna][subcarrier]`, complex `[re, im]`.
    pub cfr: Vec<[f32; 2]>,
}

/// Simulates the radio channel of the UE (the camera at `poses`, c2w) in `scene`. Frame i has
/// timestamp i / fps; `sequence_seed` gives the noise seed when `cfg.seed` is `None`.
pub fn simulate(
    scene: &Scene,
    poses: &[DMat4],
    fps: f64,
    cfg: &RadioConfig,
    sequence_seed: u64,
) -> Result<RadioDataset, RadioError> {
    let cfg = effective_config(scene, cfg, sequence_seed)?;
    let bytes =
        (poses.len() * cfg.base_stations.len() * cfg.array.len() * cfg.subcarriers) as u64 * 8;
    if bytes > MAX_CFR_BYTES {
        return Err(RadioError::Invalid {
            what: "subcarriers",
            message: format!(
                "the CFR would take {bytes} bytes, above the supported {MAX_CFR_BYTES}"
            ),
        });
    }
    let surfaces = reflecting_surfaces(scene)?;
    let mut vas: Vec<VirtualAnchor> = cfg
        .base_stations
        .iter()
        .flat_map(|bs| virtual_anchors(bs, &surfaces, cfg.max_order))
        .collect();
    let bs_positions: Vec<[f64; 3]> = cfg.base_stations.iter().map(|b| b.position).collect();
    let seed = cfg.seed.unwrap_or_default();
    let tracer = scene.tracer();
    let per_frame: Vec<(Vec<RadioPath>, Vec<[f32; 2]>)> = poses
        .par_iter()
        .enumerate()
        .map(|(i, pose)| {
            let paths = trace_paths(&tracer, &surfaces, &vas, &bs_positions, pose, &cfg);
            let mut h = Vec::with_capacity(bs_positions.len() * cfg.array.len() * cfg.subcarriers);
            for b in 0..bs_positions.len() {
                let mut rng = Rng::new(seed, hash(&[i as u64, b as u64]));
                h.extend(channel_response(&cfg, pose, &paths, b, Some(&mut rng)));
            }
            (paths, h)
        })
        .collect();
    // VA index of (bs, id): base stations are contiguous in `vas`.
    let mut first = vec![0; bs_positions.len()];
    for (k, va) in vas.iter().enumerate().rev() {
        first[va.bs] = k;
    }
    let mut frames = Vec::with_capacity(poses.len());
    let mut cfr = Vec::with_capacity(bytes as usize / 8);
    for (i, (paths, h)) in per_frame.into_iter().enumerate() {
        for p in &paths {
            vas[first[p.bs] + p.va].visible_frames += 1;
        }
        frames.push(FramePaths {
            frame: i,
            timestamp: i as f64 / fps,
            paths,
        });
        cfr.extend(h);
    }
    Ok(RadioDataset {
        noise_variance: cfg.noise_variance(),
        config: cfg,
        surfaces,
        vas,
        frames,
        cfr,
    })
}

impl RadioDataset {
    /// Number of frames.
    pub fn num_frames(&self) -> usize {
        self.frames.len()
    }

    /// Number of base stations.
    pub fn num_base_stations(&self) -> usize {
        self.config.base_stations.len()
    }

    /// Number of antennas.
    pub fn num_antennas(&self) -> usize {
        self.config.array.len()
    }

    /// Number of subcarriers.
    pub fn num_subcarriers(&self) -> usize {
        self.config.subcarriers
    }

    /// The subcarrier frequencies, Hz ([`RadioConfig::frequencies`]).
    pub fn frequencies(&self) -> Vec<f64> {
        self.config.frequencies()
    }

    /// The CFR of frame `frame` and base station index `bs`: `antennas × subcarriers` values,
    /// antenna-major, subcarrier-minor. Panics when out of range.
    pub fn cfr(&self, frame: usize, bs: usize) -> &[[f32; 2]] {
        let len = self.num_antennas() * self.num_subcarriers();
        let start = (frame * self.num_base_stations() + bs) * len;
        &self.cfr[start..start + len]
    }

    /// The VA with id `id` of base station `bs`.
    pub fn va(&self, bs: usize, id: usize) -> Option<&VirtualAnchor> {
        self.vas.iter().find(|v| v.bs == bs && v.id == id)
    }

    /// A summary with the given timings.
    pub fn summary(&self, simulate_seconds: f64, write_seconds: f64) -> RadioSummary {
        let mut vas_per_order = vec![0; self.config.max_order + 1];
        for v in &self.vas {
            if let Some(n) = vas_per_order.get_mut(v.order) {
                *n += 1;
            }
        }
        let total: usize = self.frames.iter().map(|f| f.paths.len()).sum();
        RadioSummary {
            base_stations: self.num_base_stations(),
            vas_per_order,
            mean_paths_per_frame: total as f64 / self.frames.len().max(1) as f64,
            cfr_bytes: self.cfr.len() as u64 * 8,
            simulate_seconds,
            write_seconds,
        }
    }
}

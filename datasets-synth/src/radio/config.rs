//! What a radio simulation is asked to do: the UE's antenna array, the base stations, the band,
//! SNR and reflection order ([`RadioConfig`]), the checks on them, and the effective
//! configuration a simulation runs with (seed derived, default base station placed).

use super::placement::{check_base_station, default_base_station};
use crate::rng::hash;
use crate::scene::Scene;
use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Speed of light in vacuum, m/s (the default of [`RadioConfig::speed_of_light`]).
pub const SPEED_OF_LIGHT: f64 = 299_792_458.0;
/// Largest supported number of subcarriers.
pub const MAX_SUBCARRIERS: usize = 65_536;
/// Largest supported number of antennas.
pub const MAX_ANTENNAS: usize = 4096;

/// Stream that derives the default radio seed from the sequence seed.
const SEED_STREAM: u64 = 0x0052_AD10;

/// Antenna positions of the UE's array in the camera (body) frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArrayGeometry {
    /// Antenna positions in metres, in the OpenCV camera frame (x right, y down, z forward),
    /// relative to the camera centre.
    pub positions_body: Vec<[f64; 3]>,
}

impl ArrayGeometry {
    /// A cubic array of `per_axis`³ elements with `spacing` metres between neighbours, centred on
    /// the camera centre. Element `a = ix + per_axis · (iy + per_axis · iz)` sits at
    /// `((ix − m) s, (iy − m) s, (iz − m) s)` with `m = (per_axis − 1)/2` (x fastest).
    pub fn cube(per_axis: usize, spacing: f64) -> Self {
        let m = (per_axis as f64 - 1.0) / 2.0;
        let mut positions_body = Vec::with_capacity(per_axis.pow(3));
        for iz in 0..per_axis {
            for iy in 0..per_axis {
                for ix in 0..per_axis {
                    positions_body.push([
                        (ix as f64 - m) * spacing,
                        (iy as f64 - m) * spacing,
                        (iz as f64 - m) * spacing,
                    ]);
                }
            }
        }
        Self { positions_body }
    }

    /// 3 × 3 × 3 = 27 elements with half-wavelength spacing `c / (2 fc)`. Beware: at exactly
    /// half a wavelength an axis of the lattice cannot tell a wave along +axis from one along
    /// −axis (the phase steps e^{±jπ} coincide), and above fc the spacing exceeds λ/2; only the
    /// bandwidth separates the mirror directions. Use [`ArrayGeometry::unambiguous_cube`].
    pub fn half_wavelength_cube(fc_hz: f64, speed_of_light: f64) -> Self {
        Self::cube(3, speed_of_light / (2.0 * fc_hz))
    }

    /// The default array: 3 × 3 × 3 = 27 elements with spacing 0.8 · λ_min / 2, λ_min the
    /// wavelength of the highest subcarrier `max_frequency_hz`. A volumetric array because a
    /// planar one cannot tell a wave from the front from its mirror image behind the plane;
    /// spacing below half the shortest wavelength so that no direction, along the axes
    /// included, aliases onto another at any subcarrier.
    pub fn unambiguous_cube(max_frequency_hz: f64, speed_of_light: f64) -> Self {
        Self::cube(3, 0.8 * speed_of_light / (2.0 * max_frequency_hz))
    }

    /// Number of antennas.
    pub fn len(&self) -> usize {
        self.positions_body.len()
    }

    /// Whether the array has no antenna.
    pub fn is_empty(&self) -> bool {
        self.positions_body.is_empty()
    }
}

impl Default for ArrayGeometry {
    /// [`ArrayGeometry::unambiguous_cube`] for the default band, 7 GHz ± 1 GHz (spacing
    /// 15.0 mm).
    fn default() -> Self {
        Self::unambiguous_cube(8e9, SPEED_OF_LIGHT)
    }
}

/// A base station (physical anchor) at a known world position.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BaseStation {
    /// Identifier: must equal the base station's index in [`RadioConfig::base_stations`] (the
    /// `bs` field of VAs and paths, and the bs axis of the CFR).
    pub id: usize,
    /// World position, metres.
    pub position: [f64; 3],
}

/// What to simulate. Every field has a default ([`RadioConfig::default`]), also when a field is
/// missing from a JSON file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RadioConfig {
    /// Carrier (centre) frequency, Hz. Default 7 GHz (UWB).
    pub fc_hz: f64,
    /// Bandwidth B, Hz. Default 2 GHz (c/B = 15 cm): with 1 GHz, a first-order path off the
    /// far wall and the second-order paths behind it (10–20 cm longer, a few degrees apart)
    /// merge for a 3 cm array, and the extracted first-order VAs are biased by decimetres.
    pub bandwidth_hz: f64,
    /// Number of subcarriers N (spacing B/N). Default 256.
    pub subcarriers: usize,
    /// Per-sample SNR in dB of a free-space path at 1 m (see the module doc). Default 10 dB.
    pub snr_db: f64,
    /// Highest reflection order: 0 (line of sight only), 1 or 2. Default 2.
    pub max_order: usize,
    /// Seed of the noise. Default `None`: derived from the sequence seed by [`default_seed`];
    /// the effective config always holds `Some`.
    pub seed: Option<u64>,
    /// Propagation speed c, m/s. Default 299 792 458.
    pub speed_of_light: f64,
    /// The UE's antenna array. Default [`ArrayGeometry::default`] (27-element cube unambiguous
    /// up to 8 GHz; rebuild it with [`ArrayGeometry::unambiguous_cube`] when changing the band).
    pub array: ArrayGeometry,
    /// Base stations. Default empty: one base station placed by [`default_base_station`]; the
    /// effective config always lists them.
    pub base_stations: Vec<BaseStation>,
}

impl Default for RadioConfig {
    fn default() -> Self {
        Self {
            fc_hz: 7e9,
            bandwidth_hz: 2e9,
            subcarriers: 256,
            snr_db: 10.0,
            max_order: 2,
            seed: None,
            speed_of_light: SPEED_OF_LIGHT,
            array: ArrayGeometry::default(),
            base_stations: Vec::new(),
        }
    }
}

impl RadioConfig {
    /// Subcarrier spacing B/N, Hz.
    pub fn subcarrier_spacing(&self) -> f64 {
        self.bandwidth_hz / self.subcarriers as f64
    }

    /// Frequency of subcarrier 0: `fc − (N − 1)/2 · B/N`, Hz.
    pub fn first_frequency(&self) -> f64 {
        self.fc_hz - (self.subcarriers as f64 - 1.0) / 2.0 * self.subcarrier_spacing()
    }

    /// The subcarrier frequencies `f_n = fc + (n − (N − 1)/2) · B/N`, Hz.
    pub fn frequencies(&self) -> Vec<f64> {
        let (f0, df) = (self.first_frequency(), self.subcarrier_spacing());
        (0..self.subcarriers).map(|n| f0 + n as f64 * df).collect()
    }

    /// Carrier wavelength c / fc, metres.
    pub fn wavelength(&self) -> f64 {
        self.speed_of_light / self.fc_hz
    }

    /// Noise variance per complex CFR sample: `(c / (4π fc · 1 m))² / 10^(snr_db/10)`.
    pub fn noise_variance(&self) -> f64 {
        let a = self.speed_of_light / (4.0 * PI * self.fc_hz);
        a * a / 10f64.powf(self.snr_db / 10.0)
    }
}

/// Why a radio simulation cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RadioError {
    /// A configuration value is out of range (`what` is the [`RadioConfig`] field).
    #[error("invalid radio {what}: {message}")]
    Invalid {
        /// The field.
        what: &'static str,
        /// Why.
        message: String,
    },
    /// A base station position is unusable.
    #[error("radio base station {id}: {message}")]
    BaseStation {
        /// Its id.
        id: usize,
        /// Why (names the position and what is wrong with it).
        message: String,
    },
    /// The scene does not fit the simulator.
    #[error("radio simulation of scene {scene}: {message}")]
    Scene {
        /// Scene name.
        scene: String,
        /// Why.
        message: String,
    },
}

/// Checks the scene-independent parts of a configuration.
pub fn validate_config(cfg: &RadioConfig) -> Result<(), RadioError> {
    let invalid = |what, message: String| Err(RadioError::Invalid { what, message });
    if !(cfg.fc_hz.is_finite() && cfg.fc_hz > 0.0) {
        return invalid("fc_hz", format!("{} Hz must be positive", cfg.fc_hz));
    }
    if !(cfg.bandwidth_hz.is_finite() && cfg.bandwidth_hz > 0.0) {
        return invalid(
            "bandwidth_hz",
            format!("{} Hz must be positive", cfg.bandwidth_hz),
        );
    }
    if cfg.bandwidth_hz >= 2.0 * cfg.fc_hz {
        return invalid(
            "bandwidth_hz",
            format!(
                "{} Hz must be below twice the carrier {} Hz (all subcarriers positive)",
                cfg.bandwidth_hz, cfg.fc_hz
            ),
        );
    }
    if cfg.subcarriers == 0 || cfg.subcarriers > MAX_SUBCARRIERS {
        return invalid(
            "subcarriers",
            format!("{} must be in 1..={MAX_SUBCARRIERS}", cfg.subcarriers),
        );
    }
    if !cfg.snr_db.is_finite() {
        return invalid("snr_db", format!("{} must be finite", cfg.snr_db));
    }
    if cfg.max_order > 2 {
        return invalid("max_order", format!("{} must be 0, 1 or 2", cfg.max_order));
    }
    if !(cfg.speed_of_light.is_finite() && cfg.speed_of_light > 0.0) {
        return invalid(
            "speed_of_light",
            format!("{} m/s must be positive", cfg.speed_of_light),
        );
    }
    if cfg.array.is_empty() || cfg.array.len() > MAX_ANTENNAS {
        return invalid(
            "array",
            format!(
                "{} antennas; must be in 1..={MAX_ANTENNAS}",
                cfg.array.len()
            ),
        );
    }
    for (a, p) in cfg.array.positions_body.iter().enumerate() {
        if !p.iter().all(|v| v.is_finite()) || DVec3::from(*p).length() > 1.0 {
            return invalid(
                "array",
                format!("antenna {a} at {p:?} must be finite and within 1 m of the camera centre"),
            );
        }
    }
    for (i, bs) in cfg.base_stations.iter().enumerate() {
        if bs.id != i {
            return invalid(
                "base_stations",
                format!(
                    "ids must be 0, 1, 2, ... in list order (found id {} at index {i})",
                    bs.id
                ),
            );
        }
        if !bs.position.iter().all(|v| v.is_finite()) {
            return Err(RadioError::BaseStation {
                id: bs.id,
                message: format!("position {:?} must be finite", bs.position),
            });
        }
    }
    Ok(())
}

/// The noise seed derived from a sequence seed: `rng::hash(&[sequence_seed, 0x52AD10]) >> 11`
/// (53 bits, so that every JSON reader holds it exactly).
pub fn default_seed(sequence_seed: u64) -> u64 {
    hash(&[sequence_seed, SEED_STREAM]) >> 11
}

/// The configuration a simulation actually uses: `cfg` validated, the seed fixed (derived from
/// `sequence_seed` when `cfg.seed` is `None`) and the base stations listed (the default one when
/// `cfg.base_stations` is empty), each checked against the scene.
pub fn effective_config(
    scene: &Scene,
    cfg: &RadioConfig,
    sequence_seed: u64,
) -> Result<RadioConfig, RadioError> {
    validate_config(cfg)?;
    let mut out = cfg.clone();
    out.seed = Some(cfg.seed.unwrap_or_else(|| default_seed(sequence_seed)));
    if out.base_stations.is_empty() {
        out.base_stations = vec![BaseStation {
            id: 0,
            position: default_base_station(scene)?,
        }];
    }
    for bs in &out.base_stations {
        check_base_station(scene, bs.position)
            .map_err(|message| RadioError::BaseStation { id: bs.id, message })?;
    }
    Ok(out)
}

//! The radio channel simulator: specular multipath between base stations and the camera (the
//! user equipment, UE) in the analytic room of [`Scene`], by the image method, and the channel
//! frequency response (CFR) that an antenna array on the camera would measure.
//!
//! # Model and conventions
//!
//! - **World frame**: the scene's (right-handed, z up, metres). Base stations (the physical
//!   anchors) are points in it; the room spans [0, Lx] × [0, Ly] × [0, H].
//! - **Body frame**: the camera's OpenCV frame (x right, y down, z forward), origin at the camera
//!   centre. A c2w pose maps body to world: `p_world = R_c2w p_body + t_c2w`. The UE position is
//!   the camera centre `t_c2w`; antenna `a` sits at `t_c2w + R_c2w · positions_body[a]`.
//! - **Reflecting surfaces**: the six room surfaces (floor, ceiling, four walls) in scene order,
//!   each a rectangle on the plane `n · x = offset` (n the inward unit normal) with the
//!   reflection coefficient of its radio material. Furniture does not reflect; it only blocks.
//! - **Virtual anchors** (VAs), per base station: order 0 is the base station itself (the
//!   line-of-sight path, id 0); order 1 is its mirror image in each surface (ids 1..=6, in surface
//!   order); order 2 (if `max_order ≥ 2`) is the mirror of the order-1 VA of surface i in another
//!   surface j ≠ i (ids 7..=36, i major, j minor). `surfaces` lists the surfaces in the order the
//!   wave hits them on its way from the base station to the UE (`[i, j]` for the VA above).
//!   Mirror images in perpendicular surfaces commute, so `[i, j]` and `[j, i]` of perpendicular
//!   walls share one position (a corner reflector); in a box room at most one of the two paths
//!   is valid at a time. Only the 6 pairs of parallel surfaces give distinct positions for the
//!   two orders, so the 30 order-2 VAs have 18 distinct positions.
//! - **Path validity**: the reflection points are back-traced from the UE towards the VA; a path
//!   exists only if every reflection point lies strictly between its segment's ends, on the
//!   surface's rectangle (tolerance [`SURFACE_TOLERANCE`]), and no segment (BS → q1 → … → UE, or
//!   BS → UE for line of sight) is blocked by an object ([`crate::scene::Tracer::occluded`]).
//!   Thin objects (rugs on the floor, paintings on walls) therefore block the reflections off the
//!   surface they cover.
//! - **Distance and delay**: `distance_m = ‖VA − p_UE‖` (the unfolded specular path length) and
//!   `delay_s = distance_m / c`.
//! - **Angle of arrival**, body frame: `u_world` is the unit vector from the UE towards the last
//!   reflection point (towards the base station for line of sight), i.e. the direction the wave
//!   comes from; `u_body = R_c2wᵀ u_world`; azimuth `atan2(u_body.x, u_body.z)` (0 = camera
//!   forward, positive to the right), elevation `asin(−u_body.y)` (positive = up).
//! - **Gain**: `g = (Π reflection coefficients) · c / (4π fc d)`: real and frequency-flat (free
//!   space amplitude at the carrier, no polarisation or angle dependence), stored as `[re, im]`.
//! - **Subcarriers**: `f_n = fc + (n − (N − 1)/2) · B/N`, n = 0..N−1 (spacing B/N; the delay axis
//!   is unambiguous over N/B, 128 ns = 38 m with the defaults: 2 GHz, 256 subcarriers).
//! - **CFR**: `H[a][n] = Σ_p g_p exp(−j 2π f_n (τ_p − u_p,world · r_a,world / c)) + w` (plane
//!   waves across the array), with `r_a,world = R_c2w · positions_body[a]`, and w complex white
//!   Gaussian with `E|w|² = σ²`.
//! - **SNR**: `σ² = (c / (4π fc · 1 m))² / 10^(snr_db/10)`: `snr_db` is the per-sample SNR of a
//!   free-space path at 1 m.
//! - **Noise stream**: the crate's SplitMix64 ([`crate::rng::Rng`]) seeded with `seed` and the
//!   stream `hash(frame, bs index)`, drawn antenna-major, subcarrier-minor, real part first; so
//!   identical inputs give identical bytes whatever the thread order.
//!
//! # Files (under `<seq>/radio/`, see [`RadioDataset::write`])
//!
//! ```text
//! config.json    the effective RadioConfig, noise variance, frequency rule and conventions
//! surfaces.json  the reflecting surfaces: index, name, label, coefficient, plane, corners
//! vas.json       every VA (order 0 = the base station) with the frames in which it is visible
//! paths.json     {"frames": [{"frame", "timestamp", "paths": [...]}]}: the true paths
//! cfr.json       the header of cfr.bin (dimensions, frequencies, noise variance, byte count)
//! cfr.bin        complex64 little-endian (f32 re, f32 im), [frame][bs][antenna][subcarrier]
//! ```

use crate::dataset::write_json;
use crate::files::{FileError, read_text, write_atomic};
use crate::rng::{Rng, hash};
use crate::scene::{Scene, Tracer};
use glam::{DMat3, DMat4, DVec3};
use rayon::prelude::*;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};
use std::path::{Path, PathBuf};

/// Speed of light in vacuum, m/s (the default of [`RadioConfig::speed_of_light`]).
pub const SPEED_OF_LIGHT: f64 = 299_792_458.0;
/// Smallest distance from a base station to any wall, floor, ceiling or object, metres.
pub const MIN_BS_CLEARANCE: f64 = 0.3;
/// Default base station: distance from each of the two walls of its corner, metres (the first
/// try; see [`default_base_station`]).
pub const DEFAULT_BS_INSET: f64 = 0.5;
/// Default base station height as a fraction of the room height.
pub const DEFAULT_BS_HEIGHT_FRACTION: f64 = 0.8;
/// How far (metres) a reflection point may lie outside its surface rectangle and still count.
pub const SURFACE_TOLERANCE: f64 = 1e-6;
/// Largest supported number of subcarriers.
pub const MAX_SUBCARRIERS: usize = 65_536;
/// Largest supported number of antennas.
pub const MAX_ANTENNAS: usize = 4096;
/// Largest CFR (bytes of cfr.bin) a simulation may produce.
pub const MAX_CFR_BYTES: u64 = 4 << 30;
/// `format` of cfr.json.
pub const CFR_FORMAT: &str = "mipslam-cfr";
/// `version` of cfr.json.
pub const CFR_VERSION: u32 = 1;
/// `format` of config.json.
pub const CONFIG_FORMAT: &str = "mipslam-radio-config";
/// `version` of config.json.
pub const CONFIG_VERSION: u32 = 1;
/// Name of the radio folder inside a sequence.
pub const RADIO_DIR: &str = "radio";

/// Stream that derives the default radio seed from the sequence seed.
const SEED_STREAM: u64 = 0x0052_AD10;
/// Subcarriers between exact phasor evaluations in the CFR loop (rotation in between).
const PHASOR_BLOCK: usize = 64;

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

/// A reflecting room surface (one entry of `surfaces.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReflectingSurface {
    /// Index into [`Scene::surfaces`] (and the surface index used by VAs and paths).
    pub index: usize,
    /// Surface name (`floor`, `ceiling`, `wall_x0`, …).
    pub name: String,
    /// Radio material label.
    pub label: String,
    /// Magnitude of the specular reflection coefficient, in [0, 1].
    pub reflection_coefficient: f64,
    /// Unit normal pointing into the room.
    pub normal: [f64; 3],
    /// Plane offset: points x on the surface satisfy `normal · x = offset`.
    pub offset: f64,
    /// The rectangle's corners, counter-clockwise seen from inside the room:
    /// `(c1 − c0) × (c3 − c0)` points along `normal`.
    pub corners: [[f64; 3]; 4],
}

impl ReflectingSurface {
    /// Signed distance of `p` from the plane, positive on the room side.
    pub fn signed_distance(&self, p: DVec3) -> f64 {
        DVec3::from(self.normal).dot(p) - self.offset
    }

    /// The mirror image of `p` in the plane.
    pub fn mirror(&self, p: DVec3) -> DVec3 {
        p - 2.0 * self.signed_distance(p) * DVec3::from(self.normal)
    }

    /// Whether `q` (a point on the plane) lies on the rectangle, up to `tolerance` metres.
    pub fn contains(&self, q: DVec3, tolerance: f64) -> bool {
        let c0 = DVec3::from(self.corners[0]);
        let rel = q - c0;
        [self.corners[1], self.corners[3]].iter().all(|c| {
            let e = DVec3::from(*c) - c0;
            let len = e.length();
            let s = rel.dot(e) / len;
            s >= -tolerance && s <= len + tolerance
        })
    }
}

/// The reflecting surfaces of `scene`: its six room surfaces, each the room-sized rectangle on
/// its (axis-aligned) plane, with its radio material.
pub fn reflecting_surfaces(scene: &Scene) -> Result<Vec<ReflectingSurface>, RadioError> {
    let e = scene.extent();
    scene
        .surfaces
        .iter()
        .enumerate()
        .map(|(index, s)| {
            let n = DVec3::from(s.normal);
            let axis = (0..3).find(|&k| (n[k].abs() - 1.0).abs() < 1e-9);
            let Some(k) = axis.filter(|&k| (n - n[k] * unit(k)).length() < 1e-9) else {
                return Err(RadioError::Scene {
                    scene: scene.name.clone(),
                    message: format!(
                        "surface {} has normal {:?}; only axis-aligned rooms are supported",
                        s.name, s.normal
                    ),
                });
            };
            let (u, w) = ((k + 1) % 3, (k + 2) % 3);
            let v = s.offset / n[k];
            let corner = |a: f64, b: f64| {
                let mut c = [0.0; 3];
                c[k] = v;
                c[u] = a;
                c[w] = b;
                c
            };
            let (lu, lw) = (e[u], e[w]);
            // e_u × e_w = e_k: counter-clockwise in (u, w) faces +e_k.
            let corners = if n[k] > 0.0 {
                [
                    corner(0.0, 0.0),
                    corner(lu, 0.0),
                    corner(lu, lw),
                    corner(0.0, lw),
                ]
            } else {
                [
                    corner(0.0, 0.0),
                    corner(0.0, lw),
                    corner(lu, lw),
                    corner(lu, 0.0),
                ]
            };
            Ok(ReflectingSurface {
                index,
                name: s.name.clone(),
                label: s.material.radio.label.clone(),
                reflection_coefficient: s.material.radio.reflection_coefficient,
                normal: s.normal,
                offset: s.offset,
                corners,
            })
        })
        .collect()
}

fn unit(k: usize) -> DVec3 {
    let mut v = DVec3::ZERO;
    v[k] = 1.0;
    v
}

/// A virtual anchor (one entry of `vas.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VirtualAnchor {
    /// Base station id.
    pub bs: usize,
    /// VA id within its base station: 0 for the base station itself, then order 1 in surface
    /// order, then order 2 (first surface major, second minor).
    pub id: usize,
    /// Reflection order (0 = line of sight).
    pub order: usize,
    /// Surface indices in the order the wave hits them from the base station to the UE.
    pub surfaces: Vec<usize>,
    /// World position, metres.
    pub position: [f64; 3],
    /// Number of frames in which this VA's path is valid (0 until a simulation counts them).
    pub visible_frames: usize,
}

/// The VAs of base station `bs` up to `max_order` (see [`VirtualAnchor::id`] for the order).
pub fn virtual_anchors(
    bs: &BaseStation,
    surfaces: &[ReflectingSurface],
    max_order: usize,
) -> Vec<VirtualAnchor> {
    let p = DVec3::from(bs.position);
    let mut out = vec![VirtualAnchor {
        bs: bs.id,
        id: 0,
        order: 0,
        surfaces: Vec::new(),
        position: bs.position,
        visible_frames: 0,
    }];
    if max_order >= 1 {
        for s in surfaces {
            out.push(VirtualAnchor {
                bs: bs.id,
                id: out.len(),
                order: 1,
                surfaces: vec![s.index],
                position: s.mirror(p).to_array(),
                visible_frames: 0,
            });
        }
    }
    if max_order >= 2 {
        for (i, si) in surfaces.iter().enumerate() {
            let first = si.mirror(p);
            for (j, sj) in surfaces.iter().enumerate() {
                if i == j {
                    continue;
                }
                out.push(VirtualAnchor {
                    bs: bs.id,
                    id: out.len(),
                    order: 2,
                    surfaces: vec![si.index, sj.index],
                    position: sj.mirror(first).to_array(),
                    visible_frames: 0,
                });
            }
        }
    }
    out
}

/// One specular path at one frame (an entry of `paths.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RadioPath {
    /// Base station id.
    pub bs: usize,
    /// VA id within the base station.
    pub va: usize,
    /// Reflection order.
    pub order: usize,
    /// Surface indices in the order the wave hits them.
    pub surfaces: Vec<usize>,
    /// The VA's world position, metres.
    pub va_position: [f64; 3],
    /// Reflection points in the order the wave hits them (BS side first), metres.
    pub reflection_points: Vec<[f64; 3]>,
    /// Path length ‖VA − p_UE‖, metres.
    pub distance_m: f64,
    /// Delay distance / c, seconds.
    pub delay_s: f64,
    /// Azimuth of arrival in the body frame, `atan2(u.x, u.z)`, radians (0 forward, + right).
    pub aoa_azimuth_rad: f64,
    /// Elevation of arrival in the body frame, `asin(−u.y)`, radians (+ up).
    pub aoa_elevation_rad: f64,
    /// Unit vector from the UE towards where the wave comes from (last reflection point or the
    /// base station), world frame.
    pub arrival_direction_world: [f64; 3],
    /// Complex amplitude `[re, im]` (real: Π reflection coefficients · c / (4π fc d)).
    pub gain: [f64; 2],
}

/// The true paths of one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FramePaths {
    /// Frame index.
    pub frame: usize,
    /// Timestamp, seconds (frame / fps, as in groundtruth.txt).
    pub timestamp: f64,
    /// Valid paths, base station major, VA id minor.
    pub paths: Vec<RadioPath>,
}

/// `paths.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PathsFile {
    /// One entry per frame.
    pub frames: Vec<FramePaths>,
}

/// Back-traces the reflection points of `va` (of the base station at `bs`) seen from `ue`;
/// `None` when the path is geometrically invalid or blocked (see the module doc).
pub fn trace_path(
    tracer: &Tracer<'_>,
    surfaces: &[ReflectingSurface],
    va: &VirtualAnchor,
    bs: DVec3,
    ue: DVec3,
) -> Option<Vec<DVec3>> {
    // images[k]: the source mirrored in the first k surfaces (images[order] is the VA).
    let mut images = Vec::with_capacity(va.order + 1);
    images.push(bs);
    for &s in &va.surfaces {
        let last = images[images.len() - 1];
        images.push(surfaces.get(s)?.mirror(last));
    }
    let mut points = Vec::with_capacity(va.order);
    let mut from = ue;
    for k in (0..va.order).rev() {
        let s = surfaces.get(va.surfaces[k])?;
        let target = images[k + 1];
        let (da, db) = (s.signed_distance(from), s.signed_distance(target));
        if !(da > 0.0 && db < 0.0) {
            return None;
        }
        let t = da / (da - db);
        if !(t > 1e-9 && t < 1.0 - 1e-9) {
            return None;
        }
        let q = from + (target - from) * t;
        if !s.contains(q, SURFACE_TOLERANCE) {
            return None;
        }
        points.push(q);
        from = q;
    }
    points.reverse();
    let mut prev = bs;
    for &q in points.iter().chain(std::iter::once(&ue)) {
        if tracer.occluded(prev, q) {
            return None;
        }
        prev = q;
    }
    Some(points)
}

/// The valid paths of every VA in `vas` (`bs_positions[bs id]` the base stations) for a UE with
/// pose `c2w`, in the order of `vas`.
pub fn trace_paths(
    tracer: &Tracer<'_>,
    surfaces: &[ReflectingSurface],
    vas: &[VirtualAnchor],
    bs_positions: &[[f64; 3]],
    c2w: &DMat4,
    cfg: &RadioConfig,
) -> Vec<RadioPath> {
    let rot = DMat3::from_mat4(*c2w);
    let ue = c2w.w_axis.truncate();
    let c = cfg.speed_of_light;
    vas.iter()
        .filter_map(|va| {
            let bs = DVec3::from(*bs_positions.get(va.bs)?);
            let points = trace_path(tracer, surfaces, va, bs, ue)?;
            let vp = DVec3::from(va.position);
            let distance = (vp - ue).length();
            let towards = points.last().copied().unwrap_or(bs) - ue;
            if distance < 1e-6 || towards.length() < 1e-9 {
                return None;
            }
            let u = towards.normalize();
            let ub = rot.transpose() * u;
            let coefficient: f64 = va
                .surfaces
                .iter()
                .map(|&s| surfaces[s].reflection_coefficient)
                .product();
            let gain = coefficient * c / (4.0 * PI * cfg.fc_hz * distance);
            Some(RadioPath {
                bs: va.bs,
                va: va.id,
                order: va.order,
                surfaces: va.surfaces.clone(),
                va_position: va.position,
                reflection_points: points.iter().map(|p| p.to_array()).collect(),
                distance_m: distance,
                delay_s: distance / c,
                aoa_azimuth_rad: ub.x.atan2(ub.z),
                aoa_elevation_rad: (-ub.y).clamp(-1.0, 1.0).asin(),
                arrival_direction_world: u.to_array(),
                gain: [gain, 0.0],
            })
        })
        .collect()
}

fn cmul(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0]]
}

/// `exp(−j 2π x)`, with x reduced to its fractional part first for accuracy.
fn cis_neg_cycles(x: f64) -> [f64; 2] {
    let (s, c) = (-TAU * (x - x.floor())).sin_cos();
    [c, s]
}

/// The CFR of base station `bs` at a UE with pose `c2w`: antenna-major, subcarrier-minor
/// (`antennas × subcarriers` values), from the paths of `paths` whose `bs` matches. With
/// `noise = Some(rng)` complex white Gaussian noise of variance [`RadioConfig::noise_variance`]
/// is added (real part first, antenna-major, subcarrier-minor); `None` gives the noise-free CFR.
pub fn channel_response(
    cfg: &RadioConfig,
    c2w: &DMat4,
    paths: &[RadioPath],
    bs: usize,
    noise: Option<&mut Rng>,
) -> Vec<[f32; 2]> {
    let n = cfg.subcarriers;
    let rot = DMat3::from_mat4(*c2w);
    let (f0, df) = (cfg.first_frequency(), cfg.subcarrier_spacing());
    let c = cfg.speed_of_light;
    let mut acc = vec![[0.0f64; 2]; cfg.array.len() * n];
    for (a, r) in cfg.array.positions_body.iter().enumerate() {
        let r = rot * DVec3::from(*r);
        let row = &mut acc[a * n..(a + 1) * n];
        for p in paths.iter().filter(|p| p.bs == bs) {
            let tau = p.delay_s - DVec3::from(p.arrival_direction_world).dot(r) / c;
            let step = cis_neg_cycles(df * tau);
            // Exact phasor every PHASOR_BLOCK subcarriers, rotated by `step` in between.
            for (b, block) in row.chunks_mut(PHASOR_BLOCK).enumerate() {
                let k = b * PHASOR_BLOCK;
                let mut z = cmul(p.gain, cis_neg_cycles((f0 + k as f64 * df) * tau));
                for h in block {
                    h[0] += z[0];
                    h[1] += z[1];
                    z = cmul(z, step);
                }
            }
        }
    }
    if let Some(rng) = noise {
        let sigma = (cfg.noise_variance() / 2.0).sqrt();
        for h in &mut acc {
            h[0] += sigma * rng.normal();
            h[1] += sigma * rng.normal();
        }
    }
    acc.iter().map(|h| [h[0] as f32, h[1] as f32]).collect()
}

/// `cfr.json`: the header of `cfr.bin`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CfrHeader {
    /// Always [`CFR_FORMAT`].
    pub format: String,
    /// Always [`CFR_VERSION`].
    pub version: u32,
    /// `complex64-le (f32 re, f32 im)`.
    pub dtype: String,
    /// `[frame][bs][antenna][subcarrier]` (subcarrier fastest).
    pub layout: String,
    /// Number of frames.
    pub frames: usize,
    /// Number of base stations.
    pub base_stations: usize,
    /// Number of antennas.
    pub antennas: usize,
    /// Number of subcarriers.
    pub subcarriers: usize,
    /// Carrier frequency, Hz.
    pub fc_hz: f64,
    /// Bandwidth, Hz.
    pub bandwidth_hz: f64,
    /// B/N, Hz.
    pub subcarrier_spacing_hz: f64,
    /// Frequency of subcarrier 0, Hz.
    pub first_frequency_hz: f64,
    /// Noise variance per complex sample.
    pub noise_variance: f64,
    /// Size of cfr.bin: frames × base_stations × antennas × subcarriers × 8.
    pub bytes: u64,
}

/// The conventions written into `config.json`, as sentences.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Conventions {
    /// Subcarrier frequencies.
    pub frequencies: String,
    /// The CFR model.
    pub cfr: String,
    /// What snr_db means.
    pub snr: String,
    /// The body frame and the antenna positions.
    pub body_frame: String,
    /// The angle of arrival.
    pub aoa: String,
    /// Path gains.
    pub gain: String,
    /// When a path exists.
    pub validity: String,
    /// VA ids.
    pub va_ids: String,
    /// The noise generator.
    pub noise: String,
}

impl Default for Conventions {
    fn default() -> Self {
        Self {
            frequencies: "f_n = fc + (n - (N-1)/2) * B/N, n = 0..N-1".into(),
            cfr: "H[a][n] = sum_p g_p exp(-j 2 pi f_n (tau_p - u_p . r_a / c)) + w, u_p the \
                  world arrival direction, r_a = R_c2w positions_body[a]"
                .into(),
            snr: "noise variance per complex sample = (c / (4 pi fc 1 m))^2 / 10^(snr_db/10): \
                  snr_db is the per-sample SNR of a free-space path at 1 m"
                .into(),
            body_frame: "OpenCV camera frame (x right, y down, z forward), origin at the camera \
                         centre (the UE position); r_world = R_c2w r_body"
                .into(),
            aoa: "u = unit vector from the UE towards the last reflection point (the base \
                  station for line of sight), u_body = R_c2w^T u; azimuth = atan2(u_body.x, \
                  u_body.z) (0 = forward, + right), elevation = asin(-u_body.y) (+ up)"
                .into(),
            gain: "g = (product of reflection coefficients) * c / (4 pi fc d), real, \
                   frequency-flat; d = |VA - p_UE|, delay = d / c"
                .into(),
            validity: "image method; each reflection point strictly inside its segment and on \
                       its surface rectangle (tolerance 1e-6 m); no segment blocked by an object"
                .into(),
            va_ids: "per base station: 0 = the base station (LOS), 1..=S order 1 in surface \
                     order, then order 2 [i, j] (i != j) with i major, j minor"
                .into(),
            noise: "complex white Gaussian, SplitMix64 seeded with (seed, hash(frame, bs)), \
                    antenna-major, subcarrier-minor, real part first"
                .into(),
        }
    }
}

/// `config.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RadioConfigFile {
    /// Always [`CONFIG_FORMAT`].
    pub format: String,
    /// Always [`CONFIG_VERSION`].
    pub version: u32,
    /// The effective configuration (seed and base stations filled in).
    pub config: RadioConfig,
    /// Noise variance per complex CFR sample.
    pub noise_variance: f64,
    /// Carrier wavelength, metres.
    pub wavelength_m: f64,
    /// B/N, Hz.
    pub subcarrier_spacing_hz: f64,
    /// Frequency of subcarrier 0, Hz.
    pub first_frequency_hz: f64,
    /// The conventions, as sentences.
    pub conventions: Conventions,
}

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

fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T, FileError> {
    let text = read_text(path)?;
    serde_json::from_str(&text).map_err(|e| FileError::format(path, Some(e.line()), e.to_string()))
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

    /// The header of cfr.bin.
    pub fn cfr_header(&self) -> CfrHeader {
        let c = &self.config;
        CfrHeader {
            format: CFR_FORMAT.into(),
            version: CFR_VERSION,
            dtype: "complex64-le (f32 re, f32 im)".into(),
            layout: "[frame][bs][antenna][subcarrier]".into(),
            frames: self.num_frames(),
            base_stations: self.num_base_stations(),
            antennas: self.num_antennas(),
            subcarriers: self.num_subcarriers(),
            fc_hz: c.fc_hz,
            bandwidth_hz: c.bandwidth_hz,
            subcarrier_spacing_hz: c.subcarrier_spacing(),
            first_frequency_hz: c.first_frequency(),
            noise_variance: self.noise_variance,
            bytes: self.cfr.len() as u64 * 8,
        }
    }

    /// Writes the radio folder `<seq_dir>/radio/` (each file atomically): config.json,
    /// surfaces.json, vas.json, paths.json, cfr.json and cfr.bin.
    pub fn write(&self, seq_dir: &Path) -> Result<(), FileError> {
        let dir = seq_dir.join(RADIO_DIR);
        std::fs::create_dir_all(&dir).map_err(|e| FileError::io(&dir, e))?;
        let c = &self.config;
        let config = RadioConfigFile {
            format: CONFIG_FORMAT.into(),
            version: CONFIG_VERSION,
            config: c.clone(),
            noise_variance: self.noise_variance,
            wavelength_m: c.wavelength(),
            subcarrier_spacing_hz: c.subcarrier_spacing(),
            first_frequency_hz: c.first_frequency(),
            conventions: Conventions::default(),
        };
        write_json(&dir.join("config.json"), &config)?;
        write_json(&dir.join("surfaces.json"), &self.surfaces)?;
        write_json(&dir.join("vas.json"), &self.vas)?;
        // Serialised by reference: the path lists can be large.
        #[derive(Serialize)]
        struct PathsRef<'a> {
            frames: &'a [FramePaths],
        }
        write_json(
            &dir.join("paths.json"),
            &PathsRef {
                frames: &self.frames,
            },
        )?;
        write_json(&dir.join("cfr.json"), &self.cfr_header())?;
        let mut bin = Vec::with_capacity(self.cfr.len() * 8);
        for h in &self.cfr {
            bin.extend_from_slice(&h[0].to_le_bytes());
            bin.extend_from_slice(&h[1].to_le_bytes());
        }
        write_atomic(&dir.join("cfr.bin"), &bin)
    }

    /// Reads `<seq_dir>/radio/`. Errors name the file: a missing file, bad JSON (with its line),
    /// a header that disagrees with config.json or paths.json, or a cfr.bin whose size is not
    /// the one cfr.json states.
    pub fn read(seq_dir: &Path) -> Result<RadioDataset, FileError> {
        let dir = seq_dir.join(RADIO_DIR);
        let path = |name: &str| -> PathBuf { dir.join(name) };
        let config_path = path("config.json");
        let file: RadioConfigFile = read_json(&config_path)?;
        if file.format != CONFIG_FORMAT || file.version != CONFIG_VERSION {
            return Err(FileError::format(
                &config_path,
                None,
                format!(
                    "format {:?} version {} is not {CONFIG_FORMAT:?} version {CONFIG_VERSION}",
                    file.format, file.version
                ),
            ));
        }
        validate_config(&file.config)
            .map_err(|e| FileError::format(&config_path, None, e.to_string()))?;
        let config = file.config;
        let surfaces: Vec<ReflectingSurface> = read_json(&path("surfaces.json"))?;
        let vas: Vec<VirtualAnchor> = read_json(&path("vas.json"))?;
        let paths: PathsFile = read_json(&path("paths.json"))?;
        let header_path = path("cfr.json");
        let header: CfrHeader = read_json(&header_path)?;
        if header.format != CFR_FORMAT || header.version != CFR_VERSION {
            return Err(FileError::format(
                &header_path,
                None,
                format!(
                    "format {:?} version {} is not {CFR_FORMAT:?} version {CFR_VERSION}",
                    header.format, header.version
                ),
            ));
        }
        let expect = [
            ("frames", header.frames, paths.frames.len(), "paths.json"),
            (
                "base_stations",
                header.base_stations,
                config.base_stations.len(),
                "config.json",
            ),
            (
                "antennas",
                header.antennas,
                config.array.len(),
                "config.json",
            ),
            (
                "subcarriers",
                header.subcarriers,
                config.subcarriers,
                "config.json",
            ),
        ];
        for (what, have, want, other) in expect {
            if have != want {
                return Err(FileError::format(
                    &header_path,
                    None,
                    format!("{what} = {have} but {other} has {want}"),
                ));
            }
        }
        let samples = header
            .frames
            .checked_mul(header.base_stations)
            .and_then(|v| v.checked_mul(header.antennas))
            .and_then(|v| v.checked_mul(header.subcarriers))
            .filter(|v| v.checked_mul(8).is_some())
            .ok_or_else(|| {
                FileError::format(
                    &header_path,
                    None,
                    "frames x base_stations x antennas x subcarriers x 8 overflows",
                )
            })?;
        if header.bytes != samples as u64 * 8 {
            return Err(FileError::format(
                &header_path,
                None,
                format!(
                    "bytes = {} but frames x base_stations x antennas x subcarriers x 8 = {}",
                    header.bytes,
                    samples as u64 * 8
                ),
            ));
        }
        let bin_path = path("cfr.bin");
        let bin = std::fs::read(&bin_path).map_err(|e| FileError::io(&bin_path, e))?;
        if bin.len() as u64 != header.bytes {
            return Err(FileError::format(
                &bin_path,
                None,
                format!(
                    "has {} bytes but cfr.json says {} ({} frames x {} base stations x {} \
                     antennas x {} subcarriers x 8); the file is truncated or does not belong \
                     to this header",
                    bin.len(),
                    header.bytes,
                    header.frames,
                    header.base_stations,
                    header.antennas,
                    header.subcarriers
                ),
            ));
        }
        let f32_at = |k: usize| f32::from_le_bytes([bin[k], bin[k + 1], bin[k + 2], bin[k + 3]]);
        let cfr = (0..samples)
            .map(|s| [f32_at(8 * s), f32_at(8 * s + 4)])
            .collect();
        Ok(RadioDataset {
            config,
            noise_variance: header.noise_variance,
            surfaces,
            vas,
            frames: paths.frames,
            cfr,
        })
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

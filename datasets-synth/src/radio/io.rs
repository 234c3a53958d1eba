//! The files of the radio folder `<seq>/radio/`: their serialised records ([`CfrHeader`],
//! [`RadioConfigFile`] with its [`Conventions`]), and [`RadioDataset::write`] /
//! [`RadioDataset::read`] with the consistency checks between the files.

use super::{
    FramePaths, PathsFile, RadioConfig, RadioDataset, ReflectingSurface, VirtualAnchor,
    validate_config,
};
use crate::dataset::write_json;
use crate::files::{FileError, read_text, write_atomic};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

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

fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T, FileError> {
    let text = read_text(path)?;
    serde_json::from_str(&text).map_err(|e| FileError::format(path, Some(e.line()), e.to_string()))
}

impl RadioDataset {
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
        let config = read_config(&path("config.json"))?;
        let surfaces: Vec<ReflectingSurface> = read_json(&path("surfaces.json"))?;
        let vas: Vec<VirtualAnchor> = read_json(&path("vas.json"))?;
        let paths: PathsFile = read_json(&path("paths.json"))?;
        let (header, samples) = read_cfr_header(&path("cfr.json"), &config, paths.frames.len())?;
        let cfr = read_cfr_bin(&path("cfr.bin"), &header, samples)?;
        Ok(RadioDataset {
            config,
            noise_variance: header.noise_variance,
            surfaces,
            vas,
            frames: paths.frames,
            cfr,
        })
    }
}

/// Reads config.json: its format and version checked, its configuration validated.
fn read_config(config_path: &Path) -> Result<RadioConfig, FileError> {
    let file: RadioConfigFile = read_json(config_path)?;
    if file.format != CONFIG_FORMAT || file.version != CONFIG_VERSION {
        return Err(FileError::format(
            config_path,
            None,
            format!(
                "format {:?} version {} is not {CONFIG_FORMAT:?} version {CONFIG_VERSION}",
                file.format, file.version
            ),
        ));
    }
    validate_config(&file.config)
        .map_err(|e| FileError::format(config_path, None, e.to_string()))?;
    Ok(file.config)
}

/// Reads cfr.json and checks it against config.json and the `frames` of paths.json; returns it
/// with its number of complex samples.
fn read_cfr_header(
    header_path: &Path,
    config: &RadioConfig,
    frames: usize,
) -> Result<(CfrHeader, usize), FileError> {
    let header: CfrHeader = read_json(header_path)?;
    if header.format != CFR_FORMAT || header.version != CFR_VERSION {
        return Err(FileError::format(
            header_path,
            None,
            format!(
                "format {:?} version {} is not {CFR_FORMAT:?} version {CFR_VERSION}",
                header.format, header.version
            ),
        ));
    }
    let expect = [
        ("frames", header.frames, frames, "paths.json"),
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
                header_path,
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
                header_path,
                None,
                "frames x base_stations x antennas x subcarriers x 8 overflows",
            )
        })?;
    if header.bytes != samples as u64 * 8 {
        return Err(FileError::format(
            header_path,
            None,
            format!(
                "bytes = {} but frames x base_stations x antennas x subcarriers x 8 = {}",
                header.bytes,
                samples as u64 * 8
            ),
        ));
    }
    Ok((header, samples))
}

/// Reads cfr.bin, checks its size against `header` and decodes its `samples` complex values.
fn read_cfr_bin(
    bin_path: &Path,
    header: &CfrHeader,
    samples: usize,
) -> Result<Vec<[f32; 2]>, FileError> {
    let bin = std::fs::read(bin_path).map_err(|e| FileError::io(bin_path, e))?;
    if bin.len() as u64 != header.bytes {
        return Err(FileError::format(
            bin_path,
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
    Ok((0..samples)
        .map(|s| [f32_at(8 * s), f32_at(8 * s + 4)])
        .collect())
}

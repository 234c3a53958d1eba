//! Multipath-component measurements: what the extractor produces and the BP filter consumes,
//! and their JSON file format, so that measurements from other simulators can be fed in.
//!
//! ```json
//! {
//!   "format": "mipslam-radio-measurements",
//!   "version": 1,
//!   "dimension": 3,
//!   "anchors": [ { "id": 0, "position": [1.2, 0.8, 2.2] } ],
//!   "frames": [
//!     { "frame": 0, "timestamp": 0.0, "orientation": [0.0, 0.0, 0.0, 1.0],
//!       "measurements": [
//!         { "pa": 0, "distance": 3.41, "var_distance": 1e-4,
//!           "az": 0.12, "el": -0.05, "var_az": 1e-4, "var_el": 1e-4, "amplitude": 2.1e-3 } ] } ]
//! }
//! ```
//!
//! - `dimension` 2: positions are `[x, y]` (or `[x, y, 0]`), measurements are ranges only.
//!   `dimension` 3: positions `[x, y, z]`; measurements may carry an angle of arrival.
//! - `anchors` are the physical anchors (base stations), `pa` refers to their `id`.
//! - `distance` is c·τ in metres (≥ 0), `var_distance` its variance in m².
//! - `az`, `el` (radians) are the angle of arrival in the receiver's body frame: with the body
//!   frame of a camera (x right, y down, z forward) and u the unit vector from the receiver
//!   towards where the wave comes from, `az = atan2(u.x, u.z)` (0 = forward, positive to the
//!   right) and `el = asin(-u.y)` (positive up). `var_az`, `var_el` in rad². Give all four or
//!   none.
//! - `orientation` is the body-to-world rotation of the receiver as a unit quaternion
//!   `[qx, qy, qz, qw]` (the rotation part of a camera's c2w pose); required when a frame has
//!   angle measurements.
//! - A frame with an empty `measurements` list is valid: every path was missed.

use glam::{DMat3, DQuat, DVec3};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The `format` string of a measurement file.
pub const FORMAT: &str = "mipslam-radio-measurements";

/// Angle of arrival in the body frame, with variances.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Aoa {
    /// Azimuth, radians (see the module doc for the convention).
    pub az: f64,
    /// Elevation, radians.
    pub el: f64,
    /// Variance of `az`, rad².
    pub var_az: f64,
    /// Variance of `el`, rad².
    pub var_el: f64,
}

/// One multipath component measured towards one physical anchor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Index of the physical anchor (position in [`Measurements::anchors`]).
    pub pa: usize,
    /// c·τ, metres.
    pub distance: f64,
    /// Variance of `distance`, m².
    pub var_distance: f64,
    /// Angle of arrival, when measured.
    pub aoa: Option<Aoa>,
    /// Linear amplitude |α| (informative only).
    pub amplitude: Option<f64>,
}

/// The measurements of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Frame index in the sequence.
    pub frame: usize,
    /// Seconds.
    pub timestamp: f64,
    /// Body-to-world rotation, when known.
    pub orientation: Option<DQuat>,
    /// All components of all anchors.
    pub measurements: Vec<Measurement>,
}

/// A physical anchor (base station).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    /// Identifier used by the file's `pa` fields.
    pub id: usize,
    /// Position, metres (z = 0 in 2D).
    pub position: DVec3,
}

/// A whole measurement set.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurements {
    /// 2 or 3.
    pub dimension: usize,
    /// Physical anchors.
    pub anchors: Vec<Anchor>,
    /// Frames in time order.
    pub frames: Vec<Frame>,
}

/// Why a measurement file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum MeasurementError {
    /// The file could not be read.
    #[error("{path}: {cause}")]
    Io {
        /// File.
        path: PathBuf,
        /// Cause (in the message, so not also a `source`: a printed chain would repeat it).
        cause: std::io::Error,
    },
    /// The JSON does not parse into the format (serde names line and column).
    #[error("{path}: {message}")]
    Json {
        /// File.
        path: PathBuf,
        /// Parser message with line and column.
        message: String,
    },
    /// A value is missing or out of range.
    #[error("{path}: {location}: {message}")]
    Invalid {
        /// File.
        path: PathBuf,
        /// `frame N, measurement M` or the top-level field.
        location: String,
        /// What is wrong.
        message: String,
    },
}

#[derive(Debug, Serialize, Deserialize)]
struct RawFile {
    format: String,
    version: u32,
    dimension: usize,
    anchors: Vec<RawAnchor>,
    frames: Vec<RawFrame>,
}

#[derive(Debug, Serialize, Deserialize)]
struct RawAnchor {
    id: usize,
    position: Vec<Option<f64>>,
}

#[derive(Debug, Serialize, Deserialize)]
struct RawFrame {
    frame: usize,
    timestamp: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    orientation: Option<Vec<Option<f64>>>,
    measurements: Vec<RawMeasurement>,
}

#[derive(Debug, Serialize, Deserialize)]
struct RawMeasurement {
    pa: usize,
    distance: Option<f64>,
    var_distance: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    az: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    el: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    var_az: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    var_el: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    amplitude: Option<f64>,
}

fn finite(path: &Path, loc: &str, name: &str, v: Option<f64>) -> Result<f64, MeasurementError> {
    match v {
        Some(x) if x.is_finite() => Ok(x),
        Some(x) => Err(invalid(path, loc, format!("{name} is {x}"))),
        None => Err(invalid(
            path,
            loc,
            format!("{name} is missing or null (NaN?)"),
        )),
    }
}

fn invalid(path: &Path, loc: &str, message: String) -> MeasurementError {
    MeasurementError::Invalid {
        path: path.to_path_buf(),
        location: loc.to_string(),
        message,
    }
}

impl Measurements {
    /// Reads and validates a measurement file.
    pub fn read(path: &Path) -> Result<Self, MeasurementError> {
        let text = std::fs::read_to_string(path).map_err(|source| MeasurementError::Io {
            path: path.to_path_buf(),
            cause: source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses and validates the text of a measurement file (`path` only names it in errors).
    pub fn parse(text: &str, path: &Path) -> Result<Self, MeasurementError> {
        let raw: RawFile = serde_json::from_str(text).map_err(|e| MeasurementError::Json {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        check_header(&raw, path)?;
        let anchors = parse_anchors(&raw, path)?;
        let mut frames = Vec::with_capacity(raw.frames.len());
        let mut last_t = f64::NEG_INFINITY;
        for f in &raw.frames {
            let floc = format!("frame {}", f.frame);
            let timestamp = finite(path, &floc, "timestamp", f.timestamp)?;
            if timestamp < last_t {
                return Err(invalid(path, &floc, "timestamps go backwards".into()));
            }
            last_t = timestamp;
            let orientation = parse_orientation(f.orientation.as_deref(), path, &floc)?;
            let mut measurements = Vec::with_capacity(f.measurements.len());
            for (j, m) in f.measurements.iter().enumerate() {
                let loc = format!("frame {}, measurement {j}", f.frame);
                let has_orientation = orientation.is_some();
                let ctx = MeasurementCtx {
                    path,
                    loc: &loc,
                    dimension: raw.dimension,
                    has_orientation,
                };
                measurements.push(ctx.parse(m, &anchors)?);
            }
            frames.push(Frame {
                frame: f.frame,
                timestamp,
                orientation,
                measurements,
            });
        }
        Ok(Self {
            dimension: raw.dimension,
            anchors,
            frames,
        })
    }

    /// The file text (pretty JSON). Radio writes no files: the caller stores it (the
    /// command-line program through its atomic writer).
    pub fn to_json(&self) -> String {
        let raw = RawFile {
            format: FORMAT.into(),
            version: 1,
            dimension: self.dimension,
            anchors: self
                .anchors
                .iter()
                .map(|a| RawAnchor {
                    id: a.id,
                    position: a.position.to_array()[..self.dimension]
                        .iter()
                        .map(|&v| Some(v))
                        .collect(),
                })
                .collect(),
            frames: self
                .frames
                .iter()
                .map(|f| RawFrame {
                    frame: f.frame,
                    timestamp: Some(f.timestamp),
                    orientation: f
                        .orientation
                        .map(|q| q.to_array().iter().map(|&v| Some(v)).collect()),
                    measurements: f
                        .measurements
                        .iter()
                        .map(|m| RawMeasurement {
                            pa: self.anchors[m.pa].id,
                            distance: Some(m.distance),
                            var_distance: Some(m.var_distance),
                            az: m.aoa.map(|a| a.az),
                            el: m.aoa.map(|a| a.el),
                            var_az: m.aoa.map(|a| a.var_az),
                            var_el: m.aoa.map(|a| a.var_el),
                            amplitude: m.amplitude,
                        })
                        .collect(),
                })
                .collect(),
        };
        serde_json::to_string_pretty(&raw).unwrap_or_default()
    }
}

/// Refuses a file whose format, version or dimension is not this one, or without anchors.
fn check_header(raw: &RawFile, path: &Path) -> Result<(), MeasurementError> {
    if raw.format != FORMAT {
        return Err(invalid(
            path,
            "format",
            format!("is {:?}, expected {FORMAT:?}", raw.format),
        ));
    }
    if raw.version != 1 {
        return Err(invalid(
            path,
            "version",
            format!("{} is not supported (1)", raw.version),
        ));
    }
    if raw.dimension != 2 && raw.dimension != 3 {
        return Err(invalid(
            path,
            "dimension",
            format!("{} (must be 2 or 3)", raw.dimension),
        ));
    }
    if raw.anchors.is_empty() {
        return Err(invalid(path, "anchors", "no physical anchor".into()));
    }
    Ok(())
}

/// The physical anchors: finite positions of the file's dimension (or 3), distinct ids.
fn parse_anchors(raw: &RawFile, path: &Path) -> Result<Vec<Anchor>, MeasurementError> {
    let mut anchors = Vec::new();
    for (i, a) in raw.anchors.iter().enumerate() {
        let loc = format!("anchor {i}");
        if a.position.len() != raw.dimension && a.position.len() != 3 {
            return Err(invalid(
                path,
                &loc,
                format!("position has {} components", a.position.len()),
            ));
        }
        let mut p = [0.0; 3];
        for (k, v) in a.position.iter().enumerate() {
            p[k] = finite(path, &loc, "position", *v)?;
        }
        if anchors.iter().any(|b: &Anchor| b.id == a.id) {
            return Err(invalid(path, &loc, format!("duplicate id {}", a.id)));
        }
        anchors.push(Anchor {
            id: a.id,
            position: DVec3::from(p),
        });
    }
    Ok(anchors)
}

/// A frame's orientation: 4 finite numbers of norm within 10 % of 1, normalised.
fn parse_orientation(
    q: Option<&[Option<f64>]>,
    path: &Path,
    floc: &str,
) -> Result<Option<DQuat>, MeasurementError> {
    let Some(q) = q else {
        return Ok(None);
    };
    if q.len() != 4 {
        return Err(invalid(path, floc, "orientation needs 4 numbers".into()));
    }
    let mut v = [0.0; 4];
    for k in 0..4 {
        v[k] = finite(path, floc, "orientation", q[k])?;
    }
    let q = DQuat::from_array(v);
    let n = q.length();
    if !(0.9..1.1).contains(&n) {
        return Err(invalid(
            path,
            floc,
            format!("orientation quaternion has norm {n}"),
        ));
    }
    Ok(Some(if (n - 1.0).abs() > 1e-12 {
        q.normalize()
    } else {
        q
    }))
}

/// Where one measurement sits (for its errors) and what its frame allows.
struct MeasurementCtx<'a> {
    path: &'a Path,
    loc: &'a str,
    dimension: usize,
    has_orientation: bool,
}

impl MeasurementCtx<'_> {
    /// One measurement: a known anchor id, a finite non-negative distance with a positive
    /// variance, all four angle fields or none, a finite amplitude when given.
    fn parse(
        &self,
        m: &RawMeasurement,
        anchors: &[Anchor],
    ) -> Result<Measurement, MeasurementError> {
        let (path, loc) = (self.path, self.loc);
        let pa = anchors.iter().position(|a| a.id == m.pa).ok_or_else(|| {
            let ids: Vec<String> = anchors.iter().map(|a| a.id.to_string()).collect();
            invalid(
                path,
                loc,
                format!("unknown pa id {} (anchors: {})", m.pa, ids.join(", ")),
            )
        })?;
        let distance = finite(path, loc, "distance", m.distance)?;
        if distance < 0.0 {
            return Err(invalid(path, loc, format!("negative distance {distance}")));
        }
        let var_distance = finite(path, loc, "var_distance", m.var_distance)?;
        if var_distance <= 0.0 {
            return Err(invalid(
                path,
                loc,
                format!("var_distance {var_distance} ≤ 0"),
            ));
        }
        let aoa = self.parse_aoa(m)?;
        let amplitude = match m.amplitude {
            None => None,
            Some(a) => Some(finite(path, loc, "amplitude", Some(a))?),
        };
        Ok(Measurement {
            pa,
            distance,
            var_distance,
            aoa,
            amplitude,
        })
    }

    /// The angle of arrival: all of az, el, var_az, var_el (finite, positive variances, in a 3D
    /// file, in a frame with an orientation) or none.
    fn parse_aoa(&self, m: &RawMeasurement) -> Result<Option<Aoa>, MeasurementError> {
        let (path, loc) = (self.path, self.loc);
        let given = [m.az, m.el, m.var_az, m.var_el];
        let n_given = given.iter().filter(|v| v.is_some()).count();
        match n_given {
            0 => Ok(None),
            4 => {
                if self.dimension == 2 {
                    return Err(invalid(path, loc, "angles in a 2D file".into()));
                }
                if !self.has_orientation {
                    return Err(invalid(
                        path,
                        loc,
                        "angles given but the frame has no orientation".into(),
                    ));
                }
                let a = Aoa {
                    az: finite(path, loc, "az", m.az)?,
                    el: finite(path, loc, "el", m.el)?,
                    var_az: finite(path, loc, "var_az", m.var_az)?,
                    var_el: finite(path, loc, "var_el", m.var_el)?,
                };
                if a.var_az <= 0.0 || a.var_el <= 0.0 {
                    return Err(invalid(path, loc, "angle variance ≤ 0".into()));
                }
                Ok(Some(a))
            }
            _ => Err(invalid(
                path,
                loc,
                "give all of az, el, var_az, var_el or none".into(),
            )),
        }
    }
}

/// Unit direction in the body frame for an angle of arrival (see the module doc).
pub fn aoa_direction(az: f64, el: f64) -> DVec3 {
    let (se, ce) = el.sin_cos();
    let (sa, ca) = az.sin_cos();
    DVec3::new(ce * sa, -se, ce * ca)
}

/// Angle of arrival (az, el) of a body-frame vector `v` (need not be unit).
pub fn aoa_of(v: DVec3) -> (f64, f64) {
    let n = v.length().max(1e-300);
    (v.x.atan2(v.z), (-v.y / n).clamp(-1.0, 1.0).asin())
}

/// Rotation matrix of an orientation quaternion.
pub fn rotation(q: DQuat) -> DMat3 {
    DMat3::from_quat(q)
}

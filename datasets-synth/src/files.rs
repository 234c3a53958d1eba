//! File-level I/O shared by the dataset writer, the readers and the command-line program:
//! atomic writes (temporary name, then rename), 8-bit sRGB PNG colour, 16-bit depth PNG, float
//! EXR images, and whitespace-separated number tables with line-numbered errors.

use crate::render::{srgb_to_linear, to_srgb8};
use std::io::Cursor;
use std::path::{Path, PathBuf};

/// An I/O or format error that names the file (and line, where there is one).
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// The operating system refused.
    #[error("{path}: {cause}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error (in the message, so not also a `source`: a printed error chain would
        /// repeat it).
        cause: std::io::Error,
    },
    /// The contents are not what the format says.
    #[error("{path}{}: {message}", line.map(|l| format!(" line {l}")).unwrap_or_default())]
    Format {
        /// The file.
        path: PathBuf,
        /// 1-based line, where the format is line-oriented.
        line: Option<usize>,
        /// What was wrong.
        message: String,
    },
}

impl FileError {
    /// An I/O error on `path`.
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_owned(),
            cause: source,
        }
    }
    /// A format error in `path`.
    pub fn format(path: &Path, line: Option<usize>, message: impl Into<String>) -> Self {
        Self::Format {
            path: path.to_owned(),
            line,
            message: message.into(),
        }
    }
}

/// Writes `bytes` to `path` through a temporary sibling and a rename, so a reader never sees a
/// half-written file under the final name.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), FileError> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    // A failed write (a full disk) leaves no temporary behind.
    std::fs::write(&tmp, bytes).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        FileError::io(&tmp, e)
    })?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        FileError::io(path, e)
    })
}

/// The largest EXR image the readers take, pixels (8192²; the largest image the project
/// writes is far smaller).
pub const MAX_EXR_PIXELS: usize = 8192 * 8192;

/// Reads a whole text file.
pub fn read_text(path: &Path) -> Result<String, FileError> {
    std::fs::read_to_string(path).map_err(|e| FileError::io(path, e))
}

/// Encodes linear RGB as an 8-bit sRGB PNG.
pub fn encode_rgb_png(width: u32, height: u32, rgb: &[[f32; 3]]) -> Vec<u8> {
    let bytes: Vec<u8> = rgb.iter().flat_map(|c| c.map(to_srgb8)).collect();
    encode_png(width, height, &bytes, image::ExtendedColorType::Rgb8)
}

fn encode_png(width: u32, height: u32, bytes: &[u8], color: image::ExtendedColorType) -> Vec<u8> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    // Writing into a Vec cannot fail for valid dimensions, which the callers guarantee.
    let encoder = image::codecs::png::PngEncoder::new(&mut out);
    if let Err(e) = encoder.write_image(bytes, width, height, color) {
        unreachable!("PNG encoding into memory failed: {e}");
    }
    out
}

/// Encodes depth in metres as a 16-bit PNG with `value = round(metres × scale)`, clamped to
/// [0, 65535] (0 means no depth).
pub fn encode_depth_png(width: u32, height: u32, depth: &[f32], scale: f64) -> Vec<u8> {
    let bytes: Vec<u8> = depth
        .iter()
        .flat_map(|&d| {
            let v = (f64::from(d) * scale).round().clamp(0.0, 65535.0) as u16;
            // PNG stores 16-bit samples big-endian; the image crate takes native order.
            v.to_ne_bytes()
        })
        .collect();
    encode_png(width, height, &bytes, image::ExtendedColorType::L16)
}

fn open_image(path: &Path) -> Result<image::DynamicImage, FileError> {
    let reader = image::ImageReader::open(path).map_err(|e| FileError::io(path, e))?;
    let reader = reader
        .with_guessed_format()
        .map_err(|e| FileError::io(path, e))?;
    reader
        .decode()
        .map_err(|e| FileError::format(path, None, e.to_string()))
}

/// Reads an 8-bit (or 16-bit) sRGB colour image as linear RGB; returns (width, height, pixels).
pub fn read_rgb(path: &Path) -> Result<(u32, u32, Vec<[f32; 3]>), FileError> {
    let img = open_image(path)?.to_rgb32f();
    let (w, h) = img.dimensions();
    let px = img
        .pixels()
        .map(|p| {
            [
                srgb_to_linear(p[0]),
                srgb_to_linear(p[1]),
                srgb_to_linear(p[2]),
            ]
        })
        .collect();
    Ok((w, h, px))
}

/// Reads a 16-bit depth PNG as metres (`value / scale`); returns (width, height, depth).
pub fn read_depth_png(path: &Path, scale: f64) -> Result<(u32, u32, Vec<f32>), FileError> {
    let img = open_image(path)?;
    let img = match img {
        image::DynamicImage::ImageLuma16(i) => i,
        other => {
            return Err(FileError::format(
                path,
                None,
                format!(
                    "expected a 16-bit single-channel depth PNG, found {:?}",
                    other.color()
                ),
            ));
        }
    };
    let (w, h) = img.dimensions();
    let d = img
        .pixels()
        .map(|p| (f64::from(p[0]) / scale) as f32)
        .collect();
    Ok((w, h, d))
}

/// Encodes float channels (e.g. `[("Y", depth)]` or R, G, B) as a ZIP-compressed float32 EXR.
pub fn encode_exr(width: u32, height: u32, channels: &[(&str, &[f32])]) -> Result<Vec<u8>, String> {
    use exr::prelude::*;
    let list: Vec<AnyChannel<FlatSamples>> = channels
        .iter()
        .map(|(name, data)| AnyChannel::new(*name, FlatSamples::F32(data.to_vec())))
        .collect();
    let layer = Layer::new(
        (width as usize, height as usize),
        LayerAttributes::default(),
        Encoding::SMALL_LOSSLESS,
        AnyChannels::sort(SmallVec::from_vec(list)),
    );
    let mut out = Cursor::new(Vec::new());
    Image::from_layer(layer)
        .write()
        .non_parallel()
        .to_buffered(&mut out)
        .map_err(|e| e.to_string())?;
    Ok(out.into_inner())
}

/// Reads one float channel of an EXR file; returns (width, height, values).
pub fn read_exr_channel(path: &Path, channel: &str) -> Result<(u32, u32, Vec<f32>), FileError> {
    use exr::prelude::*;
    // The header first: a data window of billions of pixels in a file of a few hundred bytes
    // (min and max swapped, which the exr crate accepts) made the decoder allocate for seconds
    // before it found the data missing (found by `mipslam bench fuzz`).
    let meta = exr::meta::MetaData::read_from_file(path, false)
        .map_err(|e| FileError::format(path, None, e.to_string()))?;
    for h in &meta.headers {
        let (w, hgt) = (h.layer_size.0, h.layer_size.1);
        if w.saturating_mul(hgt) > MAX_EXR_PIXELS {
            return Err(FileError::format(
                path,
                None,
                format!(
                    "data window of {w}×{hgt} pixels (more than {MAX_EXR_PIXELS}, 8192²): refused"
                ),
            ));
        }
    }
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .non_parallel()
        .from_file(path)
        .map_err(|e| FileError::format(path, None, e.to_string()))?;
    let layer = &image.layer_data;
    let size = layer.size;
    let ch = layer
        .channel_data
        .list
        .iter()
        .find(|c| c.name.to_string() == channel)
        .ok_or_else(|| {
            let names: Vec<String> = layer
                .channel_data
                .list
                .iter()
                .map(|c| c.name.to_string())
                .collect();
            FileError::format(
                path,
                None,
                format!("no channel `{channel}` (has {names:?})"),
            )
        })?;
    // A subsampled channel holds fewer samples than pixels: every caller indexes by pixel.
    let values: Vec<f32> = ch.sample_data.values_as_f32().collect();
    let pixels = size.0.checked_mul(size.1);
    if pixels != Some(values.len()) {
        return Err(FileError::format(
            path,
            None,
            format!(
                "channel `{channel}` holds {} samples for {}×{} pixels (subsampled channels are not supported)",
                values.len(),
                size.0,
                size.1
            ),
        ));
    }
    let (Ok(w), Ok(h)) = (u32::try_from(size.0), u32::try_from(size.1)) else {
        return Err(FileError::format(path, None, "image too large"));
    };
    Ok((w, h, values))
}

/// Parses a text table of whitespace-separated numbers, skipping blank lines and `#` comments,
/// requiring `columns` numbers per line; returns (line number, values) per row.
pub fn parse_table(
    path: &Path,
    text: &str,
    columns: usize,
) -> Result<Vec<(usize, Vec<f64>)>, FileError> {
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let values: Result<Vec<f64>, _> = line.split_whitespace().map(str::parse::<f64>).collect();
        let values = values
            .map_err(|e| FileError::format(path, Some(i + 1), format!("not a number: {e}")))?;
        if values.len() != columns {
            return Err(FileError::format(
                path,
                Some(i + 1),
                format!("expected {columns} numbers, found {}", values.len()),
            ));
        }
        if values.iter().any(|v| !v.is_finite()) {
            return Err(FileError::format(path, Some(i + 1), "non-finite value"));
        }
        rows.push((i + 1, values));
    }
    Ok(rows)
}

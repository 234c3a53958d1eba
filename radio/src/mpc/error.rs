//! Why an extraction cannot run: an unusable array model or parameter, a CFR of the wrong size
//! or with non-finite samples, a bad noise variance.

/// Why an extraction cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MpcError {
    /// The array model is unusable.
    #[error("invalid MPC array model: {0}")]
    Array(String),
    /// A parameter is out of range.
    #[error("invalid MPC parameter {what}: {message}")]
    Params {
        /// The [`MpcParams`](super::MpcParams) field.
        what: &'static str,
        /// Why.
        message: String,
    },
    /// The CFR does not have antennas × subcarriers samples (times frames).
    #[error(
        "CFR has {got} complex samples but the array model needs {antennas} antennas x \
         {subcarriers} subcarriers = {per_frame} per frame"
    )]
    Size {
        /// Samples given.
        got: usize,
        /// Antennas of the array model.
        antennas: usize,
        /// Subcarriers of the array model.
        subcarriers: usize,
        /// Samples per frame.
        per_frame: usize,
    },
    /// A CFR sample is NaN or infinite.
    #[error("CFR sample of antenna {antenna}, subcarrier {subcarrier} is not finite: {value:?}")]
    NonFinite {
        /// Antenna index.
        antenna: usize,
        /// Subcarrier index.
        subcarrier: usize,
        /// The `[re, im]` pair.
        value: [f32; 2],
    },
    /// The noise variance is not a positive finite number.
    #[error("noise variance {0} must be finite and positive")]
    NoiseVariance(f64),
    /// An error in one frame of [`Extractor::extract_frames`](super::Extractor::extract_frames).
    #[error("frame {frame}: {cause}")]
    Frame {
        /// Frame index within the batch.
        frame: usize,
        /// The error (in the message, so not also a `source`).
        cause: Box<MpcError>,
    },
}

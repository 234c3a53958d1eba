//! Radio multipath-based SLAM (MP-SLAM): extraction of multipath components (delay, angle,
//! amplitude, variance) from channel frequency responses, particle-based belief propagation that
//! estimates the user trajectory jointly with virtual anchors (mirror images of base stations in
//! reflecting surfaces) under probabilistic data association, and map metrics (OSPA, GOSPA).
//!
//! An algorithm crate: it takes plain arrays and its own structs, never a dataset path; the
//! channel simulator lives in `datasets-synth`, fusion with the visual map in `fusion`.
//!
//! - [`measurement`]: the measurement types and their JSON file format.
//! - [`mpc`]: channel frequency response → multipath components.
//! - [`bp`]: the BP-SLAM filter.
//! - [`metrics`]: OSPA, GOSPA, RMSE.
//! - [`fingerprint`]: the RSS fingerprinting baseline (radio map, kNN in RSS space).
//! - [`peb`]: the position error bound of a multipath snapshot (delays and angles of arrival).
//! - [`scenario`]: 2D range-only scenarios (a generated rectangular room, and the reference
//!   implementation's own scenario file) and a runner that scores a filter on them.

pub mod bp;
pub mod fingerprint;
pub mod measurement;
pub mod metrics;
pub mod mpc;
pub mod peb;
pub mod rng;
pub mod scenario;

pub use bp::{
    AgentPrior, BpError, BpParams, BpSlam, Displacement, StepInput, StepReport, VaEstimate,
};
pub use measurement::{Anchor, Aoa, Frame, Measurement, MeasurementError, Measurements};

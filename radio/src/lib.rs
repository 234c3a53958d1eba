//! Radio multipath-based SLAM (MP-SLAM): extraction of multipath components (delay, angle,
//! amplitude, variance) from channel frequency responses, particle-based belief propagation that
//! estimates the user trajectory jointly with virtual anchors (mirror images of base stations in
//! reflecting surfaces) under probabilistic data association, and map metrics (OSPA, GOSPA).
//!
//! An algorithm crate: it takes plain arrays and its own structs, never a dataset path; the
//! channel simulator lives in `datasets-synth`, fusion with the visual map in `fusion`.

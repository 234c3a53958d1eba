//! The extractor's parameters, their defaults and their range checks.

use super::MpcError;

/// Parameters of the extractor (see the module doc for their roles).
#[derive(Debug, Clone, PartialEq)]
pub struct MpcParams {
    /// False-alarm probability per frame of the detection threshold. Default 1e-3.
    pub pfa: f64,
    /// Largest number of components per frame. Default 40.
    pub max_components: usize,
    /// Largest reported distance, metres (components beyond are modelled, not reported).
    /// Default 30 m.
    pub max_distance: f64,
    /// Zero-padding factor of the coarse delay IDFT. Default 4.
    pub padding: usize,
    /// Number of directions of the coarse direction grid. Default 400.
    pub direction_grid: usize,
    /// Number of delay peaks whose directions are searched. Default 3.
    pub delay_candidates: usize,
    /// Refinement sweeps over all components after the search. Default 2.
    pub refine_sweeps: usize,
    /// Likelihood evaluations per refinement. Default 10.
    pub max_iterations: usize,
    /// Steering correlation `|s_kᴴ s_new| / ‖s‖²` with a new component above which a component
    /// is refined again. Default 0 (all).
    pub neighbour_correlation: f64,
}

impl Default for MpcParams {
    fn default() -> Self {
        Self {
            pfa: 1e-3,
            max_components: 40,
            max_distance: 30.0,
            padding: 4,
            direction_grid: 400,
            delay_candidates: 3,
            refine_sweeps: 2,
            max_iterations: 10,
            neighbour_correlation: 0.0,
        }
    }
}

impl MpcParams {
    /// Refuses a parameter out of range.
    pub(super) fn check(&self) -> Result<(), MpcError> {
        let p = self;
        let param = |what, message: String| Err(MpcError::Params { what, message });
        if !(p.pfa > 0.0 && p.pfa < 1.0) {
            return param("pfa", format!("{} must be in (0, 1)", p.pfa));
        }
        if !(p.max_distance.is_finite() && p.max_distance > 0.0) {
            return param(
                "max_distance",
                format!("{} m must be finite and positive", p.max_distance),
            );
        }
        if p.padding == 0 || p.padding > 64 {
            return param("padding", format!("{} must be in 1..=64", p.padding));
        }
        if p.direction_grid == 0 {
            return param("direction_grid", "must be at least 1".into());
        }
        if p.delay_candidates == 0 {
            return param("delay_candidates", "must be at least 1".into());
        }
        if p.max_iterations == 0 {
            return param("max_iterations", "must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&p.neighbour_correlation) {
            return param(
                "neighbour_correlation",
                format!("{} must be in [0, 1]", p.neighbour_correlation),
            );
        }
        Ok(())
    }
}

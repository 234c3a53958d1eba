//! One extracted multipath component (distance, angle of arrival, amplitude, CRLB variances) and
//! its conversion into the [`Measurement`] the filter consumes.

use crate::measurement::{Aoa, Measurement, aoa_direction};
use glam::DVec3;

/// One extracted multipath component.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mpc {
    /// c·τ, metres.
    pub distance: f64,
    /// Azimuth of arrival in the body frame, radians.
    pub az: f64,
    /// Elevation of arrival in the body frame, radians.
    pub el: f64,
    /// Complex amplitude α `[re, im]` of the model in the module doc.
    pub amplitude: [f64; 2],
    /// CRLB of `distance`, m².
    pub var_distance: f64,
    /// CRLB of `az`, rad².
    pub var_az: f64,
    /// CRLB of `el`, rad².
    pub var_el: f64,
    /// `|α|² ‖s‖² / σ²` (linear): the matched-filter SNR of the component.
    pub snr: f64,
}

impl Mpc {
    /// The body-frame unit vector towards where the component comes from.
    pub fn direction(&self) -> DVec3 {
        aoa_direction(self.az, self.el)
    }

    /// `|α|`.
    pub fn magnitude(&self) -> f64 {
        self.amplitude[0].hypot(self.amplitude[1])
    }

    /// The measurement of physical anchor (index) `pa`: distance, angle of arrival with its
    /// variances, amplitude `|α|`.
    pub fn to_measurement(&self, pa: usize) -> Measurement {
        Measurement {
            pa,
            distance: self.distance,
            var_distance: self.var_distance,
            aoa: Some(Aoa {
                az: self.az,
                el: self.el,
                var_az: self.var_az,
                var_el: self.var_el,
            }),
            amplitude: Some(self.magnitude()),
        }
    }
}

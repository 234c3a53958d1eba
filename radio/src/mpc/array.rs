//! The receiver's array model: antenna positions in the body frame and uniformly spaced
//! subcarriers, with the bandwidth figures the delay bound depends on.

use glam::DVec3;
use std::f64::consts::PI;

/// The receiver's array and subcarriers.
#[derive(Debug, Clone, PartialEq)]
pub struct ArrayModel {
    /// Antenna positions in the body frame (camera frame: x right, y down, z forward), metres.
    pub positions_body: Vec<DVec3>,
    /// Subcarrier frequencies, Hz: uniformly spaced and increasing (`f_n = f_0 + n Δ`).
    pub frequencies: Vec<f64>,
    /// Propagation speed c, m/s.
    pub speed_of_light: f64,
}

impl ArrayModel {
    /// An array with `n` subcarriers `f_n = f0 + n · spacing`.
    pub fn uniform(
        positions_body: Vec<DVec3>,
        f0: f64,
        spacing: f64,
        n: usize,
        speed_of_light: f64,
    ) -> Self {
        Self {
            positions_body,
            frequencies: (0..n).map(|k| f0 + k as f64 * spacing).collect(),
            speed_of_light,
        }
    }

    /// Number of antennas A.
    pub fn num_antennas(&self) -> usize {
        self.positions_body.len()
    }

    /// Number of subcarriers N.
    pub fn num_subcarriers(&self) -> usize {
        self.frequencies.len()
    }

    /// Bandwidth `N Δ`, Hz (0 with fewer than two subcarriers).
    pub fn bandwidth(&self) -> f64 {
        let n = self.frequencies.len();
        if n < 2 {
            return 0.0;
        }
        (self.frequencies[n - 1] - self.frequencies[0]) / (n - 1) as f64 * n as f64
    }

    /// RMS bandwidth β: `β² = (1/N) Σ (f_n − f̄)²`, Hz.
    pub fn rms_bandwidth(&self) -> f64 {
        let n = self.frequencies.len().max(1) as f64;
        let mean = self.frequencies.iter().sum::<f64>() / n;
        (self
            .frequencies
            .iter()
            .map(|f| (f - mean) * (f - mean))
            .sum::<f64>()
            / n)
            .sqrt()
    }

    /// The delay CRLB in distance units of DESIGN.md, `c² / (8π² β² SNR)`, m².
    pub fn distance_crlb(&self, snr: f64) -> f64 {
        let (c, b) = (self.speed_of_light, self.rms_bandwidth());
        c * c / (8.0 * PI * PI * b * b * snr)
    }
}

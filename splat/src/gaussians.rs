//! A set of 3D Gaussians as structure-of-arrays, in the parametrisation the optimisers use:
//! means (world, metres), log-scales, unit quaternions (w, x, y, z; normalised at use), opacity
//! logits, and spherical-harmonic colour coefficients (degree 0 today; the layout holds any
//! degree: `3 (d + 1)²` values per Gaussian, coefficient-major, RGB-interleaved, as in INRIA's
//! `f_dc_*`/`f_rest_*` after reordering).

/// The SH degree-0 constant: colour = ½ + C0 · f_dc.
pub const SH_C0: f64 = 0.282_094_791_773_878_14;

/// Gaussians, structure-of-arrays.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Gaussians {
    /// Centres, world frame.
    pub means: Vec<[f32; 3]>,
    /// Natural logarithms of the three axis scales (standard deviations), metres.
    pub log_scales: Vec<[f32; 3]>,
    /// Rotations as quaternions (w, x, y, z), normalised when used.
    pub rotations: Vec<[f32; 4]>,
    /// Opacity logits: opacity = sigmoid(logit).
    pub opacity_logits: Vec<f32>,
    /// SH degree of `sh`.
    pub sh_degree: u32,
    /// SH coefficients, `sh_len()` per Gaussian: coefficient k of channel c at `3 k + c`.
    pub sh: Vec<f32>,
}

impl Gaussians {
    /// Number of Gaussians.
    pub fn len(&self) -> usize {
        self.means.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }

    /// SH values per Gaussian.
    pub fn sh_len(&self) -> usize {
        3 * ((self.sh_degree as usize + 1).pow(2))
    }

    /// Appends one Gaussian with a linear RGB colour (stored as SH degree-0 coefficients; higher
    /// coefficients zero).
    pub fn push(
        &mut self,
        mean: [f32; 3],
        log_scale: [f32; 3],
        rotation: [f32; 4],
        opacity_logit: f32,
        rgb: [f32; 3],
    ) {
        self.means.push(mean);
        self.log_scales.push(log_scale);
        self.rotations.push(rotation);
        self.opacity_logits.push(opacity_logit);
        let n = self.sh_len();
        for c in rgb {
            self.sh.push(((f64::from(c) - 0.5) / SH_C0) as f32);
        }
        self.sh.extend(std::iter::repeat_n(0.0, n - 3));
    }

    /// The Gaussians whose `keep` entry is true, in order.
    pub fn select(&self, keep: &[bool]) -> Gaussians {
        assert_eq!(keep.len(), self.len(), "select: mask length");
        let sl = self.sh_len();
        let idx: Vec<usize> = (0..self.len()).filter(|&i| keep[i]).collect();
        Gaussians {
            means: idx.iter().map(|&i| self.means[i]).collect(),
            log_scales: idx.iter().map(|&i| self.log_scales[i]).collect(),
            rotations: idx.iter().map(|&i| self.rotations[i]).collect(),
            opacity_logits: idx.iter().map(|&i| self.opacity_logits[i]).collect(),
            sh_degree: self.sh_degree,
            sh: idx
                .iter()
                .flat_map(|&i| self.sh[i * sl..(i + 1) * sl].iter().copied())
                .collect(),
        }
    }

    /// Keeps the Gaussians whose `keep` entry is true (same order).
    pub fn retain(&mut self, keep: &[bool]) {
        *self = self.select(keep);
    }

    /// Appends every Gaussian of `other` (same SH degree).
    pub fn extend(&mut self, other: &Gaussians) {
        assert_eq!(self.sh_len(), other.sh_len(), "extend: SH degree");
        self.means.extend_from_slice(&other.means);
        self.log_scales.extend_from_slice(&other.log_scales);
        self.rotations.extend_from_slice(&other.rotations);
        self.opacity_logits.extend_from_slice(&other.opacity_logits);
        self.sh.extend_from_slice(&other.sh);
    }

    /// Checks that the arrays agree in length.
    pub fn validate(&self) -> Result<(), String> {
        let n = self.len();
        let lens = [
            self.log_scales.len(),
            self.rotations.len(),
            self.opacity_logits.len(),
        ];
        if lens.iter().any(|&l| l != n) || self.sh.len() != n * self.sh_len() {
            return Err(format!(
                "inconsistent Gaussian arrays: {n} means, {} log-scales, {} rotations, {} opacities, {} SH values for degree {}",
                lens[0],
                lens[1],
                lens[2],
                self.sh.len(),
                self.sh_degree
            ));
        }
        Ok(())
    }

    /// Gaussians no rasterizer draws because a parameter is NaN or infinite or the quaternion is
    /// zero.
    pub fn invalid_count(&self) -> usize {
        (0..self.len())
            .filter(|&i| {
                let finite = self.means[i]
                    .iter()
                    .chain(&self.log_scales[i])
                    .chain(&self.rotations[i])
                    .all(|v| v.is_finite())
                    && self.opacity_logits[i].is_finite()
                    && self.sh[i * self.sh_len()..i * self.sh_len() + 3]
                        .iter()
                        .all(|v| v.is_finite());
                !finite
                    || self.rotations[i]
                        .iter()
                        .map(|v| f64::from(*v).powi(2))
                        .sum::<f64>()
                        < 1e-24
            })
            .count()
    }

    /// The degree-0 colour of Gaussian i: ½ + C0 · f_dc (not clamped).
    pub fn color(&self, i: usize) -> [f64; 3] {
        let s = &self.sh[i * self.sh_len()..i * self.sh_len() + 3];
        [
            0.5 + SH_C0 * f64::from(s[0]),
            0.5 + SH_C0 * f64::from(s[1]),
            0.5 + SH_C0 * f64::from(s[2]),
        ]
    }
}

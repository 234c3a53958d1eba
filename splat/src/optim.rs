//! Adam (Kingma & Ba 2015) over the parameter groups of a Gaussian set, with the reference
//! learning rates of SplaTAM as defaults, and over a camera pose in se(3).

use crate::gaussians::Gaussians;
use crate::raster::Gradients;

/// Learning rates per parameter group.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LearningRates {
    /// Means, metres per step.
    pub means: f32,
    /// Log-scales.
    pub log_scales: f32,
    /// Quaternions.
    pub rotations: f32,
    /// Opacity logits.
    pub opacity: f32,
    /// SH coefficients.
    pub color: f32,
}

impl LearningRates {
    /// Every rate times `f`.
    pub fn scaled(self, f: f32) -> Self {
        Self {
            means: self.means * f,
            log_scales: self.log_scales * f,
            rotations: self.rotations * f,
            opacity: self.opacity * f,
            color: self.color * f,
        }
    }
}

impl Default for LearningRates {
    fn default() -> Self {
        // SplaTAM's mapping rates.
        Self {
            means: 1e-4,
            log_scales: 1e-3,
            rotations: 1e-3,
            opacity: 0.05,
            color: 2.5e-3,
        }
    }
}

/// Adam state for one flat parameter vector.
#[derive(Debug, Clone, PartialEq)]
struct Moments {
    m: Vec<f32>,
    v: Vec<f32>,
}

impl Moments {
    fn new(n: usize) -> Self {
        Self {
            m: vec![0.0; n],
            v: vec![0.0; n],
        }
    }
    fn resize(&mut self, n: usize) {
        self.m.resize(n, 0.0);
        self.v.resize(n, 0.0);
    }
    fn step(&mut self, x: &mut [f32], g: impl Iterator<Item = f64>, lr: f32, t: i32) {
        let (b1, b2, eps) = (0.9f32, 0.999f32, 1e-15f32);
        let (c1, c2) = (1.0 - b1.powi(t), 1.0 - b2.powi(t));
        for (k, gk) in g.enumerate() {
            let gk = gk as f32;
            if !gk.is_finite() {
                continue;
            }
            self.m[k] = b1 * self.m[k] + (1.0 - b1) * gk;
            self.v[k] = b2 * self.v[k] + (1.0 - b2) * gk * gk;
            x[k] -= lr * (self.m[k] / c1) / ((self.v[k] / c2).sqrt() + eps);
        }
    }
}

/// Adam over every parameter group of a Gaussian set.
#[derive(Debug, Clone, PartialEq)]
pub struct GaussianAdam {
    /// Learning rates.
    pub lr: LearningRates,
    t: i32,
    means: Moments,
    log_scales: Moments,
    rotations: Moments,
    opacity: Moments,
    sh: Moments,
}

impl GaussianAdam {
    /// State for `g`.
    pub fn new(g: &Gaussians, lr: LearningRates) -> Self {
        let n = g.len();
        Self {
            lr,
            t: 0,
            means: Moments::new(3 * n),
            log_scales: Moments::new(3 * n),
            rotations: Moments::new(4 * n),
            opacity: Moments::new(n),
            sh: Moments::new(g.sh.len()),
        }
    }

    /// Extends the state to `g` after Gaussians were appended to the set it was made for: the
    /// new ones start with zero moments (the existing ones keep theirs).
    pub fn grow(&mut self, g: &Gaussians) {
        let n = g.len();
        self.means.resize(3 * n);
        self.log_scales.resize(3 * n);
        self.rotations.resize(4 * n);
        self.opacity.resize(n);
        self.sh.resize(g.sh.len());
    }

    /// One step along `grads`.
    pub fn step(&mut self, g: &mut Gaussians, grads: &Gradients) {
        self.t += 1;
        let t = self.t;
        let lr = self.lr;
        self.means.step(
            g.means.as_flattened_mut(),
            grads.means.iter().flatten().copied(),
            lr.means,
            t,
        );
        self.log_scales.step(
            g.log_scales.as_flattened_mut(),
            grads.log_scales.iter().flatten().copied(),
            lr.log_scales,
            t,
        );
        self.rotations.step(
            g.rotations.as_flattened_mut(),
            grads.rotations.iter().flatten().copied(),
            lr.rotations,
            t,
        );
        self.opacity.step(
            &mut g.opacity_logits,
            grads.opacity_logits.iter().copied(),
            lr.opacity,
            t,
        );
        self.sh
            .step(&mut g.sh, grads.sh.iter().copied(), lr.color, t);
    }
}

/// Adam on a 6-vector (a camera pose's se(3) increment).
#[derive(Debug, Clone, PartialEq)]
pub struct PoseAdam {
    /// Learning rates of translation and rotation.
    pub lr: [f32; 2],
    t: i32,
    m: Moments,
}

impl PoseAdam {
    /// New state.
    pub fn new(lr_translation: f32, lr_rotation: f32) -> Self {
        Self {
            lr: [lr_translation, lr_rotation],
            t: 0,
            m: Moments::new(6),
        }
    }

    /// The step ξ to apply as T ← exp(ξ) T, given ∂L/∂ξ.
    pub fn step(&mut self, grad: &[f64; 6]) -> [f64; 6] {
        self.t += 1;
        let mut x = [0.0f32; 6];
        let mut xt = [0.0f32; 3];
        let mut xr = [0.0f32; 3];
        // Separate rates: run the shared moments on a scaled copy.
        let mut tmp = Moments {
            m: self.m.m.clone(),
            v: self.m.v.clone(),
        };
        tmp.step(&mut x, grad.iter().copied(), 1.0, self.t);
        self.m = tmp;
        for k in 0..3 {
            xt[k] = x[k] * self.lr[0];
            xr[k] = x[k + 3] * self.lr[1];
        }
        [
            f64::from(xt[0]),
            f64::from(xt[1]),
            f64::from(xt[2]),
            f64::from(xr[0]),
            f64::from(xr[1]),
            f64::from(xr[2]),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grads(n: usize, v: f64) -> Gradients {
        Gradients {
            means: vec![[v; 3]; n],
            log_scales: vec![[v; 3]; n],
            rotations: vec![[v; 4]; n],
            opacity_logits: vec![v; n],
            sh: vec![v; 3 * n],
            pose: [0.0; 6],
        }
    }

    fn one(x: f32) -> Gaussians {
        let mut g = Gaussians::default();
        g.push([x; 3], [x; 3], [1.0, 0.0, 0.0, 0.0], x, [0.5; 3]);
        g
    }

    #[test]
    fn growing_keeps_the_old_moments_and_steps_the_new_gaussians() {
        let lr = LearningRates::default();
        let mut a = one(0.0);
        let mut adam = GaussianAdam::new(&a, lr);
        let mut b = a.clone();
        let mut plain = GaussianAdam::new(&b, lr);
        for _ in 0..3 {
            adam.step(&mut a, &grads(1, 1.0));
            plain.step(&mut b, &grads(1, 1.0));
        }
        a.extend(&one(1.0));
        adam.grow(&a);
        adam.step(&mut a, &grads(2, -1.0));
        plain.step(&mut b, &grads(1, -1.0));
        // The first Gaussian steps as if nothing had been appended...
        assert_eq!(a.means[0], b.means[0]);
        assert_eq!(a.sh[..3], b.sh[..]);
        // ... and the new one moves against its gradient from where it was.
        assert!(a.means[1].iter().all(|v| *v > 1.0));
        assert!(a.opacity_logits[1] > 1.0);
    }
}

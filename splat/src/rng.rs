//! The project's small seeded generator for algorithm code that needs repeatable pseudo-random
//! choices (refinement's keyframe order, RANSAC hypotheses, synthetic benchmark inputs, random
//! test scenes): Knuth's MMIX linear congruential generator, read from its upper bits, where the
//! low-order bits of an LCG are weakest. Deterministic on every platform, with no dependency.
//!
//! The radio filter keeps its own serialisable xoshiro256++ stream (`radio::rng`, checkpointed
//! with the particles) and the dataset generator its SplitMix64 and stateless hash
//! (`datasets_synth::rng`, per-pixel jitter independent of thread order); the two halves and the
//! dataset crate do not depend on each other, so each holds the one generator its purpose needs.

/// MMIX LCG state: `x ← 6364136223846793005·x + 1442695040888963407 (mod 2⁶⁴)`.
#[derive(Debug, Clone)]
pub struct Lcg(u64);

impl Lcg {
    /// A generator whose state starts at `seed` (the first draw is the step after it).
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    /// Advances the state and returns it whole.
    pub fn next_state(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        self.0
    }

    /// The next 31 random bits (bits 33..64 of the state).
    pub fn next_u31(&mut self) -> u64 {
        self.next_state() >> 33
    }

    /// The next 24 random bits (bits 40..64 of the state).
    pub fn next_u24(&mut self) -> u32 {
        (self.next_state() >> 40) as u32
    }

    /// Uniform in [0, 1) from the top 53 bits.
    pub fn uniform(&mut self) -> f64 {
        ((self.next_state() >> 11) as f64) / (1u64 << 53) as f64
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Standard normal (Box–Muller, the cosine branch: two uniforms a draw).
    pub fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform().max(1e-300), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::Lcg;

    #[test]
    fn mmix_stream_from_its_definition() {
        // x1 = a·1 + c, x2 = a·x1 + c (mod 2⁶⁴), computed in u128.
        let (a, c) = (6_364_136_223_846_793_005u128, 1_442_695_040_888_963_407u128);
        let x1 = (a + c) % (1u128 << 64);
        let x2 = (a * x1 + c) % (1u128 << 64);
        let mut g = Lcg::new(1);
        assert_eq!(u128::from(g.next_state()), x1);
        assert_eq!(u128::from(g.next_u31()), x2 >> 33);
        let u = Lcg::new(7).uniform();
        assert!((0.0..1.0).contains(&u));
    }
}

//! Deterministic randomness for the particle filter: xoshiro256++ seeded by SplitMix64, with
//! Gaussian draws by the polar Box–Muller method. Own code so that a seed gives the same run on
//! every platform and every dependency version.

/// xoshiro256++ (Blackman & Vigna 2019). Serialisable, so a checkpointed run resumes the same
/// stream.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Rng {
    s: [u64; 4],
    spare: Option<f64>,
}

fn splitmix(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Rng {
    /// A generator for `seed`; `stream` decorrelates generators that share a seed.
    pub fn new(seed: u64, stream: u64) -> Self {
        let mut st = seed ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03);
        let s = [
            splitmix(&mut st),
            splitmix(&mut st),
            splitmix(&mut st),
            splitmix(&mut st),
        ];
        Self { s, spare: None }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Standard normal.
    pub fn normal(&mut self) -> f64 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        loop {
            let u = 2.0 * self.uniform() - 1.0;
            let v = 2.0 * self.uniform() - 1.0;
            let s = u * u + v * v;
            if s > 0.0 && s < 1.0 {
                let f = (-2.0 * s.ln() / s).sqrt();
                self.spare = Some(v * f);
                return u * f;
            }
        }
    }

    /// Poisson-distributed count with mean `mean` (Knuth's product method; small means only).
    pub fn poisson(&mut self, mean: f64) -> usize {
        let limit = (-mean).exp();
        let mut k = 0;
        let mut p = self.uniform();
        while p > limit && k < 10_000 {
            k += 1;
            p *= self.uniform();
        }
        k
    }
}

/// Systematic resampling: `n` indices drawn from normalised `weights` with one uniform offset.
pub fn resample_systematic(weights: &[f64], n: usize, rng: &mut Rng) -> Vec<usize> {
    let total: f64 = weights.iter().sum();
    let mut out = Vec::with_capacity(n);
    if weights.is_empty() || total.is_nan() || total <= 0.0 || !total.is_finite() {
        // Degenerate weights: keep the particles as they are (uniform resampling).
        return (0..n).map(|i| i % weights.len().max(1)).collect();
    }
    let step = total / n as f64;
    let mut u = rng.uniform() * step;
    let mut cum = weights[0];
    let mut j = 0;
    for _ in 0..n {
        while u > cum && j + 1 < weights.len() {
            j += 1;
            cum += weights[j];
        }
        out.push(j);
        u += step;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moments_and_resampling() {
        let mut r = Rng::new(7, 0);
        let n = 200_000;
        let (mut s, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let z = r.normal();
            s += z;
            s2 += z * z;
        }
        assert!((s / n as f64).abs() < 0.01);
        assert!((s2 / n as f64 - 1.0).abs() < 0.01);
        let p: f64 = (0..n).map(|_| r.poisson(1.5) as f64).sum::<f64>() / n as f64;
        assert!((p - 1.5).abs() < 0.01, "poisson mean {p}");
        let idx = resample_systematic(&[0.0, 3.0, 1.0, 0.0], 4000, &mut r);
        let c1 = idx.iter().filter(|&&i| i == 1).count();
        assert_eq!(idx.iter().filter(|&&i| i == 0 || i == 3).count(), 0);
        assert!((c1 as i64 - 3000).abs() <= 1, "{c1}");
    }
}

//! The coarse search on the residual: the delay by a zero-padded IDFT over subcarriers (powers
//! summed over antennas, the largest local maxima, a parabola for the sub-bin delay), then the
//! direction by matching the per-antenna IDFT values against the direction grid, with a second
//! start at a near-ambiguous direction of the array.

use super::C64;
use super::state::State;
use glam::DVec3;

/// Smallest angle between the best coarse direction and the alternative one, radians.
const ALTERNATIVE_ANGLE: f64 = 0.7;
/// Smallest coarse score of the alternative direction relative to the best one.
const ALTERNATIVE_SCORE: f64 = 0.5;

impl State<'_> {
    /// The best coarse (distance, direction) on the residual, and at the same delay the best
    /// direction more than [`ALTERNATIVE_ANGLE`] away when its score is at least
    /// [`ALTERNATIVE_SCORE`] times the best (a near-ambiguous direction of the array).
    pub(super) fn coarse(&mut self) -> Vec<(f64, DVec3)> {
        let ex = self.ex;
        let (a_n, n, l) = (ex.antennas, ex.subcarriers, ex.fft_len);
        for a in 0..a_n {
            let row = &mut self.buf[a * l..(a + 1) * l];
            for i in 0..n {
                row[i] = C64::new(self.re[a * n + i], self.im[a * n + i]);
            }
            for v in &mut row[n..] {
                *v = C64::new(0.0, 0.0);
            }
        }
        ex.fft
            .process_with_scratch(&mut self.buf, &mut self.scratch);
        for (p, &k) in self.power.iter_mut().zip(&ex.bins) {
            *p = (0..a_n).map(|a| self.buf[a * l + k].norm_sqr()).sum();
        }
        let pw = &self.power;
        let nb = pw.len();
        let mut peaks: Vec<usize> = (0..nb)
            .filter(|&j| {
                let left = if j > 0 { pw[j - 1] } else { f64::NEG_INFINITY };
                let right = if j + 1 < nb {
                    pw[j + 1]
                } else {
                    f64::NEG_INFINITY
                };
                pw[j] >= left && pw[j] > right
            })
            .collect();
        peaks.sort_by(|&a, &b| pw[b].total_cmp(&pw[a]));
        peaks.truncate(ex.params.delay_candidates);
        if peaks.is_empty() {
            return Vec::new();
        }
        let (mut best_score, mut best_d, mut best_g) = (f64::NEG_INFINITY, 0.0, 0);
        let mut x = vec![C64::new(0.0, 0.0); a_n];
        let mut scores = vec![0.0; ex.grid.len()];
        let mut best_scores = vec![0.0; ex.grid.len()];
        for &j in &peaks {
            let k = ex.bins[j];
            for a in 0..a_n {
                x[a] = self.buf[a * l + k];
            }
            let (mut gbest, mut sbest) = (0, f64::NEG_INFINITY);
            for ((g, steer), sc) in ex.grid_steer.chunks_exact(a_n).enumerate().zip(&mut scores) {
                *sc = x
                    .iter()
                    .zip(steer)
                    .map(|(x, b)| x * b)
                    .sum::<C64>()
                    .norm_sqr();
                if *sc > sbest {
                    (gbest, sbest) = (g, *sc);
                }
            }
            let mut dj = 0.0;
            if j > 0 && j + 1 < nb {
                let (pl, pc, pr) = (pw[j - 1], pw[j], pw[j + 1]);
                let den = pl - 2.0 * pc + pr;
                if den < 0.0 {
                    dj = (0.5 * (pl - pr) / den).clamp(-0.5, 0.5);
                }
            }
            if sbest > best_score {
                (best_score, best_d, best_g) =
                    (sbest, ex.bin_distance[j] + dj * ex.bin_step, gbest);
                std::mem::swap(&mut scores, &mut best_scores);
            }
        }
        let u = ex.grid[best_g];
        let mut out = vec![(best_d, u)];
        let cos_min = ALTERNATIVE_ANGLE.cos();
        let alt = ex
            .grid
            .iter()
            .zip(&best_scores)
            .filter(|(v, _)| v.dot(u) < cos_min)
            .max_by(|a, b| a.1.total_cmp(b.1));
        if let Some((v, &sc)) = alt
            && sc >= ALTERNATIVE_SCORE * best_score
        {
            out.push((best_d, *v));
        }
        out
    }
}

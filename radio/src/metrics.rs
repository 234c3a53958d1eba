//! Map and trajectory metrics: OSPA (Schuhmacher, Vo & Vo 2008) and GOSPA with α = 2 (Rahmathullah,
//! García-Fernández & Svensson 2017) between an estimated and a true point set, computed with an
//! exact optimal assignment (Hungarian algorithm), and position RMSE.

use glam::DVec3;
use serde::Serialize;

/// Minimum-cost assignment of rows to columns of a `rows × cols` cost matrix (row-major),
/// `rows ≤ cols`: `result[r]` is the column given to row `r`. O(rows² · cols) (Kuhn–Munkres with
/// potentials, the shortest augmenting path form).
pub fn hungarian(cost: &[f64], rows: usize, cols: usize) -> Vec<usize> {
    assert!(
        rows <= cols,
        "hungarian: rows ({rows}) must not exceed cols ({cols})"
    );
    assert_eq!(cost.len(), rows * cols);
    if rows == 0 {
        return Vec::new();
    }
    let inf = f64::INFINITY;
    // 1-based potentials; p[c] = row matched to column c (0 = none).
    let mut u = vec![0.0; rows + 1];
    let mut v = vec![0.0; cols + 1];
    let mut p = vec![0usize; cols + 1];
    let mut way = vec![0usize; cols + 1];
    for i in 1..=rows {
        p[0] = i;
        let mut j0 = 0;
        let mut minv = vec![inf; cols + 1];
        let mut used = vec![false; cols + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = inf;
            let mut j1 = 0;
            for j in 1..=cols {
                if !used[j] {
                    let cur = cost[(i0 - 1) * cols + (j - 1)] - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=cols {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut result = vec![0; rows];
    for j in 1..=cols {
        if p[j] != 0 {
            result[p[j] - 1] = j - 1;
        }
    }
    result
}

/// OSPA distance of order `p` with cut-off `c` between point sets `x` and `y`.
/// Both empty: 0; one empty: `c`.
pub fn ospa(x: &[DVec3], y: &[DVec3], c: f64, p: f64) -> f64 {
    let (small, large) = if x.len() <= y.len() { (x, y) } else { (y, x) };
    let (m, n) = (small.len(), large.len());
    if n == 0 {
        return 0.0;
    }
    if m == 0 {
        return c;
    }
    let cost: Vec<f64> = small
        .iter()
        .flat_map(|a| large.iter().map(move |b| a.distance(*b).min(c).powf(p)))
        .collect();
    let assign = hungarian(&cost, m, n);
    let total: f64 = assign
        .iter()
        .enumerate()
        .map(|(r, &k)| cost[r * n + k])
        .sum::<f64>()
        + c.powf(p) * (n - m) as f64;
    (total / n as f64).powf(1.0 / p)
}

/// GOSPA (α = 2) decomposition.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Gospa {
    /// The distance.
    pub distance: f64,
    /// (Σ over assigned pairs of dᵖ)^(1/p): the localisation part.
    pub localisation: f64,
    /// True points without an estimate within `c`.
    pub missed: usize,
    /// Estimates without a true point within `c`.
    pub false_: usize,
    /// Pairs closer than `c`.
    pub assigned: usize,
}

/// GOSPA of order `p`, cut-off `c`, α = 2 between estimates `est` and truth `truth`.
pub fn gospa(est: &[DVec3], truth: &[DVec3], c: f64, p: f64) -> Gospa {
    let (ne, nt) = (est.len(), truth.len());
    // Square problem: estimates + dummy rows, truth + dummy columns; a dummy pairing costs
    // c^p/2 (a miss or a false estimate), a real pair min(d^p, c^p) (a pair at ≥ c is no better
    // than one miss plus one false).
    let n = ne + nt;
    let half = c.powf(p) / 2.0;
    if n == 0 {
        return Gospa {
            distance: 0.0,
            localisation: 0.0,
            missed: 0,
            false_: 0,
            assigned: 0,
        };
    }
    let mut cost = vec![0.0; n * n];
    for r in 0..n {
        for k in 0..n {
            cost[r * n + k] = match (r < ne, k < nt) {
                (true, true) => est[r].distance(truth[k]).powf(p).min(2.0 * half),
                (true, false) | (false, true) => half,
                (false, false) => 0.0,
            };
        }
    }
    let assign = hungarian(&cost, n, n);
    let (mut loc, mut assigned) = (0.0, 0);
    for r in 0..ne {
        let k = assign[r];
        if k < nt && est[r].distance(truth[k]) < c {
            loc += est[r].distance(truth[k]).powf(p);
            assigned += 1;
        }
    }
    let missed = nt - assigned;
    let false_ = ne - assigned;
    let total = loc + half * (missed + false_) as f64;
    Gospa {
        distance: total.powf(1.0 / p),
        localisation: loc.powf(1.0 / p),
        missed,
        false_,
        assigned,
    }
}

/// Root mean square of the distances between paired points.
pub fn rmse(est: &[DVec3], truth: &[DVec3]) -> f64 {
    assert_eq!(est.len(), truth.len());
    if est.is_empty() {
        return 0.0;
    }
    (est.iter()
        .zip(truth)
        .map(|(a, b)| a.distance_squared(*b))
        .sum::<f64>()
        / est.len() as f64)
        .sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute(cost: &[f64], rows: usize, cols: usize) -> f64 {
        fn rec(cost: &[f64], rows: usize, cols: usize, r: usize, used: &mut Vec<bool>) -> f64 {
            if r == rows {
                return 0.0;
            }
            let mut best = f64::INFINITY;
            for k in 0..cols {
                if !used[k] {
                    used[k] = true;
                    best = best.min(cost[r * cols + k] + rec(cost, rows, cols, r + 1, used));
                    used[k] = false;
                }
            }
            best
        }
        rec(cost, rows, cols, 0, &mut vec![false; cols])
    }

    #[test]
    fn hungarian_is_optimal() {
        let mut rng = crate::rng::Rng::new(3, 0);
        for trial in 0..60 {
            let rows = 1 + trial % 6;
            let cols = rows + trial % 3;
            let cost: Vec<f64> = (0..rows * cols).map(|_| rng.uniform() * 10.0).collect();
            let a = hungarian(&cost, rows, cols);
            let got: f64 = a.iter().enumerate().map(|(r, &k)| cost[r * cols + k]).sum();
            let mut seen = a.clone();
            seen.sort_unstable();
            seen.dedup();
            assert_eq!(seen.len(), rows, "assignment not one-to-one");
            assert!(
                (got - brute(&cost, rows, cols)).abs() < 1e-9,
                "trial {trial}"
            );
        }
    }

    #[test]
    fn ospa_and_gospa_by_hand() {
        let t = [DVec3::ZERO, DVec3::new(10.0, 0.0, 0.0)];
        let e = [DVec3::new(0.3, 0.4, 0.0)];
        // One pair at 0.5, one missing: OSPA p=2 c=1: sqrt((0.25 + 1) / 2).
        assert!((ospa(&e, &t, 1.0, 2.0) - (1.25f64 / 2.0).sqrt()).abs() < 1e-12);
        assert!((ospa(&t, &e, 1.0, 2.0) - (1.25f64 / 2.0).sqrt()).abs() < 1e-12);
        assert_eq!(ospa(&[], &[], 1.0, 2.0), 0.0);
        assert_eq!(ospa(&e, &[], 1.0, 2.0), 1.0);
        let g = gospa(&e, &t, 1.0, 2.0);
        assert_eq!((g.assigned, g.missed, g.false_), (1, 1, 0));
        assert!((g.distance - (0.25f64 + 0.5).sqrt()).abs() < 1e-12);
        // An estimate farther than c from everything is false, the truth missed.
        let g = gospa(&[DVec3::new(5.0, 0.0, 0.0)], &t[..1], 1.0, 2.0);
        assert_eq!((g.assigned, g.missed, g.false_), (0, 1, 1));
        assert!((g.distance - 1.0).abs() < 1e-12);
    }
}

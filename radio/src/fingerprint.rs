//! RSS fingerprinting, the data-driven positioning baseline: an offline radio map (the received
//! power of every base station, in dB, surveyed at known grid positions) and online k-nearest-
//! neighbour matching in RSS space, the position being the (inverse-distance weighted) mean of
//! the k grid positions whose fingerprints are closest to the measured one.
//!
//! The map is built elsewhere (`fusion::fingerprint` from the channel simulator); this module
//! holds the matching, which knows nothing of how the powers were obtained.

use glam::DVec3;

/// The offline radio map: grid positions and, per position, one received power per base
/// station (dB).
#[derive(Debug, Clone, PartialEq)]
pub struct RadioMap {
    points: Vec<DVec3>,
    rss_db: Vec<f64>,
    base_stations: usize,
}

/// Why a radio map or a query was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FingerprintError {
    /// The map has no entry.
    #[error("the radio map is empty")]
    Empty,
    /// A fingerprint has the wrong number of base stations.
    #[error("fingerprint {index} has {got} powers, expected {expected} (one per base station)")]
    Length {
        /// Which entry (the query is `usize::MAX`).
        index: usize,
        /// Powers given.
        got: usize,
        /// Base stations of the map.
        expected: usize,
    },
    /// A power or a position is NaN or infinite.
    #[error("fingerprint {index}: a power or position is not finite")]
    NotFinite {
        /// Which entry (the query is `usize::MAX`).
        index: usize,
    },
    /// k is zero.
    #[error("k must be at least 1")]
    ZeroK,
}

/// How the k nearest fingerprints are combined.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Knn {
    /// Neighbours.
    pub k: usize,
    /// Weight each neighbour by 1 / (its RSS distance); false: the plain mean.
    pub weighted: bool,
}

impl RadioMap {
    /// A map from grid positions and their fingerprints (`rss_db[i]` has one power per base
    /// station, the same count for every entry).
    pub fn new(points: Vec<DVec3>, rss_db: Vec<Vec<f64>>) -> Result<Self, FingerprintError> {
        let Some(first) = rss_db.first() else {
            return Err(FingerprintError::Empty);
        };
        let base_stations = first.len();
        if points.len() != rss_db.len() {
            return Err(FingerprintError::Length {
                index: points.len().min(rss_db.len()),
                got: 0,
                expected: base_stations,
            });
        }
        let mut flat = Vec::with_capacity(rss_db.len() * base_stations);
        for (i, (f, p)) in rss_db.iter().zip(&points).enumerate() {
            if f.len() != base_stations {
                return Err(FingerprintError::Length {
                    index: i,
                    got: f.len(),
                    expected: base_stations,
                });
            }
            if !(f.iter().all(|v| v.is_finite()) && p.is_finite()) {
                return Err(FingerprintError::NotFinite { index: i });
            }
            flat.extend_from_slice(f);
        }
        Ok(Self {
            points,
            rss_db: flat,
            base_stations,
        })
    }

    /// Grid positions.
    pub fn points(&self) -> &[DVec3] {
        &self.points
    }

    /// Base stations per fingerprint.
    pub fn base_stations(&self) -> usize {
        self.base_stations
    }

    /// The fingerprint of entry `i`.
    pub fn fingerprint(&self, i: usize) -> &[f64] {
        &self.rss_db[i * self.base_stations..(i + 1) * self.base_stations]
    }

    /// The position estimate for a measured fingerprint `query` (dB per base station): the
    /// mean of the `knn.k` grid positions nearest in RSS space (Euclidean over the base
    /// stations), weighted by 1 / distance when `knn.weighted`. A query that equals a
    /// fingerprint exactly returns its grid position.
    pub fn locate(&self, query: &[f64], knn: Knn) -> Result<DVec3, FingerprintError> {
        if knn.k == 0 {
            return Err(FingerprintError::ZeroK);
        }
        if query.len() != self.base_stations {
            return Err(FingerprintError::Length {
                index: usize::MAX,
                got: query.len(),
                expected: self.base_stations,
            });
        }
        if !query.iter().all(|v| v.is_finite()) {
            return Err(FingerprintError::NotFinite { index: usize::MAX });
        }
        let k = knn.k.min(self.points.len());
        // The k smallest squared distances, kept sorted (k is small).
        let mut best: Vec<(f64, usize)> = Vec::with_capacity(k + 1);
        for (i, f) in self.rss_db.chunks_exact(self.base_stations).enumerate() {
            let d2: f64 = f.iter().zip(query).map(|(a, b)| (a - b) * (a - b)).sum();
            if best.len() == k && d2 >= best[k - 1].0 {
                continue;
            }
            let at = best.partition_point(|(b, _)| *b <= d2);
            best.insert(at, (d2, i));
            best.truncate(k);
        }
        if best[0].0 == 0.0 {
            return Ok(self.points[best[0].1]);
        }
        let mut sum = DVec3::ZERO;
        let mut total = 0.0;
        for &(d2, i) in &best {
            let w = if knn.weighted { 1.0 / d2.sqrt() } else { 1.0 };
            sum += self.points[i] * w;
            total += w;
        }
        Ok(sum / total)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A log-distance map on a 2D grid: 20 − 20 log10(d) dB per base station.
    fn grid_map(spacing: f64, bss: &[DVec3]) -> RadioMap {
        let mut pts = Vec::new();
        let mut rss = Vec::new();
        for i in 0..=(5.0 / spacing) as usize {
            for j in 0..=(4.0 / spacing) as usize {
                let p = DVec3::new(i as f64 * spacing, j as f64 * spacing, 1.2);
                rss.push(
                    bss.iter()
                        .map(|b| 20.0 - 20.0 * b.distance(p).log10())
                        .collect(),
                );
                pts.push(p);
            }
        }
        RadioMap::new(pts, rss).unwrap()
    }

    #[test]
    fn a_noiseless_query_at_a_grid_point_returns_it_exactly() {
        let bss = [
            DVec3::new(-0.5, -0.5, 2.5),
            DVec3::new(5.5, 4.5, 2.5),
            DVec3::new(5.5, -0.5, 2.5),
        ];
        let map = grid_map(0.5, &bss);
        for i in (0..map.points().len()).step_by(7) {
            let q = map.fingerprint(i).to_vec();
            for k in [1, 4] {
                for weighted in [false, true] {
                    let p = map.locate(&q, Knn { k, weighted }).unwrap();
                    assert_eq!(p, map.points()[i], "entry {i}, k {k}, weighted {weighted}");
                }
            }
        }
    }

    #[test]
    fn between_grid_points_the_weighted_mean_lands_between_them() {
        let bss = [
            DVec3::new(-0.5, -0.5, 2.5),
            DVec3::new(5.5, 4.5, 2.5),
            DVec3::new(5.5, -0.5, 2.5),
        ];
        let map = grid_map(0.5, &bss);
        let truth = DVec3::new(2.2, 1.9, 1.2);
        let q: Vec<f64> = bss
            .iter()
            .map(|b| 20.0 - 20.0 * b.distance(truth).log10())
            .collect();
        let p = map
            .locate(
                &q,
                Knn {
                    k: 4,
                    weighted: true,
                },
            )
            .unwrap();
        assert!(p.distance(truth) < 0.25, "{p} vs {truth}");
        let nearest = map
            .locate(
                &q,
                Knn {
                    k: 1,
                    weighted: false,
                },
            )
            .unwrap();
        assert!(nearest.distance(truth) <= 0.5 * 0.5 * 2f64.sqrt() + 1e-9);
    }

    #[test]
    fn bad_maps_and_queries_are_refused() {
        assert_eq!(RadioMap::new(vec![], vec![]), Err(FingerprintError::Empty));
        let e = RadioMap::new(vec![DVec3::ZERO, DVec3::X], vec![vec![1.0, 2.0], vec![1.0]]);
        assert!(matches!(e, Err(FingerprintError::Length { index: 1, .. })));
        let e = RadioMap::new(vec![DVec3::ZERO], vec![vec![f64::NAN]]);
        assert!(matches!(e, Err(FingerprintError::NotFinite { index: 0 })));
        let map = RadioMap::new(vec![DVec3::ZERO], vec![vec![1.0, 2.0]]).unwrap();
        let knn = Knn {
            k: 3,
            weighted: true,
        };
        assert!(map.locate(&[1.0], knn).is_err());
        assert!(map.locate(&[1.0, f64::INFINITY], knn).is_err());
        assert!(
            map.locate(
                &[1.0, 2.0],
                Knn {
                    k: 0,
                    weighted: true
                }
            )
            .is_err()
        );
        assert_eq!(map.locate(&[1.5, 2.0], knn).unwrap(), DVec3::ZERO);
    }
}

//! Iterative data association by loopy message passing between PVAs and measurements
//! (Williams & Lau 2014; Meyer et al. 2018).

/// Output of the data association.
#[derive(Debug, Clone, PartialEq)]
pub struct Association {
    /// ζ_{m→k}, row-major M × K: the measurement-to-PVA messages.
    pub zeta: Vec<f64>,
    /// ι_m = 1 / (1 + Σ_k ν_{k→m}): the message to the new PVA of measurement m.
    pub iota: Vec<f64>,
    /// Marginal association probabilities of legacy PVAs, row-major (M + 1) × K (row 0: missed).
    pub probabilities: Vec<f64>,
    /// Iterations run.
    pub iterations: usize,
}

/// Iterative loopy BP for the association of `nk` legacy PVAs and `nm` measurements:
/// `beta0[k]` the missed-detection input, `beta[m*nk + k]` the association inputs, `v_new[m]`
/// the new-PVA ratio (ξ_m = 1 + v_m).
pub fn associate(
    beta0: &[f64],
    beta: &[f64],
    v_new: &[f64],
    nk: usize,
    nm: usize,
    max_iterations: usize,
    tolerance: f64,
) -> Association {
    let mut zeta = vec![1.0; nm * nk];
    let mut nu = vec![0.0; nm * nk];
    let mut iterations = 0;
    if nk > 0 && nm > 0 {
        let mut sum_k = vec![0.0; nk];
        let mut sum_m = vec![0.0; nm];
        for it in 0..max_iterations.max(1) {
            iterations = it + 1;
            // ν_{k→m} = β_k(m) / (β_k(0) + Σ_{m'≠m} β_k(m') ζ_{m'→k}).
            for k in 0..nk {
                sum_k[k] = beta0[k];
                for m in 0..nm {
                    sum_k[k] += beta[m * nk + k] * zeta[m * nk + k];
                }
            }
            for m in 0..nm {
                for k in 0..nk {
                    let den = sum_k[k] - beta[m * nk + k] * zeta[m * nk + k];
                    nu[m * nk + k] = beta[m * nk + k] / den.max(f64::MIN_POSITIVE);
                }
            }
            // ζ_{m→k} = 1 / (ξ_m + Σ_{k'≠k} ν_{k'→m}).
            for m in 0..nm {
                sum_m[m] = 1.0 + v_new[m] + nu[m * nk..(m + 1) * nk].iter().sum::<f64>();
            }
            let mut change: f64 = 0.0;
            for m in 0..nm {
                for k in 0..nk {
                    let z = 1.0 / (sum_m[m] - nu[m * nk + k]).max(f64::MIN_POSITIVE);
                    change = change.max((z / zeta[m * nk + k]).ln().abs());
                    zeta[m * nk + k] = z;
                }
            }
            if change < tolerance {
                break;
            }
        }
    }
    let iota: Vec<f64> = (0..nm)
        .map(|m| 1.0 / (1.0 + nu[m * nk..(m + 1) * nk].iter().sum::<f64>()))
        .collect();
    let mut probabilities = vec![0.0; (nm + 1) * nk];
    for k in 0..nk {
        let mut total = beta0[k];
        probabilities[k] = beta0[k];
        for m in 0..nm {
            let v = beta[m * nk + k] * zeta[m * nk + k];
            probabilities[(m + 1) * nk + k] = v;
            total += v;
        }
        for m in 0..=nm {
            probabilities[m * nk + k] /= total.max(f64::MIN_POSITIVE);
        }
    }
    Association {
        zeta,
        iota,
        probabilities,
        iterations,
    }
}

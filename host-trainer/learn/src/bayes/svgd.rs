//! Stein variational gradient descent: the update of eq. (1) of the PACOH-RL paper (Bhardwaj et al., 2024), with an RBF kernel.
//!
//! For particles `x_1 … x_N` with scores `s_j = ∇ log p(x_j)`, the direction for particle `i` is
//!
//! ```text
//! ψ(x_i) = 1/N Σ_j [ k(x_j, x_i) s_j + ∇_{x_j} k(x_j, x_i) ],   k(a, b) = exp(−‖a − b‖² / (2h²))
//! ```
//!
//! and `∇_{x_j} k(x_j, x_i) = k_ij (x_i − x_j) / h²`. Vectorised over the particles (one column each of a
//! `D × N` matrix `X`, scores `S`): `Ψ = (S·K + (X·diag(K·1) − X·K) / h²) / N`, computed as
//! `((S − X/h²)·K + X·diag(K·1)/h²) / N` (one matrix product). The learners hand `Ψ` to Adam as an ascent
//! direction.
//!
//! Differences from the reference, on purpose: the reference BNN (`bnn_svgd.py`) computes
//! `K·S − ∇K / N`, which divides only the repulsion by `N` (operator precedence); we use eq. (1) as printed,
//! for the meta-learner and the posterior alike (`repulsion` in [`weighted_direction`] recovers the
//! reference's weighting; on the sinusoid benchmark both give the same figures within noise).

use crate::numerics::matmul::{Strided, mm_nn};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

/// Runs `op` (an SVGD loop) on one of rayon's worker threads: the parallel regions of every step then
/// start on a thread of the pool, which works on them itself, instead of handing each region to the pool
/// and sleeping until it is done (two context switches per region; a meta-training step has three regions
/// of 0.05 to 0.3 ms).
pub fn on_worker<R: Send>(op: impl FnOnce() -> R + Send) -> R {
    rayon::scope(|_| op())
}

/// How the RBF length scale `h` is chosen.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Bandwidth {
    /// A fixed `h` (the reference's default, 10).
    Fixed(f64),
    /// The median heuristic, recomputed every step: `h² = median_{i<j} ‖x_i − x_j‖² / (2 ln(N + 1))`
    /// (so that `Σ_j k_ij ≈ 1` for a typical particle), floored at 1e-5.
    Median,
}

/// `‖a − b‖²`, with 16 independent partial sums so that the loop vectorises.
fn sq_dist(a: &[f32], b: &[f32]) -> f64 {
    let mut acc = [0.0f32; 16];
    let (ca, cb) = (a.chunks_exact(16), b.chunks_exact(16));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(&u, &v)| f64::from(u - v).powi(2))
        .sum();
    for (u, v) in ca.zip(cb) {
        for k in 0..16 {
            let d = u[k] - v[k];
            acc[k] += d * d;
        }
    }
    acc.iter().map(|&v| f64::from(v)).sum::<f64>() + tail
}

/// The RBF kernel matrix of the particles (columns of `x`) and the `h²` it used.
pub fn kernel_matrix(x: &DMatrix<f32>, bandwidth: Bandwidth) -> (DMatrix<f64>, f64) {
    let n = x.ncols();
    let mut d2 = DMatrix::<f64>::zeros(n, n);
    let cols: Vec<&[f32]> = x.as_slice().chunks_exact(x.nrows().max(1)).collect();
    for i in 0..n {
        for j in i + 1..n {
            let s = sq_dist(cols[i], cols[j]);
            d2[(i, j)] = s;
            d2[(j, i)] = s;
        }
    }
    let h2 = match bandwidth {
        Bandwidth::Fixed(h) => h * h,
        Bandwidth::Median => {
            let mut off: Vec<f64> = (0..n)
                .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
                .map(|(i, j)| d2[(i, j)])
                .collect();
            if off.is_empty() {
                1.0
            } else {
                off.sort_by(f64::total_cmp);
                let m = off.len();
                let med = if m % 2 == 1 {
                    off[m / 2]
                } else {
                    0.5 * (off[m / 2 - 1] + off[m / 2])
                };
                (med / (2.0 * ((n + 1) as f64).ln())).max(1e-5)
            }
        }
    };
    (d2.map(|d| (-d / (2.0 * h2)).exp()), h2)
}

/// The SVGD direction `Ψ` (same shape as `x`: one particle per column) for scores `scores`; returns the
/// `h²` used.
pub fn direction(
    x: &DMatrix<f32>,
    scores: &DMatrix<f32>,
    bandwidth: Bandwidth,
    out: &mut DMatrix<f32>,
) -> f64 {
    weighted_direction(x, scores, bandwidth, 1.0, out)
}

/// Eq. (1) with the repulsion term multiplied by `repulsion` (1 is eq. (1); the reference BNN's
/// `K·S − ∇K/N` is, up to Adam's scale invariance, `repulsion = 1/N`).
pub fn weighted_direction(
    x: &DMatrix<f32>,
    scores: &DMatrix<f32>,
    bandwidth: Bandwidth,
    repulsion: f64,
    out: &mut DMatrix<f32>,
) -> f64 {
    assert_eq!(x.shape(), scores.shape(), "svgd: scores shape");
    if out.shape() != x.shape() {
        *out = DMatrix::zeros(x.nrows(), x.ncols());
    }
    let n = x.ncols();
    let (k, h2) = kernel_matrix(x, bandwidth);
    // the 1/N of eq. (1) folded into the kernel
    let kf = k.map(|v| (v / n as f64) as f32);
    // S·K + (X·diag(K·1) − X·K)/h² = (S − X/h²)·K + X·diag(K·1)/h²: one product instead of two
    let inv_h2 = (repulsion / h2) as f32;
    let mut m = scores.clone();
    for (v, &a) in m.as_mut_slice().iter_mut().zip(x.as_slice()) {
        *v -= inv_h2 * a;
    }
    // by the networks' kernel: nalgebra's packs both operands on every call, and the product is thin
    // (D × N times N × N)
    let d = x.nrows();
    mm_nn(
        d,
        n,
        n,
        m.as_slice(),
        Strided::col_major(kf.as_slice(), n),
        out.as_mut_slice(),
        false,
    );
    for (i, (o, xi)) in out
        .as_mut_slice()
        .chunks_exact_mut(d.max(1))
        .zip(x.as_slice().chunks_exact(d.max(1)))
        .enumerate()
    {
        let ks = (k.column(i).sum() / n as f64) as f32 * inv_h2;
        for (o, &a) in o.iter_mut().zip(xi) {
            *o += a * ks;
        }
    }
    h2
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numerics::optim::{Adam, AdamConfig};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Eq. (1) literally: a double loop over particle pairs, kernel gradient by its formula.
    fn naive(x: &[Vec<f64>], s: &[Vec<f64>], h2: f64) -> Vec<Vec<f64>> {
        let n = x.len();
        (0..n)
            .map(|i| {
                let mut psi = vec![0.0; x[i].len()];
                for j in 0..n {
                    let d2: f64 = x[j].iter().zip(&x[i]).map(|(a, b)| (a - b) * (a - b)).sum();
                    let k = (-d2 / (2.0 * h2)).exp();
                    for (d, p) in psi.iter_mut().enumerate() {
                        // ∇_{x_j} k(x_j, x_i) = −k (x_j − x_i) / h²
                        *p += k * s[j][d] - k * (x[j][d] - x[i][d]) / h2;
                    }
                }
                psi.iter().map(|p| p / n as f64).collect()
            })
            .collect()
    }

    #[test]
    fn vectorised_direction_matches_the_naive_double_loop() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for (n, d, bw) in [
            (7, 13, Bandwidth::Fixed(2.0)),
            (10, 40, Bandwidth::Median),
            (3, 5, Bandwidth::Fixed(0.7)),
            // the product's 32-row blocks and a padded tail; more particles than the others
            (15, 70, Bandwidth::Fixed(3.0)),
        ] {
            let x = DMatrix::from_fn(d, n, |_, _| rng.random_range(-1.0f32..1.0));
            let s = DMatrix::from_fn(d, n, |_, _| rng.random_range(-3.0f32..3.0));
            let mut out = DMatrix::zeros(d, n);
            let h2 = direction(&x, &s, bw, &mut out);
            let xs: Vec<Vec<f64>> = (0..n)
                .map(|i| x.column(i).iter().map(|&v| f64::from(v)).collect())
                .collect();
            let ss: Vec<Vec<f64>> = (0..n)
                .map(|i| s.column(i).iter().map(|&v| f64::from(v)).collect())
                .collect();
            let want = naive(&xs, &ss, h2);
            for i in 0..n {
                for k in 0..d {
                    let (a, b) = (f64::from(out[(k, i)]), want[i][k]);
                    assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "{a} vs {b}");
                }
            }
        }
    }

    #[test]
    fn median_bandwidth_is_the_median_over_pairs() {
        // three particles on a line at 0, 1, 3: squared distances 1, 4, 9 → median 4
        let x = DMatrix::from_row_slice(1, 3, &[0.0, 1.0, 3.0]);
        let (_, h2) = kernel_matrix(&x, Bandwidth::Median);
        assert!((h2 - 4.0 / (2.0 * 4f64.ln())).abs() < 1e-12);
    }

    #[test]
    fn svgd_recovers_the_mean_and_covariance_of_a_2d_gaussian() {
        // target N(μ, Σ); score = −Σ⁻¹ (x − μ)
        let mu = [1.0f64, -2.0];
        let sigma = [[1.0f64, 0.6], [0.6, 0.5]];
        let det = sigma[0][0] * sigma[1][1] - sigma[0][1] * sigma[1][0];
        let inv = [
            [sigma[1][1] / det, -sigma[0][1] / det],
            [-sigma[1][0] / det, sigma[0][0] / det],
        ];
        let n = 100;
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut x = DMatrix::from_fn(2, n, |_, _| rng.random_range(-1.0f32..1.0));
        let mut s = DMatrix::zeros(2, n);
        let mut out = DMatrix::zeros(2, n);
        let mut adam = Adam::new(AdamConfig::with_lr(0.03), 2 * n);
        for _ in 0..1500 {
            for i in 0..n {
                let d = [f64::from(x[(0, i)]) - mu[0], f64::from(x[(1, i)]) - mu[1]];
                s[(0, i)] = -(inv[0][0] * d[0] + inv[0][1] * d[1]) as f32;
                s[(1, i)] = -(inv[1][0] * d[0] + inv[1][1] * d[1]) as f32;
            }
            direction(&x, &s, Bandwidth::Median, &mut out);
            adam.ascend(x.as_mut_slice(), out.as_slice());
        }
        let m: Vec<f64> = (0..2)
            .map(|r| x.row(r).iter().map(|&v| f64::from(v)).sum::<f64>() / n as f64)
            .collect();
        let cov = |a: usize, b: usize| {
            (0..n)
                .map(|i| (f64::from(x[(a, i)]) - m[a]) * (f64::from(x[(b, i)]) - m[b]))
                .sum::<f64>()
                / (n - 1) as f64
        };
        assert!(
            (m[0] - mu[0]).abs() < 0.05 && (m[1] - mu[1]).abs() < 0.05,
            "{m:?}"
        );
        for (a, b) in [(0, 0), (0, 1), (1, 1)] {
            let c = cov(a, b);
            assert!(
                (c - sigma[a][b]).abs() < 0.12 * sigma[a][a].max(sigma[b][b]),
                "cov[{a}{b}] = {c}, want {}",
                sigma[a][b]
            );
        }
    }
}

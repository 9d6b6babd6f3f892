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
use crate::numerics::optim::Adam;
use nalgebra::DMatrix;
use rayon::prelude::*;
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

/// Lanes of the partial sums of a squared distance.
const L: usize = 16;

/// `‖a − b‖²`, with 16 independent partial sums so that the loop vectorises.
fn sq_dist(a: &[f32], b: &[f32]) -> f64 {
    let mut acc = [0.0f32; L];
    let (ca, cb) = (a.chunks_exact(L), b.chunks_exact(L));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(&u, &v)| f64::from(u - v).powi(2))
        .sum();
    for (u, v) in ca.zip(cb) {
        for k in 0..L {
            let d = u[k] - v[k];
            acc[k] += d * d;
        }
    }
    acc.iter().map(|&v| f64::from(v)).sum::<f64>() + tail
}

/// The RBF kernel matrix of the particles (columns of `x`) and the `h²` it used.
pub fn kernel_matrix(x: &DMatrix<f32>, bandwidth: Bandwidth) -> (DMatrix<f64>, f64) {
    let n = x.ncols();
    let cols: Vec<&[f32]> = x.as_slice().chunks_exact(x.nrows().max(1)).collect();
    // row i: the distances to the particles after it
    let rows: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            cols[i + 1..]
                .iter()
                .map(|b| sq_dist(cols[i], b))
                .collect::<Vec<f64>>()
        })
        .collect();
    let mut d2 = DMatrix::<f64>::zeros(n, n);
    for (i, row) in rows.iter().enumerate() {
        for (j, &s) in (i + 1..n).zip(row) {
            d2[(i, j)] = s;
            d2[(j, i)] = s;
        }
    }
    let h2 = match bandwidth {
        Bandwidth::Fixed(h) => h * h,
        Bandwidth::Median => {
            let mut off: Vec<f64> = rows.concat();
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

/// What every particle's direction needs, prepared once per step: the kernel with eq. (1)'s `1/N` folded
/// in (`n × n`, column-major, f32), the repulsion's diagonal `Σ_j k_ij / N · repulsion / h²` per particle,
/// and `repulsion / h²`.
struct Kernel {
    kf: Vec<f32>,
    diag: Vec<f32>,
    inv_h2: f32,
    h2: f64,
}

impl Kernel {
    fn new(x: &DMatrix<f32>, bandwidth: Bandwidth, repulsion: f64) -> Self {
        let n = x.ncols();
        let (k, h2) = kernel_matrix(x, bandwidth);
        let inv_h2 = (repulsion / h2) as f32;
        Self {
            kf: k.iter().map(|&v| (v / n as f64) as f32).collect(),
            diag: (0..n)
                .map(|i| (k.column(i).sum() / n as f64) as f32 * inv_h2)
                .collect(),
            inv_h2,
            h2,
        }
    }

    /// `m ← m − x/h²` (the scores turned into the left factor of the direction's product).
    fn scores_to_factor(&self, x: &DMatrix<f32>, m: &mut DMatrix<f32>) {
        let inv_h2 = self.inv_h2;
        for (v, &a) in m.as_mut_slice().iter_mut().zip(x.as_slice()) {
            *v -= inv_h2 * a;
        }
    }

    /// The direction of the particles `j0..j0 + x.len()/d` (`x`, their columns) into `out` (the same
    /// columns): `factor · K[:, j] + x_j · diag_j`.
    fn direction_of(&self, factor: &[f32], d: usize, j0: usize, x: &[f32], out: &mut [f32]) {
        let n = self.diag.len();
        let cols = x.len() / d.max(1);
        // by the networks' kernel: nalgebra's packs both operands on every call, and the product is thin
        // (D × N times N × cols)
        mm_nn(
            d,
            cols,
            n,
            factor,
            Strided::col_major(&self.kf[j0 * n..], n),
            out,
            false,
        );
        for ((o, xi), &ks) in out
            .chunks_exact_mut(d.max(1))
            .zip(x.chunks_exact(d.max(1)))
            .zip(&self.diag[j0..])
        {
            for (o, &a) in o.iter_mut().zip(xi) {
                *o += a * ks;
            }
        }
    }
}

/// Particles per group of [`ascend`]'s parallel pass: the particles split evenly over rayon's threads.
fn group_size(n: usize) -> usize {
    n.div_ceil(rayon::current_num_threads().max(1)).max(1)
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
    let kernel = Kernel::new(x, bandwidth, repulsion);
    // S·K + (X·diag(K·1) − X·K)/h² = (S − X/h²)·K + X·diag(K·1)/h²: one product instead of two
    let mut factor = scores.clone();
    kernel.scores_to_factor(x, &mut factor);
    kernel.direction_of(
        factor.as_slice(),
        x.nrows(),
        0,
        x.as_slice(),
        out.as_mut_slice(),
    );
    kernel.h2
}

/// One SVGD step: the direction of [`weighted_direction`] handed to `adam` as an ascent direction
/// ([`Adam::ascend`] on `x`), fused into one pass over the particles. The particles are split into one
/// group per rayon thread; each group computes its columns of the direction (into `dir`) and applies Adam
/// to them while they are in cache. `scores` is overwritten (it is the product's left factor). The same
/// bits as `weighted_direction` followed by `Adam::ascend`, for any number of threads. Returns the `h²`
/// used.
pub fn ascend(
    x: &mut DMatrix<f32>,
    scores: &mut DMatrix<f32>,
    bandwidth: Bandwidth,
    repulsion: f64,
    adam: &mut Adam,
    dir: &mut DMatrix<f32>,
) -> f64 {
    assert_eq!(x.shape(), scores.shape(), "svgd: scores shape");
    if dir.shape() != x.shape() {
        *dir = DMatrix::zeros(x.nrows(), x.ncols());
    }
    let d = x.nrows();
    let kernel = Kernel::new(x, bandwidth, repulsion);
    kernel.scores_to_factor(x, scores);
    let (step, m, v) = adam.begin_step();
    assert_eq!(m.len(), x.len(), "Adam: parameter count changed");
    let width = d.max(1) * group_size(x.ncols());
    let factor = scores.as_slice();
    x.as_mut_slice()
        .par_chunks_mut(width)
        .zip(dir.as_mut_slice().par_chunks_mut(width))
        .zip(m.par_chunks_mut(width))
        .zip(v.par_chunks_mut(width))
        .enumerate()
        .for_each(|(g, (((x, dir), m), v))| {
            kernel.direction_of(factor, d, g * width / d.max(1), x, dir);
            step.apply(x, dir, m, v);
        });
    kernel.h2
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numerics::optim::AdamConfig;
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
    fn the_fused_step_is_direction_then_adam_bit_for_bit_on_any_thread_count() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        // particle counts around the groups per thread;
        // dimensions around the 16 lanes and the product's row blocks
        for (n, d) in [(1, 9), (2, 16), (3, 33), (5, 70), (15, 131), (9, 40)] {
            let x0 = DMatrix::from_fn(d, n, |_, _| rng.random_range(-1.0f32..1.0));
            let s0 = DMatrix::from_fn(d, n, |_, _| rng.random_range(-3.0f32..3.0));
            for bw in [Bandwidth::Median, Bandwidth::Fixed(1.5)] {
                // the reference: the unfused direction, then Adam, twice (the second step has moments)
                let mut want = x0.clone();
                let mut adam = Adam::new(AdamConfig::with_lr(0.01), d * n);
                let mut out = DMatrix::zeros(d, n);
                for _ in 0..2 {
                    weighted_direction(&want, &s0, bw, 0.5, &mut out);
                    adam.ascend(want.as_mut_slice(), out.as_slice());
                }
                for threads in [1, 2, 3] {
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()
                        .unwrap();
                    let got = pool.install(|| {
                        let mut x = x0.clone();
                        let mut adam = Adam::new(AdamConfig::with_lr(0.01), d * n);
                        let mut dir = DMatrix::zeros(0, 0);
                        for _ in 0..2 {
                            let mut s = s0.clone();
                            ascend(&mut x, &mut s, bw, 0.5, &mut adam, &mut dir);
                        }
                        x
                    });
                    let same = got
                        .iter()
                        .zip(want.iter())
                        .all(|(a, b)| a.to_bits() == b.to_bits());
                    assert!(same, "n {n}, d {d}, {bw:?}, {threads} threads");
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

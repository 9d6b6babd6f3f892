//! Cholesky factors of kernel matrices with a jitter schedule, and the adjoint of the factorisation.

use nalgebra::DMatrix;
use std::fmt;

/// The jitter schedule: the first try adds `base · mean(diag K)` to the diagonal, every retry ten times
/// more, at most this many tries.
pub const JITTER_TRIES: usize = 6;

/// A kernel matrix that stayed non-positive-definite through the whole jitter schedule.
#[derive(Clone, Debug, PartialEq)]
pub struct NotPositiveDefinite {
    /// The largest jitter tried (added to the diagonal).
    pub jitter: f64,
    /// The matrix's size.
    pub size: usize,
}

impl fmt::Display for NotPositiveDefinite {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "a {0}×{0} kernel matrix is not positive definite even with jitter {1:.1e} on its diagonal",
            self.size, self.jitter
        )
    }
}

impl std::error::Error for NotPositiveDefinite {}

/// The lower Cholesky factor `L` of `k + j·I` and the jitter `j` it took: `j = base · mean(diag k) · 10^t`
/// for the first try `t = 0, 1, …` that succeeds. Non-finite entries fail at once.
pub fn jittered(k: &DMatrix<f64>, base: f64) -> Result<(DMatrix<f64>, f64), NotPositiveDefinite> {
    let n = k.nrows();
    assert_eq!(n, k.ncols(), "cholesky: square matrix");
    let scale = if n == 0 {
        1.0
    } else {
        (k.diagonal().sum() / n as f64).abs().max(f64::MIN_POSITIVE)
    };
    let mut jitter = base * scale;
    if k.iter().all(|v| v.is_finite()) {
        for _ in 0..JITTER_TRIES {
            let mut kj = k.clone();
            for i in 0..n {
                kj[(i, i)] += jitter;
            }
            if let Some(c) = kj.cholesky() {
                let l = c.unpack();
                if l.iter().all(|v| v.is_finite()) {
                    return Ok((l, jitter));
                }
            }
            jitter *= 10.0;
        }
        jitter /= 10.0;
    }
    Err(NotPositiveDefinite { jitter, size: n })
}

/// The adjoint of `K = L Lᵀ`: for a scalar `F` with `L̄ = ∂F/∂L` (lower-triangular part used), the
/// symmetric `K̄` with `dF = Σ_ij K̄_ij dK_ij` for symmetric perturbations. With `C = Lᵀ L̄` and `Φ` the
/// lower triangle with the diagonal halved, `K̄ = L⁻ᵀ · ½(Φ(C) + Φ(C)ᵀ) · L⁻¹` (I. Murray, "Differentiation
/// of the Cholesky decomposition", 2016).
pub fn backward(l: &DMatrix<f64>, lbar: &DMatrix<f64>) -> DMatrix<f64> {
    let n = l.nrows();
    let c = l.transpose() * lbar.lower_triangle();
    let mut g = DMatrix::zeros(n, n);
    for j in 0..n {
        g[(j, j)] = 0.5 * c[(j, j)];
        for i in j + 1..n {
            g[(i, j)] = 0.5 * c[(i, j)];
            g[(j, i)] = 0.5 * c[(i, j)];
        }
    }
    // L⁻ᵀ G L⁻¹ = (L⁻ᵀ (L⁻ᵀ G)ᵀ)ᵀ
    let x = l
        .tr_solve_lower_triangular(&g)
        .expect("cholesky backward: singular factor");
    l.tr_solve_lower_triangular(&x.transpose())
        .expect("cholesky backward: singular factor")
        .transpose()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn spd(n: usize, rng: &mut ChaCha8Rng) -> DMatrix<f64> {
        let a = DMatrix::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
        &a * a.transpose() + DMatrix::identity(n, n) * 0.5
    }

    #[test]
    fn the_adjoint_matches_central_differences_of_a_function_of_the_factor() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let n = 5;
        let k = spd(n, &mut rng);
        let w = DMatrix::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0)).lower_triangle();
        // F(K) = Σ W ⊙ chol(K) + Σ ln L_ii²: both parts a user of the factor has
        let f = |k: &DMatrix<f64>| {
            let l = k.clone().cholesky().unwrap().unpack();
            l.dot(&w) + (0..n).map(|i| l[(i, i)].powi(2).ln()).sum::<f64>()
        };
        let l = k.clone().cholesky().unwrap().unpack();
        let mut lbar = w.clone();
        for i in 0..n {
            lbar[(i, i)] += 2.0 / l[(i, i)];
        }
        let kbar = backward(&l, &lbar);
        let h = 1e-6;
        for i in 0..n {
            for j in 0..=i {
                // a symmetric perturbation of entries (i, j) and (j, i)
                let mut kp = k.clone();
                let mut km = k.clone();
                kp[(i, j)] += h;
                km[(i, j)] -= h;
                if i != j {
                    kp[(j, i)] += h;
                    km[(j, i)] -= h;
                }
                let fd = (f(&kp) - f(&km)) / (2.0 * h);
                let want = if i == j {
                    kbar[(i, i)]
                } else {
                    kbar[(i, j)] + kbar[(j, i)]
                };
                assert!((fd - want).abs() < 1e-6, "({i},{j}): {fd} vs {want}");
            }
        }
        assert!((kbar.clone() - kbar.transpose()).abs().max() < 1e-12);
    }

    #[test]
    fn jitter_rescues_a_singular_kernel_and_gives_up_clearly_on_an_indefinite_one() {
        // rank one: needs jitter
        let v = DMatrix::from_column_slice(3, 1, &[1.0, 2.0, 3.0]);
        let k = &v * v.transpose();
        let (l, j) = jittered(&k, 1e-8).unwrap();
        assert!(j > 0.0 && (&l * l.transpose() - &k).abs().max() < 1e-3);
        // indefinite beyond any jitter of the schedule
        let bad = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, -5.0]);
        let e = jittered(&bad, 1e-8).unwrap_err();
        assert_eq!(e.size, 2);
        assert!(e.to_string().contains("not positive definite"), "{e}");
        // NaN is refused at once, never factored
        let nan = DMatrix::from_row_slice(1, 1, &[f64::NAN]);
        assert!(jittered(&nan, 1e-8).is_err());
    }
}

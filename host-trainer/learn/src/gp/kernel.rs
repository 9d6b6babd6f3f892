//! The ARD squared-exponential kernel `k(a, b) = s² exp(−½ Σ_q (a_q − b_q)² / ℓ_q²)`, parameterised by
//! `ln s²` and `ln ℓ_q`, with the gradients of `Σ_ij K̄_ij K_ij` for any adjoint `K̄`.

use nalgebra::DMatrix;

/// An ARD squared-exponential kernel over points of `len_log.len()` coordinates (points are the columns
/// of the matrices it is applied to).
#[derive(Clone, Debug, PartialEq)]
pub struct ArdSe {
    /// `ln s²`, the log signal variance.
    pub log_var: f64,
    /// `ln ℓ_q` per input coordinate.
    pub log_len: Vec<f64>,
}

/// Gradients of a scalar through a kernel matrix: with respect to the kernel's parameters and, where
/// asked for, to the points of either side.
#[derive(Clone, Debug, PartialEq)]
pub struct ArdSeGrad {
    /// `∂/∂ ln s²`.
    pub log_var: f64,
    /// `∂/∂ ln ℓ_q`.
    pub log_len: Vec<f64>,
}

impl ArdSe {
    /// A kernel with variance `var` and the same length scale `len` in all `dim` coordinates.
    pub fn isotropic(dim: usize, var: f64, len: f64) -> Self {
        Self {
            log_var: var.ln(),
            log_len: vec![len.ln(); dim],
        }
    }

    /// Input coordinates.
    pub fn dim(&self) -> usize {
        self.log_len.len()
    }

    /// `s²`, the kernel's value at zero distance.
    pub fn variance(&self) -> f64 {
        self.log_var.exp()
    }

    /// The kernel matrix `K(a, b)` (`a.ncols() × b.ncols()`), points as columns.
    pub fn matrix(&self, a: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
        assert!(
            a.nrows() == self.dim() && b.nrows() == self.dim(),
            "kernel: points of {} and {} coordinates for a kernel over {}",
            a.nrows(),
            b.nrows(),
            self.dim()
        );
        let inv_len: Vec<f64> = self.log_len.iter().map(|l| (-l).exp()).collect();
        let s2 = self.variance();
        DMatrix::from_fn(a.ncols(), b.ncols(), |i, j| {
            let d2: f64 = (0..self.dim())
                .map(|q| ((a[(q, i)] - b[(q, j)]) * inv_len[q]).powi(2))
                .sum();
            s2 * (-0.5 * d2).exp()
        })
    }

    /// Adds into `g` the gradient of `Σ_ij kbar_ij K_ij` (`k` = [`ArdSe::matrix`]`(a, b)`) with respect to
    /// the kernel's parameters, and into `ga` / `gb` (same shapes as `a` / `b`) with respect to the points.
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        k: &DMatrix<f64>,
        kbar: &DMatrix<f64>,
        g: &mut ArdSeGrad,
        mut ga: Option<&mut DMatrix<f64>>,
        mut gb: Option<&mut DMatrix<f64>>,
    ) {
        assert_eq!(
            k.shape(),
            (a.ncols(), b.ncols()),
            "kernel backward: K shape"
        );
        assert_eq!(kbar.shape(), k.shape(), "kernel backward: adjoint shape");
        let inv_len2: Vec<f64> = self.log_len.iter().map(|l| (-2.0 * l).exp()).collect();
        for j in 0..b.ncols() {
            for i in 0..a.ncols() {
                let w = kbar[(i, j)] * k[(i, j)];
                if w == 0.0 {
                    continue;
                }
                g.log_var += w;
                for q in 0..self.dim() {
                    let d = a[(q, i)] - b[(q, j)];
                    g.log_len[q] += w * d * d * inv_len2[q];
                    let t = w * d * inv_len2[q];
                    if let Some(ga) = ga.as_deref_mut() {
                        ga[(q, i)] -= t;
                    }
                    if let Some(gb) = gb.as_deref_mut() {
                        gb[(q, j)] += t;
                    }
                }
            }
        }
    }
}

impl ArdSeGrad {
    /// Zero gradients for a kernel over `dim` coordinates.
    pub fn zeros(dim: usize) -> Self {
        Self {
            log_var: 0.0,
            log_len: vec![0.0; dim],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn kernel_gradients_match_central_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let k = ArdSe {
            log_var: 0.3,
            log_len: vec![-0.2, 0.4, 0.1],
        };
        let a = DMatrix::from_fn(3, 4, |_, _| rng.random_range(-1.0..1.0));
        let b = DMatrix::from_fn(3, 5, |_, _| rng.random_range(-1.0..1.0));
        let kbar = DMatrix::from_fn(4, 5, |_, _| rng.random_range(-1.0..1.0));
        let f = |k: &ArdSe, a: &DMatrix<f64>, b: &DMatrix<f64>| k.matrix(a, b).dot(&kbar);
        let km = k.matrix(&a, &b);
        let mut g = ArdSeGrad::zeros(3);
        let (mut ga, mut gb) = (DMatrix::zeros(3, 4), DMatrix::zeros(3, 5));
        k.backward(&a, &b, &km, &kbar, &mut g, Some(&mut ga), Some(&mut gb));
        let h = 1e-6;
        let cd = |fp: f64, fm: f64| (fp - fm) / (2.0 * h);
        let mut kp = k.clone();
        kp.log_var += h;
        let mut km_ = k.clone();
        km_.log_var -= h;
        assert!((cd(f(&kp, &a, &b), f(&km_, &a, &b)) - g.log_var).abs() < 1e-7);
        for q in 0..3 {
            let (mut kp, mut km_) = (k.clone(), k.clone());
            kp.log_len[q] += h;
            km_.log_len[q] -= h;
            assert!((cd(f(&kp, &a, &b), f(&km_, &a, &b)) - g.log_len[q]).abs() < 1e-7);
        }
        for (i, j) in [(0, 0), (2, 3), (1, 1)] {
            let (mut ap, mut am) = (a.clone(), a.clone());
            ap[(i, j)] += h;
            am[(i, j)] -= h;
            assert!((cd(f(&k, &ap, &b), f(&k, &am, &b)) - ga[(i, j)]).abs() < 1e-7);
            let (mut bp, mut bm) = (b.clone(), b.clone());
            bp[(i, j)] += h;
            bm[(i, j)] -= h;
            assert!((cd(f(&k, &a, &bp), f(&k, &a, &bm)) - gb[(i, j)]).abs() < 1e-7);
        }
    }

    #[test]
    fn the_kernel_is_its_variance_at_zero_distance_and_decays_by_length_scale() {
        let k = ArdSe::isotropic(2, 2.0, 0.5);
        let a = DMatrix::from_column_slice(2, 2, &[0.0, 0.0, 0.5, 0.0]);
        let m = k.matrix(&a, &a);
        assert!((m[(0, 0)] - 2.0).abs() < 1e-12);
        // one length scale apart: s² e^{−1/2}
        assert!((m[(0, 1)] - 2.0 * (-0.5f64).exp()).abs() < 1e-12);
        assert_eq!(m[(0, 1)], m[(1, 0)]);
    }
}

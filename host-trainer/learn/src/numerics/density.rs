//! Log-densities and their gradients: diagonal Gaussians over parameter vectors (priors, the hyper-prior)
//! and the Gaussian likelihood with a learned log-std per output dimension.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

/// `ln √(2π)`.
pub const LN_SQRT_2PI: f64 = 0.918_938_533_204_672_8;

/// A Gaussian with diagonal covariance, `N(mean, diag(exp(log_var)))`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DiagGaussian {
    /// Mean per coordinate.
    pub mean: Vec<f32>,
    /// Log-variance per coordinate.
    pub log_var: Vec<f32>,
}

impl DiagGaussian {
    /// Number of coordinates.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// `Σ_i w_i · ln N(x_i; mean_i, exp(log_var_i))` with per-coordinate weights `weight(i)`; when
    /// `grad_x` is given, adds the gradient with respect to `x` into it.
    pub fn log_prob(
        &self,
        x: &[f32],
        weight: impl Fn(usize) -> f64,
        grad_x: Option<&mut [f32]>,
    ) -> f64 {
        weighted_log_prob(x, &self.mean, &self.log_var, weight, grad_x)
    }
}

/// `Σ_i w_i · ln N(x_i; m_i, exp(lv_i))`, adding `∂/∂x` into `grad_x` if given.
pub fn weighted_log_prob(
    x: &[f32],
    mean: &[f32],
    log_var: &[f32],
    weight: impl Fn(usize) -> f64,
    mut grad_x: Option<&mut [f32]>,
) -> f64 {
    assert_eq!(x.len(), mean.len(), "log_prob: dimension");
    assert_eq!(x.len(), log_var.len(), "log_prob: dimension");
    let mut total = 0.0;
    for i in 0..x.len() {
        let w = weight(i);
        let lv = f64::from(log_var[i]);
        let inv_var = (-lv).exp();
        let d = f64::from(x[i]) - f64::from(mean[i]);
        total += w * (-0.5 * d * d * inv_var - 0.5 * lv - LN_SQRT_2PI);
        if let Some(g) = grad_x.as_deref_mut() {
            g[i] += (-w * d * inv_var) as f32;
        }
    }
    total
}

/// `Σ_i w_i · ln N(x_i; m_i, v_i)` with the variances and weights fixed: precomputed once so that each
/// evaluation is one pass of multiply-adds (no `exp` per coordinate).
#[derive(Clone, Debug)]
pub struct WeightedGaussian {
    mean: Vec<f32>,
    /// `w_i / v_i`
    w_inv_var: Vec<f32>,
    /// `Σ_i w_i (−½ ln v_i − ln √(2π))`
    constant: f64,
}

impl WeightedGaussian {
    /// Prepares `dist` with per-coordinate weights `weight(i)`.
    pub fn new(dist: &DiagGaussian, weight: impl Fn(usize) -> f64) -> Self {
        let mut constant = 0.0;
        let w_inv_var = dist
            .log_var
            .iter()
            .enumerate()
            .map(|(i, &lv)| {
                let w = weight(i);
                constant += w * (-0.5 * f64::from(lv) - LN_SQRT_2PI);
                (w * (-f64::from(lv)).exp()) as f32
            })
            .collect();
        Self {
            mean: dist.mean.clone(),
            w_inv_var,
            constant,
        }
    }

    /// The weighted log-density at `x`, adding its gradient into `grad_x` if given.
    pub fn log_prob(&self, x: &[f32], grad_x: Option<&mut [f32]>) -> f64 {
        assert_eq!(x.len(), self.mean.len(), "log_prob: dimension");
        if let Some(g) = grad_x {
            for (((gi, &xi), &m), &a) in g.iter_mut().zip(x).zip(&self.mean).zip(&self.w_inv_var) {
                *gi -= a * (xi - m);
            }
        }
        // 16 partial sums so that the loop vectorises, added up in f64
        const L: usize = 16;
        let (cx, cm, ca) = (
            x.chunks_exact(L),
            self.mean.chunks_exact(L),
            self.w_inv_var.chunks_exact(L),
        );
        let mut sq: f64 = cx
            .remainder()
            .iter()
            .zip(cm.remainder())
            .zip(ca.remainder())
            .map(|((&xi, &m), &a)| f64::from((xi - m) * (xi - m) * a))
            .sum();
        let mut acc = [0.0f32; L];
        for ((xc, mc), ac) in cx.zip(cm).zip(ca) {
            for t in 0..L {
                let d = xc[t] - mc[t];
                acc[t] += d * d * ac[t];
            }
        }
        sq += acc.iter().map(|&v| f64::from(v)).sum::<f64>();
        self.constant - 0.5 * sq
    }
}

/// Columns `start .. start + len` of a batch: the points of one task.
pub type Segment = (usize, usize);

/// Average (over each segment's points) Gaussian log-likelihood of the targets `y` under predictions `f`
/// (both `d × n`) with log-std `log_std` (length `d`): per point `Σ_d ln N(y; f, exp(2 s_d))`. One value
/// per segment.
pub fn segment_log_lik(
    f: &DMatrix<f32>,
    y: &DMatrix<f32>,
    log_std: &[f32],
    segs: &[Segment],
) -> Vec<f64> {
    let d = f.nrows();
    let inv_var: Vec<f64> = log_std
        .iter()
        .map(|&s| (-2.0 * f64::from(s)).exp())
        .collect();
    let norm: f64 = log_std.iter().map(|&s| f64::from(s)).sum::<f64>() + d as f64 * LN_SQRT_2PI;
    segs.iter()
        .map(|&(start, len)| {
            let mut sq = 0.0;
            for c in start..start + len {
                for r in 0..d {
                    let e = f64::from(y[(r, c)]) - f64::from(f[(r, c)]);
                    sq += e * e * inv_var[r];
                }
            }
            -0.5 * sq / len as f64 - norm
        })
        .collect()
}

/// Gradient of `Σ_seg w_seg · segment_log_lik(seg)`: writes `∂/∂f` into `d_f` (`d × n`, overwritten;
/// columns outside the segments are zero) and adds `∂/∂log_std` into `d_log_std`.
pub fn segment_log_lik_grad(
    f: &DMatrix<f32>,
    y: &DMatrix<f32>,
    log_std: &[f32],
    segs: &[Segment],
    seg_weights: &[f64],
    d_f: &mut DMatrix<f32>,
    d_log_std: &mut [f32],
) {
    let d = f.nrows();
    if d_f.shape() != f.shape() {
        *d_f = DMatrix::zeros(f.nrows(), f.ncols());
    } else {
        d_f.fill(0.0);
    }
    let inv_var: Vec<f64> = log_std
        .iter()
        .map(|&s| (-2.0 * f64::from(s)).exp())
        .collect();
    let mut ds = vec![0.0f64; d];
    for (&(start, len), &w) in segs.iter().zip(seg_weights) {
        let a = w / len as f64;
        for c in start..start + len {
            for r in 0..d {
                let e = f64::from(y[(r, c)]) - f64::from(f[(r, c)]);
                d_f[(r, c)] = (a * e * inv_var[r]) as f32;
                ds[r] += a * (e * e * inv_var[r] - 1.0);
            }
        }
    }
    for (g, v) in d_log_std.iter_mut().zip(ds) {
        *g += v as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_prob_matches_the_closed_form_and_its_gradient_the_finite_difference() {
        let g = DiagGaussian {
            mean: vec![0.5, -1.0],
            log_var: vec![0.2f32.ln(), 2.0f32.ln()],
        };
        let x = [0.1f32, 0.7];
        let lp = g.log_prob(&x, |_| 1.0, None);
        let want: f64 = [(0.1f64, 0.5f64, 0.2f64), (0.7, -1.0, 2.0)]
            .iter()
            .map(|&(x, m, v)| {
                -0.5 * (x - m) * (x - m) / v - 0.5 * (2.0 * std::f64::consts::PI * v).ln()
            })
            .sum();
        assert!((lp - want).abs() < 1e-6, "{lp} vs {want}");
        let mut grad = [0.0f32; 2];
        g.log_prob(&x, |i| if i == 0 { 0.5 } else { 2.0 }, Some(&mut grad));
        assert!((grad[0] - 0.5 * -(0.1 - 0.5) / 0.2).abs() < 1e-5);
        assert!((grad[1] - 2.0 * -(0.7 + 1.0) / 2.0).abs() < 1e-5);
        let w = |i: usize| if i == 0 { 0.5 } else { 2.0 };
        let prepared = WeightedGaussian::new(&g, w);
        let mut g2 = [0.0f32; 2];
        assert!((prepared.log_prob(&x, Some(&mut g2)) - g.log_prob(&x, w, None)).abs() < 1e-6);
        assert!((g2[0] - grad[0]).abs() < 1e-5 && (g2[1] - grad[1]).abs() < 1e-5);
    }

    #[test]
    fn likelihood_gradient_matches_central_differences() {
        let f =
            DMatrix::from_row_slice(2, 5, &[0.1, 0.4, -0.3, 0.9, 0.0, 1.0, -1.0, 0.5, 0.2, 0.3]);
        let y =
            DMatrix::from_row_slice(2, 5, &[0.0, 0.5, -0.1, 1.2, 0.4, 0.8, -0.6, 0.1, 0.0, 0.9]);
        let s = [-0.5f32, 0.3];
        let segs = [(0, 2), (2, 3)];
        let w = [0.7, -1.3];
        let obj = |f: &DMatrix<f32>, s: &[f32]| -> f64 {
            segment_log_lik(f, &y, s, &segs)
                .iter()
                .zip(&w)
                .map(|(a, b)| a * b)
                .sum()
        };
        let mut df = DMatrix::zeros(2, 5);
        let mut ds = [0.0f32; 2];
        segment_log_lik_grad(&f, &y, &s, &segs, &w, &mut df, &mut ds);
        let h = 1e-3f32;
        for k in 0..10 {
            let (mut a, mut b) = (f.clone(), f.clone());
            a[k] += h;
            b[k] -= h;
            let fd = (obj(&a, &s) - obj(&b, &s)) / (2.0 * f64::from(h));
            assert!(
                (fd - f64::from(df[k])).abs() < 1e-3,
                "f[{k}]: {fd} vs {}",
                df[k]
            );
        }
        for k in 0..2 {
            let (mut a, mut b) = (s, s);
            a[k] += h;
            b[k] -= h;
            let fd = (obj(&f, &a) - obj(&f, &b)) / (2.0 * f64::from(h));
            assert!(
                (fd - f64::from(ds[k])).abs() < 1e-3,
                "s[{k}]: {fd} vs {}",
                ds[k]
            );
        }
    }
}

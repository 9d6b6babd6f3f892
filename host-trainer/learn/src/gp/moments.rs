//! Exact moment matching of the sparse GPs under a Gaussian input, as PILCO ("PILCO: A Model-Based and
//! Data-Efficient Approach to Policy Search", M. P. Deisenroth, C. E. Rasmussen, ICML 2011) does for full
//! GPs and ML-GP's controller for its sparse ones: for `x ~ N(μ, Σ)`, the mean and covariance of the
//! outputs `f(x)` (all output dimensions jointly, the inducing distribution integrated out) and the
//! input–output covariance `Cov[x, f(x)]`.
//!
//! With the whitened `q(v) = N(m, LLᵀ)` of each output, the unwhitened weights are `β = L_zz⁻ᵀ m` and the
//! variance correction `R = L_zz⁻ᵀ (I − LLᵀ) L_zz⁻¹`, so that at a point `E f = k_z(x)ᵀ β` and
//! `var f = s² − k_z(x)ᵀ R k_z(x)`. Under `N(μ, Σ)`, with `Λ = diag(ℓ²)` and `ν_i = z_i − μ`:
//!
//! ```text
//! E f_a      = Σ_i β_ai q_ai,   q_ai = s_a² |ΣΛ_a⁻¹ + I|^{−½} exp(−½ ν_iᵀ (Σ + Λ_a)⁻¹ ν_i)
//! E f_a f_b  = β_aᵀ Q_ab β_b + δ_ab (s_a² − tr(R_a Q_aa))
//! Q_ab,ij    = k_a(z_i, μ) k_b(z_j, μ) |R_ab|^{−½} exp(½ w_ijᵀ R_ab⁻¹ Σ w_ij),
//!              R_ab = Σ(Λ_a⁻¹ + Λ_b⁻¹) + I,  w_ij = Λ_a⁻¹ ν_i + Λ_b⁻¹ ν_j
//! Cov[x, f_a] = Σ (Σ + Λ_a)⁻¹ Σ_i β_ai q_ai ν_i
//! ```
//!
//! The exponents are added in logarithms before one `exp` per entry (large length-scale ratios overflow
//! otherwise).

use nalgebra::{DMatrix, DVector};

use super::chol::{self, NotPositiveDefinite};
use super::svgp::{BASE_JITTER, OutputGp};
use crate::numerics::exp::exp_in_place;

/// One output prepared for prediction: inducing inputs, kernel, `β` and `R`.
#[derive(Clone, Debug)]
struct Prepared {
    z: DMatrix<f64>,
    log_var: f64,
    /// `ℓ_q²`
    len2: DVector<f64>,
    beta: DVector<f64>,
    r: DMatrix<f64>,
}

/// The outputs' GPs prepared for predictions at points and under Gaussian inputs.
#[derive(Clone, Debug)]
pub struct Predictor {
    outputs: Vec<Prepared>,
    /// Every output has the same kernel and inducing inputs.
    shared: bool,
}

/// The moments of the outputs under a Gaussian input.
#[derive(Clone, Debug, PartialEq)]
pub struct Moments {
    /// `E f` (one entry per output).
    pub mean: DVector<f64>,
    /// `Cov[f]` (outputs × outputs).
    pub cov: DMatrix<f64>,
    /// `Cov[x, f]` (input coordinates × outputs).
    pub input_cov: DMatrix<f64>,
    /// `Σ⁻¹ Cov[x, f]`, computed without inverting `Σ` (`(Σ + Λ_a)⁻¹ Σ_i β_ai q_ai ν_i`), so that it exists
    /// for a singular input covariance: what chains the covariance through a map of the input
    /// (`Cov[s, f] = Cov[s, x] Σ⁻¹ Cov[x, f]`).
    pub input_cov_factor: DMatrix<f64>,
}

impl Predictor {
    /// Prepares every output: one Cholesky factor of its `K_zz` and two triangular solves (also when
    /// the outputs share their kernel: `R` differs by output).
    pub fn new(outputs: &[OutputGp]) -> Result<Self, NotPositiveDefinite> {
        // one output takes the pairwise path (the same bits as before the shared one existed)
        let shared = outputs.len() > 1
            && outputs
                .iter()
                .all(|o| o.kernel == outputs[0].kernel && o.z == outputs[0].z);
        let outputs = outputs
            .iter()
            .map(|o| {
                let mm = o.z.ncols();
                let (lz, _) = chol::jittered(&o.kernel.matrix(&o.z, &o.z), BASE_JITTER)?;
                let inv_t = |b: &DMatrix<f64>| {
                    lz.tr_solve_lower_triangular(b)
                        .expect("moments: a Cholesky factor is non-singular")
                };
                let beta = inv_t(&DMatrix::from_column_slice(mm, 1, o.m.as_slice()));
                let ls = o.l.lower_triangle();
                let core = DMatrix::identity(mm, mm) - &ls * ls.transpose();
                // L_zz⁻ᵀ C L_zz⁻¹ = L_zz⁻ᵀ (L_zz⁻ᵀ Cᵀ)ᵀ, C symmetric
                let r = inv_t(&inv_t(&core).transpose());
                Ok(Prepared {
                    z: o.z.clone(),
                    log_var: o.kernel.log_var,
                    len2: DVector::from_iterator(
                        o.kernel.dim(),
                        o.kernel.log_len.iter().map(|l| (2.0 * l).exp()),
                    ),
                    beta: beta.column(0).into_owned(),
                    r: 0.5 * (&r + r.transpose()),
                })
            })
            .collect::<Result<_, _>>()?;
        Ok(Self { outputs, shared })
    }

    /// Output dimensions.
    pub fn outputs(&self) -> usize {
        self.outputs.len()
    }

    /// Input coordinates.
    pub fn input_dim(&self) -> usize {
        self.outputs.first().map_or(0, |o| o.z.nrows())
    }

    /// The predictive mean and (noise-free) variance of every output at the point `x`.
    pub fn point(&self, x: &DVector<f64>) -> (DVector<f64>, DVector<f64>) {
        let n = self.outputs.len();
        let (mut mean, mut var) = (DVector::zeros(n), DVector::zeros(n));
        for (a, o) in self.outputs.iter().enumerate() {
            let k = DVector::from_fn(o.z.ncols(), |i, _| {
                let d2: f64 = (0..x.len())
                    .map(|q| (o.z[(q, i)] - x[q]).powi(2) / o.len2[q])
                    .sum();
                (o.log_var - 0.5 * d2).exp()
            });
            mean[a] = k.dot(&o.beta);
            var[a] = o.log_var.exp() - k.dot(&(&o.r * &k));
        }
        (mean, var)
    }

    /// [`Predictor::point`] into caller-owned buffers (`scratch` is reused, so a warm caller allocates
    /// nothing): every output's predictive mean at `x` into `mean`, and, when `var` is given, its
    /// noise-free variance into it (the `M²` part; skipped without).
    pub fn point_into(
        &self,
        x: &[f64],
        scratch: &mut Vec<f64>,
        mean: &mut [f64],
        mut var: Option<&mut [f64]>,
    ) {
        let k = scratch;
        for (a, o) in self.outputs.iter().enumerate() {
            let mm = o.z.ncols();
            k.clear();
            k.extend((0..mm).map(|i| {
                let zi = o.z.column(i);
                let mut d2 = 0.0;
                for q in 0..x.len() {
                    let d = zi[q] - x[q];
                    d2 += d * d / o.len2[q];
                }
                o.log_var - 0.5 * d2
            }));
            exp_in_place(k);
            mean[a] = dot(k, o.beta.as_slice());
            if let Some(v) = var.as_deref_mut() {
                let quad: f64 = (0..mm)
                    .map(|j| k[j] * dot(k, o.r.column(j).as_slice()))
                    .sum();
                v[a] = o.log_var.exp() - quad;
            }
        }
    }

    /// The outputs' moments under the input `N(mu, sigma)`. An input the formulas cannot take (a
    /// non-finite entry, or a `Σ` so far from positive semi-definite that `Σ + Λ` has no Cholesky
    /// factor) gives NaN moments, never a panic: a rollout that diverged ranks last in the controller.
    /// Two or more outputs that share one kernel and one set of inducing inputs
    /// ([`Svgp::shares_kernel`]: trained with `[gp] shared_kernel`, or never trained) share one `Q`
    /// matrix: `M²` exponentials instead of `M²` per pair of outputs (the same values up to rounding).
    ///
    /// [`Svgp::shares_kernel`]: super::svgp::Svgp::shares_kernel
    pub fn moments(&self, mu: &DVector<f64>, sigma: &DMatrix<f64>) -> Moments {
        self.moments_with(mu, sigma, self.shared)
    }

    /// [`Predictor::moments`], with the shared-kernel path taken only when `shared` (and the outputs
    /// do share): the tests compare both paths.
    fn moments_with(&self, mu: &DVector<f64>, sigma: &DMatrix<f64>, shared: bool) -> Moments {
        let dq = self.input_dim();
        assert!(
            mu.len() == dq && sigma.shape() == (dq, dq),
            "moments: an input of {dq} coordinates"
        );
        let n = self.outputs.len();
        let nan = || Moments {
            mean: DVector::from_element(n, f64::NAN),
            cov: DMatrix::from_element(n, n, f64::NAN),
            input_cov: DMatrix::from_element(dq, n, f64::NAN),
            input_cov_factor: DMatrix::from_element(dq, n, f64::NAN),
        };
        if mu.iter().chain(sigma.iter()).any(|v| !v.is_finite()) {
            return nan();
        }
        let shared = shared && self.shared;
        let ident = DMatrix::<f64>::identity(dq, dq);
        let mut mean = DVector::zeros(n);
        let mut input_cov = DMatrix::zeros(dq, n);
        let mut input_cov_factor = DMatrix::zeros(dq, n);
        // per kernel (one when shared): Λ⁻¹ν and ln k(z_i, μ)
        let mut nus = Vec::with_capacity(n);
        let mut terms = None;
        for (a, o) in self.outputs.iter().enumerate() {
            if !shared || terms.is_none() {
                let Some(t) = KernelTerms::new(o, mu, sigma, &ident) else {
                    return nan();
                };
                terms = Some(t);
            }
            let t = terms.as_ref().expect("kernel terms computed");
            let bq = o.beta.component_mul(&t.q);
            mean[a] = bq.sum();
            // Σ (Σ + Λ)⁻¹ Σ_i β_i q_i ν_i
            let weighted = &t.nu * &bq;
            let factor = t.l_inv.tr_mul(&(&t.l_inv * &weighted));
            input_cov.set_column(a, &(sigma * &factor));
            input_cov_factor.set_column(a, &factor);
            if !shared || a == 0 {
                let inv_lam_nu =
                    DMatrix::from_fn(dq, t.nu.ncols(), |q, i| t.nu[(q, i)] / o.len2[q]);
                let log_k = DVector::from_fn(t.nu.ncols(), |i, _| {
                    o.log_var - 0.5 * t.nu.column(i).dot(&inv_lam_nu.column(i))
                });
                nus.push((inv_lam_nu, log_k));
            }
        }
        let mut cov = DMatrix::zeros(n, n);
        if shared {
            // one Q for every pair: (Q βa)_j and tr(Ra Q), column by column
            let o = &self.outputs[0];
            let mm = o.beta.len();
            let mut q_beta = vec![vec![0.0; mm]; n];
            let mut tr = vec![0.0; n];
            let streamed = q_columns(o, o, &nus[0], &nus[0], sigma, &ident, |j, col| {
                for (a, oa) in self.outputs.iter().enumerate() {
                    q_beta[a][j] = dot(col, oa.beta.as_slice());
                    tr[a] += dot(col, oa.r.column(j).as_slice());
                }
            });
            if streamed.is_none() {
                return nan();
            }
            for a in 0..n {
                for b in a..n {
                    let mut e = dot(&q_beta[a], self.outputs[b].beta.as_slice());
                    if a == b {
                        e += self.outputs[a].log_var.exp() - tr[a];
                    }
                    let c = e - mean[a] * mean[b];
                    cov[(a, b)] = c;
                    cov[(b, a)] = c;
                }
            }
        } else {
            for a in 0..n {
                for b in a..n {
                    let (oa, ob) = (&self.outputs[a], &self.outputs[b]);
                    // Q_ab column by column, never stored: βaᵀ Q βb and, on the diagonal, tr(R Q)
                    let (mut e, mut tr) = (0.0, 0.0);
                    let streamed = q_columns(oa, ob, &nus[a], &nus[b], sigma, &ident, |j, col| {
                        e += dot(col, oa.beta.as_slice()) * ob.beta[j];
                        if a == b {
                            tr += dot(col, oa.r.column(j).as_slice());
                        }
                    });
                    if streamed.is_none() {
                        return nan();
                    }
                    if a == b {
                        e += oa.log_var.exp() - tr;
                    }
                    let c = e - mean[a] * mean[b];
                    cov[(a, b)] = c;
                    cov[(b, a)] = c;
                }
            }
        }
        Moments {
            mean,
            cov,
            input_cov,
            input_cov_factor,
        }
    }
}

/// One kernel's terms under the input `N(μ, Σ)`: `ν_i = z_i − μ` (`dq × M`), the inverse factor of
/// `Σ + Λ` and `q_i` (see the module docs).
struct KernelTerms {
    nu: DMatrix<f64>,
    l_inv: DMatrix<f64>,
    q: DVector<f64>,
}

impl KernelTerms {
    /// None when `Σ + Λ` has no Cholesky factor.
    fn new(
        o: &Prepared,
        mu: &DVector<f64>,
        sigma: &DMatrix<f64>,
        ident: &DMatrix<f64>,
    ) -> Option<Self> {
        let (dq, mm) = (mu.len(), o.z.ncols());
        let nu = DMatrix::from_fn(dq, mm, |q, i| o.z[(q, i)] - mu[q]);
        let lam = DMatrix::from_diagonal(&o.len2);
        let ch = (sigma + &lam).cholesky()?;
        // (Σ + Λ)⁻¹ = L⁻ᵀL⁻¹: the dq × dq inverse factor once, then one product for all M
        // columns (a triangular solve per column costs more than the product at these sizes)
        let l = ch.l();
        let l_inv = l.solve_lower_triangular(ident)?;
        let whitened = &l_inv * &nu;
        // |ΣΛ⁻¹ + I| = |Σ + Λ| / |Λ|
        let log_det = 2.0 * l.diagonal().map(f64::ln).sum() - o.len2.map(f64::ln).sum();
        let q = DVector::from_fn(mm, |i, _| {
            let quad = whitened.column(i).norm_squared();
            (o.log_var - 0.5 * log_det - 0.5 * quad).exp()
        });
        Some(Self { nu, l_inv, q })
    }
}

/// Streams the columns of `Q_ab` (never stored) to `visit(j, column j)`, from each kernel's `Λ⁻¹ν` and
/// `ln k(z_i, μ)`; None when `R_ab` is singular.
fn q_columns(
    oa: &Prepared,
    ob: &Prepared,
    (wa, ka): &(DMatrix<f64>, DVector<f64>),
    (wb, kb): &(DMatrix<f64>, DVector<f64>),
    sigma: &DMatrix<f64>,
    ident: &DMatrix<f64>,
    mut visit: impl FnMut(usize, &[f64]),
) -> Option<()> {
    let dq = ident.nrows();
    let inv_sum = DMatrix::from_diagonal(&DVector::from_fn(dq, |q, _| {
        1.0 / oa.len2[q] + 1.0 / ob.len2[q]
    }));
    let r = sigma * inv_sum + ident;
    let lu = r.clone().lu();
    let t = lu.solve(sigma)?;
    let t = 0.5 * (&t + t.transpose());
    let log_det_r = lu.determinant().ln();
    // ½ w_ijᵀ T w_ij = ½ (aᵢᵀTaᵢ + bⱼᵀTbⱼ) + aᵢᵀ T bⱼ
    let ta = &t * wa;
    let tb = &t * wb;
    // by the packed product: nalgebra's tr_mul is a loop of dot products
    let cross = wa.transpose() * &tb;
    let (ma, mb) = (wa.ncols(), wb.ncols());
    let u: Vec<f64> = (0..ma)
        .map(|i| ka[i] + 0.5 * wa.column(i).dot(&ta.column(i)) - 0.5 * log_det_r)
        .collect();
    let mut col = vec![0.0; ma];
    for j in 0..mb {
        let vj = kb[j] + 0.5 * wb.column(j).dot(&tb.column(j));
        // slices, not nalgebra's strided iterator: this loop then vectorises
        for ((c, &ui), &x) in col.iter_mut().zip(&u).zip(cross.column(j).as_slice()) {
            *c = ui + vj + x;
        }
        exp_in_place(&mut col);
        visit(j, &col);
    }
    Some(())
}

/// `Σ aᵢ bᵢ` with eight partial sums (so that the loop vectorises).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    acc.iter().sum::<f64>() + tail
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gp::kernel::ArdSe;
    use crate::gp::svgp::Svgp;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    fn model(rng: &mut ChaCha8Rng) -> Svgp {
        let (dq, m) = (3, 8);
        let z = DMatrix::from_fn(dq, m, |_, _| rng.random_range(-1.5..1.5));
        let mut model = Svgp::new(dq, 0, 2, 1, z, 0.1);
        for o in &mut model.outputs {
            o.kernel = ArdSe {
                log_var: rng.random_range(-0.3..0.3),
                log_len: (0..dq).map(|_| rng.random_range(-0.2..0.5)).collect(),
            };
            o.z.iter_mut()
                .for_each(|v| *v += rng.random_range(-0.2..0.2));
            random_q(o, rng);
        }
        model
    }

    /// A random `q(v)`: means in ±1.5, a lower factor with diagonal 0.2–0.6 and small off-diagonals.
    fn random_q(o: &mut OutputGp, rng: &mut ChaCha8Rng) {
        let m = o.m.len();
        o.m.iter_mut()
            .for_each(|v| *v = rng.random_range(-1.5..1.5));
        for j in 0..m {
            for i in j..m {
                o.l[(i, j)] = if i == j {
                    rng.random_range(0.2..0.6)
                } else {
                    rng.random_range(-0.1..0.1)
                };
            }
        }
    }

    #[test]
    fn the_allocation_free_point_prediction_equals_the_plain_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let s = model(&mut rng);
        let p = Predictor::new(&s.outputs).unwrap();
        let dq = p.input_dim();
        for _ in 0..5 {
            let x = DVector::from_fn(dq, |_, _| rng.random_range(-1.5..1.5));
            let (m, v) = p.point(&x);
            let (mut m2, mut v2) = (vec![0.0; p.outputs()], vec![0.0; p.outputs()]);
            let mut scratch = Vec::new();
            p.point_into(x.as_slice(), &mut scratch, &mut m2, Some(&mut v2));
            let mut m3 = vec![0.0; p.outputs()];
            p.point_into(x.as_slice(), &mut scratch, &mut m3, None);
            for a in 0..p.outputs() {
                assert!((m[a] - m2[a]).abs() < 1e-12 * (1.0 + m[a].abs()));
                assert!((v[a] - v2[a]).abs() < 1e-12 * (1.0 + v[a].abs()));
                assert_eq!(m2[a], m3[a]);
            }
        }
    }

    #[test]
    fn point_predictions_match_the_whitened_form() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let m = model(&mut rng);
        let p = Predictor::new(&m.outputs).unwrap();
        let xs = DMatrix::from_fn(3, 5, |_, _| rng.random_range(-1.0..1.0));
        for (a, o) in m.outputs.iter().enumerate() {
            let (mean, var) = o.predict(&xs).unwrap();
            for c in 0..5 {
                let (pm, pv) = p.point(&xs.column(c).into_owned());
                assert!((pm[a] - mean[c]).abs() < 1e-9, "{} vs {}", pm[a], mean[c]);
                assert!((pv[a] - var[c]).abs() < 1e-9, "{} vs {}", pv[a], var[c]);
            }
        }
    }

    #[test]
    fn moments_match_monte_carlo_propagation_of_the_same_gp() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let m = model(&mut rng);
        let p = Predictor::new(&m.outputs).unwrap();
        let mu = DVector::from_column_slice(&[0.2, -0.3, 0.1]);
        let a = DMatrix::from_fn(3, 3, |_, _| rng.random_range(-0.4..0.4));
        let sigma = &a * a.transpose() + DMatrix::identity(3, 3) * 0.05;
        let got = p.moments(&mu, &sigma);
        // samples x ~ N(μ, Σ); f(x) ~ N(mean(x), var(x)) independently per output
        let ch = sigma.clone().cholesky().unwrap();
        let n = 200_000;
        let (mut s1, mut s2, mut sx) = (
            DVector::<f64>::zeros(2),
            DMatrix::<f64>::zeros(2, 2),
            DMatrix::<f64>::zeros(3, 2),
        );
        let mut fs = Vec::with_capacity(n);
        for _ in 0..n {
            let e = DVector::from_fn(3, |_, _| rng.sample::<f64, _>(StandardNormal));
            let x = &mu + ch.l() * e;
            let (fm, fv) = p.point(&x);
            let f = DVector::from_fn(2, |k, _| {
                fm[k] + fv[k].max(0.0).sqrt() * rng.sample::<f64, _>(StandardNormal)
            });
            s1 += &f;
            fs.push((x, f));
        }
        let mean = s1 / n as f64;
        for (x, f) in &fs {
            let df = f - &mean;
            s2 += &df * df.transpose();
            sx += (x - &mu) * df.transpose();
        }
        let cov = s2 / (n - 1) as f64;
        let xcov = sx / (n - 1) as f64;
        for k in 0..2 {
            // standard errors: √(var/n) for the mean, ~√(2/n)·var for the variance
            let se = (cov[(k, k)] / n as f64).sqrt();
            assert!(
                (got.mean[k] - mean[k]).abs() < 5.0 * se,
                "mean {k}: {} vs MC {}",
                got.mean[k],
                mean[k]
            );
        }
        for (i, j) in [(0, 0), (0, 1), (1, 1)] {
            let tol = 5.0 * (2.0 / n as f64).sqrt() * (cov[(i, i)] * cov[(j, j)]).sqrt();
            assert!(
                (got.cov[(i, j)] - cov[(i, j)]).abs() < tol,
                "cov ({i},{j}): {} vs MC {}",
                got.cov[(i, j)],
                cov[(i, j)]
            );
        }
        for q in 0..3 {
            for k in 0..2 {
                let tol = 5.0 * (sigma[(q, q)] * cov[(k, k)] / n as f64).sqrt();
                assert!(
                    (got.input_cov[(q, k)] - xcov[(q, k)]).abs() < tol,
                    "input cov ({q},{k}): {} vs MC {}",
                    got.input_cov[(q, k)],
                    xcov[(q, k)]
                );
            }
        }
    }

    #[test]
    fn a_shared_kernel_takes_one_q_matrix_and_agrees_with_the_pairwise_path() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let (dq, m) = (3, 9);
        let z = DMatrix::from_fn(dq, m, |_, _| rng.random_range(-1.5..1.5));
        let mut s = Svgp::new(dq, 0, 3, 1, z, 0.1);
        let kernel = ArdSe {
            log_var: 0.2,
            log_len: vec![-0.1, 0.3, 0.1],
        };
        for o in &mut s.outputs {
            o.kernel = kernel.clone();
            random_q(o, &mut rng);
        }
        assert!(s.shares_kernel());
        let p = Predictor::new(&s.outputs).unwrap();
        assert!(p.shared);
        let mu = DVector::from_column_slice(&[0.3, -0.2, 0.5]);
        let a = DMatrix::from_fn(dq, dq, |_, _| rng.random_range(-0.4..0.4));
        let sigma = &a * a.transpose() + DMatrix::identity(dq, dq) * 0.02;
        let one = p.moments(&mu, &sigma);
        let pairwise = p.moments_with(&mu, &sigma, false);
        let close = |x: &DMatrix<f64>, y: &DMatrix<f64>| {
            (x - y).abs().max() <= 1e-12 * (1.0 + y.abs().max())
        };
        assert!(
            close(&one.cov, &pairwise.cov),
            "{} vs {}",
            one.cov,
            pairwise.cov
        );
        assert!(one.cov[(0, 1)].abs() > 1e-4 && one.cov[(1, 2)].abs() > 1e-4);
        assert!(close(
            &DMatrix::from_column_slice(3, 1, one.mean.as_slice()),
            &DMatrix::from_column_slice(3, 1, pairwise.mean.as_slice())
        ));
        assert!(close(&one.input_cov, &pairwise.input_cov));
        assert!(close(&one.input_cov_factor, &pairwise.input_cov_factor));
        // one output's own kernel is no longer shared
        s.outputs[2].kernel.log_len[1] += 0.01;
        assert!(!s.shares_kernel());
        assert!(!Predictor::new(&s.outputs).unwrap().shared);
    }

    #[test]
    fn an_impossible_input_gives_nan_moments_not_a_panic() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let m = model(&mut rng);
        let p = Predictor::new(&m.outputs).unwrap();
        let mu = DVector::zeros(3);
        // far from positive semi-definite: Σ + Λ has no Cholesky factor
        let bad = DMatrix::identity(3, 3) * -50.0;
        assert!(p.moments(&mu, &bad).mean.iter().all(|v| v.is_nan()));
        let nan = DMatrix::from_element(3, 3, f64::NAN);
        assert!(p.moments(&mu, &nan).cov.iter().all(|v| v.is_nan()));
    }

    #[test]
    fn a_nearly_certain_input_gives_the_point_prediction() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let m = model(&mut rng);
        let p = Predictor::new(&m.outputs).unwrap();
        let mu = DVector::from_column_slice(&[0.4, 0.0, -0.6]);
        let got = p.moments(&mu, &(DMatrix::identity(3, 3) * 1e-12));
        let (pm, pv) = p.point(&mu);
        for k in 0..2 {
            assert!((got.mean[k] - pm[k]).abs() < 1e-6);
            assert!((got.cov[(k, k)] - pv[k]).abs() < 1e-6);
        }
        assert!(got.cov[(0, 1)].abs() < 1e-6 && got.input_cov.abs().max() < 1e-9);
    }
}

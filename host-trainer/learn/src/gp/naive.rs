//! Textbook implementations of the bound and of moment matching, written as the equations read, with
//! explicit inverses and every matrix formed: what [`Svgp::elbo`] and [`Predictor::moments`] are tested
//! against (the same numbers to rounding) and benchmarked against (`cargo bench -p pacoh-learn --bench
//! gp`). Not for production use: they are slow by design.
//!
//! - [`elbo`]: the unwhitened form of the sparse variational bound (Hensman, Fusi, Lawrence, "Gaussian
//!   Processes for Big Data", UAI 2013): `q(u) = N(μ_u, S_u)` with `μ_u = L_zz m`, `S_u = L_zz L Lᵀ
//!   L_zzᵀ`; `A = K_xz K_zz⁻¹`; `q(f) = N(A μ_u, K_xx − A (K_zz − S_u) Aᵀ)` formed as a full `N × N`
//!   matrix; the unwhitened `KL(q(u) ‖ N(0, K_zz))`.
//! - [`moments`]: PILCO's formulas ("PILCO: A Model-Based and Data-Efficient Approach to Policy
//!   Search", M. P. Deisenroth, C. E. Rasmussen, ICML 2011) entry by entry, each `Q_ab,ij` from its own
//!   `w_ij` with `R_ab⁻¹` formed, the `Q` matrices stored.
//!
//! [`Svgp::elbo`]: super::svgp::Svgp::elbo
//! [`Predictor::moments`]: super::moments::Predictor::moments

use nalgebra::{DMatrix, DVector};

use super::chol::{self, NotPositiveDefinite};
use super::moments::Moments;
use super::svgp::{BASE_JITTER, Batch, LN_2PI, OutputGp, Svgp};

/// `K_zz` (jittered), its inverse, and `L_zz`.
type KzzParts = (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>);

/// `K_zz` with the jitter the fast paths' Cholesky factor needed, its inverse, and `L_zz`.
fn kzz_parts(o: &OutputGp) -> Result<KzzParts, NotPositiveDefinite> {
    let mm = o.z.ncols();
    let k = o.kernel.matrix(&o.z, &o.z);
    let (lz, jitter) = chol::jittered(&k, BASE_JITTER)?;
    let k = k + DMatrix::identity(mm, mm) * jitter;
    let inv = k
        .clone()
        .try_inverse()
        .expect("naive: a factorable K_zz is invertible");
    Ok((k, inv, lz))
}

/// The bound of [`Svgp::elbo`](super::svgp::Svgp::elbo) on `batch` with latent noise `eps`, by the
/// unwhitened textbook form.
pub fn elbo(svgp: &Svgp, batch: Batch<'_>, eps: &[Vec<f64>]) -> Result<f64, NotPositiveDefinite> {
    let h = svgp.latent_samples(eps);
    let xin = svgp.extended_inputs(batch.x, batch.task, &h);
    let n = xin.ncols();
    let mut total = -svgp.kl_latent();
    for (d, o) in svgp.outputs.iter().enumerate() {
        let mm = o.z.ncols();
        let (kzz, kinv, lz) = kzz_parts(o)?;
        let ls = o.l.lower_triangle();
        let mu_u = &lz * &o.m;
        let s_u = &lz * &ls * ls.transpose() * lz.transpose();
        let kxz = o.kernel.matrix(&xin, &o.z);
        let a = &kxz * &kinv;
        let mean = &a * &mu_u;
        let cov = o.kernel.matrix(&xin, &xin) - &a * (&kzz - &s_u) * a.transpose();
        let noise = o.log_noise.exp();
        let ell: f64 = (0..n)
            .map(|c| {
                let r = batch.y[(d, c)] - mean[c];
                -0.5 * (LN_2PI + o.log_noise) - (r * r + cov[(c, c)]) / (2.0 * noise)
            })
            .sum();
        // KL(N(μ_u, S_u) ‖ N(0, K_zz)) = ½ (tr(K⁻¹S) + μᵀK⁻¹μ − M + ln|K| − ln|S|)
        let ln_det = |m: &DMatrix<f64>| m.clone().lu().determinant().abs().ln();
        let kl = 0.5
            * ((&kinv * &s_u).trace() + mu_u.dot(&(&kinv * &mu_u)) - mm as f64 + ln_det(&kzz)
                - ln_det(&s_u));
        total += batch.scale * ell - kl;
    }
    Ok(total)
}

/// The moments of [`Predictor::moments`](super::moments::Predictor::moments) under `N(mu, sigma)`, by
/// PILCO's formulas entry by entry.
pub fn moments(
    outputs: &[OutputGp],
    mu: &DVector<f64>,
    sigma: &DMatrix<f64>,
) -> Result<Moments, NotPositiveDefinite> {
    let dq = mu.len();
    let n = outputs.len();
    let ident = DMatrix::<f64>::identity(dq, dq);
    // per output: β = K⁻¹ μ_u, R = K⁻¹ − K⁻¹ S_u K⁻¹, Λ⁻¹
    let mut prep = Vec::with_capacity(n);
    for o in outputs {
        let (_, kinv, lz) = kzz_parts(o)?;
        let ls = o.l.lower_triangle();
        let s_u = &lz * &ls * ls.transpose() * lz.transpose();
        let beta = &kinv * (&lz * &o.m);
        let r = &kinv - &kinv * s_u * &kinv;
        let inv_lam = DMatrix::from_diagonal(&DVector::from_iterator(
            dq,
            o.kernel.log_len.iter().map(|l| (-2.0 * l).exp()),
        ));
        prep.push((beta, r, inv_lam));
    }
    let k_at_mu = |o: &OutputGp, inv_lam: &DMatrix<f64>, i: usize| {
        let nu = o.z.column(i) - mu;
        (o.kernel.log_var - 0.5 * nu.dot(&(inv_lam * &nu))).exp()
    };
    let mut mean = DVector::zeros(n);
    let mut input_cov = DMatrix::zeros(dq, n);
    let mut input_cov_factor = DMatrix::zeros(dq, n);
    for (a, (o, (beta, _, inv_lam))) in outputs.iter().zip(&prep).enumerate() {
        let lam = inv_lam
            .clone()
            .try_inverse()
            .expect("naive: a diagonal of positive length scales");
        let s_lam_inv = (sigma + &lam)
            .try_inverse()
            .expect("naive: Σ + Λ is invertible");
        let det = (sigma * inv_lam + &ident).determinant();
        let mut weighted = DVector::zeros(dq);
        for i in 0..o.z.ncols() {
            let nu = o.z.column(i) - mu;
            let q = o.kernel.variance() / det.sqrt() * (-0.5 * nu.dot(&(&s_lam_inv * &nu))).exp();
            mean[a] += beta[i] * q;
            weighted += nu * (beta[i] * q);
        }
        let factor = &s_lam_inv * weighted;
        input_cov.set_column(a, &(sigma * &factor));
        input_cov_factor.set_column(a, &factor);
    }
    let mut cov = DMatrix::zeros(n, n);
    for a in 0..n {
        for b in 0..n {
            let (oa, ob) = (&outputs[a], &outputs[b]);
            let (beta_a, r_a, il_a) = &prep[a];
            let (beta_b, _, il_b) = &prep[b];
            let r = sigma * (il_a + il_b) + &ident;
            let r_inv_s = r.clone().try_inverse().expect("naive: R_ab is invertible") * sigma;
            let det = r.determinant();
            let q = DMatrix::from_fn(oa.z.ncols(), ob.z.ncols(), |i, j| {
                let w = il_a * (oa.z.column(i) - mu) + il_b * (ob.z.column(j) - mu);
                k_at_mu(oa, il_a, i) * k_at_mu(ob, il_b, j) / det.sqrt()
                    * (0.5 * w.dot(&(&r_inv_s * &w))).exp()
            });
            let mut e = beta_a.dot(&(&q * beta_b));
            if a == b {
                e += oa.kernel.variance() - (r_a * &q).trace();
            }
            cov[(a, b)] = e - mean[a] * mean[b];
        }
    }
    Ok(Moments {
        mean,
        cov,
        input_cov,
        input_cov_factor,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gp::kernel::ArdSe;
    use crate::gp::moments::Predictor;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A random model (`m` inducing points of `d0 + latent` coordinates, a non-trivial `q(v)`).
    fn model(rng: &mut ChaCha8Rng, d0: usize, latent: usize, outputs: usize, m: usize) -> Svgp {
        let q = d0 + latent;
        let z = DMatrix::from_fn(q, m, |_, _| rng.random_range(-1.5..1.5));
        let mut s = Svgp::new(d0, latent, outputs, 3, z, 0.2);
        for o in &mut s.outputs {
            o.kernel = ArdSe {
                log_var: rng.random_range(-0.3..0.3),
                log_len: (0..q).map(|_| rng.random_range(0.0..0.7)).collect(),
            };
            o.m.iter_mut()
                .for_each(|v| *v = rng.random_range(-1.0..1.0));
            for i in 0..m {
                for j in 0..=i {
                    o.l[(i, j)] = if i == j {
                        rng.random_range(0.3..0.9)
                    } else {
                        rng.random_range(-0.1..0.1)
                    };
                }
            }
        }
        for t in &mut s.tasks {
            t.mean = (0..latent).map(|_| rng.random_range(-1.0..1.0)).collect();
            t.log_var = (0..latent).map(|_| rng.random_range(-2.0..0.0)).collect();
        }
        s
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
    }

    /// The whitened, factored bound equals the textbook unwhitened one.
    #[test]
    fn the_elbo_equals_the_textbook_unwhitened_bound() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let s = model(&mut rng, 3, 2, 2, 12);
        let n = 20;
        let x = DMatrix::from_fn(3, n, |_, _| rng.random_range(-1.5..1.5));
        let y = DMatrix::from_fn(2, n, |_, _| rng.random_range(-1.0..1.0));
        let task: Vec<usize> = (0..n).map(|i| i % 3).collect();
        let eps: Vec<Vec<f64>> = (0..3).map(|_| vec![0.4, -0.7]).collect();
        let batch = || Batch {
            x: &x,
            y: &y,
            task: &task,
            scale: 2.5,
        };
        let fast = s.elbo(batch(), &eps, None).unwrap().value;
        let slow = elbo(&s, batch(), &eps).unwrap();
        assert!(close(fast, slow, 1e-9), "{fast} vs {slow}");
    }

    /// The streamed, logarithm-summed moments equal PILCO's formulas entry by entry.
    #[test]
    fn the_moments_equal_pilcos_formulas_entry_by_entry() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let s = model(&mut rng, 4, 1, 3, 15);
        let dq = 5;
        let mu = DVector::from_fn(dq, |_, _| rng.random_range(-0.5..0.5));
        let a = DMatrix::from_fn(dq, dq, |_, _| rng.random_range(-0.3..0.3));
        let sigma = &a * a.transpose();
        let fast = Predictor::new(&s.outputs).unwrap().moments(&mu, &sigma);
        let slow = moments(&s.outputs, &mu, &sigma).unwrap();
        for (x, y) in [
            (&fast.mean, &slow.mean),
            (
                &DVector::from_column_slice(fast.cov.as_slice()),
                &DVector::from_column_slice(slow.cov.as_slice()),
            ),
            (
                &DVector::from_column_slice(fast.input_cov.as_slice()),
                &DVector::from_column_slice(slow.input_cov.as_slice()),
            ),
            (
                &DVector::from_column_slice(fast.input_cov_factor.as_slice()),
                &DVector::from_column_slice(slow.input_cov_factor.as_slice()),
            ),
        ] {
            for (u, v) in x.iter().zip(y.iter()) {
                assert!(close(*u, *v, 1e-8), "{u} vs {v}");
            }
        }
    }
}

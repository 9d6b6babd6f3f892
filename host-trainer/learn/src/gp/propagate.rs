//! A Gaussian state distribution carried through one step of a GP dynamics model, as PILCO and ML-GP's
//! controller do it:
//!
//! 1. the state `s ~ N(μ, Σ)` becomes the GP's input features `φ(s)` — angles as their sine and cosine,
//!    the rest as they are ([`StateMap`]). The features' mean and covariance are exact; so is
//!    `Cov[s, φ]` for jointly Gaussian angles;
//! 2. the action (known) and the task's latent `h ~ q(h)` (independent of the state) join the features,
//!    everything is standardised, and the GP's outputs, the state change `Δ`, are moment-matched
//!    ([`crate::gp::moments`]);
//! 3. `s' = s + Δ` with `Cov[s, Δ] = Cov[s, z] Σ_z⁻¹ Cov[z, Δ]`, PILCO's approximation, which is exact for
//!    linear maps.

use nalgebra::{DMatrix, DVector};

use super::chol::NotPositiveDefinite;
use super::moments::Predictor;
use super::svgp::{LatentTask, OutputGp};

/// Which state components are angles; the features are the other components in order, then
/// `(sin, cos)` of each angle in order.
#[derive(Clone, Debug, PartialEq)]
pub struct StateMap {
    /// State components.
    pub state_dim: usize,
    /// The angles' indices (increasing).
    pub angles: Vec<usize>,
}

/// Where a feature comes from.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Feature {
    Plain(usize),
    Sin(usize),
    Cos(usize),
}

impl StateMap {
    /// Features per state.
    pub fn feature_dim(&self) -> usize {
        self.state_dim + self.angles.len()
    }

    fn features_list(&self) -> Vec<Feature> {
        let mut out: Vec<Feature> = (0..self.state_dim)
            .filter(|i| !self.angles.contains(i))
            .map(Feature::Plain)
            .collect();
        for &a in &self.angles {
            out.push(Feature::Sin(a));
            out.push(Feature::Cos(a));
        }
        out
    }

    /// The features of the state `s`.
    pub fn features(&self, s: &[f64]) -> Vec<f64> {
        self.features_list()
            .iter()
            .map(|f| match *f {
                Feature::Plain(i) => s[i],
                Feature::Sin(i) => s[i].sin(),
                Feature::Cos(i) => s[i].cos(),
            })
            .collect()
    }

    /// For `s ~ N(mu, sigma)`: the features' mean, covariance, and `Cov[s, φ(s)]` (state × features).
    pub fn moments(
        &self,
        mu: &DVector<f64>,
        sigma: &DMatrix<f64>,
    ) -> (DVector<f64>, DMatrix<f64>, DMatrix<f64>) {
        let fs = self.features_list();
        let e = |f: Feature| match f {
            Feature::Plain(i) => mu[i],
            Feature::Sin(i) => (-0.5 * sigma[(i, i)]).exp() * mu[i].sin(),
            Feature::Cos(i) => (-0.5 * sigma[(i, i)]).exp() * mu[i].cos(),
        };
        let mean = DVector::from_iterator(fs.len(), fs.iter().map(|&f| e(f)));
        // E[g'(θ)] for Stein's lemma: Cov[x, g(θ)] = Cov[x, θ] E[g'(θ)]
        let slope = |f: Feature| match f {
            Feature::Plain(i) => (i, 1.0),
            Feature::Sin(i) => (i, e(Feature::Cos(i))),
            Feature::Cos(i) => (i, -e(Feature::Sin(i))),
        };
        let second = |f: Feature, g: Feature| -> f64 {
            match (f, g) {
                (Feature::Plain(i), Feature::Plain(j)) => sigma[(i, j)] + mu[i] * mu[j],
                (Feature::Plain(i), t) | (t, Feature::Plain(i)) => {
                    let (a, d) = slope(t);
                    sigma[(i, a)] * d + mu[i] * e(t)
                }
                (f, g) => {
                    let (a, b) = (slope(f).0, slope(g).0);
                    let (va, vb, c) = (sigma[(a, a)], sigma[(b, b)], sigma[(a, b)]);
                    let em = (-0.5 * (va + vb - 2.0 * c)).exp();
                    let ep = (-0.5 * (va + vb + 2.0 * c)).exp();
                    let (dm, dp) = (mu[a] - mu[b], mu[a] + mu[b]);
                    match (f, g) {
                        (Feature::Sin(_), Feature::Sin(_)) => 0.5 * (em * dm.cos() - ep * dp.cos()),
                        (Feature::Cos(_), Feature::Cos(_)) => 0.5 * (em * dm.cos() + ep * dp.cos()),
                        // E[sin a cos b]
                        (Feature::Sin(_), Feature::Cos(_)) => 0.5 * (ep * dp.sin() + em * dm.sin()),
                        // E[cos a sin b] = E[sin b cos a]
                        _ => 0.5 * (ep * dp.sin() - em * dm.sin()),
                    }
                }
            }
        };
        let n = fs.len();
        let cov = DMatrix::from_fn(n, n, |r, c| second(fs[r], fs[c]) - mean[r] * mean[c]);
        let cross = DMatrix::from_fn(self.state_dim, n, |k, c| {
            let (a, d) = slope(fs[c]);
            sigma[(k, a)] * d
        });
        (mean, cov, cross)
    }
}

/// Affine standardisation of the GP's inputs and outputs: `z̃ = (z − mean) / std` per coordinate. It is
/// serde data as its four vectors.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(into = "ScalingState", from = "ScalingState")]
pub struct Scaling {
    /// Input means (features, action, latent).
    pub in_mean: DVector<f64>,
    /// Input standard deviations.
    pub in_std: DVector<f64>,
    /// Output (state-change) means.
    pub out_mean: DVector<f64>,
    /// Output standard deviations.
    pub out_std: DVector<f64>,
}

/// A [`Scaling`] as plain data (how it is saved).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ScalingState {
    /// [`Scaling::in_mean`].
    pub in_mean: Vec<f64>,
    /// [`Scaling::in_std`].
    pub in_std: Vec<f64>,
    /// [`Scaling::out_mean`].
    pub out_mean: Vec<f64>,
    /// [`Scaling::out_std`].
    pub out_std: Vec<f64>,
}

impl From<Scaling> for ScalingState {
    fn from(s: Scaling) -> Self {
        Self {
            in_mean: s.in_mean.as_slice().to_vec(),
            in_std: s.in_std.as_slice().to_vec(),
            out_mean: s.out_mean.as_slice().to_vec(),
            out_std: s.out_std.as_slice().to_vec(),
        }
    }
}

impl From<ScalingState> for Scaling {
    fn from(s: ScalingState) -> Self {
        Self {
            in_mean: DVector::from_vec(s.in_mean),
            in_std: DVector::from_vec(s.in_std),
            out_mean: DVector::from_vec(s.out_mean),
            out_std: DVector::from_vec(s.out_std),
        }
    }
}

impl Scaling {
    /// The identity (no standardisation) for `inputs` and `outputs` coordinates.
    pub fn identity(inputs: usize, outputs: usize) -> Self {
        Self {
            in_mean: DVector::zeros(inputs),
            in_std: DVector::from_element(inputs, 1.0),
            out_mean: DVector::zeros(outputs),
            out_std: DVector::from_element(outputs, 1.0),
        }
    }
}

/// A GP dynamics model ready to propagate state distributions: the state map, the action's dimension,
/// the standardisation, the GPs prepared for prediction, their noise variances (standardised), and the
/// task's `q(h)` (none without a latent variable).
#[derive(Clone, Debug)]
pub struct GpDynamics {
    /// State to features.
    pub map: StateMap,
    /// Action components.
    pub action_dim: usize,
    /// Inputs' and outputs' standardisation.
    pub scaling: Scaling,
    predictor: Predictor,
    noise: DVector<f64>,
    latent: Option<LatentTask>,
}

impl GpDynamics {
    /// Prepares `outputs` (one GP per state component; inputs: features, action, then `latent_dim`
    /// latent coordinates) for the task whose `q(h)` is `latent`.
    pub fn new(
        map: StateMap,
        action_dim: usize,
        scaling: Scaling,
        outputs: &[OutputGp],
        latent: Option<LatentTask>,
    ) -> Result<Self, NotPositiveDefinite> {
        let latent_dim = latent.as_ref().map_or(0, |t| t.mean.len());
        let q = map.feature_dim() + action_dim + latent_dim;
        assert_eq!(
            outputs.len(),
            map.state_dim,
            "GP dynamics: one GP per state component"
        );
        assert!(
            outputs.iter().all(|o| o.z.nrows() == q),
            "GP dynamics: the GPs' inputs are features, action and latent ({q} coordinates)"
        );
        assert!(
            scaling.in_mean.len() == q && scaling.out_mean.len() == map.state_dim,
            "GP dynamics: scaling dimensions"
        );
        Ok(Self {
            predictor: Predictor::new(outputs)?,
            noise: DVector::from_iterator(outputs.len(), outputs.iter().map(|o| o.log_noise.exp())),
            map,
            action_dim,
            scaling,
            latent,
        })
    }

    /// The same model without the GPs' noise in its predictions under uncertain inputs: [`GpDynamics::step`]
    /// then propagates the latent function's variance alone (the reference's controller's rollout).
    pub fn without_noise(mut self) -> Self {
        self.noise.fill(0.0);
        self
    }

    /// The next state's mean and covariance from `s ~ N(mu, sigma)` under `action`; the GPs' noise
    /// is included in the predicted change (unless [`GpDynamics::without_noise`]).
    pub fn step(
        &self,
        mu: &DVector<f64>,
        sigma: &DMatrix<f64>,
        action: &[f64],
    ) -> (DVector<f64>, DMatrix<f64>) {
        let (fm, fc, fx) = self.map.moments(mu, sigma);
        let (nf, na) = (fm.len(), self.action_dim);
        let nl = self.latent.as_ref().map_or(0, |t| t.mean.len());
        let q = nf + na + nl;
        // the standardised input z̃ = D⁻¹(z − m): mean, covariance
        let sc = &self.scaling;
        let mut zm = DVector::zeros(q);
        let mut zc = DMatrix::zeros(q, q);
        for i in 0..nf {
            zm[i] = fm[i];
            for j in 0..nf {
                zc[(i, j)] = fc[(i, j)];
            }
        }
        for k in 0..na {
            zm[nf + k] = action[k];
        }
        if let Some(t) = &self.latent {
            for k in 0..nl {
                zm[nf + na + k] = t.mean[k];
                zc[(nf + na + k, nf + na + k)] = t.log_var[k].exp();
            }
        }
        let zm = (zm - &sc.in_mean).component_div(&sc.in_std);
        let inv = sc.in_std.map(|v| 1.0 / v);
        let zc = DMatrix::from_fn(q, q, |r, c| zc[(r, c)] * inv[r] * inv[c]);
        let m = self.predictor.moments(&zm, &zc);
        // back to the state change's units
        let d = &sc.out_std;
        let dmean = m.mean.component_mul(d) + &sc.out_mean;
        let n = d.len();
        let dcov = DMatrix::from_fn(n, n, |r, c| {
            (m.cov[(r, c)] + if r == c { self.noise[r] } else { 0.0 }) * d[r] * d[c]
        });
        // Cov[s, Δ] = Cov[s, z] Σ_z⁻¹ Cov[z, Δ]; in standardised inputs Cov[s, z̃] = Cov[s, φ] D⁻¹ on the
        // features (nothing on the action and the latent), and the factor comes standardised
        let sz = DMatrix::from_fn(self.map.state_dim, nf, |k, i| fx[(k, i)] * inv[i]);
        let factor = m.input_cov_factor.rows(0, nf);
        let sd = DMatrix::from_fn(self.map.state_dim, n, |k, a| {
            (0..nf).map(|i| sz[(k, i)] * factor[(i, a)]).sum::<f64>() * d[a]
        });
        let mean = mu + dmean;
        let cov = sigma + dcov + &sd + sd.transpose();
        (mean, 0.5 * (&cov + cov.transpose()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gp::kernel::ArdSe;
    use crate::gp::svgp::Svgp;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    fn gaussian(n: usize, rng: &mut ChaCha8Rng, scale: f64) -> (DVector<f64>, DMatrix<f64>) {
        let mu = DVector::from_fn(n, |_, _| rng.random_range(-1.5..1.5));
        let a = DMatrix::from_fn(n, n, |_, _| rng.random_range(-scale..scale));
        (mu, &a * a.transpose() + DMatrix::identity(n, n) * 0.01)
    }

    fn sample(
        mu: &DVector<f64>,
        sigma: &DMatrix<f64>,
        rng: &mut ChaCha8Rng,
    ) -> impl FnMut() -> DVector<f64> + use<> {
        let l = sigma.clone().cholesky().unwrap().unpack();
        let (mu, n) = (mu.clone(), mu.len());
        let mut r = ChaCha8Rng::seed_from_u64(rng.random());
        move || &mu + &l * DVector::from_fn(n, |_, _| r.sample::<f64, _>(StandardNormal))
    }

    #[test]
    fn trig_features_match_monte_carlo() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let map = StateMap {
            state_dim: 4,
            angles: vec![1, 2],
        };
        let (mu, sigma) = gaussian(4, &mut rng, 0.6);
        let (m, c, x) = map.moments(&mu, &sigma);
        let mut draw = sample(&mu, &sigma, &mut rng);
        let n = 200_000;
        let nf = map.feature_dim();
        let (mut s1, mut s2, mut sx) = (
            DVector::zeros(nf),
            DMatrix::zeros(nf, nf),
            DMatrix::zeros(4, nf),
        );
        for _ in 0..n {
            let s = draw();
            let f = DVector::from_vec(map.features(s.as_slice()));
            let df = &f - &m;
            s1 += &f;
            s2 += &df * df.transpose();
            sx += (&s - &mu) * df.transpose();
        }
        let (mc_m, mc_c, mc_x) = (s1 / n as f64, s2 / n as f64, sx / n as f64);
        let tol = 5.0 / (n as f64).sqrt();
        assert!((m - mc_m).abs().max() < tol * 2.0, "means");
        for r in 0..nf {
            for k in 0..nf {
                assert!(
                    (c[(r, k)] - mc_c[(r, k)]).abs() < tol * 2.0,
                    "cov ({r},{k}): {} vs {}",
                    c[(r, k)],
                    mc_c[(r, k)]
                );
            }
        }
        assert!((x - mc_x).abs().max() < tol * 3.0, "cross-covariance");
    }

    /// A GP dynamics model on a 2-component state (one angle), one action, a 1-D latent, standardised.
    fn dynamics(rng: &mut ChaCha8Rng) -> GpDynamics {
        let map = StateMap {
            state_dim: 2,
            angles: vec![0],
        };
        let q = map.feature_dim() + 1 + 1;
        let z = DMatrix::from_fn(q, 10, |_, _| rng.random_range(-1.5..1.5));
        let mut model = Svgp::new(q - 1, 1, 2, 1, z, 1e-4);
        for o in &mut model.outputs {
            o.kernel = ArdSe {
                log_var: rng.random_range(-0.5..0.0),
                log_len: (0..q).map(|_| rng.random_range(0.0..0.5)).collect(),
            };
            o.m.iter_mut()
                .for_each(|v| *v = rng.random_range(-2.0..2.0));
            o.l = DMatrix::identity(10, 10) * 0.05;
        }
        let latent = LatentTask {
            mean: vec![0.3],
            log_var: vec![0.05f64.ln()],
        };
        let scaling = Scaling {
            in_mean: DVector::from_fn(q, |_, _| rng.random_range(-0.2..0.2)),
            in_std: DVector::from_fn(q, |_, _| rng.random_range(0.8..1.5)),
            out_mean: DVector::from_fn(2, |_, _| rng.random_range(-0.1..0.1)),
            out_std: DVector::from_fn(2, |_, _| rng.random_range(1.0..1.5)),
        };
        GpDynamics::new(map, 1, scaling, &model.outputs, Some(latent)).unwrap()
    }

    #[test]
    fn without_noise_a_step_drops_exactly_the_scaled_noise_variance() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut noisy = dynamics(&mut rng);
        noisy.noise = DVector::from_column_slice(&[0.03, 0.07]);
        let quiet = noisy.clone().without_noise();
        let mu = DVector::from_column_slice(&[0.4, -0.2]);
        let sigma = DMatrix::from_row_slice(2, 2, &[0.1, 0.02, 0.02, 0.08]);
        let (m1, c1) = noisy.step(&mu, &sigma, &[0.5]);
        let (m0, c0) = quiet.step(&mu, &sigma, &[0.5]);
        assert_eq!(m1, m0, "the mean does not see the noise");
        for r in 0..2 {
            for c in 0..2 {
                let d = noisy.scaling.out_std[r];
                let want = if r == c { noisy.noise[r] * d * d } else { 0.0 };
                assert!(
                    ((c1[(r, c)] - c0[(r, c)]) - want).abs() < 1e-12,
                    "({r},{c}): {} vs {want}",
                    c1[(r, c)] - c0[(r, c)]
                );
            }
        }
    }

    #[test]
    fn one_step_matches_monte_carlo_of_the_same_model_within_pilcos_approximation() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let dy = dynamics(&mut rng);
        let mu = DVector::from_column_slice(&[0.4, -0.2]);
        let sigma = DMatrix::from_row_slice(2, 2, &[0.1, 0.02, 0.02, 0.08]);
        let action = [0.5];
        let (m, c) = dy.step(&mu, &sigma, &action);
        // Monte Carlo: s, h drawn; Δ from the GP's point predictive (with its noise)
        let mut draw = sample(&mu, &sigma, &mut rng);
        let lat = dy.latent.clone().unwrap();
        let p = &dy.predictor;
        let sc = &dy.scaling;
        let n = 100_000;
        let mut xs = Vec::with_capacity(n);
        for _ in 0..n {
            let s = draw();
            let h =
                lat.mean[0] + (0.5 * lat.log_var[0]).exp() * rng.sample::<f64, _>(StandardNormal);
            let mut z = dy.map.features(s.as_slice());
            z.push(action[0]);
            z.push(h);
            let zt = (DVector::from_vec(z) - &sc.in_mean).component_div(&sc.in_std);
            let (fm, fv) = p.point(&zt);
            let next = DVector::from_fn(2, |k, _| {
                let e: f64 = rng.sample(StandardNormal);
                let d = fm[k] + (fv[k].max(0.0) + dy.noise[k]).sqrt() * e;
                s[k] + d * sc.out_std[k] + sc.out_mean[k]
            });
            xs.push(next);
        }
        let mc_m = xs.iter().fold(DVector::zeros(2), |a, x| a + x) / n as f64;
        let mc_c = xs.iter().fold(DMatrix::zeros(2, 2), |a, x| {
            let d = x - &mc_m;
            a + &d * d.transpose()
        }) / n as f64;
        for k in 0..2 {
            let se = (mc_c[(k, k)] / n as f64).sqrt();
            assert!(
                (m[k] - mc_m[k]).abs() < 5.0 * se,
                "mean {k}: {} vs {}",
                m[k],
                mc_m[k]
            );
        }
        // the covariance through s' = s + Δ uses the linear chain for Cov[s, Δ]: close, not exact (2 % off
        // here; without the Cov[s, Δ] terms it is 13 % off and fails)
        for (r, k) in [(0, 0), (0, 1), (1, 1)] {
            let scale = (mc_c[(r, r)] * mc_c[(k, k)]).sqrt();
            assert!(
                (c[(r, k)] - mc_c[(r, k)]).abs() < 0.1 * scale,
                "cov ({r},{k}): {} vs {}",
                c[(r, k)],
                mc_c[(r, k)]
            );
        }
    }
}

//! ML-GP's controller: model-predictive control on moment-matched predictions. Every control step plans
//! an open-loop action sequence over the horizon that minimises the expected cost of the predicted state
//! distributions, `Σ_t E[c(s_t)]`, applies its first action and plans again at the next step (warm
//! started).
//!
//! The reference optimises with SLSQP over the moment-matching gradients. Here the optimiser is iCEM
//! (`pacoh_core::control::icem`) on the moment-matched expected cost, followed by a Levenberg–Marquardt
//! polish of iCEM's best sequence on the cost's residuals ([`MpcConfig::polish_steps`] steps, projected on the action
//! bounds, the Jacobian by forward differences), started from the better of iCEM's best and the last
//! polished sequence shifted by a step (the reference warm-starts its optimiser too). iCEM finds the swing-up; its sampling noise alone is too
//! coarse to hold a pendulum within centimetres of upright. Neither needs the moment matching's own
//! gradient. The cost is quadratic in the
//! state's features ([`QuadraticCost`], the tip distance's square for the plants here), so its
//! expectation under a Gaussian state is exact: `Σ_k w_kᵀ Σ_φ w_k + (w_kᵀ μ_φ + c_k)²`, which is
//! `tr(WΣ) + (μ − x*)ᵀ W (μ − x*)` in the features.

use nalgebra::{DMatrix, DVector};
use pacoh_core::control::icem::{Icem, IcemConfig, IcemError, Objective};
use rayon::prelude::*;

use super::propagate::{GpDynamics, StateMap};

/// A model that carries a Gaussian state through one control step: a GP by moment matching
/// ([`GpDynamics`]), or the true plant's mean dynamics for the oracle (the covariance stays zero).
pub trait MomentModel: Send + Sync {
    /// State components.
    fn state_dim(&self) -> usize;
    /// The next state's mean and covariance from `N(mu, sigma)` under `action` (each component in
    /// [−1, 1]).
    fn step(
        &self,
        mu: &DVector<f64>,
        sigma: &DMatrix<f64>,
        action: &[f64],
    ) -> (DVector<f64>, DMatrix<f64>);
}

impl MomentModel for GpDynamics {
    fn state_dim(&self) -> usize {
        self.map.state_dim
    }

    fn step(
        &self,
        mu: &DVector<f64>,
        sigma: &DMatrix<f64>,
        action: &[f64],
    ) -> (DVector<f64>, DMatrix<f64>) {
        GpDynamics::step(self, mu, sigma, action)
    }
}

/// `c(s) = Σ_k (w_kᵀ φ(s) + c_k)²` on the features `φ` of a [`StateMap`].
#[derive(Clone, Debug, PartialEq)]
pub struct QuadraticCost {
    /// The state map whose features the rows weigh.
    pub map: StateMap,
    /// `(w_k, c_k)`: feature weights (one per feature) and the offset.
    pub rows: Vec<(Vec<f64>, f64)>,
}

impl QuadraticCost {
    /// The cost at a state.
    pub fn at(&self, s: &[f64]) -> f64 {
        let f = self.map.features(s);
        self.rows
            .iter()
            .map(|(w, c)| (w.iter().zip(&f).map(|(a, b)| a * b).sum::<f64>() + c).powi(2))
            .sum()
    }

    /// Residuals whose squares add up to the expected cost under `s ~ N(mu, sigma)`: per row,
    /// `w_kᵀ μ_φ + c_k` and `√(w_kᵀ Σ_φ w_k)` (what the Gauss–Newton polish works on).
    pub fn residuals(&self, mu: &DVector<f64>, sigma: &DMatrix<f64>, out: &mut Vec<f64>) {
        let (fm, fc, _) = self.map.moments(mu, sigma);
        for (w, c) in &self.rows {
            let w = DVector::from_column_slice(w);
            out.push(w.dot(&fm) + c);
            out.push(w.dot(&(&fc * &w)).max(0.0).sqrt());
        }
    }

    /// The expected cost under `s ~ N(mu, sigma)`.
    pub fn expected(&self, mu: &DVector<f64>, sigma: &DMatrix<f64>) -> f64 {
        let (fm, fc, _) = self.map.moments(mu, sigma);
        self.rows
            .iter()
            .map(|(w, c)| {
                let w = DVector::from_column_slice(w);
                w.dot(&(&fc * &w)) + (w.dot(&fm) + c).powi(2)
            })
            .sum()
    }
}

/// The expected cost of every sequence of a population, rolled out through a [`MomentModel`] from a
/// Gaussian state; iCEM's objective (the return is minus the cost).
struct Rollouts<'a, M: MomentModel> {
    model: &'a M,
    cost: &'a QuadraticCost,
    mu: DVector<f64>,
    sigma: DMatrix<f64>,
}

impl<M: MomentModel> Objective for Rollouts<'_, M> {
    fn returns(&mut self, seqs: &[f32], n: usize, horizon: usize, dim: usize, out: &mut [f32]) {
        let per = horizon * dim;
        out[..n]
            .par_iter_mut()
            .zip(seqs.par_chunks(per))
            .for_each(|(r, seq)| {
                let (mut mu, mut sigma) = (self.mu.clone(), self.sigma.clone());
                let mut total = 0.0;
                let mut action = vec![0.0; dim];
                for step in seq.chunks_exact(dim) {
                    for (a, &v) in action.iter_mut().zip(step) {
                        *a = f64::from(v);
                    }
                    (mu, sigma) = self.model.step(&mu, &sigma, &action);
                    total += self.cost.expected(&mu, &sigma);
                }
                *r = if total.is_finite() {
                    -total as f32
                } else {
                    f32::MIN
                };
            });
    }
}

/// The controller's settings: iCEM's, and the polish after it. As a configuration file section
/// (`[mpc]`, with `[mpc.icem]`), absent keys keep [`MpcConfig::mlgp`]'s values and unknown keys are
/// refused.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MpcConfig {
    /// iCEM over the horizon.
    pub icem: IcemConfig,
    /// Levenberg–Marquardt steps on iCEM's best sequence (0: iCEM alone).
    pub polish_steps: usize,
}

impl MpcConfig {
    /// ML-GP's horizon (10 steps), iCEM with 200 sequences, 10 elites and 3 iterations, and 10 polish
    /// steps: on the true dynamics it solves 30 of 30 double-pendulum and 26 of 30 cart-pole episodes of
    /// the paper's grids (`results/mlgp/oracle-grid.csv`).
    pub fn mlgp() -> Self {
        Self {
            icem: IcemConfig {
                horizon: 10,
                population: 200,
                elites: 10,
                iterations: 3,
                ..IcemConfig::default()
            },
            polish_steps: 10,
        }
    }
}

impl Default for MpcConfig {
    /// [`MpcConfig::mlgp`].
    fn default() -> Self {
        Self::mlgp()
    }
}

/// The controller: iCEM over `action_dim`-dimensional actions in [−1, 1] on a model's expected cost,
/// then a Levenberg–Marquardt polish.
#[derive(Clone, Debug)]
pub struct MomentMpc {
    icem: Icem<Vec<f32>>,
    action_dim: usize,
    polish_steps: usize,
    /// The last polished sequence, shifted by one step: the warm start of the next polish.
    warm: Option<Vec<f64>>,
}

/// The residuals of one action sequence (step-major, `dim` per step) from `N(mu, sigma)`: every step's
/// [`QuadraticCost::residuals`] in order; `None` when a rollout diverges.
fn sequence_residuals<M: MomentModel>(
    model: &M,
    cost: &QuadraticCost,
    mu: &DVector<f64>,
    sigma: &DMatrix<f64>,
    seq: &[f64],
    dim: usize,
) -> Option<DVector<f64>> {
    let (mut m, mut s) = (mu.clone(), sigma.clone());
    let mut r = Vec::new();
    for a in seq.chunks_exact(dim) {
        (m, s) = model.step(&m, &s, a);
        cost.residuals(&m, &s, &mut r);
    }
    r.iter()
        .all(|v| v.is_finite())
        .then(|| DVector::from_vec(r))
}

impl MomentMpc {
    /// A controller planning with `cfg`, its sampling noise from `seed`.
    pub fn new(cfg: MpcConfig, action_dim: usize, seed: u64) -> Result<Self, IcemError> {
        let low = vec![-1.0f32; action_dim];
        let high = vec![1.0f32; action_dim];
        Ok(Self {
            icem: Icem::allocated(cfg.icem, &low, &high, seed)?,
            action_dim,
            polish_steps: cfg.polish_steps,
            warm: None,
        })
    }

    /// Forgets the warm start (at the start of an episode).
    pub fn reset(&mut self) {
        self.icem.reset();
        self.warm = None;
    }

    /// Plans from the state `N(mu, sigma)` and returns the first action and the planned expected cost.
    pub fn act<M: MomentModel>(
        &mut self,
        model: &M,
        cost: &QuadraticCost,
        mu: &DVector<f64>,
        sigma: &DMatrix<f64>,
    ) -> (Vec<f64>, f64) {
        assert_eq!(mu.len(), model.state_dim(), "MPC: state dimension");
        let mut objective = Rollouts {
            model,
            cost,
            mu: mu.clone(),
            sigma: sigma.clone(),
        };
        let mut a = vec![0.0f32; self.action_dim];
        self.icem
            .plan(&mut objective, &mut a)
            .expect("MPC: a Vec storage keeps its length");
        let best: Vec<f64> = self
            .icem
            .best()
            .expect("MPC: a Vec storage keeps its length")
            .iter()
            .map(|&v| f64::from(v))
            .collect();
        // polish the better of iCEM's best and the last polished sequence shifted (the warm start)
        let dim = self.action_dim;
        let start = match self.warm.take() {
            Some(w) if self.polish_steps > 0 => {
                let score = |x: &[f64]| {
                    sequence_residuals(model, cost, mu, sigma, x, dim)
                        .map_or(f64::INFINITY, |r| r.norm_squared())
                };
                if score(&w) < score(&best) { w } else { best }
            }
            _ => best,
        };
        let (seq, c) = self.polish(model, cost, mu, sigma, start);
        let mut next = seq[dim..].to_vec();
        next.extend_from_slice(&seq[seq.len() - dim..]);
        self.warm = Some(next);
        (seq[..dim].to_vec(), c)
    }

    /// Levenberg–Marquardt on the sequence's residuals (their squares add up to the expected cost),
    /// projected on [−1, 1]: the Jacobian by forward differences (one rollout per action coordinate, in
    /// parallel), the damping divided by 3 after an accepted step and multiplied by 4 after a rejected
    /// one. Returns the sequence and its expected cost.
    fn polish<M: MomentModel>(
        &self,
        model: &M,
        cost: &QuadraticCost,
        mu: &DVector<f64>,
        sigma: &DMatrix<f64>,
        mut seq: Vec<f64>,
    ) -> (Vec<f64>, f64) {
        let dim = self.action_dim;
        let res = |x: &[f64]| sequence_residuals(model, cost, mu, sigma, x, dim);
        let Some(mut r) = res(&seq) else {
            return (seq, f64::INFINITY);
        };
        let n = seq.len();
        let mut lambda = 1e-3;
        const H: f64 = 1e-6;
        for _ in 0..self.polish_steps {
            let cols: Vec<Option<DVector<f64>>> = (0..n)
                .into_par_iter()
                .map(|i| {
                    let mut x = seq.clone();
                    // step inwards at the bounds
                    let h = if x[i] + H > 1.0 { -H } else { H };
                    x[i] += h;
                    res(&x).map(|rx| (rx - &r) / h)
                })
                .collect();
            let Some(cols) = cols.into_iter().collect::<Option<Vec<_>>>() else {
                break;
            };
            let j = DMatrix::from_columns(&cols);
            let jtj = j.tr_mul(&j);
            let g = j.tr_mul(&r);
            let f0 = r.norm_squared();
            let mut moved = false;
            for _ in 0..8 {
                let mut a = jtj.clone();
                for i in 0..n {
                    a[(i, i)] += lambda * (jtj[(i, i)] + 1e-9);
                }
                let Some(delta) = a.cholesky().map(|c| c.solve(&(-&g))) else {
                    lambda *= 4.0;
                    continue;
                };
                let cand: Vec<f64> = seq
                    .iter()
                    .zip(delta.iter())
                    .map(|(x, d)| (x + d).clamp(-1.0, 1.0))
                    .collect();
                match res(&cand) {
                    Some(rc) if rc.norm_squared() < f0 => {
                        (seq, r) = (cand, rc);
                        lambda = (lambda / 3.0).max(1e-9);
                        moved = true;
                        break;
                    }
                    _ => lambda *= 4.0,
                }
            }
            if !moved {
                break;
            }
        }
        let c = r.norm_squared();
        (seq, c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A double integrator `x' = x + v dt, v' = v + a dt` as a moment model (exact: linear).
    struct Integrator;

    impl MomentModel for Integrator {
        fn state_dim(&self) -> usize {
            2
        }

        fn step(
            &self,
            mu: &DVector<f64>,
            sigma: &DMatrix<f64>,
            action: &[f64],
        ) -> (DVector<f64>, DMatrix<f64>) {
            let dt = 0.1;
            let a = DMatrix::from_row_slice(2, 2, &[1.0, dt, 0.0, 1.0]);
            let b = DVector::from_column_slice(&[0.0, dt * action[0]]);
            (&a * mu + b, &a * sigma * a.transpose())
        }
    }

    #[test]
    fn the_expected_cost_is_exact_for_a_quadratic_in_the_features() {
        let map = StateMap {
            state_dim: 2,
            angles: vec![1],
        };
        // (x + 0.5 sin θ)² + (0.5 cos θ − 0.5)²
        let cost = QuadraticCost {
            map,
            rows: vec![(vec![1.0, 0.5, 0.0], 0.0), (vec![0.0, 0.0, 0.5], -0.5)],
        };
        let s = [0.3, 1.1];
        let want = (0.3 + 0.5 * 1.1f64.sin()).powi(2) + (0.5 * 1.1f64.cos() - 0.5).powi(2);
        assert!((cost.at(&s) - want).abs() < 1e-12);
        let mu = DVector::from_column_slice(&s);
        assert!((cost.expected(&mu, &DMatrix::zeros(2, 2)) - want).abs() < 1e-12);
        // uncertainty costs: E[c] grows with the variance
        let sigma = DMatrix::from_diagonal(&DVector::from_column_slice(&[0.05, 0.2]));
        assert!(cost.expected(&mu, &sigma) > want);
    }

    #[test]
    fn mpc_drives_a_double_integrator_to_the_origin() {
        let cost = QuadraticCost {
            map: StateMap {
                state_dim: 2,
                angles: vec![],
            },
            rows: vec![(vec![1.0, 0.0], 0.0), (vec![0.0, 0.3], 0.0)],
        };
        let cfg = MpcConfig {
            icem: IcemConfig {
                horizon: 10,
                population: 64,
                elites: 8,
                iterations: 3,
                ..IcemConfig::default()
            },
            polish_steps: 5,
        };
        let mut mpc = MomentMpc::new(cfg, 1, 3).unwrap();
        let mut s = DVector::from_column_slice(&[1.0, 0.0]);
        let zero = DMatrix::zeros(2, 2);
        for _ in 0..60 {
            let (a, _) = mpc.act(&Integrator, &cost, &s, &zero);
            s = Integrator.step(&s, &zero, &a).0;
        }
        assert!(s[0].abs() < 0.1 && s[1].abs() < 0.2, "{s}");
    }
}

//! ML-GP's controller: model-predictive control on moment-matched predictions. Every control step plans
//! an open-loop action sequence over the horizon that minimises the expected cost of the predicted state
//! distributions, `Σ_t E[c(s_t)]`, applies its first action and plans again at the next step (warm
//! started).
//!
//! The reference optimises with SLSQP over the moment-matching gradients. Here the optimiser is iCEM
//! (`pacoh_core::control::icem`) on the moment-matched expected cost, followed by a Levenberg–Marquardt
//! polish of iCEM's best sequence on the cost's residuals ([`MpcConfig::polish_steps`] steps, projected on the action
//! bounds, the Jacobian by forward differences), started from the better of iCEM's best and the last
//! polished sequence shifted by a step (the reference warm-starts its optimiser too). Two habits of
//! the reference's controller are options, off by default: the horizon shrinking to the steps left in
//! the episode ([`MpcConfig::shrink_horizon`]) and the warm start carried over from the task's last
//! trial ([`MpcConfig::warm_from_last_trial`]). iCEM finds the swing-up; its sampling noise alone is too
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
    /// Steps whose cost counts (the rest of a sequence is not rolled out).
    counted: usize,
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
                for step in seq.chunks_exact(dim).take(self.counted) {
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

/// The controller's settings: iCEM's, the polish after it, and three habits of the reference's
/// controller (all off by default). As a configuration file section (`[mpc]`, with `[mpc.icem]`),
/// absent keys keep [`MpcConfig::mlgp`]'s values and unknown keys are refused; the habits are
/// written out only when on, so a configuration without them serialises as before.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MpcConfig {
    /// iCEM over the horizon.
    pub icem: IcemConfig,
    /// Levenberg–Marquardt steps on iCEM's best sequence (0: iCEM alone).
    pub polish_steps: usize,
    /// Count only the steps left in the episode: at step `t` of an episode of `T` steps (see
    /// [`MomentMpc::start_episode`]) the cost sums the first `min(horizon, T − t)` predicted steps, as
    /// the reference's `MultiAgentMPC` shrinks its horizon near the end.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub shrink_horizon: bool,
    /// Warm-start from the task's last trial: the polish at step `t` starts (when better than iCEM's
    /// best) from the last sequence shifted with the last trial's action at step `t + horizon − 1` as
    /// its new tail, and at step 0 from that trial's first `horizon` actions. The reference keeps one
    /// action sequence per task over the whole episode from trial to trial: each step's optimiser
    /// starts from the entries the step before left, and the window's new last entry still holds
    /// what the task's last planned trial applied at that step (while that step is inside the
    /// episode). Its first planned trial of a task starts from the sequence's random initial values;
    /// the caller may hand over a random trial's actions in their place (the benchmark protocol does).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub warm_from_last_trial: bool,
    /// Roll the plan out on the latent function's variance alone, without the likelihood noise
    /// (see [`GpDynamics::without_noise`](super::propagate::GpDynamics::without_noise)), as the
    /// reference's `MultiAgentMPC` does: its `_build_predict_uncertain` returns the variance of `f`
    /// and adds no noise. For the caller that builds the dynamics to apply; off (absent): the noise
    /// enters every step's predicted change.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub noise_free_rollout: bool,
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
            shrink_horizon: false,
            warm_from_last_trial: false,
            noise_free_rollout: false,
        }
    }

    /// [`MpcConfig::mlgp`] with the reference's two planning habits on ([`MpcConfig::shrink_horizon`],
    /// [`MpcConfig::warm_from_last_trial`]); [`MpcConfig::noise_free_rollout`], which concerns the
    /// model the caller builds, stays off.
    pub fn reference() -> Self {
        Self {
            shrink_horizon: true,
            warm_from_last_trial: true,
            ..Self::mlgp()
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
    horizon: usize,
    polish_steps: usize,
    shrink_horizon: bool,
    warm_from_last_trial: bool,
    /// The last polished sequence, shifted by one step: the warm start of the next polish.
    warm: Option<Vec<f64>>,
    /// Steps planned since the episode started.
    step: usize,
    /// The episode's length, when known ([`MomentMpc::start_episode`]).
    episode: Option<usize>,
    /// The last trial's actions, step-major (with [`MpcConfig::warm_from_last_trial`]).
    last_trial: Vec<f64>,
}

/// The residuals of one action sequence (step-major, `dim` per step) from `N(mu, sigma)`: the
/// [`QuadraticCost::residuals`] of its first `counted` steps in order; `None` when a rollout diverges.
fn sequence_residuals<M: MomentModel>(
    model: &M,
    cost: &QuadraticCost,
    mu: &DVector<f64>,
    sigma: &DMatrix<f64>,
    seq: &[f64],
    dim: usize,
    counted: usize,
) -> Option<DVector<f64>> {
    let (mut m, mut s) = (mu.clone(), sigma.clone());
    let mut r = Vec::new();
    for a in seq.chunks_exact(dim).take(counted) {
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
            horizon: cfg.icem.horizon,
            polish_steps: cfg.polish_steps,
            shrink_horizon: cfg.shrink_horizon,
            warm_from_last_trial: cfg.warm_from_last_trial,
            warm: None,
            step: 0,
            episode: None,
            last_trial: Vec::new(),
        })
    }

    /// Forgets the warm start, the episode's length and the last trial (at the start of an episode of
    /// unknown length).
    pub fn reset(&mut self) {
        self.icem.reset();
        self.warm = None;
        self.step = 0;
        self.episode = None;
        self.last_trial.clear();
    }

    /// Starts an episode of `steps` steps ([`MpcConfig::shrink_horizon`] counts down from it), after
    /// a trial of the same task that took `last_trial`'s actions (used with
    /// [`MpcConfig::warm_from_last_trial`]; `None` or empty: no such trial). Panics when an action of
    /// `last_trial` is not of the controller's action dimension.
    pub fn start_episode(&mut self, steps: usize, last_trial: Option<&[Vec<f64>]>) {
        self.reset();
        self.episode = Some(steps);
        if self.warm_from_last_trial {
            for a in last_trial.unwrap_or_default() {
                assert_eq!(
                    a.len(),
                    self.action_dim,
                    "MPC: the last trial's action dimension"
                );
                self.last_trial.extend_from_slice(a);
            }
        }
    }

    /// The number of predicted steps whose cost counts at this step: the horizon, or with
    /// [`MpcConfig::shrink_horizon`] the steps left in the episode (at least one).
    fn counted(&self) -> usize {
        match self.episode {
            Some(t) if self.shrink_horizon => t.saturating_sub(self.step).clamp(1, self.horizon),
            _ => self.horizon,
        }
    }

    /// The last trial's action at step `t`, if it had one.
    fn remembered(&self, t: usize) -> Option<&[f64]> {
        let d = self.action_dim;
        self.last_trial.get(t * d..(t + 1) * d)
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
        let counted = self.counted();
        let mut objective = Rollouts {
            model,
            cost,
            mu: mu.clone(),
            sigma: sigma.clone(),
            counted,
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
        // polish the better of iCEM's best and the warm start: the last polished sequence shifted,
        // or at an episode's start the last trial's first actions
        let dim = self.action_dim;
        let warm = self.warm.take().or_else(|| {
            let n = self.last_trial.len() / dim;
            (self.step == 0 && n > 0).then(|| {
                (0..self.horizon)
                    .flat_map(|t| self.remembered(t.min(n - 1)).unwrap_or_default())
                    .copied()
                    .collect()
            })
        });
        let start = match warm {
            Some(w) if self.polish_steps > 0 => {
                let score = |x: &[f64]| {
                    sequence_residuals(model, cost, mu, sigma, x, dim, counted)
                        .map_or(f64::INFINITY, |r| r.norm_squared())
                };
                if score(&w) < score(&best) { w } else { best }
            }
            _ => best,
        };
        let (seq, c) = self.polish(model, cost, mu, sigma, start, counted);
        // the next warm start: this sequence a step on, its new tail the last trial's action at
        // that step if remembered, else this sequence's last action again
        let mut next = seq[dim..].to_vec();
        let tail = self
            .remembered(self.step + self.horizon)
            .unwrap_or(&seq[seq.len() - dim..]);
        next.extend_from_slice(tail);
        self.warm = Some(next);
        self.step += 1;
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
        counted: usize,
    ) -> (Vec<f64>, f64) {
        let dim = self.action_dim;
        let res = |x: &[f64]| sequence_residuals(model, cost, mu, sigma, x, dim, counted);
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
            ..MpcConfig::mlgp()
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

    /// The double integrator's cost on position and velocity.
    fn integrator_cost() -> QuadraticCost {
        QuadraticCost {
            map: StateMap {
                state_dim: 2,
                angles: vec![],
            },
            rows: vec![(vec![1.0, 0.0], 0.0), (vec![0.0, 0.3], 0.0)],
        }
    }

    fn small(population: usize, iterations: usize, polish_steps: usize) -> MpcConfig {
        MpcConfig {
            icem: IcemConfig {
                horizon: 10,
                population,
                elites: 2.min(population),
                iterations,
                ..IcemConfig::default()
            },
            polish_steps,
            ..MpcConfig::mlgp()
        }
    }

    /// The expected cost of `seq`'s first `steps` steps from the point state `s`.
    fn rolled(s: &DVector<f64>, seq: &[f64], steps: usize) -> f64 {
        let cost = integrator_cost();
        let zero = DMatrix::zeros(2, 2);
        let mut m = s.clone();
        seq.iter()
            .take(steps)
            .map(|&a| {
                m = Integrator.step(&m, &zero, &[a]).0;
                cost.expected(&m, &zero)
            })
            .sum()
    }

    #[test]
    fn a_shrunk_horizon_counts_only_the_steps_left_in_the_episode() {
        let (cost, zero) = (integrator_cost(), DMatrix::zeros(2, 2));
        let s = DVector::from_column_slice(&[1.0, -0.5]);
        for shrink in [false, true] {
            let cfg = MpcConfig {
                shrink_horizon: shrink,
                ..small(32, 2, 3)
            };
            let mut mpc = MomentMpc::new(cfg, 1, 5).unwrap();
            mpc.start_episode(12, None);
            // steps 0..=2 have ten or more steps left: the whole horizon counts either way
            let mut state = s.clone();
            for t in 0..12 {
                let (a, c) = mpc.act(&Integrator, &cost, &state, &zero);
                let seq = mpc.warm.clone().unwrap();
                // the planned sequence is the warm start shifted back by one step
                let planned: Vec<f64> = a.iter().chain(&seq[..9]).copied().collect();
                let left = 12 - t;
                let counted = if shrink { left.min(10) } else { 10 };
                assert!(
                    (c - rolled(&state, &planned, counted)).abs() <= 1e-9 * (1.0 + c),
                    "step {t}, shrink {shrink}: {c}"
                );
                if shrink && left < 10 {
                    assert!(c < rolled(&state, &planned, 10), "step {t}");
                }
                state = Integrator.step(&state, &zero, &a).0;
            }
        }
        // without an episode length the horizon never shrinks
        let cfg = MpcConfig {
            shrink_horizon: true,
            ..small(8, 1, 0)
        };
        let mpc = MomentMpc::new(cfg, 1, 5).unwrap();
        assert_eq!(mpc.counted(), 10);
    }

    #[test]
    fn the_last_trial_warm_starts_the_polish_and_feeds_its_tail() {
        let (cost, zero) = (integrator_cost(), DMatrix::zeros(2, 2));
        let s = DVector::from_column_slice(&[1.0, 0.0]);
        // a well-planned trial of 20 steps
        let mut strong = MomentMpc::new(small(64, 3, 20), 1, 1).unwrap();
        let (mut state, mut trial) = (s.clone(), Vec::new());
        for _ in 0..20 {
            let (a, _) = strong.act(&Integrator, &cost, &state, &zero);
            state = Integrator.step(&state, &zero, &a).0;
            trial.push(a);
        }
        let flat: Vec<f64> = trial.iter().flatten().copied().collect();
        let replay = rolled(&s, &flat, 10);
        // a weak planner (4 sequences, one iteration, one polish step) from the same state
        let first = |warm: bool, seed: u64| {
            let cfg = MpcConfig {
                warm_from_last_trial: warm,
                ..small(4, 1, 1)
            };
            let mut mpc = MomentMpc::new(cfg, 1, seed).unwrap();
            mpc.start_episode(20, Some(&trial));
            let (_, c) = mpc.act(&Integrator, &cost, &s, &zero);
            (c, mpc)
        };
        let mut cold_worse = 0;
        for seed in 0..8 {
            let (warm_c, mpc) = first(true, seed);
            assert!(warm_c <= replay + 1e-12, "seed {seed}: {warm_c} > {replay}");
            // the next warm start's new tail is the last trial's action at step 10, then at 11
            let next = mpc.warm.clone().unwrap();
            assert_eq!(next.len(), 10);
            assert_eq!(next[9], trial[10][0]);
            let mut m = mpc.clone();
            m.act(&Integrator, &cost, &s, &zero);
            assert_eq!(m.warm.as_ref().unwrap()[9], trial[11][0]);
            let (cold_c, cold) = first(false, seed);
            cold_worse += usize::from(cold_c > replay);
            // without the habit the tail repeats the sequence's last action
            let w = cold.warm.as_ref().unwrap();
            assert_eq!(w[9], w[8]);
        }
        assert!(
            cold_worse >= 6,
            "the weak planner alone matched the replay in {} of 8",
            8 - cold_worse
        );
        // past the last trial's end the tail repeats the sequence's last action
        let cfg = MpcConfig {
            warm_from_last_trial: true,
            ..small(4, 1, 1)
        };
        let mut mpc = MomentMpc::new(cfg, 1, 0).unwrap();
        mpc.start_episode(20, Some(&trial[..5]));
        mpc.act(&Integrator, &cost, &s, &zero);
        let w = mpc.warm.as_ref().unwrap();
        assert_eq!(w[9], w[8]);
    }

    #[test]
    fn the_reference_habits_are_written_only_when_on() {
        let plain = toml::to_string(&MpcConfig::mlgp()).unwrap();
        assert!(!plain.contains("shrink_horizon") && !plain.contains("warm_from_last_trial"));
        let reference = toml::to_string(&MpcConfig::reference()).unwrap();
        assert!(reference.contains("shrink_horizon = true"), "{reference}");
        assert!(
            reference.contains("warm_from_last_trial = true"),
            "{reference}"
        );
        let back: MpcConfig = toml::from_str(&reference).unwrap();
        assert_eq!(back, MpcConfig::reference());
        let back: MpcConfig = toml::from_str(&plain).unwrap();
        assert_eq!(back, MpcConfig::mlgp());
        assert!(!plain.contains("noise_free_rollout") && !reference.contains("noise_free_rollout"));
        let quiet = MpcConfig {
            noise_free_rollout: true,
            ..MpcConfig::mlgp()
        };
        let text = toml::to_string(&quiet).unwrap();
        assert!(text.contains("noise_free_rollout = true"), "{text}");
        assert_eq!(toml::from_str::<MpcConfig>(&text).unwrap(), quiet);
    }
}

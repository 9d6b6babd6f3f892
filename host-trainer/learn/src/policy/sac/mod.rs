//! Soft Actor-Critic on a learned dynamics model (PACOH-RL-SAC and MBPO, seed 1 §IV "Model-based control"):
//! the policy search that replaces iCEM where the controller must be cheap, such as on the car's Cortex-M4F.
//!
//! SAC here is Stable-Baselines3's SAC, which the reference uses (`lib/algorithms/sb3_sac.py`), written by
//! hand over the batched MLPs of [`crate::net`] (no autodiff, DESIGN.md):
//!
//! - **Actor**: an MLP from the standardised observation to `2·m` outputs, the means `μ` and log-stds `ℓ` of a
//!   diagonal Gaussian over `u ∈ ℝ^m` (ℓ clamped to [[`LOG_STD_MIN`], [`LOG_STD_MAX`]], with the clamp's zero
//!   gradient outside); the action is `a = tanh(u)` with `u = μ + e^ℓ·ε`, and
//!   `log π(a) = Σ_j [−ε_j²/2 − ℓ_j − ln(2π)/2 − ln(1 − a_j² + 10⁻⁶)]` (SB3's tanh correction, [`SQUASH_EPS`]).
//!   At deployment the action is `tanh(μ)` ([`Policy::act`]).
//! - **Critics**: twin Q networks on `[standardised observation, action]`, each with a target copy updated by
//!   Polyak averaging `θ̄ ← (1−τ)·θ̄ + τ·θ` after every gradient step.
//! - **Losses** of one gradient step on a batch of `B` transitions `(s, a, r, s', d)`, in SB3's order, all with
//!   the temperature `α = e^{log α}` from before the step:
//!   - TD target `y = r + (1 − d)·γ·(min_i Q̄_i(s', a') − α·log π(a'|s'))`, `a' ~ π(·|s')`;
//!   - critics `½ Σ_i mean_B (Q_i(s, a) − y)²`;
//!   - actor `mean_B [α·log π(ã|s) − min_i Q_i(s, ã)]`, `ã ~ π(·|s)` reparameterised, through the critics
//!     *after* their update (as SB3), whose input gradient [`crate::net::backward_input`] gives;
//!   - temperature `−mean_B [log α · (log π(ã|s) + H̄)]` with target entropy `H̄ = −d_a`, where `d_a` counts
//!     the **true** action dimensions only: the hallucinated η dimensions are excluded (reference).
//!   - every loss is minimised with its own [`Adam`] (which ascends, so it gets the negated gradient).
//! - **Data** (MBPO-style): every [`SacConfig::rollout_every`] gradient steps, [`SacConfig::rollouts`] imagined
//!   episodes of up to [`SacConfig::rollout_len`] steps of the model, each started from a real state drawn
//!   uniformly from the caller's `start_states`, with actions sampled from the current policy (uniform random
//!   actions until [`SacConfig::learning_starts`] transitions were collected, as SB3's warm-up), go into a
//!   FIFO replay buffer. Rewards come from [`pacoh_core::reward::Task`] on the *true* action part mapped to the
//!   environment's bounds; a terminal state ([`Task::terminated`]) ends its rollout and masks the bootstrap
//!   (`d = 1`); reaching the step limit of a rollout does not (`d = 0`). A transition whose next state or
//!   reward is not finite (a model far outside its data) is dropped and ends its rollout.
//!   - The reference's model environment (`ModelBasedEnvironment`) never terminates, it only truncates at
//!     its step limit; we stop at the task's terminal states as the iCEM objective does
//!     ([`pacoh_core::planning`]), so that the car's imagined episodes end where its real ones do.
//!
//! # Model and exploration ([`SacMode`])
//!
//! A rollout steps a [`BatchModel`]: the predictive mean `μ` and epistemic std `σ` of the next observation,
//! in original units (the BNN posterior, or the true plant through [`PerPoint`]). The next state is formed
//! by [`Exploration::next_state`] (one home for the formula):
//! - greedy-sample: `μ + σ⊙ε`, `ε ~ N(0, I)` per transition (seeded);
//! - greedy-mean: `μ`;
//! - optimistic (H-UCRL, eq. 3): the actor has `m = d_a + d_s` outputs, the last `d_s` being the hallucinated
//!   controls `η ∈ [−1, 1]^{d_s}`, and the next state is `μ + β·η⊙σ`; the critics see all `m` components.
//!
//! # Goal bonus
//!
//! The car's episode ends when it parks, and the simulator then pays 1.5 per remaining step: exactly what
//! staying parked would earn, so that stopping is never a loss (`pacoh_core::reward`). In a discounted
//! imagined episode the same idea is `bonus·γ/(1−γ)` for the step that reaches the goal (the discounted value
//! of earning `bonus` = [`Task::goal_bonus`] for one step, forever after). Without it, termination would cut
//! off the reward the goal earns and SAC would learn to hover next to the spot rather than park.
//! [`SacConfig::goal_bonus`] turns it off; tasks without a goal are unaffected.
//!
//! # Sizes: the reference and ours
//!
//! The reference trains π and Q with 250×250 Swish layers (400×400 for the car, cheetah and pusher), lr 5e-4,
//! γ 0.99, τ 0.005, automatic α, 32 parallel model envs of 32 steps (20 for the car), and 40k gradient steps
//! (250k for the car). Our actor defaults to 2×64: it runs on the Cortex-M4F, where a 400×400 actor would
//! cost ~165k multiply-accumulates per step and 650 KB of flash, against ~4.7k and 19 KB at 2×64
//! (DESIGN.md's budgets). The critics never leave the host, but their cost dominates training (six forward
//! and four backward passes per step), so they default to 2×128, which is ample for state dimensions of 3
//! to 6. Swish is not among the activations of the image format, so ReLU (SB3's default) it is.
//!
//! # Determinism
//!
//! One seed gives the same policy on every run: one ChaCha8 stream draws batches, noise and start states, one
//! SplitMix64 stream the sampled next states; the two critics run in parallel ([`rayon::join`]), which does
//! not change any number.
//!
//! ```no_run
//! use pacoh_host::sac::{EnvSpec, PerPoint, SacConfig, train, rollout_return};
//! let mut plant = firmware_sim::plant::by_name("pendulum", None).unwrap();
//! let model = PerPoint::true_plant(plant.as_ref());
//! let starts: Vec<Vec<f32>> = (0..8)
//!     .map(|s| {
//!         plant.reset(s);
//!         plant.observe().iter().map(|&v| v as f32).collect()
//!     })
//!     .collect();
//! let env = EnvSpec::unit_actions(plant.reward_task(), vec![0.0; 3], vec![1.0; 3]);
//! let policy = train(&model, &env, &starts, &SacConfig::default(), 0, |_| {}).unwrap();
//! println!("return {}", rollout_return(&policy, plant.as_mut(), 1));
//! ```

use std::sync::{Mutex, PoisonError};

use anyhow::{Result, bail};
use firmware_sim::oracle::PlantModel;
use firmware_sim::plant::Plant;
use nalgebra::DMatrix;
use pacoh_core::planning::{DynamicsModel, Exploration};
use pacoh_core::reward::Task;
use pacoh_core::rng::SplitMix64;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::config::{ActivationName, MAX_COUNT};
use crate::net::{self, MlpShape, Tape};
use crate::optim::{Adam, AdamConfig};

/// Lower clamp of the actor's log-std (SB3's `LOG_STD_MIN`).
pub const LOG_STD_MIN: f32 = -20.0;
/// Upper clamp of the actor's log-std (SB3's `LOG_STD_MAX`).
pub const LOG_STD_MAX: f32 = 2.0;
/// Added inside the logarithm of the tanh correction, `ln(1 − tanh(u)² + ε)` (SB3's `epsilon`).
pub const SQUASH_EPS: f32 = 1e-6;
/// `ln(2π)/2`.
const HALF_LN_TAU: f32 = 0.918_938_5;
/// Outputs of a critic network: Q is the first; the others are never read and get zero gradients (so Adam
/// never moves them). Chosen when the layers ran on nalgebra, which multiplied matrices of at most 5 rows by
/// a scalar loop per column (the 1-output layer was a fifth of a gradient step); with 6 rows the layer now
/// goes through one 8-wide padded block of [`crate::matmul::mm_nn`]. Not re-measured with one output since
/// the switch (a change would alter every SAC result).
const CRITIC_OUTPUTS: usize = 6;

/// A batched dynamics model: predictive mean and epistemic std of the next observation.
pub trait BatchModel: Sync {
    /// Dimension of the observation (state) the model predicts.
    fn state_dim(&self) -> usize;
    /// Dimension of the (true) action the model takes.
    fn action_dim(&self) -> usize;
    /// `states` n×ds and `actions` n×da, point after point (row-major); writes n×ds `mean` and `std` of the
    /// next state, original units.
    fn next_state_moments(
        &self,
        states: &[f32],
        actions: &[f32],
        n: usize,
        mean: &mut [f32],
        std: &mut [f32],
    );
}

/// Any one-point [`DynamicsModel`] as a [`BatchModel`], looping over the points (behind a mutex, since
/// `predict` takes `&mut self`; the rollouts call the model from one thread).
pub struct PerPoint<M> {
    model: Mutex<M>,
    state_dim: usize,
    action_dim: usize,
}

impl<M: DynamicsModel + Send> PerPoint<M> {
    /// Wraps `model`, which predicts `state_dim` components from as many and `action_dim` actions.
    pub fn new(model: M, state_dim: usize, action_dim: usize) -> Self {
        Self {
            model: Mutex::new(model),
            state_dim,
            action_dim,
        }
    }

    /// The wrapped model back.
    pub fn into_inner(self) -> M {
        self.model
            .into_inner()
            .unwrap_or_else(PoisonError::into_inner)
    }
}

impl PerPoint<PlantModel> {
    /// The true dynamics of `plant` (a copy of it, epistemic std 0) as a batch model.
    pub fn true_plant(plant: &dyn Plant) -> Self {
        Self::new(PlantModel::new(plant), plant.obs_dim(), plant.action_dim())
    }
}

impl<M: DynamicsModel + Send> BatchModel for PerPoint<M> {
    fn state_dim(&self) -> usize {
        self.state_dim
    }

    fn action_dim(&self) -> usize {
        self.action_dim
    }

    fn next_state_moments(
        &self,
        states: &[f32],
        actions: &[f32],
        n: usize,
        mean: &mut [f32],
        std: &mut [f32],
    ) {
        let (ds, da) = (self.state_dim, self.action_dim);
        let mut model = self.model.lock().unwrap_or_else(PoisonError::into_inner);
        for i in 0..n {
            let pt = i * ds..(i + 1) * ds;
            model.predict(
                &states[pt.clone()],
                &actions[i * da..(i + 1) * da],
                &mut mean[pt.clone()],
                &mut std[pt],
            );
        }
    }
}

/// How imagined transitions use the model's uncertainty (module docs).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SacMode {
    /// Next state sampled from `N(μ, σ²)` per transition (PETS-style, seeded).
    GreedySample,
    /// Next state the predictive mean `μ`.
    GreedyMean,
    /// H-UCRL: the actor also outputs `η ∈ [−1, 1]^{d_s}` and the next state is `μ + β·η⊙σ`.
    Optimistic {
        /// Optimism scale β.
        beta: f32,
    },
}

impl SacMode {
    /// Dimension `m` of SAC's action for `action_dim` true actions and `state_dim` observations.
    pub fn policy_dim(&self, action_dim: usize, state_dim: usize) -> usize {
        match self {
            SacMode::Optimistic { .. } => action_dim + state_dim,
            _ => action_dim,
        }
    }

    /// The [`Exploration`] that forms the next state.
    pub fn exploration(&self) -> Exploration {
        match *self {
            SacMode::GreedySample => Exploration::Sampled { seed: 0 },
            SacMode::GreedyMean => Exploration::Greedy,
            SacMode::Optimistic { beta } => Exploration::Optimistic { beta },
        }
    }
}

/// SAC's hyperparameters (a TOML section; absent keys take the defaults below). See the module docs for the
/// reference's values and why some of ours are smaller.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    /// Hidden widths of the actor (default 2×64; the reference 250×250, 400×400 for the car). It runs on the
    /// car: keep it small.
    pub actor_hidden: Vec<usize>,
    /// Hidden widths of each critic (default 2×128; the reference 250×250, 400×400 for the car).
    pub critic_hidden: Vec<usize>,
    /// Activation after every hidden layer of actor and critics (default relu, SB3's; the reference Swish).
    pub activation: ActivationName,
    /// Adam step size of actor, critics and temperature (reference 5e-4).
    pub lr: f64,
    /// Discount γ (0.99).
    pub gamma: f32,
    /// Polyak rate τ of the target critics (0.005).
    pub tau: f32,
    /// Transitions per gradient step (256, SB3's default).
    pub batch_size: usize,
    /// Gradient steps of [`train`], and of each episode's training in `pacoh experiment` (warm-started, so
    /// 20 episodes take 160k at the default; the reference trains 40k, 250k for the car; default 8 000).
    pub gradient_steps: usize,
    /// Imagined episodes per collection phase (the reference's 32 parallel model envs).
    pub rollouts: usize,
    /// Steps of each imagined episode (reference 32, 20 for the car; default 50, what the car needed in
    /// `results/experiment/car-sac` to turn and park from short stretches of real data).
    pub rollout_len: usize,
    /// Gradient steps between collection phases (default 32: with 32 rollouts of 32 steps, about 32 model
    /// transitions per gradient step, as SB3 with 32 envs and one gradient step per env step).
    pub rollout_every: usize,
    /// Replay buffer capacity in transitions (default 100k; the oldest are overwritten).
    pub buffer_capacity: usize,
    /// Transitions collected with uniformly random actions before the policy acts, and the buffer size
    /// below which no gradient step is taken (default 1024; at least a batch is always required).
    pub learning_starts: usize,
    /// How the next state uses the model's uncertainty.
    pub mode: SacMode,
    /// Initial temperature α (SB3's "auto" starts at 1).
    pub initial_alpha: f64,
    /// Target entropy; absent: `−d_a`, the number of true action dimensions (the reference).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub target_entropy: Option<f32>,
    /// Pay the goal bonus `Task::goal_bonus·γ/(1−γ)` when an imagined episode reaches the goal (module docs).
    pub goal_bonus: bool,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            actor_hidden: vec![64, 64],
            critic_hidden: vec![128, 128],
            activation: ActivationName::Relu,
            lr: 5e-4,
            gamma: 0.99,
            tau: 0.005,
            batch_size: 256,
            gradient_steps: 8_000,
            rollouts: 32,
            rollout_len: 50,
            rollout_every: 32,
            buffer_capacity: 100_000,
            learning_starts: 1024,
            mode: SacMode::GreedySample,
            initial_alpha: 1.0,
            target_entropy: None,
            goal_bonus: true,
        }
    }
}

fn check_count(v: usize, what: &str) -> Result<()> {
    if v == 0 || v > MAX_COUNT {
        bail!("sac.{what} must be between 1 and {MAX_COUNT}, got {v}");
    }
    Ok(())
}

impl SacConfig {
    /// Checks every value; the error names the key.
    pub fn check(&self) -> Result<()> {
        for (hidden, what) in [
            (&self.actor_hidden, "actor_hidden"),
            (&self.critic_hidden, "critic_hidden"),
        ] {
            if hidden.is_empty() {
                bail!("sac.{what} needs at least one hidden layer");
            }
            for &w in hidden {
                check_count(w, what)?;
            }
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            bail!("sac.lr must be a positive number, got {}", self.lr);
        }
        if !(0.0..1.0).contains(&self.gamma) {
            bail!("sac.gamma must lie in [0, 1), got {}", self.gamma);
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            bail!("sac.tau must lie in (0, 1], got {}", self.tau);
        }
        check_count(self.batch_size, "batch_size")?;
        if self.gradient_steps == 0 {
            bail!("sac.gradient_steps must be at least 1");
        }
        check_count(self.rollouts, "rollouts")?;
        check_count(self.rollout_len, "rollout_len")?;
        check_count(self.rollout_every, "rollout_every")?;
        if self.buffer_capacity < self.batch_size || self.buffer_capacity > 1 << 26 {
            bail!(
                "sac.buffer_capacity must be between batch_size ({}) and {}, got {}",
                self.batch_size,
                1 << 26,
                self.buffer_capacity
            );
        }
        if self.learning_starts > self.buffer_capacity {
            bail!(
                "sac.learning_starts ({}) must not exceed sac.buffer_capacity ({})",
                self.learning_starts,
                self.buffer_capacity
            );
        }
        if !(self.initial_alpha.is_finite() && self.initial_alpha > 0.0) {
            bail!(
                "sac.initial_alpha must be a positive number, got {}",
                self.initial_alpha
            );
        }
        if let Some(h) = self.target_entropy
            && !h.is_finite()
        {
            bail!("sac.target_entropy must be finite, got {h}");
        }
        if let SacMode::Optimistic { beta } = self.mode
            && !(beta.is_finite() && beta >= 0.0)
        {
            bail!("sac.mode.optimistic.beta must be a non-negative number, got {beta}");
        }
        Ok(())
    }
}

/// What SAC needs to know about the environment besides its model.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvSpec {
    /// Reward and termination of the imagined episodes.
    pub task: Task,
    /// Mean used to standardise observations inside actor and critics (the model's state normalisation).
    pub obs_mean: Vec<f32>,
    /// Std used to standardise observations (positive).
    pub obs_std: Vec<f32>,
    /// Lower bound of every true action component in environment units.
    pub low: Vec<f32>,
    /// Upper bound of every true action component.
    pub high: Vec<f32>,
}

impl EnvSpec {
    /// Actions in [−1, 1] (the car's and our plants').
    pub fn unit_actions(task: Task, obs_mean: Vec<f32>, obs_std: Vec<f32>) -> Self {
        let da = task.action_dim();
        Self {
            task,
            obs_mean,
            obs_std,
            low: vec![-1.0; da],
            high: vec![1.0; da],
        }
    }

    /// Checks the dimensions against the task and the values.
    pub fn check(&self) -> Result<()> {
        let (ds, da) = (self.task.obs_dim(), self.task.action_dim());
        if self.obs_mean.len() != ds || self.obs_std.len() != ds {
            bail!(
                "observation normalisation has {} means and {} stds, the task's observation {ds} components",
                self.obs_mean.len(),
                self.obs_std.len()
            );
        }
        check_norm(&self.obs_mean, &self.obs_std)?;
        if self.low.len() != da || self.high.len() != da {
            bail!(
                "action bounds have {} lows and {} highs, the task's action {da} components",
                self.low.len(),
                self.high.len()
            );
        }
        check_bounds(&self.low, &self.high)
    }
}

/// Finite bounds with `low < high` whose midpoint and half-width are finite too (what the car computes).
fn check_bounds(low: &[f32], high: &[f32]) -> Result<()> {
    for (j, (&lo, &hi)) in low.iter().zip(high).enumerate() {
        let (mid, half) = pacoh_core::actor::bounds_to_mid_half(lo, hi);
        if !(mid.is_finite() && half.is_finite() && lo < hi) {
            bail!(
                "action bounds of component {j} must be finite with low < high, got [{lo}, {hi}]"
            );
        }
    }
    Ok(())
}

fn check_norm(mean: &[f32], std: &[f32]) -> Result<()> {
    for (k, (&m, &s)) in mean.iter().zip(std).enumerate() {
        if !(m.is_finite() && s.is_finite() && s > 0.0) {
            bail!(
                "observation normalisation of component {k} needs a finite mean and a positive std, got {m}, {s}"
            );
        }
    }
    Ok(())
}

/// A trained SAC policy: the actor and what it needs to map an observation to an action (a file format:
/// serde).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Policy {
    /// The actor: `state_dim → hidden → 2·m` (means, then log-stds).
    pub shape: MlpShape,
    /// The actor's parameters (training layout of [`crate::net`]).
    pub params: Vec<f32>,
    /// Observation standardisation: mean.
    pub obs_mean: Vec<f32>,
    /// Observation standardisation: std.
    pub obs_std: Vec<f32>,
    /// Lower bounds of the true actions.
    pub low: Vec<f32>,
    /// Upper bounds of the true actions.
    pub high: Vec<f32>,
    /// Number of true action dimensions `d_a`.
    pub action_dim: usize,
    /// Observation dimension `d_s`.
    pub state_dim: usize,
    /// The exploration mode it was trained with (optimistic: `m = d_a + d_s`).
    pub mode: SacMode,
}

impl Policy {
    /// Checks that the parts agree (for a policy read from a file).
    pub fn check(&self) -> Result<()> {
        let (ds, da) = (self.state_dim, self.action_dim);
        let m = self.mode.policy_dim(da, ds);
        if self.shape.input_dim != ds || self.shape.output_dim != 2 * m {
            bail!(
                "policy actor is {} → {}, expected {ds} → {} for {da} actions",
                self.shape.input_dim,
                self.shape.output_dim,
                2 * m
            );
        }
        if self.shape.hidden.is_empty() {
            bail!("policy actor has no hidden layer");
        }
        if self.params.len() != self.shape.n_params() {
            bail!(
                "policy has {} parameters, its shape needs {}",
                self.params.len(),
                self.shape.n_params()
            );
        }
        if let Some(i) = self.params.iter().position(|v| !v.is_finite()) {
            bail!("policy parameter {i} is not finite");
        }
        if self.obs_mean.len() != ds || self.obs_std.len() != ds {
            bail!("policy normalisation does not have {ds} components");
        }
        check_norm(&self.obs_mean, &self.obs_std)?;
        if self.low.len() != da || self.high.len() != da {
            bail!("policy action bounds do not have {da} components");
        }
        check_bounds(&self.low, &self.high)
    }

    /// The same policy reading observations standardised with `(mean, std)` instead of its own: the first
    /// layer absorbs the change (up to rounding), so the actions stay the same. What the car needs when the
    /// image's normalisation (the model's) is not the one the policy was trained with.
    pub fn renormalized(&self, mean: &[f32], std: &[f32]) -> Result<Policy> {
        if mean.len() != self.state_dim || std.len() != self.state_dim {
            bail!(
                "observation normalisation needs {} components, got {} and {}",
                self.state_dim,
                mean.len(),
                std.len()
            );
        }
        check_norm(mean, std)?;
        let mut p = self.clone();
        renormalize_first_layer(
            &self.shape,
            &mut p.params,
            (&self.obs_mean, &self.obs_std),
            (mean, std),
        );
        p.obs_mean = mean.to_vec();
        p.obs_std = std.to_vec();
        Ok(p)
    }

    /// The standardised observation `(obs − mean)/std` the actor reads.
    pub fn normalize(&self, obs: &[f32]) -> Vec<f32> {
        obs.iter()
            .zip(self.obs_mean.iter().zip(&self.obs_std))
            .map(|(&o, (&m, &s))| (o - m) / s)
            .collect()
    }

    /// The affine map of `a ∈ [−1, 1]^{d_a}` to the bounds: `(high+low)/2 + a·(high−low)/2` (the identity
    /// for [−1, 1]).
    pub fn to_bounds(&self, a: &[f32]) -> Vec<f32> {
        a.iter()
            .zip(self.low.iter().zip(&self.high))
            .map(|(&a, (&lo, &hi))| to_bound(a, lo, hi))
            .collect()
    }

    /// The deterministic action for `obs`: `tanh` of the actor's means of the true action dimensions, mapped
    /// to the bounds. Panics if `obs` does not have `state_dim` components (check dimensions on loading).
    pub fn act(&self, obs: &[f32]) -> Vec<f32> {
        assert_eq!(obs.len(), self.state_dim, "Policy::act: observation length");
        let x = DMatrix::from_vec(self.state_dim, 1, self.normalize(obs));
        let mut tape = Tape::default();
        net::forward(&self.shape, &self.params, &x, &mut tape);
        let a: Vec<f32> = tape.output().as_slice()[..self.action_dim]
            .iter()
            .map(|&u| pacoh_core::math::tanh(u))
            .collect();
        self.to_bounds(&a)
    }

    /// The network the car runs: the actor with the same hidden layers whose outputs are only the pre-tanh
    /// means of the `d_a` true action dimensions (the last layer's first `d_a` rows), in the training layout,
    /// so that `to_bounds(tanh(forward(normalize(obs))))` is [`Policy::act`].
    pub fn deploy_network(&self) -> (MlpShape, Vec<f32>) {
        let da = self.action_dim;
        let shape = MlpShape {
            output_dim: da,
            ..self.shape.clone()
        };
        let layers = self.shape.layers();
        let mut params = Vec::with_capacity(shape.n_params());
        let mut off = 0;
        for (l, &(fi, fo)) in layers.iter().enumerate() {
            let (w, b) = self.params[off..off + fi * fo + fo].split_at(fi * fo);
            off += fi * fo + fo;
            if l + 1 < layers.len() {
                params.extend_from_slice(w);
                params.extend_from_slice(b);
            } else {
                for col in w.chunks_exact(fo) {
                    params.extend_from_slice(&col[..da]);
                }
                params.extend_from_slice(&b[..da]);
            }
        }
        (shape, params)
    }
}

/// `a ∈ [−1, 1]` mapped to `[lo, hi]` exactly as the car does (`pacoh_core::actor`).
fn to_bound(a: f32, lo: f32, hi: f32) -> f32 {
    let (mid, half) = pacoh_core::actor::bounds_to_mid_half(lo, hi);
    mid + half * a
}

/// The return of one episode of `plant` (reset from `seed`) driven by the policy's deterministic actions.
pub fn rollout_return(policy: &Policy, plant: &mut dyn Plant, seed: u64) -> f64 {
    firmware_sim::oracle::run_episode(plant, seed, |obs, _| policy.act(obs)).episode_return
}

/// What one gradient step reports.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SacStats {
    /// Gradient steps taken so far (this one included).
    pub step: usize,
    /// Critic loss `½ Σ_i mean (Q_i − y)²` before the update.
    pub critic_loss: f32,
    /// Actor loss `mean [α·log π − min Q]`.
    pub actor_loss: f32,
    /// Temperature α used in this step.
    pub alpha: f32,
    /// `−mean log π` of the batch's fresh actions.
    pub entropy: f32,
    /// Mean Q of the batch's stored actions (first critic).
    pub mean_q: f32,
    /// Transitions in the replay buffer.
    pub buffer_len: usize,
    /// Mean reward per transition of the last collection phase.
    pub rollout_reward: f32,
}

/// A FIFO buffer of imagined transitions, stored flat.
#[derive(Clone, Debug)]
struct Replay {
    ds: usize,
    m: usize,
    cap: usize,
    len: usize,
    head: usize,
    obs: Vec<f32>,
    act: Vec<f32>,
    rew: Vec<f32>,
    next: Vec<f32>,
    done: Vec<f32>,
}

impl Replay {
    fn new(ds: usize, m: usize, cap: usize) -> Self {
        Self {
            ds,
            m,
            cap,
            len: 0,
            head: 0,
            obs: Vec::new(),
            act: Vec::new(),
            rew: Vec::new(),
            next: Vec::new(),
            done: Vec::new(),
        }
    }

    fn push(&mut self, s: &[f32], a: &[f32], r: f32, s2: &[f32], done: bool) {
        let d = if done { 1.0 } else { 0.0 };
        if self.len < self.cap {
            self.obs.extend_from_slice(s);
            self.act.extend_from_slice(a);
            self.rew.push(r);
            self.next.extend_from_slice(s2);
            self.done.push(d);
            self.len += 1;
        } else {
            let (i, ds, m) = (self.head, self.ds, self.m);
            self.obs[i * ds..(i + 1) * ds].copy_from_slice(s);
            self.act[i * m..(i + 1) * m].copy_from_slice(a);
            self.rew[i] = r;
            self.next[i * ds..(i + 1) * ds].copy_from_slice(s2);
            self.done[i] = d;
        }
        self.head = (self.head + 1) % self.cap;
    }

    fn clear(&mut self) {
        *self = Self::new(self.ds, self.m, self.cap);
    }
}

/// Scratch of one critic's pass.
#[derive(Clone, Debug, Default)]
struct CriticWork {
    tape: Tape,
    d_out: DMatrix<f32>,
    grad: Vec<f32>,
    d_x: DMatrix<f32>,
}

/// Scratch of the actor's pass; `eps` holds the noise `ε` (m × n) on entry.
#[derive(Clone, Debug, Default)]
struct ActorWork {
    tape: Tape,
    eps: Vec<f32>,
    act: Vec<f32>,
    logp: Vec<f32>,
    q_in: DMatrix<f32>,
    dq_da: Vec<f32>,
    d_out: DMatrix<f32>,
    grad: Vec<f32>,
}

/// Scratch of a gradient step, kept between steps so that a step allocates nothing.
#[derive(Clone, Debug, Default)]
struct Work {
    obs: DMatrix<f32>,
    next: DMatrix<f32>,
    q_in: DMatrix<f32>,
    q_next_in: DMatrix<f32>,
    rew: Vec<f32>,
    done: Vec<f32>,
    y: Vec<f32>,
    next_tape: Tape,
    next_eps: Vec<f32>,
    next_act: Vec<f32>,
    next_logp: Vec<f32>,
    target_tapes: [Tape; 2],
    actor: ActorWork,
    critics: [CriticWork; 2],
}

fn resize(m: &mut DMatrix<f32>, r: usize, c: usize) {
    if m.shape() != (r, c) {
        *m = DMatrix::zeros(r, c);
    }
}

/// The squashed-Gaussian sample and its log-probability from the actor's outputs `out` (2m × n: means, then
/// raw log-stds) and the noise `eps` (m × n): `act` (m × n) = tanh(μ + e^ℓ·ε), `logp` (n).
fn squash(out: &DMatrix<f32>, eps: &[f32], m: usize, act: &mut Vec<f32>, logp: &mut Vec<f32>) {
    let n = out.ncols();
    act.resize(m * n, 0.0);
    logp.resize(n, 0.0);
    for b in 0..n {
        let col = &out.as_slice()[b * 2 * m..(b + 1) * 2 * m];
        let mut lp = 0.0f32;
        for j in 0..m {
            let e = eps[b * m + j];
            let ls = col[m + j].clamp(LOG_STD_MIN, LOG_STD_MAX);
            let a = pacoh_core::math::tanh(col[j] + libm::expf(ls) * e);
            act[b * m + j] = a;
            lp += -0.5 * e * e - ls - HALF_LN_TAU - libm::logf(1.0 - a * a + SQUASH_EPS);
        }
        logp[b] = lp;
    }
}

/// ∂L/∂(actor outputs) (2m × n, into `d_out`) of `L = mean_b [α·log π_b − min Q_b]`, given the actor outputs
/// `out`, the noise `eps` and `dq_da` = ∂ min Q_b/∂a (m × n).
fn actor_output_grad(
    out: &DMatrix<f32>,
    eps: &[f32],
    dq_da: &[f32],
    alpha: f32,
    m: usize,
    d_out: &mut DMatrix<f32>,
) {
    let n = out.ncols();
    resize(d_out, 2 * m, n);
    let inv_n = 1.0 / n as f32;
    for b in 0..n {
        let col = &out.as_slice()[b * 2 * m..(b + 1) * 2 * m];
        let d = &mut d_out.as_mut_slice()[b * 2 * m..(b + 1) * 2 * m];
        for j in 0..m {
            let e = eps[b * m + j];
            let raw = col[m + j];
            let sigma = libm::expf(raw.clamp(LOG_STD_MIN, LOG_STD_MAX));
            let a = pacoh_core::math::tanh(col[j] + sigma * e);
            let one_m_a2 = 1.0 - a * a;
            // d/du of −ln(1 − tanh²u + ε) is 2a(1 − a²)/(1 − a² + ε); d tanh/du = 1 − a².
            let g_u = inv_n
                * (alpha * 2.0 * a * one_m_a2 / (one_m_a2 + SQUASH_EPS)
                    - dq_da[b * m + j] * one_m_a2);
            d[j] = g_u;
            // u = μ + e^ℓ·ε and the −ℓ of the Gaussian density; the clamp passes no gradient outside.
            d[m + j] = if (LOG_STD_MIN..=LOG_STD_MAX).contains(&raw) {
                g_u * sigma * e - alpha * inv_n
            } else {
                0.0
            };
        }
    }
}

/// The actor loss `mean [α·log π(ã|s) − min_i Q_i(s, ã)]` on the standardised observations `obs` (ds × n)
/// with the noise in `aw.eps`; its gradient goes into `aw.grad`, the samples' `log π` into `aw.logp`.
#[allow(clippy::too_many_arguments)]
fn actor_loss_grad(
    actor_shape: &MlpShape,
    actor: &[f32],
    critic_shape: &MlpShape,
    critics: [&[f32]; 2],
    obs: &DMatrix<f32>,
    alpha: f32,
    aw: &mut ActorWork,
    cw: &mut [CriticWork; 2],
) -> f32 {
    let (ds, n) = (obs.nrows(), obs.ncols());
    let m = actor_shape.output_dim / 2;
    net::forward(actor_shape, actor, obs, &mut aw.tape);
    squash(aw.tape.output(), &aw.eps, m, &mut aw.act, &mut aw.logp);
    resize(&mut aw.q_in, ds + m, n);
    fill_critic_input(&mut aw.q_in, obs, &aw.act);
    let q_in = &aw.q_in;
    let [c0, c1] = cw;
    rayon::join(
        || net::forward(critic_shape, critics[0], q_in, &mut c0.tape),
        || net::forward(critic_shape, critics[1], q_in, &mut c1.tape),
    );
    resize(&mut c0.d_out, CRITIC_OUTPUTS, n);
    c0.d_out.fill(0.0);
    resize(&mut c1.d_out, CRITIC_OUTPUTS, n);
    c1.d_out.fill(0.0);
    let mut loss = 0.0f64;
    for b in 0..n {
        let (q0, q1) = (c0.tape.output()[(0, b)], c1.tape.output()[(0, b)]);
        // the min's gradient flows through the smaller critic (the first on a tie, as torch.min)
        let first = q0 <= q1;
        c0.d_out[(0, b)] = if first { 1.0 } else { 0.0 };
        c1.d_out[(0, b)] = if first { 0.0 } else { 1.0 };
        loss += f64::from(alpha * aw.logp[b] - q0.min(q1));
    }
    rayon::join(
        || {
            net::backward_input(
                critic_shape,
                critics[0],
                &mut c0.tape,
                &c0.d_out,
                &mut c0.d_x,
            )
        },
        || {
            net::backward_input(
                critic_shape,
                critics[1],
                &mut c1.tape,
                &c1.d_out,
                &mut c1.d_x,
            )
        },
    );
    aw.dq_da.resize(m * n, 0.0);
    for b in 0..n {
        for j in 0..m {
            aw.dq_da[b * m + j] = c0.d_x[(ds + j, b)] + c1.d_x[(ds + j, b)];
        }
    }
    actor_output_grad(
        aw.tape.output(),
        &aw.eps,
        &aw.dq_da,
        alpha,
        m,
        &mut aw.d_out,
    );
    aw.grad.resize(actor_shape.n_params(), 0.0);
    net::backward(
        actor_shape,
        actor,
        obs,
        &mut aw.tape,
        &aw.d_out,
        &mut aw.grad,
    );
    (loss / n as f64) as f32
}

/// Writes `[obs; act]` into `q_in` ((ds + m) × n; `act` is m × n).
fn fill_critic_input(q_in: &mut DMatrix<f32>, obs: &DMatrix<f32>, act: &[f32]) {
    let ds = obs.nrows();
    let rows = q_in.nrows();
    let m = rows - ds;
    for (b, col) in q_in.as_mut_slice().chunks_exact_mut(rows).enumerate() {
        col[..ds].copy_from_slice(&obs.as_slice()[b * ds..(b + 1) * ds]);
        col[ds..].copy_from_slice(&act[b * m..(b + 1) * m]);
    }
}

/// One critic's loss `½ mean (Q(input) − y)²`, its gradient into `cw.grad`; returns the loss and mean Q.
fn critic_loss_grad(
    shape: &MlpShape,
    params: &[f32],
    input: &DMatrix<f32>,
    y: &[f32],
    cw: &mut CriticWork,
) -> (f32, f32) {
    let n = input.ncols();
    net::forward(shape, params, input, &mut cw.tape);
    resize(&mut cw.d_out, CRITIC_OUTPUTS, n);
    cw.d_out.fill(0.0);
    let (mut loss, mut mean_q) = (0.0f64, 0.0f64);
    for (b, &yb) in y.iter().enumerate().take(n) {
        let q = cw.tape.output()[(0, b)];
        let r = q - yb;
        loss += 0.5 * f64::from(r * r);
        mean_q += f64::from(q);
        cw.d_out[(0, b)] = r / n as f32;
    }
    cw.grad.resize(shape.n_params(), 0.0);
    net::backward(shape, params, input, &mut cw.tape, &cw.d_out, &mut cw.grad);
    ((loss / n as f64) as f32, (mean_q / n as f64) as f32)
}

/// The TD targets `y = r + (1 − d)·γ·(min(q0, q1) − α·log π')` from the target critics' outputs (Q in
/// row 0).
fn td_targets(
    rew: &[f32],
    done: &[f32],
    q_next: [&DMatrix<f32>; 2],
    logp_next: &[f32],
    alpha: f32,
    gamma: f32,
    y: &mut Vec<f32>,
) {
    y.clear();
    y.extend((0..rew.len()).map(|b| {
        let v = q_next[0][(0, b)].min(q_next[1][(0, b)]) - alpha * logp_next[b];
        rew[b] + (1.0 - done[b]) * gamma * v
    }));
}

/// ∂/∂log α of the temperature loss `−mean [log α · (log π + H̄)]`: `−mean (log π + H̄)`.
fn temperature_grad(logp: &[f32], target_entropy: f32) -> f32 {
    let s: f64 = logp.iter().map(|&l| f64::from(l + target_entropy)).sum();
    -(s / logp.len() as f64) as f32
}

/// Polyak averaging `target ← (1 − τ)·target + τ·source` (SB3's `polyak_update`).
fn polyak(target: &mut [f32], source: &[f32], tau: f32) {
    for (t, &s) in target.iter_mut().zip(source) {
        *t = *t * (1.0 - tau) + s * tau;
    }
}

fn negate(g: &mut [f32]) {
    g.iter_mut().for_each(|v| *v = -*v);
}

/// One critic's gradient step; returns its loss and mean Q.
fn critic_update(
    shape: &MlpShape,
    params: &mut [f32],
    adam: &mut Adam,
    input: &DMatrix<f32>,
    y: &[f32],
    cw: &mut CriticWork,
) -> (f32, f32) {
    let out = critic_loss_grad(shape, params, input, y, cw);
    negate(&mut cw.grad);
    adam.ascend(params, &cw.grad);
    out
}

/// Rewrites the first layer of a network whose first `mean_old.len()` inputs were standardised with
/// `(mean_old, std_old)` so that, fed inputs standardised with `(mean_new, std_new)`, it computes the same
/// function: `W x_old + b = W·diag(s_new/s_old)·x_new + W·(m_new − m_old)/s_old + b`.
fn renormalize_first_layer(
    shape: &MlpShape,
    params: &mut [f32],
    old: (&[f32], &[f32]),
    new: (&[f32], &[f32]),
) {
    let (fi, fo) = shape.layers()[0];
    let (w, b) = params[..fi * fo + fo].split_at_mut(fi * fo);
    for (k, col) in w.chunks_exact_mut(fo).enumerate().take(old.0.len()) {
        let shift = (new.0[k] - old.0[k]) / old.1[k];
        let scale = new.1[k] / old.1[k];
        for (wv, bv) in col.iter_mut().zip(b.iter_mut()) {
            *bv += *wv * shift;
            *wv *= scale;
        }
    }
}

/// The next states of `k` points from the model's `mean` and `std` (k × ds) under `mode`, with the
/// hallucinated controls taken from SAC's actions `act` (k × m, after the `da` true ones).
#[allow(clippy::too_many_arguments)]
fn form_next_states(
    mode: SacMode,
    mean: &[f32],
    std: &[f32],
    act: &[f32],
    k: usize,
    ds: usize,
    da: usize,
    rng: &mut SplitMix64,
    next: &mut Vec<f32>,
) {
    let m = mode.policy_dim(da, ds);
    let explore = mode.exploration();
    let optimistic = matches!(mode, SacMode::Optimistic { .. });
    next.clear();
    for c in 0..k {
        for r in 0..ds {
            let eta = if optimistic { act[c * m + da + r] } else { 0.0 };
            next.push(explore.next_state(mean[c * ds + r], std[c * ds + r], eta, rng));
        }
    }
}

/// SAC on a model: the networks, optimisers and replay buffer, kept across calls of [`Sac::train_steps`] so
/// that the experiment can warm-start it after every episode (a new model, new start states).
#[derive(Clone, Debug)]
pub struct Sac {
    cfg: SacConfig,
    env: EnvSpec,
    inv_std: Vec<f32>,
    ds: usize,
    da: usize,
    m: usize,
    actor_shape: MlpShape,
    critic_shape: MlpShape,
    actor: Vec<f32>,
    critics: [Vec<f32>; 2],
    targets: [Vec<f32>; 2],
    actor_adam: Adam,
    critic_adam: [Adam; 2],
    log_alpha: [f32; 1],
    alpha_adam: Adam,
    target_entropy: f32,
    buffer: Replay,
    rng: ChaCha8Rng,
    model_rng: SplitMix64,
    steps: usize,
    collected: usize,
    rollout_reward: f32,
    work: Work,
}

impl Sac {
    /// A fresh agent for `env` (Glorot-initialised networks, target critics equal to the critics, an empty
    /// buffer), seeded with `seed`. Errors on an invalid configuration or environment.
    pub fn new(env: EnvSpec, cfg: SacConfig, seed: u64) -> Result<Self> {
        cfg.check()?;
        env.check()?;
        let (ds, da) = (env.task.obs_dim(), env.task.action_dim());
        let m = cfg.mode.policy_dim(da, ds);
        let activation = cfg.activation.into();
        let actor_shape = MlpShape {
            input_dim: ds,
            hidden: cfg.actor_hidden.clone(),
            output_dim: 2 * m,
            activation,
        };
        let critic_shape = MlpShape {
            input_dim: ds + m,
            hidden: cfg.critic_hidden.clone(),
            output_dim: CRITIC_OUTPUTS,
            activation,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut actor = vec![0.0; actor_shape.n_params()];
        actor_shape.glorot_init(&mut rng, &mut actor);
        let critics: [Vec<f32>; 2] = std::array::from_fn(|_| {
            let mut p = vec![0.0; critic_shape.n_params()];
            critic_shape.glorot_init(&mut rng, &mut p);
            p
        });
        let adam = AdamConfig::with_lr(cfg.lr);
        Ok(Self {
            inv_std: env.obs_std.iter().map(|&s| 1.0 / s).collect(),
            ds,
            da,
            m,
            actor_adam: Adam::new(adam, actor.len()),
            critic_adam: std::array::from_fn(|_| Adam::new(adam, critic_shape.n_params())),
            log_alpha: [cfg.initial_alpha.ln() as f32],
            alpha_adam: Adam::new(adam, 1),
            target_entropy: cfg.target_entropy.unwrap_or(-(da as f32)),
            buffer: Replay::new(ds, m, cfg.buffer_capacity),
            rng,
            model_rng: SplitMix64::new(seed ^ 0x5AC0_5AC0_5AC0_5AC0),
            steps: 0,
            collected: 0,
            rollout_reward: 0.0,
            work: Work::default(),
            targets: critics.clone(),
            critics,
            actor,
            actor_shape,
            critic_shape,
            cfg,
            env,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SacConfig {
        &self.cfg
    }

    /// Gradient steps taken so far.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The current temperature α.
    pub fn alpha(&self) -> f32 {
        self.log_alpha[0].exp()
    }

    /// Transitions in the replay buffer.
    pub fn buffer_len(&self) -> usize {
        self.buffer.len
    }

    /// Empties the replay buffer (say, when the model changed so much that its old rollouts mislead); the
    /// next [`Sac::train_steps`] collects afresh before its first gradient step.
    pub fn clear_buffer(&mut self) {
        self.buffer.clear();
    }

    /// Changes the observation standardisation (the model's was re-fitted) without changing what the
    /// networks compute: their first layers absorb the change exactly (up to rounding).
    pub fn set_obs_normalization(&mut self, mean: Vec<f32>, std: Vec<f32>) -> Result<()> {
        if mean.len() != self.ds || std.len() != self.ds {
            bail!(
                "observation normalisation needs {} components, got {} and {}",
                self.ds,
                mean.len(),
                std.len()
            );
        }
        check_norm(&mean, &std)?;
        let old = (self.env.obs_mean.as_slice(), self.env.obs_std.as_slice());
        let new = (mean.as_slice(), std.as_slice());
        renormalize_first_layer(&self.actor_shape, &mut self.actor, old, new);
        for p in self.critics.iter_mut().chain(self.targets.iter_mut()) {
            renormalize_first_layer(&self.critic_shape, p, old, new);
        }
        self.inv_std = std.iter().map(|&s| 1.0 / s).collect();
        self.env.obs_mean = mean;
        self.env.obs_std = std;
        Ok(())
    }

    /// The current policy.
    pub fn policy(&self) -> Policy {
        Policy {
            shape: self.actor_shape.clone(),
            params: self.actor.clone(),
            obs_mean: self.env.obs_mean.clone(),
            obs_std: self.env.obs_std.clone(),
            low: self.env.low.clone(),
            high: self.env.high.clone(),
            action_dim: self.da,
            state_dim: self.ds,
            mode: self.cfg.mode,
        }
    }

    /// Takes `n` gradient steps on imagined data from `model`, with rollouts started from `start_states`
    /// (real observations of the target task; MBPO draws them from all real data so far, which also lets
    /// short rollouts reach the later parts of an episode). Calls `progress` after every step. Errors if the
    /// model's or a start state's dimensions do not match, or if the model yields no usable transition.
    pub fn train_steps(
        &mut self,
        model: &dyn BatchModel,
        start_states: &[Vec<f32>],
        n: usize,
        mut progress: impl FnMut(&SacStats),
    ) -> Result<()> {
        if model.state_dim() != self.ds || model.action_dim() != self.da {
            bail!(
                "the model maps {} states and {} actions, the task has {} and {}",
                model.state_dim(),
                model.action_dim(),
                self.ds,
                self.da
            );
        }
        if start_states.is_empty() {
            bail!("SAC needs at least one start state");
        }
        for (i, s) in start_states.iter().enumerate() {
            if s.len() != self.ds || s.iter().any(|v| !v.is_finite()) {
                bail!(
                    "start state {i} must have {} finite components, got {:?}",
                    self.ds,
                    s
                );
            }
        }
        let need = self.cfg.learning_starts.max(self.cfg.batch_size);
        for _ in 0..n {
            if self.steps.is_multiple_of(self.cfg.rollout_every) {
                self.collect(model, start_states)?;
            }
            while self.buffer.len < need {
                self.collect(model, start_states)?;
            }
            let stats = self.gradient_step();
            progress(&stats);
        }
        Ok(())
    }

    /// One collection phase: [`SacConfig::rollouts`] imagined episodes into the buffer.
    fn collect(&mut self, model: &dyn BatchModel, starts: &[Vec<f32>]) -> Result<()> {
        let (ds, da, m) = (self.ds, self.da, self.m);
        let n = self.cfg.rollouts;
        let random = self.collected < self.cfg.learning_starts;
        let mut cur = Vec::with_capacity(n * ds);
        for _ in 0..n {
            cur.extend_from_slice(&starts[self.rng.random_range(0..starts.len())]);
        }
        let (mut act, mut logp) = (Vec::new(), Vec::new());
        let (mut env_act, mut mean, mut std, mut next, mut kept) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut tape = Tape::default();
        let mut eps = Vec::new();
        let (mut pushed, mut reward_sum) = (0usize, 0.0f64);
        let bonus_scale = if self.cfg.goal_bonus {
            self.cfg.gamma / (1.0 - self.cfg.gamma)
        } else {
            0.0
        };
        for _ in 0..self.cfg.rollout_len {
            let k = cur.len() / ds;
            if k == 0 {
                break;
            }
            if random {
                act.clear();
                act.extend((0..k * m).map(|_| self.rng.random_range(-1.0f32..1.0)));
            } else {
                let obs = DMatrix::from_fn(ds, k, |r, c| {
                    (cur[c * ds + r] - self.env.obs_mean[r]) * self.inv_std[r]
                });
                eps.clear();
                eps.extend((0..k * m).map(|_| self.rng.sample::<f32, _>(StandardNormal)));
                net::forward(&self.actor_shape, &self.actor, &obs, &mut tape);
                squash(tape.output(), &eps, m, &mut act, &mut logp);
            }
            env_act.clear();
            for c in 0..k {
                for j in 0..da {
                    env_act.push(to_bound(act[c * m + j], self.env.low[j], self.env.high[j]));
                }
            }
            mean.resize(k * ds, 0.0);
            std.resize(k * ds, 0.0);
            model.next_state_moments(&cur, &env_act, k, &mut mean, &mut std);
            form_next_states(
                self.cfg.mode,
                &mean,
                &std,
                &act,
                k,
                ds,
                da,
                &mut self.model_rng,
                &mut next,
            );
            kept.clear();
            for c in 0..k {
                let s2 = &next[c * ds..(c + 1) * ds];
                let u = &env_act[c * da..(c + 1) * da];
                let done = self.env.task.terminated(s2);
                let mut r = self.env.task.reward(s2, u);
                if done {
                    r += bonus_scale * self.env.task.goal_bonus(s2, 0, 1);
                }
                if !r.is_finite() || s2.iter().any(|v| !v.is_finite()) {
                    continue;
                }
                let s = &cur[c * ds..(c + 1) * ds];
                self.buffer.push(s, &act[c * m..(c + 1) * m], r, s2, done);
                pushed += 1;
                reward_sum += f64::from(r);
                if !done {
                    kept.extend_from_slice(s2);
                }
            }
            std::mem::swap(&mut cur, &mut kept);
        }
        if pushed == 0 {
            bail!("the model produced no finite transition from the start states");
        }
        self.collected += pushed;
        self.rollout_reward = (reward_sum / pushed as f64) as f32;
        Ok(())
    }

    /// One gradient step of critics, actor and temperature, then the Polyak update.
    fn gradient_step(&mut self) -> SacStats {
        let (ds, m) = (self.ds, self.m);
        let n = self.cfg.batch_size;
        let w = &mut self.work;
        resize(&mut w.obs, ds, n);
        resize(&mut w.next, ds, n);
        resize(&mut w.q_in, ds + m, n);
        resize(&mut w.q_next_in, ds + m, n);
        w.rew.resize(n, 0.0);
        w.done.resize(n, 0.0);
        let buf = &self.buffer;
        for b in 0..n {
            let i = self.rng.random_range(0..buf.len);
            for k in 0..ds {
                let (mu, is) = (self.env.obs_mean[k], self.inv_std[k]);
                let v = (buf.obs[i * ds + k] - mu) * is;
                let v2 = (buf.next[i * ds + k] - mu) * is;
                w.obs[(k, b)] = v;
                w.q_in[(k, b)] = v;
                w.next[(k, b)] = v2;
                w.q_next_in[(k, b)] = v2;
            }
            for j in 0..m {
                w.q_in[(ds + j, b)] = buf.act[i * m + j];
            }
            w.rew[b] = buf.rew[i];
            w.done[b] = buf.done[i];
        }
        let rng = &mut self.rng;
        w.next_eps.clear();
        w.next_eps
            .extend((0..m * n).map(|_| rng.sample::<f32, _>(StandardNormal)));
        w.actor.eps.clear();
        w.actor
            .eps
            .extend((0..m * n).map(|_| rng.sample::<f32, _>(StandardNormal)));
        let alpha = self.log_alpha[0].exp();
        let cs = &self.critic_shape;

        // TD targets from the target critics at a' ~ π(·|s')
        net::forward(&self.actor_shape, &self.actor, &w.next, &mut w.next_tape);
        squash(
            w.next_tape.output(),
            &w.next_eps,
            m,
            &mut w.next_act,
            &mut w.next_logp,
        );
        for b in 0..n {
            for j in 0..m {
                w.q_next_in[(ds + j, b)] = w.next_act[b * m + j];
            }
        }
        {
            let [t0, t1] = &mut w.target_tapes;
            let q_next_in = &w.q_next_in;
            let [p0, p1] = &self.targets;
            rayon::join(
                || net::forward(cs, p0, q_next_in, t0),
                || net::forward(cs, p1, q_next_in, t1),
            );
        }
        td_targets(
            &w.rew,
            &w.done,
            [w.target_tapes[0].output(), w.target_tapes[1].output()],
            &w.next_logp,
            alpha,
            self.cfg.gamma,
            &mut w.y,
        );

        // critics
        let ((l0, mean_q), (l1, _)) = {
            let [c0, c1] = &mut w.critics;
            let [p0, p1] = &mut self.critics;
            let [a0, a1] = &mut self.critic_adam;
            let (q_in, y) = (&w.q_in, &w.y);
            rayon::join(
                || critic_update(cs, p0, a0, q_in, y, c0),
                || critic_update(cs, p1, a1, q_in, y, c1),
            )
        };

        // actor, through the updated critics
        let actor_loss = actor_loss_grad(
            &self.actor_shape,
            &self.actor,
            cs,
            [&self.critics[0], &self.critics[1]],
            &w.obs,
            alpha,
            &mut w.actor,
            &mut w.critics,
        );
        negate(&mut w.actor.grad);
        self.actor_adam.ascend(&mut self.actor, &w.actor.grad);

        // temperature, from the same samples
        let g = temperature_grad(&w.actor.logp, self.target_entropy);
        self.alpha_adam.ascend(&mut self.log_alpha, &[-g]);

        let tau = self.cfg.tau;
        for (t, c) in self.targets.iter_mut().zip(&self.critics) {
            polyak(t, c, tau);
        }
        self.steps += 1;
        let entropy = -w.actor.logp.iter().map(|&l| f64::from(l)).sum::<f64>() / n as f64;
        SacStats {
            step: self.steps,
            critic_loss: l0 + l1,
            actor_loss,
            alpha,
            entropy: entropy as f32,
            mean_q,
            buffer_len: self.buffer.len,
            rollout_reward: self.rollout_reward,
        }
    }
}

/// Trains a fresh agent for [`SacConfig::gradient_steps`] steps on `model` (see [`Sac::train_steps`]) and
/// returns its policy.
pub fn train(
    model: &dyn BatchModel,
    env: &EnvSpec,
    start_states: &[Vec<f32>],
    cfg: &SacConfig,
    seed: u64,
    progress: impl FnMut(&SacStats),
) -> Result<Policy> {
    let mut sac = Sac::new(env.clone(), cfg.clone(), seed)?;
    sac.train_steps(model, start_states, cfg.gradient_steps, progress)?;
    Ok(sac.policy())
}

#[cfg(test)]
mod tests {
    use super::*;
    use pacoh_core::Activation;

    fn tiny(input_dim: usize, output_dim: usize) -> MlpShape {
        MlpShape {
            input_dim,
            hidden: vec![5, 4],
            output_dim,
            activation: Activation::Tanh,
        }
    }

    fn init(shape: &MlpShape, rng: &mut ChaCha8Rng) -> Vec<f32> {
        let mut p = vec![0.0; shape.n_params()];
        shape.glorot_init(rng, &mut p);
        for v in p.iter_mut() {
            *v += rng.random_range(-0.2f32..0.2);
        }
        p
    }

    fn uniform(rng: &mut ChaCha8Rng, n: usize, lim: f32) -> Vec<f32> {
        (0..n).map(|_| rng.random_range(-lim..lim)).collect()
    }

    /// Central differences of `f` at `p` compared with `g` coordinate by coordinate.
    fn check_fd(p: &[f32], g: &[f32], h: f32, tol: f64, mut f: impl FnMut(&[f32]) -> f64) {
        let mut worst = 0.0f64;
        for k in 0..p.len() {
            let mut q = p.to_vec();
            q[k] = p[k] + h;
            let up = f(&q);
            q[k] = p[k] - h;
            let dn = f(&q);
            let fd = (up - dn) / (2.0 * f64::from(h));
            let err = (fd - f64::from(g[k])).abs() / (1e-2 + fd.abs().max(f64::from(g[k]).abs()));
            worst = worst.max(err);
            assert!(
                err < tol,
                "coordinate {k}: finite difference {fd}, gradient {}",
                g[k]
            );
        }
        assert!(worst.is_finite());
    }

    #[test]
    fn critic_loss_gradient_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let s = tiny(4, CRITIC_OUTPUTS);
        let p = init(&s, &mut rng);
        let n = 7;
        let x = DMatrix::from_vec(4, n, uniform(&mut rng, 4 * n, 1.5));
        let y = uniform(&mut rng, n, 2.0);
        let mut cw = CriticWork::default();
        let (loss, _) = critic_loss_grad(&s, &p, &x, &y, &mut cw);
        let g = cw.grad.clone();
        let mut f = |q: &[f32]| f64::from(critic_loss_grad(&s, q, &x, &y, &mut cw).0);
        assert!((f(&p) - f64::from(loss)).abs() < 1e-7);
        check_fd(&p, &g, 1e-2, 5e-3, f);
    }

    /// The actor loss through both critics: the gradient with respect to the actor's parameters, and (the
    /// part that needs the critics' input gradient) with respect to the actor's outputs.
    #[test]
    fn actor_loss_gradient_matches_finite_differences() {
        for mode_m in [1usize, 3] {
            let mut rng = ChaCha8Rng::seed_from_u64(2 + mode_m as u64);
            let (ds, m, n) = (2, mode_m, 6);
            let a_shape = tiny(ds, 2 * m);
            let c_shape = tiny(ds + m, CRITIC_OUTPUTS);
            let actor = init(&a_shape, &mut rng);
            let critics = [init(&c_shape, &mut rng), init(&c_shape, &mut rng)];
            let obs = DMatrix::from_vec(ds, n, uniform(&mut rng, ds * n, 1.5));
            let alpha = 0.37;
            // moderate noise: a saturated tanh makes the f32 loss too rough for finite differences (the
            // saturated regime is checked on the outputs below, with a smaller step)
            let mut aw = ActorWork {
                eps: uniform(&mut rng, m * n, 1.0),
                ..ActorWork::default()
            };
            let mut cw = [CriticWork::default(), CriticWork::default()];
            let crit = [critics[0].as_slice(), critics[1].as_slice()];
            let loss = actor_loss_grad(
                &a_shape, &actor, &c_shape, crit, &obs, alpha, &mut aw, &mut cw,
            );
            let g = aw.grad.clone();
            // both critics must be the minimum somewhere, or the test would not exercise the masking
            let mut min_first = 0;
            for b in 0..n {
                if cw[0].tape.output()[(0, b)] <= cw[1].tape.output()[(0, b)] {
                    min_first += 1;
                }
            }
            let mut f = |q: &[f32]| {
                f64::from(actor_loss_grad(
                    &a_shape, q, &c_shape, crit, &obs, alpha, &mut aw, &mut cw,
                ))
            };
            assert!((f(&actor) - f64::from(loss)).abs() < 1e-7);
            check_fd(&actor, &g, 1e-2, 1e-2, &mut f);
            assert!(
                (1..n).contains(&min_first),
                "m {m}: the first critic is the min at {min_first} of {n} points"
            );
        }
    }

    #[test]
    fn actor_output_gradient_matches_finite_differences_including_the_clamp() {
        // The loss as a function of the actor's outputs, with a fixed linear critic (∂Q/∂a = c), so that
        // the squash, the log-std and its clamp are checked in isolation.
        let (m, n) = (2, 3);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut out = DMatrix::from_vec(2 * m, n, uniform(&mut rng, 2 * m * n, 1.0));
        out[(m, 1)] = 3.0; // above LOG_STD_MAX: no gradient
        out[(m + 1, 2)] = -25.0; // below LOG_STD_MIN
        let eps: Vec<f32> = (0..m * n)
            .map(|_| rng.sample::<f32, _>(StandardNormal))
            .collect();
        let c = uniform(&mut rng, m * n, 1.0);
        let alpha = 0.6;
        let loss = |o: &[f32]| {
            let o = DMatrix::from_column_slice(2 * m, n, o);
            let (mut a, mut lp) = (Vec::new(), Vec::new());
            squash(&o, &eps, m, &mut a, &mut lp);
            let q: Vec<f64> = (0..n)
                .map(|b| (0..m).map(|j| f64::from(c[b * m + j] * a[b * m + j])).sum())
                .collect();
            (0..n).map(|b| f64::from(alpha * lp[b]) - q[b]).sum::<f64>() / n as f64
        };
        let mut d = DMatrix::zeros(0, 0);
        actor_output_grad(&out, &eps, &c, alpha, m, &mut d);
        check_fd(out.as_slice(), d.as_slice(), 1e-3, 1e-2, loss);
        assert_eq!(d[(m, 1)], 0.0);
        assert_eq!(d[(m + 1, 2)], 0.0);
    }

    #[test]
    fn temperature_gradient_matches_finite_differences() {
        let logp = [0.3f32, -1.2, 2.5, 0.1];
        let h = -1.0f32;
        let loss = |la: f64| -> f64 {
            -logp.iter().map(|&l| la * f64::from(l + h)).sum::<f64>() / logp.len() as f64
        };
        let fd = (loss(0.1 + 1e-3) - loss(0.1 - 1e-3)) / 2e-3;
        let g = temperature_grad(&logp, h);
        assert!((fd - f64::from(g)).abs() < 1e-5, "{fd} vs {g}");
        // mean log π = 0.425: entropy −0.425, above the target −1 ... gradient −(0.425 − 1) = 0.575
        assert!((g - 0.575).abs() < 1e-6, "{g}");
    }

    #[test]
    fn tanh_gaussian_log_prob_matches_a_hand_computed_value() {
        // dimension 1: μ 0.3, log σ −0.5, ε 0.7: u = 0.3 + e^{−0.5}·0.7 = 0.72457146, a = tanh u = 0.61973299,
        //   log π₁ = −0.245 + 0.5 − 0.91893853 − ln(1 − a² + 1e-6) = −0.17931986;
        // dimension 2: μ −1.2, raw log σ 3 → clamped to 2, ε −0.4: u = −1.2 − 0.4·e² = −4.15562244,
        //   a = −0.99950864, log π₂ = −0.08 − 2 − 0.91893853 − ln(1 − a² + 1e-6) = 3.92548607.
        let out = DMatrix::from_vec(4, 1, vec![0.3, -1.2, -0.5, 3.0]);
        let eps = [0.7, -0.4];
        let (mut a, mut lp) = (Vec::new(), Vec::new());
        squash(&out, &eps, 2, &mut a, &mut lp);
        assert!((a[0] - 0.619_733).abs() < 1e-6, "{a:?}");
        assert!((a[1] + 0.999_508_6).abs() < 1e-6, "{a:?}");
        assert!((lp[0] - (-0.179_319_86 + 3.925_486)).abs() < 2e-3, "{lp:?}");
        // one dimension alone, away from saturation: tight
        let out1 = DMatrix::from_vec(2, 1, vec![0.3, -0.5]);
        squash(&out1, &eps[..1], 1, &mut a, &mut lp);
        assert!((lp[0] + 0.179_319_86).abs() < 1e-5, "{lp:?}");
    }

    #[test]
    fn td_target_by_hand() {
        // y = r + (1 − d)·γ·(min(q0, q1) − α·log π')
        let rew = [1.0f32, -2.0, 0.5];
        let done = [0.0f32, 1.0, 0.0];
        let q0 = [3.0f32, 7.0, -1.0];
        let q1 = [2.0f32, 9.0, 4.0];
        let logp = [0.5f32, 0.2, -1.0];
        let (alpha, gamma) = (0.2f32, 0.9f32);
        let mut y = Vec::new();
        let (q0, q1) = (
            DMatrix::from_row_slice(1, 3, &q0),
            DMatrix::from_row_slice(1, 3, &q1),
        );
        td_targets(&rew, &done, [&q0, &q1], &logp, alpha, gamma, &mut y);
        // 1 + 0.9·(2 − 0.1) = 2.71; terminal: −2; 0.5 + 0.9·(−1 + 0.2) = −0.22
        let want = [2.71f32, -2.0, -0.22];
        for (a, b) in y.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{y:?}");
        }
    }

    #[test]
    fn polyak_update_is_exact() {
        let mut t = [1.0f32, -2.0, 0.0, 8.0];
        let s = [3.0f32, 2.0, 4.0, 8.0];
        polyak(&mut t, &s, 0.25);
        assert_eq!(t, [1.5, -1.0, 1.0, 8.0]);
        polyak(&mut t, &s, 1.0);
        assert_eq!(t, s);
    }

    fn toy_env(task: Task) -> EnvSpec {
        let ds = task.obs_dim();
        EnvSpec {
            task,
            obs_mean: (0..ds).map(|k| 0.1 * k as f32).collect(),
            obs_std: (0..ds).map(|k| 0.5 + 0.25 * k as f32).collect(),
            low: vec![-2.0; task.action_dim()],
            high: vec![0.5; task.action_dim()],
        }
    }

    #[test]
    fn the_deployed_network_computes_act() {
        for mode in [SacMode::GreedyMean, SacMode::Optimistic { beta: 1.0 }] {
            let cfg = SacConfig {
                mode,
                ..SacConfig::default()
            };
            let mut sac = Sac::new(toy_env(Task::car_parking()), cfg, 4).unwrap();
            // biases non-zero, so that a wrong row selection shows
            for v in sac.actor.iter_mut() {
                *v += 0.05;
            }
            let policy = sac.policy();
            let (shape, params) = policy.deploy_network();
            assert_eq!((shape.input_dim, shape.output_dim), (6, 2));
            assert_eq!(params.len(), shape.n_params());
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            for _ in 0..20 {
                let obs = uniform(&mut rng, 6, 2.0);
                let x = DMatrix::from_vec(6, 1, policy.normalize(&obs));
                let mut tape = Tape::default();
                net::forward(&shape, &params, &x, &mut tape);
                let u: Vec<f32> = tape
                    .output()
                    .iter()
                    .map(|&v| pacoh_core::math::tanh(v))
                    .collect();
                let deployed = policy.to_bounds(&u);
                let act = policy.act(&obs);
                assert_eq!(deployed.len(), 2);
                for (a, b) in deployed.iter().zip(&act) {
                    assert!((a - b).abs() <= 1e-6, "{deployed:?} vs {act:?}");
                    assert!((-2.0..=0.5).contains(a));
                }
            }
        }
    }

    #[test]
    fn optimistic_with_zero_std_is_greedy_mean() {
        let (k, ds, da) = (4, 3, 1);
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mean = uniform(&mut rng, k * ds, 3.0);
        let m = da + ds;
        let act = uniform(&mut rng, k * m, 1.0);
        let greedy_act: Vec<f32> = act.chunks_exact(m).map(|c| c[0]).collect();
        let mut s = SplitMix64::new(1);
        let (mut opt, mut greedy) = (Vec::new(), Vec::new());
        let zero = vec![0.0; k * ds];
        let opt_mode = SacMode::Optimistic { beta: 2.0 };
        form_next_states(opt_mode, &mean, &zero, &act, k, ds, da, &mut s, &mut opt);
        form_next_states(
            SacMode::GreedyMean,
            &mean,
            &zero,
            &greedy_act,
            k,
            ds,
            da,
            &mut s,
            &mut greedy,
        );
        assert_eq!(opt, greedy);
        assert_eq!(greedy, mean);
        // with σ > 0 the optimistic state moves by β·η·σ
        let sd = vec![0.5; k * ds];
        form_next_states(opt_mode, &mean, &sd, &act, k, ds, da, &mut s, &mut opt);
        for c in 0..k {
            for r in 0..ds {
                let want = mean[c * ds + r] + 2.0 * act[c * m + da + r] * 0.5;
                assert!((opt[c * ds + r] - want).abs() < 1e-6);
            }
        }
    }

    /// A tiny fast config for the tests below.
    fn small_cfg() -> SacConfig {
        SacConfig {
            actor_hidden: vec![16, 16],
            critic_hidden: vec![16, 16],
            batch_size: 32,
            rollouts: 4,
            rollout_len: 8,
            rollout_every: 8,
            buffer_capacity: 500,
            learning_starts: 64,
            ..SacConfig::default()
        }
    }

    fn reset_observations(plant: &mut dyn Plant, n: u64) -> Vec<Vec<f32>> {
        (0..n)
            .map(|s| {
                plant.reset(s);
                plant.observe().iter().map(|&v| v as f32).collect()
            })
            .collect()
    }

    #[test]
    fn training_is_deterministic_for_a_seed_and_warm_starts() {
        let mut plant = firmware_sim::plant::by_name("pendulum", None).unwrap();
        let starts = reset_observations(plant.as_mut(), 4);
        let model = PerPoint::true_plant(plant.as_ref());
        let env = EnvSpec::unit_actions(plant.reward_task(), vec![0.0; 3], vec![1.0, 1.0, 4.0]);
        let run = |seed| {
            let mut sac = Sac::new(env.clone(), small_cfg(), seed).unwrap();
            let mut last = SacStats::default();
            sac.train_steps(&model, &starts, 30, |s| last = *s).unwrap();
            assert_eq!(last.step, 30);
            assert!(last.buffer_len >= 64 && last.critic_loss.is_finite());
            // warm start: the same agent continues
            sac.train_steps(&model, &starts, 10, |s| last = *s).unwrap();
            assert_eq!((sac.steps(), last.step), (40, 40));
            sac.policy()
        };
        let (a, b, c) = (run(3), run(3), run(4));
        assert_eq!(a, b);
        assert_ne!(a.params, c.params);
        a.check().unwrap();
        // the policy survives a file round trip
        let json = serde_json::to_string(&a).unwrap();
        let back: Policy = serde_json::from_str(&json).unwrap();
        assert_eq!(back, a);
    }

    #[test]
    fn renormalization_keeps_what_the_networks_compute() {
        let env = toy_env(Task::pendulum(false));
        let mut sac = Sac::new(env, small_cfg(), 8).unwrap();
        let obs = [0.3f32, -0.8, 2.0];
        let q = |sac: &Sac| {
            let mut t = Tape::default();
            let x: Vec<f32> = sac
                .policy()
                .normalize(&obs)
                .into_iter()
                .chain([0.2])
                .collect();
            net::forward(
                &sac.critic_shape,
                &sac.critics[1],
                &DMatrix::from_vec(4, 1, x),
                &mut t,
            );
            t.output()[0]
        };
        let before = sac.policy().act(&obs);
        let q_before = q(&sac);
        sac.set_obs_normalization(vec![1.0, -0.5, 0.3], vec![2.0, 0.7, 6.0])
            .unwrap();
        let after = sac.policy().act(&obs);
        let q_after = q(&sac);
        assert!((before[0] - after[0]).abs() < 1e-5, "{before:?} {after:?}");
        assert!((q_before - q_after).abs() < 1e-5, "{q_before} {q_after}");
        assert!(
            sac.set_obs_normalization(vec![0.0; 3], vec![1.0, 0.0, 1.0])
                .is_err()
        );
    }

    #[test]
    fn config_is_a_toml_section_and_is_checked() {
        let cfg = SacConfig {
            mode: SacMode::Optimistic { beta: 1.5 },
            ..SacConfig::default()
        };
        let text = toml::to_string(&cfg).unwrap();
        let back: SacConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, cfg);
        let partial: SacConfig =
            toml::from_str("lr = 1e-3\nmode = \"greedy-mean\"\nactivation = \"tanh\"").unwrap();
        assert_eq!(partial.mode, SacMode::GreedyMean);
        assert_eq!(partial.batch_size, 256);
        assert!(toml::from_str::<SacConfig>("learning_rate = 1e-3").is_err());
        cfg.check().unwrap();
        for bad in [
            SacConfig {
                gamma: 1.0,
                ..SacConfig::default()
            },
            SacConfig {
                actor_hidden: vec![],
                ..SacConfig::default()
            },
            SacConfig {
                buffer_capacity: 10,
                ..SacConfig::default()
            },
            SacConfig {
                mode: SacMode::Optimistic { beta: f32::NAN },
                ..SacConfig::default()
            },
        ] {
            assert!(bad.check().is_err(), "{bad:?}");
        }
        let mut env = toy_env(Task::car_parking());
        env.low[1] = 1.0;
        assert!(Sac::new(env, SacConfig::default(), 0).is_err());
    }

    /// SAC on the true pendulum dynamics swings it up. On the real plant over one episode (250 steps from
    /// hanging down) the zero policy earns −2465 and uniformly random actions −2221 (−1925 with another
    /// draw); this configuration reaches −374 (seeds 1 to 7: −359 to −383) after 6000 gradient steps, about
    /// 4 s in release. Rollouts of 100 steps from the reset states, since every start state hangs down and a
    /// swing-up takes about 50 steps.
    #[test]
    fn sac_swings_up_the_true_pendulum() {
        let mut plant = firmware_sim::plant::by_name("pendulum", None).unwrap();
        let starts = reset_observations(plant.as_mut(), 16);
        let model = PerPoint::true_plant(plant.as_ref());
        let env = EnvSpec::unit_actions(plant.reward_task(), vec![0.0; 3], vec![1.0, 1.0, 4.0]);
        let cfg = SacConfig {
            critic_hidden: vec![64, 64],
            batch_size: 128,
            lr: 1e-3,
            gradient_steps: 6000,
            rollouts: 16,
            rollout_len: 100,
            rollout_every: 50,
            learning_starts: 1000,
            ..SacConfig::default()
        };
        let policy = train(&model, &env, &starts, &cfg, 0, |_| {}).unwrap();
        let episode = |plant: &mut dyn Plant, seed, act: &mut dyn FnMut() -> f32| {
            firmware_sim::oracle::run_episode(plant, seed, |_, _| vec![act()]).episode_return
        };
        let zero = episode(plant.as_mut(), 1, &mut || 0.0);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let random = episode(plant.as_mut(), 1, &mut || rng.random_range(-1.0f32..1.0));
        let trained: Vec<f64> = (1..3)
            .map(|s| rollout_return(&policy, plant.as_mut(), s))
            .collect();
        eprintln!("pendulum: zero {zero:.1}, random {random:.1}, trained {trained:?}");
        assert!(
            zero < -2000.0 && random < -1500.0,
            "zero {zero}, random {random}"
        );
        for r in &trained {
            assert!(
                *r > -1000.0,
                "trained {trained:?} (zero {zero}, random {random})"
            );
        }
    }

    /// Gradient steps per second at the default sizes (a measurement, not a check):
    /// `cargo test -p pacoh-host --lib --release sac::tests::timing -- --ignored --nocapture`.
    #[test]
    #[ignore = "a timing, run by hand"]
    fn timing_gradient_steps_per_second() {
        for (name, mode, critic) in [
            ("pendulum", SacMode::GreedySample, 128),
            ("pendulum", SacMode::GreedySample, 64),
            ("car", SacMode::GreedySample, 128),
            ("car", SacMode::Optimistic { beta: 1.0 }, 128),
            ("car", SacMode::Optimistic { beta: 1.0 }, 64),
        ] {
            let mut plant = firmware_sim::plant::by_name(name, None).unwrap();
            let starts = reset_observations(plant.as_mut(), 16);
            let model = PerPoint::true_plant(plant.as_ref());
            let ds = plant.obs_dim();
            let env = EnvSpec::unit_actions(plant.reward_task(), vec![0.0; ds], vec![1.0; ds]);
            let cfg = SacConfig {
                mode,
                critic_hidden: vec![critic; 2],
                ..SacConfig::default()
            };
            let mut sac = Sac::new(env, cfg, 0).unwrap();
            sac.train_steps(&model, &starts, 200, |_| {}).unwrap();
            let n = 2000;
            let t0 = std::time::Instant::now();
            sac.train_steps(&model, &starts, n, |_| {}).unwrap();
            let dt = t0.elapsed().as_secs_f64();
            println!(
                "{name} {mode:?}: {:.0} gradient steps/s (actor {:?}, critics {:?}, batch {})",
                n as f64 / dt,
                sac.cfg.actor_hidden,
                sac.cfg.critic_hidden,
                sac.cfg.batch_size
            );
        }
    }

    /// SAC at the default sizes on the true car dynamics, start states from the reset distribution, rollouts
    /// of 100 steps: the zero policy earns 4.8 over an episode, iCEM on the true plant (the oracle) 190 to
    /// 198, and this run 181, 180, 170 after 30k gradient steps (2×64 critics: 159, 128, 75). About 80 s
    /// in release, hence ignored: `cargo test -p pacoh-host --lib --release sac_parks -- --ignored`.
    #[test]
    #[ignore = "about 80 s in release"]
    fn sac_parks_the_true_car() {
        let mut plant = firmware_sim::plant::by_name("car", None).unwrap();
        let starts = reset_observations(plant.as_mut(), 16);
        let model = PerPoint::true_plant(plant.as_ref());
        let env = EnvSpec::unit_actions(
            plant.reward_task(),
            vec![0.0; 6],
            vec![1.0, 1.0, 1.5, 1.0, 1.0, 2.0],
        );
        let cfg = SacConfig {
            gradient_steps: 30_000,
            rollout_len: 100,
            ..SacConfig::default()
        };
        let policy = train(&model, &env, &starts, &cfg, 0, |_| {}).unwrap();
        let rets: Vec<f64> = (0..3)
            .map(|s| rollout_return(&policy, plant.as_mut(), 100 + s))
            .collect();
        eprintln!("car: trained {rets:?}");
        assert!(rets.iter().all(|&r| r > 100.0), "{rets:?}");
    }
}

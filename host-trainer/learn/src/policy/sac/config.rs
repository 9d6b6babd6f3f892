//! SAC's configuration (the `[sac]` section) and the environment it acts in (action bounds, reward,
//! observation normalisation).

use anyhow::{Result, bail};
use pacoh_core::control::planning::Exploration;
use pacoh_core::control::reward::Task;
use serde::{Deserialize, Serialize};

use crate::numerics::net::ActivationName;
use crate::util::check::MAX_COUNT;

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
    /// Gradient steps of [`train`](super::train), and of each episode's training in `pacoh experiment` (warm-started, so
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

pub(super) fn check_count(v: usize, what: &str) -> Result<()> {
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
        crate::util::check::steps(self.gradient_steps, "sac.gradient_steps")?;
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
pub(super) fn check_bounds(low: &[f32], high: &[f32]) -> Result<()> {
    for (j, (&lo, &hi)) in low.iter().zip(high).enumerate() {
        let (mid, half) = pacoh_core::model::actor::bounds_to_mid_half(lo, hi);
        if !(mid.is_finite() && half.is_finite() && lo < hi) {
            bail!(
                "action bounds of component {j} must be finite with low < high, got [{lo}, {hi}]"
            );
        }
    }
    Ok(())
}

pub(super) fn check_norm(mean: &[f32], std: &[f32]) -> Result<()> {
    for (k, (&m, &s)) in mean.iter().zip(std).enumerate() {
        if !(m.is_finite() && s.is_finite() && s > 0.0) {
            bail!(
                "observation normalisation of component {k} needs a finite mean and a positive std, got {m}, {s}"
            );
        }
    }
    Ok(())
}

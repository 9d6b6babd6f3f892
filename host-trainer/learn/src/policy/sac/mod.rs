//! Soft Actor-Critic on a learned dynamics model (PACOH-RL-SAC and MBPO, the PACOH-RL paper §IV "Model-based control"):
//! the policy search that replaces iCEM where the controller must be cheap, such as on the car's Cortex-M4F.
//!
//! SAC here is Stable-Baselines3's SAC, which the reference uses (`lib/algorithms/sb3_sac.py`), written by
//! hand over the batched MLPs of [`crate::numerics::net`] (no autodiff, see ARCHITECTURE.md):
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
//!     *after* their update (as SB3), whose input gradient [`crate::numerics::net::backward_input`] gives;
//!   - temperature `−mean_B [log α · (log π(ã|s) + H̄)]` with target entropy `H̄ = −d_a`, where `d_a` counts
//!     the **true** action dimensions only: the hallucinated η dimensions are excluded (reference).
//!   - every loss is minimised with its own [`Adam`](crate::numerics::optim::Adam) (which ascends, so it gets the negated gradient).
//! - **Data** (MBPO-style): every [`SacConfig::rollout_every`] gradient steps, [`SacConfig::rollouts`] imagined
//!   episodes of up to [`SacConfig::rollout_len`] steps of the model, each started from a real state drawn
//!   uniformly from the caller's `start_states`, with actions sampled from the current policy (uniform random
//!   actions until [`SacConfig::learning_starts`] transitions were collected, as SB3's warm-up), go into a
//!   FIFO replay buffer. Rewards come from [`pacoh_core::control::reward::Task`] on the *true* action part mapped to the
//!   environment's bounds; a terminal state ([`Task::terminated`](pacoh_core::control::reward::Task::terminated)) ends its rollout and masks the bootstrap
//!   (`d = 1`); reaching the step limit of a rollout does not (`d = 0`). A transition whose next state or
//!   reward is not finite (a model far outside its data) is dropped and ends its rollout.
//!   - The reference's model environment (`ModelBasedEnvironment`) never terminates, it only truncates at
//!     its step limit; we stop at the task's terminal states as the iCEM objective does
//!     ([`pacoh_core::control::planning`]), so that the car's imagined episodes end where its real ones do.
//!
//! # Model and exploration ([`SacMode`])
//!
//! A rollout steps a [`BatchModel`](crate::dynamics::BatchModel): the predictive mean `μ` and epistemic std `σ` of the next observation,
//! in original units (the BNN posterior, or the true plant through [`PerPoint`](crate::dynamics::PerPoint)). The next state is formed
//! by [`Exploration::next_state`](pacoh_core::control::planning::Exploration::next_state) (one home for the formula):
//! - greedy-sample: `μ + σ⊙ε`, `ε ~ N(0, I)` per transition (seeded);
//! - greedy-mean: `μ`;
//! - optimistic (H-UCRL, eq. 3): the actor has `m = d_a + d_s` outputs, the last `d_s` being the hallucinated
//!   controls `η ∈ [−1, 1]^{d_s}`, and the next state is `μ + β·η⊙σ`; the critics see all `m` components.
//!
//! # Goal bonus
//!
//! The car's episode ends when it parks, and the simulator then pays 1.5 per remaining step: exactly what
//! staying parked would earn, so that stopping is never a loss (`pacoh_core::control::reward`). In a discounted
//! imagined episode the same idea is `bonus·γ/(1−γ)` for the step that reaches the goal (the discounted value
//! of earning `bonus` = [`Task::goal_bonus`](pacoh_core::control::reward::Task::goal_bonus) for one step, forever after). Without it, termination would cut
//! off the reward the goal earns and SAC would learn to hover next to the spot rather than park.
//! [`SacConfig::goal_bonus`] turns it off; tasks without a goal are unaffected.
//!
//! # Sizes: the reference and ours
//!
//! The reference trains π and Q with 250×250 Swish layers (400×400 for the car, cheetah and pusher), lr 5e-4,
//! γ 0.99, τ 0.005, automatic α, 32 parallel model envs of 32 steps (20 for the car), and 40k gradient steps
//! (250k for the car). Our actor defaults to 2×64: it runs on the Cortex-M4F, where a 400×400 actor would
//! cost ~165k multiply-accumulates per step and 650 KB of flash, against ~4.7k and 19 KB at 2×64
//! (the budgets in ARCHITECTURE.md). The critics never leave the host, but their cost dominates training (six forward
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
//! use pacoh_core::control::planning::DynamicsModel;
//! use pacoh_core::control::reward::Task;
//! use pacoh_learn::dynamics::PerPoint;
//! use pacoh_learn::policy::sac::{EnvSpec, SacConfig, train};
//! /// A pendulum-shaped model (observation `[cos θ, sin θ, ω]`) whose torque only changes `ω`.
//! struct Torque;
//! impl DynamicsModel for Torque {
//!     fn predict(&mut self, s: &[f32], a: &[f32], mean: &mut [f32], std: &mut [f32]) {
//!         mean.copy_from_slice(s);
//!         mean[2] += 0.1 * a[0];
//!         std.fill(0.0);
//!     }
//! }
//! let model = PerPoint::new(Torque, 3, 1);
//! let starts = vec![vec![-1.0f32, 0.0, 0.0], vec![-1.0, 0.1, 0.5]];
//! let task = Task::Pendulum { sparse: false, action_cost: 0.001 };
//! let env = EnvSpec::unit_actions(task, vec![0.0; 3], vec![1.0; 3]);
//! let policy = train(&model, &env, &starts, &SacConfig::default(), 0, |_| {}).unwrap();
//! println!("{:?}", policy.act(&[-1.0, 0.0, 0.0]));
//! ```

mod agent;
mod config;
mod losses;
mod policy;
mod replay;

pub use agent::{Sac, SacStats, train};
pub use config::{EnvSpec, SacConfig, SacMode};
pub use policy::{LOG_STD_MAX, LOG_STD_MIN, Policy, SQUASH_EPS};

#[cfg(test)]
mod tests;

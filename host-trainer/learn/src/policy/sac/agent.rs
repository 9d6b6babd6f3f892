//! The SAC agent: networks, optimisers, replay and the training loop on a batched model.

use anyhow::{Result, bail};
use nalgebra::DMatrix;
use pacoh_core::control::rng::SplitMix64;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::dynamics::BatchModel;
use crate::numerics::net::{self, MlpShape, Tape};
use crate::numerics::optim::{Adam, AdamConfig};

use super::{config::*, losses::*, policy::*, replay::*};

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

/// SAC on a model: the networks, optimisers and replay buffer, kept across calls of [`Sac::train_steps`] so
/// that the experiment can warm-start it after every episode (a new model, new start states).
#[derive(Clone, Debug)]
pub struct Sac {
    pub(super) cfg: SacConfig,
    pub(super) env: EnvSpec,
    pub(super) inv_std: Vec<f32>,
    pub(super) ds: usize,
    pub(super) da: usize,
    pub(super) m: usize,
    pub(super) actor_shape: MlpShape,
    pub(super) critic_shape: MlpShape,
    pub(super) actor: Vec<f32>,
    pub(super) critics: [Vec<f32>; 2],
    pub(super) targets: [Vec<f32>; 2],
    pub(super) actor_adam: Adam,
    pub(super) critic_adam: [Adam; 2],
    pub(super) log_alpha: [f32; 1],
    pub(super) alpha_adam: Adam,
    pub(super) target_entropy: f32,
    pub(super) buffer: Replay,
    pub(super) rng: ChaCha8Rng,
    pub(super) model_rng: SplitMix64,
    pub(super) steps: usize,
    pub(super) collected: usize,
    pub(super) rollout_reward: f32,
    pub(super) work: Work,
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
        let n = self.cfg.batch_size;
        self.sample_batch();
        let alpha = self.log_alpha[0].exp();
        self.compute_targets(alpha);
        let w = &mut self.work;
        let cs = &self.critic_shape;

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

    /// A batch from the replay buffer into the work matrices (standardised observations, critic inputs),
    /// and the noise of the actor's samples at `s` and `s'`.
    fn sample_batch(&mut self) {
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
    }

    /// The TD targets from the target critics at `a' ~ π(·|s')`.
    fn compute_targets(&mut self, alpha: f32) {
        let (ds, m, n) = (self.ds, self.m, self.cfg.batch_size);
        let w = &mut self.work;
        let cs = &self.critic_shape;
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

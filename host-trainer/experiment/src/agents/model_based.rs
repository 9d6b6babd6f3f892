//! The model-based agents: a BNN posterior of the dynamics (from meta-learned priors or a fixed prior),
//! re-fitted on all of the test task's transitions after every episode, and either iCEM planning on it or a
//! SAC policy trained on it (MBPO-style, one SAC agent per test task trained further after every re-fit).
//!
//! The first episode of a meta-learning agent plans on networks drawn from its priors; an agent without
//! meta-learning has no model yet and explores with colored noise, as the data collection does.

use anyhow::Result;
use firmware_sim::oracle::planner;
use firmware_sim::plant::Plant;
use pacoh_core::control::icem::Icem;
use pacoh_core::control::planning::Exploration;
use pacoh_core::control::reward::Task as RewardTask;
use pacoh_core::control::rng::SplitMix64;
use pacoh_learn::bayes::bnn::{Posterior, sample_from_priors};
use pacoh_learn::bayes::objective::PosteriorObjective;
use pacoh_learn::bayes::pacoh::Priors;
use pacoh_learn::formats::export::{ActorExport, image_with_actor, posterior_image};
use pacoh_learn::numerics::net::MlpShape;
use pacoh_learn::policy::sac::{EnvSpec, Policy, Sac};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{Agent, AgentCtx, AgentParams, AgentSpec, MetaModel};
use crate::progress::Progress;
use crate::seeds::Seeds;
use crate::transition::{History, dataset_of};

/// Start states of the SAC rollouts before any real data of the test task exists (a meta agent's first
/// episode): observations of this many resets of the plant, the initial-state distribution a user knows.
const RESET_STARTS: u64 = 32;

/// Where the posterior's prior comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Prior {
    /// The priors meta-learned by PACOH-NN on the meta-training tasks.
    MetaLearned,
    /// The fixed Gaussian prior of a plain BNN (no meta-learning).
    Fixed,
}

/// How the agent plans on its model, or which model a SAC policy trains on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Planning {
    /// Optimistic with PACOH-RL's β.
    OptimisticPacoh,
    /// Optimistic with H-UCRL's β.
    OptimisticHucrl,
    /// On the predictive mean.
    Greedy,
    /// Next states drawn from `N(μ, σ²)` (PETS-DS).
    Sampled,
}

impl Planning {
    /// The planning objective's mode with parameters `p` in seed `seeds`.
    pub fn mode(self, p: &AgentParams<'_>, seeds: Seeds) -> Exploration {
        match self {
            Planning::OptimisticPacoh => Exploration::Optimistic { beta: p.beta },
            Planning::OptimisticHucrl => Exploration::Optimistic { beta: p.hucrl_beta },
            Planning::Greedy => Exploration::Greedy,
            Planning::Sampled => Exploration::Sampled {
                seed: seeds.sampled_planning(),
            },
        }
    }
}

/// A model-based agent, described by its prior, its planning and whether a SAC policy acts.
#[derive(Clone, Copy, Debug)]
pub struct ModelBased {
    /// Name.
    pub name: &'static str,
    /// One line.
    pub about: &'static str,
    /// Its prior.
    pub prior: Prior,
    /// Its planning mode (for a SAC agent: the mode is greedy; the policy's rollouts follow `[sac]`).
    pub planning: Planning,
    /// Whether a SAC policy trained on the posterior acts instead of the planner.
    pub sac: bool,
}

impl AgentSpec for ModelBased {
    fn name(&self) -> &'static str {
        self.name
    }
    fn about(&self) -> &'static str {
        self.about
    }
    fn meta_model(&self) -> MetaModel {
        match self.prior {
            Prior::MetaLearned => MetaModel::PacohPriors,
            Prior::Fixed => MetaModel::Nothing,
        }
    }
    fn trains_policy(&self) -> bool {
        self.sac
    }
    fn exploration(&self, p: &AgentParams<'_>) -> Option<Exploration> {
        Some(self.planning.mode(p, Seeds::new(0)))
    }
    fn build<'a>(&self, ctx: AgentCtx<'a, '_>) -> Result<Box<dyn Agent + 'a>> {
        Ok(Box::new(ModelAgent::new(self, ctx)))
    }
}

/// A SAC policy on the posterior, trained further before every episode.
struct PolicyLearner {
    sac: Option<Sac>,
    policy: Option<Policy>,
    /// Start states of the rollouts before any real observation (see [`RESET_STARTS`]).
    reset_starts: Vec<Vec<f32>>,
    seed: u64,
}

/// One model-based agent on one test task.
struct ModelAgent<'a> {
    name: &'static str,
    p: AgentParams<'a>,
    priors: Option<&'a Priors>,
    shape: MlpShape,
    task: &'a str,
    mode: Exploration,
    ds: usize,
    da: usize,
    max_steps: usize,
    reward: RewardTask,
    rng: ChaCha8Rng,
    post: Option<Posterior>,
    learner: Option<PolicyLearner>,
    /// The task's real observations so far: the start states of SAC's rollouts.
    real_starts: Vec<Vec<f32>>,
    icem: Option<Icem<Vec<f32>>>,
    noise: SplitMix64,
    explore: Vec<Vec<f32>>,
}

impl<'a> ModelAgent<'a> {
    fn new(spec: &ModelBased, ctx: AgentCtx<'a, '_>) -> Self {
        let AgentCtx {
            params: p,
            seeds,
            task_index,
            task,
            priors,
            plant,
            ..
        } = ctx;
        let (ds, da) = (plant.obs_dim(), plant.action_dim());
        let shape = p.model.shape(ds + da, ds);
        let learner = spec.sac.then(|| PolicyLearner {
            sac: None,
            policy: None,
            reset_starts: (0..RESET_STARTS)
                .map(|i| {
                    plant.reset(seeds.reset_start(i));
                    plant.observe().iter().map(|&v| v as f32).collect()
                })
                .collect(),
            seed: seeds.agent(task_index),
        });
        let mut rng = ChaCha8Rng::seed_from_u64(seeds.agent(task_index));
        let priors = priors.filter(|_| spec.prior == Prior::MetaLearned);
        let l = p.adapt.particles_per_prior;
        let post = priors.map(|p| Posterior {
            shape: shape.clone(),
            norm: p.norm.clone(),
            target: p.target,
            particles: sample_from_priors(&p.priors, l, &mut rng),
        });
        Self {
            name: spec.name,
            p,
            priors,
            shape,
            task,
            mode: spec.planning.mode(&p, seeds),
            ds,
            da,
            max_steps: plant.max_steps(),
            reward: plant.reward_task(),
            rng,
            post,
            learner,
            real_starts: Vec::new(),
            icem: None,
            noise: SplitMix64::new(0),
            explore: Vec::new(),
        }
    }
}

impl Agent for ModelAgent<'_> {
    fn prepare(&mut self, k: usize, progress: &Progress) -> Result<bool> {
        let (Some(learner), Some(pm)) = (self.learner.as_mut(), &self.post) else {
            return Ok(false);
        };
        let ds_norm = |v: &[f32]| v[..self.ds].to_vec();
        let (mean, std) = (ds_norm(&pm.norm.input_mean), ds_norm(&pm.norm.input_std));
        let sac = match learner.sac.as_mut() {
            Some(s) => {
                s.set_obs_normalization(mean, std)?;
                s
            }
            None => learner.sac.insert(Sac::new(
                EnvSpec::unit_actions(self.reward, mean, std),
                self.p.sac.clone(),
                learner.seed,
            )?),
        };
        let starts = if self.real_starts.is_empty() {
            &learner.reset_starts
        } else {
            &self.real_starts
        };
        progress.start(
            format!("{} episode {}: SAC gradient steps", self.name, k + 1),
            self.p.sac.gradient_steps,
        );
        // packed once for the round's rollouts, not per rollout step
        sac.train_steps(&pm.ensemble(), starts, self.p.sac.gradient_steps, |_| {
            progress.tick()
        })?;
        learner.policy = Some(sac.policy());
        Ok(true)
    }

    fn begin_episode(&mut self, episode_seed: u64, _reset_seed: u64) -> Result<()> {
        let icem = self.p.planner;
        self.icem = Some(planner(icem, self.da, self.ds, self.mode, episode_seed)?);
        self.noise = SplitMix64::new(episode_seed);
        self.explore = vec![vec![0.0f32; self.max_steps]; self.da];
        for row in &mut self.explore {
            pacoh_core::control::noise::colored_noise(2.0, &mut self.noise, row);
        }
        Ok(())
    }

    fn act(&mut self, obs: &[f32], _plant: &dyn Plant, t: usize, act: &mut [f32]) -> Result<()> {
        let policy = self.learner.as_ref().and_then(|l| l.policy.as_ref());
        match (&self.post, policy, self.icem.as_mut()) {
            (Some(_), Some(pol), _) => act.copy_from_slice(&pol.act(obs)),
            (Some(pm), None, Some(icem)) => {
                let seed = self.noise.next_u64();
                let mut obj =
                    PosteriorObjective::new(pm, obs, self.da, self.reward, self.mode, seed);
                icem.plan(&mut obj, act)?;
            }
            // The colored-noise exploration of data collection.
            _ => {
                let scale = self.p.exploration_scale;
                for (d, v) in act.iter_mut().enumerate() {
                    *v = (scale * self.explore[d][t]).clamp(-1.0, 1.0);
                }
            }
        }
        Ok(())
    }

    fn export(&self) -> Result<Option<Vec<u8>>> {
        let policy = self.learner.as_ref().and_then(|l| l.policy.as_ref());
        Ok(match (&self.post, policy) {
            (Some(pm), Some(pol)) => {
                let (shape, params) = pol.deploy_network();
                Some(image_with_actor(
                    pm,
                    Some(ActorExport {
                        shape: &shape,
                        params: &params,
                        low: &pol.low,
                        high: &pol.high,
                    }),
                )?)
            }
            (Some(pm), None) => Some(posterior_image(pm)?),
            (None, _) => None,
        })
    }

    fn car_beta(&self) -> f32 {
        match self.mode {
            Exploration::Optimistic { beta } => beta,
            Exploration::Greedy | Exploration::Sampled { .. } => 0.0,
        }
    }

    fn refit(&mut self, history: &History) -> bool {
        let transitions = history.transitions();
        let data = dataset_of(self.task, transitions, self.ds, self.da);
        let adapt = self.p.adapt;
        self.post = Some(match self.priors {
            Some(p) => p.adapt(&data.tasks[0], adapt, &mut self.rng, |_, _| {}),
            None => {
                Posterior::fit_fixed_prior(&self.shape, &data, 0, adapt, &mut self.rng, |_, _| {})
            }
        });
        if self.learner.is_some() {
            self.real_starts = transitions.iter().map(|t| t.obs.clone()).collect();
        }
        true
    }
}

//! GrBAL, "Learning to Adapt in Dynamic, Real-World Environments through Meta-Reinforcement Learning"
//! (Nagabandi, Clavera, Liu, Fearing, Abbeel, Levine, Finn, ICLR 2019), as the PACOH-RL paper compares with
//! it: one network meta-learned with MAML on the meta-training tasks; before every control step one
//! gradient step on the last M transitions of the current episode adapts it (none at the episode's first
//! step, fewer than M until M steps have passed), and iCEM plans on the adapted network's mean.
//!
//! Where the PACOH-RL re-implementation keeps its window of M transitions across episodes, the window here
//! starts empty with every episode, as the car's log ring does. After an episode, `grbal.refit_iterations`
//! more meta-steps on the task's own transitions (off with 0) refine the initial network, as that
//! re-implementation's evaluation does.

use anyhow::{Context, Result};
use firmware_sim::oracle::planner;
use firmware_sim::plant::Plant;
use pacoh_core::control::icem::Icem;
use pacoh_core::control::planning::Exploration;
use pacoh_core::control::reward::Task as RewardTask;
use pacoh_core::control::rng::SplitMix64;
use pacoh_learn::bayes::objective::PosteriorObjective;
use pacoh_learn::grbal::train::{MetaTrainer, Segments};
use pacoh_learn::grbal::{Adaptation, GrbalModel};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{Agent, AgentCtx, AgentParams, AgentSpec, MetaModel};
use crate::progress::Progress;
use crate::transition::{Transition, dataset_of};

/// The `grbal` agent.
pub struct Grbal;

impl AgentSpec for Grbal {
    fn name(&self) -> &'static str {
        "grbal"
    }
    fn about(&self) -> &'static str {
        "GrBAL: a MAML-meta-learned network, adapted by one gradient step on the last M transitions before every step; iCEM on its mean"
    }
    fn meta_model(&self) -> MetaModel {
        MetaModel::Grbal
    }
    fn exploration(&self, _: &AgentParams<'_>) -> Option<Exploration> {
        Some(Exploration::Greedy)
    }
    fn build<'a>(&self, ctx: AgentCtx<'a, '_>) -> Result<Box<dyn Agent + 'a>> {
        let model = ctx
            .grbal
            .context("the grbal agent needs its meta-learned network")?
            .clone();
        let plant = ctx.plant;
        Ok(Box::new(GrbalAgent {
            p: ctx.params,
            task: ctx.task,
            ds: plant.obs_dim(),
            da: plant.action_dim(),
            reward: plant.reward_task(),
            model,
            work: Adaptation::default(),
            inputs: Vec::new(),
            deltas: Vec::new(),
            last: None,
            icem: None,
            noise: SplitMix64::new(0),
            rng: ChaCha8Rng::seed_from_u64(ctx.seeds.agent(ctx.task_index)),
        }))
    }
}

/// GrBAL on one test task.
struct GrbalAgent<'a> {
    p: AgentParams<'a>,
    task: &'a str,
    ds: usize,
    da: usize,
    reward: RewardTask,
    /// The meta-learned initial network (refined after episodes when `refit_iterations > 0`).
    model: GrbalModel,
    work: Adaptation,
    /// The current episode's transitions: inputs (state, action) and state changes, row by row.
    inputs: Vec<f32>,
    deltas: Vec<f32>,
    /// The previous step's observation and action (the next observation closes a transition).
    last: Option<(Vec<f32>, Vec<f32>)>,
    icem: Option<Icem<Vec<f32>>>,
    noise: SplitMix64,
    rng: ChaCha8Rng,
}

impl Agent for GrbalAgent<'_> {
    fn prepare(&mut self, _: usize, _: &Progress) -> Result<bool> {
        Ok(false)
    }

    fn begin_episode(&mut self, episode_seed: u64, _reset_seed: u64) -> Result<()> {
        let mode = Exploration::Greedy;
        self.icem = Some(planner(
            self.p.planner,
            self.da,
            self.ds,
            mode,
            episode_seed,
        )?);
        self.noise = SplitMix64::new(episode_seed);
        self.inputs.clear();
        self.deltas.clear();
        self.last = None;
        Ok(())
    }

    fn act(&mut self, obs: &[f32], _plant: &dyn Plant, _t: usize, act: &mut [f32]) -> Result<()> {
        if let Some((o, a)) = self.last.take() {
            self.inputs.extend(o.iter().chain(&a));
            self.deltas.extend(obs.iter().zip(&o).map(|(n, p)| n - p));
        }
        let m = self.model.window.min(self.deltas.len() / self.ds);
        let (ni, no) = (self.inputs.len(), self.deltas.len());
        self.model.adapt(
            &self.inputs[ni - m * (self.ds + self.da)..],
            &self.deltas[no - m * self.ds..],
            &mut self.work,
        );
        let post = self.model.posterior(&self.work.params);
        let icem = self.icem.as_mut().context("an episode has not begun")?;
        let seed = self.noise.next_u64();
        let mut obj =
            PosteriorObjective::new(&post, obs, self.da, self.reward, Exploration::Greedy, seed);
        icem.plan(&mut obj, act)?;
        self.last = Some((obs.to_vec(), act.to_vec()));
        Ok(())
    }

    /// The meta-learned θ with α and M: the car adapts it itself before every step.
    fn export(&self) -> Result<Option<Vec<u8>>> {
        pacoh_learn::formats::export::grbal_image(&self.model).map(Some)
    }

    fn car_beta(&self) -> f32 {
        0.0
    }

    fn refit(&mut self, transitions: &[Transition]) -> bool {
        let cfg = self.p.grbal;
        if cfg.refit_iterations == 0 {
            return false;
        }
        let mut data = dataset_of(self.task, transitions, self.ds, self.da);
        // episode numbers from the breaks in the chain of observations, so that no segment spans two
        let mut episode = 0u32;
        let episodes = transitions
            .iter()
            .enumerate()
            .map(|(i, t)| {
                if i > 0 && transitions[i - 1].next_obs != t.obs {
                    episode += 1;
                }
                episode
            })
            .collect();
        data.tasks[0].episodes = Some(episodes);
        // too short a history for one segment: nothing to refine yet
        let Ok(segs) = Segments::new(&data, &self.model.norm, cfg.segment_len()) else {
            return false;
        };
        let mut trainer =
            MetaTrainer::from_params(&self.model.shape, cfg, self.model.params.clone());
        for _ in 0..cfg.refit_iterations {
            trainer.step(&segs, &mut self.rng);
        }
        self.model.params = trainer.params;
        true
    }
}

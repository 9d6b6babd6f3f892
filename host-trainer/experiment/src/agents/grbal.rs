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
use crate::transition::History;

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
        Ok(Box::new(GrbalAgent::new(ctx)?))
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
    /// The adapted network as the planner's one-particle posterior, θ' written into it in place every step.
    post: pacoh_learn::bayes::bnn::Posterior,
    /// The current episode's transitions: inputs (state, action) and state changes, row by row.
    inputs: Vec<f32>,
    deltas: Vec<f32>,
    /// The previous step's observation and action (the next observation closes a transition).
    last: Option<(Vec<f32>, Vec<f32>)>,
    icem: Option<Icem<Vec<f32>>>,
    noise: SplitMix64,
    rng: ChaCha8Rng,
}

impl<'a> GrbalAgent<'a> {
    /// GrBAL on the test task of `ctx`, from the seed's meta-learned network.
    fn new(ctx: AgentCtx<'a, '_>) -> Result<Self> {
        let model = ctx
            .grbal
            .context("the grbal agent needs its meta-learned network")?
            .clone();
        let plant = ctx.plant;
        let post = model.posterior(&model.params);
        Ok(Self {
            p: ctx.params,
            task: ctx.task,
            ds: plant.obs_dim(),
            da: plant.action_dim(),
            reward: plant.reward_task(),
            model,
            work: Adaptation::default(),
            post,
            inputs: Vec::new(),
            deltas: Vec::new(),
            last: None,
            icem: None,
            noise: SplitMix64::new(0),
            rng: ChaCha8Rng::seed_from_u64(ctx.seeds.agent(ctx.task_index)),
        })
    }

    /// The adaptation window now: see [`last_window`].
    #[cfg(test)]
    fn window(&self) -> (&[f32], &[f32]) {
        last_window(&self.inputs, &self.deltas, self.model.window, self.ds)
    }
}

/// The last min(`m`, n) of the n transitions whose inputs (state and action) and state changes (`ds` per
/// transition) are `inputs` and `deltas`, row by row.
fn last_window<'v>(
    inputs: &'v [f32],
    deltas: &'v [f32],
    m: usize,
    ds: usize,
) -> (&'v [f32], &'v [f32]) {
    let n = deltas.len() / ds;
    let m = m.min(n);
    let di = inputs.len() / n.max(1);
    (
        &inputs[inputs.len() - m * di..],
        &deltas[deltas.len() - m * ds..],
    )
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
        let (inputs, deltas) = last_window(&self.inputs, &self.deltas, self.model.window, self.ds);
        let n = self.model.params.len();
        let adapted = &mut self.post.particles[0][..n];
        self.model.adapt(inputs, deltas, &mut self.work, adapted);
        let icem = self.icem.as_mut().context("an episode has not begun")?;
        let seed = self.noise.next_u64();
        let mut obj = PosteriorObjective::new(
            &self.post,
            obs,
            self.da,
            self.reward,
            Exploration::Greedy,
            seed,
        );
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

    fn refit(&mut self, history: &History) -> bool {
        let cfg = self.p.grbal;
        if cfg.refit_iterations == 0 {
            return false;
        }
        // with its episode numbers, so that no segment spans two episodes
        let data = history.dataset(self.task, self.ds, self.da);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ExperimentConfig;
    use crate::seeds::Seeds;

    #[test]
    fn every_step_adapts_on_the_last_m_transitions_of_its_own_episode() {
        let cfg = ExperimentConfig::default();
        let mut plant = firmware_sim::plant::by_name("pendulum", None).unwrap();
        let (ds, da) = (plant.obs_dim(), plant.action_dim());
        let shape = cfg.model.shape(ds + da, ds);
        let mut params = vec![0.0; shape.n_params()];
        shape.glorot_init(&mut ChaCha8Rng::seed_from_u64(1), &mut params);
        let norm = pacoh_core::NormStats::from_slices(
            &vec![0.0; ds + da],
            &vec![1.0; ds + da],
            &vec![0.0; ds],
            &vec![1.0; ds],
        )
        .unwrap();
        let model = GrbalModel {
            shape,
            norm,
            params,
            inner_lr: 0.01,
            window: 3,
        };
        let mut cfg = cfg;
        cfg.planner.population = 8;
        cfg.planner.horizon = 2;
        cfg.planner.iterations = 1;
        cfg.planner.elites = 2;
        let mut agent = GrbalAgent::new(AgentCtx {
            params: cfg.agent_params(),
            seeds: Seeds::new(0),
            task_index: 0,
            task: "default",
            priors: None,
            grbal: Some(&model),
            gp: None,
            plant: plant.as_mut(),
        })
        .unwrap();
        let mut sizes = Vec::new();
        for episode in 0..2u64 {
            agent.begin_episode(episode, episode).unwrap();
            for t in 0..6 {
                let obs: Vec<f32> = (0..ds).map(|k| (t * 10 + k) as f32).collect();
                let mut act = vec![0.0; da];
                agent.act(&obs, plant.as_ref(), t, &mut act).unwrap();
                let (inputs, deltas) = agent.window();
                sizes.push(deltas.len() / ds);
                if let Some(first) = inputs.first() {
                    // the window's oldest transition starts at the observation of step t − m
                    let m = deltas.len() / ds;
                    assert_eq!(*first, ((t - m) * 10) as f32);
                }
                // θ' is θ only while the window is empty
                let adapted = &agent.post.particles[0][..model.params.len()];
                assert_eq!(adapted == &model.params[..], deltas.is_empty());
            }
        }
        assert_eq!(sizes, [0, 1, 2, 3, 3, 3, 0, 1, 2, 3, 3, 3]);
    }
}

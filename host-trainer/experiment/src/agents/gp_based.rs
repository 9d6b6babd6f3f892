//! The GP agents: a sparse GP of the dynamics meta-learned on the meta-training tasks' transitions
//! ([`MetaGp`]), with (ML-GP) or without (SGP-ML) a latent task variable, as in "Meta Reinforcement
//! Learning with Latent Variable Gaussian Processes" (Sæmundsson, Hofmann, Deisenroth, UAI 2018).
//!
//! On a test task the agent plans with iCEM on the GP's predictive mean and the plant's own reward, the
//! same planner and objective as every other agent of `pacoh experiment`. (The paper's controller
//! minimises an expected quadratic cost under moment-matched state distributions; the experiment's
//! rewards are not quadratic, so here the GP takes the place of the network and the planning stays the
//! experiment's: a comparison of the models.) ML-GP re-infers the test task's `q(h)` every
//! `gp.infer_every` steps on all of the task's transitions so far, and plans with `h` at its mean.
//! After every episode both refit the whole model (`gp.refit_steps` warm-started Adam steps) on the
//! meta-training data and the test task's, as the paper's model update does. Neither runs on the car.

use anyhow::{Context, Result};
use firmware_sim::oracle::planner;
use firmware_sim::plant::Plant;
use pacoh_core::control::icem::Icem;
use pacoh_core::control::planning::{DynamicsModel, Exploration, ModelObjective};
use pacoh_core::control::reward::Task as RewardTask;
use pacoh_learn::gp::moments::Predictor;
use pacoh_learn::gp::propagate::Scaling;
use pacoh_learn::gp::svgp::Svgp;
use pacoh_learn::gp::train::{GpTask, Moving, fit, infer_latent};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{Agent, AgentCtx, AgentParams, AgentSpec, MetaModel};
use crate::mlgp::Episode;
use crate::mlgp::meta::{GpAgentConfig, MetaGp, task_episodes};
use crate::progress::Progress;
use crate::transition::History;

/// A GP agent, described by its name and whether its GP has the latent task variable.
#[derive(Clone, Copy, Debug)]
pub struct GpBased {
    /// Name.
    pub name: &'static str,
    /// One line.
    pub about: &'static str,
    /// ML-GP (a latent task variable) or SGP-ML (none).
    pub latent: bool,
}

impl AgentSpec for GpBased {
    fn name(&self) -> &'static str {
        self.name
    }
    fn about(&self) -> &'static str {
        self.about
    }
    fn meta_model(&self) -> MetaModel {
        if self.latent {
            MetaModel::LatentGp
        } else {
            MetaModel::PooledGp
        }
    }
    fn exploration(&self, _: &AgentParams<'_>) -> Option<Exploration> {
        Some(Exploration::Greedy)
    }
    fn runs_on_the_car(&self) -> bool {
        false
    }
    fn build<'a>(&self, ctx: AgentCtx<'a, '_>) -> Result<Box<dyn Agent + 'a>> {
        Ok(Box::new(GpAgent::new(self, ctx)?))
    }
}

/// A GP agent on one test task.
struct GpAgent<'a> {
    p: AgentParams<'a>,
    cfg: &'a GpAgentConfig,
    latent: bool,
    meta: &'a MetaGp,
    /// The current model (the meta-learned one until the first refit).
    model: Svgp,
    predictor: Predictor,
    ds: usize,
    da: usize,
    reward: RewardTask,
    icem: Option<Icem<Vec<f32>>>,
    /// The test task's earlier episodes as the GP's data (unstandardised).
    past: Vec<Episode>,
    /// The current episode's inputs (observation and action) and changes, row by row.
    current: (Vec<f32>, Vec<f32>),
    /// The previous step's observation and action.
    last: Option<(Vec<f32>, Vec<f32>)>,
    rng: ChaCha8Rng,
}

impl<'a> GpAgent<'a> {
    /// `spec`'s agent on the test task of `ctx`, from the seed's meta-learned GP.
    fn new(spec: &GpBased, ctx: AgentCtx<'a, '_>) -> Result<Self> {
        let meta = ctx
            .gp
            .with_context(|| format!("the {} agent needs its meta-learned GP", spec.name))?;
        let plant = ctx.plant;
        Ok(Self {
            p: ctx.params,
            cfg: ctx.params.gp,
            latent: spec.latent,
            meta,
            predictor: Predictor::new(&meta.model.outputs)
                .context("the meta-learned GP cannot predict")?,
            model: meta.model.clone(),
            ds: plant.obs_dim(),
            da: plant.action_dim(),
            reward: plant.reward_task(),
            icem: None,
            past: Vec::new(),
            current: (Vec::new(), Vec::new()),
            last: None,
            rng: ChaCha8Rng::seed_from_u64(ctx.seeds.agent(ctx.task_index)),
        })
    }

    /// The test task's transitions so far: the earlier episodes and the current one.
    fn test_data(&self) -> Vec<Episode> {
        let (x, y) = &self.current;
        let mut all = self.past.clone();
        if !y.is_empty() {
            let t = pacoh_learn::data::Task {
                label: String::new(),
                x: x.clone(),
                y: y.clone(),
                episodes: None,
            };
            // the agent's own buffers: whole points by construction
            all.extend(task_episodes(&t, self.ds + self.da, self.ds).unwrap_or_default());
        }
        all
    }
}

/// The GP's predictive mean as the planner's dynamics model: observation and action (and `h`)
/// standardised in, the mean change out; no epistemic std (the planning is greedy).
struct GpMean<'g> {
    predictor: &'g Predictor,
    scaling: &'g Scaling,
    h: &'g [f64],
    x: Vec<f64>,
    out: Vec<f64>,
    scratch: Vec<f64>,
}

impl DynamicsModel for GpMean<'_> {
    fn predict(&mut self, obs: &[f32], action: &[f32], mean: &mut [f32], std: &mut [f32]) {
        self.x.clear();
        self.x
            .extend(obs.iter().chain(action).map(|&v| f64::from(v)));
        self.x.extend_from_slice(self.h);
        let sc = self.scaling;
        for (i, v) in self.x.iter_mut().enumerate() {
            *v = (*v - sc.in_mean[i]) / sc.in_std[i];
        }
        self.out.resize(obs.len(), 0.0);
        self.predictor
            .point_into(&self.x, &mut self.scratch, &mut self.out, None);
        for (d, m) in mean.iter_mut().enumerate() {
            *m = obs[d] + (self.out[d] * sc.out_std[d] + sc.out_mean[d]) as f32;
        }
        std.iter_mut().for_each(|s| *s = 0.0);
    }
}

impl Agent for GpAgent<'_> {
    fn prepare(&mut self, _: usize, _: &Progress) -> Result<bool> {
        Ok(false)
    }

    fn begin_episode(&mut self, episode_seed: u64, _reset_seed: u64) -> Result<()> {
        self.icem = Some(planner(
            self.p.planner,
            self.da,
            self.ds,
            Exploration::Greedy,
            episode_seed,
        )?);
        self.current = (Vec::new(), Vec::new());
        self.last = None;
        Ok(())
    }

    fn act(&mut self, obs: &[f32], _plant: &dyn Plant, t: usize, act: &mut [f32]) -> Result<()> {
        if let Some((o, a)) = self.last.take() {
            self.current.0.extend(o.iter().chain(&a));
            self.current
                .1
                .extend(obs.iter().zip(&o).map(|(n, p)| n - p));
        }
        if self.latent && t > 0 && t.is_multiple_of(self.cfg.infer_every) {
            let task = GpTask {
                label: "test".into(),
                episodes: self.meta.scaled(&self.test_data()),
            };
            let cfg = pacoh_learn::gp::train::GpConfig {
                latent_dim: self.model.latent_dim,
                ..self.cfg.fit.clone()
            };
            let (slot, steps) = (self.meta.slot(), cfg.infer_steps);
            infer_latent(&mut self.model, slot, task, &cfg, steps, &mut self.rng)
                .context("inferring the test task's latent")?;
        }
        let h = if self.latent {
            &self.model.tasks[self.meta.slot()].mean[..]
        } else {
            &[]
        };
        let mut model = GpMean {
            predictor: &self.predictor,
            scaling: &self.meta.scaling,
            h,
            x: Vec::new(),
            out: Vec::new(),
            scratch: Vec::new(),
        };
        let icem = self.icem.as_mut().context("an episode has not begun")?;
        if let Some(mut obj) =
            ModelObjective::new(&mut model, obs, self.da, self.reward, Exploration::Greedy)
        {
            icem.plan(&mut obj, act)?;
        }
        self.last = Some((obs.to_vec(), act.to_vec()));
        Ok(())
    }

    fn export(&self) -> Result<Option<Vec<u8>>> {
        Ok(None)
    }

    fn car_beta(&self) -> f32 {
        0.0
    }

    fn refit(&mut self, history: &History) -> bool {
        let d = history.dataset("test", self.ds, self.da);
        let Ok(past) = task_episodes(&d.tasks[0], self.ds + self.da, self.ds) else {
            return false;
        };
        self.past = past;
        let tasks = self.meta.with_test(&self.past);
        let cfg = pacoh_learn::gp::train::GpConfig {
            latent_dim: self.model.latent_dim,
            ..self.cfg.fit.clone()
        };
        let before = self.model.clone();
        let refitted = fit(
            &mut self.model,
            &tasks,
            &cfg,
            Moving::All,
            self.cfg.refit_steps,
            &mut self.rng,
            |_, _| {},
        )
        .is_ok();
        match Predictor::new(&self.model.outputs) {
            Ok(p) if refitted => {
                self.predictor = p;
                true
            }
            // a failed refit keeps the model it had
            _ => {
                self.model = before;
                false
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ExperimentConfig;
    use crate::seeds::Seeds;
    use nalgebra::DVector;
    use pacoh_learn::data::{Dataset, Task};

    /// Random-action transitions of two pendulum tasks, 30 steps each, as a meta-training dataset.
    fn meta_data(plant: &mut dyn Plant) -> Dataset {
        let (ds, da) = (plant.obs_dim(), plant.action_dim());
        let tasks = (0..2u64)
            .map(|k| {
                plant.reset(k);
                let mut t = Task {
                    label: format!("t{k}"),
                    x: Vec::new(),
                    y: Vec::new(),
                    episodes: Some(vec![0; 30]),
                };
                for i in 0..30 {
                    let o = plant.observe();
                    let a = [((i as f64) * 0.7 + k as f64).sin()];
                    plant.step(&a);
                    let n = plant.observe();
                    t.x.extend(o.iter().chain(&a).map(|&v| v as f32));
                    t.y.extend(n.iter().zip(&o).map(|(n, o)| (n - o) as f32));
                }
                t
            })
            .collect();
        let names = |p: &str, k: usize| (0..k).map(|i| format!("{p}{i}")).collect::<Vec<_>>();
        Dataset {
            input_names: [names("s", ds), names("a", da)].concat(),
            output_names: names("s", ds),
            target: pacoh_core::Target::Delta,
            tasks,
        }
    }

    #[test]
    fn ml_gp_plans_on_the_gps_mean_and_infers_the_test_latent_every_few_steps() {
        let mut plant = firmware_sim::plant::by_name("pendulum", None).unwrap();
        let meta_cfg = pacoh_learn::gp::train::GpConfig {
            inducing: 6,
            latent_dim: 1,
            steps: 20,
            infer_steps: 5,
            ..Default::default()
        };
        let meta = MetaGp::fit(&meta_data(plant.as_mut()), 1, &meta_cfg, 3, |_, _| {}).unwrap();
        let mut cfg = ExperimentConfig::default();
        cfg.gp.fit = meta_cfg;
        cfg.gp.infer_every = 3;
        cfg.planner.population = 8;
        cfg.planner.elites = 2;
        cfg.planner.horizon = 3;
        cfg.planner.iterations = 1;
        let spec = super::super::ml_gp::ML_GP;
        let mut agent = GpAgent::new(
            &spec,
            AgentCtx {
                params: cfg.agent_params(),
                seeds: Seeds::new(0),
                task_index: 0,
                task: "default",
                priors: None,
                grbal: None,
                gp: Some(&meta),
                plant: plant.as_mut(),
            },
        )
        .unwrap();
        // the planner's model is the GP's mean in the data's units
        let slot = meta.slot();
        let (obs, act) = ([0.3f32, -0.9, 0.4], [0.5f32]);
        let h = meta.model.tasks[slot].mean.clone();
        let mut m = GpMean {
            predictor: &agent.predictor,
            scaling: &meta.scaling,
            h: &h,
            x: Vec::new(),
            out: Vec::new(),
            scratch: Vec::new(),
        };
        let (mut mean, mut std) = ([0.0f32; 3], [1.0f32; 3]);
        m.predict(&obs, &act, &mut mean, &mut std);
        let sc = &meta.scaling;
        let x = DVector::from_fn(5, |i, _| {
            let raw = [0.3, -0.9, 0.4, 0.5, h[0]][i];
            (f64::from(raw as f32) - sc.in_mean[i]) / sc.in_std[i]
        });
        let (fm, _) = Predictor::new(&meta.model.outputs).unwrap().point(&x);
        for d in 0..3 {
            let want = obs[d] + (fm[d] * sc.out_std[d] + sc.out_mean[d]) as f32;
            assert!((mean[d] - want).abs() < 1e-5, "{d}: {} vs {want}", mean[d]);
            assert_eq!(std[d], 0.0);
        }
        // q(h) of the test slot moves at steps 3 and 6, not before
        agent.begin_episode(1, 1).unwrap();
        plant.reset(1);
        let mut means = Vec::new();
        for t in 0..7 {
            let o: Vec<f32> = plant.observe().iter().map(|&v| v as f32).collect();
            let mut a = [0.0f32];
            agent.act(&o, plant.as_ref(), t, &mut a).unwrap();
            assert!((-1.0..=1.0).contains(&a[0]));
            plant.step(&[f64::from(a[0])]);
            means.push(agent.model.tasks[slot].mean[0]);
        }
        assert!(means[..3].iter().all(|&v| v == h[0]), "{means:?}");
        assert_ne!(means[3], means[2], "{means:?}");
        assert_eq!(means[4], means[3]);
        assert_ne!(means[6], means[5], "{means:?}");
        // the training tasks' latents never move during an episode
        assert_eq!(agent.model.tasks[..slot], meta.model.tasks[..slot]);
    }
}

//! The experiment's configuration: `pacoh experiment`'s flags, the TOML file they override (sections
//! `[experiment]`, `[planner]`, `[model]`, `[meta_train]`, `[adapt]`, `[sac]`, `[grbal]`, `[gp]`), and every check that runs
//! before anything is computed.

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;
use firmware_sim::plant;
use pacoh_core::control::icem::IcemConfig;
use pacoh_core::control::planning::Exploration;
use pacoh_learn::bayes::bnn::PosteriorConfig;
use pacoh_learn::bayes::pacoh::MetaConfig;
use pacoh_learn::config::{Config, ModelConfig};
use pacoh_learn::grbal::train::GrbalConfig;
use pacoh_learn::policy::sac::SacConfig;
use serde::{Deserialize, Serialize};

use crate::agents::{AgentKind, AgentParams, MetaModel};
use crate::mlgp::meta::GpAgentConfig;
use crate::seeds::{MAX_EPISODES, MAX_SEEDS, MAX_TASKS};

/// `pacoh experiment`: a `--config` file and flags that override it.
#[derive(Debug, Args)]
pub struct ExperimentArgs {
    /// TOML configuration (sections `[experiment]`, `[planner]`, `[model]`, `[meta_train]`, `[adapt]`,
    /// `[sac]`, `[grbal]`, `[gp]`; absent keys keep their defaults; `DIR/config.toml` of an earlier run is such a file).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Environment: car, pendulum, sparse-pendulum, cartpole, sparse-cartpole, cartpole-mlgp, double-pendulum;
    /// in a build with the feature `mujoco` also half-cheetah, pusher, sparse-pusher, cheetah-dir, ant-dir.
    #[arg(long)]
    pub env: Option<String>,
    /// Agents, comma-separated.
    #[arg(long, value_delimiter = ',')]
    pub agents: Option<Vec<AgentKind>>,
    /// Seeds 0..N (task draws, data, models, planners).
    #[arg(long)]
    pub seeds: Option<u64>,
    /// Meta-training tasks.
    #[arg(long)]
    pub train_tasks: Option<usize>,
    /// Exploration episodes collected per meta-training task.
    #[arg(long)]
    pub meta_episodes: Option<u32>,
    /// Instead of --meta-episodes: transitions logged per meta-training task (7200 = 4 minutes at 30 Hz).
    #[arg(long)]
    pub meta_transitions: Option<u32>,
    /// Named meta-training tasks instead of --train-tasks random ones (e.g. car settings).
    #[arg(long = "train-task-names", value_delimiter = ',')]
    pub train_task_names: Option<Vec<String>>,
    /// Test tasks drawn at random from the task distribution.
    #[arg(long, conflicts_with = "test_task_names")]
    pub test_tasks: Option<usize>,
    /// Named test tasks instead (e.g. `slick-slick-200g-fast,grippy-slick-400g-fast`).
    #[arg(long = "test-task-names", value_delimiter = ',')]
    pub test_task_names: Option<Vec<String>>,
    /// Draw the random test tasks from this seed, the same tasks for every experiment seed (default: other
    /// tasks for each seed).
    #[arg(long, conflicts_with = "test_task_names")]
    pub test_seed: Option<u64>,
    /// Episodes per test task.
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Meta-training steps (PACOH-NN).
    #[arg(long)]
    pub meta_iterations: Option<usize>,
    /// SVGD steps of each posterior re-fit.
    #[arg(long)]
    pub adapt_iterations: Option<usize>,
    /// GrBAL's meta-training steps (MAML).
    #[arg(long)]
    pub grbal_iterations: Option<usize>,
    /// Optimism β of PACOH-RL (default: the environment's, from the reference).
    #[arg(long)]
    pub beta: Option<f32>,
    /// Weight of the reward's action term in the test episodes (default: the environment's; e.g. 0 for the
    /// sparse pendulum as the reference's launcher runs it).
    #[arg(long)]
    pub action_cost: Option<f32>,
    /// Planning horizon.
    #[arg(long)]
    pub horizon: Option<usize>,
    /// iCEM population.
    #[arg(long)]
    pub population: Option<usize>,
    /// iCEM iterations per step.
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Run every episode through the virtual MCU (car only): the posterior flashed as a model image over the
    /// serial protocol, planned by the car's own iCEM, the log pulled back.
    #[arg(long)]
    pub via_firmware: bool,
    /// Run every episode on the Cortex-M4F firmware in QEMU (car only, 2×32 ReLU networks): the posterior
    /// flashed over its UART, each control step one exchange with the firmware, which plans with its own
    /// compiled-in iCEM (`presets::DEVICE_PLAN`, population 8, horizon 8, one iteration).
    #[arg(long)]
    pub via_qemu: bool,
    /// Who plans in process: host (the trainer's batched planner) or device (the car's planner on the model
    /// image, as --via-firmware does).
    #[arg(long, value_enum)]
    pub planner: Option<PlannerPlace>,
    /// With --planner device, --via-firmware or --via-qemu: the car plans on the 16-bit integer copy of
    /// each exported image (format version 4, its ranges calibrated on the task's transitions so far), and
    /// after every episode one line says how the integer ensemble predicted that episode's transitions
    /// against the f32 one.
    #[arg(long)]
    pub integer: bool,
    /// Output folder: episodes.csv (every episode; a rerun with the same folder resumes after the last
    /// complete agent × task), summary.csv, returns.svg, config.toml, the priors of every seed.
    #[arg(long)]
    pub out: PathBuf,
    /// Take over the episodes of an earlier experiment folder whose configuration is this one's except for
    /// its agents (e.g. one more agent beside a finished comparison): the rows of the agents both list are
    /// copied, only the others run. OUT must hold no episodes yet (an interrupted extension resumes
    /// without --extend). Which build made the rows taken over is not checked: say so with the results.
    #[arg(long, value_name = "DIR", conflicts_with = "report")]
    pub extend: Option<PathBuf>,
    /// Run nothing: write summary.csv and returns.svg from the episodes in OUT so far (a partial or
    /// interrupted run; the same options as the run).
    #[arg(long)]
    pub report: bool,
}

/// At most this many meta-training tasks.
pub const MAX_TRAIN_TASKS: usize = 10_000;
/// At most this many exploration episodes per meta-training task.
pub const MAX_META_EPISODES: usize = 10_000;
/// At most this many logged transitions per meta-training task (about 93 hours at 30 Hz).
pub const MAX_META_TRANSITIONS: usize = 10_000_000;

/// Who plans the episodes that run in process.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum PlannerPlace {
    /// The trainer's batched planner on the posterior (any environment and network).
    Host,
    /// The car's own planner on the exported model image (the car and the firmware's presets only).
    Device,
}

/// The `[experiment]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExperimentSection {
    /// Environment.
    pub env: String,
    /// Agents.
    pub agents: Vec<AgentKind>,
    /// Seeds 0..N.
    pub seeds: u64,
    /// Meta-training tasks.
    pub train_tasks: usize,
    /// Exploration episodes per meta-training task.
    pub meta_episodes: u32,
    /// Instead of `meta_episodes`: transitions logged per meta-training task (episodes until reached).
    pub meta_transitions: Option<u32>,
    /// Named meta-training tasks (when not empty, instead of `train_tasks` random ones).
    pub train_task_names: Vec<String>,
    /// Random test tasks (ignored when `test_task_names` is not empty).
    pub test_tasks: usize,
    /// Named test tasks.
    pub test_task_names: Vec<String>,
    /// Seed of the random test tasks, shared by every experiment seed (absent: `2000 + seed` per seed).
    pub test_seed: Option<u64>,
    /// Episodes per test task.
    pub episodes: usize,
    /// PACOH-RL's β (absent: the environment's reference value).
    pub beta: Option<f32>,
    /// H-UCRL's β (the reference runs it with its parser default, 1).
    pub hucrl_beta: f32,
    /// Weight of the reward's action term in the test episodes, for the plant and every planner (absent: the
    /// environment's default, `pacoh_core::control::reward`). Host planning only.
    pub action_cost: Option<f32>,
    /// Std of the colored-noise exploration that collects the meta-training data.
    pub exploration_scale: f32,
    /// Who plans: `"host"` (the trainer's batched posterior objective, any environment and network) or
    /// `"device"` (the car's own planner, `pacoh_core::device::presets::CarPlanner`, on the exported model image:
    /// car only, the firmware presets).
    pub planner: PlannerPlace,
    /// Run every episode through the virtual MCU: the posterior flashed as an image over the serial protocol,
    /// the episode planned by the car, the log pulled back over the protocol (implies `planner = "device"`;
    /// the results equal those of `planner = "device"` in process).
    pub via_firmware: bool,
    /// Run every episode on the Cortex-M4F firmware in QEMU (see `--via-qemu`; `[planner]` is then the
    /// firmware's `DEVICE_PLAN`, and the results equal those of `planner = "device"` with it).
    pub via_qemu: bool,
    /// The car plans on the 16-bit integer copy of each exported image (`pacoh_learn::formats::integer`,
    /// calibrated on the task's transitions so far): with `planner = "device"`, `via_firmware` or
    /// `via_qemu`; ReLU presets only. Not written when false, so that the configurations (and sweep
    /// manifests, whose hashes cover them) of runs from before it read and hash as they did.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub integer: bool,
}

impl Default for ExperimentSection {
    fn default() -> Self {
        Self {
            env: "car".into(),
            agents: vec![AgentKind::PacohRl, AgentKind::Hucrl, AgentKind::Oracle],
            seeds: 3,
            train_tasks: 8,
            meta_episodes: 4,
            meta_transitions: None,
            train_task_names: Vec::new(),
            test_tasks: 2,
            test_task_names: Vec::new(),
            test_seed: None,
            episodes: 10,
            beta: None,
            hucrl_beta: 1.0,
            action_cost: None,
            exploration_scale: 0.5,
            planner: PlannerPlace::Host,
            via_firmware: false,
            via_qemu: false,
            integer: false,
        }
    }
}

/// The whole experiment configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExperimentConfig {
    /// What to run.
    pub experiment: ExperimentSection,
    /// The planner.
    pub planner: IcemConfig,
    /// Every particle's network.
    pub model: ModelConfig,
    /// PACOH-NN.
    pub meta_train: MetaConfig,
    /// Posterior re-fits.
    pub adapt: PosteriorConfig,
    /// SAC of the `-sac` agents (`gradient_steps` per episode).
    pub sac: SacConfig,
    /// GrBAL.
    pub grbal: GrbalConfig,
    /// The GP agents (ML-GP, SGP-ML): `[gp]` and `[gp.fit]`. Left out of the written TOML while it has
    /// its defaults, so that configurations and sweep manifests from before the GP agents keep their
    /// contents and hashes.
    #[serde(skip_serializing_if = "GpAgentConfig::is_default")]
    pub gp: GpAgentConfig,
}

impl Default for ExperimentConfig {
    /// Small networks and particle counts the car's firmware can run (2×32, K = 3 × L = 3), the reference's
    /// RL settings otherwise, short runs.
    fn default() -> Self {
        Self {
            experiment: ExperimentSection::default(),
            planner: IcemConfig::default(),
            model: ModelConfig {
                hidden: vec![32, 32],
                activation: pacoh_learn::numerics::net::ActivationName::Relu,
            },
            meta_train: MetaConfig {
                priors: 3,
                samples_per_prior: 3,
                batch_size: 32,
                iterations: 3000,
                ..MetaConfig::default()
            },
            adapt: PosteriorConfig {
                iterations: 1000,
                batch_size: 32,
                particles_per_prior: 3,
                particles: 9,
                ..PosteriorConfig::default()
            },
            sac: pacoh_learn::policy::sac::SacConfig::default(),
            grbal: GrbalConfig::default(),
            gp: GpAgentConfig::default(),
        }
    }
}

/// PACOH-RL's β per environment in the reference (§0.1).
pub fn default_beta(env: &str) -> f32 {
    match env {
        "car" => 0.25,
        "sparse-cartpole" => 1.5,
        _ => 0.5,
    }
}

impl ExperimentConfig {
    /// Reads `path` (or the defaults), applies the flags, checks everything.
    pub fn resolve(a: &ExperimentArgs) -> Result<Self> {
        let mut c: ExperimentConfig = match &a.config {
            None => Self::default(),
            Some(p) => pacoh_learn::util::toml::load(p)?,
        };
        // The firmware in QEMU plans with its compiled-in planner: the experiment (and its oracle) use it too.
        if a.via_qemu || c.experiment.via_qemu {
            c.planner = pacoh_core::device::presets::DEVICE_PLAN;
        }
        let e = &mut c.experiment;
        if let Some(v) = &a.env {
            e.env = v.clone();
        }
        if let Some(v) = &a.agents {
            e.agents = v.clone();
        }
        macro_rules! set {
            ($($flag:ident => $field:expr),*) => { $( if let Some(v) = a.$flag { $field = v; } )* };
        }
        set!(seeds => e.seeds, train_tasks => e.train_tasks, meta_episodes => e.meta_episodes,
             episodes => e.episodes, horizon => c.planner.horizon, population => c.planner.population,
             iterations => c.planner.iterations, meta_iterations => c.meta_train.iterations,
             adapt_iterations => c.adapt.iterations, grbal_iterations => c.grbal.iterations);
        let e = &mut c.experiment;
        if let Some(v) = a.test_tasks {
            e.test_tasks = v;
            e.test_task_names.clear();
        }
        if a.test_seed.is_some() {
            e.test_seed = a.test_seed;
        }
        if let Some(v) = &a.test_task_names {
            e.test_task_names = v.clone();
        }
        if let Some(v) = &a.train_task_names {
            e.train_task_names = v.clone();
        }
        if a.meta_transitions.is_some() {
            e.meta_transitions = a.meta_transitions;
        }
        if a.beta.is_some() {
            e.beta = a.beta;
        }
        if a.action_cost.is_some() {
            e.action_cost = a.action_cost;
        }
        if a.via_firmware {
            e.via_firmware = true;
        }
        if a.via_qemu {
            e.via_qemu = true;
        }
        if let Some(p) = a.planner {
            e.planner = p;
        }
        if a.integer {
            e.integer = true;
        }
        c.completed()
    }

    /// The configuration as it runs: PACOH-RL's β set to the environment's when absent, every value checked
    /// (the last step of [`ExperimentConfig::resolve`], and of every cell of a sweep).
    pub fn completed(mut self) -> Result<Self> {
        let e = &mut self.experiment;
        e.beta = Some(e.beta.unwrap_or_else(|| default_beta(&e.env)));
        self.check()?;
        Ok(self)
    }

    /// Checks every value.
    pub fn check(&self) -> Result<()> {
        let e = &self.experiment;
        if e.agents.is_empty() {
            bail!("experiment.agents is empty");
        }
        self.check_car()?;
        self.check_tasks()?;
        self.check_numbers()?;
        Config {
            seed: 0,
            model: self.model.clone(),
            meta_train: self.meta_train.clone(),
            adapt: self.adapt.clone(),
            sac: self.sac.clone(),
            grbal: self.grbal.clone(),
        }
        .check()
    }

    /// What the car can run, when the episodes run on it.
    fn check_car(&self) -> Result<()> {
        let e = &self.experiment;
        if e.integer
            && (!(e.planner == PlannerPlace::Device || e.via_firmware || e.via_qemu)
                || self.model.activation != pacoh_learn::numerics::net::ActivationName::Relu)
        {
            bail!(
                "experiment.integer runs the integer copy of the car's image on the car's planner: it needs planner = \"device\" (or via_firmware, via_qemu) and ReLU networks"
            );
        }
        if e.integer && e.via_firmware && self.model.hidden != [32, 32] {
            bail!(
                "experiment.integer through the firmware: a 2×64 image with its integer copy (292 KB) does not fit the car's model slot; use model.hidden [32, 32] or planner = \"device\" in process"
            );
        }
        if e.via_qemu && self.planner != pacoh_core::device::presets::DEVICE_PLAN {
            bail!(
                "the firmware in QEMU plans with its compiled-in planner (population 8, horizon 8, 1 iteration, 4 elites): leave --horizon, --population and --iterations out with --via-qemu"
            );
        }
        if e.via_qemu
            && (e.via_firmware
                || self.model.hidden != [32, 32]
                || self.model.activation != pacoh_learn::numerics::net::ActivationName::Relu)
        {
            bail!(
                "the firmware in QEMU is the serial-link build: model.hidden [32, 32], ReLU, and not with via_firmware"
            );
        }
        if self.on_car() {
            let hidden_ok = self.model.hidden == [32, 32] || self.model.hidden == [64, 64];
            let particles = self.meta_train.priors * self.adapt.particles_per_prior;
            if e.env != "car" || !hidden_ok || particles != 9 || self.adapt.particles != 9 {
                bail!(
                    "the car's planner runs the firmware's ensembles: env car, model.hidden [32, 32] or [64, 64], \
                     9 particles (meta_train.priors × adapt.particles_per_prior and adapt.particles)"
                );
            }
        }
        if self.on_car() && self.needs(MetaModel::Grbal) {
            // the car adapts on its own log ring: the QEMU build's memory for it, or the virtual MCU's
            let ring = if e.via_qemu {
                pacoh_core::device::presets::SERIAL_LINK_GRBAL_WINDOW
            } else {
                firmware_sim::vmcu::LOG_CAPACITY
            };
            if self.grbal.past > ring {
                bail!(
                    "grbal.past = {} is larger than what the car adapts on ({ring} transitions of its log): it adapts on the last grbal.past transitions it logged",
                    self.grbal.past
                );
            }
        }
        let sac = e.agents.iter().any(|g| g.trains_policy());
        if sac && self.on_car() {
            let car_actor = self.sac.actor_hidden == [32, 32] || self.sac.actor_hidden == [64, 64];
            if !car_actor {
                bail!("the car runs 2×32 or 2×64 actors: sac.actor_hidden [32, 32] or [64, 64]");
            }
            if matches!(
                self.sac.mode,
                pacoh_learn::policy::sac::SacMode::Optimistic { .. }
            ) {
                bail!(
                    "the car runs the actor's true actions only; the SAC agents here are greedy (sac.mode greedy-sample or greedy-mean)"
                );
            }
        }
        if self.on_car() && e.action_cost.is_some() {
            bail!(
                "the car's planner scores with the default control cost: experiment.action_cost needs planner = \"host\" without via_firmware or via_qemu"
            );
        }
        if let Some(g) = e
            .agents
            .iter()
            .filter(|g| self.on_car() && g.runs_on_the_car())
            .find(|g| {
                matches!(
                    g.exploration(&self.agent_params()),
                    Some(Exploration::Sampled { .. })
                )
            })
        {
            bail!(
                "{} samples next states, which the car's planner does not do: use planner = \"host\" without via_firmware or via_qemu",
                g.name()
            );
        }
        Ok(())
    }

    /// The environment, the tasks and the counts (within the bounds that keep seeds distinct).
    fn check_tasks(&self) -> Result<()> {
        let e = &self.experiment;
        if e.test_seed.is_some() && !e.test_task_names.is_empty() {
            bail!(
                "experiment.test_seed draws random test tasks: it cannot go with test_task_names"
            );
        }
        if e.test_seed.is_some_and(|s| i64::try_from(s).is_err()) {
            bail!("experiment.test_seed must be below 2^63");
        }
        plant::by_name(&e.env, None)?;
        for t in e.test_task_names.iter().chain(&e.train_task_names) {
            plant::by_name(&e.env, Some(t))?;
        }
        if let Some(t) = e
            .test_task_names
            .iter()
            .find(|t| e.train_task_names.contains(t))
        {
            bail!(
                "task {t} is both a meta-training and a test task: test data never enters meta-training"
            );
        }
        if e.seeds == 0 || e.episodes == 0 || (e.test_tasks == 0 && e.test_task_names.is_empty()) {
            bail!("experiment.seeds, episodes and test tasks must be at least 1");
        }
        if e.train_tasks.max(e.train_task_names.len()) > MAX_TRAIN_TASKS
            || e.meta_episodes as usize > MAX_META_EPISODES
            || e.meta_transitions
                .is_some_and(|n| n as usize > MAX_META_TRANSITIONS)
        {
            bail!(
                "at most {MAX_TRAIN_TASKS} meta-training tasks, {MAX_META_EPISODES} meta_episodes and \
                 {MAX_META_TRANSITIONS} meta_transitions per task"
            );
        }
        // Episode seeds must stay distinct (`seeds`).
        if e.episodes > MAX_EPISODES || e.test_tasks.max(e.test_task_names.len()) > MAX_TASKS {
            bail!("at most {MAX_EPISODES} episodes and {MAX_TASKS} test tasks per seed");
        }
        if e.seeds > MAX_SEEDS {
            bail!(
                "experiment.seeds must be at most {MAX_SEEDS}, got {}",
                e.seeds
            );
        }
        if self.needs(MetaModel::Grbal) {
            let probe = plant::by_name(&e.env, None)?;
            let longest = e
                .meta_transitions
                .map_or(probe.max_steps(), |n| (n as usize).min(probe.max_steps()));
            let len = self.grbal.segment_len();
            if len > longest {
                bail!(
                    "a GrBAL segment of {len} transitions (grbal.past + grbal.future) is longer than the meta-training episodes of {} ({longest} steps)",
                    e.env
                );
            }
        }
        let meta = self.meta_learning();
        if meta
            && ((e.train_tasks == 0 && e.train_task_names.is_empty())
                || (e.meta_episodes == 0 && e.meta_transitions.is_none())
                || e.meta_transitions == Some(0))
        {
            bail!(
                "the meta-learning agents need training tasks and meta_episodes ≥ 1 (or meta_transitions ≥ 1)"
            );
        }
        Ok(())
    }

    /// The numbers, and whether the planner can be built for this environment.
    fn check_numbers(&self) -> Result<()> {
        let e = &self.experiment;
        for (v, what) in [
            (e.beta.unwrap_or(0.0), "experiment.beta"),
            (e.hucrl_beta, "experiment.hucrl_beta"),
            (e.exploration_scale, "experiment.exploration_scale"),
            (e.action_cost.unwrap_or(0.0), "experiment.action_cost"),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                bail!("{what} must be a finite number ≥ 0, got {v}");
            }
        }
        let probe = plant::by_name(&e.env, None)?;
        // The widest planner an agent of this run builds (optimistic ones plan the hallucinated controls too),
        // and the networks of the model-based ones (the model format's width limit).
        let params = self.agent_params();
        let (ds, da) = (probe.obs_dim(), probe.action_dim());
        let max = pacoh_core::model::arch::MAX_DIM;
        if let Some(a) = e.agents.iter().find(|a| {
            a.exploration(&params).is_some()
                && a.meta_model() != MetaModel::LatentGp
                && a.meta_model() != MetaModel::PooledGp
        }) && ds + da > max
        {
            bail!(
                "{a} learns a network of {ds} + {da} inputs on {}; the model format holds at most {max} (run its \
                 oracle, or a plant with fewer components)",
                e.env
            );
        }
        let dim = e
            .agents
            .iter()
            .filter_map(|a| a.exploration(&params))
            .map(|x| x.plan_dim(probe.action_dim(), probe.obs_dim()))
            .max()
            .unwrap_or(probe.action_dim());
        pacoh_core::control::icem::Icem::allocated(
            self.planner,
            &vec![-1.0; dim],
            &vec![1.0; dim],
            0,
        )
        .map_err(|err| anyhow::anyhow!("planner: {err}"))?;
        if self.needs(MetaModel::LatentGp) || self.needs(MetaModel::PooledGp) {
            self.gp
                .fit
                .check()
                .map_err(|err| anyhow::anyhow!("gp.fit.{err}"))?;
            if self.gp.infer_every == 0 {
                bail!("gp.infer_every must be at least 1");
            }
            if self.needs(MetaModel::LatentGp) && self.gp.fit.latent_dim == 0 {
                bail!("gp.fit.latent_dim must be at least 1 for ml-gp (with 0 it is sgp-ml)");
            }
        }
        Ok(())
    }

    /// Whether the episodes run on the car (its planner in process, or the virtual MCU).
    pub fn on_car(&self) -> bool {
        let e = &self.experiment;
        e.via_firmware || e.via_qemu || e.planner == PlannerPlace::Device
    }

    /// What the agents read of this configuration.
    pub fn agent_params(&self) -> AgentParams<'_> {
        let e = &self.experiment;
        AgentParams {
            planner: self.planner,
            model: &self.model,
            adapt: &self.adapt,
            sac: &self.sac,
            grbal: &self.grbal,
            exploration_scale: e.exploration_scale,
            beta: e.beta.unwrap_or_else(|| default_beta(&e.env)),
            hucrl_beta: e.hucrl_beta,
            gp: &self.gp,
        }
    }

    /// Whether any agent meta-learns.
    pub fn meta_learning(&self) -> bool {
        self.experiment.agents.iter().any(|g| g.meta_learns())
    }

    /// Whether `other` is this configuration except for its agents and for the sections that only agents
    /// `other` does not run read (`[grbal]` without a GrBAL agent, `[meta_train]` without a PACOH-NN one,
    /// `[sac]` without a SAC one, `[gp]` without a GP one).
    pub fn same_but_agents(&self, other: &ExperimentConfig) -> bool {
        let mut probe = self.clone();
        probe.experiment.agents = other.experiment.agents.clone();
        if !other.needs(MetaModel::Grbal) {
            probe.grbal = other.grbal.clone();
        }
        if !other.needs(MetaModel::PacohPriors) {
            probe.meta_train = other.meta_train.clone();
        }
        if !other.experiment.agents.iter().any(|g| g.trains_policy()) {
            probe.sac = other.sac.clone();
        }
        if !other.needs(MetaModel::LatentGp) && !other.needs(MetaModel::PooledGp) {
            probe.gp = other.gp.clone();
        }
        &probe == other
    }

    /// Whether any agent needs the meta-learned model `m`.
    pub fn needs(&self, m: MetaModel) -> bool {
        self.experiment.agents.iter().any(|g| g.meta_model() == m)
    }

    /// As TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# cannot serialise: {e}\n"))
    }
}

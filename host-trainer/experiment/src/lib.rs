//! `pacoh experiment`: the closed loop of seed 1 (Alg. 1) on a simulated plant — collect meta-training data
//! on training tasks, meta-learn priors, then on each test task run episodes with iCEM planning on the model,
//! re-fitting the posterior on all of that task's data after every episode — for several agents:
//!
//! - `pacoh-rl`: meta-learned priors, optimistic planning (H-UCRL, `μ + β·η⊙σ`);
//! - `pacoh-rl-greedy`: meta-learned priors, planning on the mean;
//! - `hucrl`: BNN-SVGD with a fixed prior (no meta-learning), optimistic;
//! - `pets-ds`: BNN-SVGD with a fixed prior, next states sampled from `N(μ, σ²)`;
//! - `pacoh-rl-sac`: meta-learned priors, a SAC policy trained on the posterior (greedy, next states sampled
//!   from `N(μ, σ²)` as configured in `[sac]`) runs the episode instead of the planner (seed 1 §V-B, Fig. 7);
//! - `pets-sac`: the same with the fixed-prior BNN (no meta-learning);
//! - `oracle`: iCEM on the true plant.
//!
//! The SAC agents keep one SAC agent per test task and train it further after every re-fit
//! (`sac.gradient_steps` per episode), from start states drawn from all of the task's real observations so
//! far (MBPO). On the car (`planner = "device"` or `--via-firmware`) the actor is exported into the model
//! image and the car runs it (`pacoh_core::actor`).
//!
//! The first episode of a meta-learning agent plans on networks drawn from its priors; the agents without
//! meta-learning have no model yet and explore with the colored-noise policy. Test-task data never enters
//! meta-training (test tasks are drawn from a different seed stream).
//!
//! Episodes run in process with the host planner (any environment and network), in process with the car's
//! own planner on the exported model image (`planner = "device"`), or through the virtual MCU and the serial
//! protocol (`--via-firmware`); the last two give the same returns.

use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use pacoh_core::icem::IcemConfig;
use pacoh_core::planning::Exploration;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use serde::{Deserialize, Serialize};

pub mod plants;

use firmware_sim::oracle::{oracle_episodes, planner, run_episode};
use firmware_sim::plant;
use firmware_sim::vmcu::{Loopback, VirtualMcu, erased_flash, plant_seed};
use pacoh_core::link::Link;
use pacoh_core::presets::{CAR_PLAN_DIM, CarPlanner};
use pacoh_core::protocol::{PolicyKind, Request, Response};
use pacoh_learn::bayes::bnn::{Posterior, PosteriorConfig};
use pacoh_learn::bayes::objective::PosteriorObjective;
use pacoh_learn::bayes::pacoh::{MetaConfig, Priors};
use pacoh_learn::config::{Config, ModelConfig};
use pacoh_learn::data::{Dataset, Task};
use pacoh_learn::numerics::net::MlpShape;

/// The agents.
pub const AGENTS: &[&str] = &[
    "pacoh-rl",
    "pacoh-rl-greedy",
    "hucrl",
    "pets-ds",
    "pacoh-rl-sac",
    "pets-sac",
    "oracle",
];

/// Start states of the SAC rollouts before any real data of the test task exists (a meta agent's first
/// episode): observations of this many resets of the plant, the initial-state distribution a user knows.
const RESET_STARTS: u64 = 32;

/// `pacoh experiment`: a `--config` file and flags that override it.
#[derive(Debug, Args)]
pub struct ExperimentArgs {
    /// TOML configuration (sections `[experiment]`, `[planner]`, `[model]`, `[meta_train]`, `[adapt]`,
    /// `[sac]`; absent keys keep their defaults; `DIR/config.toml` of an earlier run is such a file).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Environment: car, pendulum, sparse-pendulum, cartpole, sparse-cartpole.
    #[arg(long)]
    pub env: Option<String>,
    /// Agents, comma-separated (pacoh-rl, pacoh-rl-greedy, hucrl, pets-ds, pacoh-rl-sac, pets-sac, oracle).
    #[arg(long, value_delimiter = ',')]
    pub agents: Option<Vec<String>>,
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
    /// Who plans in process: host (the trainer's batched planner) or device (the car's planner on the model
    /// image, as --via-firmware does).
    #[arg(long, value_parser = ["host", "device"])]
    pub planner: Option<String>,
    /// Output folder: episodes.csv (every episode; a rerun with the same folder resumes after the last
    /// complete agent × task), summary.csv, returns.svg, config.toml, the priors of every seed.
    #[arg(long)]
    pub out: PathBuf,
    /// Run nothing: write summary.csv and returns.svg from the episodes in OUT so far (a partial or
    /// interrupted run; the same options as the run).
    #[arg(long)]
    pub report: bool,
}

/// The `[experiment]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExperimentSection {
    /// Environment.
    pub env: String,
    /// Agents.
    pub agents: Vec<String>,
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
    /// environment's default, `pacoh_core::reward`). Host planning only.
    pub action_cost: Option<f32>,
    /// Std of the colored-noise exploration that collects the meta-training data.
    pub exploration_scale: f32,
    /// Who plans: `"host"` (the trainer's batched posterior objective, any environment and network) or
    /// `"device"` (the car's own planner, `pacoh_core::presets::CarPlanner`, on the exported model image:
    /// car only, the firmware presets).
    pub planner: String,
    /// Run every episode through the virtual MCU: the posterior flashed as an image over the serial protocol,
    /// the episode planned by the car, the log pulled back over the protocol (implies `planner = "device"`;
    /// the results equal those of `planner = "device"` in process).
    pub via_firmware: bool,
}

impl Default for ExperimentSection {
    fn default() -> Self {
        Self {
            env: "car".into(),
            agents: ["pacoh-rl", "hucrl", "oracle"].map(String::from).to_vec(),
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
            planner: "host".into(),
            via_firmware: false,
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
    pub sac: pacoh_learn::policy::sac::SacConfig,
}

impl Default for ExperimentConfig {
    /// Small networks and particle counts the car's firmware can run (2×32, K = 3 × L = 3), the reference's
    /// RL settings otherwise (`reference/algorithm-anchors.md` §0.1), short runs.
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
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("cannot read {}", p.display()))?;
                toml::from_str(&text)
                    .map_err(|e| anyhow::anyhow!("{}: {}", p.display(), e.message()))?
            }
        };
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
             adapt_iterations => c.adapt.iterations);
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
        if let Some(p) = &a.planner {
            e.planner = p.clone();
        }
        e.beta = Some(e.beta.unwrap_or_else(|| default_beta(&e.env)));
        c.check()?;
        Ok(c)
    }

    /// Checks every value.
    pub fn check(&self) -> Result<()> {
        let e = &self.experiment;
        for ag in &e.agents {
            if !AGENTS.contains(&ag.as_str()) {
                bail!("unknown agent '{ag}' (valid: {})", AGENTS.join(", "));
            }
        }
        if e.agents.is_empty() {
            bail!("experiment.agents is empty");
        }
        if e.planner != "host" && e.planner != "device" {
            bail!(
                "experiment.planner must be \"host\" or \"device\", got {:?}",
                e.planner
            );
        }
        if e.via_firmware || e.planner == "device" {
            let hidden_ok = self.model.hidden == [32, 32] || self.model.hidden == [64, 64];
            let particles = self.meta_train.priors * self.adapt.particles_per_prior;
            if e.env != "car" || !hidden_ok || particles != 9 || self.adapt.particles != 9 {
                bail!(
                    "the car's planner runs the firmware's ensembles: env car, model.hidden [32, 32] or [64, 64], \
                     9 particles (meta_train.priors × adapt.particles_per_prior and adapt.particles)"
                );
            }
        }
        let sac = e.agents.iter().any(|g| g.ends_with("-sac"));
        if sac && (e.via_firmware || e.planner == "device") {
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
        if (e.via_firmware || e.planner == "device") && e.action_cost.is_some() {
            bail!(
                "the car's planner scores with the default control cost: experiment.action_cost needs planner = \"host\" without via_firmware"
            );
        }
        if e.test_seed.is_some() && !e.test_task_names.is_empty() {
            bail!(
                "experiment.test_seed draws random test tasks: it cannot go with test_task_names"
            );
        }
        if e.test_seed.is_some_and(|s| i64::try_from(s).is_err()) {
            bail!("experiment.test_seed must be below 2^63");
        }
        if (e.via_firmware || e.planner == "device") && e.agents.iter().any(|g| g == "pets-ds") {
            bail!(
                "pets-ds samples next states, which the car's planner does not do: use planner = \"host\" without via_firmware"
            );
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
        // Episode seeds are 10 000·seed + 100·task + episode: keep them distinct.
        if e.episodes > 100 || e.test_tasks.max(e.test_task_names.len()) > 100 {
            bail!("at most 100 episodes and 100 test tasks per seed");
        }
        let meta = e.agents.iter().any(|g| g.starts_with("pacoh-rl"));
        if meta
            && ((e.train_tasks == 0 && e.train_task_names.is_empty())
                || (e.meta_episodes == 0 && e.meta_transitions.is_none())
                || e.meta_transitions == Some(0))
        {
            bail!(
                "the meta-learning agents need training tasks and meta_episodes ≥ 1 (or meta_transitions ≥ 1)"
            );
        }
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
        let dim =
            Exploration::Optimistic { beta: 1.0 }.plan_dim(probe.action_dim(), probe.obs_dim());
        pacoh_core::icem::Icem::new(
            self.planner,
            &vec![-1.0; dim],
            &vec![1.0; dim],
            0,
            vec![0.0; pacoh_core::icem::Icem::<Vec<f32>>::storage_len(&self.planner, dim)],
        )
        .map_err(|err| anyhow::anyhow!("planner: {err}"))?;
        Config {
            seed: 0,
            model: self.model.clone(),
            meta_train: self.meta_train.clone(),
            adapt: self.adapt.clone(),
            sac: self.sac.clone(),
        }
        .check()
    }

    /// As TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# cannot serialise: {e}\n"))
    }
}

/// One row of the episodes CSV.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    /// Agent.
    pub agent: String,
    /// Seed.
    pub seed: u64,
    /// Test task.
    pub task: String,
    /// Episode (from 1).
    pub episode: usize,
    /// Return.
    pub ret: f64,
    /// Steps.
    pub steps: usize,
    /// Wall time of the episode (s).
    pub seconds: f64,
    /// Wall time of the re-fit after it (s).
    pub fit_seconds: f64,
    /// Wall time of the SAC training before it (s; 0 for the planning agents). One adaptation round of a SAC
    /// agent is the re-fit after an episode plus the SAC training before the next.
    pub policy_seconds: f64,
}

const HEADER: &str = "agent,env,seed,task,episode,return,steps,seconds,fit_seconds,policy_seconds";
/// The header of runs from before the SAC agents (read for resuming; `policy_seconds` is then 0).
const HEADER_V1: &str = "agent,env,seed,task,episode,return,steps,seconds,fit_seconds";

fn rows_csv(env: &str, rows: &[Row]) -> String {
    let mut csv = format!("{HEADER}\n");
    for r in rows {
        csv.push_str(&format!(
            "{},{},{},{},{},{:.4},{},{:.3},{:.3},{:.3}\n",
            r.agent,
            env,
            r.seed,
            r.task,
            r.episode,
            r.ret,
            r.steps,
            r.seconds,
            r.fit_seconds,
            r.policy_seconds
        ));
    }
    csv
}

/// Reads an episodes CSV written by an earlier run (to resume it).
pub fn read_rows(text: &str) -> Result<Vec<Row>> {
    let mut lines = text.lines();
    let fields = match lines.next() {
        Some(HEADER) => 10,
        Some(HEADER_V1) => 9,
        _ => bail!("not an episodes.csv of pacoh experiment (header differs)"),
    };
    lines
        .enumerate()
        .map(|(i, l)| {
            let f: Vec<&str> = l.split(',').collect();
            if f.len() != fields {
                bail!("line {}: expected {fields} fields", i + 2);
            }
            let num = |k: usize| -> Result<f64> {
                f[k].parse()
                    .with_context(|| format!("line {}: field {} is not a number", i + 2, k + 1))
            };
            Ok(Row {
                agent: f[0].into(),
                seed: num(2)? as u64,
                task: f[3].into(),
                episode: num(4)? as usize,
                ret: num(5)?,
                steps: num(6)? as usize,
                seconds: num(7)?,
                fit_seconds: num(8)?,
                policy_seconds: if fields == 10 { num(9)? } else { 0.0 },
            })
        })
        .collect()
}

fn shape_for(cfg: &ExperimentConfig, ds: usize, da: usize) -> MlpShape {
    cfg.model.shape(ds + da, ds)
}

/// Transitions of one task as a dataset (observation + action → change of the observation).
fn dataset_of(
    label: &str,
    trans: &[(Vec<f32>, Vec<f32>, Vec<f32>)],
    ds: usize,
    da: usize,
) -> Dataset {
    let mut t = Task {
        label: label.to_string(),
        x: Vec::new(),
        y: Vec::new(),
        episodes: None,
    };
    for (o, a, n) in trans {
        t.x.extend(o.iter().chain(a));
        t.y.extend(n.iter().zip(o).map(|(n, o)| n - o));
    }
    let names = |p: &str, k: usize| (0..k).map(|i| format!("{p}{i}")).collect::<Vec<_>>();
    let mut input_names = names("s", ds);
    input_names.extend(names("a", da));
    Dataset {
        input_names,
        output_names: names("s", ds),
        target: pacoh_core::Target::Delta,
        tasks: vec![t],
    }
}

/// The posterior on all of a test task's transitions so far: from the meta-learned `priors`, or (`None`)
/// the BNN with the fixed prior.
fn refit(
    cfg: &ExperimentConfig,
    priors: Option<&Priors>,
    shape: &MlpShape,
    task: &str,
    trans: &[(Vec<f32>, Vec<f32>, Vec<f32>)],
    rng: &mut ChaCha8Rng,
) -> Posterior {
    let (ds, da) = (shape.output_dim, shape.input_dim - shape.output_dim);
    let data = dataset_of(task, trans, ds, da);
    match priors {
        Some(p) => p.adapt(&data.tasks[0], &cfg.adapt, rng, |_, _| {}),
        None => Posterior::fit_fixed_prior(shape, &data, 0, &cfg.adapt, rng, |_, _| {}),
    }
}

/// The test tasks of `seed`.
fn test_tasks(e: &ExperimentSection, seed: u64) -> Vec<String> {
    if e.test_task_names.is_empty() {
        firmware_sim::collect::random_task_names(e.test_tasks, e.test_seed.unwrap_or(2000 + seed))
    } else {
        e.test_task_names.clone()
    }
}

/// The meta-training tasks of `seed`.
fn train_tasks(e: &ExperimentSection, seed: u64) -> Vec<String> {
    if e.train_task_names.is_empty() {
        firmware_sim::collect::random_task_names(e.train_tasks, 1000 + seed)
    } else {
        e.train_task_names.clone()
    }
}

/// Refuses a seed whose test tasks include one of its meta-training tasks (random names can meet, e.g. a
/// `test_seed` of `1000 + seed`): test data never enters meta-training.
fn check_disjoint(e: &ExperimentSection, seed: u64) -> Result<()> {
    let train = train_tasks(e, seed);
    if let Some(t) = test_tasks(e, seed).iter().find(|t| train.contains(t)) {
        bail!(
            "seed {seed}: task {t} is both a meta-training and a test task: test data never enters meta-training"
        );
    }
    Ok(())
}

/// Collects the meta-training data of `seed` and meta-learns the priors (or loads them from `path`).
fn priors_for(
    cfg: &ExperimentConfig,
    seed: u64,
    shape: &MlpShape,
    path: &std::path::Path,
) -> Result<Priors> {
    if path.exists() {
        let p = pacoh_learn::formats::model_file::load_priors(path)?;
        if &p.shape == shape {
            return Ok(p);
        }
    }
    let e = &cfg.experiment;
    let names = train_tasks(e, seed);
    let plan = firmware_sim::collect::CollectPlan {
        plant: e.env.clone(),
        tasks: names.clone(),
        episodes: e.meta_episodes,
        policy: pacoh_core::protocol::PolicyKind::Random {
            beta: 2.0,
            scale: e.exploration_scale,
        },
        seed,
        max_steps: None,
        transitions: e.meta_transitions,
    };
    let mut meta: Option<Dataset> = None;
    for t in 0..names.len() {
        let log = firmware_sim::collect::collect_task(&plan, t)?;
        let lf = pacoh_core::logfile::LogFile {
            header: log.header,
            records: log.records,
            missing: 0,
        };
        let d = pacoh_learn::data::log_dataset(&lf)?;
        match &mut meta {
            None => meta = Some(d),
            Some(m) => m.tasks.extend(d.tasks),
        }
    }
    let meta = meta.context("no meta-training task")?;
    let norm = pacoh_learn::data::fit_normalization(&meta);
    let tasks: Vec<_> = meta
        .tasks
        .iter()
        .map(|t| pacoh_learn::data::normalize_task(&norm, t))
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let t0 = Instant::now();
    let p = pacoh_learn::bayes::pacoh::meta_train(
        shape,
        &cfg.meta_train,
        &tasks,
        &mut rng,
        |_, _, _| {},
    );
    eprintln!(
        "seed {seed}: meta-trained {} priors on {} transitions of {} tasks in {:.1} s",
        p.len(),
        meta.n_points(),
        names.len(),
        t0.elapsed().as_secs_f64()
    );
    let priors = Priors {
        shape: shape.clone(),
        norm,
        target: pacoh_core::Target::Delta,
        priors: p,
    };
    pacoh_learn::formats::model_file::save_priors(path, &priors)?;
    Ok(priors)
}

/// Runs one agent on one test task for every episode; returns its rows.
#[allow(clippy::too_many_arguments)] // the block's coordinates, its inputs and the two progress sinks
fn run_agent(
    cfg: &ExperimentConfig,
    agent: &str,
    seed: u64,
    ti: usize,
    task: &str,
    priors: Option<&Priors>,
    ep_bar: &indicatif::ProgressBar,
    mut on_episode: impl FnMut(&Row),
) -> Result<Vec<Row>> {
    // The current episode's bar: `len` units of `what`.
    let start_bar = |what: String, len: usize| {
        ep_bar.reset();
        ep_bar.set_length(len as u64);
        ep_bar.set_message(what);
    };
    let e = &cfg.experiment;
    let icem = cfg.planner;
    let mut plant = plant::by_name(&e.env, Some(task))?;
    if let Some(c) = e.action_cost {
        plant.set_action_cost(c);
    }
    let (ds, da) = (plant.obs_dim(), plant.action_dim());
    let shape = shape_for(cfg, ds, da);
    let ep_seed = |k: usize| 10_000 * seed + 100 * ti as u64 + k as u64;
    let mut rows = Vec::new();
    let mut push = |rows: &mut Vec<Row>, k: usize, ret: f64, steps: usize, secs: [f64; 3]| {
        let [secs, fit, policy_seconds] = secs;
        let r = Row {
            policy_seconds,
            agent: agent.to_string(),
            seed,
            task: task.to_string(),
            episode: k + 1,
            ret,
            steps,
            seconds: secs,
            fit_seconds: fit,
        };
        on_episode(&r);
        rows.push(r);
    };
    if agent == "oracle" {
        // The same start states and sensor noise as the agents it is compared with.
        let on_device = e.via_firmware || e.planner == "device";
        for k in 0..e.episodes {
            let reset = if on_device {
                plant_seed(ep_seed(k))
            } else {
                ep_seed(k)
            };
            start_bar(
                format!("{agent} episode {}: planning on the plant", k + 1),
                0,
            );
            let r = oracle_episodes(plant.as_mut(), icem, 1, reset)?.remove(0);
            push(
                &mut rows,
                k,
                r.episode_return,
                r.steps,
                [r.seconds, 0.0, 0.0],
            );
        }
        return Ok(rows);
    }
    let mode = match agent {
        "pacoh-rl" => Exploration::Optimistic {
            beta: e.beta.unwrap_or_else(|| default_beta(&e.env)),
        },
        "hucrl" => Exploration::Optimistic { beta: e.hucrl_beta },
        "pacoh-rl-greedy" | "pacoh-rl-sac" | "pets-sac" => Exploration::Greedy,
        _ => Exploration::Sampled { seed },
    };
    let meta = agent.starts_with("pacoh-rl");
    let sac_agent = agent.ends_with("-sac");
    let mut sac: Option<pacoh_learn::policy::sac::Sac> = None;
    let mut policy: Option<pacoh_learn::policy::sac::Policy> = None;
    // Before the first real observation: resets of the plant (see RESET_STARTS).
    let reset_starts: Vec<Vec<f32>> = (0..if sac_agent { RESET_STARTS } else { 0 })
        .map(|i| {
            plant.reset(0x5EED_0000 + 1000 * seed + i);
            plant.observe().iter().map(|&v| v as f32).collect()
        })
        .collect();
    let l = cfg.adapt.particles_per_prior;
    let mut rng = ChaCha8Rng::seed_from_u64(seed * 7919 + ti as u64);
    let mut trans: Vec<(Vec<f32>, Vec<f32>, Vec<f32>)> = Vec::new();
    // Before any data: networks drawn from the meta-learned priors; without meta-learning, no model.
    let mut post: Option<Posterior> = priors.filter(|_| meta).map(|p| Posterior {
        shape: shape.clone(),
        norm: p.norm.clone(),
        target: p.target,
        particles: pacoh_learn::bayes::bnn::sample_from_priors(&p.priors, l, &mut rng),
    });
    let task_reward = plant.reward_task();
    // Where the episodes run: the host planner, the car's planner in process, or the virtual MCU over the
    // serial protocol (see the module docs).
    let device_beta = match mode {
        Exploration::Optimistic { beta } => beta,
        Exploration::Greedy => 0.0,
        Exploration::Sampled { .. } => 0.0,
    };
    let on_device = e.via_firmware || e.planner == "device";
    if on_device && matches!(mode, Exploration::Sampled { .. }) {
        bail!(
            "{agent} samples next states, which the car's planner does not do: run it with planner = \"host\""
        );
    }
    let mut dev_planner = if on_device && !e.via_firmware {
        let storage =
            vec![0.0f32; pacoh_core::icem::Icem::<Vec<f32>>::storage_len(&icem, CAR_PLAN_DIM)];
        Some(CarPlanner::new(icem, storage, 0).map_err(|err| anyhow::anyhow!("planner: {err}"))?)
    } else {
        None
    };
    let mut link = if e.via_firmware {
        let mcu = VirtualMcu::new(plant::by_name(&e.env, Some(task))?, erased_flash())
            .with_planner(icem)?;
        let mut l = Link::new(Loopback::new(mcu), 1);
        l.timeout = std::time::Duration::from_millis(50);
        Some(l)
    } else {
        None
    };
    let mut next_seq = 0u32;
    for k in 0..e.episodes {
        // A SAC agent trains its policy on the current posterior (further, after the first time).
        let mut policy_secs = 0.0;
        if let (true, Some(pm)) = (sac_agent, &post) {
            let t0 = Instant::now();
            let ds_norm = |v: &[f32]| v[..ds].to_vec();
            let (mean, std) = (ds_norm(&pm.norm.input_mean), ds_norm(&pm.norm.input_std));
            let agent_sac = match sac.as_mut() {
                Some(s) => {
                    s.set_obs_normalization(mean, std)?;
                    s
                }
                None => sac.insert(pacoh_learn::policy::sac::Sac::new(
                    pacoh_learn::policy::sac::EnvSpec::unit_actions(task_reward, mean, std),
                    cfg.sac.clone(),
                    seed * 7919 + ti as u64,
                )?),
            };
            let real: Vec<Vec<f32>> = trans.iter().map(|t| t.0.clone()).collect();
            let starts = if real.is_empty() {
                &reset_starts
            } else {
                &real
            };
            start_bar(
                format!("{agent} episode {}: SAC gradient steps", k + 1),
                cfg.sac.gradient_steps,
            );
            agent_sac.train_steps(pm, starts, cfg.sac.gradient_steps, |_| ep_bar.inc(1))?;
            policy = Some(agent_sac.policy());
            policy_secs = t0.elapsed().as_secs_f64();
        }
        let image = match (&post, on_device, &policy) {
            (Some(pm), true, Some(pol)) => {
                let (shape, params) = pol.deploy_network();
                Some(pacoh_learn::formats::export::image_with_actor(
                    pm,
                    Some(pacoh_learn::formats::export::ActorExport {
                        shape: &shape,
                        params: &params,
                        low: &pol.low,
                        high: &pol.high,
                    }),
                )?)
            }
            (Some(pm), true, None) => Some(pacoh_learn::formats::export::posterior_image(pm)?),
            _ => None,
        };
        let max_steps = plant.max_steps();
        start_bar(format!("{agent} episode {}: steps", k + 1), max_steps);
        if let Some(l) = link.as_mut() {
            // Through the firmware: flash the posterior, run the episode on the car, pull its log.
            let t0 = Instant::now();
            let policy = match &image {
                Some(img) => {
                    l.flash(img, |_, _| {})?;
                    PolicyKind::Model { beta: device_beta }
                }
                None => PolicyKind::Random {
                    beta: 2.0,
                    scale: e.exploration_scale,
                },
            };
            let max_steps = plant.max_steps() as u32;
            match l.call(&Request::StartEpisode {
                policy,
                seed: ep_seed(k),
                max_steps,
            })? {
                Response::Ack => {}
                r => bail!("the car did not start episode {}: {r:?}", k + 1),
            }
            let pulled = l.pull_logs(next_seq)?;
            if pulled.missing > 0 {
                bail!("{} log records were lost on the car", pulled.missing);
            }
            next_seq = pulled.next_seq;
            l.release_logs(next_seq)?;
            for t in pulled.records {
                trans.push((t.obs.to_vec(), t.action.to_vec(), t.next_obs.to_vec()));
            }
            let summary = l
                .stream_mut()
                .mcu
                .episodes
                .last()
                .cloned()
                .context("the virtual MCU reported no episode")?;
            let secs = t0.elapsed().as_secs_f64();
            let t1 = Instant::now();
            post = Some(refit(
                cfg,
                priors.filter(|_| meta),
                &shape,
                task,
                &trans,
                &mut rng,
            ));
            push(
                &mut rows,
                k,
                summary.episode_return,
                summary.steps as usize,
                [secs, t1.elapsed().as_secs_f64(), policy_secs],
            );
            continue;
        }
        let mut icem_k = planner(icem, da, ds, mode, ep_seed(k))?;
        let mut noise = pacoh_core::rng::SplitMix64::new(ep_seed(k));
        let mut explore = vec![vec![0.0f32; plant.max_steps()]; da];
        for row in &mut explore {
            pacoh_core::noise::colored_noise(2.0, &mut noise, row);
        }
        if let Some(p) = dev_planner.as_mut() {
            pacoh_core::device::ModelPolicy::reset(p, ep_seed(k));
        }
        let parsed = image
            .as_deref()
            .map(pacoh_core::ModelImage::parse)
            .transpose()?;
        let mut last: Option<(Vec<f32>, Vec<f32>)> = None;
        let mut ep_trans = Vec::new();
        let mut t = 0usize;
        // The car resets its plant from the episode seed mixed as the virtual MCU does.
        let reset_seed = if on_device {
            plant_seed(ep_seed(k))
        } else {
            ep_seed(k)
        };
        let r = run_episode(plant.as_mut(), reset_seed, |obs, _| {
            if let Some((o, a)) = last.take() {
                ep_trans.push((o, a, obs.to_vec()));
            }
            let mut act = vec![0.0f32; da];
            match (&post, &parsed, dev_planner.as_mut()) {
                (Some(_), Some(img), Some(p)) => {
                    if !pacoh_core::device::ModelPolicy::act(p, img, obs, device_beta, &mut act) {
                        act.iter_mut().for_each(|v| *v = 0.0);
                    }
                    act.iter_mut().for_each(|v| *v = v.clamp(-1.0, 1.0));
                }
                (Some(_), None, _) if policy.is_some() => {
                    if let Some(pol) = &policy {
                        act = pol.act(obs);
                    }
                }
                (Some(pm), _, _) => {
                    let mut obj =
                        PosteriorObjective::new(pm, obs, da, task_reward, mode, noise.next_u64());
                    icem_k.plan(&mut obj, &mut act);
                }
                // The colored-noise exploration of data collection.
                (None, _, _) => {
                    for (d, v) in act.iter_mut().enumerate() {
                        *v = (e.exploration_scale * explore[d][t]).clamp(-1.0, 1.0);
                    }
                }
            }
            t += 1;
            ep_bar.inc(1);
            last = Some((obs.to_vec(), act.clone()));
            act
        });
        // The outcome of the last action (the car's planner path reads it from the sensors, as the car does).
        if let Some((o, a)) = last.take() {
            let next: Vec<f32> = if on_device {
                plant.observe_noisy()
            } else {
                plant.observe()
            }
            .iter()
            .map(|&v| v as f32)
            .collect();
            ep_trans.push((o, a, next));
        }
        trans.extend(ep_trans);
        let t0 = Instant::now();
        post = Some(refit(
            cfg,
            priors.filter(|_| meta),
            &shape,
            task,
            &trans,
            &mut rng,
        ));
        push(
            &mut rows,
            k,
            r.episode_return,
            r.steps,
            [r.seconds, t0.elapsed().as_secs_f64(), policy_secs],
        );
    }
    Ok(rows)
}

/// Runs (or resumes) the experiment.
pub fn run(a: &ExperimentArgs) -> Result<()> {
    let cfg = ExperimentConfig::resolve(a)?;
    let e = &cfg.experiment;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let config_path = a.out.join("config.toml");
    let episodes_path = a.out.join("episodes.csv");
    // Resume only what was run with the same configuration (the priors saved per seed included).
    if config_path.exists() {
        let same = std::fs::read_to_string(&config_path)
            .ok()
            .and_then(|t| toml::from_str::<ExperimentConfig>(&t).ok());
        if same.as_ref() != Some(&cfg) {
            bail!(
                "{} holds results of another configuration; use another --out (or the same options)",
                a.out.display()
            );
        }
    }
    let mut rows: Vec<Row> = Vec::new();
    if episodes_path.exists() {
        rows = read_rows(&std::fs::read_to_string(&episodes_path)?)?;
    }
    if a.report {
        if rows.is_empty() {
            bail!("{} holds no episodes to report", a.out.display());
        }
        return write_summary(&cfg, &a.out, &rows);
    }
    if e.agents.iter().any(|g| g.starts_with("pacoh-rl")) {
        for seed in 0..e.seeds {
            check_disjoint(e, seed)?;
        }
    }
    pacoh_learn::util::fs::write_atomically(&config_path, cfg.to_toml().as_bytes())?;
    let probe = plant::by_name(&e.env, None)?;
    let shape = shape_for(&cfg, probe.obs_dim(), probe.action_dim());
    let blocks: usize =
        (0..e.seeds).map(|s| test_tasks(e, s).len()).sum::<usize>() * e.agents.len();
    // Two bars: the whole run (episodes) and the current episode (its steps, or SAC's gradient steps).
    let multi = indicatif::MultiProgress::new();
    let bar = multi.add(
        indicatif::ProgressBar::new((blocks * e.episodes) as u64).with_style(
            indicatif::ProgressStyle::with_template(
                "{elapsed_precise} [{bar:30}] {pos}/{len} episodes, eta {eta} {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        ),
    );
    let ep_bar = multi.add(
        indicatif::ProgressBar::new(0).with_style(
            indicatif::ProgressStyle::with_template("         [{bar:30}] {pos}/{len} {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        ),
    );
    for seed in 0..e.seeds {
        let needs_priors = e.agents.iter().any(|g| g.starts_with("pacoh-rl"));
        let priors = if needs_priors {
            bar.set_message(format!("seed {seed}: meta-training"));
            Some(priors_for(
                &cfg,
                seed,
                &shape,
                &a.out.join(format!("priors-seed{seed}.pacoh")),
            )?)
        } else {
            None
        };
        for (ti, task) in test_tasks(e, seed).iter().enumerate() {
            for agent in &e.agents {
                let done = |r: &Row| r.seed == seed && &r.task == task && &r.agent == agent;
                if rows.iter().filter(|r| done(r)).count() == e.episodes {
                    bar.inc(e.episodes as u64);
                    continue;
                }
                // A partial block is run again from its first episode.
                rows.retain(|r| !done(r));
                let new = run_agent(&cfg, agent, seed, ti, task, priors.as_ref(), &ep_bar, |r| {
                    bar.inc(1);
                    bar.set_message(format!(
                        "seed {seed} {task} {agent} ep {}: {:.2}",
                        r.episode, r.ret
                    ));
                    multi.suspend(|| {
                        let sac = if r.policy_seconds > 0.0 {
                            format!(", SAC before it {:.1} s", r.policy_seconds)
                        } else {
                            String::new()
                        };
                        eprintln!(
                            "seed {seed} task {task} {agent}: episode {} return {:.2} ({} steps, {:.1} s, re-fit {:.1} s{sac})",
                            r.episode, r.ret, r.steps, r.seconds, r.fit_seconds
                        )
                    });
                })?;
                rows.extend(new);
                pacoh_learn::util::fs::write_atomically(
                    &episodes_path,
                    rows_csv(&e.env, &rows).as_bytes(),
                )?;
            }
        }
    }
    ep_bar.finish_and_clear();
    bar.finish_and_clear();
    write_summary(&cfg, &a.out, &rows)
}

/// Mean and std over seeds (each seed: the mean over its test tasks) of the return at each episode.
pub fn curve(rows: &[Row], agent: &str, episodes: usize) -> Vec<(usize, f64, f64)> {
    let seeds: std::collections::BTreeSet<u64> = rows
        .iter()
        .filter(|r| r.agent == agent)
        .map(|r| r.seed)
        .collect();
    (1..=episodes)
        .filter_map(|k| {
            let per_seed: Vec<f64> = seeds
                .iter()
                .filter_map(|&s| {
                    let v: Vec<f64> = rows
                        .iter()
                        .filter(|r| r.agent == agent && r.seed == s && r.episode == k)
                        .map(|r| r.ret)
                        .collect();
                    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
                })
                .collect();
            if per_seed.is_empty() {
                return None;
            }
            let n = per_seed.len() as f64;
            let m = per_seed.iter().sum::<f64>() / n;
            let sd = (per_seed.iter().map(|v| (v - m).powi(2)).sum::<f64>() / n).sqrt();
            Some((k, m, sd))
        })
        .collect()
}

fn write_summary(cfg: &ExperimentConfig, out: &std::path::Path, rows: &[Row]) -> Result<()> {
    let e = &cfg.experiment;
    // NaN for a window without episodes (a partial run): written as an empty cell.
    let mean = |agent: &str, f: &dyn Fn(usize) -> bool| -> f64 {
        let v: Vec<f64> = rows
            .iter()
            .filter(|r| r.agent == agent && f(r.episode))
            .map(|r| r.ret)
            .collect();
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let num = |v: f64| {
        if v.is_finite() {
            format!("{v:.3}")
        } else {
            String::new()
        }
    };
    let last = e.episodes;
    let has_oracle = e.agents.iter().any(|g| g == "oracle");
    type Window = (&'static str, Box<dyn Fn(usize) -> bool>);
    let windows: [Window; 3] = [
        ("episode_1", Box::new(|k| k == 1)),
        ("episodes_1_5", Box::new(|k| k <= 5)),
        ("final", Box::new(move |k| k == last)),
    ];
    let mut sum = String::from("agent");
    for (name, _) in &windows {
        sum.push_str(&format!(",{name}"));
    }
    for (name, _) in &windows {
        sum.push_str(&format!(",{name}_pct_oracle"));
    }
    sum.push_str(",first_episode_80pct_oracle,mean_fit_seconds,mean_policy_seconds\n");
    // Mean wall times: the re-fit after an episode, and the SAC training before one, over the episodes that
    // had it (a SAC agent's exploration episode has none); one adaptation round of a SAC agent is the sum.
    let mean_secs = |agent: &str, f: &dyn Fn(&Row) -> f64| -> f64 {
        let v: Vec<f64> = rows
            .iter()
            .filter(|r| r.agent == agent)
            .map(f)
            .filter(|&t| t > 0.0)
            .collect();
        if v.is_empty() {
            0.0
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    // The first episode whose mean return (over seeds and tasks) reaches 80 % of the oracle's mean return
    // over all its episodes (only for a positive oracle return).
    let oracle_all = mean("oracle", &|_| true);
    let first_80 = |agent: &str| -> Option<usize> {
        (has_oracle && oracle_all > 1e-12)
            .then(|| (1..=last).find(|&k| mean(agent, &|j| j == k) >= 0.8 * oracle_all))
            .flatten()
    };
    let mut out_txt = std::io::stdout().lock();
    writeln!(
        out_txt,
        "{:<16} {:>12} {:>14} {:>12} {:>10}   (mean return; % of the oracle; first episode at ≥ 80 % of it)",
        "agent",
        "episode 1",
        "episodes 1-5",
        format!("episode {last}"),
        "≥ 80 %"
    )?;
    for agent in &e.agents {
        let vals: Vec<f64> = windows
            .iter()
            .map(|(_, f)| mean(agent, f.as_ref()))
            .collect();
        let pcts: Vec<String> = windows
            .iter()
            .zip(&vals)
            .map(|((_, f), v)| {
                let o = mean("oracle", f.as_ref());
                // A percentage of a negative return says nothing: only for positive oracle returns.
                if has_oracle && o > 1e-12 && v.is_finite() {
                    format!("{:.1}", 100.0 * v / o)
                } else {
                    String::new()
                }
            })
            .collect();
        sum.push_str(agent);
        for v in &vals {
            sum.push_str(&format!(",{}", num(*v)));
        }
        for p in &pcts {
            sum.push_str(&format!(",{p}"));
        }
        let reached = first_80(agent);
        sum.push_str(&format!(
            ",{},{:.3},{:.3}\n",
            reached.map_or(String::new(), |k| k.to_string()),
            mean_secs(agent, &|r| r.fit_seconds),
            mean_secs(agent, &|r| r.policy_seconds)
        ));
        let cell = |v: f64, p: &str| {
            if !v.is_finite() {
                "–".to_string()
            } else if p.is_empty() {
                format!("{v:.2}")
            } else {
                format!("{v:.2} ({p}%)")
            }
        };
        writeln!(
            out_txt,
            "{agent:<16} {:>12} {:>14} {:>12} {:>10}",
            cell(vals[0], &pcts[0]),
            cell(vals[1], &pcts[1]),
            cell(vals[2], &pcts[2]),
            reached.map_or("–".to_string(), |k| format!("ep. {k}"))
        )?;
    }
    pacoh_learn::util::fs::write_atomically(&out.join("summary.csv"), sum.as_bytes())?;
    let curves: Vec<pacoh_learn::report::Curve> = e
        .agents
        .iter()
        .map(|g| (g.clone(), curve(rows, g, e.episodes)))
        .collect();
    // The plotted curves as numbers: mean and std over seeds per episode.
    let mut csv = String::from("agent,episode,mean_return,std_over_seeds\n");
    for (agent, points) in &curves {
        for (k, m, sd) in points {
            csv.push_str(&format!("{agent},{k},{m:.4},{sd:.4}\n"));
        }
    }
    pacoh_learn::util::fs::write_atomically(&out.join("curves.csv"), csv.as_bytes())?;
    pacoh_learn::report::returns_svg(
        &out.join("returns.svg"),
        &curves,
        &format!(
            "{}: return per episode (mean ± std over {} seeds)",
            e.env, e.seeds
        ),
    )?;
    Ok(())
}

//! The protocol of "Meta Reinforcement Learning with Latent Variable Gaussian Processes" (Sæmundsson,
//! Hofmann, Deisenroth, UAI 2018; its Algorithms 1 and 2) for one random initialisation and one model:
//!
//! - **meta-training**: one random trial on every training task, then passes of MPC over the unsolved
//!   training tasks, the model refitted on all the data before each pass;
//! - **test**: every test task's first trial is the **single shot** (but SGP-I's from scratch, below).
//!   ML-GP infers the task's `q(h)`
//!   online during it: before each step, a fit of that `q(h)` alone on the trial's transitions so far.
//!   SGP-ML plans with the pooled model. SGP-I has no model of a new task, so training task `i mod n`'s
//!   model makes test task `i`'s first trial; with [`ProtocolConfig::sgp_i_all_pairs`] every other
//!   training task's model attempts it too, scored for the single-shot rate (the paper's definition) and
//!   not learnt from. With [`ProtocolConfig::sgp_i_from_scratch`], SGP-I learns a test task as the paper
//!   describes it, from scratch: a random first trial, and every training task's model attempts the
//!   task beside it for the single-shot rate. The same passes follow, the model refitted on the
//!   training and test data together.
//! - Stop when every task is solved or after `max_trials` trials of each.
//!
//! A task's outcome is the number of trials until it is solved (the random trial counts) and whether its
//! first test trial solved it. The paper's TRAIN and TEST times are those trial counts × the episode's
//! 3 s, averaged over tasks, with an unsolved task counted at `max_trials`.
//!
//! A job can stop and go on: [`resume`] hands a [`Checkpoint`] out before every model update, and runs
//! on from one to the same outcomes as an uninterrupted run.

use anyhow::{Context, Result};
use nalgebra::{DMatrix, DVector};
use pacoh_learn::gp::chol::NotPositiveDefinite;
use pacoh_learn::gp::mpc::{MomentMpc, MpcConfig};
use pacoh_learn::gp::propagate::{GpDynamics, Scaling, StateMap};
use pacoh_learn::gp::svgp::{LatentTask, Svgp};
#[cfg(doc)]
use pacoh_learn::gp::train::grow_inducing;
use pacoh_learn::gp::train::{GpConfig, GpTask, fit_more, fit_new, infer_latent_as};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::time::Instant;

use super::{Episode, GpPlant, Trial, run_trial, scale, standardise, transitions};

/// Which model of the comparison.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, clap::ValueEnum, Serialize, Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum GpModelKind {
    /// One latent-variable sparse GP over all tasks (`ml-gp`).
    MlGp,
    /// One sparse GP over all tasks pooled, without `h` (`sgp-ml`).
    SgpMl,
    /// One sparse GP per task, on its own data (`sgp-i`).
    SgpI,
}

impl GpModelKind {
    /// The model's name on the command line and in the results (`ml-gp`, `sgp-ml`, `sgp-i`).
    pub fn name(self) -> &'static str {
        match self {
            Self::MlGp => "ml-gp",
            Self::SgpMl => "sgp-ml",
            Self::SgpI => "sgp-i",
        }
    }
}

/// The protocol's settings.
#[derive(Clone, Debug)]
pub struct ProtocolConfig {
    /// The GP fits (`latent_dim` is used by ML-GP only).
    pub gp: GpConfig,
    /// The controller.
    pub mpc: MpcConfig,
    /// Trials per task at most (the paper's 15).
    pub max_trials: usize,
    /// SGP-I's single shot as the paper defines it: every training task's model attempts every test task
    /// (the attempts are scored, not learnt from; without `sgp_i_from_scratch` the model of training
    /// task `i mod n` makes test task `i`'s first trial either way). Off: that first trial alone is
    /// scored.
    pub sgp_i_all_pairs: bool,
    /// SGP-I only: a test task starts as a training task does, with a random trial (its own model's
    /// data from scratch, as the paper trains SGP-I "separately for each task on both the training and
    /// test sets"), and its single shot is every training task's model attempting it (needs
    /// `sgp_i_all_pairs`). Off: training task `i mod n`'s model plans its first trial.
    pub sgp_i_from_scratch: bool,
    /// Whether a model update starts afresh or goes on from the last one's model.
    pub model_update: ModelUpdate,
}

/// How a model update after a pass treats the model of the update before it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ModelUpdate {
    /// A fresh model at every update ([`fit_new`]: new inducing inputs, unit kernels, new `q(h)`s).
    #[default]
    Refit,
    /// Every update goes on from the last update's parameters ([`fit_more`]), as the reference code
    /// does (its TensorFlow variables live on between `train_model` calls; SGP-I's within each task):
    /// the inducing inputs, kernels, `q(v)` and `q(h)`s, with the standardisation recomputed on the
    /// data so far, and a test task's `q(h)` starting from what its single shot inferred. SGP-I goes on
    /// with every task's model, a solved task's too. Where it differs from the reference: Adam's
    /// moments start again at each update (the reference's live on), and the inducing inputs are
    /// kept, with more added while the data has fewer points than `M` ([`grow_inducing`]), where the
    /// reference has `M` of them from the start, those beyond the data at random, and puts the data's
    /// points on them again at every update while there are at most `M`.
    Continue,
}

impl ModelUpdate {
    /// Whether it is [`ModelUpdate::Refit`] (what the settings written before the choice existed meant).
    pub fn is_refit(&self) -> bool {
        *self == Self::Refit
    }
}

/// What one trial was.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TrialKind {
    /// A training task's first trial, uniform random actions (and an SGP-I test task's with
    /// [`ProtocolConfig::sgp_i_from_scratch`]).
    Random,
    /// A test task's first trial, on the model of the training tasks alone.
    SingleShot,
    /// A trial planned on the model refitted after the last pass.
    Mpc,
    /// SGP-I only: one more training task's model (from scratch: each) attempting a test task, scored
    /// for the single-shot
    /// rate and not added to the data.
    Attempt,
}

impl TrialKind {
    /// Every kind.
    pub const ALL: [TrialKind; 4] = [Self::Random, Self::SingleShot, Self::Mpc, Self::Attempt];

    /// Whether a test task's trial of this kind is one of the single shots the paper averages: its
    /// single shot, or one of SGP-I's attempts (not a random first trial, nor an MPC one).
    pub fn is_single_shot(self) -> bool {
        matches!(self, Self::SingleShot | Self::Attempt)
    }

    /// Its name in the results (`random`, `single-shot`, `mpc`, `attempt`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Random => "random",
            Self::SingleShot => "single-shot",
            Self::Mpc => "mpc",
            Self::Attempt => "attempt",
        }
    }
}

/// One trial's result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrialOutcome {
    /// What it was.
    pub kind: TrialKind,
    /// For an SGP-I single shot or attempt: the training task whose model planned it.
    pub planned_with: Option<String>,
    /// The tip's distance from its goal after the last step (m).
    pub final_tip: f64,
    /// Whether it met the paper's success criterion.
    pub success: bool,
    /// Wall time of the trial, its model update before it not included (s).
    pub seconds: f64,
}

/// What happened on one task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskOutcome {
    /// The task's name.
    pub task: String,
    /// Whether it is a test task.
    pub test: bool,
    /// Trials until solved (the first, random or single-shot, included); `None` if never.
    pub solved_at: Option<usize>,
    /// For a test task: its first trial solved it (`solved_at == Some(1)`). That trial is the single
    /// shot, but for SGP-I from scratch ([`ProtocolConfig::sgp_i_from_scratch`]), whose first trial is
    /// random and whose single shots are its attempts ([`TaskOutcome::single_shots`]).
    pub single_shot: bool,
    /// Every trial, in order (its SGP-I attempts after its first trial, not counted as trials).
    pub trials: Vec<TrialOutcome>,
}

impl TaskOutcome {
    /// The single-shot successes the paper averages: the first trial's, or for SGP-I with
    /// [`ProtocolConfig::sgp_i_all_pairs`] that and every attempt's (with
    /// [`ProtocolConfig::sgp_i_from_scratch`], the attempts' alone: the first trial is random). Empty
    /// for a training task.
    pub fn single_shots(&self) -> Vec<bool> {
        self.trials
            .iter()
            .filter(|t| self.test && t.kind.is_single_shot())
            .map(|t| t.success)
            .collect()
    }
}

struct TaskState {
    gp: GpPlant,
    trials: Vec<Trial>,
    outcome: TaskOutcome,
}

/// The fitted model(s) and the standardisation they were fitted under; for SGP-I, which tasks' models
/// were fitted on their own data (the others are copies, never planned with).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Fitted {
    models: Vec<(Svgp, Scaling)>,
    own: Vec<bool>,
}

/// One job of the protocol: a model on a plant's training and test tasks, from one initialisation.
#[derive(Clone, Copy, Debug)]
pub struct Job<'a> {
    /// The plant (`cartpole-mlgp` or `double-pendulum`).
    pub plant: &'a str,
    /// The training tasks, in order.
    pub train: &'a [String],
    /// The test tasks, in order.
    pub test: &'a [String],
    /// The model.
    pub kind: GpModelKind,
    /// The initialisation's seed.
    pub seed: u64,
}

/// Where in the protocol a [`Checkpoint`] was taken, in the order the phases come.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
enum Stage {
    /// Meta-training: the random trials are done, MPC passes over the training tasks go on.
    Train,
    /// Meta-training is done; the test tasks' single shots come next.
    SingleShots,
    /// Test: the single shots are done, MPC passes over the test tasks go on.
    Test,
}

/// The random generator's position: ChaCha8's seed, stream and word position.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct RngState {
    seed: [u8; 32],
    stream: u64,
    word_pos: u128,
}

impl RngState {
    fn of(rng: &ChaCha8Rng) -> Self {
        Self {
            seed: rng.get_seed(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos(),
        }
    }

    fn restore(&self) -> ChaCha8Rng {
        let mut rng = ChaCha8Rng::from_seed(self.seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(self.word_pos);
        rng
    }
}

/// A job's state just before one of its model updates (that of every MPC pass, and the one before the
/// single shots): every task's trials and outcomes so far, the phase, the random generator's position,
/// and with [`ModelUpdate::Continue`] the model(s) the update goes on from. [`resume`] from it continues
/// the job exactly as if it had not stopped (the trials' wall times aside). It is serde data; the
/// benchmark keeps it as `jobs/<model>-init<NN>.checkpoint`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    kind: GpModelKind,
    seed: u64,
    stage: Stage,
    rng: RngState,
    tasks: Vec<(Vec<Trial>, TaskOutcome)>,
    fitted: Option<Fitted>,
}

impl Checkpoint {
    /// The trials and SGP-I attempts done so far over every task (one log line each).
    pub fn trials(&self) -> usize {
        self.tasks.iter().map(|(_, o)| o.trials.len()).sum()
    }

    /// Whether it is a checkpoint of `job`: the same model, seed and tasks (names and split, in order).
    /// The protocol's settings are not in it; the caller keeps them beside it.
    pub fn belongs_to(&self, job: &Job<'_>) -> bool {
        let tasks = job
            .train
            .iter()
            .map(|t| (t.as_str(), false))
            .chain(job.test.iter().map(|t| (t.as_str(), true)));
        self.kind == job.kind
            && self.seed == job.seed
            && self
                .tasks
                .iter()
                .map(|(_, o)| (o.task.as_str(), o.test))
                .eq(tasks)
    }
}

/// Runs the protocol for `kind` on `plant` with initialisation `seed`; `log` receives one line per trial.
pub fn run(
    plant: &str,
    train_tasks: &[String],
    test_tasks: &[String],
    kind: GpModelKind,
    cfg: &ProtocolConfig,
    seed: u64,
    log: impl FnMut(&str),
) -> Result<Vec<TaskOutcome>> {
    let job = Job {
        plant,
        train: train_tasks,
        test: test_tasks,
        kind,
        seed,
    };
    resume(&job, cfg, None, |_| Ok(()), log)
}

/// Runs `job` under `cfg` from the start, or from `from`, a checkpoint of the same job (an error if
/// [`Checkpoint::belongs_to`] says otherwise; that it was taken under the same `cfg` is the caller's to
/// check). `save` is handed a [`Checkpoint`] just before every model update (an error from it stops the
/// job with that error), `log` one line per trial and SGP-I attempt.
pub fn resume(
    job: &Job<'_>,
    cfg: &ProtocolConfig,
    from: Option<Checkpoint>,
    save: impl FnMut(Checkpoint) -> Result<()>,
    log: impl FnMut(&str),
) -> Result<Vec<TaskOutcome>> {
    anyhow::ensure!(
        !job.train.is_empty(),
        "ML-GP protocol: no training task (the test tasks need a model of some)"
    );
    anyhow::ensure!(
        cfg.sgp_i_all_pairs || !cfg.sgp_i_from_scratch,
        "ML-GP protocol: sgp_i_from_scratch needs sgp_i_all_pairs (its single shot is the training \
         models' attempts)"
    );
    let tasks: Vec<TaskState> = job
        .train
        .iter()
        .map(|t| (t, false))
        .chain(job.test.iter().map(|t| (t, true)))
        .map(|(t, test)| {
            Ok(TaskState {
                gp: GpPlant::new(job.plant, t)?,
                trials: Vec::new(),
                outcome: TaskOutcome {
                    task: t.clone(),
                    test,
                    solved_at: None,
                    single_shot: false,
                    trials: Vec::new(),
                },
            })
        })
        .collect::<Result<_>>()?;
    let mut r = Running {
        job: *job,
        cfg,
        latent: if job.kind == GpModelKind::MlGp {
            cfg.gp.latent_dim
        } else {
            0
        },
        tasks,
        rng: ChaCha8Rng::seed_from_u64(job.seed),
        fitted: None,
        save,
        log,
    };
    let stage = match from {
        Some(c) => {
            anyhow::ensure!(
                c.belongs_to(job),
                "ML-GP protocol: the checkpoint is of another job (model, seed or tasks)"
            );
            for (t, (trials, outcome)) in r.tasks.iter_mut().zip(c.tasks) {
                t.trials = trials;
                t.outcome = outcome;
            }
            r.rng = c.rng.restore();
            r.fitted = c.fitted;
            c.stage
        }
        None => {
            r.random_trials();
            Stage::Train
        }
    };
    if stage <= Stage::Train {
        r.passes(Stage::Train)?;
        r.checkpoint(Stage::SingleShots)?;
    }
    if stage <= Stage::SingleShots {
        r.single_shots()?;
    }
    r.passes(Stage::Test)?;
    Ok(r.tasks.into_iter().map(|t| t.outcome).collect())
}

/// A job under way: its tasks so far, the random generator, and where its checkpoints and log lines go.
struct Running<'a, S, L> {
    job: Job<'a>,
    cfg: &'a ProtocolConfig,
    /// The model's latent dimension (0 but for ML-GP).
    latent: usize,
    tasks: Vec<TaskState>,
    rng: ChaCha8Rng,
    /// With [`ModelUpdate::Continue`]: the last update's model(s), where the next one starts.
    fitted: Option<Fitted>,
    save: S,
    log: L,
}

impl<S: FnMut(Checkpoint) -> Result<()>, L: FnMut(&str)> Running<'_, S, L> {
    /// Hands the job's state, at `stage`, to `save`.
    fn checkpoint(&mut self, stage: Stage) -> Result<()> {
        let c = Checkpoint {
            kind: self.job.kind,
            seed: self.job.seed,
            stage,
            rng: RngState::of(&self.rng),
            tasks: self
                .tasks
                .iter()
                .map(|t| (t.trials.clone(), t.outcome.clone()))
                .collect(),
            fitted: self.fitted.clone(),
        };
        (self.save)(c)
    }

    /// Meta-training's first trials: uniform random actions on every training task.
    fn random_trials(&mut self) {
        for p in 0..self.job.train.len() {
            self.random_trial(p);
        }
    }

    /// One trial of uniform random actions on task `p`; returns whether it solved the task.
    fn random_trial(&mut self, p: usize) -> bool {
        let t = &mut self.tasks[p];
        let ad = t.gp.plant.action_dim();
        let reset = self.rng.random();
        let mut noise = ChaCha8Rng::seed_from_u64(self.rng.random());
        let started = Instant::now();
        let trial = run_trial(&mut t.gp, reset, |_| {
            (0..ad).map(|_| noise.random_range(-1.0..1.0)).collect()
        });
        record(t, trial, &mut self.log, TrialKind::Random, None, started)
    }

    /// SGP-I's attempts at test task `p` with every training task's model but `skip`'s, each planned
    /// afresh, scored for the single-shot rate and not added to the data.
    fn attempts(&mut self, p: usize, fitted: &Fitted, skip: Option<usize>) -> Result<()> {
        for k in (0..self.job.train.len()).filter(|&k| Some(k) != skip) {
            let started = Instant::now();
            let (model, scaling) = &fitted.models[k];
            let t = &mut self.tasks[p];
            let trial = mpc_trial(t, model, scaling, None, self.cfg, &mut self.rng, false)?;
            let label = self.tasks[k].outcome.task.clone();
            let t = &mut self.tasks[p];
            let outcome = judge(t, &trial, TrialKind::Attempt, Some(label), started);
            (self.log)(&describe(t, &outcome));
            t.outcome.trials.push(outcome);
        }
        Ok(())
    }

    /// MPC passes over the unsolved training (`Stage::Train`) or test (`Stage::Test`) tasks, each after a
    /// checkpoint and a refit, until they are solved or have `max_trials` trials.
    fn passes(&mut self, stage: Stage) -> Result<()> {
        let n_train = self.job.train.len();
        let range = match stage {
            Stage::Train => 0..n_train,
            _ => n_train..self.tasks.len(),
        };
        let kind = self.job.kind;
        loop {
            let todo: Vec<usize> = range
                .clone()
                .filter(|&p| {
                    let t = &self.tasks[p];
                    t.outcome.solved_at.is_none() && t.trials.len() < self.cfg.max_trials
                })
                .collect();
            if todo.is_empty() {
                return Ok(());
            }
            self.checkpoint(stage)?;
            let fitted = self.update()?;
            for p in todo {
                let (model, scaling) = fitted.for_task(kind, p);
                let lat = (kind == GpModelKind::MlGp).then(|| model.tasks[p].clone());
                let started = Instant::now();
                let t = &mut self.tasks[p];
                let trial = mpc_trial(t, model, scaling, lat, self.cfg, &mut self.rng, true)?;
                record(t, trial, &mut self.log, TrialKind::Mpc, None, started);
            }
            self.keep(fitted);
        }
    }

    /// The model update: a fit on every task's trials so far, fresh or (with
    /// [`ModelUpdate::Continue`]) from the last update's model.
    fn update(&mut self) -> Result<Fitted> {
        let prev = self
            .fitted
            .take()
            .filter(|_| self.cfg.model_update == ModelUpdate::Continue);
        fit_all(
            &self.tasks,
            self.job.kind,
            self.latent,
            &self.cfg.gp,
            prev,
            &mut self.rng,
        )
    }

    /// Keeps `fitted` for the next update to go on from, if updates go on.
    fn keep(&mut self, fitted: Fitted) {
        if self.cfg.model_update == ModelUpdate::Continue {
            self.fitted = Some(fitted);
        }
    }

    /// The test phase's first trials: every test task's single shot on the model of the training data
    /// (and SGP-I's attempts with the other training tasks' models); SGP-I from scratch: a random
    /// trial, then every training task's model's attempt.
    fn single_shots(&mut self) -> Result<()> {
        let (kind, cfg) = (self.job.kind, self.cfg);
        let n_train = self.job.train.len();
        let mut fitted = self.update()?;
        for p in n_train..self.tasks.len() {
            if kind == GpModelKind::SgpI && cfg.sgp_i_from_scratch {
                let solved = self.random_trial(p);
                self.tasks[p].outcome.single_shot = solved;
                self.attempts(p, &fitted, None)?;
                continue;
            }
            let started = Instant::now();
            let (trial, inferred) = single_shot(
                &mut self.tasks,
                &fitted,
                p,
                n_train,
                kind,
                cfg,
                &mut self.rng,
            )?;
            if let Some(h) = inferred.filter(|_| cfg.model_update == ModelUpdate::Continue) {
                fitted.models[0].0.tasks[p] = h;
            }
            let with = (kind == GpModelKind::SgpI).then(|| (p - n_train) % n_train);
            let label = with.map(|k| self.tasks[k].outcome.task.clone());
            let t = &mut self.tasks[p];
            let solved = record(
                t,
                trial,
                &mut self.log,
                TrialKind::SingleShot,
                label,
                started,
            );
            t.outcome.single_shot = solved;
            if let Some(first) = with.filter(|_| cfg.sgp_i_all_pairs) {
                // planned afresh, as the single shot before them
                self.attempts(p, &fitted, Some(first))?;
            }
        }
        self.keep(fitted);
        Ok(())
    }
}

/// The outcome of `trial` on task `t`, begun at `started`.
fn judge(
    t: &TaskState,
    trial: &Trial,
    kind: TrialKind,
    planned_with: Option<String>,
    started: Instant,
) -> TrialOutcome {
    TrialOutcome {
        kind,
        planned_with,
        final_tip: t
            .gp
            .tip_distance(trial.states.last().expect("a trial has states")),
        success: t.gp.solved(trial.after_steps()),
        seconds: started.elapsed().as_secs_f64(),
    }
}

/// One log line for `o`, the next outcome of task `t`.
fn describe(t: &TaskState, o: &TrialOutcome) -> String {
    format!(
        "{} trial {} ({}{}): final tip {:.3} m{}",
        t.outcome.task,
        t.trials.len() + usize::from(o.kind != TrialKind::Attempt),
        o.kind.name(),
        o.planned_with
            .as_ref()
            .map_or(String::new(), |w| format!(", {w}'s model")),
        o.final_tip,
        if o.success { ", solved" } else { "" }
    )
}

/// Adds `trial` (begun at `started`) to the task, marks it solved if it is; returns whether it solved
/// the task.
fn record(
    t: &mut TaskState,
    trial: Trial,
    log: &mut impl FnMut(&str),
    kind: TrialKind,
    planned_with: Option<String>,
    started: Instant,
) -> bool {
    let outcome = judge(t, &trial, kind, planned_with, started);
    log(&describe(t, &outcome));
    let solved = outcome.success;
    t.trials.push(trial);
    t.outcome.trials.push(outcome);
    if solved && t.outcome.solved_at.is_none() {
        t.outcome.solved_at = Some(t.trials.len());
    }
    solved
}

impl Fitted {
    /// The model and scaling task `p` plans with.
    fn for_task(&self, kind: GpModelKind, p: usize) -> (&Svgp, &Scaling) {
        let (m, s) = match kind {
            GpModelKind::SgpI => &self.models[p],
            _ => &self.models[0],
        };
        (m, s)
    }
}

/// Fits the model(s) on every task's trials so far: one global model (ML-GP with one `q(h)` per task,
/// SGP-ML without), or one per task (SGP-I; a task without data gets a copy of the first task's model).
/// A model of `prev` goes on from there ([`fit_more`]; for SGP-I, a task's own model), moved, not
/// copied; without, a fresh one is fitted.
fn fit_all(
    tasks: &[TaskState],
    kind: GpModelKind,
    latent: usize,
    gp: &GpConfig,
    prev: Option<Fitted>,
    rng: &mut ChaCha8Rng,
) -> Result<Fitted> {
    let data: Vec<Vec<Episode>> = tasks
        .iter()
        .map(|t| transitions(&t.gp.map, &t.trials))
        .collect();
    let labels: Vec<&str> = tasks.iter().map(|t| t.outcome.task.as_str()).collect();
    // the models to go on from, by task (SGP-I: a task's own only)
    let mut kept: Vec<Option<Svgp>> = match prev {
        Some(f) => f
            .models
            .into_iter()
            .zip(f.own)
            .map(|((m, _), own)| own.then_some(m))
            .collect(),
        None => Vec::new(),
    };
    let mut from = |p: usize| kept.get_mut(p).and_then(Option::take);
    let fit_one = |data: &[Vec<Episode>],
                   labels: &[&str],
                   from: Option<Svgp>,
                   rng: &mut ChaCha8Rng|
     -> Result<(Svgp, Scaling)> {
        let (scaling, scaled) = standardise(data, latent);
        let gtasks: Vec<GpTask> = scaled
            .into_iter()
            .zip(labels)
            .map(|(episodes, l)| GpTask {
                label: (*l).to_string(),
                episodes,
            })
            .collect();
        let cfg = GpConfig {
            latent_dim: latent,
            ..gp.clone()
        };
        let model = match from {
            Some(m) => fit_more(m, &gtasks, &cfg, rng, |_, _| {}),
            None => fit_new(&gtasks, &cfg, rng, |_, _| {}),
        }
        .context("ML-GP protocol: a model update failed")?;
        Ok((model, scaling))
    };
    Ok(match kind {
        GpModelKind::SgpI => {
            let mut models: Vec<(Svgp, Scaling)> = Vec::with_capacity(data.len());
            let mut own = Vec::with_capacity(data.len());
            for (p, (d, l)) in data.iter().zip(&labels).enumerate() {
                let m = match models.first() {
                    // no data yet: a copy of the first task's, never planned with (its task's first
                    // trial uses a training task's model, or from scratch is random)
                    Some(first) if d.is_empty() => first.clone(),
                    _ => fit_one(std::slice::from_ref(d), &[l], from(p), rng)?,
                };
                models.push(m);
                own.push(!d.is_empty());
            }
            Fitted { models, own }
        }
        _ => Fitted {
            models: vec![fit_one(&data, &labels, from(0), rng)?],
            own: vec![true],
        },
    })
}

/// A training task's share of the data, as [`GpConfig::infer_as_training_task`] weighs a new task's
/// transitions: the transitions of `trials` (the last model update's data) over `active` tasks.
fn training_share<'a>(trials: impl Iterator<Item = &'a Trial>, active: usize) -> f64 {
    let n_data: usize = trials.map(|trial| trial.actions.len()).sum();
    n_data as f64 / active as f64
}

/// The dynamics the controller rolls its plans out on: `model` for the task whose `q(h)` is `latent`,
/// without the likelihood noise when [`MpcConfig::noise_free_rollout`].
fn rollout_dynamics(
    map: &StateMap,
    action_dim: usize,
    scaling: &Scaling,
    model: &Svgp,
    latent: Option<LatentTask>,
    cfg: &ProtocolConfig,
) -> Result<GpDynamics, NotPositiveDefinite> {
    let dynamics = GpDynamics::new(
        map.clone(),
        action_dim,
        scaling.clone(),
        &model.outputs,
        latent,
    )?;
    Ok(if cfg.mpc.noise_free_rollout {
        dynamics.without_noise()
    } else {
        dynamics
    })
}

/// One MPC trial of task `t` on `model` (its `q(h)` as `latent`); with `after_last`, the controller
/// is told the task's last trial ([`MpcConfig::warm_from_last_trial`]). For a training task's first
/// planned trial that is its random trial, whose uniform random actions stand in for the random
/// initial sequence the reference's controller starts from.
fn mpc_trial(
    t: &mut TaskState,
    model: &Svgp,
    scaling: &Scaling,
    latent: Option<LatentTask>,
    cfg: &ProtocolConfig,
    rng: &mut ChaCha8Rng,
    after_last: bool,
) -> Result<Trial> {
    let ad = t.gp.plant.action_dim();
    let dynamics = rollout_dynamics(&t.gp.map, ad, scaling, model, latent, cfg)
        .context("ML-GP protocol: the model cannot predict")?;
    let mut mpc = MomentMpc::new(cfg.mpc, ad, rng.random())
        .map_err(|e| anyhow::anyhow!("ML-GP protocol: controller settings: {e}"))?;
    let last = t.trials.last().filter(|_| after_last);
    let last = last.map(|l| l.actions.as_slice());
    mpc.start_episode(t.gp.plant.max_steps(), last);
    let n = t.gp.plant.state_dim();
    let zero = DMatrix::zeros(n, n);
    let cost = t.gp.cost.clone();
    Ok(run_trial(&mut t.gp, rng.random(), |s| {
        mpc.act(&dynamics, &cost, &DVector::from_column_slice(s), &zero)
            .0
    }))
}

/// The first trial of test task `p`: ML-GP re-infers the task's `q(h)` before every step on the trial's
/// transitions so far (and hands back the last), SGP-ML plans with the pooled model, SGP-I with training
/// task `p mod n_train`'s.
fn single_shot(
    tasks: &mut [TaskState],
    fitted: &Fitted,
    p: usize,
    n_train: usize,
    kind: GpModelKind,
    cfg: &ProtocolConfig,
    rng: &mut ChaCha8Rng,
) -> Result<(Trial, Option<LatentTask>)> {
    match kind {
        GpModelKind::SgpI => {
            let (model, scaling) = &fitted.models[(p - n_train) % n_train];
            Ok((
                mpc_trial(&mut tasks[p], model, scaling, None, cfg, rng, false)?,
                None,
            ))
        }
        GpModelKind::SgpMl => {
            let (model, scaling) = &fitted.models[0];
            Ok((
                mpc_trial(&mut tasks[p], model, scaling, None, cfg, rng, false)?,
                None,
            ))
        }
        GpModelKind::MlGp => {
            let (global, scaling) = &fitted.models[0];
            let mut model = global.clone();
            // with `infer_as_training_task`: the last update's points (the training tasks' trials) over
            // the tasks with data, this one counted (the reference's n_data and n_active_tasks)
            let share = cfg
                .gp
                .infer_as_training_task
                .then(|| training_share(tasks[..n_train].iter().flat_map(|q| &q.trials), p + 1));
            let t = &mut tasks[p];
            let ad = t.gp.plant.action_dim();
            let mut mpc = MomentMpc::new(cfg.mpc, ad, rng.random())
                .map_err(|e| anyhow::anyhow!("ML-GP protocol: controller settings: {e}"))?;
            // a test task's first trial: no trial before it
            mpc.start_episode(t.gp.plant.max_steps(), None);
            let n = t.gp.plant.state_dim();
            let zero = DMatrix::zeros(n, n);
            let cost = t.gp.cost.clone();
            let map = t.gp.map.clone();
            let label = t.outcome.task.clone();
            let mut so_far = Trial::default();
            let mut failure = None;
            let mut irng = ChaCha8Rng::seed_from_u64(rng.random());
            let trial = run_trial(&mut t.gp, rng.random(), |s| {
                // the state reached by the last action (or the start)
                so_far.states.push(s.to_vec());
                // after a failed inference, finish the trial on the last q(h) the fit left (its last
                // good one); the job then fails with that inference's error
                if failure.is_none() && !so_far.actions.is_empty() {
                    // q(h) of this task alone, on the transitions of this trial so far
                    let data = transitions(&map, std::slice::from_ref(&so_far));
                    let task = GpTask {
                        label: label.clone(),
                        episodes: data.iter().map(|e| scale(scaling, e)).collect(),
                    };
                    let steps = cfg.gp.infer_steps;
                    let points = share.unwrap_or(task.len() as f64);
                    let inferred =
                        infer_latent_as(&mut model, p, task, points, &cfg.gp, steps, &mut irng);
                    if let Err(e) = inferred {
                        failure.get_or_insert(e);
                    }
                }
                let latent = Some(model.tasks[p].clone());
                let dynamics = rollout_dynamics(&map, ad, scaling, &model, latent, cfg)
                    .expect("ML-GP protocol: the global model predicted before");
                let a = mpc
                    .act(&dynamics, &cost, &DVector::from_column_slice(s), &zero)
                    .0;
                so_far.actions.push(a.clone());
                a
            });
            if let Some(e) = failure {
                anyhow::bail!("ML-GP protocol: online inference of {label}'s latent failed: {e}");
            }
            Ok((trial, Some(model.tasks[p].clone())))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The toy protocol with models that never move (no fit steps): what an update hands on shows.
    fn frozen(update: ModelUpdate) -> ProtocolConfig {
        let mut mpc = MpcConfig::mlgp();
        (mpc.icem.horizon, mpc.icem.population) = (3, 8);
        (mpc.icem.elites, mpc.icem.iterations, mpc.polish_steps) = (2, 1, 1);
        let mut gp = GpConfig::default();
        (gp.inducing, gp.latent_dim, gp.steps, gp.infer_steps) = (8, 1, 0, 5);
        ProtocolConfig {
            gp,
            mpc,
            max_trials: 3,
            sgp_i_all_pairs: false,
            sgp_i_from_scratch: false,
            model_update: update,
        }
    }

    fn checkpoints(kind: GpModelKind, cfg: &ProtocolConfig) -> Vec<Checkpoint> {
        let train = ["m0.5-l0.4".to_string(), "m0.7-l0.5".to_string()];
        let test = ["m0.6-l0.6".to_string()];
        let job = Job {
            plant: "double-pendulum",
            train: &train,
            test: &test,
            kind,
            seed: 3,
        };
        let mut saved = Vec::new();
        resume(
            &job,
            cfg,
            None,
            |c| {
                saved.push(c);
                Ok(())
            },
            |_| {},
        )
        .unwrap();
        saved
    }

    /// Going on, each update starts from the last one's models (with no fit steps: the same ones),
    /// SGP-I's task by task, and the test task's `q(h)` from what its single shot inferred; refitting,
    /// nothing is handed on.
    #[test]
    fn an_update_that_goes_on_starts_from_the_last_model_and_the_inferred_latent() {
        let cfg = frozen(ModelUpdate::Continue);
        let c = checkpoints(GpModelKind::MlGp, &cfg);
        let stages: Vec<Stage> = c.iter().map(|c| c.stage).collect();
        assert_eq!(stages[0], Stage::Train);
        assert!(c[0].fitted.is_none(), "a model before the first update");
        let s = stages
            .iter()
            .position(|&s| s == Stage::SingleShots)
            .unwrap();
        let t = stages.iter().position(|&s| s == Stage::Test).unwrap();
        let model = |k: usize| &c[k].fitted.as_ref().unwrap().models[0].0;
        for k in 1..=s {
            assert_eq!(
                model(k),
                model(1),
                "checkpoint {k}: the model moved or was refitted"
            );
        }
        // the test task (slot 2): its q(h) is the single shot's, everything else is the same model
        let (before, after) = (model(s), model(t));
        assert_ne!(after.tasks[2], before.tasks[2], "no q(h) handed on");
        let mut same = after.clone();
        same.tasks[2] = before.tasks[2].clone();
        assert_eq!(&same, before);

        let c = checkpoints(GpModelKind::SgpI, &cfg);
        let last = c.iter().rposition(|c| c.stage == Stage::Train).unwrap();
        assert!(last >= 1, "one training pass at least");
        for k in 1..=last {
            let f = c[k].fitted.as_ref().unwrap();
            assert_eq!(f.own, vec![true, true, false], "checkpoint {k}");
            let first = c[1].fitted.as_ref().unwrap();
            for p in 0..2 {
                assert_eq!(f.models[p].0, first.models[p].0, "task {p}, checkpoint {k}");
            }
        }
        let f = c[1].fitted.as_ref().unwrap();
        assert_ne!(f.models[0].0, f.models[1].0, "one model for both tasks");

        let c = checkpoints(GpModelKind::MlGp, &frozen(ModelUpdate::Refit));
        assert!(c.iter().all(|c| c.fitted.is_none()));
    }

    /// With `warm_from_last_trial` a training task's planned trials start from its last trial: with a
    /// model that responds to its actions (a few fit steps), they change, while its random trial does not.
    #[test]
    fn planned_trials_start_from_the_last_trial() {
        let mut plain = frozen(ModelUpdate::Continue);
        plain.gp.steps = 20;
        let mut warm = plain.clone();
        warm.mpc.warm_from_last_trial = true;
        let last = |cfg: &ProtocolConfig| {
            let c = checkpoints(GpModelKind::SgpMl, cfg);
            c.last().unwrap().tasks.clone()
        };
        let (a, b) = (last(&plain), last(&warm));
        for p in 0..2 {
            let (ta, tb) = (&a[p].0, &b[p].0);
            assert!(ta.len() >= 2 && tb.len() >= 2, "task {p}: no planned trial");
            assert_eq!(ta[0], tb[0], "task {p}: the random trial");
            assert_ne!(ta[1], tb[1], "task {p}: the first planned trial");
        }
    }

    /// The second of two test tasks (index 3 after two training tasks) weighs its transitions as the
    /// training tasks' transitions over 4 tasks.
    #[test]
    fn a_training_share_is_the_updates_transitions_over_the_active_tasks() {
        let trial = |steps: usize| Trial {
            actions: vec![vec![0.0]; steps],
            ..Trial::default()
        };
        let trials = [trial(30), trial(30), trial(30), trial(30)];
        assert_eq!(training_share(trials.iter(), 3 + 1), 30.0);
        assert_eq!(training_share(trials[..1].iter(), 3), 10.0);
    }

    /// `noise_free_rollout` reaches the controller's model, and `shared_kernel` the fits: the planned
    /// trials change with either, the random ones do not. `infer_as_training_task` changes only the
    /// test task's single shot (its online inference).
    #[test]
    fn the_reference_model_keys_reach_the_rollouts_and_the_fits() {
        let mut plain = frozen(ModelUpdate::Continue);
        plain.gp.steps = 20;
        let last = |cfg: &ProtocolConfig| {
            let c = checkpoints(GpModelKind::MlGp, cfg);
            c.last().unwrap().tasks.clone()
        };
        let base = last(&plain);
        let mut quiet = plain.clone();
        quiet.mpc.noise_free_rollout = true;
        let mut shared = plain.clone();
        shared.gp.shared_kernel = true;
        for other in [last(&quiet), last(&shared)] {
            for p in 0..2 {
                let (ta, tb) = (&base[p].0, &other[p].0);
                assert!(ta.len() >= 2 && tb.len() >= 2, "task {p}: no planned trial");
                assert_eq!(ta[0], tb[0], "task {p}: the random trial");
                assert_ne!(ta[1], tb[1], "task {p}: the first planned trial");
            }
        }
        let mut weighed = plain.clone();
        weighed.gp.infer_as_training_task = true;
        let other = last(&weighed);
        for p in 0..2 {
            assert_eq!(base[p].0, other[p].0, "training task {p}");
        }
        assert_ne!(base[2].0[0], other[2].0[0], "the test task's single shot");
    }
}

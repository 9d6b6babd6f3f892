//! The protocol of "Meta Reinforcement Learning with Latent Variable Gaussian Processes" (Sæmundsson,
//! Hofmann, Deisenroth, UAI 2018; its Algorithms 1 and 2) for one random initialisation and one model:
//!
//! - **meta-training**: one random trial on every training task, then passes of MPC over the unsolved
//!   training tasks, the model refitted on all the data before each pass;
//! - **test**: every test task's first trial is the **single shot**. ML-GP infers the task's `q(h)`
//!   online during it: before each step, a fit of that `q(h)` alone on the trial's transitions so far.
//!   SGP-ML plans with the pooled model. SGP-I has no model of a new task, so training task `i mod n`'s
//!   model attempts test task `i`. The same passes follow, the model refitted on the training and test
//!   data together.
//! - Stop when every task is solved or after `max_trials` trials of each.
//!
//! A task's outcome is the number of trials until it is solved (the random trial counts) and whether its
//! first test trial solved it. The paper's TRAIN and TEST times are those trial counts × the episode's
//! 3 s, averaged over tasks, with an unsolved task counted at `max_trials`.

use anyhow::{Context, Result};
use nalgebra::{DMatrix, DVector};
use pacoh_learn::gp::mpc::{MomentMpc, MpcConfig};
use pacoh_learn::gp::propagate::{GpDynamics, Scaling};
use pacoh_learn::gp::svgp::Svgp;
use pacoh_learn::gp::train::{GpConfig, GpTask, Moving, fit, init_model};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{Episode, GpPlant, Trial, run_trial, scale, standardise, transitions};

/// Which model of the comparison.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GpModelKind {
    /// One latent-variable sparse GP over all tasks.
    MlGp,
    /// One sparse GP over all tasks pooled, without `h`.
    SgpMl,
    /// One sparse GP per task, on its own data.
    SgpI,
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
}

/// What happened on one task.
#[derive(Clone, Debug, PartialEq)]
pub struct TaskOutcome {
    /// The task's name.
    pub task: String,
    /// Whether it is a test task.
    pub test: bool,
    /// Trials until solved (the first, random or single-shot, included); `None` if never.
    pub solved_at: Option<usize>,
    /// For a test task: its first trial solved it.
    pub single_shot: bool,
    /// The tip distance (m) at the end of every trial.
    pub final_tips: Vec<f64>,
}

struct TaskState {
    gp: GpPlant,
    trials: Vec<Trial>,
    outcome: TaskOutcome,
}

/// The fitted model(s) and the standardisation they were fitted under.
struct Fitted {
    models: Vec<(Svgp, Scaling)>,
}

/// Runs the protocol for `kind` on `plant` with initialisation `seed`; `log` receives one line per trial.
pub fn run(
    plant: &str,
    train_tasks: &[String],
    test_tasks: &[String],
    kind: GpModelKind,
    cfg: &ProtocolConfig,
    seed: u64,
    mut log: impl FnMut(&str),
) -> Result<Vec<TaskOutcome>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut tasks: Vec<TaskState> = train_tasks
        .iter()
        .map(|t| (t, false))
        .chain(test_tasks.iter().map(|t| (t, true)))
        .map(|(t, test)| {
            Ok(TaskState {
                gp: GpPlant::new(plant, t)?,
                trials: Vec::new(),
                outcome: TaskOutcome {
                    task: t.clone(),
                    test,
                    solved_at: None,
                    single_shot: false,
                    final_tips: Vec::new(),
                },
            })
        })
        .collect::<Result<_>>()?;
    let n_train = train_tasks.len();
    let latent = if kind == GpModelKind::MlGp {
        cfg.gp.latent_dim
    } else {
        0
    };
    // meta-training: a random trial on every training task
    for t in &mut tasks[..n_train] {
        let ad = t.gp.plant.action_dim();
        let reset = rng.random();
        let mut noise = ChaCha8Rng::seed_from_u64(rng.random());
        let trial = run_trial(&mut t.gp, reset, |_| {
            (0..ad).map(|_| noise.random_range(-1.0..1.0)).collect()
        });
        record(t, trial, &mut log, "random");
    }
    passes(
        &mut tasks,
        0..n_train,
        kind,
        latent,
        cfg,
        &mut rng,
        &mut log,
    )?;
    // test: the single shot, on the model of the training data
    let fitted = fit_all(&tasks, kind, latent, &cfg.gp, &mut rng)?;
    for p in n_train..tasks.len() {
        let trial = single_shot(&mut tasks, &fitted, p, n_train, kind, cfg, &mut rng)?;
        let solved = record(&mut tasks[p], trial, &mut log, "single shot");
        tasks[p].outcome.single_shot = solved;
    }
    let all = tasks.len();
    passes(
        &mut tasks,
        n_train..all,
        kind,
        latent,
        cfg,
        &mut rng,
        &mut log,
    )?;
    Ok(tasks.into_iter().map(|t| t.outcome).collect())
}

/// Adds `trial` to the task, marks it solved if it is; returns whether it solved the task.
fn record(t: &mut TaskState, trial: Trial, log: &mut impl FnMut(&str), what: &str) -> bool {
    let tip =
        t.gp.tip_distance(trial.states.last().expect("a trial has states"));
    let solved = t.gp.solved(trial.after_steps());
    t.trials.push(trial);
    t.outcome.final_tips.push(tip);
    if solved && t.outcome.solved_at.is_none() {
        t.outcome.solved_at = Some(t.trials.len());
    }
    log(&format!(
        "{} trial {} ({what}): final tip {tip:.3} m{}",
        t.outcome.task,
        t.trials.len(),
        if solved { ", solved" } else { "" }
    ));
    solved
}

/// MPC passes over the unsolved tasks of `range`, each after a refit, until they are solved or have
/// `max_trials` trials.
fn passes(
    tasks: &mut [TaskState],
    range: std::ops::Range<usize>,
    kind: GpModelKind,
    latent: usize,
    cfg: &ProtocolConfig,
    rng: &mut ChaCha8Rng,
    log: &mut impl FnMut(&str),
) -> Result<()> {
    loop {
        let todo: Vec<usize> = range
            .clone()
            .filter(|&p| {
                tasks[p].outcome.solved_at.is_none() && tasks[p].trials.len() < cfg.max_trials
            })
            .collect();
        if todo.is_empty() {
            return Ok(());
        }
        let fitted = fit_all(tasks, kind, latent, &cfg.gp, rng)?;
        for p in todo {
            let (model, scaling) = fitted.for_task(kind, p);
            let lat = (kind == GpModelKind::MlGp).then(|| model.tasks[p].clone());
            let trial = mpc_trial(&mut tasks[p], model, scaling, lat, cfg, rng)?;
            record(&mut tasks[p], trial, log, "MPC");
        }
    }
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
fn fit_all(
    tasks: &[TaskState],
    kind: GpModelKind,
    latent: usize,
    gp: &GpConfig,
    rng: &mut ChaCha8Rng,
) -> Result<Fitted> {
    let data: Vec<Vec<Episode>> = tasks
        .iter()
        .map(|t| transitions(&t.gp.map, &t.trials))
        .collect();
    let labels: Vec<&str> = tasks.iter().map(|t| t.outcome.task.as_str()).collect();
    let fit_one =
        |data: &[Vec<Episode>], labels: &[&str], rng: &mut ChaCha8Rng| -> Result<(Svgp, Scaling)> {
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
            let mut model = init_model(&gtasks, &cfg, rng)?;
            fit(
                &mut model,
                &gtasks,
                &cfg,
                Moving::All,
                cfg.steps,
                rng,
                |_, _| {},
            )
            .context("ML-GP protocol: a model update failed")?;
            Ok((model, scaling))
        };
    let models = match kind {
        GpModelKind::SgpI => {
            let mut models: Vec<(Svgp, Scaling)> = Vec::with_capacity(data.len());
            for (d, l) in data.iter().zip(&labels) {
                let m = match models.first() {
                    // no data yet: a copy of the first task's, never planned with (its task's first
                    // trial uses a training task's model)
                    Some(first) if d.is_empty() => first.clone(),
                    _ => fit_one(std::slice::from_ref(d), &[l], rng)?,
                };
                models.push(m);
            }
            models
        }
        _ => vec![fit_one(&data, &labels, rng)?],
    };
    Ok(Fitted { models })
}

/// One MPC trial of task `p` on `model` (its `q(h)` as `latent`).
fn mpc_trial(
    t: &mut TaskState,
    model: &Svgp,
    scaling: &Scaling,
    latent: Option<pacoh_learn::gp::svgp::LatentTask>,
    cfg: &ProtocolConfig,
    rng: &mut ChaCha8Rng,
) -> Result<Trial> {
    let ad = t.gp.plant.action_dim();
    let dynamics = GpDynamics::new(
        t.gp.map.clone(),
        ad,
        scaling.clone(),
        &model.outputs,
        latent,
    )
    .context("ML-GP protocol: the model cannot predict")?;
    let mut mpc = MomentMpc::new(cfg.mpc, ad, rng.random())
        .map_err(|e| anyhow::anyhow!("ML-GP protocol: controller settings: {e}"))?;
    let n = t.gp.plant.state_dim();
    let zero = DMatrix::zeros(n, n);
    let cost = t.gp.cost.clone();
    Ok(run_trial(&mut t.gp, rng.random(), |s| {
        mpc.act(&dynamics, &cost, &DVector::from_column_slice(s), &zero)
            .0
    }))
}

/// The first trial of test task `p`: ML-GP re-infers the task's `q(h)` before every step on the trial's
/// transitions so far; SGP-ML plans with the pooled model; SGP-I with training task `p mod n_train`'s.
fn single_shot(
    tasks: &mut [TaskState],
    fitted: &Fitted,
    p: usize,
    n_train: usize,
    kind: GpModelKind,
    cfg: &ProtocolConfig,
    rng: &mut ChaCha8Rng,
) -> Result<Trial> {
    match kind {
        GpModelKind::SgpI => {
            let (model, scaling) = &fitted.models[(p - n_train) % n_train];
            mpc_trial(&mut tasks[p], model, scaling, None, cfg, rng)
        }
        GpModelKind::SgpMl => {
            let (model, scaling) = &fitted.models[0];
            mpc_trial(&mut tasks[p], model, scaling, None, cfg, rng)
        }
        GpModelKind::MlGp => {
            let (global, scaling) = &fitted.models[0];
            let mut model = global.clone();
            let t = &mut tasks[p];
            let ad = t.gp.plant.action_dim();
            let mut mpc = MomentMpc::new(cfg.mpc, ad, rng.random())
                .map_err(|e| anyhow::anyhow!("ML-GP protocol: controller settings: {e}"))?;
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
                // after a failed inference, plan on with the last q(h) the fit left (its last good one)
                if failure.is_none() && !so_far.actions.is_empty() {
                    // q(h) of this task alone, on the transitions of this trial so far
                    let data = transitions(&map, std::slice::from_ref(&so_far));
                    let mut gtasks: Vec<GpTask> =
                        (0..model.tasks.len()).map(|_| GpTask::default()).collect();
                    gtasks[p] = GpTask {
                        label: label.clone(),
                        episodes: data.iter().map(|e| scale(scaling, e)).collect(),
                    };
                    if let Err(e) = fit(
                        &mut model,
                        &gtasks,
                        &cfg.gp,
                        Moving::Latent(p),
                        cfg.gp.infer_steps,
                        &mut irng,
                        |_, _| {},
                    ) {
                        failure.get_or_insert(e);
                    }
                }
                let dynamics = GpDynamics::new(
                    map.clone(),
                    ad,
                    scaling.clone(),
                    &model.outputs,
                    Some(model.tasks[p].clone()),
                )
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
            Ok(trial)
        }
    }
}

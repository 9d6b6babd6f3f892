//! Fitting the latent-variable sparse GP ([`Svgp`]) as ML-GP does: the whole model by Adam on the ELBO
//! over mini-batches of episodes (the meta-training update), and, for a new task, only that task's
//! `q(h)` on its own transitions with everything else fixed (the online inference of the latent variable).
//!
//! The defaults are the reference code's (`run_pilco.py` of "Meta Reinforcement Learning with Latent
//! Variable Gaussian Processes", Sæmundsson, Hofmann, Deisenroth, UAI 2018): `dim h = 2`, 180 inducing
//! points, Adam 1e-2, 5 000 steps per model update on batches of 5 episodes, 100 inference steps; but
//! where the reference's steps are epochs over all the batches ([`Batching::Epochs`]), a default step is
//! one Adam step on one random batch ([`Batching::Draws`]).

use nalgebra::DMatrix;
use rand::Rng;
use rand::seq::{IndexedRandom, SliceRandom};
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use std::fmt;

use super::svgp::{Batch, GpError, Svgp};
use crate::numerics::optim::{Adam, AdamConfig};

/// One task's transitions by episode: `(inputs, targets)` with one point per column, both already
/// standardised (inputs `input_dim × n`, targets `outputs × n`).
#[derive(Clone, Debug, Default)]
pub struct GpTask {
    /// The task's name (in errors and reports).
    pub label: String,
    /// The episodes.
    pub episodes: Vec<(DMatrix<f64>, DMatrix<f64>)>,
}

impl GpTask {
    /// Points over all episodes.
    pub fn len(&self) -> usize {
        self.episodes.iter().map(|(x, _)| x.ncols()).sum()
    }

    /// Whether the task has no transitions.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The fitting settings (defaults: the reference's values, with steps counted as [`Batching::Draws`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GpConfig {
    /// Inducing points per output (`M`; fewer when the data has fewer points).
    pub inducing: usize,
    /// Dimension of the latent task variable `h` (0: SGP-ML / SGP-I).
    pub latent_dim: usize,
    /// Adam's step size.
    pub lr: f64,
    /// Steps per model update: Adam steps, or epochs of them ([`GpConfig::batching`]).
    pub steps: usize,
    /// Adam steps of a new task's `q(h)` inference.
    pub infer_steps: usize,
    /// Episodes per mini-batch.
    pub batch_episodes: usize,
    /// The noise variance the model starts from (on standardised targets).
    pub initial_noise: f64,
    /// How a model update's steps take their batches (absent from a file: [`Batching::Draws`]).
    #[serde(skip_serializing_if = "Batching::is_draws")]
    pub batching: Batching,
    /// One kernel and one set of inducing inputs shared by every output, as the reference's model
    /// (its one ARD kernel and one inducing feature for all state dimensions; `q(v)` and the noise stay
    /// per output). Off (absent from a file): each output has its own. The moment matching of a model
    /// that shares needs one kernel-product matrix instead of one per pair of outputs. A model update
    /// of a model that does not share makes it share from its first output's kernel and inducing
    /// inputs (its other outputs' `q(v)` then no longer fit theirs: start from a fresh or a sharing
    /// model); an inference moves `q(h)` alone and leaves the model as it is.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub shared_kernel: bool,
    /// A new task's online inference weighs its `t` transitions against `q(h)`'s prior as a training
    /// task's share of the data, `n_data / n_tasks` points (the last update's points over the tasks
    /// that have data, the new one counted), as the reference's `infer_task_variable` does (its
    /// likelihood scale `n_data / t` against the KL's `n_active_tasks`): a `q(h)` about as narrow as a
    /// training task's from the first steps. Off (absent): as `t` points, the exact bound. The earlier
    /// test tasks count among the tasks, not their data in `n_data` (as the reference's). For the
    /// caller that runs the inference to apply ([`infer_latent_as`]): `pacoh gp-benchmark`'s protocol
    /// does; `pacoh gp-prediction` and the GP agents of `pacoh experiment` infer on the exact bound.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub infer_as_training_task: bool,
}

/// How a model update ([`fit`] with [`Moving::All`]) turns its `steps` into mini-batches of episodes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Batching {
    /// Each step is one Adam step on `batch_episodes` episodes drawn at random (without replacement
    /// within the step).
    #[default]
    Draws,
    /// Each step is an epoch, as the reference's `train_model` loop: the episodes shuffled and cut into
    /// `⌊n / batch_episodes⌋` batches (at least one), one Adam step each; the episodes after the last
    /// whole batch wait for the next shuffle. An update's Adam steps grow with the data.
    Epochs,
}

impl Batching {
    /// Whether it is [`Batching::Draws`] (the setting files written before the choice existed meant).
    pub fn is_draws(&self) -> bool {
        *self == Self::Draws
    }

    /// One step's batches of `episodes`, `per_batch` episodes each (fewer when there are fewer).
    pub fn batches<T: Copy, R: Rng>(
        self,
        episodes: &[T],
        per_batch: usize,
        rng: &mut R,
    ) -> Vec<Vec<T>> {
        let per_batch = per_batch.max(1);
        match self {
            Self::Draws => vec![
                episodes
                    .choose_multiple(rng, per_batch.min(episodes.len()))
                    .copied()
                    .collect(),
            ],
            // no episodes: one empty batch, as a draw gives (the bound's KL terms alone)
            Self::Epochs if episodes.is_empty() => vec![Vec::new()],
            Self::Epochs => {
                let mut order = episodes.to_vec();
                order.shuffle(rng);
                let whole = (order.len() / per_batch).max(1);
                order
                    .chunks(per_batch)
                    .take(whole)
                    .map(<[T]>::to_vec)
                    .collect()
            }
        }
    }
}

impl Default for GpConfig {
    fn default() -> Self {
        Self {
            inducing: 180,
            latent_dim: 2,
            lr: 1e-2,
            steps: 5000,
            infer_steps: 100,
            batch_episodes: 5,
            initial_noise: 0.1,
            batching: Batching::Draws,
            shared_kernel: false,
            infer_as_training_task: false,
        }
    }
}

impl GpConfig {
    /// Refuses settings no fit can run with, naming the key: no inducing points, empty batches, a step
    /// size or a starting noise that is not a positive number.
    pub fn check(&self) -> Result<(), String> {
        if self.inducing == 0 {
            return Err("inducing must be at least 1".into());
        }
        if self.batch_episodes == 0 {
            return Err("batch_episodes must be at least 1".into());
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return Err(format!("lr must be a positive number, got {}", self.lr));
        }
        if !(self.initial_noise > 0.0 && self.initial_noise.is_finite()) {
            return Err(format!(
                "initial_noise must be a positive number, got {}",
                self.initial_noise
            ));
        }
        Ok(())
    }
}

/// A fresh model for `tasks` ([`init_model`]) fitted on all of them for `cfg.steps` steps ([`fit`] with
/// [`Moving::All`]; Adam steps or epochs, [`GpConfig::batching`]); `progress` sees every step.
pub fn fit_new<R: Rng>(
    tasks: &[GpTask],
    cfg: &GpConfig,
    rng: &mut R,
    progress: impl FnMut(usize, f64),
) -> anyhow::Result<Svgp> {
    let model = init_model(tasks, cfg, rng)?;
    // a fresh model has all the inducing points it can have: nothing grows
    fit_more(model, tasks, cfg, rng, progress)
}

/// `model` fitted further on `tasks` for `cfg.steps` steps ([`fit`] with [`Moving::All`]; Adam steps or
/// epochs, [`GpConfig::batching`]), from where it is: the warm start of a model update that continues
/// the last one. While the model has fewer inducing points than `cfg.inducing` and the data has more
/// points, it first gains inducing inputs at data points ([`grow_inducing`]). `model` must have one
/// `q(h)` per task.
pub fn fit_more<R: Rng>(
    mut model: Svgp,
    tasks: &[GpTask],
    cfg: &GpConfig,
    rng: &mut R,
    progress: impl FnMut(usize, f64),
) -> anyhow::Result<Svgp> {
    anyhow::ensure!(
        model.tasks.len() == tasks.len(),
        "GP fit: a model of {} tasks continued on {}",
        model.tasks.len(),
        tasks.len()
    );
    grow_inducing(&mut model, tasks, cfg, rng);
    fit(
        &mut model,
        tasks,
        cfg,
        Moving::All,
        cfg.steps,
        rng,
        progress,
    )?;
    Ok(model)
}

/// Adds inducing inputs to every output of `model` until it has `min(cfg.inducing, points)`, with
/// `q(v)`'s new entries at the prior's (mean 0, unit variance, uncorrelated), so that the model's
/// predictions do not change. The new inputs are data points of `tasks` drawn one at a time with
/// probability proportional to the squared distance of their `x` to the nearest inducing input so far
/// (any output's; k-means++'s seeding): the data's new regions first, never a point that already has
/// one; their latent coordinates are standard normal. Fewer are added when every data point has one.
/// A model with enough keeps its own.
pub fn grow_inducing<R: Rng>(model: &mut Svgp, tasks: &[GpTask], cfg: &GpConfig, rng: &mut R) {
    let points = data_points(tasks);
    let Some(have) = model.outputs.first().map(|o| o.z.ncols()) else {
        return;
    };
    let want = cfg.inducing.min(points.len());
    if want <= have {
        return;
    }
    let (d, q) = (model.input_dim, model.input_dim + model.latent_dim);
    let x = |&(p, e, c): &(usize, usize, usize)| tasks[p].episodes[e].0.view((0, c), (d, 1));
    let dist2 = |a: nalgebra::DMatrixView<'_, f64>, z: &DMatrix<f64>, j: usize| {
        (0..d).map(|r| (a[(r, 0)] - z[(r, j)]).powi(2)).sum::<f64>()
    };
    // each point's squared distance to the nearest inducing input
    let mut near: Vec<f64> = points
        .iter()
        .map(|pt| {
            model
                .outputs
                .iter()
                .flat_map(|o| (0..have).map(move |j| (o, j)))
                .map(|(o, j)| dist2(x(pt), &o.z, j))
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    let mut chosen: Vec<usize> = Vec::with_capacity(want - have);
    while chosen.len() < want - have {
        let total: f64 = near.iter().sum();
        if !(total > 0.0 && total.is_finite()) {
            break;
        }
        let mut u = rng.random_range(0.0..total);
        let i = near
            .iter()
            .position(|&w| {
                u -= w;
                u < 0.0
            })
            .unwrap_or_else(|| near.iter().rposition(|&w| w > 0.0).unwrap_or(0));
        chosen.push(i);
        let zi = x(&points[i]).clone_owned();
        for (k, pt) in points.iter().enumerate() {
            near[k] = near[k].min(dist2(x(pt), &zi, 0));
        }
    }
    if chosen.is_empty() {
        return;
    }
    let want = have + chosen.len();
    let mut extra = DMatrix::zeros(q, chosen.len());
    for (col, &i) in chosen.iter().enumerate() {
        extra.view_mut((0, col), (d, 1)).copy_from(&x(&points[i]));
        for r in d..q {
            extra[(r, col)] = rng.sample(StandardNormal);
        }
    }
    for o in &mut model.outputs {
        let mut z = DMatrix::zeros(q, want);
        z.columns_mut(0, have).copy_from(&o.z);
        z.columns_mut(have, want - have).copy_from(&extra);
        o.z = z;
        o.m = o.m.clone().resize_vertically(want, 0.0);
        let mut l = DMatrix::identity(want, want);
        l.view_mut((0, 0), (have, have)).copy_from(&o.l);
        o.l = l;
    }
}

/// Infers task `slot`'s `q(h)` alone from `task`'s transitions, everything else fixed: [`fit`] with
/// [`Moving::Latent`] for `steps` Adam steps, every other task empty (what a new task's online inference
/// does).
pub fn infer_latent<R: Rng>(
    model: &mut Svgp,
    slot: usize,
    task: GpTask,
    cfg: &GpConfig,
    steps: usize,
    rng: &mut R,
) -> Result<Vec<f64>, FitError> {
    let points = task.len() as f64;
    infer_latent_as(model, slot, task, points, cfg, steps, rng)
}

/// [`infer_latent`] with `task`'s transitions weighed against `q(h)`'s prior as if they were `points`
/// points (each transition's expected log-likelihood times `points / n`): [`infer_latent`] is
/// `points = n`, the exact bound; the reference's `infer_task_variable` weighs a new task's few
/// transitions as a training task's share of the data (see
/// [`GpConfig::infer_as_training_task`]).
pub fn infer_latent_as<R: Rng>(
    model: &mut Svgp,
    slot: usize,
    task: GpTask,
    points: f64,
    cfg: &GpConfig,
    steps: usize,
    rng: &mut R,
) -> Result<Vec<f64>, FitError> {
    assert!(
        points.is_finite() && points > 0.0,
        "GP inference: transitions weighed as {points} points"
    );
    let mut tasks: Vec<GpTask> = (0..model.tasks.len()).map(|_| GpTask::default()).collect();
    tasks[slot] = task;
    fit_with(
        model,
        &tasks,
        cfg,
        Moving::Latent(slot),
        steps,
        rng,
        |_, _| {},
        Some(points),
    )
}

/// A fit that stopped: at which step, on which tasks' batch, and why.
#[derive(Clone, Debug, PartialEq)]
pub struct FitError {
    /// The step (from 0): the Adam step, or with [`Batching::Epochs`] the epoch.
    pub step: usize,
    /// The labels of the tasks in the failing batch.
    pub tasks: Vec<String>,
    /// What the bound reported.
    pub source: GpError,
}

impl fmt::Display for FitError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "GP fit, step {}, batch of task(s) {}: {}",
            self.step,
            self.tasks.join(", "),
            self.source
        )
    }
}

impl std::error::Error for FitError {}

/// A fresh model for `tasks`: `M = min(cfg.inducing, points)` inducing inputs at distinct data points
/// drawn at random (their latent coordinates standard normal), unit kernels, `cfg.initial_noise`, and
/// `q(h_p) = N(n_p, 0.1 I)` with standard-normal `n_p` (the reference's start). Errors when there is no
/// transition at all.
pub fn init_model<R: Rng>(tasks: &[GpTask], cfg: &GpConfig, rng: &mut R) -> anyhow::Result<Svgp> {
    let points = data_points(tasks);
    let Some(&(p0, e0, _)) = points.first() else {
        anyhow::bail!("GP fit: no transitions in any task");
    };
    let (x0, y0) = &tasks[p0].episodes[e0];
    let (input_dim, outputs) = (x0.nrows(), y0.nrows());
    for t in tasks {
        for (x, y) in &t.episodes {
            anyhow::ensure!(
                x.nrows() == input_dim && y.nrows() == outputs && x.ncols() == y.ncols(),
                "GP fit: task {} has an episode of {}×{} inputs and {}×{} targets, expected {input_dim} and {outputs} rows",
                t.label,
                x.nrows(),
                x.ncols(),
                y.nrows(),
                y.ncols()
            );
        }
    }
    anyhow::ensure!(cfg.inducing > 0, "GP fit: zero inducing points");
    let m = cfg.inducing.min(points.len());
    let q = input_dim + cfg.latent_dim;
    let z = inducing_at(tasks, &points, m, input_dim, q, rng);
    let mut model = Svgp::new(
        input_dim,
        cfg.latent_dim,
        outputs,
        tasks.len(),
        z,
        cfg.initial_noise,
    );
    for t in &mut model.tasks {
        t.mean
            .iter_mut()
            .for_each(|v| *v = rng.sample(StandardNormal));
    }
    Ok(model)
}

/// Every data point of `tasks` as (task, episode, column).
fn data_points(tasks: &[GpTask]) -> Vec<(usize, usize, usize)> {
    tasks
        .iter()
        .enumerate()
        .flat_map(|(p, t)| {
            t.episodes
                .iter()
                .enumerate()
                .flat_map(move |(e, (x, _))| (0..x.ncols()).map(move |c| (p, e, c)))
        })
        .collect()
}

/// `n` inducing inputs (`q × n`) at distinct `points` drawn at random: their first `input_dim`
/// coordinates the point's, the latent ones standard normal.
fn inducing_at<R: Rng>(
    tasks: &[GpTask],
    points: &[(usize, usize, usize)],
    n: usize,
    input_dim: usize,
    q: usize,
    rng: &mut R,
) -> DMatrix<f64> {
    let chosen: Vec<_> = points.choose_multiple(rng, n).copied().collect();
    let mut z = DMatrix::zeros(q, chosen.len());
    for (i, &(p, e, c)) in chosen.iter().enumerate() {
        for r in 0..input_dim {
            z[(r, i)] = tasks[p].episodes[e].0[(r, c)];
        }
        for r in input_dim..q {
            z[(r, i)] = rng.sample(StandardNormal);
        }
    }
    z
}

/// Which parameters a fit moves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Moving {
    /// Everything (a model update).
    All,
    /// Only `q(h)` of the task at this index, on that task's transitions alone (inference on a new task).
    Latent(usize),
}

/// Runs `steps` steps on the ELBO, moving `moving`: one Adam step each, or with [`Batching::Epochs`]
/// (a model update only) one per batch of an epoch; `progress(step, elbo)` after every step, with the
/// mean bound over its batches. Returns that bound at every step. A bound that cannot be computed stops
/// the fit with the step and the batch's tasks named, and leaves `model` at its last good parameters.
pub fn fit<R: Rng>(
    model: &mut Svgp,
    tasks: &[GpTask],
    cfg: &GpConfig,
    moving: Moving,
    steps: usize,
    rng: &mut R,
    progress: impl FnMut(usize, f64),
) -> Result<Vec<f64>, FitError> {
    fit_with(model, tasks, cfg, moving, steps, rng, progress, None)
}

/// [`fit`], with the moving data counted as `points` points in the bound's scale (`None`: as many as
/// it has).
#[allow(clippy::too_many_arguments)]
fn fit_with<R: Rng>(
    model: &mut Svgp,
    tasks: &[GpTask],
    cfg: &GpConfig,
    moving: Moving,
    steps: usize,
    rng: &mut R,
    mut progress: impl FnMut(usize, f64),
    points: Option<f64>,
) -> Result<Vec<f64>, FitError> {
    assert_eq!(model.tasks.len(), tasks.len(), "GP fit: one q(h) per task");
    let episodes: Vec<(usize, usize)> = match moving {
        Moving::All => tasks
            .iter()
            .enumerate()
            .flat_map(|(p, t)| (0..t.episodes.len()).map(move |e| (p, e)))
            .collect(),
        Moving::Latent(p) => (0..tasks[p].episodes.len()).map(|e| (p, e)).collect(),
    };
    let total = points.unwrap_or_else(|| {
        episodes
            .iter()
            .map(|&(p, e)| tasks[p].episodes[e].0.ncols())
            .sum::<usize>() as f64
    });
    if cfg.shared_kernel && moving == Moving::All && !model.shares_kernel() {
        // the shared parameters start from the first output's
        let (kernel, z) = (model.outputs[0].kernel.clone(), model.outputs[0].z.clone());
        for o in &mut model.outputs {
            o.kernel.clone_from(&kernel);
            o.z.copy_from(&z);
        }
    }
    let mut theta = model.flat();
    let mask: Vec<bool> = match moving {
        Moving::All => vec![true; theta.len()],
        Moving::Latent(p) => latent_mask(model, p),
    };
    let mut adam: Adam<f64> = Adam::new(AdamConfig::with_lr(cfg.lr), theta.len());
    let mut trace = Vec::with_capacity(steps);
    let per_batch = match moving {
        Moving::All => cfg.batch_episodes.max(1),
        Moving::Latent(_) => episodes.len(),
    };
    let batching = match moving {
        Moving::All => cfg.batching,
        // a new task's few episodes, all of them at every step
        Moving::Latent(_) => Batching::Draws,
    };
    // the parameters of the last bound that could be computed: where the model is left on an error
    let mut good = theta.clone();
    // one kernel part for all outputs while they share (an update with the key has made them; an
    // inference of a model that does not share takes the plain bound, its kernel being masked anyway)
    let tied = cfg.shared_kernel && model.shares_kernel();
    for step in 0..steps {
        let batches = batching.batches(&episodes, per_batch, rng);
        let mut sum = 0.0;
        for batch in &batches {
            let (x, y, task) = gather(tasks, batch, model.input_dim, model.outputs.len());
            let eps: Vec<Vec<f64>> = (0..tasks.len())
                .map(|_| {
                    (0..model.latent_dim)
                        .map(|_| rng.sample(StandardNormal))
                        .collect()
                })
                .collect();
            let scale = if x.ncols() == 0 {
                0.0
            } else {
                total / x.ncols() as f64
            };
            let b = Batch {
                x: &x,
                y: &y,
                task: &task,
                scale,
            };
            let mut g = model.zeros_like();
            let bound = if tied {
                model.elbo_tied(b, &eps, Some(&mut g))
            } else {
                model.elbo(b, &eps, Some(&mut g))
            };
            let bound = match bound {
                Ok(bound) => bound,
                Err(source) => {
                    model.set_flat(&good);
                    return Err(FitError {
                        step,
                        tasks: batch_labels(tasks, batch),
                        source,
                    });
                }
            };
            // the gradient in the flat layout, read straight out of its container (no copy of the model)
            let mut dir = Vec::with_capacity(theta.len());
            g.visit_mut(|_, v| dir.push(*v));
            for (d, &keep) in dir.iter_mut().zip(&mask) {
                if !keep {
                    *d = 0.0;
                }
            }
            if dir.iter().any(|v| !v.is_finite()) {
                model.set_flat(&theta);
                return Err(FitError {
                    step,
                    tasks: batch_labels(tasks, batch),
                    source: GpError::NonFinite,
                });
            }
            good.copy_from_slice(&theta);
            adam.ascend(&mut theta, &dir);
            model.set_flat(&theta);
            sum += bound.value;
        }
        let bound = sum / batches.len() as f64;
        trace.push(bound);
        progress(step, bound);
    }
    Ok(trace)
}

/// Which entries of the flat vector are task `p`'s `q(h)` (the latent entries come last, task after task,
/// `2 · latent_dim` each: see [`Svgp::visit_mut`]).
fn latent_mask(model: &Svgp, p: usize) -> Vec<bool> {
    let n = model.flat().len();
    let per_task = 2 * model.latent_dim;
    let first = n - per_task * model.tasks.len() + p * per_task;
    (0..n).map(|i| i >= first && i < first + per_task).collect()
}

/// The labels of a batch's tasks, each once, in order.
fn batch_labels(tasks: &[GpTask], batch: &[(usize, usize)]) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for &(p, _) in batch {
        if !out.contains(&tasks[p].label) {
            out.push(tasks[p].label.clone());
        }
    }
    out
}

/// The batch's episodes side by side: inputs, targets and each point's task.
fn gather(
    tasks: &[GpTask],
    batch: &[(usize, usize)],
    input_dim: usize,
    outputs: usize,
) -> (DMatrix<f64>, DMatrix<f64>, Vec<usize>) {
    let n: usize = batch
        .iter()
        .map(|&(p, e)| tasks[p].episodes[e].0.ncols())
        .sum();
    let (mut x, mut y) = (DMatrix::zeros(input_dim, n), DMatrix::zeros(outputs, n));
    let mut task = Vec::with_capacity(n);
    let mut c0 = 0;
    for &(p, e) in batch {
        let (ex, ey) = &tasks[p].episodes[e];
        x.columns_mut(c0, ex.ncols()).copy_from(ex);
        y.columns_mut(c0, ey.ncols()).copy_from(ey);
        task.extend(std::iter::repeat_n(p, ex.ncols()));
        c0 += ex.ncols();
    }
    (x, y, task)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Tasks `y = sin(2x + φ_p)` with a per-task phase: what a latent variable can explain and a pooled
    /// model cannot.
    fn phase_task(phase: f64, episodes: usize, points: usize, rng: &mut ChaCha8Rng) -> GpTask {
        GpTask {
            label: format!("phase {phase:.2}"),
            episodes: (0..episodes)
                .map(|_| {
                    let x = DMatrix::from_fn(1, points, |_, _| rng.random_range(-2.0..2.0));
                    let y = x.map(|v| (2.0 * v + phase).sin() + 0.05 * rng.random_range(-1.0..1.0));
                    (x, y)
                })
                .collect(),
        }
    }

    fn rmse(model: &Svgp, task: usize, x: &DMatrix<f64>, y: &DMatrix<f64>) -> f64 {
        // the latent at its mean
        let h: Vec<Vec<f64>> = model.tasks.iter().map(|t| t.mean.clone()).collect();
        let xin = model.extended_inputs(x, &vec![task; x.ncols()], &h);
        let (mean, _) = model.outputs[0].predict(&xin).unwrap();
        (mean
            .iter()
            .zip(y.iter())
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            / y.len() as f64)
            .sqrt()
    }

    #[test]
    fn the_latent_variable_learns_what_tells_tasks_apart_and_is_inferred_on_a_new_task() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let phases = [-1.2, -0.6, 0.0, 0.6, 1.2, 1.8];
        let train: Vec<GpTask> = phases
            .iter()
            .map(|&p| phase_task(p, 2, 15, &mut rng))
            .collect();
        let new = phase_task(1.5, 1, 6, &mut rng);
        let test = phase_task(1.5, 1, 40, &mut rng);
        let mut errors = Vec::new();
        for latent in [1, 0] {
            let cfg = GpConfig {
                inducing: 25,
                latent_dim: latent,
                lr: 2e-2,
                steps: 1500,
                infer_steps: 200,
                batch_episodes: 4,
                initial_noise: 0.1,
                batching: Batching::Draws,
                shared_kernel: false,
                infer_as_training_task: false,
            };
            let mut tasks = train.clone();
            tasks.push(GpTask {
                label: "new".into(),
                ..Default::default()
            });
            let mut model = init_model(&tasks, &cfg, &mut rng).unwrap();
            let trace = fit(
                &mut model,
                &tasks,
                &cfg,
                Moving::All,
                cfg.steps,
                &mut rng,
                |_, _| {},
            )
            .unwrap();
            let early: f64 = trace[..50].iter().sum::<f64>() / 50.0;
            let late: f64 = trace[trace.len() - 50..].iter().sum::<f64>() / 50.0;
            assert!(
                late > early,
                "latent {latent}: the bound fell, {early} → {late}"
            );
            // the new task: six points, then only its q(h)
            let p = tasks.len() - 1;
            tasks[p] = new.clone();
            let before = model.clone();
            fit(
                &mut model,
                &tasks,
                &cfg,
                Moving::Latent(p),
                cfg.infer_steps,
                &mut rng,
                |_, _| {},
            )
            .unwrap();
            // nothing but the new task's q(h) moved
            let (a, b) = (before.flat(), model.flat());
            let moved: Vec<usize> = (0..a.len()).filter(|&i| a[i] != b[i]).collect();
            assert!(moved.len() <= 2 * latent, "moved {moved:?}");
            errors.push(rmse(&model, p, &test.episodes[0].0, &test.episodes[0].1));
        }
        let (ml_gp, pooled) = (errors[0], errors[1]);
        // measured on four seeds: 0.04–0.07 against 0.59–0.69
        assert!(ml_gp < 0.3 * pooled, "ML-GP {ml_gp} vs pooled {pooled}");
    }

    #[test]
    fn epochs_cut_a_shuffle_into_whole_batches_and_draws_take_one_batch() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let eps: Vec<usize> = (0..13).collect();
        let mut count = [0usize; 13];
        for _ in 0..200 {
            let b = Batching::Epochs.batches(&eps, 5, &mut rng);
            assert_eq!(b.len(), 2, "⌊13 / 5⌋ batches");
            assert!(b.iter().all(|x| x.len() == 5), "{b:?}");
            let mut seen = b.concat();
            seen.sort_unstable();
            seen.dedup();
            assert_eq!(seen.len(), 10, "an episode twice in one epoch: {b:?}");
            seen.iter().for_each(|&e| count[e] += 1);
        }
        // the three left over change from epoch to epoch: each episode in about 10 / 13 of them
        assert!(count.iter().all(|&c| (120..190).contains(&c)), "{count:?}");
        // fewer episodes than a batch: one batch of them all
        let b = Batching::Epochs.batches(&eps[..3], 5, &mut rng);
        assert_eq!(b.len(), 1);
        let mut all = b[0].clone();
        all.sort_unstable();
        assert_eq!(all, vec![0, 1, 2]);
        let d = Batching::Draws.batches(&eps, 5, &mut rng);
        assert_eq!(d.len(), 1);
        let mut one = d[0].clone();
        one.sort_unstable();
        one.dedup();
        assert_eq!(one.len(), 5);
    }

    #[test]
    fn inference_weighed_as_more_points_narrows_the_latent_and_as_its_own_is_the_exact_bound() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut tasks: Vec<GpTask> = [-0.8, 0.0, 0.8]
            .iter()
            .map(|&p| phase_task(p, 2, 15, &mut rng))
            .collect();
        tasks.push(GpTask::default());
        let cfg = GpConfig {
            inducing: 20,
            latent_dim: 1,
            lr: 2e-2,
            steps: 1500,
            batch_episodes: 2,
            ..GpConfig::default()
        };
        let model = fit_new(&tasks, &cfg, &mut rng, |_, _| {}).unwrap();
        let new = phase_task(0.4, 1, 5, &mut rng);
        let run = |points: Option<f64>| {
            let mut m = model.clone();
            let mut r = ChaCha8Rng::seed_from_u64(1);
            match points {
                None => infer_latent(&mut m, 3, new.clone(), &cfg, 300, &mut r),
                Some(n) => infer_latent_as(&mut m, 3, new.clone(), n, &cfg, 300, &mut r),
            }
            .unwrap();
            m.tasks[3].clone()
        };
        let exact = run(None);
        assert_eq!(run(Some(5.0)), exact, "its own count is infer_latent");
        // weighed as a quarter of a point the prior N(0, 1) holds q(h) wider; as 60 points the data
        // hold it at least as narrow as the exact bound does
        let light = run(Some(0.25));
        let heavy = run(Some(60.0));
        assert!(
            light.log_var[0] > exact.log_var[0] + 0.3,
            "weighed as 0.25 points: ln T {} vs {}",
            light.log_var[0],
            exact.log_var[0]
        );
        assert!(
            heavy.log_var[0] <= exact.log_var[0],
            "weighed as 60 points: ln T {} vs {}",
            heavy.log_var[0],
            exact.log_var[0]
        );
    }

    #[test]
    fn a_shared_kernel_stays_shared_through_fits_and_growth() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        // two outputs that want different length-scales: sin(2x + φ) and x²/4
        let two = |phase: f64, rng: &mut ChaCha8Rng| {
            let mut t = phase_task(phase, 2, 10, rng);
            for (x, y) in &mut t.episodes {
                let sq = x.map(|v| v * v / 4.0);
                *y = DMatrix::from_fn(
                    2,
                    x.ncols(),
                    |r, c| if r == 0 { y[(0, c)] } else { sq[(0, c)] },
                );
            }
            t
        };
        let tasks: Vec<GpTask> = [-0.5, 0.5].iter().map(|&p| two(p, &mut rng)).collect();
        let cfg = GpConfig {
            inducing: 12,
            latent_dim: 1,
            lr: 2e-2,
            steps: 200,
            batch_episodes: 2,
            shared_kernel: true,
            ..GpConfig::default()
        };
        let mut trace = Vec::new();
        let shared = fit_new(&tasks, &cfg, &mut rng, |_, b| trace.push(b)).unwrap();
        assert!(shared.shares_kernel());
        assert!(
            trace[trace.len() - 1] > trace[0] + 1.0,
            "the bound rose: {trace:?}"
        );
        let (a, b) = (&shared.outputs[0], &shared.outputs[1]);
        assert!(
            a.m != b.m && a.log_noise != b.log_noise,
            "q(v) and the noise stay per output"
        );
        let more = GpConfig {
            inducing: 20,
            steps: 20,
            ..cfg.clone()
        };
        let grown = fit_more(shared, &tasks, &more, &mut rng, |_, _| {}).unwrap();
        assert_eq!(grown.outputs[0].z.ncols(), 20);
        assert!(grown.shares_kernel());
        // without the key the outputs part ways
        let own = GpConfig {
            shared_kernel: false,
            ..cfg.clone()
        };
        let apart = fit_new(&tasks, &own, &mut rng, |_, _| {}).unwrap();
        assert!(!apart.shares_kernel());
        // an inference leaves such a model as it is; an update with the key makes it share
        let mut inferred = apart.clone();
        infer_latent(&mut inferred, 1, tasks[1].clone(), &cfg, 5, &mut rng).unwrap();
        assert_eq!(inferred.outputs, apart.outputs);
        let joined = fit_more(apart.clone(), &tasks, &more, &mut rng, |_, _| {}).unwrap();
        assert!(joined.shares_kernel());
        // the keys are written only when on, and read back
        let text = toml::to_string(&cfg).unwrap();
        assert!(text.contains("shared_kernel = true"), "{text}");
        assert!(!toml::to_string(&own).unwrap().contains("shared_kernel"));
        let weighed = GpConfig {
            infer_as_training_task: true,
            ..cfg.clone()
        };
        let text = toml::to_string(&weighed).unwrap();
        assert_eq!(toml::from_str::<GpConfig>(&text).unwrap(), weighed);
        assert!(
            !toml::to_string(&cfg)
                .unwrap()
                .contains("infer_as_training_task")
        );
    }

    #[test]
    fn a_continued_fit_starts_where_the_last_one_ended_and_gains_inducing_points() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let phases = [-0.8, 0.0, 0.8];
        let cfg = GpConfig {
            inducing: 40,
            latent_dim: 1,
            lr: 2e-2,
            steps: 300,
            batch_episodes: 2,
            batching: Batching::Epochs,
            ..GpConfig::default()
        };
        let small: Vec<GpTask> = phases
            .iter()
            .map(|&p| phase_task(p, 1, 10, &mut rng))
            .collect();
        let first = fit_new(&small, &cfg, &mut rng, |_, _| {}).unwrap();
        assert_eq!(first.outputs[0].z.ncols(), 30, "as many as the points");
        // saved and read back: the same model
        let bytes = postcard::to_stdvec(&first).unwrap();
        assert_eq!(postcard::from_bytes::<Svgp>(&bytes).unwrap(), first);
        let mut state = crate::gp::svgp::SvgpState::from(first.clone());
        state.params.pop();
        let e = Svgp::try_from(state).unwrap_err();
        assert!(e.contains("has 565 parameters, not 564"), "{e}");
        // one more episode of every task
        let more: Vec<GpTask> = small
            .iter()
            .zip(phases)
            .map(|(t, p)| {
                let mut t = t.clone();
                t.episodes.extend(phase_task(p, 1, 10, &mut rng).episodes);
                t
            })
            .collect();
        let none = GpConfig {
            steps: 0,
            ..cfg.clone()
        };
        let grown = fit_more(first.clone(), &more, &none, &mut rng, |_, _| {}).unwrap();
        let (a, b) = (&first.outputs[0], &grown.outputs[0]);
        assert_eq!(b.z.ncols(), 40);
        assert_eq!(b.z.columns(0, 30), a.z);
        assert_eq!(b.m.rows(0, 30), a.m);
        assert_eq!(b.l.view((0, 0), (30, 30)), a.l);
        assert_eq!(b.kernel, a.kernel);
        assert_eq!(grown.tasks, first.tasks);
        assert!(b.m.rows(30, 10).iter().all(|&v| v == 0.0));
        assert_eq!(
            b.l.view((30, 30), (10, 10)),
            DMatrix::<f64>::identity(10, 10)
        );
        // the new inducing inputs are data points (their x)
        let input = |c: usize| b.z.view((0, c), (1, 1)).clone_owned();
        for c in 30..40 {
            assert!(
                more.iter()
                    .flat_map(|t| &t.episodes)
                    .any(|(ex, _)| (0..ex.ncols()).any(|k| ex.column(k) == input(c).column(0))),
                "column {c}"
            );
        }
        // continuing starts from a far better bound than a fresh fit's first step
        let mut first_bound = |model: Svgp| {
            let mut m = model;
            let one = GpConfig {
                steps: 1,
                ..cfg.clone()
            };
            fit(&mut m, &more, &one, Moving::All, 1, &mut rng, |_, _| {}).unwrap()[0]
        };
        let fresh = init_model(&more, &cfg, &mut ChaCha8Rng::seed_from_u64(12)).unwrap();
        let warm = first_bound(grown);
        let cold = first_bound(fresh);
        assert!(warm > cold + 10.0, "warm {warm} vs cold {cold}");
        assert!(fit_more(first, &more[..2], &cfg, &mut rng, |_, _| {}).is_err());
    }

    /// A model whose inducing inputs sit on all of one task's points grows onto another task's points
    /// only, each once; with every point taken, it does not grow.
    #[test]
    fn new_inducing_inputs_go_where_the_model_has_none() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let a = phase_task(0.0, 2, 10, &mut rng);
        let b = phase_task(0.0, 1, 10, &mut rng);
        let cfg = GpConfig {
            inducing: 26,
            latent_dim: 0,
            ..GpConfig::default()
        };
        let mut model = init_model(std::slice::from_ref(&a), &cfg, &mut rng).unwrap();
        assert_eq!(model.outputs[0].z.ncols(), 20);
        let both = GpTask {
            label: "a and b".into(),
            episodes: a.episodes.iter().chain(&b.episodes).cloned().collect(),
        };
        grow_inducing(&mut model, std::slice::from_ref(&both), &cfg, &mut rng);
        let z = &model.outputs[0].z;
        assert_eq!(z.ncols(), 26);
        let mut new: Vec<f64> = (20..26).map(|c| z[(0, c)]).collect();
        assert!(
            new.iter().all(|v| b.episodes[0].0.iter().any(|w| w == v)),
            "{new:?}"
        );
        new.sort_by(f64::total_cmp);
        new.dedup();
        assert_eq!(new.len(), 6, "a point twice");
        // all 30 points taken: 30 at most
        let all = GpConfig {
            inducing: 100,
            ..cfg
        };
        grow_inducing(&mut model, std::slice::from_ref(&both), &all, &mut rng);
        assert_eq!(model.outputs[0].z.ncols(), 30);
        grow_inducing(&mut model, std::slice::from_ref(&both), &all, &mut rng);
        assert_eq!(model.outputs[0].z.ncols(), 30);
    }

    #[test]
    fn bad_data_is_refused_with_the_task_named() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let cfg = GpConfig::default();
        assert!(init_model(&[GpTask::default()], &cfg, &mut rng).is_err());
        let t = GpTask {
            label: "odd".into(),
            episodes: vec![
                (DMatrix::zeros(2, 3), DMatrix::zeros(1, 3)),
                (DMatrix::zeros(3, 3), DMatrix::zeros(1, 3)),
            ],
        };
        let e = init_model(&[t], &cfg, &mut rng).unwrap_err().to_string();
        assert!(e.contains("task odd"), "{e}");
        // one point in one task, and an empty task beside it: fits
        let tasks = vec![
            GpTask {
                label: "one".into(),
                episodes: vec![(
                    DMatrix::from_element(1, 1, 0.5),
                    DMatrix::from_element(1, 1, 0.2),
                )],
            },
            GpTask::default(),
        ];
        let small = GpConfig { steps: 20, ..cfg };
        let mut model = init_model(&tasks, &small, &mut rng).unwrap();
        assert_eq!(model.outputs[0].z.ncols(), 1);
        let trace = fit(
            &mut model,
            &tasks,
            &small,
            Moving::All,
            20,
            &mut rng,
            |_, _| {},
        )
        .unwrap();
        assert!(trace.iter().all(|v| v.is_finite()));
    }
}

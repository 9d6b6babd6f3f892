//! The learning subcommands of `pacoh`: `meta-train`, `adapt`, `eval`, `meta-eval`, `gen-data`.
//!
//! `meta-train`, `adapt` and `meta-eval` take `--config` and `--seed`, give the same numbers for the same
//! seed, show a progress bar on a terminal, and write the resolved configuration next to their output
//! (`<output>.config.toml`; for `meta-eval`, next to its `--out` file). Every output is written atomically.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde_json::json;

use pacoh_learn::bayes::bnn::Posterior;
use pacoh_learn::bayes::metrics::{self, Metrics};
use pacoh_learn::bayes::pacoh::{self, Priors};
use pacoh_learn::config::Config;
use pacoh_learn::data::sinusoid::{self, SinusoidSpec};
use pacoh_learn::data::{self, Dataset};
use pacoh_learn::formats::model_file;

/// Options every learning command shares.
#[derive(Debug, Args)]
pub struct Common {
    /// TOML configuration (every hyperparameter; absent keys keep the reference's defaults).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seed of every random draw (overrides the configuration's `seed`).
    #[arg(long)]
    pub seed: Option<u64>,
}

impl Common {
    fn resolve(&self) -> Result<Config> {
        let mut cfg = Config::load(self.config.as_deref())?;
        if let Some(s) = self.seed {
            cfg.seed = s;
        }
        Ok(cfg)
    }
}

/// `pacoh meta-train`.
#[derive(Debug, Args)]
pub struct MetaTrainArgs {
    /// Meta-training data: CSV files or directories (a directory means its meta_train.csv, else all its .csv).
    #[arg(long, required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// Output priors file.
    #[arg(long)]
    pub out: PathBuf,
    /// SVGD steps (overrides meta_train.iterations).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Also save the priors every N steps, as `<out>.step<N>` (to choose the number of steps on validation
    /// tasks: meta-training for too long overfits the meta-training tasks).
    #[arg(long)]
    pub save_every: Option<usize>,
    #[command(flatten)]
    #[allow(missing_docs)]
    pub common: Common,
}

/// `pacoh adapt`.
#[derive(Debug, Args)]
pub struct AdaptArgs {
    /// Meta-learned priors; without it, the BNN with the fixed isotropic prior (no meta-learning).
    #[arg(long)]
    pub priors: Option<PathBuf>,
    /// The target task's data (one CSV file or directory, same columns as the meta-training data).
    #[arg(long)]
    pub data: PathBuf,
    /// Which task of the file (by its `task` label) when it holds several.
    #[arg(long)]
    pub task: Option<String>,
    /// Output posterior file.
    #[arg(long)]
    pub out: PathBuf,
    /// SVGD steps (overrides adapt.iterations).
    #[arg(long)]
    pub iterations: Option<usize>,
    #[command(flatten)]
    #[allow(missing_docs)]
    pub common: Common,
}

/// `pacoh train-policy`.
#[derive(Debug, Args)]
pub struct TrainPolicyArgs {
    /// The dynamics model: a posterior file from `pacoh adapt` (a delta-state model: observation + action →
    /// change of the observation).
    #[arg(long)]
    pub model: PathBuf,
    /// The target task's data (CSV or the car's `.pcohlog` logs): its observations are the start states of
    /// the model rollouts.
    #[arg(long)]
    pub data: PathBuf,
    /// Which task of the data (by its `task` label) when it holds several.
    #[arg(long)]
    pub task: Option<String>,
    /// The environment whose reward the policy maximises: car, pendulum, sparse-pendulum, cartpole,
    /// sparse-cartpole.
    #[arg(long, default_value = "car")]
    pub env: String,
    /// Output policy file.
    #[arg(long)]
    pub out: PathBuf,
    /// Gradient steps (overrides sac.gradient_steps).
    #[arg(long)]
    pub steps: Option<usize>,
    /// After training, drive the simulated plant with this task (e.g. `slick-slick-200g-fast`) for one episode
    /// with the deterministic policy and print its return.
    #[arg(long)]
    pub eval_task: Option<String>,
    #[command(flatten)]
    #[allow(missing_docs)]
    pub common: Common,
}

/// `pacoh eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Posterior file (from `pacoh adapt`).
    #[arg(long)]
    pub model: PathBuf,
    /// Test data (all its points are scored, or those of --task).
    #[arg(long)]
    pub data: PathBuf,
    /// Score only the task with this `task` label.
    #[arg(long)]
    pub task: Option<String>,
    /// Also draw the predictive distribution and the points as an SVG plot (one input, one output).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `pacoh meta-eval`.
#[derive(Debug, Args)]
pub struct MetaEvalArgs {
    /// Meta-learned priors (not with --no-meta).
    #[arg(long, required_unless_present = "no_meta", conflicts_with = "no_meta")]
    pub priors: Option<PathBuf>,
    /// Context points of the meta-test tasks (the posterior is fitted on these).
    #[arg(long)]
    pub context: PathBuf,
    /// Query points of the same tasks (the metrics are computed on these).
    #[arg(long)]
    pub query: PathBuf,
    /// The BNN with the fixed isotropic prior instead of the meta-learned priors.
    #[arg(long)]
    pub no_meta: bool,
    /// Posterior SVGD steps per task (overrides adapt.iterations).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Evaluate only the first N tasks.
    #[arg(long)]
    pub max_tasks: Option<usize>,
    /// Also write the per-task results and the summary as JSON to this file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also draw the calibration curve (averaged over tasks) as an SVG plot.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    #[allow(missing_docs)]
    pub common: Common,
}

/// `pacoh gen-data`.
#[derive(Debug, Subcommand)]
pub enum GenData {
    /// The PACOH paper's sinusoid benchmark: meta_train.csv, meta_test_context.csv, meta_test_query.csv and
    /// the tasks' parameters.
    Sinusoid {
        /// Output directory (created if needed).
        #[arg(long)]
        out: PathBuf,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Meta-training tasks.
        #[arg(long, default_value_t = 20)]
        train_tasks: usize,
        /// Points per meta-training task.
        #[arg(long, default_value_t = 5)]
        train_points: usize,
        /// Meta-test tasks.
        #[arg(long, default_value_t = 100)]
        test_tasks: usize,
        /// Context points per meta-test task.
        #[arg(long, default_value_t = 5)]
        context_points: usize,
        /// Query points per meta-test task.
        #[arg(long, default_value_t = 100)]
        query_points: usize,
    },
}

fn bar(len: usize, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len as u64);
    let style = ProgressStyle::with_template(
        "{prefix} [{bar:30}] {pos}/{len} {elapsed_precise} (eta {eta}) {msg}",
    )
    .map(|s| s.progress_chars("=> "));
    if let Ok(s) = style {
        pb.set_style(s);
    }
    pb.set_prefix(what.to_string());
    pb
}

/// Updates a step progress bar every `every` steps (drawing on every step would cost more than the step).
fn tick(pb: &ProgressBar, step: usize, total: usize, msg: impl FnOnce() -> String) {
    let every = (total / 200).max(1);
    if step.is_multiple_of(every) || step + 1 == total {
        pb.set_position(step as u64 + 1);
        pb.set_message(msg());
    }
}

/// `path` with `suffix` appended to its file name (`priors.pacoh` → `priors.pacoh.step5000`).
pub fn sibling(path: &Path, suffix: &str) -> PathBuf {
    let mut name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(suffix);
    path.with_file_name(name)
}

fn show_paths(paths: &[PathBuf]) -> String {
    paths
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Checks that a dataset fits a model: input and output dimensions, and what the outputs are.
fn check_fits(
    d: &Dataset,
    shape: &pacoh_learn::numerics::net::MlpShape,
    target: pacoh_core::Target,
    what: &Path,
) -> Result<()> {
    let (input, output) = (shape.input_dim, shape.output_dim);
    if d.input_dim() != input || d.output_dim() != output {
        bail!(
            "{} has {} inputs and {} outputs, the model {input} and {output}",
            what.display(),
            d.input_dim(),
            d.output_dim()
        );
    }
    if d.target != target {
        bail!(
            "{}: the data's outputs are {}, the model's {}",
            what.display(),
            d.target.name(),
            target.name()
        );
    }
    Ok(())
}

/// Runs `pacoh meta-train`.
pub fn meta_train(a: &MetaTrainArgs) -> Result<()> {
    let mut cfg = a.common.resolve()?;
    if let Some(n) = a.iterations {
        cfg.meta_train.iterations = n;
    }
    if a.save_every == Some(0) {
        bail!("--save-every must be at least 1");
    }
    let data = data::read_paths(&a.data)?;
    let norm = data::fit_normalization(&data);
    let tasks: Vec<_> = data
        .tasks
        .iter()
        .map(|t| data::normalize_task(&norm, t))
        .collect();
    let shape = cfg.model.shape(data.input_dim(), data.output_dim());
    println!(
        "meta-training {} priors on {} tasks ({} points), network {:?} ({} parameters), {} steps",
        cfg.meta_train.priors,
        tasks.len(),
        data.n_points(),
        shape.hidden,
        shape.n_params(),
        cfg.meta_train.iterations
    );
    let pb = bar(cfg.meta_train.iterations, "meta-train");
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let t0 = Instant::now();
    let total = cfg.meta_train.iterations;
    let mut last = None;
    let mut saved = Vec::new();
    let mut save_error = None;
    let priors = pacoh::meta_train(
        &shape,
        &cfg.meta_train,
        &tasks,
        &mut rng,
        |i, st, learner| {
            last = Some(st);
            tick(&pb, i, total, || format!("log q {:.3}", st.log_prob));
            let due = a
                .save_every
                .is_some_and(|e| (i + 1).is_multiple_of(e) && i + 1 < total);
            if due && save_error.is_none() {
                let path = sibling(&a.out, &format!(".step{}", i + 1));
                let p = Priors {
                    shape: shape.clone(),
                    norm: norm.clone(),
                    target: data.target,
                    priors: learner.priors(),
                };
                // once a save failed (or the priors stopped being finite), no further saves are tried
                match p
                    .validate()
                    .and_then(|()| model_file::save_priors(&path, &p))
                {
                    Ok(()) => saved.push(path),
                    Err(e) => save_error = Some(e),
                }
            }
        },
    );
    if let Some(e) = save_error {
        let kept = if saved.is_empty() {
            String::new()
        } else {
            format!(" (intermediate priors kept: {})", show_paths(&saved))
        };
        return Err(e.context(format!("cannot save intermediate priors{kept}")));
    }
    pb.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    let out = Priors {
        shape,
        norm,
        target: data.target,
        priors,
    };
    out.validate().with_context(|| {
        if saved.is_empty() {
            "meta-training diverged".to_string()
        } else {
            format!(
                "meta-training diverged (intermediate priors kept: {})",
                show_paths(&saved)
            )
        }
    })?;
    model_file::save_priors(&a.out, &out)?;
    let cpath = cfg.write_next_to(&a.out)?;
    println!(
        "wrote {} ({} priors, {} steps in {secs:.2} s, {:.3} ms per step, final log q {:.4}); config {}",
        a.out.display(),
        out.priors.len(),
        total,
        1e3 * secs / total.max(1) as f64,
        last.map_or(f64::NAN, |s| s.log_prob),
        cpath.display()
    );
    if !saved.is_empty() {
        println!(
            "intermediate priors: {}",
            saved
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    Ok(())
}

fn pick_task(d: &Dataset, label: Option<&str>, file: &Path) -> Result<usize> {
    match label {
        Some(l) => d
            .tasks
            .iter()
            .position(|t| t.label == l)
            .with_context(|| format!("{}: no task {l:?}", file.display())),
        None if d.tasks.len() == 1 => Ok(0),
        None => bail!(
            "{} holds {} tasks; choose one with --task (labels: {})",
            file.display(),
            d.tasks.len(),
            d.tasks
                .iter()
                .take(10)
                .map(|t| t.label.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// Runs `pacoh adapt`.
pub fn adapt(a: &AdaptArgs) -> Result<()> {
    let mut cfg = a.common.resolve()?;
    if let Some(n) = a.iterations {
        cfg.adapt.iterations = n;
    }
    let data = data::read_paths(std::slice::from_ref(&a.data))?;
    let ti = pick_task(&data, a.task.as_deref(), &a.data)?;
    let priors = a
        .priors
        .as_deref()
        .map(model_file::load_priors)
        .transpose()?;
    let pb = bar(cfg.adapt.iterations, "adapt");
    let total = cfg.adapt.iterations;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let t0 = Instant::now();
    let progress = |i: usize, obj: f64| tick(&pb, i, total, || format!("log post {obj:.3}"));
    let post = match &priors {
        Some(p) => {
            check_fits(&data, &p.shape, p.target, &a.data)?;
            p.adapt(&data.tasks[ti], &cfg.adapt, &mut rng, progress)
        }
        None => {
            let shape = cfg.model.shape(data.input_dim(), data.output_dim());
            Posterior::fit_fixed_prior(&shape, &data, ti, &cfg.adapt, &mut rng, progress)
        }
    };
    pb.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    post.validate().context("posterior inference diverged")?;
    model_file::save_posterior(&a.out, &post)?;
    let cpath = cfg.write_next_to(&a.out)?;
    println!(
        "wrote {} ({} particles, {} from {} points, {} steps in {secs:.2} s); config {}",
        a.out.display(),
        post.particles.len(),
        if priors.is_some() {
            "meta-learned priors"
        } else {
            "fixed prior"
        },
        data.task_len(ti),
        total,
        cpath.display()
    );
    Ok(())
}

/// `pacoh train-policy`: SAC on the posterior's model (`[sac]` of the configuration), rollouts from the
/// target data's observations, the policy saved with the resolved configuration next to it.
pub fn train_policy(a: &TrainPolicyArgs) -> Result<()> {
    let mut cfg = a.common.resolve()?;
    if let Some(n) = a.steps {
        cfg.sac.gradient_steps = n;
        cfg.check()?;
    }
    let post = model_file::load_posterior(&a.model)?;
    let plant = firmware_sim::plant::by_name(&a.env, None)?;
    // Check the evaluation task before the training, not after it.
    let mut eval_plant = a
        .eval_task
        .as_deref()
        .map(|t| firmware_sim::plant::by_name(&a.env, Some(t)))
        .transpose()?;
    let (ds, da) = (plant.obs_dim(), plant.action_dim());
    if post.target != pacoh_core::Target::Delta
        || post.shape.output_dim != ds
        || post.shape.input_dim != ds + da
    {
        bail!(
            "{} is not a dynamics model of {} ({} observations + {} actions → change of the observation); it maps {} → {} ({})",
            a.model.display(),
            a.env,
            ds,
            da,
            post.shape.input_dim,
            post.shape.output_dim,
            post.target.name()
        );
    }
    let data = data::read_paths(std::slice::from_ref(&a.data))?;
    let ti = pick_task(&data, a.task.as_deref(), &a.data)?;
    check_fits(&data, &post.shape, post.target, &a.data)?;
    let starts: Vec<Vec<f32>> = data.tasks[ti]
        .x
        .chunks_exact(ds + da)
        .map(|row| row[..ds].to_vec())
        .collect();
    let env = pacoh_learn::policy::sac::EnvSpec::unit_actions(
        plant.reward_task(),
        post.norm.input_mean[..ds].to_vec(),
        post.norm.input_std[..ds].to_vec(),
    );
    let total = cfg.sac.gradient_steps;
    let pb = bar(total, "sac");
    let t0 = Instant::now();
    let policy = pacoh_learn::policy::sac::train(&post, &env, &starts, &cfg.sac, cfg.seed, |st| {
        tick(&pb, st.step, total, || {
            format!(
                "critic {:.3} actor {:.3} α {:.3} rollout reward {:.2}",
                st.critic_loss, st.actor_loss, st.alpha, st.rollout_reward
            )
        })
    })?;
    pb.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    model_file::save_policy(&a.out, &policy)?;
    let cpath = cfg.write_next_to(&a.out)?;
    println!(
        "wrote {} (actor {} → {:?} → {} actions, {} gradient steps in {secs:.1} s from {} start states); config {}",
        a.out.display(),
        ds,
        policy.shape.hidden,
        da,
        total,
        starts.len(),
        cpath.display()
    );
    if let (Some(task), Some(p)) = (&a.eval_task, eval_plant.as_mut()) {
        let ret = pacoh_experiment::plants::rollout_return(&policy, p.as_mut(), cfg.seed);
        println!(
            "one episode on the simulated {} ({task}): return {ret:.2}",
            a.env
        );
    }
    Ok(())
}

fn metrics_json(m: &Metrics) -> serde_json::Value {
    json!({"rmse": m.rmse, "nll": m.nll, "calibration_error": m.calibration, "coverage": m.coverage})
}

/// Runs `pacoh eval`.
pub fn eval(a: &EvalArgs) -> Result<()> {
    let post = model_file::load_posterior(&a.model)?;
    let mut data = data::read_paths(std::slice::from_ref(&a.data))?;
    check_fits(&data, &post.shape, post.target, &a.data)?;
    if let Some(label) = &a.task {
        let i = pick_task(&data, Some(label), &a.data)?;
        data.tasks = vec![data.tasks.swap_remove(i)];
    }
    let (x, y): (Vec<f32>, Vec<f32>) = (
        data.tasks
            .iter()
            .flat_map(|t| t.x.iter().copied())
            .collect(),
        data.tasks
            .iter()
            .flat_map(|t| t.y.iter().copied())
            .collect(),
    );
    let pred = post.predict(&x);
    let m = metrics::evaluate(&pred, &y);
    if let Some(path) = &a.plot {
        let all = data::Task {
            label: "all".into(),
            x: x.clone(),
            y: y.clone(),
            episodes: None,
        };
        let name = |p: &Path| {
            p.file_name().map_or_else(
                || p.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            )
        };
        let task = a
            .task
            .as_deref()
            .map(|t| format!(", task {t}"))
            .unwrap_or_default();
        let title = format!("{} on {}{task}", name(&a.model), name(&a.data));
        pacoh_learn::report::predictions_svg(path, &post, &all, None, &title)?;
    }
    // the particles' learned likelihood std (data units), averaged over particles, per output
    let d = post.shape.output_dim;
    let lik_std: Vec<f64> = (0..d)
        .map(|k| pred.stds.iter().map(|s| f64::from(s[k])).sum::<f64>() / pred.stds.len() as f64)
        .collect();
    if a.json {
        let mut v = metrics_json(&m);
        v["points"] = json!(data.n_points());
        v["likelihood_std"] = json!(lik_std);
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "{} points: RMSE {:.4}, NLL per point {:.4}, calibration error {:.4}; learned likelihood std {:.4?}",
            data.n_points(),
            m.rmse,
            m.nll,
            m.calibration,
            lik_std
        );
    }
    Ok(())
}

/// Runs `pacoh meta-eval`.
pub fn meta_eval(a: &MetaEvalArgs) -> Result<()> {
    let mut cfg = a.common.resolve()?;
    if let Some(n) = a.iterations {
        cfg.adapt.iterations = n;
    }
    let ctx = data::read_paths(std::slice::from_ref(&a.context))?;
    let qry = data::read_paths(std::slice::from_ref(&a.query))?;
    ctx.check_same_columns(&qry, "context and query")?;
    let priors = if a.no_meta {
        None
    } else {
        let p = a
            .priors
            .as_deref()
            .context("--priors is needed (or --no-meta)")?;
        let p = model_file::load_priors(p)?;
        check_fits(&ctx, &p.shape, p.target, &a.context)?;
        Some(p)
    };
    let mut pairs = Vec::new();
    for (i, t) in ctx.tasks.iter().enumerate() {
        let q = qry.task(&t.label).with_context(|| {
            format!(
                "{}: no query points for task {:?}",
                a.query.display(),
                t.label
            )
        })?;
        pairs.push((i, q));
    }
    if let Some(q) = qry.tasks.iter().find(|q| ctx.task(&q.label).is_none()) {
        bail!(
            "{}: no context points for task {:?}",
            a.context.display(),
            q.label
        );
    }
    if let Some(n) = a.max_tasks {
        if n == 0 {
            bail!("--max-tasks must be at least 1");
        }
        pairs.truncate(n);
    }
    let shape = cfg.model.shape(ctx.input_dim(), ctx.output_dim());
    let pb = bar(
        pairs.len(),
        if a.no_meta {
            "meta-eval (no meta)"
        } else {
            "meta-eval"
        },
    );
    let t0 = Instant::now();
    let results: Vec<(String, Metrics, f64)> = pairs
        .par_iter()
        .map(|&(i, q)| {
            let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
            rng.set_stream(i as u64);
            let t = Instant::now();
            let post = match &priors {
                Some(p) => p.adapt(&ctx.tasks[i], &cfg.adapt, &mut rng, |_, _| {}),
                None => {
                    Posterior::fit_fixed_prior(&shape, &ctx, i, &cfg.adapt, &mut rng, |_, _| {})
                }
            };
            let secs = t.elapsed().as_secs_f64();
            let m = metrics::evaluate(&post.predict(&q.x), &q.y);
            pb.inc(1);
            (ctx.tasks[i].label.clone(), m, secs)
        })
        .collect();
    pb.finish_and_clear();
    let wall = t0.elapsed().as_secs_f64();
    let per_task: Vec<Metrics> = results.iter().map(|r| r.1).collect();
    let s = metrics::summarize(&per_task);
    let fit_secs: f64 = results.iter().map(|r| r.2).sum::<f64>() / results.len().max(1) as f64;
    let summary = json!({
        "method": if a.no_meta { "bnn-svgd (fixed prior)" } else { "pacoh-nn" },
        "tasks": results.len(),
        "mean": metrics_json(&s.mean),
        "std_over_tasks": metrics_json(&s.std),
        "levels": metrics::levels(),
        "adaptation_seconds_per_task": fit_secs,
        "wall_seconds": wall,
        "threads": rayon::current_num_threads(),
    });
    if let Some(out) = &a.out {
        let per: Vec<_> = results
            .iter()
            .map(|(l, m, t)| {
                let mut v = metrics_json(m);
                v["task"] = json!(l);
                v["adaptation_seconds"] = json!(t);
                v
            })
            .collect();
        let doc = json!({"summary": summary, "per_task": per});
        pacoh_learn::util::fs::write_atomically(
            out,
            serde_json::to_string_pretty(&doc)?.as_bytes(),
        )?;
        cfg.write_next_to(out)?;
    }
    if let Some(path) = &a.plot {
        let title = format!(
            "calibration over {} tasks ({})",
            results.len(),
            summary["method"].as_str().unwrap_or("")
        );
        pacoh_learn::report::calibration_svg(path, &metrics::levels(), &s.mean.coverage, &title)?;
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        println!(
            "{} tasks ({}): RMSE {:.4} ± {:.4}, NLL per point {:.4} ± {:.4}, calibration error {:.4} ± {:.4}",
            results.len(),
            summary["method"].as_str().unwrap_or(""),
            s.mean.rmse,
            s.std.rmse,
            s.mean.nll,
            s.std.nll,
            s.mean.calibration,
            s.std.calibration
        );
        println!(
            "coverage at the 20 levels 0.05 … 0.95: {}",
            s.mean
                .coverage
                .iter()
                .map(|c| format!("{c:.2}"))
                .collect::<Vec<_>>()
                .join(" ")
        );
        println!(
            "adaptation {fit_secs:.3} s per task ({} steps), {wall:.1} s wall on {} threads",
            cfg.adapt.iterations,
            rayon::current_num_threads()
        );
    }
    Ok(())
}

/// Runs `pacoh gen-data`.
pub fn gen_data(g: &GenData) -> Result<()> {
    match g {
        GenData::Sinusoid {
            out,
            seed,
            train_tasks,
            train_points,
            test_tasks,
            context_points,
            query_points,
        } => {
            let spec = SinusoidSpec {
                train_tasks: *train_tasks,
                train_points: *train_points,
                test_tasks: *test_tasks,
                context_points: *context_points,
                query_points: *query_points,
            };
            if [
                spec.train_tasks,
                spec.train_points,
                spec.test_tasks,
                spec.context_points,
                spec.query_points,
            ]
            .contains(&0)
            {
                bail!("every task and point count must be at least 1");
            }
            let files = sinusoid::generate(out, &spec, *seed)?;
            println!("wrote {} in {}", files.join(", "), out.display());
            Ok(())
        }
    }
}

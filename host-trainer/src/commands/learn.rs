//! `pacoh meta-train`, `adapt`, `eval` and `meta-eval`: PACOH-NN priors from a dataset's tasks, a posterior
//! on a target task (from the priors or a fixed prior), its scores on test data, and the meta-test over many
//! tasks (adapt to each task's context points, score on its query points).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde_json::json;

use pacoh_learn::bayes::bnn::Posterior;
use pacoh_learn::bayes::metrics::{self, Metrics};
use pacoh_learn::bayes::pacoh::{self, Priors};
use pacoh_learn::data::{self, Dataset};
use pacoh_learn::formats::model_file;

use pacoh_core::files::sibling;

use super::{Common, bar, check_fits, check_outputs, pick_task, show_paths, tick};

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

/// `pacoh eval`. Memory: the data, plus the particles' predictions for 4 096 points at a time.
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
    /// Replace an existing plot.
    #[arg(long)]
    pub force: bool,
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

/// At most this many checkpoints of one meta-training run (`--save-every`).
const MAX_CHECKPOINTS: usize = 10_000;

/// Runs `pacoh meta-train`.
pub fn meta_train(a: &MetaTrainArgs) -> Result<()> {
    let mut inputs: Vec<&Path> = a.data.iter().map(PathBuf::as_path).collect();
    inputs.extend(a.common.config.as_deref());
    let mut cfg = a.common.resolve()?;
    if let Some(n) = a.iterations {
        cfg.meta_train.iterations = n;
        cfg.check()?;
    }
    // The result, its resolved configuration and its checkpoints: all checked before the work.
    let mut outputs = vec![a.out.clone(), sibling(&a.out, ".config.toml")];
    if let Some(every) = a.save_every {
        let n = cfg.meta_train.iterations / every.max(1);
        if every == 0 || n > MAX_CHECKPOINTS {
            bail!(
                "--save-every must be at least 1 and write at most {MAX_CHECKPOINTS} checkpoints"
            );
        }
        outputs.extend((1..=n).map(|k| sibling(&a.out, &format!(".step{}", k * every))));
    }
    let outputs: Vec<&Path> = outputs.iter().map(PathBuf::as_path).collect();
    check_outputs(&inputs, a.common.force, &outputs)?;
    let data = data::read_paths(&a.data)?;
    let (norm, tasks) = data::normalize_all(&data);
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

/// Runs `pacoh adapt`.
pub fn adapt(a: &AdaptArgs) -> Result<()> {
    let mut inputs = vec![a.data.as_path()];
    inputs.extend(
        a.priors
            .as_deref()
            .into_iter()
            .chain(a.common.config.as_deref()),
    );
    let config = sibling(&a.out, ".config.toml");
    check_outputs(&inputs, a.common.force, &[&a.out, &config])?;
    let mut cfg = a.common.resolve()?;
    if let Some(n) = a.iterations {
        cfg.adapt.iterations = n;
        cfg.check()?;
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

fn metrics_json(m: &Metrics) -> serde_json::Value {
    json!({"rmse": m.rmse, "nll": m.nll, "calibration_error": m.calibration, "coverage": m.coverage})
}

/// Points predicted at a time by `pacoh eval`: its memory is the data (4 bytes per number, twice) plus
/// the predictions of this many points (particles × points × outputs × 4 bytes).
const EVAL_BATCH: usize = 4096;

/// Runs `pacoh eval`.
pub fn eval(a: &EvalArgs) -> Result<()> {
    let outputs: Vec<&Path> = a.plot.as_deref().into_iter().collect();
    check_outputs(&[&a.model, &a.data], a.force, &outputs)?;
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
    // Batch by batch: the predictions of every particle for EVAL_BATCH points at a time.
    let (di, d) = (post.shape.input_dim, post.shape.output_dim);
    let mut sums = metrics::MetricsSum::default();
    let mut lik_std = Vec::new();
    for (xb, yb) in x.chunks(EVAL_BATCH * di).zip(y.chunks(EVAL_BATCH * d)) {
        let pred = post.predict(xb);
        sums.add(&pred, yb);
        // the particles' learned likelihood std (data units, the same for every point), averaged over
        // particles, per output
        if lik_std.is_empty() {
            lik_std = (0..d)
                .map(|k| {
                    pred.stds.iter().map(|s| f64::from(s[k])).sum::<f64>() / pred.stds.len() as f64
                })
                .collect();
        }
    }
    let m = sums.finish();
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

/// The meta-test's task pairs: each context task with its query points (refused if either side lacks a
/// task), the first `max_tasks` of them.
fn task_pairs<'d>(
    a: &MetaEvalArgs,
    ctx: &Dataset,
    qry: &'d Dataset,
) -> Result<Vec<(usize, &'d data::Task)>> {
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
    Ok(pairs)
}

/// Runs `pacoh meta-eval`.
pub fn meta_eval(a: &MetaEvalArgs) -> Result<()> {
    let mut inputs = vec![a.context.as_path(), a.query.as_path()];
    inputs.extend(
        a.priors
            .as_deref()
            .into_iter()
            .chain(a.common.config.as_deref()),
    );
    let config = a.out.as_deref().map(|o| sibling(o, ".config.toml"));
    let outputs: Vec<&Path> = a
        .out
        .iter()
        .chain(&config)
        .chain(&a.plot)
        .map(PathBuf::as_path)
        .collect();
    check_outputs(&inputs, a.common.force, &outputs)?;
    let mut cfg = a.common.resolve()?;
    if let Some(n) = a.iterations {
        cfg.adapt.iterations = n;
        cfg.check()?;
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
    let pairs = task_pairs(a, &ctx, &qry)?;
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
    report_meta_eval(a, &cfg, &results, t0.elapsed().as_secs_f64())
}

/// Writes and prints the meta-test's results: the summary over tasks (JSON or text), the per-task file
/// (`--out`, with the resolved configuration next to it) and the calibration plot (`--plot`).
fn report_meta_eval(
    a: &MetaEvalArgs,
    cfg: &pacoh_learn::config::Config,
    results: &[(String, Metrics, f64)],
    wall: f64,
) -> Result<()> {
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
        pacoh_core::files::write_atomically(out, serde_json::to_string_pretty(&doc)?.as_bytes())?;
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

//! `pacoh experiment`: the closed loop of seed 1 (Alg. 1) on a simulated plant — collect meta-training data
//! on training tasks, meta-learn priors, then on each test task run episodes with iCEM planning on the model,
//! re-fitting the posterior on all of that task's data after every episode — for several agents:
//!
//! - `pacoh-rl`: meta-learned priors, optimistic planning (H-UCRL, `μ + β·η⊙σ`);
//! - `pacoh-rl-greedy`: meta-learned priors, planning on the mean;
//! - `hucrl`: BNN-SVGD with a fixed prior (no meta-learning), optimistic;
//! - `pets-ds`: BNN-SVGD with a fixed prior, next states sampled from `N(μ, σ²)`;
//! - `oracle`: iCEM on the true plant.
//!
//! The first episode of a meta-learning agent plans on networks drawn from its priors; the agents without
//! meta-learning have no model yet and explore with the colored-noise policy. Test-task data never enters
//! meta-training (test tasks are drawn from a different seed stream).
//!
//! This is the first version of the loop (issue 5): in process only (no `--via-firmware` yet), one CSV of
//! every episode and a summary; see the issue notes for what is still missing.

use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use nalgebra::DMatrix;
use pacoh_core::icem::{IcemConfig, Objective};
use pacoh_core::planning::Exploration;
use pacoh_core::reward::Task as RewardTask;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::bnn::{Posterior, PosteriorConfig};
use crate::data::{Dataset, Task};
use crate::net::{self, MlpShape, Tape};
use crate::pacoh::{MetaConfig, Priors};
use firmware_sim::oracle::{oracle_episodes, planner, run_episode};
use firmware_sim::plant;

/// The agents.
pub const AGENTS: &[&str] = &["pacoh-rl", "pacoh-rl-greedy", "hucrl", "pets-ds", "oracle"];

/// `pacoh experiment`.
#[derive(Debug, Args)]
pub struct ExperimentArgs {
    /// Environment (a plant of `firmware-sim plants`: car, pendulum, sparse-pendulum, cartpole,
    /// sparse-cartpole).
    #[arg(long, default_value = "pendulum")]
    pub env: String,
    /// Agents, comma-separated (pacoh-rl, pacoh-rl-greedy, hucrl, pets-ds, oracle).
    #[arg(long, value_delimiter = ',', default_value = "pacoh-rl,hucrl,oracle")]
    pub agents: Vec<String>,
    /// Seeds (task draws, data, models, planners): 0..N.
    #[arg(long, default_value_t = 1)]
    pub seeds: u64,
    /// Meta-training tasks.
    #[arg(long, default_value_t = 6)]
    pub train_tasks: usize,
    /// Exploration episodes collected per meta-training task.
    #[arg(long, default_value_t = 3)]
    pub meta_episodes: u32,
    /// Test tasks.
    #[arg(long, default_value_t = 2)]
    pub test_tasks: usize,
    /// Episodes per test task.
    #[arg(long, default_value_t = 5)]
    pub episodes: usize,
    /// Meta-training steps (PACOH-NN).
    #[arg(long, default_value_t = 2000)]
    pub meta_iterations: usize,
    /// SVGD steps of each posterior re-fit.
    #[arg(long, default_value_t = 1000)]
    pub adapt_iterations: usize,
    /// Optimism β of the optimistic agents.
    #[arg(long, default_value_t = 1.0)]
    pub beta: f32,
    /// Planning horizon.
    #[arg(long, default_value_t = 16)]
    pub horizon: usize,
    /// iCEM population.
    #[arg(long, default_value_t = 100)]
    pub population: usize,
    /// iCEM iterations per step.
    #[arg(long, default_value_t = 3)]
    pub iterations: usize,
    /// Output folder (episodes.csv, summary.csv, config.toml).
    #[arg(long)]
    pub out: PathBuf,
}

/// The posterior as a batched planning objective: all sequences advance one step at a time, every
/// particle's network evaluated on the whole batch at once.
struct PosteriorObjective<'a> {
    post: &'a Posterior,
    start: Vec<f32>,
    action_dim: usize,
    task: RewardTask,
    mode: Exploration,
    rng: pacoh_core::rng::SplitMix64,
}

impl Objective for PosteriorObjective<'_> {
    fn returns(&mut self, seqs: &[f32], n: usize, h: usize, dim: usize, out: &mut [f32]) {
        let ds = self.start.len();
        let da = self.action_dim;
        let norm = &self.post.norm;
        let p = self.post.shape.n_params();
        let mut s: Vec<f32> = (0..n).flat_map(|_| self.start.iter().copied()).collect();
        let mut alive = vec![true; n];
        out.iter_mut().take(n).for_each(|r| *r = 0.0);
        let delta = matches!(self.post.target, pacoh_core::Target::Delta);
        for t in 0..h {
            let step = |i: usize| &seqs[(i * h + t) * dim..(i * h + t + 1) * dim];
            let x = DMatrix::from_fn(ds + da, n, |r, i| {
                let v = if r < ds {
                    s[i * ds + r]
                } else {
                    step(i)[r - ds]
                };
                (v - norm.input_mean[r]) / norm.input_std[r]
            });
            let preds: Vec<DMatrix<f32>> = self
                .post
                .particles
                .par_iter()
                .map(|th| {
                    let mut tape = Tape::default();
                    net::forward(&self.post.shape, &th[..p], x.as_view(), &mut tape);
                    tape.output().clone()
                })
                .collect();
            let np = preds.len() as f32;
            for i in 0..n {
                let (action, eta) = step(i).split_at(da);
                let mut next = vec![0.0f32; ds];
                for (k, nk) in next.iter_mut().enumerate() {
                    let ys = preds
                        .iter()
                        .map(|m| norm.output_mean[k] + norm.output_std[k] * m[(k, i)]);
                    let mean = ys.clone().sum::<f32>() / np;
                    let var = ys.map(|y| (y - mean) * (y - mean)).sum::<f32>() / np;
                    let (mu, sd) = (mean + if delta { s[i * ds + k] } else { 0.0 }, var.sqrt());
                    *nk = match self.mode {
                        Exploration::Greedy => mu,
                        Exploration::Optimistic { beta } => {
                            mu + beta * eta.get(k).copied().unwrap_or(0.0).clamp(-1.0, 1.0) * sd
                        }
                        Exploration::Sampled { .. } => mu + sd * self.rng.normal(),
                    };
                }
                if alive[i] {
                    out[i] += self.task.reward(&next, action);
                    alive[i] = !self.task.terminated(&next);
                }
                s[i * ds..(i + 1) * ds].copy_from_slice(&next);
            }
        }
    }
}

/// One row of the episodes CSV.
#[derive(Clone, Debug)]
struct Row {
    agent: String,
    seed: u64,
    task: String,
    episode: usize,
    ret: f64,
    steps: usize,
    seconds: f64,
    fit_seconds: f64,
}

fn shape_for(ds: usize, da: usize) -> MlpShape {
    MlpShape {
        input_dim: ds + da,
        hidden: vec![32, 32],
        output_dim: ds,
        activation: pacoh_core::Activation::Relu,
    }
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

/// Runs the experiment.
pub fn run(a: &ExperimentArgs) -> Result<()> {
    for ag in &a.agents {
        if !AGENTS.contains(&ag.as_str()) {
            bail!("unknown agent '{ag}' (valid: {})", AGENTS.join(", "));
        }
    }
    let probe = plant::by_name(&a.env, None)?;
    let (ds, da) = (probe.obs_dim(), probe.action_dim());
    let shape = shape_for(ds, da);
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let icem = IcemConfig {
        horizon: a.horizon,
        population: a.population,
        iterations: a.iterations,
        ..IcemConfig::default()
    };
    let meta_cfg = MetaConfig {
        priors: 3,
        samples_per_prior: 3,
        batch_size: 32,
        iterations: a.meta_iterations,
        ..MetaConfig::default()
    };
    let post_cfg = PosteriorConfig {
        iterations: a.adapt_iterations,
        batch_size: 32,
        particles_per_prior: 3,
        particles: 9,
        ..PosteriorConfig::default()
    };
    let mut rows: Vec<Row> = Vec::new();
    for seed in 0..a.seeds {
        let train_names = firmware_sim::collect::random_task_names(a.train_tasks, 1000 + seed);
        let test_names = firmware_sim::collect::random_task_names(a.test_tasks, 2000 + seed);
        let needs_priors = a.agents.iter().any(|g| g.starts_with("pacoh-rl"));
        let priors = if needs_priors {
            eprintln!(
                "seed {seed}: collecting meta-training data on {} tasks",
                train_names.len()
            );
            let plan = firmware_sim::collect::CollectPlan {
                plant: a.env.clone(),
                tasks: train_names.clone(),
                episodes: a.meta_episodes,
                policy: pacoh_core::protocol::PolicyKind::Random {
                    beta: 2.0,
                    scale: 0.5,
                },
                seed,
                max_steps: None,
            };
            let mut meta = None::<Dataset>;
            for t in 0..train_names.len() {
                let log = firmware_sim::collect::collect_task(&plan, t)?;
                let lf = pacoh_core::logfile::LogFile {
                    header: log.header,
                    records: log.records,
                    missing: 0,
                };
                let d = crate::data::log_dataset(&lf)?;
                match &mut meta {
                    None => meta = Some(d),
                    Some(m) => m.tasks.extend(d.tasks),
                }
            }
            let meta = meta.context("no meta-training task")?;
            let norm = crate::data::fit_normalization(&meta);
            let tasks: Vec<_> = meta
                .tasks
                .iter()
                .map(|t| crate::data::normalize_task(&norm, t))
                .collect();
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let t0 = Instant::now();
            let p = crate::pacoh::meta_train(&shape, &meta_cfg, &tasks, &mut rng, |_, _, _| {});
            eprintln!(
                "seed {seed}: meta-trained {} priors on {} transitions in {:.1} s",
                p.len(),
                meta.n_points(),
                t0.elapsed().as_secs_f64()
            );
            Some(Priors {
                shape: shape.clone(),
                norm,
                target: pacoh_core::Target::Delta,
                priors: p,
            })
        } else {
            None
        };
        for (ti, task) in test_names.iter().enumerate() {
            for agent in &a.agents {
                let mut plant = plant::by_name(&a.env, Some(task))?;
                let ep_seed = |e: usize| 10_000 * seed + 100 * ti as u64 + e as u64;
                if agent == "oracle" {
                    for (e, r) in oracle_episodes(plant.as_mut(), icem, a.episodes, ep_seed(0))?
                        .into_iter()
                        .enumerate()
                    {
                        rows.push(Row {
                            agent: agent.clone(),
                            seed,
                            task: task.clone(),
                            episode: e + 1,
                            ret: r.episode_return,
                            steps: r.steps,
                            seconds: r.seconds,
                            fit_seconds: 0.0,
                        });
                    }
                    continue;
                }
                let mode = match agent.as_str() {
                    "pacoh-rl" | "hucrl" => Exploration::Optimistic { beta: a.beta },
                    "pacoh-rl-greedy" => Exploration::Greedy,
                    _ => Exploration::Sampled { seed },
                };
                let meta = agent.starts_with("pacoh-rl");
                let mut rng = ChaCha8Rng::seed_from_u64(seed * 7919 + ti as u64);
                let mut trans: Vec<(Vec<f32>, Vec<f32>, Vec<f32>)> = Vec::new();
                let mut post: Option<Posterior> =
                    priors.as_ref().filter(|_| meta).map(|p| Posterior {
                        shape: shape.clone(),
                        norm: p.norm.clone(),
                        target: p.target,
                        particles: crate::bnn::sample_from_priors(&p.priors, 3, &mut rng),
                    });
                for e in 0..a.episodes {
                    let mut icem_e = planner(icem, da, ds, mode, ep_seed(e))?;
                    let mut noise = pacoh_core::rng::SplitMix64::new(ep_seed(e));
                    let mut last: Option<Vec<f32>> = None;
                    let mut last_a: Vec<f32> = Vec::new();
                    let mut ep_trans = Vec::new();
                    let task_reward = plant.reward_task();
                    let r = run_episode(plant.as_mut(), ep_seed(e), |obs, _| {
                        if let Some(prev) = last.take() {
                            ep_trans.push((prev, last_a.clone(), obs.to_vec()));
                        }
                        let mut act = vec![0.0f32; da];
                        match &post {
                            Some(pm) => {
                                let mut obj = PosteriorObjective {
                                    post: pm,
                                    start: obs.to_vec(),
                                    action_dim: da,
                                    task: task_reward,
                                    mode,
                                    rng: pacoh_core::rng::SplitMix64::new(noise.next_u64()),
                                };
                                icem_e.plan(&mut obj, &mut act);
                            }
                            None => act
                                .iter_mut()
                                .for_each(|v| *v = (0.5 * noise.normal()).clamp(-1.0, 1.0)),
                        }
                        last = Some(obs.to_vec());
                        last_a = act.clone();
                        act
                    });
                    // The outcome of the last action.
                    if let Some(prev) = last.take() {
                        let o: Vec<f32> = plant.observe().iter().map(|&v| v as f32).collect();
                        ep_trans.push((prev, last_a.clone(), o));
                    }
                    trans.extend(ep_trans);
                    let t0 = Instant::now();
                    let data = dataset_of(task, &trans, ds, da);
                    post = Some(match (&priors, meta) {
                        (Some(p), true) => p.adapt(&data.tasks[0], &post_cfg, &mut rng, |_, _| {}),
                        _ => Posterior::fit_fixed_prior(
                            &shape,
                            &data,
                            0,
                            &post_cfg,
                            &mut rng,
                            |_, _| {},
                        ),
                    });
                    let fit = t0.elapsed().as_secs_f64();
                    eprintln!(
                        "seed {seed} task {task} {agent}: episode {} return {:.2} ({} steps, {:.1} s, re-fit {:.1} s)",
                        e + 1,
                        r.episode_return,
                        r.steps,
                        r.seconds,
                        fit
                    );
                    rows.push(Row {
                        agent: agent.clone(),
                        seed,
                        task: task.clone(),
                        episode: e + 1,
                        ret: r.episode_return,
                        steps: r.steps,
                        seconds: r.seconds,
                        fit_seconds: fit,
                    });
                }
            }
        }
    }
    write_outputs(a, &rows)
}

fn write_outputs(a: &ExperimentArgs, rows: &[Row]) -> Result<()> {
    let mut csv = String::from("agent,env,seed,task,episode,return,steps,seconds,fit_seconds\n");
    for r in rows {
        csv.push_str(&format!(
            "{},{},{},{},{},{:.4},{},{:.3},{:.3}\n",
            r.agent, a.env, r.seed, r.task, r.episode, r.ret, r.steps, r.seconds, r.fit_seconds
        ));
    }
    crate::images::write_atomically(&a.out.join("episodes.csv"), csv.as_bytes())?;
    // Summary: mean return over seeds and tasks at episode 1, over episodes 1–5, and at the last episode.
    let mean = |agent: &str, f: &dyn Fn(usize) -> bool| -> f64 {
        let v: Vec<f64> = rows
            .iter()
            .filter(|r| r.agent == agent && f(r.episode))
            .map(|r| r.ret)
            .collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    };
    let oracle = |f: &dyn Fn(usize) -> bool| mean("oracle", f);
    let mut sum = String::from(
        "agent,episode_1,episodes_1_5,final,episode_1_pct_oracle,episodes_1_5_pct_oracle,final_pct_oracle\n",
    );
    let last = a.episodes;
    let has_oracle = a.agents.iter().any(|g| g == "oracle");
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "{:<16} {:>10} {:>12} {:>10}",
        "agent", "episode 1", "episodes 1-5", "final"
    )?;
    for agent in &a.agents {
        let e1 = mean(agent, &|e| e == 1);
        let e5 = mean(agent, &|e| e <= 5);
        let fin = mean(agent, &|e| e == last);
        let pct = |v: f64, o: f64| {
            if has_oracle && o != 0.0 {
                format!("{:.1}", 100.0 * v / o)
            } else {
                String::new()
            }
        };
        sum.push_str(&format!(
            "{agent},{e1:.3},{e5:.3},{fin:.3},{},{},{}\n",
            pct(e1, oracle(&|e| e == 1)),
            pct(e5, oracle(&|e| e <= 5)),
            pct(fin, oracle(&|e| e == last))
        ));
        writeln!(out, "{agent:<16} {e1:>10.2} {e5:>12.2} {fin:>10.2}")?;
    }
    crate::images::write_atomically(&a.out.join("summary.csv"), sum.as_bytes())?;
    let cfg = format!(
        "# pacoh experiment, resolved options\nenv = \"{}\"\nagents = {:?}\nseeds = {}\ntrain_tasks = {}\nmeta_episodes = {}\ntest_tasks = {}\nepisodes = {}\nmeta_iterations = {}\nadapt_iterations = {}\nbeta = {}\nhorizon = {}\npopulation = {}\niterations = {}\nhidden = [32, 32]\npriors = 3\nparticles_per_prior = 3\n",
        a.env,
        a.agents,
        a.seeds,
        a.train_tasks,
        a.meta_episodes,
        a.test_tasks,
        a.episodes,
        a.meta_iterations,
        a.adapt_iterations,
        a.beta,
        a.horizon,
        a.population,
        a.iterations
    );
    crate::images::write_atomically(&a.out.join("config.toml"), cfg.as_bytes())?;
    Ok(())
}

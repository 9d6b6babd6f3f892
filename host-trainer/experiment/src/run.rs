//! Running (or resuming) an experiment: for every seed its meta-learned models, then every agent on every test task,
//! episode after episode, the rows written after every agent × task block.

use std::time::Instant;

use anyhow::{Context, Result, bail};
use firmware_sim::plant;

use crate::agents::{AgentCtx, AgentKind};
use crate::config::{ExperimentArgs, ExperimentConfig};
use crate::priors::{Meta, SeedModels, check_disjoint, test_tasks};
use crate::progress::Progress;
use crate::results::{Row, read_rows, rows_csv, write_summary};
use crate::seeds::Seeds;
use crate::venue;
use pacoh_core::files::write_atomically;

/// One agent on one test task for every episode (the seed's meta-learned models in `meta`); `on_episode`
/// sees each row as it is made. The smallest unit of an experiment that can run on its own: each episode
/// depends on the re-fits after the ones before it.
pub fn run_block(
    cfg: &ExperimentConfig,
    kind: AgentKind,
    (seeds, task_index, task): (Seeds, usize, &str),
    meta: Meta<'_>,
    progress: &Progress,
    mut on_episode: impl FnMut(&Row),
) -> Result<Vec<Row>> {
    let e = &cfg.experiment;
    let mut plant = plant::by_name(&e.env, Some(task))?;
    if let Some(c) = e.action_cost {
        plant.set_action_cost(c);
    }
    let mut agent = kind.spec().build(AgentCtx {
        params: cfg.agent_params(),
        seeds,
        task_index,
        task,
        priors: meta.priors,
        grbal: meta.grbal,
        gp: meta.gp,
        plant: plant.as_mut(),
    })?;
    let mut venue = venue::for_agent(cfg, kind, task)?;
    let mut history = crate::transition::History::default();
    let mut rows = Vec::new();
    for k in 0..e.episodes {
        let t0 = Instant::now();
        let policy_seconds = if agent.prepare(k, progress)? {
            t0.elapsed().as_secs_f64()
        } else {
            0.0
        };
        progress.start(
            format!("{} episode {}: steps", kind.name(), k + 1),
            plant.max_steps(),
        );
        let episode_seed = seeds.episode(task_index, k);
        let ep = venue.run(agent.as_mut(), plant.as_mut(), episode_seed, progress)?;
        history.push_episode(ep.transitions);
        let t1 = Instant::now();
        let fit_seconds = if agent.refit(&history) {
            t1.elapsed().as_secs_f64()
        } else {
            0.0
        };
        let row = Row {
            agent: kind.name().to_string(),
            seed: seeds.seed,
            task: task.to_string(),
            episode: k + 1,
            ret: ep.ret,
            steps: ep.steps,
            seconds: ep.seconds,
            fit_seconds,
            policy_seconds,
        };
        on_episode(&row);
        rows.push(row);
    }
    Ok(rows)
}

/// The episodes of the experiment folder `old` that an experiment of `cfg` takes over: those of the agents
/// both run, when `old`'s configuration is `cfg`'s but for its agents.
fn taken_over(cfg: &ExperimentConfig, old: &std::path::Path) -> Result<Vec<Row>> {
    let path = old.join("config.toml");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("--extend: cannot read {}", path.display()))?;
    let theirs: ExperimentConfig = toml::from_str(&text).with_context(|| {
        format!(
            "--extend: {} is not an experiment configuration",
            path.display()
        )
    })?;
    if !cfg.same_but_agents(&theirs) {
        bail!(
            "--extend: {} was run with another configuration than this one (beyond its agents); pass it with --config and change only --agents",
            path.display()
        );
    }
    let episodes = old.join("episodes.csv");
    let rows = read_rows(
        &std::fs::read_to_string(&episodes)
            .with_context(|| format!("--extend: cannot read {}", episodes.display()))?,
    )?;
    let ours: Vec<&str> = cfg.experiment.agents.iter().map(|k| k.name()).collect();
    Ok(rows
        .into_iter()
        .filter(|r| ours.contains(&r.agent.as_str()))
        .collect())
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
    if episodes_path.exists() && !config_path.exists() {
        bail!(
            "{} holds an episodes.csv without its config.toml: which configuration made those episodes cannot be told; use another --out",
            a.out.display()
        );
    }
    let mut rows: Vec<Row> = Vec::new();
    if episodes_path.exists() {
        rows = read_rows(&std::fs::read_to_string(&episodes_path)?)?;
    }
    if let Some(old) = &a.extend {
        if !rows.is_empty() {
            bail!(
                "{} holds episodes already: --extend starts a new folder (rerun without --extend to resume it)",
                a.out.display()
            );
        }
        rows = taken_over(&cfg, old)?;
    }
    if a.report {
        if rows.is_empty() {
            bail!("{} holds no episodes to report", a.out.display());
        }
        return write_summary(&cfg, &a.out, &rows);
    }
    if cfg.meta_learning() {
        for seed in 0..e.seeds {
            check_disjoint(e, seed)?;
        }
    }
    write_atomically(&config_path, cfg.to_toml().as_bytes())?;
    if a.extend.is_some() {
        // the rows taken over are this folder's from now on
        write_atomically(&episodes_path, rows_csv(&e.env, &rows).as_bytes())?;
    }
    let probe = plant::by_name(&e.env, None)?;
    let shape = cfg
        .model
        .shape(probe.obs_dim() + probe.action_dim(), probe.obs_dim());
    let blocks: usize =
        (0..e.seeds).map(|s| test_tasks(e, s).len()).sum::<usize>() * e.agents.len();
    let progress = Progress::new((blocks * e.episodes) as u64);
    for seed in 0..e.seeds {
        let mut models = SeedModels::new(&cfg, seed, &shape, &a.out);
        for (ti, task) in test_tasks(e, seed).iter().enumerate() {
            for &kind in &e.agents {
                let agent = kind.name();
                let done = |r: &Row| r.seed == seed && &r.task == task && r.agent == agent;
                if rows.iter().filter(|r| done(r)).count() == e.episodes {
                    progress.run.inc(e.episodes as u64);
                    continue;
                }
                // A partial block is run again from its first episode.
                rows.retain(|r| !done(r));
                let coords = (Seeds::new(seed), ti, task.as_str());
                models.ensure(kind.meta_model(), &progress)?;
                let meta = models.for_agent(kind.meta_model());
                let new = run_block(&cfg, kind, coords, meta, &progress, |r| {
                    progress.run.inc(1);
                    progress.run.set_message(format!(
                        "seed {seed} {task} {agent} ep {}: {:.2}",
                        r.episode, r.ret
                    ));
                    let sac = if r.policy_seconds > 0.0 {
                        format!(", SAC before it {:.1} s", r.policy_seconds)
                    } else {
                        String::new()
                    };
                    progress.println(&format!(
                        "seed {seed} task {task} {agent}: episode {} return {:.2} ({} steps, {:.1} s, re-fit {:.1} s{sac})",
                        r.episode, r.ret, r.steps, r.seconds, r.fit_seconds
                    ));
                })?;
                rows.extend(new);
                write_atomically(&episodes_path, rows_csv(&e.env, &rows).as_bytes())?;
            }
        }
    }
    progress.finish();
    write_summary(&cfg, &a.out, &rows)
}

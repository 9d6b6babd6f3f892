//! `pacoh train-policy`: SAC on a posterior's dynamics model, rollouts from the target data's observations,
//! optionally scored on a simulated plant of the same kind.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Result, bail};
use clap::Args;

use pacoh_learn::data;
use pacoh_learn::formats::model_file;

use super::{Common, bar, check_fits, check_outputs, pick_task, tick};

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

/// `pacoh train-policy`: SAC on the posterior's model (`[sac]` of the configuration), rollouts from the
/// target data's observations, the policy saved with the resolved configuration next to it.
pub fn train_policy(a: &TrainPolicyArgs) -> Result<()> {
    let mut inputs = vec![a.model.as_path(), a.data.as_path()];
    inputs.extend(a.common.config.as_deref());
    let config = pacoh_core::files::sibling(&a.out, ".config.toml");
    check_outputs(&inputs, a.common.force, &[&a.out, &config])?;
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

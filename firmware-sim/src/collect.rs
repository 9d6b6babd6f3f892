//! `firmware-sim collect`: drive simulated cars and keep what they log, as the real car's uploads.
//!
//! For each task a fresh [`VirtualMcu`] runs `E` episodes with the chosen policy on the car's own controller
//! step; after every episode the host side pulls the log over the serial protocol ([`Link`] on a
//! [`Loopback`]) and releases it, exactly as `pacoh pull-logs` does with a car. Each task's records go to
//! `DIR/<task>.pcohlog` (the [`pacoh_core::link::logfile`] format, which `pacoh meta-train --data DIR` reads), the
//! simulator's view of every episode (return, steps, termination) to `DIR/episodes.csv`, and the resolved
//! options to `DIR/collect.toml`. Files are written to a temporary name and renamed, so an interrupted run
//! leaves no half-written file.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use pacoh_core::control::rng::SplitMix64;
use pacoh_core::device::firmware::NOISE_BLOCK;
use pacoh_core::files::{write_atomically, write_atomically_with};
use pacoh_core::link::client::Link;
use pacoh_core::link::logfile::{LogHeader, write_log};
use pacoh_core::link::protocol::{PolicyKind, Request, Response};

use crate::plant;
use crate::vmcu::{EpisodeSummary, Loopback, VirtualMcu, erased_flash};

/// What to collect.
#[derive(Clone, Debug, PartialEq)]
pub struct CollectPlan {
    /// Plant name.
    pub plant: String,
    /// Task names.
    pub tasks: Vec<String>,
    /// Episodes per task.
    pub episodes: u32,
    /// The policy.
    pub policy: PolicyKind,
    /// Master seed.
    pub seed: u64,
    /// Step limit per episode (`None`: the plant's).
    pub max_steps: Option<u32>,
    /// Instead of `episodes`: run episodes until at least this many transitions are logged per task and keep
    /// exactly this many (a duration of driving: 7 200 transitions are 4 minutes at 30 Hz).
    pub transitions: Option<u32>,
}

/// One transition of an in-process collection ([`collect_task_in_process`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Logged {
    /// The episode (counted from 0 within the task).
    pub episode: u32,
    /// The observation the action was chosen on.
    pub obs: Vec<f32>,
    /// The action.
    pub action: Vec<f32>,
    /// The observation after it.
    pub next_obs: Vec<f32>,
}

/// [`collect_task`] for a plant wider than the car's controller (the MuJoCo plants), in process: the same
/// episodes (seeds, resets) and the same exploration as the car's controller runs for
/// [`PolicyKind::Random`] (colored-noise blocks of at most [`NOISE_BLOCK`] steps from the episode's seed,
/// scaled and clipped to [−1, 1]; [`PolicyKind::Zero`] holds still), recorded as transitions instead of a
/// log. Other policies are refused; a diverged episode ends before its failed step
/// ([`plant::Plant::fault`]).
pub fn collect_task_in_process(plan: &CollectPlan, t: usize) -> Result<Vec<Logged>> {
    use pacoh_core::control::noise::colored_noise;
    let mut p = plant::by_name(&plan.plant, Some(&plan.tasks[t]))?;
    let max_steps = plan.max_steps.map_or(p.max_steps(), |m| m as usize);
    let (beta, scale) = match plan.policy {
        PolicyKind::Random { beta, scale } => (beta, scale),
        PolicyKind::Zero => (0.0, 0.0),
        other => bail!("in-process collection runs the random and zero policies, not {other:?}"),
    };
    let da = p.action_dim();
    let mut out = Vec::new();
    let mut e = 0u32;
    while !plan.enough(t, e, out.len())? {
        let seed = episode_seed(plan.seed, t, e);
        let mut rng = SplitMix64::new(seed);
        p.reset(crate::vmcu::plant_seed(seed));
        let mut noise = vec![[0.0f32; NOISE_BLOCK]; da];
        let mut obs: Vec<f32> = p.observe_noisy().iter().map(|&v| v as f32).collect();
        for step in 0..max_steps {
            let k = step % NOISE_BLOCK;
            if k == 0 {
                let left = (max_steps - step).clamp(1, NOISE_BLOCK);
                for row in &mut noise {
                    colored_noise(beta, &mut rng, &mut row[..left]);
                }
            }
            let action: Vec<f32> = noise
                .iter()
                .map(|row| {
                    let v = scale * row[k];
                    if v.is_finite() {
                        v.clamp(-1.0, 1.0)
                    } else {
                        0.0
                    }
                })
                .collect();
            let st = p.step(&action.iter().map(|&a| f64::from(a)).collect::<Vec<_>>());
            if let Some(why) = p.fault() {
                eprintln!(
                    "warning: task {}, episode {e}: {why}; its earlier transitions are kept",
                    plan.tasks[t]
                );
                break;
            }
            let next: Vec<f32> = p.observe_noisy().iter().map(|&v| v as f32).collect();
            out.push(Logged {
                episode: e,
                obs: std::mem::replace(&mut obs, next.clone()),
                action,
                next_obs: next,
            });
            if st.done {
                break;
            }
        }
        e += 1;
    }
    if let Some(want) = plan.transitions {
        out.truncate(want as usize);
    }
    Ok(out)
}

/// Most episodes one task may take to reach [`CollectPlan::transitions`] (a plant that ends every episode at
/// once would otherwise never get there).
pub const MAX_EPISODES_FOR_TRANSITIONS: u32 = 100_000;

/// At most this many tasks in one collection.
pub const MAX_TASKS: usize = 10_000;
/// At most this many episodes per task.
pub const MAX_EPISODES: u32 = 100_000;
/// At most this many steps per episode.
pub const MAX_STEPS: u32 = 1_000_000;
/// At most this many transitions per task.
pub const MAX_TRANSITIONS: u32 = 10_000_000;

impl CollectPlan {
    /// Whether task `t` has what the plan asks for after `episodes` episodes that logged `transitions`;
    /// an error once [`MAX_EPISODES_FOR_TRANSITIONS`] episodes fell short of [`CollectPlan::transitions`].
    fn enough(&self, t: usize, episodes: u32, transitions: usize) -> Result<bool> {
        let done = match self.transitions {
            None => episodes >= self.episodes,
            Some(want) => transitions >= want as usize,
        };
        if !done && episodes >= MAX_EPISODES_FOR_TRANSITIONS {
            bail!(
                "task {}: {transitions} transitions after {episodes} episodes, fewer than the {} asked for",
                self.tasks[t],
                self.transitions.unwrap_or(0)
            );
        }
        Ok(done)
    }

    /// Checks the counts against their bounds ([`MAX_TASKS`], [`MAX_EPISODES`], [`MAX_STEPS`],
    /// [`MAX_TRANSITIONS`]; none of them 0) before anything runs.
    pub fn check(&self) -> Result<()> {
        check_tasks(self.tasks.len())?;
        if self.episodes == 0 || self.episodes > MAX_EPISODES {
            bail!(
                "episodes per task must be between 1 and {MAX_EPISODES}, got {}",
                self.episodes
            );
        }
        if let Some(m) = self.max_steps.filter(|&m| m == 0 || m > MAX_STEPS) {
            bail!("the step limit must be between 1 and {MAX_STEPS}, got {m}");
        }
        if let Some(n) = self.transitions.filter(|&n| n == 0 || n > MAX_TRANSITIONS) {
            bail!("transitions per task must be between 1 and {MAX_TRANSITIONS}, got {n}");
        }
        Ok(())
    }
}

/// Refuses a task count outside 1..=[`MAX_TASKS`].
pub fn check_tasks(n: usize) -> Result<()> {
    if n == 0 || n > MAX_TASKS {
        bail!("a collection takes between 1 and {MAX_TASKS} tasks, got {n}");
    }
    Ok(())
}

/// `n` random task names drawn from `seed` (`random-<u32>` each).
pub fn random_task_names(n: usize, seed: u64) -> Vec<String> {
    let mut r = SplitMix64::new(seed ^ 0x7A5C_0FF3);
    (0..n)
        .map(|_| format!("random-{}", r.next_u64() >> 32))
        .collect()
}

/// The seed of episode `e` of task `t`: the master seed, the task and the episode mixed in one after the
/// other (a plain XOR of them would give episode 1 of seed 0 the seed of episode 0 of seed 1).
fn episode_seed(seed: u64, t: usize, e: u32) -> u64 {
    let mix = |v: u64| SplitMix64::new(v).next_u64();
    mix(mix(mix(seed) ^ t as u64) ^ u64::from(e))
}

/// One task's collected log.
#[derive(Clone, Debug)]
pub struct TaskLog {
    /// The log file's header.
    pub header: LogHeader,
    /// The records pulled.
    pub records: Vec<pacoh_core::link::log::Transition>,
    /// Records lost on the car (must be 0: the host pulls after every episode).
    pub missing: u32,
    /// The simulator's view of the episodes.
    pub episodes: Vec<EpisodeSummary>,
}

/// Runs `plan` for task index `t`.
pub fn collect_task(plan: &CollectPlan, t: usize) -> Result<TaskLog> {
    let task = &plan.tasks[t];
    let p = plant::by_name(&plan.plant, Some(task))?;
    let max_steps = plan.max_steps.unwrap_or(p.max_steps() as u32);
    let header = LogHeader {
        plant: heapless::String::try_from(plan.plant.as_str())
            .map_err(|_| anyhow::anyhow!("plant name too long"))?,
        task: heapless::String::try_from(p.task().as_str())
            .map_err(|_| anyhow::anyhow!("task name '{}' too long (max 48 bytes)", p.task()))?,
        obs_dim: p.obs_dim() as u8,
        action_dim: p.action_dim() as u8,
        dt: p.dt() as f32,
    };
    crate::vmcu::check_fits(p.as_ref())?;
    let mcu = VirtualMcu::new(p, erased_flash());
    let mut link = Link::new(Loopback::new(mcu), 1);
    link.timeout = std::time::Duration::from_millis(20);
    let mut records = Vec::new();
    let mut missing = 0;
    let mut next = 0u32;
    let mut e = 0u32;
    while !plan.enough(t, e, records.len())? {
        let seed = episode_seed(plan.seed, t, e);
        match link.request(&Request::StartEpisode {
            policy: plan.policy,
            seed,
            max_steps,
        })? {
            Response::Ack => {}
            r => bail!("the car did not start episode {e}: {r:?}"),
        }
        // The loopback ran the episode to its end; pull and release what it logged.
        let pulled = link.pull_logs(next)?;
        missing += pulled.missing;
        next = pulled.next_seq;
        records.extend(pulled.records);
        link.release_logs(next)?;
        e += 1;
    }
    if let Some(want) = plan.transitions {
        records.truncate(want as usize);
    }
    let episodes = link.stream_mut().mcu.episodes.clone();
    Ok(TaskLog {
        header,
        records,
        missing,
        episodes,
    })
}

/// Runs the whole plan into `out`; returns the log files written.
pub fn collect(plan: &CollectPlan, out: &Path) -> Result<Vec<PathBuf>> {
    plan.check()?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut written = Vec::new();
    let mut csv = String::from("plant,task,episode,seed,steps,return,terminated\n");
    for t in 0..plan.tasks.len() {
        let log = collect_task(plan, t)?;
        if log.missing > 0 {
            bail!(
                "task {}: {} records were lost on the car (log overflow)",
                plan.tasks[t],
                log.missing
            );
        }
        let path = out.join(format!("{}.pcohlog", log.header.task));
        write_atomically_with(&path, |f| write_log(f, &log.header, &log.records))?;
        let mean: f64 = log.episodes.iter().map(|e| e.episode_return).sum::<f64>()
            / log.episodes.len().max(1) as f64;
        eprintln!(
            "{}: {} episodes, {} transitions, mean return {:.2} → {}",
            log.header.task,
            log.episodes.len(),
            log.records.len(),
            mean,
            path.display()
        );
        for e in &log.episodes {
            csv.push_str(&format!(
                "{},{},{},{},{},{},{}\n",
                plan.plant,
                log.header.task,
                e.episode,
                e.seed,
                e.steps,
                e.episode_return,
                e.terminated
            ));
        }
        written.push(path);
    }
    write_atomically(&out.join("episodes.csv"), csv.as_bytes())?;
    let policy = match plan.policy {
        PolicyKind::Random { beta, scale } => {
            format!("policy = \"random\"\nnoise_beta = {beta}\nnoise_scale = {scale}\n")
        }
        PolicyKind::Scripted => "policy = \"scripted\"\n".into(),
        _ => "policy = \"zero\"\n".into(),
    };
    let toml = format!(
        "# firmware-sim collect, resolved options\nplant = \"{}\"\ntasks = [{}]\nepisodes = {}\ntransitions = {}\nseed = {}\nmax_steps = {}\n{policy}",
        plan.plant,
        plan.tasks
            .iter()
            .map(|t| format!("\"{t}\""))
            .collect::<Vec<_>>()
            .join(", "),
        plan.episodes,
        plan.transitions
            .map_or("\"per episodes\"".into(), |m| m.to_string()),
        plan.seed,
        plan.max_steps
            .map_or("\"plant default\"".into(), |m| m.to_string()),
    );
    write_atomically(&out.join("collect.toml"), toml.as_bytes())?;
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_in_process_collection_is_the_virtual_mcus_episode_for_episode() {
        // Same episodes, same colored noise, same resets: the records the car would log (a noisy car, two
        // tasks, a short episode limit and the pendulum's own 250 steps, each within one noise block).
        for (plant, max_steps) in [("car", Some(40)), ("pendulum", Some(300))] {
            let plan = CollectPlan {
                plant: plant.into(),
                tasks: vec!["random-3".into(), "random-4".into()],
                episodes: 2,
                policy: PolicyKind::Random {
                    beta: 2.0,
                    scale: 0.7,
                },
                seed: 11,
                max_steps,
                transitions: None,
            };
            for t in 0..2 {
                let log = collect_task(&plan, t).unwrap();
                let rows = collect_task_in_process(&plan, t).unwrap();
                assert_eq!(rows.len(), log.records.len(), "{plant}");
                for (r, l) in rows.iter().zip(&log.records) {
                    assert_eq!(r.obs, l.obs.to_vec(), "{plant}");
                    assert_eq!(r.action, l.action.to_vec(), "{plant}");
                    assert_eq!(r.next_obs, l.next_obs.to_vec(), "{plant}");
                }
                let episodes: std::collections::BTreeSet<u32> =
                    rows.iter().map(|r| r.episode).collect();
                assert_eq!(episodes.len(), 2);
            }
        }
    }

    #[test]
    fn episode_seeds_are_distinct_across_seeds_tasks_and_episodes() {
        let mut seen = std::collections::HashSet::new();
        for seed in 0..8 {
            for t in 0..8 {
                for e in 0..64 {
                    assert!(seen.insert(episode_seed(seed, t, e)), "{seed} {t} {e}");
                }
            }
        }
    }

    #[test]
    fn a_transition_budget_runs_episodes_until_it_is_met_and_keeps_exactly_it() {
        let plan = CollectPlan {
            plant: "car".into(),
            tasks: vec!["slick-slick-200g-fast".into()],
            episodes: 1,
            policy: PolicyKind::Random {
                beta: 2.0,
                scale: 0.5,
            },
            seed: 4,
            max_steps: Some(30),
            transitions: Some(100),
        };
        let log = collect_task(&plan, 0).unwrap();
        assert_eq!(log.records.len(), 100);
        assert!(log.episodes.len() >= 4, "{} episodes", log.episodes.len());
        let logged: u32 = log.episodes.iter().map(|e| e.steps).sum();
        assert!((100..100 + 30).contains(&logged), "{logged}");
        // the same plan by episodes gives the first of those episodes
        let by_episodes = collect_task(
            &CollectPlan {
                transitions: None,
                ..plan.clone()
            },
            0,
        )
        .unwrap();
        assert_eq!(by_episodes.episodes.len(), 1);
        let n = by_episodes.records.len();
        assert_eq!(by_episodes.records[..], log.records[..n]);
    }
}

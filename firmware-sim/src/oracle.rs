//! The oracle: iCEM planning on the true plant (a copy of it as the model, no uncertainty) — the ceiling the
//! learning agents are measured against — and the episode loop every planning agent shares.

use std::time::Instant;

use anyhow::{Result, bail};
use pacoh_core::control::icem::{Icem, IcemConfig};
use pacoh_core::control::planning::{DynamicsModel, Exploration, ModelObjective};

use crate::plant::Plant;

/// The true plant as a [`DynamicsModel`]: the next noise-free observation, epistemic std 0.
pub struct PlantModel {
    plant: Box<dyn Plant>,
    obs: Vec<f64>,
    act: Vec<f64>,
}

impl PlantModel {
    /// A model that is a copy of `plant`.
    pub fn new(plant: &dyn Plant) -> Self {
        Self {
            plant: plant.boxed_clone(),
            obs: Vec::new(),
            act: Vec::new(),
        }
    }
}

impl DynamicsModel for PlantModel {
    fn predict(&mut self, obs: &[f32], action: &[f32], mean: &mut [f32], std: &mut [f32]) {
        self.obs.clear();
        self.obs.extend(obs.iter().map(|&v| f64::from(v)));
        self.act.clear();
        self.act.extend(action.iter().map(|&v| f64::from(v)));
        let state = self.plant.state_from_obs(&self.obs);
        if self.plant.set_state(&state).is_err() {
            mean.copy_from_slice(obs);
            std.iter_mut().for_each(|s| *s = 0.0);
            return;
        }
        self.plant.step(&self.act);
        for (m, o) in mean.iter_mut().zip(self.plant.observe()) {
            *m = o as f32;
        }
        std.iter_mut().for_each(|s| *s = 0.0);
    }
}

/// One episode's outcome.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeResult {
    /// Sum of rewards.
    pub episode_return: f64,
    /// Steps taken.
    pub steps: usize,
    /// Wall-clock seconds.
    pub seconds: f64,
}

/// Runs one episode of `plant` (reset from `seed`) choosing every action with `act(observation)`.
pub fn run_episode(
    plant: &mut dyn Plant,
    seed: u64,
    mut act: impl FnMut(&[f32], &dyn Plant) -> Vec<f32>,
) -> EpisodeResult {
    let t0 = Instant::now();
    plant.reset(seed);
    let mut ret = 0.0;
    let mut steps = 0;
    for _ in 0..plant.max_steps() {
        let obs: Vec<f32> = plant.observe_noisy().iter().map(|&v| v as f32).collect();
        let a: Vec<f64> = act(&obs, plant).iter().map(|&v| f64::from(v)).collect();
        let st = plant.step(&a);
        if plant.fault().is_some() {
            // The step did not happen (a diverged simulation): the episode ends before it.
            break;
        }
        ret += st.reward;
        steps += 1;
        if st.done {
            break;
        }
    }
    EpisodeResult {
        episode_return: ret,
        steps,
        seconds: t0.elapsed().as_secs_f64(),
    }
}

/// An iCEM planner for `plant`'s action space (`[−1, 1]` per action, plus `η` dimensions if optimistic).
pub fn planner(
    cfg: IcemConfig,
    action_dim: usize,
    obs_dim: usize,
    mode: Exploration,
    seed: u64,
) -> Result<Icem<Vec<f32>>> {
    let dim = mode.plan_dim(action_dim, obs_dim);
    Icem::allocated(cfg, &vec![-1.0; dim], &vec![1.0; dim], seed)
        .map_err(|e| anyhow::anyhow!("{e}"))
}

/// At most this many episodes in one [`oracle_episodes`] call.
pub const MAX_ORACLE_EPISODES: usize = 10_000;

/// Runs `episodes` oracle episodes (iCEM on a copy of the true plant); returns their outcomes.
pub fn oracle_episodes(
    plant: &mut dyn Plant,
    cfg: IcemConfig,
    episodes: usize,
    seed: u64,
) -> Result<Vec<EpisodeResult>> {
    if episodes > MAX_ORACLE_EPISODES {
        bail!("at most {MAX_ORACLE_EPISODES} oracle episodes, got {episodes}");
    }
    let (da, ds) = (plant.action_dim(), plant.obs_dim());
    if ds > pacoh_core::control::MAX_OBS {
        bail!("observation too long for the planner");
    }
    let task = plant.reward_task();
    let mut out = Vec::new();
    for e in 0..episodes {
        let mut icem = planner(cfg, da, ds, Exploration::Greedy, seed ^ e as u64)?;
        let mut failed = None;
        let r = run_episode(plant, seed.wrapping_add(e as u64), |obs, p| {
            let mut model = PlantModel::new(p);
            let mut a = vec![0.0f32; da];
            if let Some(mut obj) =
                ModelObjective::new(&mut model, obs, da, task, Exploration::Greedy)
                && let Err(err) = icem.plan(&mut obj, &mut a)
            {
                failed.get_or_insert(err);
            }
            a
        });
        if let Some(err) = failed {
            bail!("oracle planner: {err}");
        }
        out.push(r);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::by_name;

    #[test]
    fn the_plant_model_predicts_the_plant() {
        for name in crate::plant::PLANTS {
            let mut p = by_name(name, Some("random-3")).unwrap();
            p.reset(1);
            let obs: Vec<f32> = p.observe().iter().map(|&v| v as f32).collect();
            let mut m = PlantModel::new(p.as_ref());
            let a = vec![0.5f32; p.action_dim()];
            let (mut mean, mut std) = (vec![0.0; obs.len()], vec![1.0; obs.len()]);
            m.predict(&obs, &a, &mut mean, &mut std);
            p.step(&vec![0.5; p.action_dim()]);
            for (m, o) in mean.iter().zip(p.observe()) {
                assert!((f64::from(*m) - o).abs() < 1e-5, "{name}: {m} vs {o}");
            }
            assert!(std.iter().all(|&s| s == 0.0));
        }
    }

    #[test]
    fn the_oracle_swings_the_pendulum_up() {
        // Dense pendulum: hanging still earns about −π² per step; swung up and held, close to 0.
        let mut p = by_name("pendulum", None).unwrap();
        let cfg = IcemConfig {
            horizon: 20,
            population: 60,
            elites: 6,
            iterations: 3,
            ..IcemConfig::default()
        };
        let r = oracle_episodes(p.as_mut(), cfg, 1, 0).unwrap();
        let per_step = r[0].episode_return / r[0].steps as f64;
        assert!(per_step > -3.0, "mean reward per step {per_step}");
    }
}

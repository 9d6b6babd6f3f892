//! The oracle: iCEM planning on the true plant (a copy of it as the model, no uncertainty) — the ceiling the
//! learning agents are measured against — and the episode loop every planning agent shares.

use std::time::Instant;

use anyhow::{Result, bail};
use pacoh_core::control::icem::{Icem, IcemConfig, Objective};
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

/// The true plant itself as an iCEM objective: every sequence is played on a copy of the plant from its
/// current state (the whole state, not its observation), its return the plant's own rewards until the
/// episode would end. The oracle plans with this where the observation is wider than the core's
/// [`ModelObjective`] holds ([`pacoh_core::control::MAX_OBS`]: the MuJoCo plants), and with
/// [`PlantModel`] behind [`ModelObjective`] otherwise.
pub struct PlantObjective<'a> {
    plant: &'a dyn Plant,
    action: Vec<f64>,
}

impl<'a> PlantObjective<'a> {
    /// The objective of `plant` as it is now.
    pub fn new(plant: &'a dyn Plant) -> Self {
        Self {
            plant,
            action: vec![0.0; plant.action_dim()],
        }
    }
}

impl Objective for PlantObjective<'_> {
    fn returns(&mut self, seqs: &[f32], n: usize, horizon: usize, dim: usize, out: &mut [f32]) {
        let da = self.action.len();
        for (i, ret) in out.iter_mut().enumerate().take(n) {
            let mut p = self.plant.boxed_clone();
            let mut total = 0.0;
            for step in seqs[i * horizon * dim..(i + 1) * horizon * dim].chunks_exact(dim) {
                for (a, &s) in self.action.iter_mut().zip(&step[..da]) {
                    *a = f64::from(s);
                }
                let st = p.step(&self.action);
                total += st.reward;
                if st.done {
                    break;
                }
            }
            *ret = total as f32;
        }
    }
}

/// One greedy oracle plan for `plant` (its observation `obs`) into `act`: on the true plant through
/// [`PlantModel`] where the core's model objective holds the observation, else on [`PlantObjective`].
pub fn oracle_plan(
    icem: &mut Icem<Vec<f32>>,
    plant: &dyn Plant,
    obs: &[f32],
    act: &mut [f32],
) -> Result<()> {
    if plant.obs_dim() > pacoh_core::control::MAX_OBS {
        icem.plan(&mut PlantObjective::new(plant), act)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        return Ok(());
    }
    let mut model = PlantModel::new(plant);
    if let Some(mut obj) = ModelObjective::new(
        &mut model,
        obs,
        plant.action_dim(),
        plant.reward_task(),
        Exploration::Greedy,
    ) {
        icem.plan(&mut obj, act)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    Ok(())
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
    let mut out = Vec::new();
    for e in 0..episodes {
        let mut icem = planner(cfg, da, ds, Exploration::Greedy, seed ^ e as u64)?;
        let mut failed = None;
        let r = run_episode(plant, seed.wrapping_add(e as u64), |obs, p| {
            let mut a = vec![0.0f32; da];
            if let Err(err) = oracle_plan(&mut icem, p, obs, &mut a) {
                failed.get_or_insert(err);
            }
            a
        });
        if let Some(err) = failed {
            bail!("oracle planner: {err}");
        }
        if let Some(why) = plant.fault() {
            eprintln!("warning: oracle episode {e}: {why}");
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
    fn the_plant_objective_returns_what_the_plant_earns() {
        let mut p = by_name("cartpole", Some("random-2")).unwrap();
        p.reset(3);
        let (h, dim) = (6, 3); // one true action, two more planned dimensions that the plant ignores
        let seqs: Vec<f32> = (0..2 * h * dim)
            .map(|k| ((k as f32) * 0.37).sin())
            .collect();
        let mut out = [0.0f32; 2];
        PlantObjective::new(p.as_ref()).returns(&seqs, 2, h, dim, &mut out);
        for (i, &r) in out.iter().enumerate() {
            let mut q = p.boxed_clone();
            let manual: f64 = (0..h)
                .map(|t| q.step(&[f64::from(seqs[(i * h + t) * dim])]).reward)
                .sum();
            assert_eq!(r, manual as f32);
        }
    }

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

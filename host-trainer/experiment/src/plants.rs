//! The simulated plants seen by the learners: a plant's true dynamics as a batch model (what SAC trains on
//! when no model is learned yet, and the upper bound of what a learned model can give), and the return of a
//! policy on a plant.

use firmware_sim::oracle::PlantModel;
use firmware_sim::plant::Plant;
use pacoh_learn::dynamics::PerPoint;
use pacoh_learn::policy::sac::Policy;

/// The true dynamics of `plant` (a copy of it, epistemic std 0) as a batch model.
pub fn true_plant(plant: &dyn Plant) -> PerPoint<PlantModel> {
    PerPoint::new(PlantModel::new(plant), plant.obs_dim(), plant.action_dim())
}

/// The return of one episode of `plant` (reset from `seed`) driven by the policy's deterministic actions.
pub fn rollout_return(policy: &Policy, plant: &mut dyn Plant, seed: u64) -> f64 {
    firmware_sim::oracle::run_episode(plant, seed, |obs, _| policy.act(obs)).episode_return
}

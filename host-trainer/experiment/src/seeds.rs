//! Every seed of an experiment, derived in one place from its coordinates.
//!
//! An experiment seed `s` (0..`seeds`) owns: its meta-training tasks and their data, its meta-training run,
//! its test tasks, and, per test task `t` and episode `k`, the episode's planner, noise and plant reset. The
//! guarantee, within each kind of seed: **two different coordinates never share a seed**, as long as the
//! coordinates stay within [`MAX_SEEDS`], [`MAX_TASKS`] and [`MAX_EPISODES`] (the configuration check
//! enforces them). Episode seeds are `10 000·s + 100·t + k`, so `(s, t, k)` can be read back from the seed
//! ([`Seeds::coordinates`]); the test below checks that decoding and the other kinds exhaustively on a grid.
//!
//! Kinds of seed are separate streams fed to different generators; a few kinds share a formula (the agent's
//! posterior draws and its SAC agent both start from `7919·s + t`, ChaCha8 in both, but they draw different
//! things in different orders). The formulas are those of the first runs of this product: changing one
//! changes every committed result.

use firmware_sim::vmcu::plant_seed;

/// At most this many experiment seeds.
pub const MAX_SEEDS: u64 = 100_000;
/// At most this many test tasks per seed.
pub const MAX_TASKS: usize = 100;
/// At most this many episodes per test task.
pub const MAX_EPISODES: usize = 100;
/// Start states of a SAC agent's rollouts before any real data exists: at most this many plant resets.
pub const MAX_RESET_STARTS: u64 = 1000;

/// The seeds of one experiment seed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Seeds {
    /// The experiment seed.
    pub seed: u64,
}

impl Seeds {
    /// The seeds of experiment seed `seed`.
    pub fn new(seed: u64) -> Self {
        Self { seed }
    }

    /// Seed of the meta-training data collection (the collection plan mixes in task and episode itself).
    pub fn collection(self) -> u64 {
        self.seed
    }

    /// Seed of the draw of the random meta-training task names.
    pub fn train_tasks(self) -> u64 {
        1000 + self.seed
    }

    /// Seed of the draw of the random test task names (`shared`: one seed for every experiment seed).
    pub fn test_tasks(self, shared: Option<u64>) -> u64 {
        shared.unwrap_or(2000 + self.seed)
    }

    /// Seed of PACOH-NN's meta-training run.
    pub fn meta_train(self) -> u64 {
        self.seed
    }

    /// Seed of GrBAL's meta-training run (its initialisation and segment draws).
    pub fn grbal_meta_train(self) -> u64 {
        3000 + self.seed
    }

    /// Seed of the GP agents' meta-training fit (its inducing points and mini-batches).
    pub fn gp_meta_train(self) -> u64 {
        4000 + self.seed
    }

    /// Seed of an agent's generator on test task `task` (networks drawn from the priors, posterior re-fits),
    /// and of its SAC agent.
    pub fn agent(self, task: usize) -> u64 {
        self.seed * 7919 + task as u64
    }

    /// Seed of episode `episode` (from 0) on test task `task`: its planner, its exploration noise, and
    /// (through [`Seeds::reset`]) the plant's start state and sensor noise.
    pub fn episode(self, task: usize, episode: usize) -> u64 {
        10_000 * self.seed + 100 * task as u64 + episode as u64
    }

    /// The experiment coordinates `(seed, task, episode)` of an episode seed.
    pub fn coordinates(episode_seed: u64) -> (u64, usize, usize) {
        (
            episode_seed / 10_000,
            (episode_seed % 10_000 / 100) as usize,
            (episode_seed % 100) as usize,
        )
    }

    /// Seed of the plant's reset for an episode seed: on the car (or a run that compares with the car) the
    /// virtual MCU mixes the seed as [`plant_seed`] does, in process the episode seed itself.
    pub fn reset(episode_seed: u64, like_the_car: bool) -> u64 {
        if like_the_car {
            plant_seed(episode_seed)
        } else {
            episode_seed
        }
    }

    /// Seed of the `i`-th plant reset whose observation is a start state of SAC's rollouts before any real
    /// observation of the test task exists.
    pub fn reset_start(self, i: u64) -> u64 {
        0x5EED_0000 + 1000 * self.seed + i
    }

    /// Seed of the next-state draws of PETS-DS's planning (`N(μ, σ²)`).
    pub fn sampled_planning(self) -> u64 {
        self.seed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn episode_seeds_decode_to_their_coordinates_and_never_collide() {
        let mut seen = HashSet::new();
        for s in [0, 1, 2, 7, MAX_SEEDS - 1] {
            for t in 0..MAX_TASKS {
                for k in 0..MAX_EPISODES {
                    let e = Seeds::new(s).episode(t, k);
                    assert_eq!(Seeds::coordinates(e), (s, t, k));
                    assert!(seen.insert(e), "episode seed {e} twice");
                }
            }
        }
    }

    #[test]
    fn per_task_and_per_reset_seeds_never_collide() {
        let (mut agents, mut resets, mut names) = (HashSet::new(), HashSet::new(), HashSet::new());
        let mut grbal = HashSet::new();
        for s in 0..200 {
            let seeds = Seeds::new(s);
            for t in 0..MAX_TASKS {
                assert!(agents.insert(seeds.agent(t)));
            }
            for i in 0..MAX_RESET_STARTS {
                assert!(resets.insert(seeds.reset_start(i)));
            }
            assert!(names.insert(seeds.train_tasks()));
            assert_ne!(seeds.train_tasks(), seeds.test_tasks(None));
            assert!(grbal.insert(seeds.grbal_meta_train()));
            // GrBAL's meta-training draws apart from PACOH-NN's of the same seed
            assert_ne!(seeds.grbal_meta_train(), seeds.meta_train());
            assert_ne!(seeds.gp_meta_train(), seeds.grbal_meta_train());
            assert_ne!(seeds.gp_meta_train(), seeds.meta_train());
        }
        // The car's reset mixing is a bijection: different episodes, different resets.
        let mixed: HashSet<u64> = (0..10_000).map(|e| Seeds::reset(e, true)).collect();
        assert_eq!(mixed.len(), 10_000);
    }
}

//! Plant models: the physical systems the controller drives (RC car, pendulum, cart-pole), simulated in `f64`
//! with seeded randomness, behind one interface, [`Plant`].
//!
//! A plant has an internal true state (what the physics integrates) and an *observation* (what the sensors
//! report and what the models learn and the controller sees). Rewards and terminations are computed by
//! `pacoh_core::control::reward` on the noise-free observation, so the planner on the car and the simulator agree.
//!
//! - [`car`]: the RC car (blended kinematic/dynamic bicycle with Pacejka tyres), reverse parking;
//! - [`pendulum`]: Gymnasium's Pendulum-v1 swing-up, dense and sparse;
//! - [`cartpole`]: a cart with a uniform-rod pole, swing-up, dense and sparse;
//! - [`double_pendulum`]: two uniform rods in series with two torques, swing-up (ML-GP's second plant);
//! - [`rk4`]: the classic Runge–Kutta step the car and the cart-pole integrate with.
//!
//! # Names
//!
//! [`by_name`] builds a plant from its name ([`PLANTS`]) and a task name. Every plant knows `default` (its
//! nominal parameters) and `random-<seed>` (a draw from its task distribution, reproducible from the seed);
//! the car adds 24 hardware-like settings ([`car::hardware_task_names`]), the cart-pole and the double
//! pendulum the ML-GP grids ([`cartpole::mlgp_train_tasks`], [`double_pendulum::mlgp_train_tasks`] and
//! their `mlgp_test_tasks`). [`Plant::task`] returns a name that
//! [`by_name`] accepts back.
//!
//! # Randomness
//!
//! Each plant draws from ChaCha8 generators: the reset distribution from stream 0 of the seed passed to
//! [`Plant::reset`], the observation noise from stream 1 of the same seed (re-seedable alone with
//! [`Plant::seed_noise`]), and a random task's parameters from stream 2 of the task's seed. Separate streams
//! keep, say, `random-5` reset with seed 5 from sharing numbers between its parameters and its start state.
//!
//! # Actions
//!
//! Actions are normalised to [−1, 1] per component; [`Plant::step`] clips them, reads a missing component as
//! 0, and treats a non-finite one as 0 (the physics must never be fed NaN).

use anyhow::{Result, bail};
use pacoh_core::control::reward::Task;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

pub mod car;
pub mod cartpole;
pub mod double_pendulum;
#[cfg(feature = "mujoco")]
pub mod mujoco;
pub mod pendulum;
pub mod rk4;

/// One control step's outcome.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// Reward of the task for this transition (computed on the noise-free next observation and the action).
    pub reward: f64,
    /// The episode ends here (goal reached, out of bounds, or the step limit).
    pub done: bool,
}

/// A simulated plant with a task: reset, step, observe.
pub trait Plant: Send {
    /// Short name (`car`, `pendulum`, `cartpole`, ...).
    fn name(&self) -> &'static str;
    /// The task (setting) this plant runs, as a name that [`by_name`] accepts back.
    fn task(&self) -> String;
    /// Names of the internal state's components (CSV column names).
    fn state_names(&self) -> &'static [&'static str];
    /// Names of the observation's components.
    fn obs_names(&self) -> &'static [&'static str];
    /// Names of the action's components.
    fn action_names(&self) -> &'static [&'static str];
    /// Dimension of the internal state.
    fn state_dim(&self) -> usize {
        self.state_names().len()
    }
    /// Dimension of the observation.
    fn obs_dim(&self) -> usize {
        self.obs_names().len()
    }
    /// Dimension of the action; every component lies in [−1, 1].
    fn action_dim(&self) -> usize {
        self.action_names().len()
    }
    /// Control period in seconds.
    fn dt(&self) -> f64;
    /// Steps per episode.
    fn max_steps(&self) -> usize;
    /// The reward and termination the plant's episodes use (for planners that imagine episodes).
    fn reward_task(&self) -> Task;
    /// Sets the weight of the reward's action term ([`Task::with_action_cost`]); planners that read
    /// [`Plant::reward_task`] see the new value too.
    fn set_action_cost(&mut self, cost: f32);
    /// The mean of the reset distribution (the nominal start state).
    fn reset_mean(&self) -> Vec<f64>;
    /// Starts a new episode from the task's reset distribution, drawn from `seed`; also re-seeds the
    /// observation noise from `seed` (see the module docs).
    fn reset(&mut self, seed: u64);
    /// Re-seeds the observation-noise stream alone.
    fn seed_noise(&mut self, seed: u64);
    /// The internal state.
    fn state(&self) -> &[f64];
    /// Sets the internal state (for rollouts from a given initial state) and starts a new episode there (the
    /// step counter goes back to 0); errors on a wrong length or a non-finite value.
    fn set_state(&mut self, state: &[f64]) -> anyhow::Result<()>;
    /// Steps taken in the current episode.
    fn steps(&self) -> usize;
    /// The noise-free observation of the current state.
    fn observe(&self) -> Vec<f64>;
    /// The observation with the sensors' noise, drawn from the plant's own seeded noise stream.
    fn observe_noisy(&mut self) -> Vec<f64>;
    /// Applies `action` (clipped to [−1, 1]) for one control period.
    fn step(&mut self, action: &[f64]) -> Step;
    /// The internal state whose noise-free observation is `obs` (angles from their cosine and sine).
    fn state_from_obs(&self, obs: &[f64]) -> Vec<f64>;
    /// Why the current episode ended before its time, if the simulation failed (a MuJoCo plant that
    /// diverged): its last step did not happen, so runners drop it and keep the transitions before it.
    fn fault(&self) -> Option<String> {
        None
    }
    /// A copy of this plant, state and task included.
    fn boxed_clone(&self) -> Box<dyn Plant>;
}

/// The plant lists from one list of names each: [`NATIVE_PLANTS`], [`MUJOCO_PLANTS`] and [`PLANTS`].
macro_rules! plant_lists {
    (native: [$($n:literal),* $(,)?], mujoco: [$($m:literal),* $(,)?]) => {
        /// The native plants (no MuJoCo).
        pub const NATIVE_PLANTS: &[&str] = &[$($n),*];
        /// The MuJoCo plants, which [`by_name`] builds when the crate has its `mujoco` feature.
        pub const MUJOCO_PLANTS: &[&str] = &[$($m),*];
        /// The plant names [`by_name`] accepts: the native plants, then the [`MUJOCO_PLANTS`] where built
        /// with the `mujoco` feature.
        #[cfg(not(feature = "mujoco"))]
        pub const PLANTS: &[&str] = &[$($n),*];
        /// The plant names [`by_name`] accepts: the native plants, then the [`MUJOCO_PLANTS`] where built
        /// with the `mujoco` feature.
        #[cfg(feature = "mujoco")]
        pub const PLANTS: &[&str] = &[$($n,)* $($m),*];
    };
}

plant_lists!(
    native: [
        "car",
        "pendulum",
        "sparse-pendulum",
        "cartpole",
        "sparse-cartpole",
        "cartpole-mlgp",
        "double-pendulum",
    ],
    mujoco: ["half-cheetah", "pusher", "sparse-pusher", "cheetah-dir", "ant-dir"]
);

/// Builds plant `plant` running task `task` (`None`: `default`).
///
/// ```
/// let p = firmware_sim::plant::by_name("sparse-cartpole", Some("m0.7-l0.5")).unwrap();
/// assert_eq!((p.name(), p.task()), ("sparse-cartpole", "m0.7-l0.5".to_string()));
/// assert!(firmware_sim::plant::by_name("boat", None).is_err());
/// ```
pub fn by_name(plant: &str, task: Option<&str>) -> Result<Box<dyn Plant>> {
    let task = task.unwrap_or("default");
    Ok(match plant {
        "car" => Box::new(car::Car::new(car::CarTask::parse(task)?)),
        "pendulum" | "sparse-pendulum" => Box::new(pendulum::Pendulum::new(
            pendulum::PendulumTask::parse(task)?,
            plant == "sparse-pendulum",
        )),
        "cartpole" | "sparse-cartpole" => Box::new(cartpole::CartPole::new(
            cartpole::CartPoleTask::parse(task)?,
            plant == "sparse-cartpole",
        )),
        "cartpole-mlgp" => Box::new(cartpole::CartPole::mlgp(cartpole::CartPoleTask::parse(
            task,
        )?)),
        "double-pendulum" => Box::new(double_pendulum::DoublePendulum::new(
            double_pendulum::DoublePendulumTask::parse(task)?,
        )),
        #[cfg(feature = "mujoco")]
        "half-cheetah" | "cheetah-dir" => Box::new(mujoco::MujocoPlant::new(
            mujoco::Kind::HalfCheetah {
                directions: plant == "cheetah-dir",
            },
            task,
        )?),
        #[cfg(feature = "mujoco")]
        "pusher" | "sparse-pusher" => Box::new(mujoco::MujocoPlant::new(
            mujoco::Kind::Pusher {
                sparse: plant == "sparse-pusher",
            },
            task,
        )?),
        #[cfg(feature = "mujoco")]
        "ant-dir" => Box::new(mujoco::MujocoPlant::new(mujoco::Kind::Ant, task)?),
        _ if MUJOCO_PLANTS.contains(&plant) => bail!(
            "'{plant}' is a MuJoCo plant and this build has none: run `bash scripts/setup.sh` and build with \
             `--features mujoco`"
        ),
        _ => bail!("unknown plant '{plant}' (valid: {})", PLANTS.join(", ")),
    })
}

/// ChaCha8 stream of a reset draw.
pub(crate) const RESET_STREAM: u64 = 0;
/// ChaCha8 stream of the observation noise.
pub(crate) const NOISE_STREAM: u64 = 1;
/// ChaCha8 stream of a random task's parameters.
pub(crate) const TASK_STREAM: u64 = 2;

/// A ChaCha8 generator for `seed` on `stream`.
pub(crate) fn rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(stream);
    r
}

/// The seed of a `random-<seed>` task name.
pub(crate) fn parse_random(task: &str) -> Option<u64> {
    task.strip_prefix("random-")?.parse().ok()
}

/// The `(mass, length)` of a grid task's name `m<mass>-l<length>`, both finite and positive (the ML-GP
/// grids of the cart-pole and the double pendulum).
pub(crate) fn parse_grid(name: &str) -> Option<(f64, f64)> {
    name.strip_prefix('m')
        .and_then(|r| r.split_once("-l"))
        .and_then(|(m, l)| Some((m.parse::<f64>().ok()?, l.parse::<f64>().ok()?)))
        .filter(|&(m, l)| m.is_finite() && l.is_finite() && m > 0.0 && l > 0.0)
}

/// The name of the grid task `(mass, length)`, which [`parse_grid`] reads back.
pub(crate) fn grid_name(mass: f64, length: f64) -> String {
    format!("m{mass}-l{length}")
}

/// The names of a grid's tasks, masses × lengths, mass by mass.
pub(crate) fn grid_names(masses: &[f64], lengths: &[f64]) -> Vec<String> {
    masses
        .iter()
        .flat_map(|&m| lengths.iter().map(move |&l| grid_name(m, l)))
        .collect()
}

/// A multiplicative factor `base^U(−limit, limit)`, the reference's task randomisation.
pub(crate) fn log_uniform_factor(rng: &mut ChaCha8Rng, base: f64, limit: f64) -> f64 {
    use rand::Rng;
    base.powf(rng.random_range(-limit..=limit))
}

/// Component `i` of an action, clipped to [−1, 1]; missing or non-finite components read as 0.
pub(crate) fn action_component(action: &[f64], i: usize) -> f64 {
    action
        .get(i)
        .copied()
        .filter(|a| a.is_finite())
        .map_or(0.0, |a| a.clamp(-1.0, 1.0))
}

/// Checks a state for [`Plant::set_state`] and copies it into a fixed array.
pub(crate) fn checked_state<const N: usize>(plant: &str, state: &[f64]) -> Result<[f64; N]> {
    let Ok(s) = <[f64; N]>::try_from(state) else {
        bail!("{plant} state needs {N} values, got {}", state.len());
    };
    if let Some(i) = s.iter().position(|v| !v.is_finite()) {
        bail!("{plant} state component {i} is not finite ({})", s[i]);
    }
    Ok(s)
}

/// The observation as `f32` for `pacoh_core::control::reward`.
pub(crate) fn to_f32<const N: usize>(v: &[f64; N]) -> [f32; N] {
    v.map(|x| x as f32)
}

/// `x` plus independent Gaussian noise of std `std[i]` on component `i` (no draw where the std is 0, so a
/// noise-free plant's stream is left alone).
pub(crate) fn add_noise(x: &mut [f64], std: &[f64], rng: &mut ChaCha8Rng) {
    use rand_distr::{Distribution, StandardNormal};
    for (v, &s) in x.iter_mut().zip(std) {
        if s > 0.0 {
            let z: f64 = StandardNormal.sample(rng);
            *v += s * z;
        }
    }
}

/// What every plant keeps besides its physics: the internal state, the step counter, the observation-noise
/// stds and the noise generator (`N` state and `M` observation components).
#[derive(Clone, Debug)]
struct PlantCore<const N: usize, const M: usize> {
    /// The internal state.
    state: [f64; N],
    /// Steps taken in the current episode.
    steps: usize,
    /// Observation-noise standard deviation of each observation component (0: no noise, no draw).
    noise_std: [f64; M],
    /// The observation-noise stream.
    noise: ChaCha8Rng,
}

impl<const N: usize, const M: usize> PlantCore<N, M> {
    /// At `state`, no steps taken, noise of std `noise_std` from the stream of seed 0.
    fn new(state: [f64; N], noise_std: [f64; M]) -> Self {
        Self {
            state,
            steps: 0,
            noise_std,
            noise: rng(0, NOISE_STREAM),
        }
    }

    /// The end of [`Plant::reset`]: a new episode at `state`, the noise re-seeded from `seed`.
    fn restart(&mut self, state: [f64; N], seed: u64) {
        self.state = state;
        self.steps = 0;
        self.seed_noise(seed);
    }

    /// [`Plant::seed_noise`].
    fn seed_noise(&mut self, seed: u64) {
        self.noise = rng(seed, NOISE_STREAM);
    }

    /// [`Plant::set_state`], with the plant's name for the errors.
    fn set_state(&mut self, plant: &str, state: &[f64]) -> Result<()> {
        self.state = checked_state(plant, state)?;
        self.steps = 0;
        Ok(())
    }

    /// The end of a [`Plant::step`] to `state`: one more step taken.
    fn advance(&mut self, state: [f64; N]) {
        self.state = state;
        self.steps += 1;
    }

    /// The step's outcome: `reward`, and done where `task` terminates at the (noise-free, `f32`) observation
    /// `obs` or the episode has taken `max_steps` steps.
    fn outcome(&self, task: &Task, obs: &[f32], reward: f32, max_steps: usize) -> Step {
        Step {
            reward: f64::from(reward),
            done: task.terminated(obs) || self.steps >= max_steps,
        }
    }

    /// `obs` plus the observation noise, drawn from the noise stream.
    fn noisy(&mut self, mut obs: Vec<f64>) -> Vec<f64> {
        add_noise(&mut obs, &self.noise_std, &mut self.noise);
        obs
    }
}

/// The [`Plant`] methods every plant implements alike, for a plant with the fields `core` (its
/// [`PlantCore`]), `task` (with a `name()` that [`by_name`] accepts back) and `reward` (the [`Task`]):
/// [`Plant::task`], [`Plant::max_steps`] (`$max_steps`, a constant or `|plant| expression`),
/// [`Plant::reward_task`], [`Plant::set_action_cost`],
/// [`Plant::seed_noise`],
/// [`Plant::state`], [`Plant::set_state`] (its errors name the plant `$name`), [`Plant::steps`],
/// [`Plant::observe_noisy`] and [`Plant::boxed_clone`].
macro_rules! core_methods {
    ($name:literal, |$plant:ident| $max_steps:expr) => {
        fn max_steps(&self) -> usize {
            let $plant = self;
            $max_steps
        }

        core_methods!(@common $name);
    };
    ($name:literal, $max_steps:expr) => {
        fn max_steps(&self) -> usize {
            $max_steps
        }

        core_methods!(@common $name);
    };
    (@common $name:literal) => {
        fn task(&self) -> String {
            self.task.name()
        }

        fn reward_task(&self) -> ::pacoh_core::control::reward::Task {
            self.reward
        }

        fn set_action_cost(&mut self, cost: f32) {
            self.reward = self.reward.with_action_cost(cost);
        }

        fn seed_noise(&mut self, seed: u64) {
            self.core.seed_noise(seed);
        }

        fn state(&self) -> &[f64] {
            &self.core.state
        }

        fn set_state(&mut self, state: &[f64]) -> ::anyhow::Result<()> {
            self.core.set_state($name, state)
        }

        fn steps(&self) -> usize {
            self.core.steps
        }

        fn observe_noisy(&mut self) -> Vec<f64> {
            let obs = $crate::plant::Plant::observe(self);
            self.core.noisy(obs)
        }

        fn boxed_clone(&self) -> Box<dyn $crate::plant::Plant> {
            Box::new(self.clone())
        }
    };
}
use core_methods;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_plant_builds_and_round_trips_its_default() {
        for &name in PLANTS {
            let p = by_name(name, None).unwrap();
            assert_eq!(p.name(), name);
            assert_eq!(p.task(), "default");
            assert_eq!(p.state_dim(), p.state().len());
            assert_eq!(p.obs_dim(), p.observe().len());
            assert_eq!(p.obs_dim(), p.reward_task().obs_dim());
            assert_eq!(p.action_dim(), p.reward_task().action_dim());
            assert_eq!(p.reset_mean().len(), p.state_dim());
            let again = by_name(name, Some(&p.task())).unwrap();
            assert_eq!(again.task(), p.task());
        }
    }

    #[test]
    fn the_action_cost_override_changes_the_reward_by_the_action_term_alone() {
        for &name in PLANTS {
            let mut free = by_name(name, None).unwrap();
            free.set_action_cost(0.0);
            let mut costly = by_name(name, None).unwrap();
            costly.set_action_cost(2.0);
            assert_eq!(
                free.reward_task(),
                by_name(name, None)
                    .unwrap()
                    .reward_task()
                    .with_action_cost(0.0)
            );
            for p in [&mut free, &mut costly] {
                p.reset(4);
            }
            let action = vec![0.7; free.action_dim()];
            let (a, b) = (free.step(&action), costly.step(&action));
            // Same physics; the costly plant pays for its action.
            assert_eq!(free.state(), costly.state(), "{name}");
            assert!(b.reward < a.reward, "{name}: {} vs {}", b.reward, a.reward);
            // No action, no cost.
            let zero = vec![0.0; free.action_dim()];
            assert_eq!(free.step(&zero).reward, costly.step(&zero).reward, "{name}");
        }
    }

    #[test]
    fn random_tasks_round_trip_and_differ() {
        for &name in PLANTS {
            let a = by_name(name, Some("random-7")).unwrap();
            assert_eq!(a.task(), "random-7");
            // Same seed, same plant: identical episodes; another seed: different physics.
            let run = |task: &str| {
                let mut p = by_name(name, Some(task)).unwrap();
                p.reset(3);
                (0..20)
                    .map(|k| {
                        let r = p.step(&[0.8 * (k as f64 * 0.3).sin(), 0.5]).reward;
                        (r, p.state().to_vec())
                    })
                    .collect::<Vec<_>>()
            };
            assert_eq!(run("random-7"), run("random-7"), "{name}");
            // Another seed, other physics or another reward (a direction task has two of them).
            let reward = |t: &str| by_name(name, Some(t)).unwrap().reward_task();
            assert!(
                (8..12).any(|k| {
                    let t = format!("random-{k}");
                    run(&t) != run("random-7") || reward(&t) != reward("random-7")
                }),
                "{name}"
            );
        }
    }

    #[test]
    fn errors_name_the_valid_choices() {
        let e = by_name("boat", None).err().unwrap().to_string();
        assert!(e.contains("boat") && e.contains("sparse-cartpole"), "{e}");
        for (plant, task) in [
            ("car", "wet-grippy-0g-fast"),
            ("pendulum", "random-x"),
            ("cartpole", "m-1-l0.5"),
        ] {
            let e = by_name(plant, Some(task)).err().unwrap().to_string();
            assert!(e.contains(task) && e.contains("random-<seed>"), "{e}");
            assert!(!e.contains('\n'), "{e}");
        }
    }

    #[test]
    fn set_state_checks() {
        let mut p = by_name("pendulum", None).unwrap();
        assert!(p.set_state(&[1.0]).is_err());
        assert!(p.set_state(&[1.0, f64::NAN]).is_err());
        p.step(&[0.0]);
        p.set_state(&[0.5, -1.0]).unwrap();
        assert_eq!((p.state(), p.steps()), (&[0.5, -1.0][..], 0));
    }

    #[test]
    fn actions_are_clipped_and_sanitised() {
        assert_eq!(action_component(&[2.0], 0), 1.0);
        assert_eq!(action_component(&[-3.0], 0), -1.0);
        assert_eq!(action_component(&[f64::NAN], 0), 0.0);
        assert_eq!(action_component(&[], 0), 0.0);
        // The plants see the same thing: 5 and 1 give the same trajectory.
        let mut a = by_name("cartpole", None).unwrap();
        let mut b = by_name("cartpole", None).unwrap();
        a.step(&[5.0]);
        b.step(&[1.0]);
        assert_eq!(a.state(), b.state());
    }

    #[test]
    fn noise_streams_are_seeded() {
        let mut a = by_name("car", None).unwrap();
        let mut b = by_name("car", None).unwrap();
        a.reset(11);
        b.reset(11);
        assert_eq!(a.state(), b.state());
        assert_eq!(a.observe_noisy(), b.observe_noisy());
        b.seed_noise(12);
        assert_ne!(a.observe_noisy(), b.observe_noisy());
    }
}

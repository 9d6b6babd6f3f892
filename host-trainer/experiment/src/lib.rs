//! # pacoh-experiment
//!
//! `pacoh experiment`: the closed loop of the PACOH-RL paper ("Data-Efficient Task Generalization via
//! Probabilistic Model-based Meta Reinforcement Learning", Bhardwaj et al., 2024; Alg. 1) on a simulated plant — collect meta-training data
//! on training tasks, meta-learn priors, then on each test task run episodes with iCEM planning on the model,
//! re-fitting the posterior on all of that task's data after every episode — for several agents:
//!
//! - `pacoh-rl`: meta-learned priors, optimistic planning (H-UCRL, `μ + β·η⊙σ`);
//! - `pacoh-rl-greedy`: meta-learned priors, planning on the mean;
//! - `hucrl`: BNN-SVGD with a fixed prior (no meta-learning), optimistic;
//! - `pets-ds`: BNN-SVGD with a fixed prior, next states sampled from `N(μ, σ²)`;
//! - `pacoh-rl-sac`: meta-learned priors, a SAC policy trained on the posterior (greedy, next states sampled
//!   from `N(μ, σ²)` as configured in `[sac]`) runs the episode instead of the planner (the paper's §V-B, Fig. 7);
//! - `pets-sac`: the same with the fixed-prior BNN (no meta-learning);
//! - `grbal`: GrBAL's MAML-meta-learned network, adapted by one gradient step before every step;
//! - `ml-gp`, `sgp-ml`: the sparse GP of "Meta Reinforcement Learning with Latent Variable Gaussian
//!   Processes" (Sæmundsson, Hofmann, Deisenroth, UAI 2018) meta-learned on the same meta-training
//!   transitions, with a latent task variable inferred online (ML-GP) or pooled without one (SGP-ML);
//!   iCEM on the GP's mean;
//! - `oracle`: iCEM on the true plant.
//!
//! The SAC agents keep one SAC agent per test task and train it further after every re-fit
//! (`sac.gradient_steps` per episode), from start states drawn from all of the task's real observations so
//! far (MBPO). On the car (`planner = "device"` or `--via-firmware`) the actor is exported into the model
//! image and the car runs it (`pacoh_core::model::actor`).
//!
//! The first episode of a meta-learning agent plans on networks drawn from its priors; the agents without
//! meta-learning have no model yet and explore with the colored-noise policy. Test-task data never enters
//! meta-training (test tasks are drawn from a different seed stream).
//!
//! Episodes run in process with the host planner (any environment and network), in process with the car's
//! own planner on the exported model image (`planner = "device"`), or through the virtual MCU and the serial
//! protocol (`--via-firmware`); the last two give the same returns.
//!
//! The crate joins the learning library (`pacoh-learn`) and the simulated plants (`firmware-sim`):
//!
//! - [`config`]: the flags, the TOML file and their checks;
//! - [`agents`]: the agents as types behind one interface, one file each, registered once;
//! - [`venue`]: where an episode runs (in process, the car's planner, the firmware over the link);
//! - [`seeds`]: every seed of an experiment, derived in one place;
//! - [`transition`]: the transitions agents learn from; [`priors`]: the tasks and meta-learned priors;
//! - [`results`]: `episodes.csv`, `summary.csv`, the curves; [`run`](mod@run): running and resuming;
//! - [`progress`]: the terminal's progress bars; [`plants`]: true dynamics and policy returns on a plant;
//! - [`mlgp`]: the plants of ML-GP's protocol as its moment-matching controller sees them, the oracle's
//!   mean dynamics, the protocol and `pacoh gp-benchmark`, `pacoh gp-prediction`, and the GP agents'
//!   meta-learned GP;
//! - [`sweep`]: grids of experiments as manifests of independent jobs, for Slurm job arrays or a local runner.
//! - [`slurm`]: the Slurm job arrays and their submission, shared by `pacoh sweep slurm` and
//!   `pacoh gp-benchmark --slurm`.

pub mod agents;
pub mod config;
pub mod mlgp;
pub mod plants;
pub mod priors;
pub mod progress;
pub mod results;
pub mod run;
pub mod seeds;
pub mod slurm;
pub mod sweep;
pub mod transition;
pub mod venue;

pub use config::{ExperimentArgs, ExperimentConfig};
pub use run::run;

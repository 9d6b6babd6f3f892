//! The control layer: choosing actions, on the car and on the host alike.
//!
//! - [`icem`]: the iCEM planner in caller-provided memory (colored noise, population decay, elite reuse);
//! - [`planning`]: the planning objective on a model (greedy, optimistic H-UCRL, sampled PETS-DS);
//! - [`reward`]: task rewards and terminations (car parking, pendulum and cart-pole swing-up);
//! - [`rng`], [`noise`]: a seeded generator and colored (power-law) noise for exploration;
//! - here: the bounded observation and action vectors ([`ObsVec`], [`ActionVec`]) that controllers read and
//!   write and that the link layer's records carry.
//!
//! To plan: wrap a dynamics model in a [`planning::ModelObjective`] and hand it to
//! [`icem::Icem::plan`] at every control step. The layer uses the model layer ([`crate::model`]) only.

pub mod icem;
pub mod noise;
pub mod planning;
pub mod reward;
pub mod rng;

/// Most observation dimensions a controller or a record holds.
pub const MAX_OBS: usize = 8;
/// Most action dimensions a controller or a record holds.
pub const MAX_ACTION: usize = 4;

/// An observation vector (at most [`MAX_OBS`] values).
pub type ObsVec = heapless::Vec<f32, MAX_OBS>;
/// An action vector (at most [`MAX_ACTION`] values).
pub type ActionVec = heapless::Vec<f32, MAX_ACTION>;

//! Policy learners that train on a learned dynamics model.
//!
//! - [`sac`]: Soft Actor-Critic on the model's imagined rollouts (MBPO-style), whose actor the car can run.

pub mod sac;

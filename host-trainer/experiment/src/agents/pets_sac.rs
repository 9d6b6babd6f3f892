//! SAC on a fixed-prior BNN: the SAC agent of the PACOH-RL paper's hardware experiment without
//! meta-learning.

use super::model_based::{ModelBased, Planning, Prior};

/// The `pets-sac` agent.
pub const PETS_SAC: ModelBased = ModelBased {
    name: "pets-sac",
    about: "a SAC policy trained on a fixed-prior BNN (no meta-learning)",
    prior: Prior::Fixed,
    planning: Planning::Greedy,
    sac: true,
};

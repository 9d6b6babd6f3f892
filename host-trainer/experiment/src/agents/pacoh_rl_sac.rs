//! PACOH-RL with SAC: a SAC policy trained on the meta-learned posterior (greedy, next states as `[sac]`
//! configures) acts instead of the planner; on the car its actor travels in the model image (the PACOH-RL
//! paper, Bhardwaj et al., 2024, §V-B, Fig. 7).

use super::model_based::{ModelBased, Planning, Prior};

/// The `pacoh-rl-sac` agent.
pub const PACOH_RL_SAC: ModelBased = ModelBased {
    name: "pacoh-rl-sac",
    about: "PACOH-RL with a SAC policy trained on the meta-learned posterior instead of planning",
    prior: Prior::MetaLearned,
    planning: Planning::Greedy,
    sac: true,
};

//! PACOH-RL without optimism: the meta-learned posterior, iCEM on its predictive mean (the ablation of
//! Fig. 3 of the PACOH-RL paper, Bhardwaj et al., 2024).

use super::model_based::{ModelBased, Planning, Prior};

/// The `pacoh-rl-greedy` agent.
pub const PACOH_RL_GREEDY: ModelBased = ModelBased {
    name: "pacoh-rl-greedy",
    about: "PACOH-RL without optimism: meta-learned priors, planning on the predictive mean",
    prior: Prior::MetaLearned,
    planning: Planning::Greedy,
    sac: false,
};

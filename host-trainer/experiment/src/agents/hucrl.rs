//! H-UCRL ("Efficient Model-Based Reinforcement Learning through Optimistic Policy Search and Planning",
//! Curi, Berkenkamp, Krause, 2020) on a BNN-SVGD posterior with a fixed prior: the PACOH-RL paper's baseline
//! without meta-learning.

use super::model_based::{ModelBased, Planning, Prior};

/// The `hucrl` agent.
pub const HUCRL: ModelBased = ModelBased {
    name: "hucrl",
    about: "H-UCRL: a BNN with a fixed prior (no meta-learning), optimistic planning",
    prior: Prior::Fixed,
    planning: Planning::OptimisticHucrl,
    sac: false,
};

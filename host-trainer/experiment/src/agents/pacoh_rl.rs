//! PACOH-RL, "Data-Efficient Task Generalization via Probabilistic Model-based Meta Reinforcement Learning"
//! (Bhardwaj, Rothfuss, Sukhija, As, Hutter, Coros, Krause, 2024): a BNN posterior from the priors PACOH-NN
//! meta-learned on earlier tasks, and iCEM planning optimistic in its epistemic uncertainty (H-UCRL).

use super::model_based::{ModelBased, Planning, Prior};

/// The `pacoh-rl` agent.
pub const PACOH_RL: ModelBased = ModelBased {
    name: "pacoh-rl",
    about: "PACOH-RL: meta-learned priors (PACOH-NN), optimistic planning (H-UCRL, μ + β·η⊙σ)",
    prior: Prior::MetaLearned,
    planning: Planning::OptimisticPacoh,
    sac: false,
};

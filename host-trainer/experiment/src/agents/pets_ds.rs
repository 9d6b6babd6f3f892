//! PETS-DS ("Deep Reinforcement Learning in a Handful of Trials using Probabilistic Dynamics Models",
//! Chua et al., 2018): iCEM on a fixed-prior BNN whose next states are drawn from `N(μ, σ²)`.

use super::model_based::{ModelBased, Planning, Prior};

/// The `pets-ds` agent.
pub const PETS_DS: ModelBased = ModelBased {
    name: "pets-ds",
    about: "PETS-DS: a BNN with a fixed prior, next states sampled from N(μ, σ²)",
    prior: Prior::Fixed,
    planning: Planning::Sampled,
    sac: false,
};

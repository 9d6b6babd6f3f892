//! ML-GP ("Meta Reinforcement Learning with Latent Variable Gaussian Processes", Sæmundsson, Hofmann,
//! Deisenroth, UAI 2018): a sparse GP with a latent task variable meta-learned on the meta-training
//! tasks, the test task's latent inferred online; iCEM on the GP's mean.

use super::gp_based::GpBased;

/// The `ml-gp` agent.
pub const ML_GP: GpBased = GpBased {
    name: "ml-gp",
    about: "ML-GP: a latent-variable sparse GP meta-learned on the meta-training tasks, the test task's latent inferred online; iCEM on its mean",
    latent: true,
};

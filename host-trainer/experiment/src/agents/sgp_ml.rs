//! SGP-ML, the baseline of "Meta Reinforcement Learning with Latent Variable Gaussian Processes"
//! (Sæmundsson, Hofmann, Deisenroth, UAI 2018): one sparse GP on every task's transitions pooled, no
//! latent task variable; iCEM on its mean.

use super::gp_based::GpBased;

/// The `sgp-ml` agent.
pub const SGP_ML: GpBased = GpBased {
    name: "sgp-ml",
    about: "SGP-ML: one sparse GP on the meta-training and test transitions pooled (no task variable); iCEM on its mean",
    latent: false,
};

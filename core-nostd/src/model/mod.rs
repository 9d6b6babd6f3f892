//! The model layer: the neural networks the car evaluates, from their architecture to their predictions.
//!
//! - [`arch`]: the network architecture an image declares and a firmware is compiled for;
//! - [`weights`]: read-in-place views of little-endian `f32` arrays (flash, files), any alignment;
//! - [`mlp`]: the dense MLP forward over a parameter view checked once ([`mlp::MlpParams`]; const-generic
//!   sizes, caller-provided scratch, panel-major weights);
//! - [`block`]: the same forward for a block of inputs at once, each weight loaded once for all of them
//!   (bit for bit the one-input results);
//! - [`norm`]: input/output standardisation;
//! - [`quant`]: a 16-bit fixed-point copy of an MLP (integer weights and activations, 32-bit accumulators),
//!   the groundwork of the integer path;
//! - [`ensemble`]: the P-particle ensemble with predictive mean, epistemic and aleatoric std, delta-state
//!   prediction;
//! - [`actor`]: the SAC actor's deterministic action;
//! - [`adapt`]: GrBAL's adaptation step (one SGD step of one network on a window of transitions);
//! - [`math`]: branch-free, vectorisable `exp` and `tanh` (the networks' activation).
//!
//! The layer knows nothing of where weights come from: a model is built from `f32` views and statistics
//! ([`ensemble::Ensemble::new`], [`actor::Actor::new`]), and the image layer ([`crate::image`]) binds
//! decoded images to them (`Ensemble::from_image`, `Actor::from_image`). It uses no other layer.

pub mod actor;
pub mod adapt;
pub mod arch;
pub mod block;
pub mod ensemble;
pub mod math;
pub mod mlp;
pub mod norm;
pub mod quant;
pub mod weights;

#[cfg(test)]
pub(crate) mod testing;

//! Gaussian-process dynamics models: the sparse variational GP with latent task variables of "Meta
//! Reinforcement Learning with Latent Variable Gaussian Processes" (S. Sæmundsson, K. Hofmann,
//! M. P. Deisenroth, UAI 2018), called ML-GP there, and its baselines SGP-ML (the same model without the
//! latent variable, on all tasks pooled) and SGP-I (one sparse GP per task).
//!
//! - [`kernel`]: the ARD squared-exponential kernel and its gradients;
//! - [`chol`]: Cholesky factorisation with a jitter schedule, and the backward pass through it;
//! - [`svgp`]: the model (one whitened sparse variational GP per output dimension, inputs extended by the
//!   task's latent variable `h`), its evidence lower bound on a batch and the ELBO's gradient;
//! - [`moments`]: exact moment matching of the GPs under a Gaussian input (mean, covariance, input–output
//!   covariance), what the model-predictive controller propagates over its horizon.
//! - [`mpc`]: the controller, iCEM and a projected-gradient polish on the moment-matched expected cost;
//! - [`propagate`]: a Gaussian state carried through one model step (angles to sine and cosine, the action
//!   and the task's latent joined, standardised, moment-matched, `s' = s + Δ`);
//! - [`train`]: fitting by Adam on the ELBO over mini-batches of episodes, and a new task's `q(h)` alone;
//! - [`naive`]: the bound and the moments as the equations read (explicit inverses, every matrix formed),
//!   the reference the fast paths are tested and benchmarked against.
//!
//! Everything is in f64: the Cholesky factors of 180 × 180 kernel matrices need it. The gradients are
//! written by hand (the house style; the backward pass is a fixed chain of kernel, Cholesky, triangular
//! solve and products, each with a closed-form adjoint), checked against central differences for every
//! parameter group in the tests.

pub mod chol;
pub mod kernel;
pub mod moments;
pub mod mpc;
pub mod naive;
pub mod propagate;
pub mod svgp;
pub mod train;

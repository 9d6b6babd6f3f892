//! Bayesian learners of dynamics and regression models.
//!
//! - [`svgd`]: Stein variational gradient descent with an RBF kernel;
//! - [`bnn`]: BNN posteriors by SVGD, with a fixed or a meta-learned prior;
//! - [`pacoh`]: PACOH-NN, meta-learned Gaussian priors over the network parameters;
//! - [`metrics`]: RMSE, NLL and calibration of the particle mixture;
//! - [`ensemble`]: a posterior's particles packed for batched next-state moments (planning);
//! - [`objective`]: the posterior as a batched iCEM planning objective (greedy, optimistic, sampled).

pub mod bnn;
pub mod ensemble;
pub mod metrics;
pub mod objective;
pub mod pacoh;
pub mod svgd;

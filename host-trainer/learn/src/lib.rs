//! # pacoh-learn
//!
//! The learning library of PACOH-RL: everything that learns from data, and the files it reads and writes.
//! It does not depend on the simulator: a user who trains on logs of a real robot compiles no plant.
//!
//! The folders are layers; each uses only those listed before it:
//!
//! - [`util`]: atomic file writes, range checks of configuration values, TOML loading;
//! - [`numerics`]: small matrix products, the batched MLP with its hand-written backward pass, Adam,
//!   Gaussian densities, fast normal draws;
//! - [`dynamics`]: the batched dynamics-model trait that the posterior implements and SAC trains on;
//! - [`data`]: regression and transition datasets (CSV, logs), normalisation, the sinusoid generator;
//! - [`bayes`]: SVGD, BNN posteriors (fixed or meta-learned prior), PACOH-NN, predictive metrics, the
//!   posterior as a planning objective;
//! - [`policy`]: Soft Actor-Critic on a learned model;
//! - [`gp`]: sparse variational GP dynamics with latent task variables (ML-GP) and its kernels;
//! - [`grbal`]: GrBAL's MAML-meta-learned dynamics network, its meta-training and per-step adaptation;
//! - [`formats`]: prior, posterior and policy files, model-image export and reading;
//! - [`config`]: the learners' TOML configuration; [`report`]: SVG plots of predictions and returns.
//!
//! The crate graph and the data flow are described in the repository's `ARCHITECTURE.md`.
//!
//! The papers the docs refer to: "the PACOH-RL paper" is "Data-Efficient Task Generalization via
//! Probabilistic Model-based Meta Reinforcement Learning" (A. Bhardwaj, J. Rothfuss, B. Sukhija, Y. As,
//! M. Hutter, S. Coros, A. Krause, 2024); "the PACOH paper" is "PACOH: Bayes-Optimal Meta-Learning with
//! PAC-Guarantees" (J. Rothfuss, V. Fortuin, M. Josifoski, A. Krause, 2021).

pub mod bayes;
pub mod config;
pub mod data;
pub mod dynamics;
pub mod formats;
pub mod gp;
pub mod grbal;
pub mod numerics;
pub mod policy;
pub mod report;
pub mod util;

//! # pacoh-host
//!
//! The host half of PACOH-RL: the `pacoh` command-line tool and its library.
//!
//! - [`net`]: batched MLP forward and backward by hand over [`matmul`]'s small products; [`optim`]: Adam;
//!   [`density`]: Gaussian log-densities and the learned-std likelihood; [`normal`]: fast `f32` normal draws; [`svgd`]: eq. (1) of seed 1;
//! - [`bnn`]: BNN posteriors by SVGD (fixed or meta-learned prior); [`pacoh`]: PACOH-NN meta-learning;
//!   [`sac`]: Soft Actor-Critic on the learned model (the policy the car runs instead of planning);
//! - [`data`]: regression and transition datasets from CSV, normalisation, batching;
//!   [`metrics`]: RMSE, NLL and calibration of the particle mixture;
//! - [`model_file`]: versioned prior, posterior and policy files; [`export`]: posterior (and actor) → model
//!   image;
//!   [`images`]: building, reading and running model images (format defined once, in `pacoh-core`);
//! - [`config`]: the TOML configuration; [`sinusoid`]: the PACOH paper's sinusoid benchmark;
//!   [`experiment`]: the closed loop (iCEM or SAC on the posterior, re-fit after every episode) against
//!   baselines;
//!   [`serial`]: `pacoh status`/`flash`/`pull-logs` over the car's serial link; [`cli`]: the `pacoh`
//!   subcommands.

pub mod bnn;
pub mod cli;
pub mod commands;
pub mod config;
pub mod data;
pub mod density;
pub mod experiment;
pub mod export;
pub mod images;
pub mod matmul;
pub mod metrics;
pub mod model_file;
pub mod net;
pub mod normal;
pub mod optim;
pub mod pacoh;
pub mod plots;
pub mod sac;
pub mod serial;
pub mod sinusoid;
pub mod svgd;

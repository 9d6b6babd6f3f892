//! # pacoh-host
//!
//! The host half of PACOH-RL: the `pacoh` command-line tool and its library. This first part builds, inspects
//! and evaluates model images (the format is defined once, in `pacoh-core`); the trainer (SVGD posteriors,
//! PACOH-NN priors, SAC) comes with the later issues and exports through the same [`images`] module.
//!
//! - [`images`]: building images (random ensembles for now), reading them from files, predicting with them;
//! - [`cli`]: the `pacoh` subcommands.

pub mod cli;
pub mod images;

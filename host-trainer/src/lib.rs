//! # pacoh-host
//!
//! The `pacoh` command-line tool of PACOH-RL, on top of the learning library ([`pacoh_learn`]) and the
//! closed-loop experiment layer ([`pacoh_experiment`]):
//!
//! - [`cli`]: the subcommands, their flags and the one-line error report;
//! - [`commands`]: the learning commands (`gen-data`, `meta-train`, `adapt`, `eval`, `meta-eval`,
//!   `train-policy`, `build-image`, `inspect`, `predict`);
//! - [`serial`]: `pacoh status` / `flash` / `episode` / `pull-logs` over the car's serial link.
//!
//! The crate graph and the data flow are described in the repository's `ARCHITECTURE.md`.

pub mod cli;
pub mod commands;
pub mod serial;

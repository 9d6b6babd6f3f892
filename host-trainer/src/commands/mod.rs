//! The subcommands of `pacoh` that learn, evaluate and write files, one module per group:
//!
//! - `meta-train`, `adapt`, `eval`, `meta-eval` in [`learn`];
//! - `train-policy` in [`policy`];
//! - `grbal-train` in [`grbal`];
//! - `build-image`, `inspect`, `predict` in [`image`];
//! - `gen-data` in [`data`].
//!
//! `meta-train`, `adapt`, `meta-eval`, `train-policy` and `grbal-train` take `--config` and `--seed`, give the same numbers
//! for the same seed, show a progress bar on a terminal, and write the resolved configuration next to their
//! output (`<output>.config.toml`; for `meta-eval`, next to its `--out` file). Every output is written
//! atomically.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use pacoh_learn::config::Config;
use pacoh_learn::data::Dataset;

pub mod data;
pub mod grbal;
pub mod image;
pub mod learn;
pub mod policy;

/// Options every learning command shares.
#[derive(Debug, Args)]
pub struct Common {
    /// TOML configuration (every hyperparameter; absent keys keep the reference's defaults).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seed of every random draw (overrides the configuration's `seed`).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Replace existing results (a command never writes over its own inputs, with or without it).
    #[arg(long)]
    pub force: bool,
}

impl Common {
    /// The configuration file (or the defaults) with `--seed` applied, checked.
    pub fn resolve(&self) -> Result<Config> {
        let mut cfg = Config::load(self.config.as_deref())?;
        if let Some(s) = self.seed {
            cfg.seed = s;
        }
        Ok(cfg)
    }
}

pub(crate) fn bar(len: usize, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len as u64);
    let style = ProgressStyle::with_template(
        "{prefix} [{bar:30}] {pos}/{len} {elapsed_precise} (eta {eta}) {msg}",
    )
    .map(|s| s.progress_chars("=> "));
    if let Ok(s) = style {
        pb.set_style(s);
    }
    pb.set_prefix(what.to_string());
    pb
}

/// Updates a step progress bar every `every` steps (drawing on every step would cost more than the step).
pub(crate) fn tick(pb: &ProgressBar, step: usize, total: usize, msg: impl FnOnce() -> String) {
    let every = (total / 200).max(1);
    if step.is_multiple_of(every) || step + 1 == total {
        pb.set_position(step as u64 + 1);
        pb.set_message(msg());
    }
}

pub(crate) fn show_paths(paths: &[PathBuf]) -> String {
    paths
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Checks every output of a command before its work starts, by the one rule of `pacoh_core::files`: not
/// one of `inputs`, not an existing result unless `force`, its folder exists.
pub(crate) fn check_outputs(inputs: &[&Path], force: bool, outputs: &[&Path]) -> Result<()> {
    let rule = pacoh_core::files::OutputRule::new(inputs, force);
    for (i, out) in outputs.iter().enumerate() {
        if outputs[..i].contains(out) {
            bail!("{} is named as two outputs", out.display());
        }
        rule.file(out)?;
    }
    Ok(())
}

/// Checks that a dataset fits a model: input and output dimensions, and what the outputs are.
pub(crate) fn check_fits(
    d: &Dataset,
    shape: &pacoh_learn::numerics::net::MlpShape,
    target: pacoh_core::Target,
    what: &Path,
) -> Result<()> {
    let (input, output) = (shape.input_dim, shape.output_dim);
    if d.input_dim() != input || d.output_dim() != output {
        bail!(
            "{} has {} inputs and {} outputs, the model {input} and {output}",
            what.display(),
            d.input_dim(),
            d.output_dim()
        );
    }
    if d.target != target {
        bail!(
            "{}: the data's outputs are {}, the model's {}",
            what.display(),
            d.target.name(),
            target.name()
        );
    }
    Ok(())
}

pub(crate) fn pick_task(d: &Dataset, label: Option<&str>, file: &Path) -> Result<usize> {
    match label {
        Some(l) => d
            .tasks
            .iter()
            .position(|t| t.label == l)
            .with_context(|| format!("{}: no task {l:?}", file.display())),
        None if d.tasks.len() == 1 => Ok(0),
        None => bail!(
            "{} holds {} tasks; choose one with --task (labels: {})",
            file.display(),
            d.tasks.len(),
            d.tasks
                .iter()
                .take(10)
                .map(|t| t.label.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

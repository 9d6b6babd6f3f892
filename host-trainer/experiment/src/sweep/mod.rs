//! `pacoh sweep`: experiment grids (seeds × test tasks × agents × environments × any configuration key) as
//! manifests of independent jobs, run as Slurm job arrays or by a local runner with the same semantics, then
//! merged into the files a single `pacoh experiment` writes.
//!
//! ```text
//! pacoh sweep plan --config sweep.toml --out DIR     # the manifest: cells and jobs (plan)
//! pacoh sweep slurm DIR --submit [--partition …]      # sbatch arrays + a merge job after them (slurm)
//! pacoh sweep local DIR -j 2                          # or here, 2 jobs at a time, then the merge (local)
//! pacoh sweep status DIR                              # done, running, failed, missing (merge)
//! pacoh sweep run DIR --index I                       # one job, as a scheduler runs it (job)
//! pacoh sweep merge DIR [--partial]                   # episodes.csv, summary.csv, plots (merge)
//! ```
//!
//! - [`plan`]: the sweep file, its cells and the manifest (meta-training as its own jobs, shared by every
//!   cell that makes the same model);
//! - [`state`]: where each job stands, from its state folder;
//! - [`job`]: one job; [`local`]: the local runner; [`slurm`]: the scripts and their submission;
//! - [`merge`]: the merge and the status report.

pub mod job;
pub mod local;
pub mod merge;
pub mod plan;
pub mod slurm;
pub mod state;

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Subcommand};

/// `pacoh sweep`.
#[derive(Debug, Args)]
pub struct SweepArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: SweepCommand,
}

/// The sweep subcommands.
#[derive(Debug, Subcommand)]
pub enum SweepCommand {
    /// Expand a sweep file (a `pacoh experiment` configuration plus `[sweep]`: seeds and `[[sweep.grid]]`
    /// lists of values of any `section.key`) into the manifest of its jobs in a new folder.
    Plan {
        /// The sweep file.
        #[arg(long)]
        config: PathBuf,
        /// The sweep folder (new or empty; or one holding this very sweep).
        #[arg(long)]
        out: PathBuf,
    },
    /// Run one job of the manifest (what each Slurm array task runs): skipped when done, redone when it
    /// failed or its output is damaged.
    Run {
        /// The sweep folder.
        dir: PathBuf,
        /// The job's row in the manifest.
        #[arg(long)]
        index: usize,
    },
    /// Write (and with --submit, submit) the sbatch array scripts of the jobs not done yet and a merge job
    /// that depends on them.
    Slurm(Box<slurm::SlurmArgs>),
    /// Run the jobs not done yet on this machine, N at a time, each as its own process, then merge.
    Local {
        /// The sweep folder.
        dir: PathBuf,
        /// Jobs at a time (each gets cores / N threads unless RAYON_NUM_THREADS is set).
        #[arg(short = 'j', long, default_value_t = 1)]
        jobs: usize,
        /// Only these jobs (manifest rows, e.g. `2-25,40`) and the jobs they depend on; a partial merge
        /// follows unless every job of the sweep is done.
        #[arg(long)]
        only: Option<String>,
    },
    /// List the jobs that are running, failed (with why) or missing, and count the done ones.
    Status {
        /// The sweep folder.
        dir: PathBuf,
    },
    /// Merge the done jobs into episodes.csv, summary.csv and the plots (per cell in `cells/<id>/`);
    /// refused while jobs are not done, unless --partial.
    Merge {
        /// The sweep folder.
        dir: PathBuf,
        /// Merge what is done, leaving the missing jobs out.
        #[arg(long)]
        partial: bool,
    },
}

/// Runs a `pacoh sweep` subcommand.
pub fn run(a: &SweepArgs) -> Result<()> {
    match &a.command {
        SweepCommand::Plan { config, out } => {
            let m = plan::plan(config, out)?;
            let meta = m
                .jobs
                .iter()
                .filter(|j| matches!(j.work, plan::Work::Meta { .. }))
                .count();
            println!(
                "{}: {} cells × {} seeds: {} jobs ({meta} meta-training, {} episodes)",
                out.display(),
                m.cells.len(),
                m.seeds.len(),
                m.jobs.len(),
                m.jobs.len() - meta
            );
            Ok(())
        }
        SweepCommand::Run { dir, index } => job::run_job(dir, *index),
        SweepCommand::Slurm(s) => slurm::slurm(s),
        SweepCommand::Local { dir, jobs, only } => {
            let only = only
                .as_deref()
                .map(crate::slurm::parse_ranges)
                .transpose()?;
            local::local(dir, *jobs, only.as_deref())
        }
        SweepCommand::Status { dir } => merge::status(dir),
        SweepCommand::Merge { dir, partial } => merge::merge(dir, *partial),
    }
}

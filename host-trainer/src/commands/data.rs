//! `pacoh gen-data`: benchmark datasets written as CSV.

use std::path::PathBuf;

use anyhow::Result;
use clap::Subcommand;

use pacoh_learn::data::sinusoid::{self, SinusoidSpec};

/// `pacoh gen-data`.
#[derive(Debug, Subcommand)]
pub enum GenData {
    /// The PACOH paper's sinusoid benchmark: meta_train.csv, meta_test_context.csv, meta_test_query.csv and
    /// the tasks' parameters.
    Sinusoid {
        /// Output directory (created if needed).
        #[arg(long)]
        out: PathBuf,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Meta-training tasks.
        #[arg(long, default_value_t = 20)]
        train_tasks: usize,
        /// Points per meta-training task.
        #[arg(long, default_value_t = 5)]
        train_points: usize,
        /// Meta-test tasks.
        #[arg(long, default_value_t = 100)]
        test_tasks: usize,
        /// Context points per meta-test task.
        #[arg(long, default_value_t = 5)]
        context_points: usize,
        /// Query points per meta-test task.
        #[arg(long, default_value_t = 100)]
        query_points: usize,
        /// Replace the files of an earlier run in the directory.
        #[arg(long)]
        force: bool,
    },
}

/// Runs `pacoh gen-data`.
pub fn gen_data(g: &GenData) -> Result<()> {
    match g {
        GenData::Sinusoid {
            out,
            seed,
            train_tasks,
            train_points,
            test_tasks,
            context_points,
            query_points,
            force,
        } => {
            pacoh_core::files::OutputRule::new::<&std::path::Path>([], *force)
                .files_in(out, &sinusoid::FILES)?;
            let spec = SinusoidSpec {
                train_tasks: *train_tasks,
                train_points: *train_points,
                test_tasks: *test_tasks,
                context_points: *context_points,
                query_points: *query_points,
            };
            spec.check()?;
            let files = sinusoid::generate(out, &spec, *seed)?;
            println!("wrote {} in {}", files.join(", "), out.display());
            Ok(())
        }
    }
}

//! `pacoh grbal-train`: GrBAL's network meta-learned with MAML on the tasks of a transition dataset (logs of
//! several dynamics, or their CSV), saved as a GrBAL network file that `pacoh build-image --model` turns into
//! the image the car adapts on by itself.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Result, bail};
use clap::Args;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use pacoh_learn::data;
use pacoh_learn::formats::model_file;
use pacoh_learn::grbal::train;

use super::{Common, bar, check_outputs, tick};

/// `pacoh grbal-train`.
#[derive(Debug, Args)]
pub struct GrbalTrainArgs {
    /// Meta-training transitions: CSV files or directories, or transition logs (`.pcohlog`); one task per
    /// dynamics, its points in time order with their episode numbers.
    #[arg(long, required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// Output GrBAL network file.
    #[arg(long)]
    pub out: PathBuf,
    /// Meta-steps (overrides grbal.iterations).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// First-order MAML: no Hessian-vector product through the inner step (overrides grbal.first_order).
    #[arg(long)]
    pub first_order: bool,
    #[command(flatten)]
    #[allow(missing_docs)]
    pub common: Common,
}

/// Runs `pacoh grbal-train`.
pub fn grbal_train(a: &GrbalTrainArgs) -> Result<()> {
    let mut inputs: Vec<&Path> = a.data.iter().map(PathBuf::as_path).collect();
    inputs.extend(a.common.config.as_deref());
    let mut cfg = a.common.resolve()?;
    if let Some(n) = a.iterations {
        cfg.grbal.iterations = n;
    }
    cfg.grbal.first_order |= a.first_order;
    cfg.check()?;
    let config = pacoh_core::files::sibling(&a.out, ".config.toml");
    check_outputs(&inputs, a.common.force, &[&a.out, &config])?;
    let data = data::read_paths(&a.data)?;
    if data.target != pacoh_core::Target::Delta {
        bail!(
            "GrBAL learns dynamics: the data must be transitions (state, action → next state), not a regression dataset"
        );
    }
    let norm = data::fit_normalization(&data);
    let shape = cfg.model.shape(data.input_dim(), data.output_dim());
    let g = &cfg.grbal;
    println!(
        "GrBAL meta-training ({} order) on {} tasks ({} transitions), network {:?} ({} parameters), {} steps of {} segments (M {} + K {}, α {})",
        if g.first_order { "first" } else { "second" },
        data.tasks.len(),
        data.n_points(),
        shape.hidden,
        shape.n_params(),
        g.iterations,
        g.segments,
        g.past,
        g.future,
        g.inner_lr
    );
    let pb = bar(g.iterations, "grbal-train");
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let t0 = Instant::now();
    let mut last = f64::NAN;
    let segs = train::Segments::new(&data, &norm, g.segment_len())?;
    if !segs.left_out().is_empty() {
        eprintln!(
            "warning: tasks without an episode of {} transitions (grbal.past + grbal.future) are left out: {}",
            g.segment_len(),
            segs.left_out().join(", ")
        );
    }
    let m = train::meta_train(&shape, g, &segs, &mut rng, |i, loss| {
        last = loss;
        tick(&pb, i, g.iterations, || format!("outer loss {loss:.4}"));
    })?;
    pb.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    m.validate()
        .map_err(|e| e.context("GrBAL meta-training diverged"))?;
    model_file::save_grbal(&a.out, &m)?;
    let cpath = cfg.write_next_to(&a.out)?;
    println!(
        "wrote {} ({} steps in {secs:.2} s, {:.3} ms per step, last outer loss {last:.4}); config {}",
        a.out.display(),
        g.iterations,
        1e3 * secs / g.iterations.max(1) as f64,
        cpath.display()
    );
    Ok(())
}

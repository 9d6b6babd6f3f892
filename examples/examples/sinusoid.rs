//! Meta-trains PACOH-NN priors on sinusoid tasks, adapts them to a new task from its 5 context points, and
//! evaluates the posterior on that task's 100 query points (the PACOH paper's sinusoid benchmark, small and
//! short: 200 meta-training steps instead of 30 000).
//!
//! The tasks are written as CSV files (`task,x,y`, what `pacoh gen-data` writes) into a temporary folder and
//! read back, as your own regression data would be.
//!
//! Run it with `cargo run --release -p pacoh-examples --example sinusoid`.

use pacoh_core::{Activation, Target};
use pacoh_learn::bayes::bnn::PosteriorConfig;
use pacoh_learn::bayes::metrics::evaluate;
use pacoh_learn::bayes::pacoh::{MetaConfig, Priors, meta_train};
use pacoh_learn::data::sinusoid::{SinusoidSpec, generate};
use pacoh_learn::data::{normalize_all, read_csv};
use pacoh_learn::numerics::net::MlpShape;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn main() -> anyhow::Result<()> {
    let dir = std::env::temp_dir().join(format!("pacoh-sinusoid-{}", std::process::id()));
    let spec = SinusoidSpec {
        train_tasks: 20,
        train_points: 10,
        test_tasks: 1,
        ..SinusoidSpec::default()
    };
    generate(&dir, &spec, 1)?;
    let train = read_csv(&dir.join("meta_train.csv"))?;
    let context = read_csv(&dir.join("meta_test_context.csv"))?;
    let query = read_csv(&dir.join("meta_test_query.csv"))?;
    std::fs::remove_dir_all(&dir)?;

    // Meta-training runs in normalised units; the priors keep the normalisation for adaptation.
    let (norm, tasks) = normalize_all(&train);
    let shape = MlpShape {
        input_dim: 1,
        hidden: vec![16, 16],
        output_dim: 1,
        activation: Activation::Tanh,
    };
    let cfg = MetaConfig {
        iterations: 200,
        samples_per_prior: 4,
        batch_size: 10,
        lr: 2e-2,
        ..MetaConfig::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let priors = meta_train(&shape, &cfg, &tasks, &mut rng, |_, _, _| {});
    let priors = Priors {
        shape,
        norm,
        target: Target::Absolute,
        priors,
    };

    // Posterior inference (SVGD, 3 particles per prior) on the new task's context points, in data units.
    let pcfg = PosteriorConfig {
        iterations: 200,
        lr: 1e-2,
        particles_per_prior: 3,
        ..PosteriorConfig::default()
    };
    let posterior = priors.adapt(&context.tasks[0], &pcfg, &mut rng, |_, _| {});
    let (x, y) = (&query.tasks[0].x, &query.tasks[0].y);
    let m = evaluate(&posterior.predict(x), y);

    // The std of the meta-training targets: the RMSE of always predicting their mean.
    let std = f64::from(priors.norm.output_std[0]);
    println!(
        "{} query points: RMSE {:.3} (std of the data {std:.3}), NLL {:.3}, calibration error {:.3}",
        y.len(),
        m.rmse,
        m.nll,
        m.calibration
    );
    assert!(m.rmse.is_finite() && m.nll.is_finite());
    assert!(m.rmse < std, "worse than the data's mean");
    Ok(())
}

/// `cargo test` runs the example: its assertions are the test.
#[test]
fn runs() {
    main().unwrap();
}

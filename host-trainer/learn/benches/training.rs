//! Training throughput at the reference sizes, next to the machine's own matrix-product throughput at the
//! same shapes, measured in the same run.
//!
//! - `meta_train_step/sinusoid-4x32`: one PACOH-NN step (K = 3 priors × S = 10 sampled networks, meta-batch
//!   4 tasks × 5 points, 4×32 ReLU);
//! - `adapt_step/sinusoid-4x32`: one posterior SVGD step (K·L = 15 particles, 5 context points);
//! - `adapt_step/car-2x32`: one posterior SVGD step of a car dynamics model (8 → 2×32 → 6, 9 particles,
//!   batch 32);
//! - `normals/…`: the meta-learner's noise per step (98 k standard normals) by `rand_distr` on
//!   Xoshiro256++ (before) and by [`pacoh_learn::numerics::normal`] on SplitMix64 (now);
//! - `gemm/32x32xN`: nalgebra's `W·A` for the hidden-layer shapes of each (32×32 weights times 32×n
//!   inputs); `gemm/mm_nn-32x32xN`: the same product by [`pacoh_learn::numerics::matmul::mm_nn`], the kernel the
//!   networks use (the faster of the two is the machine's matrix-product rate to compare a step with).
//!
//! Throughput is reported in FLOP/s: for a step, `2 · 3 · MACs per point · points · networks` (forward plus
//! a backward pass of twice the forward's cost); for `gemm`, `2 · 32 · 32 · n`.
//!
//! The steps are timed on a rayon worker thread, as `pacoh meta-train`, `adapt` and `meta-eval` run them
//! ([`pacoh_learn::bayes::svgd::on_worker`]).
//!
//! Run: `cargo bench -p pacoh-host --bench training`.
#![allow(missing_docs)] // criterion's macros generate undocumented items

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::DMatrix;
use pacoh_core::Activation;
use pacoh_learn::bayes::bnn::{PosteriorConfig, PosteriorSvgd, fixed_prior, fixed_prior_init};
use pacoh_learn::bayes::pacoh::{MetaConfig, MetaLearner, init_priors};
use pacoh_learn::bayes::svgd::on_worker;
use pacoh_learn::data::NormTask;
use pacoh_learn::data::sinusoid::SinusoidTask;
use pacoh_learn::numerics::matmul;
use pacoh_learn::numerics::net::MlpShape;
use pacoh_learn::numerics::normal;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::{Duration, Instant};

fn sinusoid_tasks(n_tasks: usize, points: usize, rng: &mut ChaCha8Rng) -> Vec<NormTask> {
    (0..n_tasks)
        .map(|_| {
            let t = SinusoidTask::draw(rng);
            let pts = t.points(points, rng);
            NormTask {
                x: DMatrix::from_fn(1, points, |_, c| (pts[c].0 / 3.0) as f32),
                y: DMatrix::from_fn(1, points, |_, c| ((pts[c].1 - 5.0) / 2.0) as f32),
            }
        })
        .collect()
}

/// `n` calls of `f`, timed (run inside [`on_worker`], as `meta_train` and `fit` run their steps).
fn timed<T>(n: u64, mut f: impl FnMut() -> T) -> Duration {
    let t0 = Instant::now();
    for _ in 0..n {
        std::hint::black_box(f());
    }
    t0.elapsed()
}

fn step_flops(shape: &MlpShape, points: usize, nets: usize) -> u64 {
    (2 * 3 * shape.macs_per_point() * points * nets) as u64
}

fn bench(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let reg = MlpShape {
        input_dim: 1,
        hidden: vec![32; 4],
        output_dim: 1,
        activation: Activation::Relu,
    };

    // the machine's matrix products at the hidden-layer shapes
    let mut g = c.benchmark_group("gemm");
    for n in [5usize, 20, 32] {
        let w = DMatrix::from_fn(32, 32, |_, _| rng.random_range(-1.0f32..1.0));
        let a = DMatrix::from_fn(32, n, |_, _| rng.random_range(-1.0f32..1.0));
        let mut z = DMatrix::zeros(32, n);
        g.throughput(Throughput::Elements((2 * 32 * 32 * n) as u64));
        g.bench_function(format!("32x32x{n}"), |b| {
            b.iter(|| z.gemm(1.0, &w, &a, 0.0))
        });
        g.bench_function(format!("mm_nn-32x32x{n}"), |b| {
            b.iter(|| {
                matmul::mm_nn(
                    32,
                    n,
                    32,
                    w.as_slice(),
                    matmul::Strided::col_major(a.as_slice(), 32),
                    z.as_mut_slice(),
                    false,
                )
            })
        });
    }
    g.finish();

    // the meta-learner's noise: 30 networks × 3 266 parameters standard normals per step
    let mut g = c.benchmark_group("normals");
    let n = 30 * 3266;
    let mut v = vec![0.0f32; n];
    let mut xr = <rand_xoshiro::Xoshiro256PlusPlus as SeedableRng>::seed_from_u64(1);
    g.throughput(Throughput::Elements(n as u64));
    g.bench_function("rand_distr-98k", |b| {
        b.iter(|| {
            v.iter_mut()
                .for_each(|e| *e = xr.sample(rand_distr::StandardNormal))
        })
    });
    let mut sm = pacoh_core::control::rng::SplitMix64::new(1);
    g.bench_function("box-muller-98k", |b| {
        b.iter(|| normal::fill(&mut sm, &mut v))
    });
    g.finish();

    let mut g = c.benchmark_group("meta_train_step");
    let tasks = sinusoid_tasks(20, 5, &mut rng);
    let cfg = MetaConfig::default();
    let init = init_priors(&reg, cfg.priors, cfg.samples_per_prior, &mut rng);
    let mut learner = MetaLearner::new(&reg, &cfg, &tasks, &init);
    g.throughput(Throughput::Elements(step_flops(
        &reg,
        20,
        cfg.priors * cfg.samples_per_prior,
    )));
    g.bench_function("sinusoid-4x32", |b| {
        b.iter_custom(|n| on_worker(|| timed(n, || learner.step(&mut rng))))
    });
    g.finish();

    let mut g = c.benchmark_group("adapt_step");
    let pcfg = PosteriorConfig::default();
    let task = &sinusoid_tasks(1, 5, &mut rng)[0];
    let prior = fixed_prior(&reg, &pcfg);
    let parts = fixed_prior_init(&reg, &pcfg, 15, &mut rng);
    let mut post = PosteriorSvgd::new(&reg, std::slice::from_ref(&prior), 15, parts, task, &pcfg);
    g.throughput(Throughput::Elements(step_flops(&reg, 5, 15)));
    g.bench_function("sinusoid-4x32", |b| {
        b.iter_custom(|n| on_worker(|| timed(n, || post.step(&mut rng))))
    });

    let car = MlpShape {
        input_dim: 8,
        hidden: vec![32; 2],
        output_dim: 6,
        activation: Activation::Relu,
    };
    let car_task = NormTask {
        x: DMatrix::from_fn(8, 256, |_, _| rng.random_range(-1.0f32..1.0)),
        y: DMatrix::from_fn(6, 256, |_, _| rng.random_range(-1.0f32..1.0)),
    };
    let ccfg = PosteriorConfig {
        batch_size: 32,
        ..Default::default()
    };
    let prior = fixed_prior(&car, &ccfg);
    let parts = fixed_prior_init(&car, &ccfg, 9, &mut rng);
    let mut post = PosteriorSvgd::new(
        &car,
        std::slice::from_ref(&prior),
        9,
        parts,
        &car_task,
        &ccfg,
    );
    g.throughput(Throughput::Elements(step_flops(&car, 32, 9)));
    g.bench_function("car-2x32", |b| {
        b.iter_custom(|n| on_worker(|| timed(n, || post.step(&mut rng))))
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).warm_up_time(std::time::Duration::from_secs(1))
        .measurement_time(std::time::Duration::from_secs(3));
    targets = bench
}
criterion_main!(benches);

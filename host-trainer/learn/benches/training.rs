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
//! - `grbal_meta_step/…`: one GrBAL meta-step (16 segments of M = K = 32 transitions) of the car's network
//!   (8 → 2×32 → 6), second and first order, and of the PACOH-RL re-implementation's size (8 → 4×200 → 6);
//!   `grbal_adapt_step/…`: GrBAL's run-time inner step on a window of 32 transitions; `gemm/mm_nn-200x200x32`:
//!   the product at the reference size's hidden layers.
//!
//! Throughput is reported in FLOP/s: for a step, `2 · 3 · MACs per point · points · networks` (forward plus
//! a backward pass of twice the forward's cost); for a GrBAL meta-step `2 · 12 · MACs per point · 32 ·
//! segments` in second order (forward and backward on M and on K, 3 + 3 products per layer, and the
//! Hessian-vector product's R-forward and R-backward passes, 2 + 4), `2 · 6 · …` in first order; for `gemm`,
//! `2 · m · k · n`.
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
use pacoh_learn::data::{Dataset, Task};
use pacoh_learn::grbal::train::{GrbalConfig, MetaTrainer, Segments};
use pacoh_learn::grbal::{Adaptation, GrbalModel};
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

/// A car-like transition dataset (8 inputs → 6 state changes) of 4 tasks × 2 episodes × 200 steps.
fn transitions(rng: &mut ChaCha8Rng) -> Dataset {
    let tasks = (0..4)
        .map(|i| Task {
            label: format!("t{i}"),
            x: (0..400 * 8)
                .map(|_| rng.random_range(-1.0f32..1.0))
                .collect(),
            y: (0..400 * 6)
                .map(|_| rng.random_range(-0.1f32..0.1))
                .collect(),
            episodes: Some((0..400).map(|j| j / 200).collect()),
        })
        .collect();
    Dataset {
        input_names: (0..8).map(|k| format!("x{k}")).collect(),
        output_names: (0..6).map(|k| format!("s{k}")).collect(),
        target: pacoh_core::Target::Delta,
        tasks,
    }
}

fn bench_grbal(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let data = transitions(&mut rng);
    let norm = pacoh_learn::data::fit_normalization(&data);
    let shape = |hidden: Vec<usize>| MlpShape {
        input_dim: 8,
        hidden,
        output_dim: 6,
        activation: Activation::Relu,
    };
    let mut g = c.benchmark_group("gemm");
    let w = DMatrix::from_fn(200, 200, |_, _| rng.random_range(-1.0f32..1.0));
    let a = DMatrix::from_fn(200, 32, |_, _| rng.random_range(-1.0f32..1.0));
    let mut z = DMatrix::zeros(200, 32);
    g.throughput(Throughput::Elements(2 * 200 * 200 * 32));
    g.bench_function("mm_nn-200x200x32", |b| {
        b.iter(|| {
            matmul::mm_nn(
                200,
                32,
                200,
                w.as_slice(),
                matmul::Strided::col_major(a.as_slice(), 200),
                z.as_mut_slice(),
                false,
            )
        })
    });
    g.finish();

    let mut g = c.benchmark_group("grbal_meta_step");
    let cfg = GrbalConfig::default();
    let segs = Segments::new(&data, &norm, cfg.segment_len()).expect("segments");
    for (name, hidden, first_order) in [
        ("car-2x32", vec![32, 32], false),
        ("car-2x32-first-order", vec![32, 32], true),
        ("ref-4x200", vec![200; 4], false),
    ] {
        let s = shape(hidden);
        let cfg = GrbalConfig {
            first_order,
            ..cfg.clone()
        };
        let mut trainer = MetaTrainer::new(&s, &cfg, &mut rng).expect("trainer");
        let units = if first_order { 6 } else { 12 };
        g.throughput(Throughput::Elements(
            (2 * units * s.macs_per_point() * 32 * cfg.segments) as u64,
        ));
        g.bench_function(name, |b| {
            b.iter_custom(|n| on_worker(|| timed(n, || trainer.step(&segs, &mut rng))))
        });
    }
    g.finish();

    let mut g = c.benchmark_group("grbal_adapt_step");
    let s = shape(vec![32, 32]);
    let mut params = vec![0.0; s.n_params()];
    s.glorot_init(&mut rng, &mut params);
    let model = GrbalModel {
        shape: s.clone(),
        norm,
        params,
        inner_lr: 0.003,
        window: 32,
    };
    let (x, y) = (&data.tasks[0].x[..32 * 8], &data.tasks[0].y[..32 * 6]);
    let mut work = Adaptation::default();
    let mut adapted = vec![0.0f32; model.params.len()];
    g.throughput(Throughput::Elements(step_flops(&s, 32, 1)));
    g.bench_function("car-2x32-window-32", |b| {
        b.iter(|| model.adapt(x, y, &mut work, &mut adapted))
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).warm_up_time(std::time::Duration::from_secs(1))
        .measurement_time(std::time::Duration::from_secs(3));
    targets = bench, bench_grbal
}
criterion_main!(benches);

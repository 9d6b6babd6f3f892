//! Planner throughput on the host: one iCEM batch of the car's model (9 particles 8 → 2×32 → 6, the
//! firmware's ensemble) scored over 100 sequences × horizon 16 by the batched posterior objective, next to
//! the layer products at its shapes (32×32, 32×8 and 6×32 weights times 100 points) by nalgebra's `gemm`,
//! the trainer's `mm_nn` and the planner's packed panel layer (bias and ReLU included, 7 panels of 16
//! points) in the same run; and one whole control step
//! (iCEM, population 100, 3 iterations, optimistic). The same batch with `tanh` units, and the activation
//! itself over one layer's outputs (32 × 900) by `libm::tanhf` and by `pacoh_core::model::math::tanh`.
//!
//! FLOPs: `2 · MACs per model step · particles · sequences · horizon` for a batch.
//!
//! Run: `cargo bench -p pacoh-learn --bench planning`.
#![allow(missing_docs)] // criterion's macros generate undocumented items

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::DMatrix;
use pacoh_core::control::icem::{Icem, IcemConfig, Objective};
use pacoh_core::control::planning::Exploration;
use pacoh_core::control::reward::Task;
use pacoh_core::{Activation, NormStats, Target};
use pacoh_learn::bayes::bnn::{Posterior, PosteriorConfig, fixed_prior_init};
use pacoh_learn::bayes::objective::PosteriorObjective;
use pacoh_learn::numerics::matmul::{self, Strided};
use pacoh_learn::numerics::net::MlpShape;
use pacoh_learn::numerics::panel::{LANES, PackedLayer};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn bench(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut posterior = |activation| {
        let shape = MlpShape {
            input_dim: 8,
            hidden: vec![32, 32],
            output_dim: 6,
            activation,
        };
        Posterior {
            shape: shape.clone(),
            norm: NormStats::identity(8, 6),
            target: Target::Delta,
            particles: fixed_prior_init(&shape, &PosteriorConfig::default(), 9, &mut rng),
        }
    };
    let post = posterior(Activation::Relu);
    let post_tanh = posterior(Activation::Tanh);
    let shape = post.shape.clone();
    let (n, h) = (100usize, 16usize);
    let dim = 2 + 6;
    let seqs: Vec<f32> = (0..n * h * dim)
        .map(|_| rng.random_range(-1.0f32..1.0))
        .collect();
    let start = [-1.04f32, -1.42, 1.57, 0.0, 0.0, 0.0];
    let mode = Exploration::Optimistic { beta: 0.25 };

    let mut g = c.benchmark_group("planning");
    let flops = (2 * shape.macs_per_point() * 9 * n * h) as u64;
    g.throughput(Throughput::Elements(flops));
    for (name, p) in [
        ("batch-car-9x2x32-n100-h16", &post),
        ("batch-car-9x2x32-tanh-n100-h16", &post_tanh),
    ] {
        g.bench_function(name, |b| {
            let mut out = vec![0.0f32; n];
            b.iter(|| {
                let mut obj = PosteriorObjective::new(p, &start, 2, Task::car_parking(), mode, 1);
                obj.returns(&seqs, n, h, dim, &mut out);
                std::hint::black_box(&out);
            })
        });
    }
    // The layer products of the batch: input (32×8), hidden (32×32) and output (6×32) weights times
    // 100 points, by nalgebra and by the trainer's kernel.
    for (m, k) in [(32usize, 32usize), (32, 8), (6, 32)] {
        let w = DMatrix::from_fn(m, k, |_, _| rng.random_range(-1.0f32..1.0));
        let a = DMatrix::from_fn(k, n, |_, _| rng.random_range(-1.0f32..1.0));
        let mut z = DMatrix::zeros(m, n);
        g.throughput(Throughput::Elements((2 * m * k * n) as u64));
        g.bench_function(format!("gemm-{m}x{k}x{n}"), |b| {
            b.iter(|| {
                z.gemm(1.0, &w, &a, 0.0);
                std::hint::black_box(&z);
            })
        });
        g.bench_function(format!("mm_nn-{m}x{k}x{n}"), |b| {
            b.iter(|| {
                matmul::mm_nn(
                    m,
                    n,
                    k,
                    w.as_slice(),
                    Strided::col_major(a.as_slice(), k),
                    z.as_mut_slice(),
                    false,
                );
                std::hint::black_box(&z);
            })
        });
        let layer = PackedLayer::new(k, m, w.as_slice(), &vec![0.1; m], Some(Activation::Relu));
        let panels = n.div_ceil(LANES);
        let x: Vec<f32> = (0..panels * k * LANES)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        let mut out = vec![0.0f32; panels * layer.rows() * LANES];
        g.bench_function(format!("panel-{m}x{k}x{n}"), |b| {
            b.iter(|| {
                layer.apply(&x, k, &mut out, panels);
                std::hint::black_box(&out);
            })
        });
    }
    g.finish();

    let mut g = c.benchmark_group("tanh");
    let z0: Vec<f32> = (0..32 * 900)
        .map(|_| rng.random_range(-3.0f32..3.0))
        .collect();
    g.throughput(Throughput::Elements(z0.len() as u64));
    let mut buf = z0.clone();
    g.bench_function("libm-32x900", |b| {
        b.iter(|| {
            buf.copy_from_slice(&z0);
            buf.iter_mut().for_each(|v| *v = libm::tanhf(*v));
            std::hint::black_box(&buf);
        })
    });
    g.bench_function("math-32x900", |b| {
        b.iter(|| {
            buf.copy_from_slice(&z0);
            Activation::Tanh.apply(&mut buf);
            std::hint::black_box(&buf);
        })
    });
    g.finish();

    let mut g = c.benchmark_group("control_step");
    g.sample_size(10);
    let cfg = IcemConfig::default();
    g.bench_function("icem-car-p100-h16-3it", |b| {
        let dim = mode.plan_dim(2, 6);
        let mut icem = Icem::allocated(cfg, &vec![-1.0; dim], &vec![1.0; dim], 3).unwrap();
        let mut act = [0.0f32; 2];
        b.iter(|| {
            let mut obj = PosteriorObjective::new(&post, &start, 2, Task::car_parking(), mode, 1);
            icem.plan(&mut obj, &mut act).unwrap();
            std::hint::black_box(act)
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

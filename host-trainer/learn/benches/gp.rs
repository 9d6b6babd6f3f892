//! The ML-GP model's hot paths at the reference's sizes, next to nalgebra's matrix product at the same
//! shapes in the same run:
//!
//! - `elbo_step/m180-n150-q8-d4`: one ELBO evaluation with its gradient (the model update's Adam step) for
//!   the cart-pole: 4 outputs, 180 inducing points, a batch of 5 episodes × 30 steps, inputs of 6 features
//!   and actions plus a 2-D latent; `m50-…` with 50 inducing points, and `shared-…` both on the model
//!   whose outputs share one kernel and one set of inducing inputs (`Svgp::elbo_tied`: one kernel part and
//!   one backward pass through it for all outputs);
//! - `moments/m180-q8-d4`: one moment-matched prediction of the 4 outputs under a Gaussian input;
//!   `moments/m50-q8-d4` the same with 50 inducing points (the scale of `results/mlgp/cartpole-m50/`);
//!   `shared-` names: the same models with one kernel and one set of inducing inputs for all outputs
//!   (`[gp] shared_kernel`, the reference's model: one `Q` matrix instead of one per pair of outputs);
//! - `mpc_rollout/h10`: one 10-step moment-matched rollout through `GpDynamics` (one sequence of iCEM's
//!   population), `mpc_rollout/shared-h10` on the shared-kernel model;
//! - `gemm/180x180x150`: nalgebra's product at the ELBO's main shape (`L_zz⁻¹ K_zx` is a triangular solve
//!   of that size);
//! - `elbo_value/…` and `moments/…` with `naive-` names: the same by `pacoh_learn::gp::naive` (the
//!   equations as they read, explicit inverses, every matrix formed), in the same run; `elbo_value/fast`
//!   is the bound without its gradient.
//!
//! The share of the matrix-product rate counts the dense work by shape (2 FLOP per multiply-add): per
//! output of the ELBO step, the Cholesky factor M³/3, the forward solve M²N, `LᵀA` 2M²N, and in the
//! backward pass `L B̄` and `A B̄ᵀ` 2M²N each, the transposed solve M²N, `K̄_zx Aᵀ` 2M²N and the
//! Cholesky adjoint ≈ M³; per output pair of the moments, `w_aᵀ T w_b` 2M²D and M² exponentials (counted
//! as one FLOP each, which flatters the rate).
//!
//! Run: `cargo bench -p pacoh-learn --bench gp`.
#![allow(missing_docs)] // criterion's macros generate undocumented items

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::{DMatrix, DVector};
use pacoh_learn::gp::kernel::ArdSe;
use pacoh_learn::gp::moments::Predictor;
use pacoh_learn::gp::naive;
use pacoh_learn::gp::propagate::{GpDynamics, Scaling, StateMap};
use pacoh_learn::gp::svgp::{Batch, Svgp};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn model(rng: &mut ChaCha8Rng, d0: usize, latent: usize, outputs: usize, m: usize) -> Svgp {
    let q = d0 + latent;
    let z = DMatrix::from_fn(q, m, |_, _| rng.random_range(-2.0..2.0));
    let mut s = Svgp::new(d0, latent, outputs, 6, z, 0.1);
    for o in &mut s.outputs {
        o.kernel = ArdSe {
            log_var: 0.0,
            log_len: (0..q).map(|_| rng.random_range(0.0..0.7)).collect(),
        };
        o.m.iter_mut()
            .for_each(|v| *v = rng.random_range(-1.0..1.0));
        for j in 0..m {
            o.l[(j, j)] = 0.5;
        }
    }
    s
}

/// `s` with its first output's kernel and inducing inputs in every output (the reference's model,
/// `[gp] shared_kernel`): the moments' one-`Q` path.
fn shared(mut s: Svgp) -> Svgp {
    let (kernel, z) = (s.outputs[0].kernel.clone(), s.outputs[0].z.clone());
    for o in &mut s.outputs {
        o.kernel.clone_from(&kernel);
        o.z.copy_from(&z);
    }
    s
}

fn bench(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let (d0, latent, outputs, m, n) = (6, 2, 4, 180, 150);
    let svgp = model(&mut rng, d0, latent, outputs, m);
    let x = DMatrix::from_fn(d0, n, |_, _| rng.random_range(-2.0..2.0));
    let y = DMatrix::from_fn(outputs, n, |_, _| rng.random_range(-1.0..1.0));
    let task: Vec<usize> = (0..n).map(|i| i / 30).collect();
    let eps: Vec<Vec<f64>> = (0..6).map(|_| vec![0.3, -0.2]).collect();
    let mut g = c.benchmark_group("elbo_step");
    g.sample_size(20);
    let svgp_shared = shared(svgp.clone());
    let small_elbo = model(&mut ChaCha8Rng::seed_from_u64(2), d0, latent, outputs, 50);
    let small_shared = shared(small_elbo.clone());
    for (name, s, tied) in [
        ("m180-n150-q8-d4", &svgp, false),
        ("shared-m180-n150-q8-d4", &svgp_shared, true),
        ("m50-n150-q8-d4", &small_elbo, false),
        ("shared-m50-n150-q8-d4", &small_shared, true),
    ] {
        g.bench_function(name, |b| {
            b.iter(|| {
                let mut grad = s.zeros_like();
                let batch = Batch {
                    x: &x,
                    y: &y,
                    task: &task,
                    scale: 10.0,
                };
                if tied {
                    s.elbo_tied(batch, &eps, Some(&mut grad)).unwrap()
                } else {
                    s.elbo(batch, &eps, Some(&mut grad)).unwrap()
                }
            })
        });
    }
    g.finish();

    let mut g = c.benchmark_group("elbo_value");
    g.sample_size(20);
    let batch = || Batch {
        x: &x,
        y: &y,
        task: &task,
        scale: 10.0,
    };
    g.bench_function("fast-m180-n150-q8-d4", |b| {
        b.iter(|| svgp.elbo(batch(), &eps, None).unwrap())
    });
    g.bench_function("naive-m180-n150-q8-d4", |b| {
        b.iter(|| naive::elbo(&svgp, batch(), &eps).unwrap())
    });
    g.finish();

    let p = Predictor::new(&svgp.outputs).unwrap();
    let mu = DVector::from_fn(d0 + latent, |_, _| rng.random_range(-0.5..0.5));
    let a = DMatrix::from_fn(d0 + latent, d0 + latent, |_, _| rng.random_range(-0.2..0.2));
    let sigma = &a * a.transpose();
    let mut g = c.benchmark_group("moments");
    g.bench_function("m180-q8-d4", |b| b.iter(|| p.moments(&mu, &sigma)));
    // its own generator, so that the models after it are those of the earlier runs
    let small = model(&mut ChaCha8Rng::seed_from_u64(1), d0, latent, outputs, 50);
    let p50 = Predictor::new(&small.outputs).unwrap();
    g.bench_function("m50-q8-d4", |b| b.iter(|| p50.moments(&mu, &sigma)));
    let shared180 = Predictor::new(&shared(svgp.clone()).outputs).unwrap();
    g.bench_function("shared-m180-q8-d4", |b| {
        b.iter(|| shared180.moments(&mu, &sigma))
    });
    let shared50 = Predictor::new(&shared(small.clone()).outputs).unwrap();
    g.bench_function("shared-m50-q8-d4", |b| {
        b.iter(|| shared50.moments(&mu, &sigma))
    });
    g.sample_size(10);
    g.bench_function("naive-m180-q8-d4", |b| {
        b.iter(|| naive::moments(&svgp.outputs, &mu, &sigma).unwrap())
    });
    g.finish();

    // the cart-pole's dynamics: state 4 (one angle), features 5, action 1, latent 2 → 8 inputs
    let dyn_model = model(&mut rng, 6, 2, 4, m);
    let dy = GpDynamics::new(
        StateMap {
            state_dim: 4,
            angles: vec![1],
        },
        1,
        Scaling::identity(8, 4),
        &dyn_model.outputs,
        Some(dyn_model.tasks[0].clone()),
    )
    .unwrap();
    let dy_shared = GpDynamics::new(
        dy.map.clone(),
        1,
        dy.scaling.clone(),
        &shared(dyn_model.clone()).outputs,
        Some(dyn_model.tasks[0].clone()),
    )
    .unwrap();
    let s0 = DVector::from_column_slice(&[0.0, 3.0, 0.1, -0.2]);
    let z0 = DMatrix::zeros(4, 4);
    let mut g = c.benchmark_group("mpc_rollout");
    for (name, d) in [("h10", &dy), ("shared-h10", &dy_shared)] {
        g.bench_function(name, |b| {
            b.iter(|| {
                let (mut mu, mut sg) = (s0.clone(), z0.clone());
                for t in 0..10 {
                    (mu, sg) = d.step(&mu, &sg, &[0.1 * t as f64 - 0.5]);
                }
                mu
            })
        });
    }
    g.finish();

    let mut g = c.benchmark_group("gemm");
    let a = DMatrix::<f64>::from_fn(180, 180, |_, _| rng.random_range(-1.0..1.0));
    let bm = DMatrix::<f64>::from_fn(180, 150, |_, _| rng.random_range(-1.0..1.0));
    let mut out = DMatrix::<f64>::zeros(180, 150);
    g.throughput(Throughput::Elements(2 * 180 * 180 * 150));
    g.bench_function("180x180x150", |b| b.iter(|| out.gemm(1.0, &a, &bm, 0.0)));
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

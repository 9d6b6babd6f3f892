//! The planner's model rollout at the shapes of the JAX comparison (`scripts/bench-planning-vs-jax.sh`):
//! `N` action sequences rolled out over a horizon `H` through a 9-particle ensemble `6+2 → depth×width →
//! 6` (ReLU), greedy, with the car's reward, by the product's planning objective
//! (`PosteriorObjective::returns`, the population split over rayon's threads). One model step is one
//! state–action pair through all 9 particles with the mean and std aggregated, as in the JAX anchor.
//!
//! Also the machine's multiply-add peak: independent fused multiply-add chains in registers on one
//! thread and on two at once, the ceiling every rate here is a share of.
//!
//! Run: `cargo bench -p pacoh-learn --bench rollout [-- REPS] [SHAPE]` (rayon's threads from
//! `RAYON_NUM_THREADS`; SHAPE, a part of a shape's label such as `4x200` or `N=32`, runs the matching
//! shapes only and skips the peak and layer lines). Prints one line per shape: min and median milliseconds per rollout over REPS
//! (default 5) after one warm-up, model steps per second and GFLOP/s (`2 · MACs · 9 · N · H` of the
//! dense layers only, the anchor's count).
#![allow(missing_docs)]

use std::time::Instant;

use pacoh_core::control::icem::Objective;
use pacoh_core::control::planning::Exploration;
use pacoh_core::control::reward::Task;
use pacoh_core::{Activation, NormStats, Target};
use pacoh_learn::bayes::bnn::{Posterior, PosteriorConfig, fixed_prior_init};
use pacoh_learn::bayes::objective::PosteriorObjective;
use pacoh_learn::numerics::net::MlpShape;
use pacoh_learn::numerics::panel::{LANES, PackedLayer};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// (depth, width, N, H): the comparison's five shapes.
const SHAPES: [(usize, usize, usize, usize); 5] = [
    (2, 32, 100, 16),
    (2, 32, 32, 10),
    (2, 64, 500, 30),
    (2, 64, 100, 15),
    (4, 200, 500, 30),
];

/// FLOPs per second of `lanes`-wide fused multiply-add chains kept in registers, for about `secs`.
fn fma_peak(secs: f64) -> f64 {
    const CHAINS: usize = 12;
    const W: usize = 8;
    let mut acc = [[1.0f32; W]; CHAINS];
    let (m, a) = (
        std::hint::black_box(0.999_f32),
        std::hint::black_box(0.001_f32),
    );
    let iters = 1_000_000usize;
    let t0 = Instant::now();
    let mut rounds = 0usize;
    while t0.elapsed().as_secs_f64() < secs {
        for _ in 0..iters {
            for row in acc.iter_mut() {
                for v in row.iter_mut() {
                    *v = v.mul_add(m, a);
                }
            }
        }
        rounds += 1;
    }
    std::hint::black_box(&acc);
    (2 * CHAINS * W * iters * rounds) as f64 / t0.elapsed().as_secs_f64()
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let reps: usize = args.iter().find_map(|a| a.parse().ok()).unwrap_or(5);
    // a shape label such as "2x32" or "N=500" keeps the matching shapes only
    let filter = args.iter().find(|a| a.parse::<usize>().is_err());
    let threads = rayon::current_num_threads();
    if cfg!(target_feature = "fma") && filter.is_none() {
        let one = fma_peak(0.5);
        let two: f64 = std::thread::scope(|s| {
            let hs: Vec<_> = (0..2).map(|_| s.spawn(|| fma_peak(0.5))).collect();
            hs.into_iter().map(|h| h.join().unwrap()).sum()
        });
        println!(
            "peak: fused multiply-add chains {:.1} GFLOP/s on one thread, {:.1} on two",
            one / 1e9,
            two / 1e9
        );
    }
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    // One layer's product over 32 panels (512 points), repeated: the kernel alone.
    let layers = [(200usize, 200usize), (64, 64), (32, 32), (8, 200), (200, 6)];
    for (fi, fo) in layers.into_iter().filter(|_| filter.is_none()) {
        let w: Vec<f32> = (0..fi * fo)
            .map(|_| rng.random_range(-0.1f32..0.1))
            .collect();
        let b = vec![0.01f32; fo];
        let layer = PackedLayer::new(fi, fo, &w, &b, Some(Activation::Relu));
        let panels = 32;
        let x: Vec<f32> = (0..panels * fi * LANES)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        let mut z = vec![0.0f32; panels * layer.rows() * LANES];
        let reps = (20_000_000 / (fi * fo * panels)).max(1);
        let t0 = Instant::now();
        for _ in 0..reps {
            layer.apply(&x, fi, &mut z, panels);
            std::hint::black_box(&z);
        }
        let secs = t0.elapsed().as_secs_f64();
        let flops = (2 * fi * fo * panels * LANES * reps) as f64;
        println!(
            "layer {fi}->{fo} x {} points: {:.1} GFLOP/s",
            panels * LANES,
            flops / secs / 1e9
        );
    }
    for (depth, width, n, h) in SHAPES {
        let label = format!("P=9 6+2->{depth}x{width}->6 N={n} H={h}");
        if filter.is_some_and(|f| !label.contains(f.as_str())) {
            continue;
        }
        let shape = MlpShape {
            input_dim: 8,
            hidden: vec![width; depth],
            output_dim: 6,
            activation: Activation::Relu,
        };
        let post = Posterior {
            particles: fixed_prior_init(&shape, &PosteriorConfig::default(), 9, &mut rng),
            shape: shape.clone(),
            norm: NormStats::identity(8, 6),
            target: Target::Delta,
        };
        let seqs: Vec<f32> = (0..n * h * 2)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        let start = [-1.04f32, -1.42, 1.57, 0.0, 0.0, 0.0];
        let mut obj = PosteriorObjective::new(
            &post,
            &start,
            2,
            Task::car_parking(),
            Exploration::Greedy,
            1,
        );
        let mut out = vec![0.0f32; n];
        let mut times = Vec::with_capacity(reps);
        for r in 0..=reps {
            let t0 = Instant::now();
            obj.returns(&seqs, n, h, 2, &mut out);
            std::hint::black_box(&out);
            if r > 0 {
                times.push(t0.elapsed().as_secs_f64());
            }
        }
        times.sort_by(f64::total_cmp);
        let (min, med) = (times[0], times[times.len() / 2]);
        let steps = (n * h) as f64;
        let flops = 2.0 * (shape.macs_per_point() * 9) as f64 * steps;
        println!(
            "ours threads={threads} {label}: min {:.3} ms, median {:.3} ms/rollout, {:.0} model steps/s, {:.1} GFLOP/s",
            min * 1e3,
            med * 1e3,
            steps / med,
            flops / med / 1e9
        );
    }
}

//! Simulated steps per second of each plant (`cargo bench -p firmware-sim --bench plants`): 1000 control
//! steps per iteration under a fixed, varied action sequence, resetting (with a fresh seed) whenever an
//! episode ends, and reading the noisy observation after every step as a data-collection loop would; and the
//! same through the virtual MCU (`vmcu_steps`: the car's controller step, exploration policy and log ring in
//! the loop).
#![allow(missing_docs)] // criterion's macros generate undocumented items

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use firmware_sim::plant::{self, PLANTS, Plant};

const STEPS: usize = 1000;

/// A deterministic action sequence that exercises the whole action range.
fn actions(dim: usize) -> Vec<Vec<f64>> {
    (0..STEPS)
        .map(|k| {
            (0..dim)
                .map(|i| (k as f64 * (0.05 + 0.03 * i as f64)).sin())
                .collect()
        })
        .collect()
}

fn run(p: &mut dyn Plant, acts: &[Vec<f64>], seed: &mut u64) -> f64 {
    let mut sum = 0.0;
    for a in acts {
        let s = p.step(a);
        sum += s.reward + p.observe_noisy()[0];
        if s.done {
            *seed += 1;
            p.reset(*seed);
        }
    }
    sum
}

fn plants(c: &mut Criterion) {
    let mut g = c.benchmark_group("plant_steps");
    g.throughput(Throughput::Elements(STEPS as u64));
    for &name in PLANTS {
        let mut p = plant::by_name(name, Some("random-1")).unwrap();
        let acts = actions(p.action_dim());
        let mut seed = 0;
        p.reset(seed);
        g.bench_function(name, |b| {
            b.iter(|| black_box(run(p.as_mut(), black_box(&acts), &mut seed)))
        });
    }
    g.finish();
}

/// Control steps per second through the virtual MCU: the car's firmware logic (colored-noise exploration
/// policy, transition log) driving the plant, episodes restarted as they end.
fn vmcu(c: &mut Criterion) {
    use firmware_sim::vmcu::{VirtualMcu, erased_flash};
    use pacoh_core::link::protocol::PolicyKind;
    let mut g = c.benchmark_group("vmcu_steps");
    g.throughput(Throughput::Elements(STEPS as u64));
    for &name in PLANTS {
        let p = plant::by_name(name, Some("random-1")).unwrap();
        if firmware_sim::vmcu::check_fits(p.as_ref()).is_err() {
            continue;
        }
        let max = p.max_steps() as u32;
        let mut mcu = VirtualMcu::new(p, erased_flash());
        let mut seed = 0u64;
        g.bench_function(name, |b| {
            b.iter(|| {
                let mut ticks = 0;
                while ticks < STEPS {
                    if !mcu.running() {
                        seed += 1;
                        let policy = PolicyKind::Random {
                            beta: 2.0,
                            scale: 0.5,
                        };
                        mcu.start_episode(policy, seed, max).unwrap();
                    }
                    ticks += usize::from(mcu.tick());
                }
                black_box(mcu.device().log().next_seq())
            })
        });
    }
    g.finish();
}

criterion_group!(benches, plants, vmcu);
criterion_main!(benches);

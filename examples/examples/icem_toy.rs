//! Plans with iCEM on a toy problem: a 1-D point mass (position x, velocity v) pushed by an acceleration
//! a ∈ [−1, 1], whose return over the horizon is −Σ_t (x_t − target)².
//!
//! It plans the first action from rest at x = 0 (it must push towards the target at x = 1), then runs the
//! planner as model-predictive control for a few steps (plan, apply the first action, plan again: each call
//! warm-starts from the previous plan).
//!
//! Run it with `cargo run --release -p pacoh-examples --example icem_toy`.

use pacoh_core::control::icem::{Icem, IcemConfig, Objective};

const DT: f32 = 0.1;
const TARGET: f32 = 1.0;

/// One step of the point mass: `(x, v)` after applying acceleration `a` for `DT`.
fn step((x, v): (f32, f32), a: f32) -> (f32, f32) {
    (x + DT * v, v + DT * a)
}

/// The return of every action sequence from the current state.
struct PointMass {
    state: (f32, f32),
}

impl Objective for PointMass {
    fn returns(&mut self, seqs: &[f32], n: usize, horizon: usize, dim: usize, out: &mut [f32]) {
        for (seq, ret) in seqs.chunks(horizon * dim).zip(out).take(n) {
            let mut s = self.state;
            *ret = -seq
                .iter()
                .map(|&a| {
                    s = step(s, a);
                    (s.0 - TARGET).powi(2)
                })
                .sum::<f32>();
        }
    }
}

fn main() -> anyhow::Result<()> {
    let cfg = IcemConfig {
        horizon: 20,
        population: 64,
        elites: 8,
        iterations: 4,
        ..IcemConfig::default()
    };
    // The planner's memory is the caller's (an array on the car, a Vec here).
    // On the car the storage is a static buffer (`Icem::new`); on the host the planner allocates it.
    let mut icem = Icem::allocated(cfg, &[-1.0], &[1.0], 42)?;
    let mut obj = PointMass { state: (0.0, 0.0) };
    let mut action = [0.0f32];
    let ret = icem.plan(&mut obj, &mut action)?;
    println!(
        "from x = 0 at rest: first action {:+.3} (return of its plan {ret:.3})",
        action[0]
    );
    assert!(action[0] > 0.0, "no push towards the target");

    // Model-predictive control: apply the first action, plan again from where the mass is.
    for _ in 0..40 {
        obj.state = step(obj.state, action[0]);
        icem.plan(&mut obj, &mut action)?;
    }
    let (x, v) = obj.state;
    println!("after 40 steps (4 s): x = {x:.3}, v = {v:+.3}, target {TARGET}");
    assert!(
        (x - TARGET).abs() < 0.2,
        "the mass did not reach the target"
    );
    Ok(())
}

/// `cargo test` runs the example: its assertions are the test.
#[test]
fn runs() {
    main().unwrap();
}

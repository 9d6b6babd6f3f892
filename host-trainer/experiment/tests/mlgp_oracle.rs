//! ML-GP's controller (iCEM and a Levenberg–Marquardt polish on the moment-matched expected tip cost,
//! horizon 10, `MpcConfig::mlgp`) on the true plants' mean dynamics solves the paper's test tasks by the
//! paper's criterion: the tip within 8 cm (cart-pole) or 22 cm (double pendulum) of its goal for at least
//! the last 10 of 30 steps. Each test task runs from one start (fixed seeds). Not every start succeeds:
//! over three other starts per task, cart-pole `m0.9-l0.7` fails two of three
//! (`results/mlgp/oracle-grid.csv`, from `oracle_grid` below).

use firmware_sim::plant::{cartpole, double_pendulum};
use nalgebra::{DMatrix, DVector};
use pacoh_experiment::mlgp::{GpPlant, PlantMean};
use pacoh_learn::gp::mpc::{MomentMpc, MpcConfig};

/// One oracle episode: solved, and the worst tip distance of the last 10 steps.
fn oracle_episode(plant: &str, task: &str, seed: u64) -> (bool, f64) {
    let mut gp = GpPlant::new(plant, task).unwrap();
    let model = PlantMean::new(gp.plant.as_ref());
    let mut mpc = MomentMpc::new(MpcConfig::mlgp(), gp.plant.action_dim(), seed).unwrap();
    gp.plant.reset(seed);
    let n = gp.plant.state_dim();
    let zero = DMatrix::zeros(n, n);
    let mut states = Vec::new();
    for _ in 0..gp.plant.max_steps() {
        let s = DVector::from_column_slice(gp.plant.state());
        let (a, _) = mpc.act(&model, &gp.cost, &s, &zero);
        gp.plant.step(&a);
        states.push(gp.plant.state().to_vec());
    }
    let worst = states[states.len() - 10..]
        .iter()
        .map(|s| gp.tip_distance(s))
        .fold(0.0, f64::max);
    (gp.solved(&states), worst)
}

#[test]
fn the_oracle_controller_solves_every_cart_pole_test_task() {
    for (i, task) in cartpole::mlgp_test_tasks().iter().enumerate() {
        let (ok, worst) = oracle_episode("cartpole-mlgp", task, 10 + i as u64);
        assert!(
            ok,
            "{task}: not solved, worst tip distance of the last 10 steps {worst:.3} m"
        );
    }
}

#[test]
fn the_oracle_controller_solves_every_double_pendulum_test_task() {
    for (i, task) in double_pendulum::mlgp_test_tasks().iter().enumerate() {
        let (ok, worst) = oracle_episode("double-pendulum", task, 20 + i as u64);
        assert!(
            ok,
            "{task}: not solved, worst tip distance of the last 10 steps {worst:.3} m"
        );
    }
}

/// Every training and test task of both plants from three starts, as CSV on stderr
/// (`results/mlgp/oracle-grid.csv`): `cargo test --release -p pacoh-experiment --test mlgp_oracle --
/// --ignored --nocapture oracle_grid`.
#[test]
#[ignore = "about 60 s in release; writes the committed oracle grid"]
fn oracle_grid() {
    eprintln!("plant,task,start_seed,solved,worst_tip_last10_m,seconds");
    for (plant, tasks) in [
        (
            "cartpole-mlgp",
            [cartpole::mlgp_train_tasks(), cartpole::mlgp_test_tasks()].concat(),
        ),
        (
            "double-pendulum",
            [
                double_pendulum::mlgp_train_tasks(),
                double_pendulum::mlgp_test_tasks(),
            ]
            .concat(),
        ),
    ] {
        for task in &tasks {
            for seed in [101u64, 102, 103] {
                let t0 = std::time::Instant::now();
                let (ok, worst) = oracle_episode(plant, task, seed);
                let secs = t0.elapsed().as_secs_f64();
                eprintln!("{plant},{task},{seed},{ok},{worst:.4},{secs:.2}");
            }
        }
    }
}

//! ML-GP's controller (iCEM and a Levenberg–Marquardt polish on the moment-matched expected tip cost,
//! horizon 10, `MpcConfig::mlgp`) on the true plants' mean dynamics solves the paper's test tasks by the
//! paper's criterion: the tip within 8 cm (cart-pole) or 22 cm (double pendulum) of its goal for at least
//! the last 10 of 30 steps. Each test task runs from one start (fixed seeds). Not every start succeeds:
//! over three other starts per task, cart-pole `m0.9-l0.7` fails two of three
//! (`results/mlgp/oracle-grid.csv`, from `oracle_grid` below).

use firmware_sim::plant::{cartpole, double_pendulum};
use pacoh_experiment::mlgp::{GpPlant, oracle_trial, oracle_trial_with};
use pacoh_learn::gp::mpc::MpcConfig;

/// One oracle episode: solved, and the worst tip distance of the last 10 steps.
fn oracle_episode(plant: &str, task: &str, seed: u64) -> (bool, f64) {
    let mut gp = GpPlant::new(plant, task).unwrap();
    let steps = gp.plant.max_steps();
    let trial = oracle_trial(&mut gp, seed, steps);
    judged(&gp, &trial)
}

/// Whether `trial` solved `gp`'s task, and the worst tip distance of its last 10 steps.
fn judged(gp: &GpPlant, trial: &pacoh_experiment::mlgp::Trial) -> (bool, f64) {
    let states = trial.after_steps();
    let worst = states[states.len() - 10..]
        .iter()
        .map(|s| gp.tip_distance(s))
        .fold(0.0, f64::max);
    (gp.solved(states), worst)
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

/// Both plants with every training and test task of the paper's grids.
fn grid() -> [(&'static str, Vec<String>); 2] {
    [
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
    ]
}

/// Every training and test task of both plants from three starts, as CSV on stderr
/// (`results/mlgp/oracle-grid.csv`): `cargo test --release -p pacoh-experiment --test mlgp_oracle --
/// --ignored --nocapture oracle_grid`.
#[test]
#[ignore = "about 60 s in release; writes the committed oracle grid"]
fn oracle_grid() {
    eprintln!("plant,task,start_seed,solved,worst_tip_last10_m,seconds");
    for (plant, tasks) in grid() {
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

/// [`oracle_grid`] with the reference's two controller habits (`MpcConfig::reference`: the horizon
/// shrinks at the episode's end; a trial starts from the last one's actions): every task and start
/// twice, the second trial after the first (`results/mlgp/oracle-grid-reference.csv`):
/// `cargo test --release -p pacoh-experiment --test mlgp_oracle -- --ignored --nocapture
/// oracle_grid_reference`.
#[test]
#[ignore = "about 2 min in release; writes the committed oracle grid of the reference's habits"]
fn oracle_grid_reference() {
    eprintln!("plant,task,start_seed,trial,solved,worst_tip_last10_m,seconds");
    for (plant, tasks) in grid() {
        for task in &tasks {
            for seed in [101u64, 102, 103] {
                let mut gp = GpPlant::new(plant, task).unwrap();
                let steps = gp.plant.max_steps();
                let mut last: Option<Vec<Vec<f64>>> = None;
                for k in 1..=2 {
                    let t0 = std::time::Instant::now();
                    let cfg = MpcConfig::reference();
                    let trial =
                        oracle_trial_with(&mut gp, seed, steps, cfg, last.as_deref()).unwrap();
                    let secs = t0.elapsed().as_secs_f64();
                    let (ok, worst) = judged(&gp, &trial);
                    eprintln!("{plant},{task},{seed},{k},{ok},{worst:.4},{secs:.2}");
                    last = Some(trial.actions);
                }
            }
        }
    }
}

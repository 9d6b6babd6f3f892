//! SAC on the simulated plants' true dynamics: the pendulum swung up, the car parked (they check that the
//! learner solves the tasks at all, before any learned model enters), and its speed.

use firmware_sim::plant::Plant;
use pacoh_experiment::plants::{rollout_return, true_plant};
use pacoh_learn::policy::sac::{EnvSpec, Sac, SacConfig, SacMode, train};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn reset_observations(plant: &mut dyn Plant, n: u64) -> Vec<Vec<f32>> {
    (0..n)
        .map(|s| {
            plant.reset(s);
            plant.observe().iter().map(|&v| v as f32).collect()
        })
        .collect()
}

/// SAC on the true pendulum dynamics swings it up. On the real plant over one episode (250 steps from
/// hanging down) the zero policy earns −2465 and uniformly random actions −2221 (−1925 with another
/// draw); this configuration reaches −374 (seeds 1 to 7: −359 to −383) after 6000 gradient steps, about
/// 4 s in release. Rollouts of 100 steps from the reset states, since every start state hangs down and a
/// swing-up takes about 50 steps.
#[test]
fn sac_swings_up_the_true_pendulum() {
    let mut plant = firmware_sim::plant::by_name("pendulum", None).unwrap();
    let starts = reset_observations(plant.as_mut(), 16);
    let model = true_plant(plant.as_ref());
    let env = EnvSpec::unit_actions(plant.reward_task(), vec![0.0; 3], vec![1.0, 1.0, 4.0]);
    let cfg = SacConfig {
        critic_hidden: vec![64, 64],
        batch_size: 128,
        lr: 1e-3,
        gradient_steps: 6000,
        rollouts: 16,
        rollout_len: 100,
        rollout_every: 50,
        learning_starts: 1000,
        ..SacConfig::default()
    };
    let policy = train(&model, &env, &starts, &cfg, 0, |_| {}).unwrap();
    let episode = |plant: &mut dyn Plant, seed, act: &mut dyn FnMut() -> f32| {
        firmware_sim::oracle::run_episode(plant, seed, |_, _| vec![act()]).episode_return
    };
    let zero = episode(plant.as_mut(), 1, &mut || 0.0);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let random = episode(plant.as_mut(), 1, &mut || rng.random_range(-1.0f32..1.0));
    let trained: Vec<f64> = (1..3)
        .map(|s| rollout_return(&policy, plant.as_mut(), s))
        .collect();
    eprintln!("pendulum: zero {zero:.1}, random {random:.1}, trained {trained:?}");
    assert!(
        zero < -2000.0 && random < -1500.0,
        "zero {zero}, random {random}"
    );
    for r in &trained {
        assert!(
            *r > -1000.0,
            "trained {trained:?} (zero {zero}, random {random})"
        );
    }
}

/// Gradient steps per second at the default sizes (a measurement, not a check):
/// `cargo test -p pacoh-experiment --release --test sac_on_plants timing -- --ignored --nocapture`.
#[test]
#[ignore = "a timing, run by hand"]
fn timing_gradient_steps_per_second() {
    for (name, mode, critic) in [
        ("pendulum", SacMode::GreedySample, 128),
        ("pendulum", SacMode::GreedySample, 64),
        ("car", SacMode::GreedySample, 128),
        ("car", SacMode::Optimistic { beta: 1.0 }, 128),
        ("car", SacMode::Optimistic { beta: 1.0 }, 64),
    ] {
        let mut plant = firmware_sim::plant::by_name(name, None).unwrap();
        let starts = reset_observations(plant.as_mut(), 16);
        let model = true_plant(plant.as_ref());
        let ds = plant.obs_dim();
        let env = EnvSpec::unit_actions(plant.reward_task(), vec![0.0; ds], vec![1.0; ds]);
        let cfg = SacConfig {
            mode,
            critic_hidden: vec![critic; 2],
            ..SacConfig::default()
        };
        let (actor_hidden, critic_hidden, batch_size) = (
            cfg.actor_hidden.clone(),
            cfg.critic_hidden.clone(),
            cfg.batch_size,
        );
        let mut sac = Sac::new(env, cfg, 0).unwrap();
        sac.train_steps(&model, &starts, 200, |_| {}).unwrap();
        let n = 2000;
        let t0 = std::time::Instant::now();
        sac.train_steps(&model, &starts, n, |_| {}).unwrap();
        let dt = t0.elapsed().as_secs_f64();
        println!(
            "{name} {mode:?}: {:.0} gradient steps/s (actor {:?}, critics {:?}, batch {})",
            n as f64 / dt,
            actor_hidden,
            critic_hidden,
            batch_size
        );
    }
}

/// SAC at the default sizes on the true car dynamics, start states from the reset distribution, rollouts
/// of 100 steps: the zero policy earns 4.8 over an episode, iCEM on the true plant (the oracle) 190 to
/// 198, and this run 181, 180, 170 after 30k gradient steps (2×64 critics: 159, 128, 75). About 80 s
/// in release, hence ignored: `cargo test -p pacoh-experiment --release --test sac_on_plants sac_parks -- --ignored`.
#[test]
#[ignore = "about 80 s in release"]
fn sac_parks_the_true_car() {
    let mut plant = firmware_sim::plant::by_name("car", None).unwrap();
    let starts = reset_observations(plant.as_mut(), 16);
    let model = true_plant(plant.as_ref());
    let env = EnvSpec::unit_actions(
        plant.reward_task(),
        vec![0.0; 6],
        vec![1.0, 1.0, 1.5, 1.0, 1.0, 2.0],
    );
    let cfg = SacConfig {
        gradient_steps: 30_000,
        rollout_len: 100,
        ..SacConfig::default()
    };
    let policy = train(&model, &env, &starts, &cfg, 0, |_| {}).unwrap();
    let rets: Vec<f64> = (0..3)
        .map(|s| rollout_return(&policy, plant.as_mut(), 100 + s))
        .collect();
    eprintln!("car: trained {rets:?}");
    assert!(rets.iter().all(|&r| r > 100.0), "{rets:?}");
}

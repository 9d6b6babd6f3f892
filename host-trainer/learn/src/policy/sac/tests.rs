//! Unit tests of SAC: gradients against central differences, hand-computed values, determinism.
use super::*;
use super::{config::*, losses::*};
use nalgebra::DMatrix;
use pacoh_core::control::reward::Task;
use pacoh_core::control::rng::SplitMix64;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::numerics::net::{self, MlpShape, Tape};
use pacoh_core::Activation;

fn tiny(input_dim: usize, output_dim: usize) -> MlpShape {
    MlpShape {
        input_dim,
        hidden: vec![5, 4],
        output_dim,
        activation: Activation::Tanh,
    }
}

fn init(shape: &MlpShape, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let mut p = vec![0.0; shape.n_params()];
    shape.glorot_init(rng, &mut p);
    for v in p.iter_mut() {
        *v += rng.random_range(-0.2f32..0.2);
    }
    p
}

fn uniform(rng: &mut ChaCha8Rng, n: usize, lim: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-lim..lim)).collect()
}

/// Central differences of `f` at `p` compared with `g` coordinate by coordinate.
fn check_fd(p: &[f32], g: &[f32], h: f32, tol: f64, mut f: impl FnMut(&[f32]) -> f64) {
    let mut worst = 0.0f64;
    for k in 0..p.len() {
        let mut q = p.to_vec();
        q[k] = p[k] + h;
        let up = f(&q);
        q[k] = p[k] - h;
        let dn = f(&q);
        let fd = (up - dn) / (2.0 * f64::from(h));
        let err = (fd - f64::from(g[k])).abs() / (1e-2 + fd.abs().max(f64::from(g[k]).abs()));
        worst = worst.max(err);
        assert!(
            err < tol,
            "coordinate {k}: finite difference {fd}, gradient {}",
            g[k]
        );
    }
    assert!(worst.is_finite());
}

#[test]
fn critic_loss_gradient_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let s = tiny(4, CRITIC_OUTPUTS);
    let p = init(&s, &mut rng);
    let n = 7;
    let x = DMatrix::from_vec(4, n, uniform(&mut rng, 4 * n, 1.5));
    let y = uniform(&mut rng, n, 2.0);
    let mut cw = CriticWork::default();
    let (loss, _) = critic_loss_grad(&s, &p, &x, &y, &mut cw);
    let g = cw.grad.clone();
    let mut f = |q: &[f32]| f64::from(critic_loss_grad(&s, q, &x, &y, &mut cw).0);
    assert!((f(&p) - f64::from(loss)).abs() < 1e-7);
    check_fd(&p, &g, 1e-2, 5e-3, f);
}

/// The actor loss through both critics: the gradient with respect to the actor's parameters, and (the
/// part that needs the critics' input gradient) with respect to the actor's outputs.
#[test]
fn actor_loss_gradient_matches_finite_differences() {
    for mode_m in [1usize, 3] {
        let mut rng = ChaCha8Rng::seed_from_u64(2 + mode_m as u64);
        let (ds, m, n) = (2, mode_m, 6);
        let a_shape = tiny(ds, 2 * m);
        let c_shape = tiny(ds + m, CRITIC_OUTPUTS);
        let actor = init(&a_shape, &mut rng);
        let critics = [init(&c_shape, &mut rng), init(&c_shape, &mut rng)];
        let obs = DMatrix::from_vec(ds, n, uniform(&mut rng, ds * n, 1.5));
        let alpha = 0.37;
        // moderate noise: a saturated tanh makes the f32 loss too rough for finite differences (the
        // saturated regime is checked on the outputs below, with a smaller step)
        let mut aw = ActorWork {
            eps: uniform(&mut rng, m * n, 1.0),
            ..ActorWork::default()
        };
        let mut cw = [CriticWork::default(), CriticWork::default()];
        let crit = [critics[0].as_slice(), critics[1].as_slice()];
        let loss = actor_loss_grad(
            &a_shape, &actor, &c_shape, crit, &obs, alpha, &mut aw, &mut cw,
        );
        let g = aw.grad.clone();
        // both critics must be the minimum somewhere, or the test would not exercise the masking
        let mut min_first = 0;
        for b in 0..n {
            if cw[0].tape.output()[(0, b)] <= cw[1].tape.output()[(0, b)] {
                min_first += 1;
            }
        }
        let mut f = |q: &[f32]| {
            f64::from(actor_loss_grad(
                &a_shape, q, &c_shape, crit, &obs, alpha, &mut aw, &mut cw,
            ))
        };
        assert!((f(&actor) - f64::from(loss)).abs() < 1e-7);
        check_fd(&actor, &g, 1e-2, 1e-2, &mut f);
        assert!(
            (1..n).contains(&min_first),
            "m {m}: the first critic is the min at {min_first} of {n} points"
        );
    }
}

#[test]
fn actor_output_gradient_matches_finite_differences_including_the_clamp() {
    // The loss as a function of the actor's outputs, with a fixed linear critic (∂Q/∂a = c), so that
    // the squash, the log-std and its clamp are checked in isolation.
    let (m, n) = (2, 3);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut out = DMatrix::from_vec(2 * m, n, uniform(&mut rng, 2 * m * n, 1.0));
    out[(m, 1)] = 3.0; // above LOG_STD_MAX: no gradient
    out[(m + 1, 2)] = -25.0; // below LOG_STD_MIN
    let eps: Vec<f32> = (0..m * n)
        .map(|_| rng.sample::<f32, _>(StandardNormal))
        .collect();
    let c = uniform(&mut rng, m * n, 1.0);
    let alpha = 0.6;
    let loss = |o: &[f32]| {
        let o = DMatrix::from_column_slice(2 * m, n, o);
        let (mut a, mut lp) = (Vec::new(), Vec::new());
        squash(&o, &eps, m, &mut a, &mut lp);
        let q: Vec<f64> = (0..n)
            .map(|b| (0..m).map(|j| f64::from(c[b * m + j] * a[b * m + j])).sum())
            .collect();
        (0..n).map(|b| f64::from(alpha * lp[b]) - q[b]).sum::<f64>() / n as f64
    };
    let mut d = DMatrix::zeros(0, 0);
    actor_output_grad(&out, &eps, &c, alpha, m, &mut d);
    check_fd(out.as_slice(), d.as_slice(), 1e-3, 1e-2, loss);
    assert_eq!(d[(m, 1)], 0.0);
    assert_eq!(d[(m + 1, 2)], 0.0);
}

#[test]
fn temperature_gradient_matches_finite_differences() {
    let logp = [0.3f32, -1.2, 2.5, 0.1];
    let h = -1.0f32;
    let loss = |la: f64| -> f64 {
        -logp.iter().map(|&l| la * f64::from(l + h)).sum::<f64>() / logp.len() as f64
    };
    let fd = (loss(0.1 + 1e-3) - loss(0.1 - 1e-3)) / 2e-3;
    let g = temperature_grad(&logp, h);
    assert!((fd - f64::from(g)).abs() < 1e-5, "{fd} vs {g}");
    // mean log π = 0.425: entropy −0.425, above the target −1 ... gradient −(0.425 − 1) = 0.575
    assert!((g - 0.575).abs() < 1e-6, "{g}");
}

#[test]
fn tanh_gaussian_log_prob_matches_a_hand_computed_value() {
    // dimension 1: μ 0.3, log σ −0.5, ε 0.7: u = 0.3 + e^{−0.5}·0.7 = 0.72457146, a = tanh u = 0.61973299,
    //   log π₁ = −0.245 + 0.5 − 0.91893853 − ln(1 − a² + 1e-6) = −0.17931986;
    // dimension 2: μ −1.2, raw log σ 3 → clamped to 2, ε −0.4: u = −1.2 − 0.4·e² = −4.15562244,
    //   a = −0.99950864, log π₂ = −0.08 − 2 − 0.91893853 − ln(1 − a² + 1e-6) = 3.92548607.
    let out = DMatrix::from_vec(4, 1, vec![0.3, -1.2, -0.5, 3.0]);
    let eps = [0.7, -0.4];
    let (mut a, mut lp) = (Vec::new(), Vec::new());
    squash(&out, &eps, 2, &mut a, &mut lp);
    assert!((a[0] - 0.619_733).abs() < 1e-6, "{a:?}");
    assert!((a[1] + 0.999_508_6).abs() < 1e-6, "{a:?}");
    assert!((lp[0] - (-0.179_319_86 + 3.925_486)).abs() < 2e-3, "{lp:?}");
    // one dimension alone, away from saturation: tight
    let out1 = DMatrix::from_vec(2, 1, vec![0.3, -0.5]);
    squash(&out1, &eps[..1], 1, &mut a, &mut lp);
    assert!((lp[0] + 0.179_319_86).abs() < 1e-5, "{lp:?}");
}

#[test]
fn td_target_by_hand() {
    // y = r + (1 − d)·γ·(min(q0, q1) − α·log π')
    let rew = [1.0f32, -2.0, 0.5];
    let done = [0.0f32, 1.0, 0.0];
    let q0 = [3.0f32, 7.0, -1.0];
    let q1 = [2.0f32, 9.0, 4.0];
    let logp = [0.5f32, 0.2, -1.0];
    let (alpha, gamma) = (0.2f32, 0.9f32);
    let mut y = Vec::new();
    let (q0, q1) = (
        DMatrix::from_row_slice(1, 3, &q0),
        DMatrix::from_row_slice(1, 3, &q1),
    );
    td_targets(&rew, &done, [&q0, &q1], &logp, alpha, gamma, &mut y);
    // 1 + 0.9·(2 − 0.1) = 2.71; terminal: −2; 0.5 + 0.9·(−1 + 0.2) = −0.22
    let want = [2.71f32, -2.0, -0.22];
    for (a, b) in y.iter().zip(want) {
        assert!((a - b).abs() < 1e-6, "{y:?}");
    }
}

#[test]
fn polyak_update_is_exact() {
    let mut t = [1.0f32, -2.0, 0.0, 8.0];
    let s = [3.0f32, 2.0, 4.0, 8.0];
    polyak(&mut t, &s, 0.25);
    assert_eq!(t, [1.5, -1.0, 1.0, 8.0]);
    polyak(&mut t, &s, 1.0);
    assert_eq!(t, s);
}

fn toy_env(task: Task) -> EnvSpec {
    let ds = task.obs_dim();
    EnvSpec {
        task,
        obs_mean: (0..ds).map(|k| 0.1 * k as f32).collect(),
        obs_std: (0..ds).map(|k| 0.5 + 0.25 * k as f32).collect(),
        low: vec![-2.0; task.action_dim()],
        high: vec![0.5; task.action_dim()],
    }
}

#[test]
fn the_deployed_network_computes_act() {
    for mode in [SacMode::GreedyMean, SacMode::Optimistic { beta: 1.0 }] {
        let cfg = SacConfig {
            mode,
            ..SacConfig::default()
        };
        let mut sac = Sac::new(toy_env(Task::car_parking()), cfg, 4).unwrap();
        // biases non-zero, so that a wrong row selection shows
        for v in sac.actor.iter_mut() {
            *v += 0.05;
        }
        let policy = sac.policy();
        let (shape, params) = policy.deploy_network();
        assert_eq!((shape.input_dim, shape.output_dim), (6, 2));
        assert_eq!(params.len(), shape.n_params());
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..20 {
            let obs = uniform(&mut rng, 6, 2.0);
            let x = DMatrix::from_vec(6, 1, policy.normalize(&obs));
            let mut tape = Tape::default();
            net::forward(&shape, &params, &x, &mut tape);
            let u: Vec<f32> = tape
                .output()
                .iter()
                .map(|&v| pacoh_core::model::math::tanh(v))
                .collect();
            let deployed = policy.to_bounds(&u);
            let act = policy.act(&obs);
            assert_eq!(deployed.len(), 2);
            for (a, b) in deployed.iter().zip(&act) {
                assert!((a - b).abs() <= 1e-6, "{deployed:?} vs {act:?}");
                assert!((-2.0..=0.5).contains(a));
            }
        }
    }
}

#[test]
fn optimistic_with_zero_std_is_greedy_mean() {
    let (k, ds, da) = (4, 3, 1);
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let mean = uniform(&mut rng, k * ds, 3.0);
    let m = da + ds;
    let act = uniform(&mut rng, k * m, 1.0);
    let greedy_act: Vec<f32> = act.chunks_exact(m).map(|c| c[0]).collect();
    let mut s = SplitMix64::new(1);
    let (mut opt, mut greedy) = (Vec::new(), Vec::new());
    let zero = vec![0.0; k * ds];
    let opt_mode = SacMode::Optimistic { beta: 2.0 };
    form_next_states(opt_mode, &mean, &zero, &act, k, ds, da, &mut s, &mut opt);
    form_next_states(
        SacMode::GreedyMean,
        &mean,
        &zero,
        &greedy_act,
        k,
        ds,
        da,
        &mut s,
        &mut greedy,
    );
    assert_eq!(opt, greedy);
    assert_eq!(greedy, mean);
    // with σ > 0 the optimistic state moves by β·η·σ
    let sd = vec![0.5; k * ds];
    form_next_states(opt_mode, &mean, &sd, &act, k, ds, da, &mut s, &mut opt);
    for c in 0..k {
        for r in 0..ds {
            let want = mean[c * ds + r] + 2.0 * act[c * m + da + r] * 0.5;
            assert!((opt[c * ds + r] - want).abs() < 1e-6);
        }
    }
}

/// A tiny fast config for the tests below.
fn small_cfg() -> SacConfig {
    SacConfig {
        actor_hidden: vec![16, 16],
        critic_hidden: vec![16, 16],
        batch_size: 32,
        rollouts: 4,
        rollout_len: 8,
        rollout_every: 8,
        buffer_capacity: 500,
        learning_starts: 64,
        ..SacConfig::default()
    }
}

#[test]
fn renormalization_keeps_what_the_networks_compute() {
    let env = toy_env(Task::pendulum(false));
    let mut sac = Sac::new(env, small_cfg(), 8).unwrap();
    let obs = [0.3f32, -0.8, 2.0];
    let q = |sac: &Sac| {
        let mut t = Tape::default();
        let x: Vec<f32> = sac
            .policy()
            .normalize(&obs)
            .into_iter()
            .chain([0.2])
            .collect();
        net::forward(
            &sac.critic_shape,
            &sac.critics[1],
            &DMatrix::from_vec(4, 1, x),
            &mut t,
        );
        t.output()[0]
    };
    let before = sac.policy().act(&obs);
    let q_before = q(&sac);
    sac.set_obs_normalization(vec![1.0, -0.5, 0.3], vec![2.0, 0.7, 6.0])
        .unwrap();
    let after = sac.policy().act(&obs);
    let q_after = q(&sac);
    assert!((before[0] - after[0]).abs() < 1e-5, "{before:?} {after:?}");
    assert!((q_before - q_after).abs() < 1e-5, "{q_before} {q_after}");
    assert!(
        sac.set_obs_normalization(vec![0.0; 3], vec![1.0, 0.0, 1.0])
            .is_err()
    );
}

#[test]
fn config_is_a_toml_section_and_is_checked() {
    let cfg = SacConfig {
        mode: SacMode::Optimistic { beta: 1.5 },
        ..SacConfig::default()
    };
    let text = toml::to_string(&cfg).unwrap();
    let back: SacConfig = toml::from_str(&text).unwrap();
    assert_eq!(back, cfg);
    let partial: SacConfig =
        toml::from_str("lr = 1e-3\nmode = \"greedy-mean\"\nactivation = \"tanh\"").unwrap();
    assert_eq!(partial.mode, SacMode::GreedyMean);
    assert_eq!(partial.batch_size, 256);
    assert!(toml::from_str::<SacConfig>("learning_rate = 1e-3").is_err());
    cfg.check().unwrap();
    for bad in [
        SacConfig {
            gamma: 1.0,
            ..SacConfig::default()
        },
        SacConfig {
            actor_hidden: vec![],
            ..SacConfig::default()
        },
        SacConfig {
            buffer_capacity: 10,
            ..SacConfig::default()
        },
        SacConfig {
            mode: SacMode::Optimistic { beta: f32::NAN },
            ..SacConfig::default()
        },
    ] {
        assert!(bad.check().is_err(), "{bad:?}");
    }
    let mut env = toy_env(Task::car_parking());
    env.low[1] = 1.0;
    assert!(Sac::new(env, SacConfig::default(), 0).is_err());
}

/// A pendulum-shaped toy model (observation `[cos θ, sin θ, ω]`): the torque changes ω only.
struct Torque;

impl pacoh_core::control::planning::DynamicsModel for Torque {
    fn predict(&mut self, obs: &[f32], action: &[f32], mean: &mut [f32], std: &mut [f32]) {
        mean.copy_from_slice(obs);
        mean[2] += 0.1 * action[0];
        std.fill(0.0);
    }
}

#[test]
fn training_is_deterministic_for_a_seed_and_warm_starts() {
    let model = crate::dynamics::PerPoint::new(Torque, 3, 1);
    let starts: Vec<Vec<f32>> = (0..4)
        .map(|i| vec![-1.0, 0.1 * i as f32, 0.5 - 0.2 * i as f32])
        .collect();
    let task = Task::Pendulum {
        sparse: false,
        action_cost: 0.001,
    };
    let env = EnvSpec::unit_actions(task, vec![0.0; 3], vec![1.0, 1.0, 4.0]);
    let run = |seed| {
        let mut sac = Sac::new(env.clone(), small_cfg(), seed).unwrap();
        let mut last = SacStats::default();
        sac.train_steps(&model, &starts, 30, |s| last = *s).unwrap();
        assert_eq!(last.step, 30);
        assert!(last.buffer_len >= 64 && last.critic_loss.is_finite());
        // warm start: the same agent continues
        sac.train_steps(&model, &starts, 10, |s| last = *s).unwrap();
        assert_eq!((sac.steps(), last.step), (40, 40));
        sac.policy()
    };
    let (a, b, c) = (run(3), run(3), run(4));
    assert_eq!(a, b);
    assert_ne!(a.params, c.params);
    a.check().unwrap();
    // the policy survives a file round trip
    let json = serde_json::to_string(&a).unwrap();
    let back: Policy = serde_json::from_str(&json).unwrap();
    assert_eq!(back, a);
}

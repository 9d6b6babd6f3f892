//! The learning loop end to end at a small scale: SGP-I (one sparse GP on one task, ML-GP's latent-free
//! baseline: sparse PILCO-style MPC) from one random trial, refitted after every trial, until the paper's
//! success criterion holds. Run by hand:
//! `cargo test --release -p pacoh-experiment --test mlgp_learning -- --ignored --nocapture`.

use nalgebra::{DMatrix, DVector};
use pacoh_experiment::mlgp::protocol::{ModelUpdate, ProtocolConfig};
use pacoh_experiment::mlgp::{GpPlant, run_trial, standardise, transitions};
use pacoh_learn::gp::mpc::{MomentMpc, MpcConfig};
use pacoh_learn::gp::propagate::GpDynamics;
use pacoh_learn::gp::train::{Batching, GpConfig, GpTask, Moving, fit, init_model};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn learn(
    plant: &str,
    task: &str,
    inducing: usize,
    steps: usize,
    max_trials: usize,
) -> Option<usize> {
    let mut gp = GpPlant::new(plant, task).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let ad = gp.plant.action_dim();
    let mut trials = vec![run_trial(&mut gp, 1, |_| {
        (0..ad).map(|_| rng.random_range(-1.0..1.0)).collect()
    })];
    let n = gp.plant.state_dim();
    for k in 1..=max_trials {
        let t0 = std::time::Instant::now();
        let data = transitions(&gp.map, &trials);
        let (scaling, scaled) = standardise(&[data], 0);
        let tasks = vec![GpTask {
            label: task.into(),
            episodes: scaled.into_iter().next().unwrap(),
        }];
        let cfg = GpConfig {
            inducing,
            latent_dim: 0,
            steps,
            ..GpConfig::default()
        };
        let mut model = init_model(&tasks, &cfg, &mut rng).unwrap();
        let trace = fit(
            &mut model,
            &tasks,
            &cfg,
            Moving::All,
            steps,
            &mut rng,
            |_, _| {},
        )
        .unwrap();
        let fit_s = t0.elapsed().as_secs_f64();
        let dynamics = GpDynamics::new(gp.map.clone(), ad, scaling, &model.outputs, None).unwrap();
        let mut mpc = MomentMpc::new(MpcConfig::mlgp(), ad, 100 + k as u64).unwrap();
        let cost = gp.cost.clone();
        let zero = DMatrix::zeros(n, n);
        let trial = run_trial(&mut gp, 100 + k as u64, |s| {
            mpc.act(&dynamics, &cost, &DVector::from_column_slice(s), &zero)
                .0
        });
        let last = gp.tip_distance(trial.states.last().unwrap());
        let solved = gp.solved(trial.after_steps());
        eprintln!(
            "{plant} {task} trial {k}: ELBO {:.1} → {:.1}, fit {fit_s:.1} s, episode {:.1} s, final tip {last:.3} m, solved {solved}",
            trace[0],
            trace[trace.len() - 1],
            t0.elapsed().as_secs_f64() - fit_s
        );
        if solved {
            return Some(k);
        }
        trials.push(trial);
    }
    None
}

#[test]
#[ignore = "minutes in release; the learning loop end to end"]
fn sgp_i_learns_the_cart_pole_swing_up() {
    let k = learn("cartpole-mlgp", "m0.7-l0.5", 50, 1500, 8);
    assert!(k.is_some(), "not solved in 8 trials");
}

/// The protocol at a toy scale (seconds per job in the test profile).
fn toy() -> ProtocolConfig {
    use pacoh_core::control::icem::IcemConfig;
    ProtocolConfig {
        gp: GpConfig {
            inducing: 8,
            latent_dim: 1,
            steps: 30,
            infer_steps: 5,
            ..GpConfig::default()
        },
        mpc: MpcConfig {
            icem: IcemConfig {
                horizon: 3,
                population: 8,
                elites: 2,
                iterations: 1,
                ..IcemConfig::default()
            },
            polish_steps: 1,
            ..MpcConfig::mlgp()
        },
        max_trials: 2,
        sgp_i_all_pairs: true,
        sgp_i_from_scratch: false,
        model_update: ModelUpdate::Refit,
    }
}

/// SGP-I from scratch on a test task, as the paper trains it: a random first trial (learnt from), then
/// every training task's model attempting the task (its single shots, not learnt from), then MPC on the
/// task's own model; meta-training runs as without the option, to the bit.
#[test]
fn sgp_i_from_scratch_starts_a_test_task_at_random_and_scores_every_training_model() {
    use pacoh_experiment::mlgp::protocol::{self, GpModelKind, TrialKind};
    let train = ["m0.5-l0.4".to_string(), "m0.7-l0.5".to_string()];
    let test = ["m0.6-l0.6".to_string(), "m0.8-l0.8".to_string()];
    let plain = toy();
    let scratch = ProtocolConfig {
        sgp_i_from_scratch: true,
        ..toy()
    };
    let run = |kind, cfg: &ProtocolConfig| {
        protocol::run("double-pendulum", &train, &test, kind, cfg, 5, |_| {}).unwrap()
    };
    let (a, b) = (
        run(GpModelKind::SgpI, &plain),
        run(GpModelKind::SgpI, &scratch),
    );
    // meta-training does not change (a guard: the option is read in SGP-I's test phase alone)
    let strip = |o: &protocol::TaskOutcome| {
        o.trials
            .iter()
            .map(|t| (t.kind, t.final_tip.to_bits(), t.success))
            .collect::<Vec<_>>()
    };
    for p in 0..train.len() {
        assert_eq!(strip(&a[p]), strip(&b[p]), "training task {p}");
    }
    for o in &b[train.len()..] {
        let kinds: Vec<TrialKind> = o.trials.iter().map(|t| t.kind).collect();
        assert_eq!(
            kinds[..3],
            [TrialKind::Random, TrialKind::Attempt, TrialKind::Attempt],
            "{}",
            o.task
        );
        assert!(kinds[3..].iter().all(|&k| k == TrialKind::Mpc), "{kinds:?}");
        let with: Vec<Option<&str>> = o.trials[..3]
            .iter()
            .map(|t| t.planned_with.as_deref())
            .collect();
        assert_eq!(with, [None, Some("m0.5-l0.4"), Some("m0.7-l0.5")]);
        let shots: Vec<bool> = o.trials[1..3].iter().map(|t| t.success).collect();
        assert_eq!(o.single_shots(), shots, "{}: the attempts alone", o.task);
        assert_eq!(o.single_shot, o.solved_at == Some(1));
    }
    // without the option the first test trial is a single shot on a training model
    assert_eq!(a[train.len()].trials[0].kind, TrialKind::SingleShot);
}

/// The protocol's bookkeeping for every model at a toy scale (seconds): one outcome per task in order,
/// at most `max_trials` trials each, a tip distance per trial, `solved_at` the first solving trial, the
/// single shot true exactly when the first test trial solved it.
#[test]
fn the_protocol_keeps_its_books_for_every_model() {
    use pacoh_experiment::mlgp::protocol::{self, GpModelKind, TrialKind};
    let cfg = toy();
    let train = ["m0.5-l0.4".to_string(), "m0.7-l0.5".to_string()];
    let test = ["m0.6-l0.6".to_string()];
    for kind in [GpModelKind::MlGp, GpModelKind::SgpMl, GpModelKind::SgpI] {
        let mut lines = 0;
        let out = protocol::run("double-pendulum", &train, &test, kind, &cfg, 3, |_| {
            lines += 1
        })
        .unwrap();
        let names: Vec<&str> = out.iter().map(|o| o.task.as_str()).collect();
        assert_eq!(names, ["m0.5-l0.4", "m0.7-l0.5", "m0.6-l0.6"], "{kind:?}");
        let mut trials = 0;
        for o in &out {
            let attempts = o
                .trials
                .iter()
                .filter(|t| t.kind == TrialKind::Attempt)
                .count();
            let n = o.trials.len() - attempts;
            assert!((1..=2).contains(&n), "{kind:?} {}: {n} trials", o.task);
            // the kinds in order: random or single shot, its attempts, then MPC
            let first = if o.test {
                TrialKind::SingleShot
            } else {
                TrialKind::Random
            };
            assert_eq!(o.trials[0].kind, first, "{kind:?} {}", o.task);
            let extra = if o.test && kind == GpModelKind::SgpI {
                train.len() - 1
            } else {
                0
            };
            assert_eq!(attempts, extra, "{kind:?} {}", o.task);
            assert!(
                o.trials[1 + extra..]
                    .iter()
                    .all(|t| t.kind == TrialKind::Mpc),
                "{kind:?} {}",
                o.task
            );
            // SGP-I names the training task whose model planned its single shot and attempts
            let with: Vec<Option<&str>> = o.trials[..1 + extra]
                .iter()
                .map(|t| t.planned_with.as_deref())
                .collect();
            if o.test && kind == GpModelKind::SgpI {
                assert_eq!(with, [Some("m0.5-l0.4"), Some("m0.7-l0.5")], "{kind:?}");
            } else {
                assert!(with.iter().all(Option::is_none), "{kind:?} {}", o.task);
            }
            assert_eq!(o.single_shots().len(), if o.test { 1 + extra } else { 0 });
            assert_eq!(
                o.single_shots().first().copied(),
                o.test.then_some(o.single_shot)
            );
            // a task stops at its first success
            if let Some(k) = o.solved_at {
                assert_eq!(k, n, "{kind:?} {}", o.task);
            } else {
                assert_eq!(n, 2, "{kind:?} {}: unsolved but stopped early", o.task);
            }
            assert_eq!(o.single_shot, o.test && o.solved_at == Some(1), "{kind:?}");
            assert!(
                o.trials
                    .iter()
                    .all(|t| t.final_tip.is_finite() && t.final_tip >= 0.0 && t.seconds >= 0.0)
            );
            trials += o.trials.len();
        }
        assert_eq!(
            lines, trials,
            "{kind:?}: one log line per trial and attempt"
        );
    }
}

/// A job stopped at any of its checkpoints and resumed from it (through its postcard bytes) ends with
/// the uninterrupted run's trials to the bit (their wall times aside) and logs the rest of its lines,
/// whether its updates refit or go on from the last model (whose checkpoints then carry it); a
/// checkpoint of another job (another seed) is refused.
#[test]
fn a_job_resumed_from_any_checkpoint_ends_as_if_it_had_not_stopped() {
    use pacoh_experiment::mlgp::protocol::{self, Checkpoint, GpModelKind, Job, TaskOutcome};
    let refit = ProtocolConfig {
        max_trials: 3,
        ..toy()
    };
    let mut going_on = refit.clone();
    going_on.model_update = ModelUpdate::Continue;
    going_on.gp.batching = Batching::Epochs;
    going_on.gp.batch_episodes = 2;
    going_on.gp.steps = 10;
    let scratch = ProtocolConfig {
        sgp_i_from_scratch: true,
        ..going_on.clone()
    };
    let train = ["m0.5-l0.4".to_string(), "m0.7-l0.5".to_string()];
    let test = ["m0.6-l0.6".to_string()];
    // the outcomes without wall times
    let strip = |out: Vec<TaskOutcome>| {
        out.into_iter()
            .map(|mut o| {
                o.trials.iter_mut().for_each(|t| t.seconds = 0.0);
                o
            })
            .collect::<Vec<_>>()
    };
    // the checkpoints' sizes in refit mode, by model
    let mut refit_sizes = std::collections::BTreeMap::new();
    for (kind, cfg) in [
        (GpModelKind::MlGp, &refit),
        (GpModelKind::SgpI, &refit),
        (GpModelKind::MlGp, &going_on),
        (GpModelKind::SgpI, &going_on),
        (GpModelKind::SgpI, &scratch),
    ] {
        let job = Job {
            plant: "double-pendulum",
            train: &train,
            test: &test,
            kind,
            seed: 5,
        };
        let mut saved: Vec<(Vec<u8>, usize)> = Vec::new();
        let mut lines = Vec::new();
        let whole = protocol::resume(
            &job,
            cfg,
            None,
            |c| {
                saved.push((postcard::to_stdvec(&c).unwrap(), c.trials()));
                Ok(())
            },
            |l| lines.push(l.to_string()),
        )
        .unwrap();
        let whole = strip(whole);
        // checkpoints before the training passes, the test task's first trial (a single shot, or
        // from scratch a random one) and the test passes
        let shots = lines.iter().position(|l| l.starts_with(&test[0])).unwrap();
        let at: Vec<usize> = saved.iter().map(|(_, n)| *n).collect();
        assert!(at.first() == Some(&train.len()), "{kind:?}: {at:?}");
        assert!(
            at.contains(&shots),
            "{kind:?}: none before the single shots: {at:?}"
        );
        assert!(
            at.iter().any(|&n| n > shots),
            "{kind:?}: none in the test phase: {at:?}"
        );
        for (k, (bytes, done)) in saved.iter().enumerate() {
            let from: Checkpoint = postcard::from_bytes(bytes).unwrap();
            let mut rest = Vec::new();
            let out = protocol::resume(
                &job,
                cfg,
                Some(from),
                |_| Ok(()),
                |l| rest.push(l.to_string()),
            )
            .unwrap();
            assert_eq!(strip(out), whole, "{kind:?}, from checkpoint {k}");
            assert_eq!(rest, lines[*done..], "{kind:?}, from checkpoint {k}");
        }
        let from: Checkpoint = postcard::from_bytes(&saved[0].0).unwrap();
        let other = Job { seed: 6, ..job };
        let e = protocol::resume(&other, cfg, Some(from), |_| Ok(()), |_| {}).unwrap_err();
        assert!(format!("{e:#}").contains("another job"), "{e:#}");
        // going on, every checkpoint after the first update carries the model(s) it goes on from
        let sizes: Vec<usize> = saved.iter().map(|(b, _)| b.len()).collect();
        match refit_sizes.get(&kind) {
            None => {
                refit_sizes.insert(kind, sizes);
            }
            Some(r) => {
                assert_eq!(sizes[0], r[0], "{kind:?}: no model before the first update");
                let last = sizes.len().min(r.len()) - 1;
                assert!(
                    sizes[last] > r[last] + 1000,
                    "{kind:?}: {sizes:?} against refit's {r:?}"
                );
            }
        }
    }
}

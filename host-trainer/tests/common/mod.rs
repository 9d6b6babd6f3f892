//! Helpers shared by the tests that run the `pacoh` binary.
#![allow(dead_code)]

use std::path::Path;
use std::process::{Command, Output};

pub mod cluster;

/// Runs `pacoh` with `args`.
pub fn pacoh(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pacoh"))
        .args(args)
        .output()
        .unwrap()
}

/// A path as `&str`.
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Asserts success and returns stdout.
pub fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout.clone()).unwrap()
}

/// Asserts failure with exactly one `error: …` line on stderr and returns it.
pub fn one_error_line(o: &Output) -> String {
    assert!(!o.status.success(), "should have failed: {o:?}");
    let err = String::from_utf8(o.stderr.clone()).unwrap();
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.starts_with("error: "), "{err}");
    err
}

/// The options of a toy `pacoh experiment` (1 seed, 2 meta-training tasks × 1 episode, 1 test task × 2
/// episodes, 20 SVGD steps, a 4-step planner of population 20), before `--out`.
pub const TOY_EXPERIMENT: &[&str] = &[
    "--seeds",
    "1",
    "--train-tasks",
    "2",
    "--meta-episodes",
    "1",
    "--test-tasks",
    "1",
    "--episodes",
    "2",
    "--meta-iterations",
    "20",
    "--adapt-iterations",
    "20",
    "--horizon",
    "4",
    "--population",
    "20",
    "--iterations",
    "2",
];

/// A tiny learner configuration for the sinusoid tasks (8×8 networks, 2 priors, 40 steps).
pub const TINY_SINUSOID: &str = "
[model]
hidden = [8, 8]
[meta_train]
priors = 2
samples_per_prior = 3
iterations = 40
[adapt]
iterations = 40
particles_per_prior = 2
particles = 4
";

/// A small car configuration the firmware runs (2×32 model, 9 particles, 2×32 actor), short SAC runs.
pub const SMALL_CAR: &str = "
[model]
hidden = [32, 32]
[adapt]
iterations = 60
particles_per_prior = 3
particles = 9
[sac]
actor_hidden = [32, 32]
critic_hidden = [32, 32]
batch_size = 32
learning_starts = 64
rollouts = 8
rollout_len = 8
";

/// A car log of one episode of `steps` zero actions (task `default`) in the folder `dir`; the log's path.
pub fn zero_car_log(dir: &Path, steps: u32) -> std::path::PathBuf {
    let plan = firmware_sim::collect::CollectPlan {
        plant: "car".into(),
        tasks: vec!["default".into()],
        episodes: 1,
        policy: pacoh_core::link::protocol::PolicyKind::Zero,
        seed: 1,
        max_steps: Some(steps),
        transitions: None,
    };
    firmware_sim::collect::collect(&plan, dir).unwrap();
    dir.join("default.pcohlog")
}

/// Writes the sinusoid tasks of `pacoh gen-data` (seed 0; `train` meta-training tasks, `test` meta-test
/// tasks with 10 query points each) into `dir`.
pub fn sinusoid_data(dir: &Path, train: &str, test: &str) {
    ok(&pacoh(&[
        "gen-data",
        "sinusoid",
        "--out",
        s(dir),
        "--train-tasks",
        train,
        "--test-tasks",
        test,
        "--query-points",
        "10",
    ]));
}

/// The columns of an episodes CSV that the computation determines (all but the three wall times, which
/// differ between any two runs): what a sweep's merge and a single experiment must agree on byte for byte.
pub fn computed_columns(csv: &str) -> String {
    csv.lines()
        .map(|l| l.split(',').take(7).collect::<Vec<_>>().join(","))
        .collect::<Vec<_>>()
        .join("\n")
}

/// A `pacoh gp-benchmark` configuration at toy scale: two models × two initialisations of the double
/// pendulum, two trials per task (each job a few seconds).
pub const GP_BENCHMARK_TOY: &str = r#"
[benchmark]
env = "double-pendulum"
models = ["ml-gp", "sgp-i"]
inits = 2
max_trials = 2

[gp]
inducing = 8
steps = 30
infer_steps = 5

[mpc]
polish_steps = 1

[mpc.icem]
horizon = 3
population = 8
elites = 2
iterations = 1
"#;

/// A file's text, or a panic naming it.
pub fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// A `pacoh gp-benchmark` CSV's lines without its comment lines and its last column (the wall times,
/// which differ from run to run).
pub fn without_times(csv: &str) -> Vec<String> {
    csv.lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| l.rsplit_once(',').map_or(l, |(a, _)| a).to_string())
        .collect()
}

/// Asserts that two folders of [`GP_BENCHMARK_TOY`] hold the same results: every job's trials, the table
/// (but its wall-time column) and the curves.
pub fn assert_same_toy_benchmark(a: &Path, b: &Path, what: &str) {
    for job in [
        "ml-gp-init01",
        "ml-gp-init02",
        "sgp-i-init01",
        "sgp-i-init02",
    ] {
        let f = format!("jobs/{job}.csv");
        assert_eq!(
            without_times(&read(&a.join(&f))),
            without_times(&read(&b.join(&f))),
            "{what}: {f}"
        );
    }
    assert_eq!(
        without_times(&read(&a.join("table.csv"))),
        without_times(&read(&b.join("table.csv"))),
        "{what}: table.csv"
    );
    assert_eq!(
        read(&a.join("curve.csv")),
        read(&b.join("curve.csv")),
        "{what}: curve.csv"
    );
}

//! The numbers the product computes, pinned: small `pacoh experiment` runs of every environment, agent and
//! place an episode runs (host planner, `--planner device`, `--via-firmware`, the SAC agents), and the
//! `meta-train` / `adapt` / `train-policy` / `build-image` outputs on fixed seeds, compared with the fixture
//! recorded before the workspace was reshaped (`tests/fixtures/numbers/`; the GrBAL cases when GrBAL came).
//!
//! Episodes are compared on `agent,env,seed,task,episode,return,steps` (the wall times vary); the files of
//! the learning commands by their CRC-64 and length. Set `PACOH_BLESS=1` to rewrite the fixture (only when a
//! change of numbers is intended: say why in the commit and regenerate the affected `results/`).

use std::path::{Path, PathBuf};

use clap::Parser;
use pacoh_host::cli::{Cli, run};

mod common;

fn fixture_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/numbers")
}

fn blessing() -> bool {
    std::env::var_os("PACOH_BLESS").is_some_and(|v| v == "1")
}

/// Compares `got` with the fixture file `name` (or writes it when blessing).
fn check(name: &str, got: &str) {
    let path = fixture_dir().join(name);
    if blessing() {
        std::fs::create_dir_all(fixture_dir()).unwrap();
        std::fs::write(&path, got).unwrap();
        return;
    }
    let want = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (PACOH_BLESS=1 records it)", path.display()));
    assert_eq!(got, want, "{name} differs from the fixture");
}

fn pacoh<S: AsRef<str>>(args: &[S]) {
    let all = std::iter::once("pacoh").chain(args.iter().map(AsRef::as_ref));
    run(Cli::try_parse_from(all).unwrap()).unwrap();
}

/// The columns of `episodes.csv` that the code computes (not the wall times).
fn numbers(episodes: &Path) -> String {
    std::fs::read_to_string(episodes)
        .unwrap()
        .lines()
        .map(|l| l.split(',').take(7).collect::<Vec<_>>().join(",") + "\n")
        .collect()
}

/// Small SAC runs, and GrBAL with re-fits after its episodes (recorded when GrBAL came, 2026-12-18).
const SAC: &str = "
[grbal]
refit_iterations = 20
[sac]
actor_hidden = [32, 32]
critic_hidden = [32, 32]
batch_size = 32
gradient_steps = 40
learning_starts = 32
rollouts = 8
rollout_len = 8
rollout_every = 8
";

fn experiment(case: &str, env: &str, agents: &str, extra: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("sac.toml");
    std::fs::write(&cfg, SAC).unwrap();
    let out = dir.path().join("out");
    let mut args = vec!["experiment", "--config", cfg.to_str().unwrap()];
    args.extend(["--env", env, "--agents", agents]);
    args.extend_from_slice(common::TOY_EXPERIMENT);
    args.extend(["--out", out.to_str().unwrap()]);
    args.extend_from_slice(extra);
    pacoh(&args);
    check(
        &format!("experiment-{case}.csv"),
        &numbers(&out.join("episodes.csv")),
    );
}

const ALL: &str = "pacoh-rl,pacoh-rl-greedy,hucrl,pets-ds,pacoh-rl-sac,pets-sac,oracle";
const PLANNING: &str = "pacoh-rl,pacoh-rl-greedy,hucrl,pets-ds,oracle";

#[test]
fn car_host_planner_every_agent() {
    experiment("car-host", "car", ALL, &[]);
}

#[test]
fn car_planner_device() {
    experiment(
        "car-device",
        "car",
        "pacoh-rl,pacoh-rl-greedy,hucrl,pacoh-rl-sac,oracle",
        &["--planner", "device"],
    );
}

#[test]
fn car_via_firmware() {
    experiment(
        "car-firmware",
        "car",
        "pacoh-rl,hucrl,pets-sac,oracle",
        &["--via-firmware"],
    );
}

#[test]
fn grbal_on_the_host_and_on_the_cars_planner() {
    experiment(
        "grbal-pendulum",
        "pendulum",
        "grbal",
        &["--grbal-iterations", "50"],
    );
    experiment(
        "grbal-car-device",
        "car",
        "grbal",
        &["--grbal-iterations", "50", "--planner", "device"],
    );
}

#[test]
fn pendulum_every_agent() {
    experiment("pendulum", "pendulum", ALL, &[]);
}

#[test]
fn sparse_pendulum() {
    experiment("sparse-pendulum", "sparse-pendulum", PLANNING, &[]);
}

#[test]
fn cartpole() {
    experiment("cartpole", "cartpole", PLANNING, &[]);
}

#[test]
fn sparse_cartpole() {
    experiment("sparse-cartpole", "sparse-cartpole", PLANNING, &[]);
}

/// CRC-64 and length of each file, one line each.
fn digests(files: &[(&str, &Path)]) -> String {
    let crc = crc::Crc::<u64>::new(&crc::CRC_64_ECMA_182);
    files
        .iter()
        .map(|(name, p)| {
            let bytes = std::fs::read(p).unwrap();
            format!("{name} {:016x} {}\n", crc.checksum(&bytes), bytes.len())
        })
        .collect()
}

#[test]
fn learning_commands_on_fixed_seeds() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let (data, tiny, car_cfg) = (d.join("data"), d.join("tiny.toml"), d.join("car.toml"));
    std::fs::write(&tiny, common::TINY_SINUSOID).unwrap();
    std::fs::write(&car_cfg, common::SMALL_CAR).unwrap();
    pacoh(&[
        "gen-data",
        "sinusoid",
        "--out",
        &s(&data),
        "--seed",
        "3",
        "--train-tasks",
        "6",
        "--test-tasks",
        "3",
        "--query-points",
        "20",
    ]);
    let (priors, post, fixed) = (
        d.join("priors.pacoh"),
        d.join("post.pacoh"),
        d.join("fixed.pacoh"),
    );
    let sine = |cmd: &str, out: &Path| {
        vec![
            cmd.to_string(),
            "--config".into(),
            s(&tiny),
            "--seed".into(),
            "5".into(),
            "--data".into(),
            s(&data.join("meta_test_context.csv")),
            "--task".into(),
            "0".into(),
            "--out".into(),
            s(out),
        ]
    };
    pacoh(&[
        "meta-train",
        "--data",
        &s(&data.join("meta_train.csv")),
        "--out",
        &s(&priors),
        "--config",
        &s(&tiny),
        "--seed",
        "5",
    ]);
    let mut adapt = sine("adapt", &post);
    adapt.extend(["--priors".to_string(), s(&priors)]);
    pacoh(&adapt);
    pacoh(&sine("adapt", &fixed));

    let logs = d.join("car-logs");
    let plan = firmware_sim::collect::CollectPlan {
        plant: "car".into(),
        tasks: vec!["slick-slick-200g-fast".into()],
        episodes: 2,
        policy: pacoh_core::link::protocol::PolicyKind::Random {
            beta: 2.0,
            scale: 0.5,
        },
        seed: 1,
        max_steps: Some(60),
        transitions: None,
    };
    firmware_sim::collect::collect(&plan, &logs).unwrap();
    let (car_post, policy, image) = (
        d.join("car-post.pacoh"),
        d.join("policy.pacoh"),
        d.join("car.img"),
    );
    pacoh(&[
        "adapt",
        "--data",
        &s(&logs),
        "--out",
        &s(&car_post),
        "--config",
        &s(&car_cfg),
        "--iterations",
        "40",
        "--seed",
        "2",
    ]);
    pacoh(&[
        "train-policy",
        "--model",
        &s(&car_post),
        "--data",
        &s(&logs),
        "--out",
        &s(&policy),
        "--steps",
        "100",
        "--config",
        &s(&car_cfg),
        "--seed",
        "2",
    ]);
    pacoh(&[
        "build-image",
        "--model",
        &s(&car_post),
        "--policy",
        &s(&policy),
        "--out",
        &s(&image),
    ]);
    check(
        "learning.txt",
        &digests(&[
            ("meta-train", &priors),
            ("adapt", &post),
            ("adapt-fixed-prior", &fixed),
            ("adapt-car", &car_post),
            ("train-policy", &policy),
            ("build-image", &image),
        ]),
    );
}

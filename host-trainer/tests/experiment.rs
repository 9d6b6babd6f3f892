//! `pacoh experiment` end to end at toy scale: every agent runs, the files are written, the rows add up, and
//! the same seed gives the same returns.

use clap::Parser;
use pacoh_host::cli::{Cli, run};

mod common;

fn experiment(out: &std::path::Path) -> String {
    let mut args = vec!["pacoh", "experiment", "--env", "pendulum"];
    args.extend(["--agents", "pacoh-rl,pacoh-rl-greedy,hucrl,pets-ds,oracle"]);
    args.extend_from_slice(common::TOY_EXPERIMENT);
    args.extend(["--out", out.to_str().unwrap()]);
    run(Cli::try_parse_from(args).unwrap()).unwrap();
    std::fs::read_to_string(out.join("episodes.csv")).unwrap()
}

#[test]
fn every_agent_runs_and_the_results_are_reproducible() {
    let dir = tempfile::tempdir().unwrap();
    let a = experiment(&dir.path().join("a"));
    let lines: Vec<&str> = a.lines().collect();
    assert_eq!(
        lines[0],
        "agent,env,seed,task,episode,return,steps,seconds,fit_seconds,policy_seconds"
    );
    assert_eq!(lines.len(), 1 + 5 * 2);
    for agent in ["pacoh-rl", "pacoh-rl-greedy", "hucrl", "pets-ds", "oracle"] {
        assert_eq!(
            lines
                .iter()
                .filter(|l| l.starts_with(&format!("{agent},")))
                .count(),
            2
        );
    }
    let summary = std::fs::read_to_string(dir.path().join("a/summary.csv")).unwrap();
    assert_eq!(summary.lines().count(), 1 + 5);
    assert!(dir.path().join("a/config.toml").exists());
    assert!(
        std::fs::read_to_string(dir.path().join("a/returns.svg"))
            .unwrap()
            .contains("<svg")
    );
    // Run again into the same folder: everything is there, nothing is redone.
    let again = experiment(&dir.path().join("a"));
    assert_eq!(again, a);
    // Other options into the same folder are refused.
    let e = run(Cli::try_parse_from([
        "pacoh",
        "experiment",
        "--env",
        "pendulum",
        "--episodes",
        "3",
        "--out",
        dir.path().join("a").to_str().unwrap(),
    ])
    .unwrap())
    .unwrap_err();
    assert!(format!("{e:#}").contains("another configuration"), "{e:#}");
    // Returns (not wall times) are the same for the same seed.
    let b = experiment(&dir.path().join("b"));
    let returns = |s: &str| -> Vec<String> {
        s.lines()
            .map(|l| l.split(',').take(7).collect::<Vec<_>>().join(","))
            .collect()
    };
    assert_eq!(returns(&a), returns(&b));
}

#[test]
fn the_integer_path_is_refused_off_the_cars_planner_and_for_tanh_networks() {
    let dir = tempfile::tempdir().unwrap();
    let fresh = dir.path().join("fresh");
    let out = fresh.to_str().unwrap();
    let tanh = dir.path().join("tanh.toml");
    std::fs::write(&tanh, "[model]\nactivation = \"tanh\"\n").unwrap();
    let tanh = tanh.to_str().unwrap();
    let wide = dir.path().join("wide.toml");
    std::fs::write(&wide, "[model]\nhidden = [64, 64]\n").unwrap();
    let wide = wide.to_str().unwrap();
    for extra in [
        &[][..],
        &["--planner", "device", "--config", tanh][..],
        &["--via-firmware", "--config", wide][..],
    ] {
        let mut args = vec![
            "pacoh",
            "experiment",
            "--env",
            "car",
            "--integer",
            "--out",
            out,
        ];
        args.extend_from_slice(extra);
        let e = run(Cli::try_parse_from(args).unwrap()).unwrap_err();
        assert!(
            format!("{e:#}").contains("experiment.integer"),
            "{extra:?}: {e:#}"
        );
        assert!(!fresh.exists(), "nothing written");
    }
}

#[test]
fn unknown_agents_and_envs_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    // An agent name is parsed once, on the command line (listing the valid ones) or from the TOML file.
    let e = Cli::try_parse_from(["pacoh", "experiment", "--agents", "magic", "--out", out])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("magic") && e.contains("pacoh-rl-greedy") && e.contains("oracle"),
        "{e}"
    );
    let cfg = dir.path().join("magic.toml");
    std::fs::write(&cfg, "[experiment]\nagents = [\"pacoh-rl\", \"magic\"]\n").unwrap();
    let e = run(Cli::try_parse_from([
        "pacoh",
        "experiment",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        out,
    ])
    .unwrap())
    .unwrap_err();
    assert!(format!("{e:#}").contains("unknown agent 'magic'"), "{e:#}");
    let e =
        run(Cli::try_parse_from(["pacoh", "experiment", "--env", "boat", "--out", out]).unwrap())
            .unwrap_err();
    assert!(format!("{e:#}").contains("unknown plant 'boat'"), "{e:#}");
    let e = run(Cli::try_parse_from([
        "pacoh",
        "experiment",
        "--train-task-names",
        "grippy-grippy-0g-slow,slick-slick-200g-fast",
        "--test-task-names",
        "slick-slick-200g-fast",
        "--out",
        out,
    ])
    .unwrap())
    .unwrap_err();
    assert!(
        format!("{e:#}").contains("both a meta-training and a test task"),
        "{e:#}"
    );
    let refused = |args: &[&str], what: &str| {
        let mut all = vec!["pacoh", "experiment", "--out", out];
        all.extend_from_slice(args);
        let e = run(Cli::try_parse_from(all).unwrap()).unwrap_err();
        assert!(format!("{e:#}").contains(what), "{e:#}");
    };
    refused(&["--action-cost=-1"], "experiment.action_cost must be");
    // Seed 0's meta-training tasks come from seed 1000: the same seed for its test tasks is refused.
    refused(
        &["--test-seed", "1000"],
        "both a meta-training and a test task",
    );
    refused(&["--test-seed", "9223372036854775808"], "below 2^63");
    refused(
        &["--action-cost", "0", "--via-firmware"],
        "needs planner = \"host\" without via_firmware",
    );
}

#[test]
fn a_learning_agent_improves_on_the_pendulum_within_a_few_episodes() {
    // PETS-DS without meta-learning on the nominal pendulum: episode 1 is colored-noise exploration
    // (≈ −2100); three model-based episodes later the return must have risen well above it. The oracle on
    // this task gets ≈ −390; this is a smoke test that the loop learns, not a benchmark.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("learn");
    let args = [
        "pacoh",
        "experiment",
        "--seeds",
        "1",
        "--env",
        "pendulum",
        "--agents",
        "pets-ds",
        "--test-task-names",
        "default",
        "--episodes",
        "4",
        "--adapt-iterations",
        "300",
        "--horizon",
        "12",
        "--population",
        "50",
        "--iterations",
        "2",
        "--out",
        out.to_str().unwrap(),
    ];
    run(Cli::try_parse_from(args).unwrap()).unwrap();
    let csv = std::fs::read_to_string(out.join("episodes.csv")).unwrap();
    let returns: Vec<f64> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(5).unwrap().parse().unwrap())
        .collect();
    assert_eq!(returns.len(), 4);
    let best_later = returns[1..].iter().copied().fold(f64::MIN, f64::max);
    assert!(returns[0] < -1800.0, "exploration episode {}", returns[0]);
    assert!(
        best_later > returns[0] + 500.0 && returns[3] > -1600.0,
        "returns {returns:?}"
    );
}

#[test]
fn through_the_firmware_equals_the_cars_planner_in_process() {
    // Flashing each posterior as an image over the serial protocol, planning on the virtual MCU and pulling
    // the log back gives exactly the returns of the same planner run in process.
    let dir = tempfile::tempdir().unwrap();
    let go = |mode: &str, name: &str| {
        let out = dir.path().join(name);
        let mut args = vec![
            "pacoh",
            "experiment",
            "--env",
            "car",
            "--agents",
            "pacoh-rl,hucrl,grbal",
            "--grbal-iterations",
            "30",
        ];
        args.extend_from_slice(common::TOY_EXPERIMENT);
        args.extend(["--out", out.to_str().unwrap()]);
        args.extend(mode.split(' '));
        run(Cli::try_parse_from(args).unwrap()).unwrap();
        let csv = std::fs::read_to_string(out.join("episodes.csv")).unwrap();
        csv.lines()
            .map(|l| l.split(',').take(7).collect::<Vec<_>>().join(","))
            .collect::<Vec<_>>()
    };
    let device = go("--planner device", "device");
    let firmware = go("--via-firmware", "firmware");
    assert_eq!(device.len(), 1 + 3 * 2);
    assert_eq!(device, firmware);
    // The car's planner runs the firmware's ensembles only.
    let e = run(Cli::try_parse_from([
        "pacoh",
        "experiment",
        "--env",
        "pendulum",
        "--via-firmware",
        "--out",
        dir.path().join("x").to_str().unwrap(),
    ])
    .unwrap())
    .unwrap_err();
    assert!(format!("{e:#}").contains("firmware's ensembles"), "{e:#}");
}

#[test]
fn sac_agents_through_the_firmware_equal_the_actor_in_process() {
    // The SAC agents' actor is exported into the model image; the car runs it instead of planning. Through the
    // virtual MCU (image flashed over the serial protocol, log pulled back) the returns equal those of the
    // same actor run by the car's code in process; on the host, `Policy::act` drives the plant.
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("sac.toml");
    std::fs::write(
        &config,
        "[sac]\ngradient_steps = 150\nbatch_size = 32\nlearning_starts = 64\nrollouts = 8\nrollout_len = 8\n\
         critic_hidden = [32, 32]\nactor_hidden = [32, 32]\n",
    )
    .unwrap();
    let go = |mode: &str, name: &str| {
        let out = dir.path().join(name);
        let mut args = vec![
            "pacoh",
            "experiment",
            "--seeds",
            "1",
            "--config",
            config.to_str().unwrap(),
            "--env",
            "car",
            "--agents",
            "pacoh-rl-sac,pets-sac",
            "--train-task-names",
            "grippy-grippy-0g-slow,slick-grippy-400g-fast",
            "--meta-transitions",
            "120",
            "--test-task-names",
            "slick-slick-200g-fast",
            "--episodes",
            "3",
            "--meta-iterations",
            "20",
            "--adapt-iterations",
            "20",
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend(mode.split(' ').filter(|s| !s.is_empty()));
        run(Cli::try_parse_from(args).unwrap()).unwrap();
        let csv = std::fs::read_to_string(out.join("episodes.csv")).unwrap();
        csv.lines().map(String::from).collect::<Vec<_>>()
    };
    let returns = |rows: &[String]| -> Vec<String> {
        rows.iter()
            .map(|l| l.split(',').take(7).collect::<Vec<_>>().join(","))
            .collect()
    };
    let device = go("--planner device", "device");
    let firmware = go("--via-firmware", "firmware");
    assert_eq!(device.len(), 1 + 2 * 3);
    assert_eq!(returns(&device), returns(&firmware));
    // SAC trains before every episode of the meta agent (on prior samples first), and from the second on
    // for pets-sac (its first episode explores)
    let policy_secs = |agent: &str| -> Vec<f64> {
        device
            .iter()
            .filter(|l| l.starts_with(&format!("{agent},")))
            .map(|l| l.split(',').nth(9).unwrap().parse().unwrap())
            .collect()
    };
    assert!(policy_secs("pacoh-rl-sac").iter().all(|&s| s > 0.0));
    let pets = policy_secs("pets-sac");
    assert!(
        pets[0] == 0.0 && pets[1..].iter().all(|&s| s > 0.0),
        "{pets:?}"
    );
    // the host runs the same agents with Policy::act on any plant
    let host = go("", "host");
    assert_eq!(host.len(), 1 + 2 * 3);
}

/// The rows (fields) of `episodes.csv` of a quick oracle-only pendulum run into `out` with `extra` flags (which
/// must give `--seeds` and `--horizon`).
fn oracle_rows(out: &std::path::Path, extra: &[&str]) -> Vec<Vec<String>> {
    let mut args = vec![
        "pacoh",
        "experiment",
        "--env",
        "pendulum",
        "--agents",
        "oracle",
        "--test-tasks",
        "1",
        "--episodes",
        "1",
        "--population",
        "20",
        "--iterations",
        "1",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    run(Cli::try_parse_from(args).unwrap()).unwrap();
    std::fs::read_to_string(out.join("episodes.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(String::from).collect())
        .collect()
}

#[test]
fn a_test_seed_gives_every_seed_the_same_test_tasks() {
    let dir = tempfile::tempdir().unwrap();
    let tasks = |name: &str, extra: &[&str]| -> Vec<String> {
        let mut all = vec!["--seeds", "2", "--horizon", "3"];
        all.extend_from_slice(extra);
        oracle_rows(&dir.path().join(name), &all)
            .into_iter()
            .map(|r| r[3].clone())
            .collect()
    };
    let shared = tasks("shared", &["--test-seed", "5"]);
    assert_eq!(shared.len(), 2);
    assert_eq!(shared[0], shared[1]);
    let own = tasks("own", &[]);
    assert_ne!(own[0], own[1]);
}

#[test]
fn the_action_cost_reaches_the_plant_and_the_planner() {
    let dir = tempfile::tempdir().unwrap();
    let returns = |name: &str, cost: &str| -> Vec<f64> {
        let extra = ["--seeds", "1", "--horizon", "5", "--action-cost", cost];
        oracle_rows(&dir.path().join(name), &extra)
            .into_iter()
            .map(|r| r[5].parse().unwrap())
            .collect()
    };
    let (free, costly) = (returns("free", "0"), returns("costly", "50"));
    // The same seeds: only the action term differs, and a heavy one costs return.
    assert_ne!(free, costly);
    assert!(costly[0] < free[0], "{costly:?} vs {free:?}");
}

#[test]
fn help_lists_every_agent_with_its_line() {
    let help = Cli::try_parse_from(["pacoh", "experiment", "--help"])
        .unwrap_err()
        .to_string();
    for &k in pacoh_experiment::agents::AgentKind::ALL {
        let line = format!("- {}:", k.name());
        assert!(help.contains(&line), "{line} missing in\n{help}");
        assert!(help.contains(k.spec().about()), "{k}'s line missing");
    }
}

#[test]
fn huge_sizes_are_refused_before_anything_is_allocated() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x");
    let out = out.to_str().unwrap();
    for (flag, v, want) in [
        ("--horizon", "100000000", "horizon"),
        ("--horizon", "18446744073709551615", "horizon"),
        ("--population", "100000000", "population"),
        ("--seeds", "18446744073709551615", "seeds"),
        (
            "--train-tasks",
            "18446744073709551615",
            "meta-training tasks",
        ),
        ("--episodes", "1000", "episodes"),
        ("--meta-iterations", "0", "iterations"),
    ] {
        let o = common::pacoh(&["experiment", flag, v, "--out", out]);
        let e = common::one_error_line(&o);
        assert!(e.contains(want), "{flag} {v}: {e}");
    }
    assert!(!dir.path().join("x").exists(), "nothing written");
    let o = common::pacoh(&[
        "meta-train",
        "--data",
        out,
        "--out",
        "p.pacoh",
        "--iterations",
        "0",
    ]);
    let e = common::one_error_line(&o);
    assert!(e.contains("iterations"), "{e}");
}

#[test]
fn only_what_belongs_to_this_configuration_is_resumed() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a");
    experiment(&a);
    // An episodes.csv without its config.toml: whose episodes they are cannot be told.
    let b = dir.path().join("b");
    std::fs::create_dir_all(&b).unwrap();
    std::fs::copy(a.join("episodes.csv"), b.join("episodes.csv")).unwrap();
    let e =
        run(Cli::try_parse_from(["pacoh", "experiment", "--out", b.to_str().unwrap()]).unwrap())
            .unwrap_err();
    assert!(
        format!("{e:#}").contains("without its config.toml"),
        "{e:#}"
    );
    // Priors of the same shape from another configuration (another number of meta-training steps).
    let c = dir.path().join("c");
    std::fs::create_dir_all(&c).unwrap();
    std::fs::copy(a.join("priors-seed0.pacoh"), c.join("priors-seed0.pacoh")).unwrap();
    let mut args = vec![
        "pacoh",
        "experiment",
        "--env",
        "pendulum",
        "--agents",
        "pacoh-rl",
    ];
    args.extend_from_slice(common::TOY_EXPERIMENT);
    let at = args.iter().position(|a| *a == "--meta-iterations").unwrap();
    args[at + 1] = "21";
    args.extend(["--out", c.to_str().unwrap()]);
    let e = run(Cli::try_parse_from(args).unwrap()).unwrap_err();
    assert!(
        format!("{e:#}").contains("not made by this configuration"),
        "{e:#}"
    );
}

/// The arguments of a toy GrBAL experiment on the pendulum into `out`.
fn toy_grbal(out: &std::path::Path) -> Vec<&str> {
    let mut args = vec![
        "pacoh",
        "experiment",
        "--env",
        "pendulum",
        "--agents",
        "grbal",
    ];
    args.extend_from_slice(common::TOY_EXPERIMENT);
    args.extend(["--out", out.to_str().unwrap()]);
    args
}

#[test]
fn grbal_meta_trains_once_per_seed_resumes_and_refuses_too_long_segments() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("g");
    let go = |extra: &[&str]| {
        let mut args = toy_grbal(&out);
        args.extend(["--grbal-iterations", "30"]);
        args.extend_from_slice(extra);
        run(Cli::try_parse_from(args).unwrap())
    };
    go(&[]).unwrap();
    let csv = std::fs::read_to_string(out.join("episodes.csv")).unwrap();
    assert_eq!(csv.lines().filter(|l| l.starts_with("grbal,")).count(), 2);
    let net = out.join("grbal-seed0.pacoh");
    let m = pacoh_learn::formats::model_file::load_grbal(&net).unwrap();
    assert_eq!((m.window, m.inner_lr), (32, 0.003));
    assert!(out.join("grbal-seed0.pacoh.source").exists());
    // only PACOH-RL's agents need priors
    assert!(!out.join("priors-seed0.pacoh").exists());
    let config = std::fs::read_to_string(out.join("config.toml")).unwrap();
    assert!(config.contains("[grbal]") && config.contains("first_order = false"));
    // a rerun resumes the network and the episodes: the same file, the same rows
    let before = std::fs::read(&net).unwrap();
    std::fs::remove_file(out.join("episodes.csv")).unwrap();
    go(&[]).unwrap();
    assert_eq!(std::fs::read(&net).unwrap(), before);
    let returns = |csv: &str| -> Vec<String> {
        csv.lines()
            .map(|l| l.split(',').take(7).collect::<Vec<_>>().join(","))
            .collect()
    };
    let again = std::fs::read_to_string(out.join("episodes.csv")).unwrap();
    assert_eq!(returns(&again), returns(&csv));
    // a network whose fingerprint does not match is not reused
    std::fs::write(out.join("grbal-seed0.pacoh.source"), "other\n").unwrap();
    std::fs::remove_file(out.join("episodes.csv")).unwrap();
    let e = go(&[]).unwrap_err();
    assert!(
        format!("{e:#}").contains("was not made by this configuration"),
        "{e:#}"
    );
    // a segment longer than the meta-training episodes is refused before anything is written
    let fresh = dir.path().join("short");
    let mut args = toy_grbal(&fresh);
    args.extend(["--meta-transitions", "40"]);
    let e = run(Cli::try_parse_from(args).unwrap()).unwrap_err();
    assert!(
        format!("{e:#}").contains("grbal.past + grbal.future"),
        "{e:#}"
    );
    assert!(!fresh.exists(), "nothing written");
    // on the car, the adaptation window must fit the car's log ring
    let toml = dir.path().join("long-window.toml");
    std::fs::write(&toml, "[grbal]\npast = 3000\n").unwrap();
    for place in ["--planner device", "--via-firmware", "--via-qemu"] {
        let mut args = vec!["pacoh", "experiment", "--env", "car", "--agents", "grbal"];
        args.extend([
            "--config",
            toml.to_str().unwrap(),
            "--out",
            fresh.to_str().unwrap(),
        ]);
        args.extend(place.split(' '));
        let e = run(Cli::try_parse_from(args).unwrap()).unwrap_err();
        assert!(
            format!("{e:#}").contains("larger than what the car adapts on"),
            "{place}: {e:#}"
        );
        assert!(!fresh.exists(), "nothing written");
    }
}

#[test]
fn extending_a_finished_experiment_runs_only_the_new_agent_and_equals_a_run_of_all() {
    let dir = tempfile::tempdir().unwrap();
    let go = |agents: &str, name: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        let mut args = vec![
            "pacoh",
            "experiment",
            "--env",
            "pendulum",
            "--agents",
            agents,
        ];
        args.extend_from_slice(common::TOY_EXPERIMENT);
        args.extend(["--grbal-iterations", "30", "--out", out.to_str().unwrap()]);
        args.extend_from_slice(extra);
        run(Cli::try_parse_from(args).unwrap()).map(|()| {
            let csv = std::fs::read_to_string(out.join("episodes.csv")).unwrap();
            let mut rows: Vec<String> = csv
                .lines()
                .map(|l| l.split(',').take(7).collect::<Vec<_>>().join(","))
                .collect();
            rows.sort();
            rows
        })
    };
    let old = go("pets-ds,oracle", "old", &[]).unwrap();
    let from = dir.path().join("old");
    let from = from.to_str().unwrap();
    let extended = go("pets-ds,oracle,grbal", "ext", &["--extend", from]).unwrap();
    let all = go("pets-ds,oracle,grbal", "all", &[]).unwrap();
    assert_eq!(extended, all);
    assert_eq!(extended.len(), old.len() + 2);
    for r in &old {
        assert!(extended.contains(r), "{r} not taken over");
    }
    // the episodes taken over are copied, not rerun: the old folder's wall times are in the new one
    let times =
        |name: &str| std::fs::read_to_string(dir.path().join(name).join("episodes.csv")).unwrap();
    let pets_line = |csv: &str| {
        csv.lines()
            .find(|l| l.starts_with("pets-ds,"))
            .unwrap()
            .to_string()
    };
    assert_eq!(pets_line(&times("ext")), pets_line(&times("old")));
    // another configuration, or a folder with episodes, is refused
    let e = go("pets-ds,grbal", "other", &["--extend", from, "--beta", "3"]).unwrap_err();
    assert!(format!("{e:#}").contains("another configuration"), "{e:#}");
    let e = go("pets-ds,oracle,grbal", "all", &["--extend", from]).unwrap_err();
    assert!(format!("{e:#}").contains("holds episodes already"), "{e:#}");
    // sections only agents the old run did not have read may differ ([sac] here)
    let sac = dir.path().join("sac.toml");
    std::fs::write(&sac, "[sac]\ngradient_steps = 7\n").unwrap();
    let with = go(
        "pets-ds,oracle,grbal",
        "sac",
        &["--extend", from, "--config", sac.to_str().unwrap()],
    );
    assert_eq!(with.unwrap(), all);
    // --extend is no report
    let rep = dir.path().join("rep");
    let mut args = toy_grbal(&rep);
    args.extend(["--extend", from, "--report"]);
    assert!(Cli::try_parse_from(args).is_err());
}

/// The GP agents (ML-GP, SGP-ML) at toy scale: meta-trained on the same meta-training transitions as
/// the others, an episode row each, finite returns, the same returns from the same seed, and the `[gp]`
/// section in the resolved configuration.
#[test]
fn the_gp_agents_run_beside_the_others_and_are_reproducible() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("gp.toml");
    std::fs::write(
        &config,
        "[gp]\nrefit_steps = 10\ninfer_every = 5\n[gp.fit]\ninducing = 8\nsteps = 30\ninfer_steps = 5\n",
    )
    .unwrap();
    let returns = |out: &std::path::Path| {
        let mut args = vec!["pacoh", "experiment", "--env", "pendulum"];
        args.extend([
            "--agents",
            "ml-gp,sgp-ml",
            "--config",
            config.to_str().unwrap(),
        ]);
        args.extend_from_slice(common::TOY_EXPERIMENT);
        args.extend(["--out", out.to_str().unwrap()]);
        run(Cli::try_parse_from(args).unwrap()).unwrap();
        let csv = std::fs::read_to_string(out.join("episodes.csv")).unwrap();
        csv.lines()
            .skip(1)
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                (
                    f[0].to_string(),
                    f[4].to_string(),
                    f[5].parse::<f64>().unwrap(),
                )
            })
            .collect::<Vec<_>>()
    };
    let a = returns(&dir.path().join("a"));
    let agents: Vec<&str> = a.iter().map(|r| r.0.as_str()).collect();
    assert_eq!(agents, ["ml-gp", "ml-gp", "sgp-ml", "sgp-ml"]);
    assert!(a.iter().all(|r| r.2.is_finite()), "{a:?}");
    assert_eq!(returns(&dir.path().join("b")), a);
    let resolved = std::fs::read_to_string(dir.path().join("a/config.toml")).unwrap();
    assert!(resolved.contains("[gp.fit]") && resolved.contains("infer_every = 5"));
    // settings no GP fit can run with are refused before anything runs, naming the key
    for (bad, key) in [
        ("[gp]\ninfer_every = 0\n", "gp.infer_every"),
        ("[gp.fit]\ninducing = 0\n", "gp.fit.inducing"),
        ("[gp.fit]\nlr = -1.0\n", "gp.fit.lr"),
        ("[gp.fit]\nlatent_dim = 0\n", "gp.fit.latent_dim"),
    ] {
        std::fs::write(&config, bad).unwrap();
        let out = dir.path().join("bad");
        let mut args = vec![
            "pacoh",
            "experiment",
            "--env",
            "pendulum",
            "--agents",
            "ml-gp",
        ];
        args.extend([
            "--config",
            config.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        let e = run(Cli::try_parse_from(args).unwrap()).unwrap_err();
        assert!(format!("{e:#}").contains(key), "{key}: {e:#}");
        assert!(!out.join("episodes.csv").exists());
    }
}

/// The MuJoCo plants in the closed loop: the meta-training data collected in process (wider than the car's
/// controller), PACOH-RL planning with 24 optimistic dimensions on the half-cheetah, the oracle on the true
/// plant; rows for every agent, the same returns for the same seed.
#[cfg(feature = "mujoco")]
#[test]
fn the_half_cheetah_runs_in_the_closed_loop() {
    let dir = tempfile::tempdir().unwrap();
    let go = |out: &std::path::Path| {
        let mut args = vec!["pacoh", "experiment", "--env", "half-cheetah"];
        args.extend(["--agents", "pacoh-rl,pets-ds,oracle"]);
        args.extend_from_slice(common::TOY_EXPERIMENT);
        args.extend(["--out", out.to_str().unwrap()]);
        run(Cli::try_parse_from(args).unwrap()).unwrap();
        std::fs::read_to_string(out.join("episodes.csv")).unwrap()
    };
    let a = go(&dir.path().join("a"));
    let rows: Vec<Vec<&str>> = a.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 3 * 2);
    for r in &rows {
        assert_eq!((r[1], r[6]), ("half-cheetah", "250"), "{r:?}");
        assert!(r[5].parse::<f64>().unwrap().is_finite());
    }
    let returns = |s: &str| -> Vec<String> {
        s.lines()
            .map(|l| l.split(',').take(7).collect::<Vec<_>>().join(","))
            .collect()
    };
    assert_eq!(returns(&a), returns(&go(&dir.path().join("b"))));
}

/// Ant-Direction runs its oracle; a model-based agent (a network of 107 + 8 inputs, beyond the model
/// format's 64) is refused with the reason.
#[cfg(feature = "mujoco")]
#[test]
fn ant_dir_runs_its_oracle_and_refuses_network_agents() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ant");
    let mut args = vec!["pacoh", "experiment", "--env", "ant-dir"];
    args.extend(["--agents", "oracle"]);
    args.extend_from_slice(common::TOY_EXPERIMENT);
    args.extend(["--out", out.to_str().unwrap()]);
    run(Cli::try_parse_from(args.clone()).unwrap()).unwrap();
    let csv = std::fs::read_to_string(out.join("episodes.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 2, "{csv}");
    assert!(
        csv.lines().skip(1).all(|l| l.contains(",ant-dir,")),
        "{csv}"
    );
    for agent in ["pets-ds", "hucrl"] {
        let other = dir.path().join(agent);
        let a = [
            "pacoh",
            "experiment",
            "--env",
            "ant-dir",
            "--agents",
            agent,
            "--out",
            other.to_str().unwrap(),
        ];
        let e = format!("{:#}", run(Cli::try_parse_from(a).unwrap()).unwrap_err());
        assert!(e.contains(agent) && e.contains("at most 64"), "{e}");
    }
}

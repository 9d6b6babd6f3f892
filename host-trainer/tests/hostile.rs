//! Every subcommand of `pacoh` with generated bad arguments and bad files (the harness of
//! `pacoh_tests::hostile`): no panic, abort or hang, one-line errors, no existing file changed.

use std::path::Path;

use pacoh_tests::hostile::{Template, Workdir, run_suite};

mod common;
use common::{ok, pacoh, s};

/// The fixture files the templates name: tiny, valid inputs of every kind.
fn workdir(dir: &Path) -> Workdir {
    let tiny = dir.join("tiny.toml");
    std::fs::write(&tiny, common::TINY_SINUSOID).unwrap();
    let car_toml = dir.join("car.toml");
    std::fs::write(&car_toml, common::SMALL_CAR).unwrap();
    let data = dir.join("data");
    ok(&pacoh(&[
        "gen-data",
        "sinusoid",
        "--out",
        s(&data),
        "--train-tasks",
        "3",
        "--test-tasks",
        "2",
        "--query-points",
        "10",
    ]));
    let priors = dir.join("priors.pacoh");
    ok(&pacoh(&[
        "meta-train",
        "--data",
        s(&data),
        "--out",
        s(&priors),
        "--config",
        s(&tiny),
        "--iterations",
        "5",
    ]));
    let ctx = data.join("meta_test_context.csv");
    let post = dir.join("post.pacoh");
    ok(&pacoh(&[
        "adapt",
        "--priors",
        s(&priors),
        "--data",
        s(&ctx),
        "--task",
        "0",
        "--out",
        s(&post),
        "--config",
        s(&tiny),
        "--iterations",
        "5",
    ]));
    let logs = dir.join("logs");
    let plan = firmware_sim::collect::CollectPlan {
        plant: "car".into(),
        tasks: vec!["default".into()],
        episodes: 1,
        policy: pacoh_core::link::protocol::PolicyKind::Zero,
        seed: 1,
        max_steps: Some(20),
        transitions: None,
    };
    firmware_sim::collect::collect(&plan, &logs).unwrap();
    let car_post = dir.join("car-post.pacoh");
    ok(&pacoh(&[
        "adapt",
        "--data",
        s(&logs),
        "--out",
        s(&car_post),
        "--config",
        s(&car_toml),
        "--iterations",
        "3",
    ]));
    let policy = dir.join("policy.pacoh");
    ok(&pacoh(&[
        "train-policy",
        "--model",
        s(&car_post),
        "--data",
        s(&logs),
        "--out",
        s(&policy),
        "--steps",
        "10",
        "--config",
        s(&car_toml),
    ]));
    let img = dir.join("car.img");
    ok(&pacoh(&["build-image", "--random", "--out", s(&img)]));
    Workdir {
        dir: dir.to_path_buf(),
        files: vec![
            ("tiny", tiny),
            ("train", data.join("meta_train.csv")),
            ("ctx", ctx),
            ("qry", data.join("meta_test_query.csv")),
            ("priors", priors),
            ("post", post),
            ("carlog", logs.join("default.pcohlog")),
            ("carpost", car_post),
            ("policy", policy),
            ("cartoml", car_toml),
            ("img", img),
        ],
    }
}

const TEMPLATES: &[Template] = &[
    Template {
        args: &[
            "meta-train",
            "--data",
            "{train}",
            "--out",
            "[o1.pacoh]",
            "--config",
            "{tiny}",
            "--seed",
            "1",
            "--iterations",
            "5",
        ],
        valid: true,
    },
    Template {
        args: &[
            "adapt",
            "--priors",
            "{priors}",
            "--data",
            "{ctx}",
            "--task",
            "0",
            "--out",
            "[o2.pacoh]",
            "--config",
            "{tiny}",
            "--iterations",
            "5",
        ],
        valid: true,
    },
    Template {
        args: &[
            "adapt",
            "--data",
            "{ctx}",
            "--task",
            "1",
            "--out",
            "[o3.pacoh]",
            "--config",
            "{tiny}",
            "--iterations",
            "5",
        ],
        valid: true,
    },
    Template {
        args: &[
            "eval", "--model", "{post}", "--data", "{qry}", "--task", "0", "--plot", "[o4.svg]",
        ],
        valid: true,
    },
    Template {
        args: &[
            "meta-eval",
            "--priors",
            "{priors}",
            "--context",
            "{ctx}",
            "--query",
            "{qry}",
            "--max-tasks",
            "2",
            "--iterations",
            "5",
            "--config",
            "{tiny}",
        ],
        valid: true,
    },
    Template {
        args: &[
            "gen-data",
            "sinusoid",
            "--out",
            "[gen]",
            "--train-tasks",
            "2",
            "--test-tasks",
            "2",
            "--query-points",
            "5",
            "--seed",
            "4",
        ],
        valid: true,
    },
    Template {
        args: &[
            "train-policy",
            "--model",
            "{carpost}",
            "--data",
            "{carlog}",
            "--out",
            "[o5.pacoh]",
            "--steps",
            "10",
            "--config",
            "{cartoml}",
        ],
        valid: true,
    },
    Template {
        args: &[
            "build-image",
            "--model",
            "{carpost}",
            "--policy",
            "{policy}",
            "--out",
            "[o6.img]",
        ],
        valid: true,
    },
    Template {
        args: &[
            "build-image",
            "--random",
            "--seed",
            "3",
            "--arch",
            "car-2x64",
            "--aleatoric-std",
            "0.1",
            "--out",
            "[o7.img]",
        ],
        valid: true,
    },
    Template {
        args: &["inspect", "{img}", "--json"],
        valid: true,
    },
    Template {
        args: &["inspect", "{carlog}"],
        valid: true,
    },
    Template {
        args: &["predict", "{img}", "--input", "-1,-1,1.5,0,0,0,0.2,-0.5"],
        valid: true,
    },
    Template {
        args: &[
            "experiment",
            "--env",
            "pendulum",
            "--agents",
            "pacoh-rl,oracle",
            "--seeds",
            "1",
            "--train-tasks",
            "2",
            "--meta-episodes",
            "1",
            "--test-tasks",
            "1",
            "--episodes",
            "1",
            "--meta-iterations",
            "5",
            "--adapt-iterations",
            "5",
            "--horizon",
            "3",
            "--population",
            "20",
            "--iterations",
            "1",
            "--out",
            "[exp]",
        ],
        valid: true,
    },
    Template {
        args: &[
            "status",
            "--port",
            "car.sock",
            "--timeout",
            "0.05",
            "--retries",
            "0",
        ],
        valid: false,
    },
    Template {
        args: &[
            "flash",
            "--port",
            "car.sock",
            "{img}",
            "--timeout",
            "0.05",
            "--retries",
            "0",
        ],
        valid: false,
    },
    Template {
        args: &[
            "pull-logs",
            "--port",
            "car.sock",
            "--out",
            "[o8.pcohlog]",
            "--timeout",
            "0.05",
            "--retries",
            "0",
        ],
        valid: false,
    },
    Template {
        args: &[
            "episode",
            "--port",
            "car.sock",
            "--seed",
            "2",
            "--timeout",
            "0.05",
            "--retries",
            "0",
        ],
        valid: false,
    },
];

#[test]
fn every_subcommand_survives_bad_arguments_and_bad_files() {
    let dir = tempfile::tempdir().unwrap();
    let work = workdir(dir.path());
    run_suite(
        Path::new(env!("CARGO_BIN_EXE_pacoh")),
        &work,
        TEMPLATES,
        120,
    );
}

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
    common::sinusoid_data(&data, "3", "2");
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
    let car_log = common::zero_car_log(&logs, 20);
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
    let exp_toml = dir.join("exp.toml");
    std::fs::write(&exp_toml, EXPERIMENT).unwrap();
    let img = dir.join("car.img");
    ok(&pacoh(&["build-image", "--random", "--out", s(&img)]));
    let grbal_toml = dir.join("grbal.toml");
    std::fs::write(&grbal_toml, GRBAL).unwrap();
    let grbal = dir.join("grbal.pacoh");
    ok(&pacoh(&[
        "grbal-train",
        "--data",
        s(&logs),
        "--out",
        s(&grbal),
        "--config",
        s(&grbal_toml),
        "--iterations",
        "2",
    ]));
    Workdir {
        dir: dir.to_path_buf(),
        files: vec![
            ("tiny", tiny),
            ("train", data.join("meta_train.csv")),
            ("ctx", ctx),
            ("qry", data.join("meta_test_query.csv")),
            ("priors", priors),
            ("post", post),
            ("carlog", car_log),
            ("carpost", car_post),
            ("policy", policy),
            ("cartoml", car_toml),
            ("img", img),
            ("exptoml", exp_toml),
            ("grbaltoml", grbal_toml),
            ("grbal", grbal),
        ],
    }
}

/// The toy experiment's configuration file (its flags say the same sizes).
const EXPERIMENT: &str = "
[experiment]
seeds = 1
train_tasks = 2
meta_episodes = 1
test_tasks = 1
episodes = 1
[planner]
horizon = 3
population = 20
iterations = 1
[meta_train]
iterations = 5
[adapt]
iterations = 5
";

/// A tiny GrBAL configuration: the car's 2×32 network, segments of 4 + 4 transitions.
const GRBAL: &str = "
[model]
hidden = [32, 32]
[grbal]
past = 4
future = 4
segments = 2
";

const TEMPLATES: &[Template] = &[
    Template {
        args: &[
            "grbal-train",
            "--data",
            "{carlog}",
            "--out",
            "[o9.pacoh]",
            "--config",
            "{grbaltoml}",
            "--iterations",
            "3",
        ],
        valid: true,
    },
    Template {
        args: &["build-image", "--model", "{grbal}", "--out", "[o10.img]"],
        valid: true,
    },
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

/// The templates: [`TEMPLATES`] and the toy experiment (its sizes as flags, which override whatever a bad
/// configuration file says: a mutated file never turns it into a long run).
fn templates() -> Vec<Template> {
    let mut exp = vec!["experiment", "--config", "{exptoml}", "--env", "pendulum"];
    exp.extend(["--agents", "pacoh-rl,oracle", "--out", "[exp]"]);
    exp.extend_from_slice(common::TOY_EXPERIMENT);
    let mut all = TEMPLATES.to_vec();
    all.push(Template {
        args: exp.leak(),
        valid: true,
    });
    all
}

#[test]
fn every_subcommand_survives_bad_arguments_and_bad_files() {
    let dir = tempfile::tempdir().unwrap();
    let work = workdir(dir.path());
    run_suite(
        Path::new(env!("CARGO_BIN_EXE_pacoh")),
        &work,
        &templates(),
        120,
    );
}

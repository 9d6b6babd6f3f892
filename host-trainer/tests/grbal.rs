//! `pacoh grbal-train` and `pacoh build-image --model` on a GrBAL network: from car logs of several
//! dynamics to the image the car adapts on, and the bad inputs refused with nothing written.

mod common;

use common::{ok, one_error_line, pacoh, s};

/// Exploration logs of three random car tasks, two 80-step episodes each, in `dir`.
fn car_logs(dir: &std::path::Path) {
    let plan = firmware_sim::collect::CollectPlan {
        plant: "car".into(),
        tasks: firmware_sim::collect::random_task_names(3, 5),
        episodes: 2,
        policy: pacoh_core::link::protocol::PolicyKind::Random {
            beta: 2.0,
            scale: 0.5,
        },
        seed: 3,
        max_steps: Some(80),
        transitions: None,
    };
    firmware_sim::collect::collect(&plan, dir).unwrap();
}

const SMALL_GRBAL: &str = "
[model]
hidden = [32, 32]
[grbal]
past = 16
future = 16
segments = 4
";

#[test]
fn car_logs_become_a_grbal_image_the_car_adapts_on() {
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path().join("logs");
    car_logs(&logs);
    let cfg = dir.path().join("small.toml");
    std::fs::write(&cfg, SMALL_GRBAL).unwrap();
    let net = dir.path().join("g.pacoh");
    let args = ["grbal-train", "--data", s(&logs), "--config", s(&cfg)];
    let out = ok(&pacoh(
        &[&args[..], &["--iterations", "20", "--out", s(&net)]].concat(),
    ));
    assert!(
        out.contains("second order") && out.contains("3 tasks"),
        "{out}"
    );
    let m = pacoh_learn::formats::model_file::load_grbal(&net).unwrap();
    assert_eq!((m.window, m.shape.hidden.as_slice()), (16, &[32, 32][..]));
    let config = std::fs::read_to_string(dir.path().join("g.pacoh.config.toml")).unwrap();
    assert!(
        config.contains("[grbal]") && config.contains("iterations = 20"),
        "{config}"
    );
    // the same seed gives the same network; first order another one
    let again = dir.path().join("again.pacoh");
    ok(&pacoh(
        &[&args[..], &["--iterations", "20", "--out", s(&again)]].concat(),
    ));
    assert_eq!(std::fs::read(&again).unwrap(), std::fs::read(&net).unwrap());
    let first = dir.path().join("first.pacoh");
    let o = ok(&pacoh(
        &[
            &args[..],
            &["--iterations", "20", "--first-order", "--out", s(&first)],
        ]
        .concat(),
    ));
    assert!(o.contains("first order"), "{o}");
    assert_ne!(std::fs::read(&first).unwrap(), std::fs::read(&net).unwrap());
    assert!(ok(&pacoh(&["inspect", s(&net)])).contains("GrBAL network file"));
    // the image: version 3, the car's 2×32 network, α and M
    let img = dir.path().join("g.img");
    let o = ok(&pacoh(&[
        "build-image",
        "--model",
        s(&net),
        "--out",
        s(&img),
    ]));
    assert!(
        o.contains("format version 3") && o.contains("last 16 transitions"),
        "{o}"
    );
    let bytes = std::fs::read(&img).unwrap();
    let image = pacoh_core::ModelImage::parse(&bytes).unwrap();
    assert_eq!(image.grbal().map(|g| g.window), Some(16));
    assert_eq!(image.arch().particles, 1);
}

#[test]
fn bad_grbal_inputs_are_refused_with_nothing_written() {
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path().join("logs");
    car_logs(&logs);
    let net = dir.path().join("g.pacoh");
    // segments longer than every episode (80 steps)
    let long = dir.path().join("long.toml");
    std::fs::write(&long, "[grbal]\npast = 60\nfuture = 60\n").unwrap();
    let e = one_error_line(&pacoh(&[
        "grbal-train",
        "--data",
        s(&logs),
        "--config",
        s(&long),
        "--out",
        s(&net),
    ]));
    assert!(
        e.contains("120 transitions") && e.contains("longest has 80"),
        "{e}"
    );
    assert!(!net.exists());
    // a regression dataset is no dynamics
    let sin = dir.path().join("sin");
    common::sinusoid_data(&sin, "3", "1");
    let e = one_error_line(&pacoh(&[
        "grbal-train",
        "--data",
        s(&sin.join("meta_train.csv")),
        "--out",
        s(&net),
    ]));
    assert!(e.contains("must be transitions"), "{e}");
    // bad settings, named by their key
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[grbal]\ninner_lr = -1.0\n").unwrap();
    let e = one_error_line(&pacoh(&[
        "grbal-train",
        "--data",
        s(&logs),
        "--config",
        s(&bad),
        "--out",
        s(&net),
    ]));
    assert!(e.contains("grbal.inner_lr"), "{e}");
    assert!(!net.exists() && !dir.path().join("g.pacoh.config.toml").exists());
    // a GrBAL network takes no SAC actor
    let small = dir.path().join("small.toml");
    std::fs::write(&small, SMALL_GRBAL).unwrap();
    ok(&pacoh(&[
        "grbal-train",
        "--data",
        s(&logs),
        "--config",
        s(&small),
        "--iterations",
        "2",
        "--out",
        s(&net),
    ]));
    let img = dir.path().join("x.img");
    let e = one_error_line(&pacoh(&[
        "build-image",
        "--model",
        s(&net),
        "--policy",
        s(&net),
        "--out",
        s(&img),
    ]));
    assert!(e.contains("GrBAL network") && e.contains("--policy"), "{e}");
    assert!(!img.exists());
}

//! The learning commands of `pacoh` end to end on tiny configurations: gen-data → meta-train → adapt →
//! eval / meta-eval → build-image, seed determinism, resolved configs next to outputs, and one-line errors
//! that leave nothing behind.

use std::path::{Path, PathBuf};

mod common;
use common::{ok, one_error_line, pacoh, s};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pacoh-learn-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn setup(d: &Path) -> PathBuf {
    ok(&pacoh(&[
        "gen-data",
        "sinusoid",
        "--out",
        s(&d.join("data")),
        "--seed",
        "3",
        "--train-tasks",
        "6",
        "--test-tasks",
        "3",
        "--query-points",
        "20",
    ]));
    let cfg = d.join("tiny.toml");
    std::fs::write(&cfg, common::TINY_SINUSOID).unwrap();
    cfg
}

#[test]
fn pipeline_from_generated_data_to_a_model_image() {
    let d = dir("pipeline");
    let cfg = setup(&d);
    let data = d.join("data");
    for f in [
        "meta_train.csv",
        "meta_test_context.csv",
        "meta_test_query.csv",
        "task_params_meta_test.csv",
    ] {
        assert!(data.join(f).is_file(), "{f}");
    }
    // meta-train twice with one seed, once with another
    let (p1, p2, p3) = (d.join("p1.pacoh"), d.join("p2.pacoh"), d.join("p3.pacoh"));
    for (p, seed) in [(&p1, "1"), (&p2, "1"), (&p3, "2")] {
        let out = ok(&pacoh(&[
            "meta-train",
            "--data",
            s(&data),
            "--out",
            s(p),
            "--config",
            s(&cfg),
            "--seed",
            seed,
        ]));
        assert!(out.contains("2 priors, 40 steps"), "{out}");
    }
    assert_eq!(
        std::fs::read(&p1).unwrap(),
        std::fs::read(&p2).unwrap(),
        "same seed, same priors"
    );
    // intermediate priors
    let p4 = d.join("p4.pacoh");
    let out = ok(&pacoh(&[
        "meta-train",
        "--data",
        s(&data),
        "--out",
        s(&p4),
        "--config",
        s(&cfg),
        "--seed",
        "1",
        "--save-every",
        "15",
    ]));
    assert!(
        out.contains("p4.pacoh.step15") && out.contains("p4.pacoh.step30"),
        "{out}"
    );
    assert!(d.join("p4.pacoh.step30").is_file() && !d.join("p4.pacoh.step40").exists());
    assert_eq!(
        std::fs::read(&p4).unwrap(),
        std::fs::read(&p1).unwrap(),
        "saving does not change the result"
    );
    assert_ne!(std::fs::read(&p1).unwrap(), std::fs::read(&p3).unwrap());
    let resolved = std::fs::read_to_string(d.join("p1.pacoh.config.toml")).unwrap();
    assert!(
        resolved.contains("seed = 1") && resolved.contains("iterations = 40"),
        "{resolved}"
    );

    // adapt to one meta-test task, with and without the priors
    let ctx = data.join("meta_test_context.csv");
    let post = d.join("post.pacoh");
    let out = ok(&pacoh(&[
        "adapt",
        "--priors",
        s(&p1),
        "--data",
        s(&ctx),
        "--task",
        "1",
        "--out",
        s(&post),
        "--config",
        s(&cfg),
    ]));
    assert!(
        out.contains("4 particles, meta-learned priors from 5 points"),
        "{out}"
    );
    let flat = d.join("flat.pacoh");
    let out = ok(&pacoh(&[
        "adapt",
        "--data",
        s(&ctx),
        "--task",
        "1",
        "--out",
        s(&flat),
        "--config",
        s(&cfg),
    ]));
    assert!(out.contains("4 particles, fixed prior"), "{out}");
    assert!(d.join("post.pacoh.config.toml").is_file());

    // eval, text and JSON
    let q = data.join("meta_test_query.csv");
    let out = ok(&pacoh(&["eval", "--model", s(&post), "--data", s(&q)]));
    assert!(out.contains("60 points: RMSE"), "{out}");
    let out = ok(&pacoh(&[
        "eval",
        "--model",
        s(&post),
        "--data",
        s(&q),
        "--task",
        "1",
    ]));
    assert!(out.contains("20 points: RMSE"), "{out}");
    let v: serde_json::Value = serde_json::from_str(&ok(&pacoh(&[
        "eval",
        "--model",
        s(&post),
        "--data",
        s(&q),
        "--json",
    ])))
    .unwrap();
    // the calibration error is the mean distance of the coverage curve from the diagonal
    let cov: Vec<f64> = v["coverage"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_f64().unwrap())
        .collect();
    assert_eq!(cov.len(), 20);
    assert!(
        cov.windows(2).all(|w| w[0] <= w[1]),
        "coverage is non-decreasing: {cov:?}"
    );
    let cal: f64 = cov
        .iter()
        .enumerate()
        .map(|(i, c)| (c - (0.05 + 0.9 * i as f64 / 19.0)).abs())
        .sum::<f64>()
        / 20.0;
    assert!((cal - v["calibration_error"].as_f64().unwrap()).abs() < 1e-9);
    assert!(v["likelihood_std"][0].as_f64().unwrap() > 0.0);
    // plots
    let svg = d.join("pred.svg");
    ok(&pacoh(&[
        "eval",
        "--model",
        s(&post),
        "--data",
        s(&q),
        "--task",
        "1",
        "--plot",
        s(&svg),
    ]));
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(
        text.starts_with("<svg") && text.contains("predictive mean"),
        "{}",
        &text[..100.min(text.len())]
    );
    // inspect summarises priors and posterior files
    let out = ok(&pacoh(&["inspect", s(&p1)]));
    assert!(
        out.contains("priors file, version 1") && out.contains("2 priors"),
        "{out}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&ok(&pacoh(&["inspect", "--json", s(&post)]))).unwrap();
    assert_eq!(v["kind"], "posterior");
    assert_eq!(v["particles"], 4);

    // meta-eval, meta and not, deterministic
    let args = |extra: &[&str]| {
        let mut a = vec![
            "meta-eval",
            "--context",
            s(&ctx),
            "--query",
            s(&q),
            "--config",
            s(&cfg),
            "--json",
        ];
        a.extend_from_slice(extra);
        a.into_iter().map(String::from).collect::<Vec<_>>()
    };
    let run = |extra: &[&str]| -> serde_json::Value {
        let a = args(extra);
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        serde_json::from_str(&ok(&pacoh(&a))).unwrap()
    };
    let m1 = run(&["--priors", s(&p1)]);
    let m2 = run(&["--priors", s(&p1)]);
    assert_eq!(m1["mean"], m2["mean"], "same seed, same meta-test figures");
    assert_eq!(m1["tasks"], 3);
    assert_eq!(m1["method"], "pacoh-nn");
    let flat = run(&["--no-meta"]);
    assert_eq!(flat["method"], "bnn-svgd (fixed prior)");
    let cal = d.join("cal.svg");
    run(&["--priors", s(&p1), "--plot", s(&cal)]);
    assert!(
        std::fs::read_to_string(&cal)
            .unwrap()
            .contains("calibrated")
    );
    let results = d.join("me.json");
    run(&["--priors", s(&p1), "--out", s(&results)]);
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&results).unwrap()).unwrap();
    assert_eq!(doc["per_task"].as_array().unwrap().len(), 3);
    assert!(d.join("me.json.config.toml").is_file());

    // the posterior as a model image: widths 8, 8 → a 1→2×8→1 ensemble of 4 particles
    let img = d.join("post.img");
    let out = ok(&pacoh(&[
        "build-image",
        "--model",
        s(&post),
        "--out",
        s(&img),
    ]));
    assert!(out.contains("firmware preset: none"), "{out}");
    let v: serde_json::Value =
        serde_json::from_str(&ok(&pacoh(&["inspect", "--json", s(&img)]))).unwrap();
    assert_eq!(v["arch"]["particles"], 4);
    assert_eq!(v["arch"]["width"], 8);
    assert_eq!(v["arch"]["depth"], 2);
    assert_eq!(
        v["sections"].as_array().unwrap().len(),
        2,
        "weights and aleatoric std"
    );
}

#[test]
fn bad_input_gives_one_error_line_and_leaves_nothing_behind() {
    let d = dir("errors");
    let cfg = setup(&d);
    let out = d.join("never.pacoh");
    let bad = |name: &str, text: &str| {
        let p = d.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    for (file, want) in [
        (bad("nan.csv", "task,x,y\n0,1,NaN\n"), "not a finite value"),
        (bad("cols.csv", "task,a,b\n0,1,2\n"), "need input columns"),
        (bad("empty.csv", ""), "empty file"),
        (bad("ragged.csv", "task,x,y\n0,1\n"), "line 2"),
        (d.join("missing.csv"), "cannot read"),
    ] {
        let e = one_error_line(&pacoh(&[
            "meta-train",
            "--data",
            s(&file),
            "--out",
            s(&out),
            "--config",
            s(&cfg),
        ]));
        assert!(e.contains(want), "{e}");
        assert!(!out.exists() && !d.join("never.pacoh.config.toml").exists());
    }
    for (name, text, want) in [
        (
            "typo.toml",
            "[meta_train]\nitertions = 3\n",
            "unknown field",
        ),
        ("neg.toml", "[meta_train]\nlr = -1.0\n", "meta_train.lr"),
        ("zero.toml", "[model]\nhidden = [8, 0]\n", "model.hidden"),
    ] {
        let c = bad(name, text);
        let e = one_error_line(&pacoh(&[
            "meta-train",
            "--data",
            s(&d.join("data")),
            "--out",
            s(&out),
            "--config",
            s(&c),
        ]));
        assert!(e.contains(want), "{e}");
    }

    // a priors file where a posterior is expected, a query without its context task, a file with several tasks
    let p = d.join("p.pacoh");
    ok(&pacoh(&[
        "meta-train",
        "--data",
        s(&d.join("data")),
        "--out",
        s(&p),
        "--config",
        s(&cfg),
    ]));
    let q = bad("q.csv", "task,x,y\n0,1,2\n99,1,2\n");
    let two_d = bad("2d.csv", "task,x0,x1,y\n0,1,2,3\n");
    let (data, ctx, query) = (
        d.join("data"),
        d.join("data/meta_test_context.csv"),
        d.join("data/meta_test_query.csv"),
    );
    let (p, out, cfg, q, two_d) = (s(&p), s(&out), s(&cfg), s(&q), s(&two_d));
    let (data, ctx, query) = (s(&data), s(&ctx), s(&query));
    let cases: [(&[&str], &str); 6] = [
        (
            &["eval", "--model", p, "--data", query],
            "it is a priors file",
        ),
        (
            &[
                "meta-eval",
                "--priors",
                p,
                "--context",
                ctx,
                "--query",
                q,
                "--config",
                cfg,
            ],
            "no query points for task \"1\"",
        ),
        (
            &[
                "adapt", "--priors", p, "--data", ctx, "--out", out, "--config", cfg,
            ],
            "choose one with --task",
        ),
        (
            &[
                "adapt", "--priors", p, "--data", two_d, "--out", out, "--config", cfg,
            ],
            "2 inputs",
        ),
        (
            &[
                "meta-train",
                "--data",
                data,
                "--out",
                out,
                "--save-every",
                "0",
            ],
            "--save-every",
        ),
        (
            &[
                "meta-eval",
                "--priors",
                p,
                "--context",
                ctx,
                "--query",
                query,
                "--max-tasks",
                "0",
            ],
            "--max-tasks",
        ),
    ];
    for (args, want) in cases {
        let e = one_error_line(&pacoh(args));
        assert!(e.contains(want), "{args:?}: {e}");
    }
    assert!(!Path::new(out).exists());
}

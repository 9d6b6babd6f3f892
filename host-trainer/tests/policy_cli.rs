//! `pacoh train-policy` and `build-image --policy` end to end on the car's logs at toy scale: a posterior
//! adapted from collected logs, a SAC policy trained on it, the image with the actor (format version 2) that
//! the car's code runs, and one-line refusals of a policy for other dimensions.

use std::path::{Path, PathBuf};

use pacoh_core::link::protocol::PolicyKind;

mod common;
use common::{ok, pacoh, s};

fn logs(dir: &Path, name: &str, task: &str) -> PathBuf {
    let out = dir.join(name);
    let plant = name.split('-').next().unwrap_or(name);
    let plan = firmware_sim::collect::CollectPlan {
        plant: plant.into(),
        tasks: vec![task.into()],
        episodes: 2,
        policy: PolicyKind::Random {
            beta: 2.0,
            scale: 0.5,
        },
        seed: 1,
        max_steps: Some(60),
        transitions: None,
    };
    firmware_sim::collect::collect(&plan, &out).unwrap();
    out
}

#[test]
fn a_policy_trained_on_a_posterior_goes_into_the_cars_image() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = d.join("tiny.toml");
    std::fs::write(&cfg, common::SMALL_CAR).unwrap();
    let car = logs(d, "car", "slick-slick-200g-fast");
    let post = d.join("post.pacoh");
    ok(&pacoh(&[
        "adapt",
        "--data",
        s(&car),
        "--out",
        s(&post),
        "--config",
        s(&cfg),
    ]));
    let pol = d.join("policy.pacoh");
    let out = ok(&pacoh(&[
        "train-policy",
        "--model",
        s(&post),
        "--data",
        s(&car),
        "--out",
        s(&pol),
        "--steps",
        "100",
        "--config",
        s(&cfg),
        "--eval-task",
        "slick-slick-200g-fast",
    ]));
    assert!(out.contains("100 gradient steps"), "{out}");
    assert!(out.contains("return"), "{out}");
    assert!(d.join("policy.pacoh.config.toml").exists());
    let same = d.join("again.pacoh");
    ok(&pacoh(&[
        "train-policy",
        "--model",
        s(&post),
        "--data",
        s(&car),
        "--out",
        s(&same),
        "--steps",
        "100",
        "--config",
        s(&cfg),
    ]));
    assert_eq!(
        std::fs::read(&pol).unwrap(),
        std::fs::read(&same).unwrap(),
        "same seed, same policy"
    );
    let info = ok(&pacoh(&["inspect", s(&pol)]));
    assert!(info.contains("policy file"), "{info}");
    let img = d.join("car.img");
    let out = ok(&pacoh(&[
        "build-image",
        "--model",
        s(&post),
        "--policy",
        s(&pol),
        "--out",
        s(&img),
    ]));
    assert!(out.contains("format version 2"), "{out}");
    assert!(out.contains("the car runs it"), "{out}");
    let info = ok(&pacoh(&["inspect", s(&img)]));
    assert!(info.contains("SAC actor"), "{info}");
    // the car's code runs the actor on the image: what the host policy computes
    let bytes = std::fs::read(&img).unwrap();
    let image = pacoh_core::ModelImage::parse(&bytes).unwrap();
    let policy = pacoh_learn::formats::model_file::load_policy(&pol).unwrap();
    let obs = [-1.0f32, -1.4, 1.57, 0.3, 0.0, -0.2];
    let core = pacoh_core::device::presets::act_car(&image, &obs).unwrap();
    for (h, c) in policy.act(&obs).iter().zip(core) {
        assert!((h - c).abs() < 1e-5, "{h} vs {c}");
    }

    // with another model (another normalisation, fitted on other data) the image's actor still acts as the
    // policy: its first layer is rewritten to the image's normalisation
    let other = logs(d, "car-other", "grippy-grippy-400g-slow");
    let post2 = d.join("post2.pacoh");
    ok(&pacoh(&[
        "adapt",
        "--data",
        s(&other),
        "--out",
        s(&post2),
        "--config",
        s(&cfg),
    ]));
    let p1 = pacoh_learn::formats::model_file::load_posterior(&post).unwrap();
    let p2 = pacoh_learn::formats::model_file::load_posterior(&post2).unwrap();
    assert_ne!(p1.norm.input_mean[..6], p2.norm.input_mean[..6]);
    let img2 = d.join("car2.img");
    ok(&pacoh(&[
        "build-image",
        "--model",
        s(&post2),
        "--policy",
        s(&pol),
        "--out",
        s(&img2),
    ]));
    let bytes2 = std::fs::read(&img2).unwrap();
    let image2 = pacoh_core::ModelImage::parse(&bytes2).unwrap();
    for obs in [obs, [0.5, 0.2, -1.0, 1.5, -0.3, 0.8]] {
        let core = pacoh_core::device::presets::act_car(&image2, &obs).unwrap();
        for (h, c) in policy.act(&obs).iter().zip(core) {
            assert!((h - c).abs() < 1e-4, "renormalised actor: {h} vs {c}");
        }
    }

    // a policy for the pendulum does not fit the car's model: one error line, nothing written
    let pend = logs(d, "pendulum", "default");
    let ppost = d.join("pend-post.pacoh");
    ok(&pacoh(&[
        "adapt",
        "--data",
        s(&pend),
        "--out",
        s(&ppost),
        "--config",
        s(&cfg),
    ]));
    let ppol = d.join("pend-policy.pacoh");
    ok(&pacoh(&[
        "train-policy",
        "--model",
        s(&ppost),
        "--data",
        s(&pend),
        "--env",
        "pendulum",
        "--out",
        s(&ppol),
        "--steps",
        "20",
        "--config",
        s(&cfg),
    ]));
    let bad = d.join("bad.img");
    let o = pacoh(&[
        "build-image",
        "--model",
        s(&post),
        "--policy",
        s(&ppol),
        "--out",
        s(&bad),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8(o.stderr).unwrap();
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("policy for 3 observations"), "{err}");
    assert!(!bad.exists());
    // and the car's model is not a pendulum model
    let o = pacoh(&[
        "train-policy",
        "--model",
        s(&post),
        "--data",
        s(&car),
        "--env",
        "pendulum",
        "--out",
        s(&d.join("x.pacoh")),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8(o.stderr).unwrap();
    assert!(err.contains("is not a dynamics model of pendulum"), "{err}");
}

//! The output rule at the command line: no command writes over one of its own inputs, none replaces an
//! existing result without `--force`, and a folder that does not exist is refused before any work. Each
//! refusal is one line, and the inputs and results are byte for byte what they were.

use std::path::{Path, PathBuf};

mod common;
use common::{ok, one_error_line, pacoh, s};

/// The bytes of every file below `dir`, by path.
fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((p.clone(), std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn no_command_writes_over_its_inputs_or_an_existing_result() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = d.join("tiny.toml");
    std::fs::write(&cfg, common::TINY_SINUSOID).unwrap();
    let data = d.join("data");
    common::sinusoid_data(&data, "4", "2");
    let train = data.join("meta_train.csv");
    let ctx = data.join("meta_test_context.csv");
    let priors = d.join("priors.pacoh");
    let meta_train = |out: &Path, extra: &[&str]| {
        let mut args = vec!["meta-train", "--data", s(&data), "--out", s(out)];
        args.extend(["--config", s(&cfg)]);
        args.extend_from_slice(extra);
        pacoh(&args)
    };
    ok(&meta_train(&priors, &[]));
    let post = d.join("post.pacoh");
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
        s(&cfg),
    ]));
    let before = snapshot(d);
    let refused = |o: std::process::Output, want: &str| {
        let e = one_error_line(&o);
        assert!(e.contains(want), "{e}");
        assert!(
            snapshot(d) == before,
            "a refused command changed a file: {e}"
        );
    };
    // Over an input: the data file itself, a file inside the data folder, the configuration; --force or not.
    for force in [&[][..], &["--force"][..]] {
        refused(meta_train(&train, force), "inputs");
        refused(meta_train(&cfg, force), "inputs");
        refused(
            pacoh(
                &[
                    &[
                        "adapt",
                        "--priors",
                        s(&priors),
                        "--data",
                        s(&ctx),
                        "--out",
                        s(&priors),
                    ],
                    force,
                ]
                .concat(),
            ),
            "inputs",
        );
        refused(
            pacoh(
                &[
                    &["build-image", "--model", s(&post), "--out", s(&post)],
                    force,
                ]
                .concat(),
            ),
            "inputs",
        );
        refused(
            pacoh(
                &[
                    &[
                        "eval",
                        "--model",
                        s(&post),
                        "--data",
                        s(&ctx),
                        "--plot",
                        s(&ctx),
                    ],
                    force,
                ]
                .concat(),
            ),
            "inputs",
        );
    }
    // A result's companion (its resolved configuration) is an output too: never over an input.
    let companion = d.join("post.pacoh.config.toml");
    refused(
        pacoh(&[
            "adapt",
            "--data",
            s(&ctx),
            "--task",
            "0",
            "--config",
            s(&companion),
            "--out",
            s(&post),
            "--force",
        ]),
        "inputs",
    );
    // Over an existing result, without --force.
    refused(meta_train(&priors, &[]), "--force");
    refused(
        pacoh(&["gen-data", "sinusoid", "--out", s(&data)]),
        "--force",
    );
    refused(
        pacoh(&["build-image", "--random", "--out", s(&priors)]),
        "--force",
    );
    // Into a folder that does not exist, or onto a folder: refused before the work.
    let missing = d.join("no/such/priors.pacoh");
    refused(meta_train(&missing, &[]), "folder does not exist");
    refused(meta_train(&data, &[]), "is a folder");
    assert!(!d.join("no").exists());
    // With --force the result is replaced (the same seed: the same bytes).
    ok(&meta_train(&priors, &["--force"]));
    assert_eq!(snapshot(d), before);
}

#[test]
fn a_closed_standard_output_ends_the_program_quietly() {
    let dir = tempfile::tempdir().unwrap();
    let img = dir.path().join("car.img");
    ok(&pacoh(&["build-image", "--random", "--out", s(&img)]));
    // A pipe whose reader is gone before the program writes: every write fails with EPIPE.
    let o = pacoh_tests::hostile::run_with_closed_stdout(
        Path::new(env!("CARGO_BIN_EXE_pacoh")),
        &["inspect", s(&img)],
    );
    assert_eq!(o.status.code(), Some(141), "{o:?}");
    assert!(
        o.stderr.is_empty(),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn a_bare_pacoh_prints_its_help() {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_pacoh"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("meta-train") && err.contains("experiment"),
        "{err}"
    );
}

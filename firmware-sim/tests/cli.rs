//! `firmware-sim`'s writing commands follow the output rule: an earlier collection is not overwritten
//! without `--force`, a setting named twice is refused (it would write one file while saying two), and the
//! refusals change no file.

use std::process::{Command, Output};

fn fsim(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_firmware-sim"))
        .args(args)
        .output()
        .unwrap()
}

fn one_error_line(o: &Output) -> String {
    assert!(!o.status.success(), "should have failed: {o:?}");
    let err = String::from_utf8(o.stderr.clone()).unwrap();
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.starts_with("error: "), "{err}");
    err
}

#[test]
fn collect_never_overwrites_a_collection_silently() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("logs");
    let out_s = out.to_str().unwrap();
    let collect = |setting: &str, extra: &[&str]| {
        let mut args = vec!["collect", "--plant", "pendulum", "--setting", setting];
        args.extend(["--episodes", "1", "--max-steps", "5", "--out", out_s]);
        args.extend_from_slice(extra);
        fsim(&args)
    };
    assert!(collect("default", &[]).status.success());
    let log = out.join("default.pcohlog");
    let before = std::fs::read(&log).unwrap();
    let e = one_error_line(&collect("default", &[]));
    assert!(e.contains("--force"), "{e}");
    let e = one_error_line(&collect("random-1,random-1", &[]));
    assert!(e.contains("twice"), "{e}");
    // Into a new folder too.
    let fresh = dir.path().join("fresh");
    let o = fsim(&[
        "collect",
        "--plant",
        "pendulum",
        "--setting",
        "random-1,random-1",
        "--episodes",
        "1",
        "--out",
        fresh.to_str().unwrap(),
    ]);
    assert!(one_error_line(&o).contains("twice"));
    assert!(!fresh.exists());
    assert!(!out.join("random-1.pcohlog").exists());
    assert_eq!(std::fs::read(&log).unwrap(), before);
    assert!(
        collect("default", &["--force", "--seed", "3"])
            .status
            .success()
    );
    assert_ne!(std::fs::read(&log).unwrap(), before, "--force replaces it");
}

#[test]
fn a_closed_standard_output_ends_the_program_quietly_and_usage_errors_are_one_line() {
    let o = pacoh_tests::hostile::run_with_closed_stdout(
        std::path::Path::new(env!("CARGO_BIN_EXE_firmware-sim")),
        &["plants"],
    );
    assert_eq!(o.status.code(), Some(141), "{o:?}");
    assert!(
        o.stderr.is_empty(),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let o = fsim(&["collect", "--episodes", "many"]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8(o.stderr).unwrap();
    assert_eq!(err.lines().count(), 1, "{err}");
}

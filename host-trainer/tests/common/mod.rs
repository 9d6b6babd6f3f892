//! Helpers shared by the tests that run the `pacoh` binary.
#![allow(dead_code)]

use std::path::Path;
use std::process::{Command, Output};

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

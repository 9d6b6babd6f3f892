//! The hostile-input harness: runs a binary's subcommands with generated bad arguments and bad files, and
//! checks what a user must be able to rely on whatever they type:
//!
//! - no panic and no abort (a Rust panic exits 101; an abort or a hang is killed by a signal or the timeout);
//! - a failure is one line on stderr and a non-zero status (`error: …`, status 1; usage errors status 2);
//! - no file that existed before the run is changed by it (inputs and earlier results alike).
//!
//! Each binary's test (`host-trainer/tests/hostile.rs`, `firmware-sim/tests/hostile.rs`) describes its
//! subcommands as [`Template`]s of valid arguments; the harness replaces each argument in turn by every one
//! of [`BAD_VALUES`] or [`BAD_FILES`], then random pairs of such changes (proptest).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use proptest::prelude::*;

/// One subcommand with valid arguments: words are used as they are, except `{NAME}`, replaced by the path of
/// the fixture file `NAME` in the work folder (see [`Workdir`]), and `[NAME]`, an output, replaced by a name
/// of its own for every case.
#[derive(Clone, Debug)]
pub struct Template {
    /// The arguments.
    pub args: &'static [&'static str],
    /// Whether these arguments, unchanged, succeed (checked first: the mutations start from valid runs;
    /// the serial commands without a car fail by design).
    pub valid: bool,
}

/// A bad value for an option.
pub const BAD_VALUES: &[&str] = &[
    "0",
    "-1",
    "-0.0",
    "nan",
    "NaN",
    "inf",
    "-inf",
    "1e400",
    "18446744073709551615",
    "4294967296",
    "99999999999999999999999",
    "",
    " ",
    "x",
    "car,car",
    "\u{feff}1",
    "../",
    "/",
];

/// A bad file put where a file is expected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BadFile {
    /// A path that does not exist.
    Missing,
    /// A folder.
    Folder,
    /// An empty file.
    Empty,
    /// The first half of a valid fixture file.
    Truncated,
    /// A valid fixture file with one byte flipped.
    Flipped,
    /// Another fixture file (another kind).
    WrongKind,
    /// A CSV file with 200 columns.
    Wide,
    /// A CSV file with a byte-order mark and CRLF line ends.
    BomCrlf,
    /// A folder holding two identical copies of a fixture file.
    Duplicated,
    /// A 1 MB line of one field.
    HugeField,
}

/// Every bad file.
pub const BAD_FILES: &[BadFile] = &[
    BadFile::Missing,
    BadFile::Folder,
    BadFile::Empty,
    BadFile::Truncated,
    BadFile::Flipped,
    BadFile::WrongKind,
    BadFile::Wide,
    BadFile::BomCrlf,
    BadFile::Duplicated,
    BadFile::HugeField,
];

/// What to change in a template.
#[derive(Clone, Debug)]
pub enum Mutation {
    /// Replace the value after the option at this index (or the argument itself if it is not an option).
    Value(usize, &'static str),
    /// Replace the file argument at this index by a bad file.
    File(usize, BadFile),
    /// Add an unknown option.
    UnknownFlag,
    /// Drop the argument at this index.
    Drop(usize),
}

/// A work folder with fixture files made by the binary's test; the bad files are made beside them.
pub struct Workdir {
    /// The folder.
    pub dir: PathBuf,
    /// The fixture files, by name.
    pub files: Vec<(&'static str, PathBuf)>,
}

impl Workdir {
    fn fixture(&self, name: &str) -> &Path {
        self.files
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, p)| p.as_path())
            .unwrap_or_else(|| panic!("no fixture {name}"))
    }

    /// Makes the bad file `kind` standing in for the fixture `name` at argument `at` of case `case`; its path.
    fn bad_file(&self, kind: BadFile, name: &str, case: u64, at: usize) -> PathBuf {
        let p = self.dir.join(format!("bad-{case}-{at}"));
        let src = self.fixture(name);
        let bytes = || std::fs::read(src).unwrap_or_default();
        match kind {
            BadFile::Missing => return p.join("missing"),
            BadFile::Folder => std::fs::create_dir_all(&p).unwrap(),
            BadFile::Empty => std::fs::write(&p, b"").unwrap(),
            BadFile::Truncated => {
                let b = bytes();
                std::fs::write(&p, &b[..b.len() / 2]).unwrap()
            }
            BadFile::Flipped => {
                let mut b = bytes();
                if !b.is_empty() {
                    let i = (case as usize * 7919) % b.len();
                    b[i] ^= 0x5a;
                }
                std::fs::write(&p, b).unwrap()
            }
            BadFile::WrongKind => {
                let other = self
                    .files
                    .iter()
                    .map(|(_, f)| f)
                    .find(|f| f.as_path() != src && f.is_file())
                    .unwrap_or(&self.files[0].1);
                std::fs::copy(other, &p).unwrap_or_default();
            }
            BadFile::Wide => {
                let head: Vec<String> = (0..199).map(|i| format!("x{i}")).collect();
                let row = vec!["1"; 199].join(",");
                let text = format!("task,{},y\n0,{row},2\n", head.join(","));
                std::fs::write(&p, text).unwrap()
            }
            BadFile::BomCrlf => {
                let text = String::from_utf8_lossy(&bytes()).replace('\n', "\r\n");
                std::fs::write(&p, format!("\u{feff}{text}")).unwrap()
            }
            BadFile::Duplicated => {
                std::fs::create_dir_all(&p).unwrap();
                let ext = src
                    .extension()
                    .map_or(String::new(), |e| format!(".{}", e.to_string_lossy()));
                for n in ["a", "b"] {
                    std::fs::write(p.join(format!("{n}{ext}")), bytes()).unwrap();
                }
            }
            BadFile::HugeField => {
                let text = format!("task,x,y\n0,{},1\n", "9".repeat(1 << 20));
                std::fs::write(&p, text).unwrap()
            }
        }
        p
    }
}

/// The positions of `args` that hold values: after an option, or positional words, except the subcommand
/// (and its sub-subcommand) and file fixtures.
fn value_spots(args: &[&str]) -> Vec<usize> {
    (1..args.len())
        .filter(|&k| {
            let a = args[k];
            !a.starts_with("--") && !a.starts_with('{') && (args[k - 1].starts_with("--") || k > 1)
        })
        .collect()
}

/// The positions of `args` that name fixture files.
fn file_spots(args: &[&str]) -> Vec<usize> {
    (0..args.len())
        .filter(|&k| args[k].starts_with('{'))
        .collect()
}

/// Every single mutation of `template`: each value spot with each bad value, each file with each bad file,
/// an unknown option, each argument dropped.
pub fn single_mutations(template: &Template) -> Vec<Mutation> {
    let mut all = Vec::new();
    for i in 0..value_spots(template.args).len() {
        all.extend(BAD_VALUES.iter().map(|&v| Mutation::Value(i, v)));
    }
    for i in 0..file_spots(template.args).len() {
        all.extend(BAD_FILES.iter().map(|&f| Mutation::File(i, f)));
    }
    all.push(Mutation::UnknownFlag);
    all.extend((0..template.args.len().saturating_sub(1)).map(Mutation::Drop));
    all
}

/// `words` (placeholders kept) after `mutation`: a bad file replaces a `{NAME}` by its path.
fn mutate(work: &Workdir, words: &[String], mutation: &Mutation, case: u64) -> Vec<String> {
    let mut args = words.to_vec();
    let refs: Vec<&str> = words.iter().map(String::as_str).collect();
    let n = args.len();
    match *mutation {
        Mutation::Value(i, v) => {
            // The values of options and the positional words (not the subcommand, not file fixtures).
            let spots = value_spots(&refs);
            if let Some(&at) = spots.get(i % spots.len().max(1)) {
                args[at] = v.to_string();
            }
        }
        Mutation::File(i, kind) => {
            let files = file_spots(&refs);
            if let Some(&k) = files.get(i % files.len().max(1)) {
                let name = refs[k].trim_matches(|c| c == '{' || c == '}');
                args[k] = work.bad_file(kind, name, case, k).display().to_string();
            }
        }
        Mutation::UnknownFlag => args.push("--no-such-option".into()),
        Mutation::Drop(i) => {
            // Never the subcommand itself (the first word).
            if n > 1 {
                args.remove(1 + i % (n - 1));
            }
        }
    }
    args
}

/// `words` with the placeholders filled: fixtures by their paths, outputs by names of case `case`.
fn fill(work: &Workdir, words: &[String], case: u64) -> Vec<String> {
    words
        .iter()
        .map(|a| {
            if let Some(name) = a.strip_prefix('{').and_then(|s| s.strip_suffix('}')) {
                return work.fixture(name).display().to_string();
            }
            // An output: a fresh name for every case, so that no case is refused only because an earlier
            // one wrote there (the refusal of existing results has its own tests).
            match a.strip_prefix('[').and_then(|s| s.strip_suffix(']')) {
                Some(name) => format!("case{case}-{name}"),
                None => a.clone(),
            }
        })
        .collect()
}

/// The arguments of `template` after `mutations` (in order), for case number `case`.
fn arguments(
    work: &Workdir,
    template: &Template,
    mutations: &[&Mutation],
    case: u64,
) -> Vec<String> {
    let mut words: Vec<String> = template.args.iter().map(|a| a.to_string()).collect();
    for m in mutations {
        words = mutate(work, &words, m, case);
    }
    fill(work, &words, case)
}

/// Every file below `dir` and its bytes.
fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if let Ok(b) = std::fs::read(&p) {
                out.push((p, b));
            }
        }
    }
    out.sort();
    out
}

/// Runs `bin` with `args` in `dir` (killed after `limit`) and checks the promises of the module docs.
pub fn check_run(bin: &Path, dir: &Path, args: &[String], limit: Duration) -> Result<(), String> {
    let before = snapshot(dir);
    let mut child = Command::new(bin)
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .env("RUST_BACKTRACE", "0")
        .spawn()
        .map_err(|e| e.to_string())?;
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().map_err(|e| e.to_string())? {
            break s;
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            return Err(format!("{args:?}: no end within {limit:?} (a hang)"));
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let mut stderr = String::new();
    if let Some(mut e) = child.stderr.take() {
        let _ = std::io::Read::read_to_string(&mut e, &mut stderr);
    }
    let code = status
        .code()
        .ok_or_else(|| format!("{args:?}: killed by a signal (an abort?): {stderr}"))?;
    if code == 101 || stderr.contains("panicked") {
        return Err(format!("{args:?}: panicked: {stderr}"));
    }
    if code != 0 {
        let lines = stderr.lines().count();
        if lines != 1 || !(code == 2 || stderr.starts_with("error: ")) {
            return Err(format!(
                "{args:?}: status {code} with {lines} lines on stderr: {stderr}"
            ));
        }
    }
    let after = snapshot(dir);
    for (p, b) in &before {
        match after.iter().find(|(q, _)| q == p) {
            Some((_, b2)) if b2 == b => {}
            Some(_) => return Err(format!("{args:?}: changed {}", p.display())),
            None => return Err(format!("{args:?}: removed {}", p.display())),
        }
    }
    Ok(())
}

/// Runs `bin` with `args` whose standard output is a pipe without a reader (closed before the program
/// writes): what `pacoh status | head -0` does to it.
pub fn run_with_closed_stdout(bin: &Path, args: &[&str]) -> std::process::Output {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    Command::new(bin)
        .args(args)
        .stdout(writer)
        .output()
        .unwrap()
}

/// A mutation for a template of `n` arguments.
pub fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        4 => (0usize..64, proptest::sample::select(BAD_VALUES)).prop_map(|(i, v)| Mutation::Value(i, v)),
        4 => (0usize..8, proptest::sample::select(BAD_FILES)).prop_map(|(i, f)| Mutation::File(i, f)),
        1 => Just(Mutation::UnknownFlag),
        1 => (0usize..64).prop_map(Mutation::Drop),
    ]
}

/// Checks the binary `bin` in `work`: every template as given (valid or not, as it says), every single
/// mutation of every template, then `cases` random pairs of mutations (proptest; `PACOH_HOSTILE_CASES`
/// overrides the count).
pub fn run_suite(bin: &Path, work: &Workdir, templates: &[Template], cases: u32) {
    let cases = std::env::var("PACOH_HOSTILE_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(cases);
    for (i, t) in templates.iter().enumerate() {
        let args = arguments(work, t, &[], 0);
        let args = &args[..];
        let status = Command::new(bin)
            .args(args)
            .current_dir(&work.dir)
            .stdout(Stdio::null())
            .output()
            .map(|o| {
                (
                    o.status.success(),
                    String::from_utf8_lossy(&o.stderr).into_owned(),
                )
            });
        let (ok, err) = status.unwrap_or((false, "cannot run".into()));
        assert_eq!(ok, t.valid, "template {i} {args:?}: {err}");
    }
    let mut case = 0u64;
    for t in templates {
        for m in single_mutations(t) {
            case += 1;
            let args = arguments(work, t, &[&m], case);
            if let Err(e) = check_run(bin, &work.dir, &args, Duration::from_secs(60)) {
                panic!("{e}");
            }
        }
    }
    let counter = std::sync::atomic::AtomicU64::new(case);
    let cfg = ProptestConfig {
        cases,
        failure_persistence: None,
        ..ProptestConfig::default()
    };
    proptest!(cfg, |(t in 0..templates.len(), m in mutation(), m2 in mutation())| {
        let case = counter.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        // Two mutations: the second on what the first left (placeholders kept, so both may be bad files).
        let args = arguments(work, &templates[t], &[&m, &m2], case);
        let r = check_run(bin, &work.dir, &args, Duration::from_secs(60));
        prop_assert!(r.is_ok(), "{}", r.unwrap_err());
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sh(dir: &Path, script: &str, limit: u64) -> Result<(), String> {
        let args = ["-c".to_string(), script.to_string()];
        check_run(
            Path::new("/bin/sh"),
            dir,
            &args,
            Duration::from_millis(limit),
        )
    }

    #[test]
    fn the_checks_catch_what_they_promise_to() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::write(d.join("input.csv"), "x").unwrap();
        assert!(sh(d, "exit 0", 5000).is_ok());
        assert!(sh(d, "echo 'error: bad input' >&2; exit 1", 5000).is_ok());
        assert!(
            sh(d, "echo 'bad' >&2; exit 2", 5000).is_ok(),
            "a usage error"
        );
        assert!(
            sh(d, "echo new > out.txt", 5000).is_ok(),
            "a new file is fine"
        );
        let bad = [
            ("exit 101", "panicked"),
            (
                "echo \"thread 'main' panicked at x\" >&2; exit 1",
                "panicked",
            ),
            ("printf 'error: a\\nb\\n' >&2; exit 1", "lines"),
            ("exit 1", "lines"),
            ("kill -ABRT $$", "signal"),
            ("sleep 5", "hang"),
            ("echo y > input.csv", "changed"),
            ("rm input.csv", "removed"),
        ];
        for (script, want) in bad {
            let e = sh(d, script, 300).unwrap_err();
            assert!(e.contains(want), "{script}: {e}");
            std::fs::write(d.join("input.csv"), "x").unwrap();
        }
    }
}

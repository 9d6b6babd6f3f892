//! Files and the terminal on the host (feature `std`): the one rule every command that writes follows,
//! atomic writes, reads that name the file, and the binaries' conventions for errors (one line, a quiet end
//! on a closed pipe). Both host binaries (`pacoh`, `firmware-sim`) and the learning library use this
//! module.
//!
//! The rule ([`OutputRule`]): a command never writes over one of its own inputs, never over an existing
//! result unless told to (`--force`), and learns before it starts working whether it can write where it was
//! asked (the folder exists, the path is not a folder). Writes are atomic ([`write_atomically`]): a
//! temporary file beside the target, synced, then renamed over it, so that a kill or a full disk never
//! leaves a half-written result under the final name.

use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// Why an output was refused.
#[derive(Debug)]
#[non_exhaustive]
pub enum OutputError {
    /// The output is one of the command's inputs, or a file inside an input folder.
    IsInput {
        /// The output.
        output: PathBuf,
        /// The input it would replace.
        input: PathBuf,
    },
    /// A result is already there and `--force` was not given.
    Exists {
        /// The output.
        output: PathBuf,
    },
    /// The output is a folder where a file is wanted, or a file where a folder is wanted.
    WrongKind {
        /// The output.
        output: PathBuf,
        /// Whether a folder was wanted.
        want_folder: bool,
    },
    /// The folder the output would go into does not exist.
    NoFolder {
        /// The output.
        output: PathBuf,
    },
    /// Two outputs of one command are the same file.
    Twice {
        /// The output.
        output: PathBuf,
    },
}

impl core::fmt::Display for OutputError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            OutputError::IsInput { output, input } => write!(
                f,
                "refusing to write {}: it is one of this command's inputs ({})",
                output.display(),
                input.display()
            ),
            OutputError::Exists { output } => write!(
                f,
                "{} already exists; pass --force to replace it",
                output.display()
            ),
            OutputError::WrongKind {
                output,
                want_folder: true,
            } => write!(f, "{} is a file, not a folder", output.display()),
            OutputError::WrongKind { output, .. } => {
                write!(f, "{} is a folder, not a file", output.display())
            }
            OutputError::NoFolder { output } => write!(
                f,
                "cannot write {}: its folder does not exist",
                output.display()
            ),
            OutputError::Twice { output } => {
                write!(f, "{} would be written twice", output.display())
            }
        }
    }
}

impl std::error::Error for OutputError {}

/// The inputs of one command and whether it may replace existing results: check every output with it before
/// the work starts.
///
/// ```
/// # let dir = std::env::temp_dir().join(format!("pacoh-rule-doc-{}", std::process::id()));
/// # std::fs::create_dir_all(&dir).unwrap();
/// use pacoh_core::files::OutputRule;
/// let data = dir.join("x.csv");
/// std::fs::write(&data, "task,x,y\n").unwrap();
/// let rule = OutputRule::new([&data], false);
/// assert!(rule.file(&data).is_err()); // an input
/// assert!(rule.file(&dir.join("priors.pacoh")).is_ok()); // a new file in an existing folder
/// assert!(rule.file(&dir.join("missing/priors.pacoh")).is_err()); // no such folder
/// # std::fs::remove_dir_all(&dir).unwrap();
/// ```
#[derive(Clone, Debug)]
pub struct OutputRule {
    /// The inputs that exist, as canonical paths (a folder stands for every file below it).
    inputs: Vec<PathBuf>,
    force: bool,
}

impl OutputRule {
    /// The rule for a command that reads `inputs` (files or folders; those that do not exist are left out)
    /// and may replace existing results when `force`.
    pub fn new<P: AsRef<Path>>(inputs: impl IntoIterator<Item = P>, force: bool) -> Self {
        Self {
            inputs: inputs
                .into_iter()
                .filter_map(|p| p.as_ref().canonicalize().ok())
                .collect(),
            force,
        }
    }

    /// The input that `path` (existing) is, or lies inside.
    fn input_of(&self, path: &Path) -> Option<&Path> {
        let c = path.canonicalize().ok()?;
        self.inputs
            .iter()
            .find(|i| c == **i || c.starts_with(i))
            .map(PathBuf::as_path)
    }

    /// Checks that the file `out` may be written: its folder exists, it is not a folder, not an input, and
    /// not an existing result (unless `force`).
    pub fn file(&self, out: &Path) -> Result<(), OutputError> {
        let owned = || out.to_path_buf();
        if out.is_dir() {
            return Err(OutputError::WrongKind {
                output: owned(),
                want_folder: false,
            });
        }
        let folder = match out.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        if !folder.is_dir() || out.file_name().is_none() {
            return Err(OutputError::NoFolder { output: owned() });
        }
        if out.exists() {
            if let Some(input) = self.input_of(out) {
                return Err(OutputError::IsInput {
                    output: owned(),
                    input: input.to_path_buf(),
                });
            }
            if !self.force {
                return Err(OutputError::Exists { output: owned() });
            }
        }
        Ok(())
    }

    /// Checks that `files` (distinct names) may be written into the folder `dir`, which is created if it
    /// does not exist (its parent must).
    pub fn files_in(&self, dir: &Path, files: &[&str]) -> Result<(), OutputError> {
        if let Some((_, name)) = files
            .iter()
            .enumerate()
            .find(|(i, name)| files.iter().take(*i).any(|f| f == *name))
        {
            return Err(OutputError::Twice {
                output: dir.join(name),
            });
        }
        if dir.exists() && !dir.is_dir() {
            return Err(OutputError::WrongKind {
                output: dir.to_path_buf(),
                want_folder: true,
            });
        }
        if !dir.exists() {
            return match dir.parent() {
                Some(p) if !p.as_os_str().is_empty() && !p.is_dir() => Err(OutputError::NoFolder {
                    output: dir.to_path_buf(),
                }),
                _ => Ok(()),
            };
        }
        for name in files {
            self.file(&dir.join(name))?;
        }
        Ok(())
    }
}

/// Writes the file `path` atomically with `write`: into a temporary file beside it, synced, then renamed
/// over it; on any failure the temporary file is removed and `path` is untouched.
pub fn write_atomically_with(
    path: &Path,
    write: impl FnOnce(&mut io::BufWriter<std::fs::File>) -> io::Result<()>,
) -> io::Result<()> {
    let name = path.file_name().ok_or_else(|| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("{} is not a file path", path.display()),
        )
    })?;
    // One temporary name per process: two processes writing one file never share (and tear) a temporary.
    let tmp = path.with_file_name(format!(
        ".{}.{}.tmp",
        name.to_string_lossy(),
        std::process::id()
    ));
    let context = |what: &str, p: &Path, e: io::Error| {
        io::Error::new(e.kind(), format!("cannot {what} {}: {e}", p.display()))
    };
    let written = std::fs::File::create(&tmp).and_then(|f| {
        let mut w = io::BufWriter::new(f);
        write(&mut w)?;
        w.flush()?;
        // Synced before the rename, so that a crash right after cannot leave an empty file under the name.
        w.get_ref().sync_all()
    });
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(context("write", path, e));
    }
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        context("move into place", path, e)
    })
}

/// Writes `bytes` to `path` atomically (see [`write_atomically_with`]).
pub fn write_atomically(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_atomically_with(path, |w| w.write_all(bytes))
}

/// What taking an exclusive `flock` on a file gave ([`try_lock`]).
pub enum Locked {
    /// The lock is held while this file stays open; the kernel releases it when the process ends,
    /// however it ends.
    Held(std::fs::File),
    /// Another open file (of this process or another) holds it.
    Busy,
    /// The file system has no locks (the error); the file, unlocked.
    Unsupported(std::fs::File, io::Error),
}

/// Opens (creating) `path` and tries to take its exclusive `flock` without waiting. Keep the file of
/// [`Locked::Held`] open for as long as the lock is meant to last, and do not delete a lock file that
/// another process may have open (it would lock the deleted file).
pub fn try_lock(path: &Path) -> io::Result<Locked> {
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .read(true)
        .write(true)
        .open(path)?;
    Ok(match f.try_lock() {
        Ok(()) => Locked::Held(f),
        Err(std::fs::TryLockError::WouldBlock) => Locked::Busy,
        Err(std::fs::TryLockError::Error(e)) => Locked::Unsupported(f, e),
    })
}

/// `path` with `suffix` appended to its file name (`priors.pacoh` → `priors.pacoh.config.toml`): where a
/// result's companions (its resolved configuration, its source, its checkpoints) go.
pub fn sibling(path: &Path, suffix: &str) -> PathBuf {
    let mut name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(suffix);
    path.with_file_name(name)
}

/// Reads a whole file, naming the path in the error.
pub fn read_file(path: &Path) -> io::Result<Vec<u8>> {
    std::fs::read(path)
        .map_err(|e| io::Error::new(e.kind(), format!("cannot read {}: {e}", path.display())))
}

/// The exit status of a program whose standard output was closed under it: 128 + SIGPIPE, as a C program
/// killed by the signal reports.
pub const BROKEN_PIPE_STATUS: u8 = 141;

/// Whether `err` (or an error it was caused by) is a closed pipe.
pub fn is_broken_pipe(err: &(dyn std::error::Error + 'static)) -> bool {
    let mut e = Some(err);
    while let Some(cur) = e {
        if cur
            .downcast_ref::<io::Error>()
            .is_some_and(|io| io.kind() == io::ErrorKind::BrokenPipe)
        {
            return true;
        }
        e = cur.source();
    }
    false
}

/// Makes `println!` on a closed standard output (`pacoh status | head -1`) end the program quietly with
/// [`BROKEN_PIPE_STATUS`] instead of a panic. Call it first in `main`.
pub fn exit_quietly_on_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let payload = info.payload();
        let msg = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied())
            .unwrap_or("");
        if msg.starts_with("failed printing to std") && msg.contains("Broken pipe") {
            std::process::exit(i32::from(BROKEN_PIPE_STATUS));
        }
        default(info);
    }));
}

/// `value` as an error message quotes it: whole up to 40 characters, otherwise its start, an ellipsis and
/// its length (a 10 MB field is not echoed back).
pub fn shorten(value: &str) -> String {
    const MAX: usize = 40;
    match value.char_indices().nth(MAX) {
        None => value.to_string(),
        Some((at, _)) => format!("{}… ({} bytes)", &value[..at], value.len()),
    }
}

/// The one line a usage error is reported as: the message before the usage block, joined, with a pointer
/// to `--help`.
pub fn usage_line(rendered: &str) -> String {
    let msg: Vec<&str> = rendered
        .lines()
        .take_while(|l| !l.starts_with("Usage:"))
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    format!("{} (see --help)", msg.join(" "))
}

/// Reports a failed command the way both binaries do and returns its exit status: nothing and
/// [`BROKEN_PIPE_STATUS`] for a closed pipe, otherwise `error: {message}` as one line on stderr and 1.
pub fn report_failure(err: &(dyn std::error::Error + 'static), message: &str) -> u8 {
    if is_broken_pipe(err) {
        return BROKEN_PIPE_STATUS;
    }
    let one_line: String = message.lines().collect::<Vec<_>>().join("; ");
    eprintln!("error: {one_line}");
    1
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("pacoh-files-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn inputs_existing_results_folders_and_missing_folders_are_refused() {
        let d = dir("rule");
        let (data, logs) = (d.join("x.csv"), d.join("logs"));
        std::fs::write(&data, "a").unwrap();
        std::fs::create_dir_all(&logs).unwrap();
        std::fs::write(logs.join("car.pcohlog"), "b").unwrap();
        let old = d.join("old.pacoh");
        std::fs::write(&old, "c").unwrap();
        for force in [false, true] {
            let rule = OutputRule::new([&data, &logs, &d.join("absent.csv")], force);
            let kind = |p: &Path| rule.file(p).map_err(|e| e.to_string());
            assert!(kind(&data).unwrap_err().contains("inputs"));
            // The same file by another path, and a file inside an input folder.
            assert!(
                kind(&d.join("logs/../x.csv"))
                    .unwrap_err()
                    .contains("inputs")
            );
            assert!(
                kind(&logs.join("car.pcohlog"))
                    .unwrap_err()
                    .contains("inputs")
            );
            assert!(kind(&logs).unwrap_err().contains("folder"));
            assert!(
                kind(&d.join("no/such/p.pacoh"))
                    .unwrap_err()
                    .contains("folder")
            );
            assert_eq!(kind(&old).is_ok(), force);
            assert!(kind(&d.join("new.pacoh")).is_ok());
            assert!(
                kind(&logs.join("new.pacoh")).is_ok(),
                "a new file beside inputs"
            );
        }
        let rule = OutputRule::new([&data], false);
        assert!(rule.files_in(&data, &["a"]).is_err(), "a file as a folder");
        assert!(rule.files_in(&d.join("fresh"), &["a", "b"]).is_ok());
        assert!(rule.files_in(&d.join("no/such"), &["a"]).is_err());
        assert!(rule.files_in(&logs, &["car.pcohlog"]).is_err());
        assert!(rule.files_in(&d, &["n.pcohlog", "n.pcohlog"]).is_err());
        assert!(
            rule.files_in(&d.join("new"), &["n.pcohlog", "n.pcohlog"])
                .is_err(),
            "a new folder too"
        );
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_failed_atomic_write_leaves_the_old_file_and_no_temporary() {
        let d = dir("atomic");
        let p = d.join("out.bin");
        write_atomically(&p, b"old").unwrap();
        let e = write_atomically_with(&p, |w| {
            w.write_all(b"half")?;
            Err(io::Error::other("disk full"))
        })
        .unwrap_err();
        assert!(e.to_string().contains("disk full"), "{e}");
        assert_eq!(std::fs::read(&p).unwrap(), b"old");
        assert_eq!(std::fs::read_dir(&d).unwrap().count(), 1);
        write_atomically(&p, b"new").unwrap();
        assert_eq!(read_file(&p).unwrap(), b"new");
        assert!(
            read_file(&d.join("none"))
                .unwrap_err()
                .to_string()
                .contains("none")
        );
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn long_values_are_cut_short_values_kept() {
        assert_eq!(shorten("1.5e3"), "1.5e3");
        let long = "é".repeat(5_000_000);
        let s = shorten(&long);
        assert!(
            s.chars().count() < 70 && s.ends_with("(10000000 bytes)"),
            "{s}"
        );
    }

    #[test]
    fn broken_pipes_are_found_through_the_causes() {
        let pipe = io::Error::from(io::ErrorKind::BrokenPipe);
        assert!(is_broken_pipe(&pipe));
        let wrapped = io::Error::other(OutputError::Exists {
            output: PathBuf::from("x"),
        });
        assert!(!is_broken_pipe(&wrapped));
    }
}

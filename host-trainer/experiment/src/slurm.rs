//! Slurm job arrays as `pacoh sweep slurm` and `pacoh gp-benchmark --slurm` write and submit them: the
//! options both take, the `#SBATCH` header, the split of long arrays below the cluster's `MaxArraySize`,
//! the binary pinned into the results folder, `sbatch` itself, the record of what was submitted
//! (`slurm/submitted.toml`), and the refusal to submit again while an earlier submission is queued.
//!
//! Each caller decides what one array task runs and which jobs still need to run; this module only turns
//! lists of array indices into scripts and job ids.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use pacoh_core::files::write_atomically;

/// The Slurm options of `pacoh sweep slurm` and of `pacoh gp-benchmark --slurm`.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct SlurmOptions {
    /// Partition (`sbatch --partition`).
    #[arg(long)]
    pub partition: Option<String>,
    /// Time limit per job (`sbatch --time`, e.g. `2:00:00`).
    #[arg(long)]
    pub time: Option<String>,
    /// CPUs per job (`sbatch --cpus-per-task`; each job's thread count) [default: 1].
    #[arg(long)]
    pub cpus_per_task: Option<usize>,
    /// Memory per job (`sbatch --mem`, e.g. `4G`).
    #[arg(long)]
    pub mem: Option<String>,
    /// Account (`sbatch --account`).
    #[arg(long)]
    pub account: Option<String>,
    /// At most this many tasks of each array at once (`--array=…%N`; jobs split into several arrays by
    /// --max-array-size run up to N per array).
    #[arg(long)]
    pub throttle: Option<usize>,
    /// The cluster's `MaxArraySize`: array indices stay below it [default: 1001].
    #[arg(long)]
    pub max_array_size: Option<usize>,
    /// The `pacoh` binary the jobs run, as it is (default: this one, copied into the folder's bin/pacoh);
    /// it must run on the compute nodes (see docs/sweeps.md on the instruction set).
    #[arg(long)]
    pub pacoh: Option<PathBuf>,
    /// Submit the scripts (otherwise they are only written, and the `sbatch` lines printed).
    #[arg(long)]
    pub submit: bool,
}

impl SlurmOptions {
    /// CPUs per job (default 1).
    pub fn cpus(&self) -> usize {
        self.cpus_per_task.unwrap_or(1)
    }

    /// The cluster's `MaxArraySize` (default 1001, Slurm's).
    pub fn max_array(&self) -> usize {
        self.max_array_size.unwrap_or(1001)
    }

    /// The flags given (`pacoh gp-benchmark` refuses them without `--slurm`).
    pub fn given(&self) -> Vec<&'static str> {
        let Self {
            partition,
            time,
            cpus_per_task,
            mem,
            account,
            throttle,
            max_array_size,
            pacoh,
            submit,
        } = self;
        [
            ("--partition", partition.is_some()),
            ("--time", time.is_some()),
            ("--cpus-per-task", cpus_per_task.is_some()),
            ("--mem", mem.is_some()),
            ("--account", account.is_some()),
            ("--throttle", throttle.is_some()),
            ("--max-array-size", max_array_size.is_some()),
            ("--pacoh", pacoh.is_some()),
            ("--submit", *submit),
        ]
        .into_iter()
        .filter_map(|(flag, given)| given.then_some(flag))
        .collect()
    }

    /// Refuses counts of zero.
    pub fn check(&self) -> Result<()> {
        if [self.cpus_per_task, self.throttle, self.max_array_size].contains(&Some(0)) {
            bail!("--max-array-size, --cpus-per-task and --throttle must be at least 1");
        }
        Ok(())
    }

    /// `--array=…` of `indices` with the throttle (`1-4,7%2`).
    pub fn array_spec(&self, indices: &[usize]) -> String {
        let throttle = self.throttle.map_or(String::new(), |t| format!("%{t}"));
        format!("{}{throttle}", ranges(indices))
    }
    /// The resources these options give a job.
    pub fn resources(&self) -> Resources<'_> {
        Resources {
            time: self.time.as_deref(),
            mem: self.mem.as_deref(),
            cpus: self.cpus(),
        }
    }

    /// The `#!` and `#SBATCH` lines of a script named `name` whose output goes to `log` (a Slurm file-name
    /// pattern) in the folder `logs`.
    pub fn header(
        &self,
        name: &str,
        (logs, log): (&Path, &str),
        r: &Resources<'_>,
    ) -> Result<String> {
        // a `%` in the folder would read as a file-name pattern: written `%%`
        let output = format!("{}/{log}", logs.display().to_string().replace('%', "%%"));
        let mut s = format!(
            "#!/bin/bash\n#SBATCH --job-name={}\n#SBATCH --output={}\n#SBATCH --cpus-per-task={}\n",
            sbatch_value(name)?,
            sbatch_value(&output)?,
            r.cpus
        );
        for (flag, v) in [
            ("partition", self.partition.as_deref()),
            ("time", r.time),
            ("mem", r.mem),
            ("account", self.account.as_deref()),
        ] {
            if let Some(v) = v {
                s.push_str(&format!("#SBATCH --{flag}={}\n", sbatch_value(v)?));
            }
        }
        Ok(s)
    }

    /// The script of a one-CPU job named `name`, logging to `log` in `logs`, that runs `command` (the
    /// merge or report after the arrays).
    pub fn final_job(
        &self,
        (name, (logs, log)): (&str, (&Path, &str)),
        command: &str,
    ) -> Result<String> {
        let one = Resources {
            cpus: 1,
            ..self.resources()
        };
        let mut s = self.header(name, (logs, log), &one)?;
        s.push_str(&format!("set -euo pipefail\nexec {command}\n"));
        Ok(s)
    }

    /// The binary the scripts run: `--pacoh` as given, or this one pinned into `dir/bin/pacoh`.
    pub fn binary(&self, dir: &Path) -> Result<PathBuf> {
        match &self.pacoh {
            Some(p) => absolute(p),
            None => pinned_binary(dir),
        }
    }

    /// The script of one array named `name` over `arr`'s rows (a row per task): its header, then the
    /// task's command, `command` followed by the row (`"$((SLURM_ARRAY_TASK_ID + offset))"`).
    pub fn array_script(
        &self,
        name: &str,
        logs: &Path,
        r: &Resources<'_>,
        (arr, row): (&Array, &str),
        command: &str,
    ) -> Result<String> {
        let mut s = self.header(name, (logs, "slurm-%A_%a.log"), r)?;
        s.push_str(&format!(
            "#SBATCH --array={}\n\
             # one {row} per array task: {row} = SLURM_ARRAY_TASK_ID + {}\n\
             {TASK_PRELUDE}\
             exec {command} \"$((SLURM_ARRAY_TASK_ID + {}))\"\n",
            self.array_spec(&arr.indices()),
            arr.offset,
            arr.offset
        ));
        Ok(s)
    }
}

/// A list of indices as ranges (`0-3,7`): Slurm's `--array` syntax, and how job lists are printed.
pub fn ranges(v: &[usize]) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut i = 0;
    while i < v.len() {
        let mut j = i;
        while j + 1 < v.len() && v[j + 1] == v[j] + 1 {
            j += 1;
        }
        out.push(if i == j {
            v[i].to_string()
        } else {
            format!("{}-{}", v[i], v[j])
        });
        i = j + 1;
    }
    out.join(",")
}

/// Parses ranges as [`ranges`] writes them (`0-3,7`): sorted, each index once.
pub fn parse_ranges(text: &str) -> Result<Vec<usize>> {
    let mut out = Vec::new();
    for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let num = |s: &str| -> Result<usize> {
            s.trim()
                .parse()
                .with_context(|| format!("`{part}` is not a job index or a range like 3-7"))
        };
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (num(a)?, num(b)?);
                if a > b {
                    bail!("the range `{part}` runs backwards");
                }
                out.extend(a..=b);
            }
            None => out.push(num(part)?),
        }
    }
    out.sort_unstable();
    out.dedup();
    Ok(out)
}

/// `path` made absolute (scripts run elsewhere, from another working folder).
pub fn absolute(path: &Path) -> Result<PathBuf> {
    std::path::absolute(path).with_context(|| format!("cannot resolve {}", path.display()))
}

/// One array script to write: its name, its rows (the caller's job numbers), and the offset that the
/// script adds to `SLURM_ARRAY_TASK_ID` to get a row back.
pub struct Array {
    /// `kind`, or `kind-0`, `kind-1`, … when the rows need several arrays.
    pub name: String,
    /// The rows, ascending.
    pub rows: Vec<usize>,
    /// Row = array index + offset.
    pub offset: usize,
}

impl Array {
    /// The array indices of the rows.
    pub fn indices(&self) -> Vec<usize> {
        self.rows.iter().map(|r| r - self.offset).collect()
    }
}

/// Splits ascending `rows` into arrays whose indices (row − offset) stay below `max`; one array of the
/// rows themselves when they fit.
pub fn arrays(kind: &str, rows: &[usize], max: usize) -> Vec<Array> {
    let mut out: Vec<Array> = Vec::new();
    for &r in rows {
        match out.last_mut() {
            Some(a) if r - a.offset < max => a.rows.push(r),
            _ => out.push(Array {
                name: format!("{kind}-{}", out.len()),
                rows: vec![r],
                offset: r,
            }),
        }
    }
    if let [only] = out.as_mut_slice() {
        // one array: indices are the rows themselves when they fit
        if only.rows.last().is_some_and(|&r| r < max) {
            only.offset = 0;
            only.name = kind.to_string();
        }
    }
    out
}

/// Shell-quotes `s` for the scripts.
pub fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// A value of an `#SBATCH` line: double-quoted (sbatch reads the quotes); `"`, `\` and line breaks refused.
pub fn sbatch_value(v: &str) -> Result<String> {
    if v.contains(['"', '\\', '\n']) {
        bail!("the Slurm option value {v:?} holds a quote, a backslash or a line break");
    }
    Ok(format!("\"{v}\""))
}

/// The resources of one kind of job.
pub struct Resources<'a> {
    /// `--time`.
    pub time: Option<&'a str>,
    /// `--mem`.
    pub mem: Option<&'a str>,
    /// `--cpus-per-task`.
    pub cpus: usize,
}

/// The lines an array task starts with: strict shell, one thread per CPU Slurm gave it.
const TASK_PRELUDE: &str =
    "set -euo pipefail\nexport RAYON_NUM_THREADS=\"${SLURM_CPUS_PER_TASK:-1}\"\n";

/// Copies this binary into `dir/bin/pacoh` (atomically: running jobs keep the file they started from) and
/// returns its path.
fn pinned_binary(dir: &Path) -> Result<PathBuf> {
    use std::os::unix::fs::PermissionsExt;
    let exe = std::env::current_exe().context("cannot find the pacoh binary")?;
    let bin = dir.join("bin");
    std::fs::create_dir_all(&bin)?;
    let to = bin.join("pacoh");
    let bytes = std::fs::read(&exe).with_context(|| format!("cannot read {}", exe.display()))?;
    write_atomically(&to, &bytes)?;
    std::fs::set_permissions(&to, std::fs::Permissions::from_mode(0o755))?;
    Ok(to)
}

/// Creates `dir/slurm` and `dir/logs` and removes the `*.sbatch` scripts an earlier call left in
/// `dir/slurm` (their arrays may be done, or named otherwise now); returns both folders.
pub fn script_folders(dir: &Path) -> Result<(PathBuf, PathBuf)> {
    let (scripts, logs) = (dir.join("slurm"), dir.join("logs"));
    std::fs::create_dir_all(&scripts)
        .and_then(|()| std::fs::create_dir_all(&logs))
        .with_context(|| format!("creating {}", scripts.display()))?;
    for e in std::fs::read_dir(&scripts)?.flatten() {
        if e.path().extension().is_some_and(|x| x == "sbatch") {
            std::fs::remove_file(e.path())
                .with_context(|| format!("removing {}", e.path().display()))?;
        }
    }
    Ok((scripts, logs))
}

/// Runs `sbatch --parsable` with `args` and returns the job id.
pub fn sbatch(args: &[String]) -> Result<String> {
    let out = Command::new("sbatch")
        .arg("--parsable")
        .args(args)
        .output()
        .map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                anyhow::anyhow!(
                    "sbatch not found: Slurm's client is not installed here (without --submit, the scripts are only written)"
                )
            } else {
                anyhow::anyhow!("cannot run sbatch: {e}")
            }
        })?;
    if !out.status.success() {
        bail!(
            "sbatch {} failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    // `--parsable` prints `id` or `id;cluster`
    let id = text
        .trim()
        .split(';')
        .next()
        .unwrap_or_default()
        .to_string();
    if id.is_empty() {
        bail!("sbatch printed no job id");
    }
    Ok(id)
}

/// The ids of an earlier submission (`scripts/submitted.toml`) that Slurm still has pending or running.
pub fn still_queued(scripts: &Path) -> Vec<String> {
    let Ok(text) = std::fs::read_to_string(scripts.join("submitted.toml")) else {
        return Vec::new();
    };
    let Ok(table) = text.parse::<toml::Table>() else {
        return Vec::new();
    };
    table
        .values()
        .filter_map(|v| v.as_str())
        .filter(|id| {
            Command::new("squeue")
                .args(["-h", "-r", "-j", id, "-o", "%T"])
                .output()
                .is_ok_and(|o| o.status.success() && !o.stdout.trim_ascii().is_empty())
        })
        .map(str::to_string)
        .collect()
}

/// Refuses to submit while jobs of an earlier submission ([`still_queued`]) are pending or running.
pub fn refuse_if_queued(scripts: &Path) -> Result<()> {
    let queued = still_queued(scripts);
    if !queued.is_empty() {
        bail!(
            "jobs of an earlier submission are still queued or running (Slurm ids {}): wait for them, or `scancel` them, before submitting again",
            queued.join(", ")
        );
    }
    Ok(())
}

/// The job ids of one submission, printed as they come and kept in `scripts/submitted.toml` after each.
pub struct Submission<'a> {
    scripts: &'a Path,
    log: String,
    ids: Vec<String>,
}

impl<'a> Submission<'a> {
    /// A new submission recorded in the folder `scripts`.
    pub fn new(scripts: &'a Path) -> Self {
        Self {
            scripts,
            log: String::new(),
            ids: Vec::new(),
        }
    }

    /// Submits the script at `path` named `name` with the `sbatch` options `args` before it, prints and
    /// records its id and returns it; an error names what was submitted before.
    pub fn submit(&mut self, name: &str, args: &[String], path: &Path) -> Result<String> {
        let mut all = args.to_vec();
        all.push(path.to_string_lossy().into_owned());
        let id = sbatch(&all).map_err(|e| {
            let before = if self.ids.is_empty() {
                "none".to_string()
            } else {
                self.ids.join(" ")
            };
            anyhow::anyhow!("{e:#} (submitted before it: {before}; `scancel` them to start over)")
        })?;
        println!("submitted {name}: job {id}");
        self.log.push_str(&format!("{name} = \"{id}\"\n"));
        write_atomically(&self.scripts.join("submitted.toml"), self.log.as_bytes())?;
        self.ids.push(id.clone());
        Ok(id)
    }

    /// Submits the script at `path` after every job submitted so far has succeeded
    /// (`--dependency=afterok`, cancelled when one fails).
    pub fn submit_after_all(&mut self, name: &str, path: &Path) -> Result<String> {
        let mut args = Vec::new();
        if !self.ids.is_empty() {
            args.push(format!("--dependency=afterok:{}", self.ids.join(":")));
            args.push("--kill-on-invalid-dep=yes".into());
        }
        self.submit(name, &args, path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_split_into_arrays_below_the_cap() {
        let a = arrays("episodes", &[2, 3, 4, 9], 1001);
        assert_eq!(a.len(), 1);
        assert_eq!((a[0].offset, a[0].name.as_str()), (0, "episodes"));
        assert_eq!(a[0].indices(), [2, 3, 4, 9]);
        let a = arrays("episodes", &(0..25).collect::<Vec<_>>(), 10);
        let spans: Vec<(usize, usize, usize)> = a
            .iter()
            .map(|a| (a.offset, a.rows[0], *a.rows.last().unwrap()))
            .collect();
        assert_eq!(spans, [(0, 0, 9), (10, 10, 19), (20, 20, 24)]);
        for arr in &a {
            assert!(arr.indices().iter().all(|&i| i < 10));
        }
        assert_eq!(a[2].name, "episodes-2");
    }

    #[test]
    fn ranges_read_back_and_values_are_quoted() {
        assert_eq!(ranges(&[0, 1, 2, 5, 7, 8]), "0-2,5,7-8");
        let v = [0, 1, 2, 5, 7, 8, 40];
        assert_eq!(parse_ranges(&ranges(&v)).unwrap(), v);
        assert!(parse_ranges("3-1").is_err());
        assert!(parse_ranges("a").is_err());
        assert!(sbatch_value("a\"b").is_err());
        assert_eq!(sbatch_value("1:00:00").unwrap(), "\"1:00:00\"");
        assert_eq!(quote("a'b"), r"'a'\''b'");
        let o = SlurmOptions {
            throttle: Some(3),
            ..SlurmOptions::default()
        };
        assert_eq!(o.array_spec(&[1, 2, 3, 6]), "1-3,6%3");
        assert_eq!(o.given(), ["--throttle"]);
        assert!(SlurmOptions::default().given().is_empty());
        assert!(
            SlurmOptions {
                throttle: Some(0),
                ..SlurmOptions::default()
            }
            .check()
            .is_err()
        );
    }

    #[test]
    fn the_header_carries_every_option_given() {
        let o = SlurmOptions {
            partition: Some("cpu".into()),
            account: Some("lab".into()),
            ..SlurmOptions::default()
        };
        let r = Resources {
            time: Some("1:00:00"),
            mem: None,
            cpus: 2,
        };
        let h = o
            .header("job", (Path::new("/runs/50%"), "slurm-%A.log"), &r)
            .unwrap();
        assert!(
            h.starts_with("#!/bin/bash\n#SBATCH --job-name=\"job\"\n"),
            "{h}"
        );
        for line in [
            "#SBATCH --output=\"/runs/50%%/slurm-%A.log\"",
            "#SBATCH --cpus-per-task=2",
            "#SBATCH --partition=\"cpu\"",
            "#SBATCH --time=\"1:00:00\"",
            "#SBATCH --account=\"lab\"",
        ] {
            assert!(h.lines().any(|l| l == line), "{line} missing in\n{h}");
        }
        assert!(!h.contains("--mem"), "{h}");
    }
}

//! `pacoh sweep slurm DIR`: the jobs not done yet as `sbatch --array` scripts (array index = manifest row),
//! the meta jobs' array first, the episodes' array after it (`--dependency=afterany`: an episodes job whose
//! meta job failed fails at once on its own, the others run, as the local runner does), and a merge job
//! after both (`--dependency=afterok`, cancelled if any job fails); with `--submit`, submitted through
//! `sbatch` and the job ids printed (and kept in `slurm/submitted.toml` after each submission). The binary
//! is copied into the sweep folder (`bin/pacoh`) so that every job of the sweep runs the same one.
//!
//! Slurm caps array indices (`MaxArraySize`, 1001 by default): rows at or above `--max-array-size` go into
//! further arrays whose script adds an offset to `SLURM_ARRAY_TASK_ID`, so each array task still runs one
//! manifest row. A job running (under Slurm or elsewhere) is not submitted again.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use clap::Args;
use pacoh_core::files::write_atomically;

use super::merge::ranges;
use super::plan::{Manifest, Work};
use super::state::{self, State};

/// `pacoh sweep slurm`'s options.
#[derive(Debug, Args)]
pub struct SlurmArgs {
    /// The sweep folder (from `pacoh sweep plan`); it must be reachable from the compute nodes.
    pub dir: PathBuf,
    /// Partition (`sbatch --partition`).
    #[arg(long)]
    pub partition: Option<String>,
    /// Time limit per job (`sbatch --time`, e.g. `2:00:00`).
    #[arg(long)]
    pub time: Option<String>,
    /// CPUs per job (`sbatch --cpus-per-task`; each job's thread count).
    #[arg(long, default_value_t = 1)]
    pub cpus_per_task: usize,
    /// Memory per job (`sbatch --mem`, e.g. `4G`).
    #[arg(long)]
    pub mem: Option<String>,
    /// Time limit of the meta-training jobs (default: --time).
    #[arg(long)]
    pub meta_time: Option<String>,
    /// CPUs of the meta-training jobs (default: --cpus-per-task).
    #[arg(long)]
    pub meta_cpus_per_task: Option<usize>,
    /// Memory of the meta-training jobs (default: --mem).
    #[arg(long)]
    pub meta_mem: Option<String>,
    /// Account (`sbatch --account`).
    #[arg(long)]
    pub account: Option<String>,
    /// At most this many tasks of each array at once (`--array=…%N`; a sweep split into several arrays by
    /// --max-array-size runs up to N per array).
    #[arg(long)]
    pub throttle: Option<usize>,
    /// The cluster's `MaxArraySize`: array indices stay below it.
    #[arg(long, default_value_t = 1001)]
    pub max_array_size: usize,
    /// The `pacoh` binary the jobs run, as it is (default: this one, copied to DIR/bin/pacoh); it must run
    /// on the compute nodes (see docs/sweeps.md on the instruction set).
    #[arg(long)]
    pub pacoh: Option<PathBuf>,
    /// Submit the scripts (otherwise they are only written, and the `sbatch` lines printed).
    #[arg(long)]
    pub submit: bool,
}

/// One array script to write: its name, its rows (manifest indices), its offset.
struct Array {
    name: String,
    rows: Vec<usize>,
    offset: usize,
}

/// Splits `rows` into arrays whose indices (row − offset) stay below `max`.
fn arrays(kind: &str, rows: &[usize], max: usize) -> Vec<Array> {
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
fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// A value of an `#SBATCH` line: double-quoted (sbatch reads the quotes); `"`, `\` and line breaks refused.
fn sbatch_value(v: &str) -> Result<String> {
    if v.contains(['"', '\\', '\n']) {
        bail!("the Slurm option value {v:?} holds a quote, a backslash or a line break");
    }
    Ok(format!("\"{v}\""))
}

/// The resources of one kind of job.
struct Resources<'a> {
    time: Option<&'a str>,
    mem: Option<&'a str>,
    cpus: usize,
}

/// The `#SBATCH` lines shared by every script; `log` is the log file's pattern in the folder `logs`.
fn common(
    a: &SlurmArgs,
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
        ("partition", a.partition.as_deref()),
        ("time", r.time),
        ("mem", r.mem),
        ("account", a.account.as_deref()),
    ] {
        if let Some(v) = v {
            s.push_str(&format!("#SBATCH --{flag}={}\n", sbatch_value(v)?));
        }
    }
    Ok(s)
}

/// The ids of an earlier submission (`slurm/submitted.toml`) that Slurm still has pending or running.
fn still_queued(scripts: &Path) -> Vec<String> {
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

/// Runs `sbatch --parsable` with `args` and returns the job id.
fn sbatch(args: &[String]) -> Result<String> {
    let out = Command::new("sbatch")
        .arg("--parsable")
        .args(args)
        .output()
        .map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                anyhow::anyhow!(
                    "sbatch not found: Slurm's client is not installed here (without --submit, `pacoh sweep slurm` only writes the scripts)"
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

/// `pacoh sweep slurm`.
/// The jobs of `m` of one kind (meta or episodes) that are failed or missing.
fn to_run(m: &Manifest, states: &[State], meta: bool) -> Vec<usize> {
    m.jobs
        .iter()
        .zip(states)
        .filter(|(j, s)| {
            matches!(j.work, Work::Meta { .. }) == meta
                && matches!(s, State::Failed(_) | State::Missing)
        })
        .map(|(j, _)| j.index)
        .collect()
}

/// The scripts of `pacoh sweep slurm`: the arrays in submission order (name, path, whether meta) and the
/// merge script.
type Scripts = (Vec<(String, PathBuf, bool)>, PathBuf);

/// Writes the array scripts of `meta` and `episodes` and the merge script into `dir/slurm`.
fn write_scripts(
    a: &SlurmArgs,
    dir: &Path,
    exe: &Path,
    (meta, episodes): (&[usize], &[usize]),
) -> Result<Scripts> {
    let scripts = dir.join("slurm");
    let logs = dir.join("logs");
    std::fs::create_dir_all(&scripts)?;
    std::fs::create_dir_all(&logs)?;
    let throttle = a.throttle.map_or(String::new(), |t| format!("%{t}"));
    let dir_q = quote(&dir.to_string_lossy());
    let exe_q = quote(&exe.to_string_lossy());
    let mut plan = Vec::new();
    for (kind, rows) in [("meta", meta), ("episodes", episodes)] {
        let r = if kind == "meta" {
            Resources {
                time: a.meta_time.as_deref().or(a.time.as_deref()),
                mem: a.meta_mem.as_deref().or(a.mem.as_deref()),
                cpus: a.meta_cpus_per_task.unwrap_or(a.cpus_per_task),
            }
        } else {
            Resources {
                time: a.time.as_deref(),
                mem: a.mem.as_deref(),
                cpus: a.cpus_per_task,
            }
        };
        for arr in arrays(kind, rows, a.max_array_size) {
            let spec: Vec<usize> = arr.rows.iter().map(|r| r - arr.offset).collect();
            let name = format!("pacoh-sweep-{}", arr.name);
            let mut s = common(a, &name, (&logs, "slurm-%A_%a.log"), &r)?;
            s.push_str(&format!(
                "#SBATCH --array={}{throttle}\n\
                 # one manifest row per array task: row = SLURM_ARRAY_TASK_ID + {}\n\
                 set -euo pipefail\n\
                 export RAYON_NUM_THREADS=\"${{SLURM_CPUS_PER_TASK:-1}}\"\n\
                 exec {exe_q} sweep run {dir_q} --index \"$((SLURM_ARRAY_TASK_ID + {}))\"\n",
                ranges(&spec),
                arr.offset,
                arr.offset
            ));
            let path = scripts.join(format!("{}.sbatch", arr.name));
            write_atomically(&path, s.as_bytes())?;
            plan.push((arr.name, path, kind == "meta"));
        }
    }
    let one = Resources {
        time: a.time.as_deref(),
        mem: a.mem.as_deref(),
        cpus: 1,
    };
    let mut s = common(a, "pacoh-sweep-merge", (&logs, "slurm-merge-%j.log"), &one)?;
    s.push_str(&format!(
        "set -euo pipefail\nexec {exe_q} sweep merge {dir_q}\n"
    ));
    let merge_script = scripts.join("merge.sbatch");
    write_atomically(&merge_script, s.as_bytes())?;
    Ok((plan, merge_script))
}

/// Submits the scripts in order, each array after the ones it needs, the merge after all; the ids go to
/// `slurm/submitted.toml` after each submission.
fn submit((plan, merge_script): &Scripts, scripts: &Path) -> Result<()> {
    let mut meta_ids: Vec<String> = Vec::new();
    let mut all_ids: Vec<String> = Vec::new();
    let mut log = String::new();
    let record = |name: &str, id: &str, log: &mut String| -> Result<()> {
        println!("submitted {name}: job {id}");
        log.push_str(&format!("{name} = \"{id}\"\n"));
        Ok(write_atomically(
            &scripts.join("submitted.toml"),
            log.as_bytes(),
        )?)
    };
    for (name, path, is_meta) in plan {
        let mut args = Vec::new();
        if !is_meta && !meta_ids.is_empty() {
            // each episodes job checks its own meta job: one failed meta job stops only its dependants
            args.push(format!("--dependency=afterany:{}", meta_ids.join(":")));
        }
        args.push(path.to_string_lossy().into_owned());
        let id = sbatch(&args).map_err(|e| {
            let before = if all_ids.is_empty() {
                "none".to_string()
            } else {
                all_ids.join(" ")
            };
            anyhow::anyhow!("{e:#} (submitted before it: {before}; `scancel` them to start over)")
        })?;
        record(name, &id, &mut log)?;
        if *is_meta {
            meta_ids.push(id.clone());
        }
        all_ids.push(id);
    }
    let mut args = Vec::new();
    if !all_ids.is_empty() {
        args.push(format!("--dependency=afterok:{}", all_ids.join(":")));
        args.push("--kill-on-invalid-dep=yes".into());
    }
    args.push(merge_script.to_string_lossy().into_owned());
    let id = sbatch(&args)?;
    record("merge", &id, &mut log)
}

/// `pacoh sweep slurm`.
pub fn slurm(a: &SlurmArgs) -> Result<()> {
    if a.max_array_size == 0
        || a.cpus_per_task == 0
        || a.throttle == Some(0)
        || a.meta_cpus_per_task == Some(0)
    {
        bail!(
            "--max-array-size, --cpus-per-task, --meta-cpus-per-task and --throttle must be at least 1"
        );
    }
    let dir = super::plan::absolute(&a.dir)?;
    let m = Manifest::load(&dir)?;
    let scripts = dir.join("slurm");
    if a.submit {
        let queued = still_queued(&scripts);
        if !queued.is_empty() {
            bail!(
                "jobs of an earlier submission are still queued or running (Slurm ids {}): wait for them, or `scancel` them, before submitting again",
                queued.join(", ")
            );
        }
    }
    let states = state::states(&dir, &m);
    let running: Vec<usize> = (0..m.jobs.len())
        .filter(|&i| matches!(states[i], State::Running(_)))
        .collect();
    if !running.is_empty() {
        eprintln!("jobs {} run already: not submitted again", ranges(&running));
    }
    let (meta, episodes) = (to_run(&m, &states, true), to_run(&m, &states, false));
    let exe = match &a.pacoh {
        Some(p) => super::plan::absolute(p)?,
        None => pinned_binary(&dir)?,
    };
    let written = write_scripts(a, &dir, &exe, (&meta, &episodes))?;
    println!(
        "{}: {} meta and {} episodes jobs to run; scripts in {}",
        dir.display(),
        meta.len(),
        episodes.len(),
        scripts.display()
    );
    if a.submit {
        return submit(&written, &scripts);
    }
    println!("submit the meta arrays, then the episodes arrays after them, then the merge:");
    for (n, p, is_meta) in &written.0 {
        let dep = if *is_meta {
            ""
        } else {
            "--dependency=afterany:<meta array ids> "
        };
        println!("  sbatch --parsable {dep}{}  # {n}", p.display());
    }
    println!(
        "  sbatch --dependency=afterok:<every array id> --kill-on-invalid-dep=yes {}",
        written.1.display()
    );
    println!("or add --submit to this command");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_split_into_arrays_below_the_cap() {
        let a = arrays("episodes", &[2, 3, 4, 9], 1001);
        assert_eq!(a.len(), 1);
        assert_eq!((a[0].offset, a[0].name.as_str()), (0, "episodes"));
        let a = arrays("episodes", &(0..25).collect::<Vec<_>>(), 10);
        let spans: Vec<(usize, usize, usize)> = a
            .iter()
            .map(|a| (a.offset, a.rows[0], *a.rows.last().unwrap()))
            .collect();
        assert_eq!(spans, [(0, 0, 9), (10, 10, 19), (20, 20, 24)]);
        for arr in &a {
            assert!(arr.rows.iter().all(|r| r - arr.offset < 10));
        }
        assert_eq!(ranges(&[0, 1, 2, 5, 7, 8]), "0-2,5,7-8");
        let spread: Vec<usize> = (0..100).step_by(2).collect();
        assert_eq!(
            super::super::merge::ranges_capped(&spread, 3),
            "0,2,4, … and 47 more"
        );
        assert_eq!(super::super::merge::ranges_capped(&[1, 2, 3], 3), "1-3");
        let v = [0, 1, 2, 5, 7, 8, 40];
        assert_eq!(super::super::merge::parse_ranges(&ranges(&v)).unwrap(), v);
        assert!(super::super::merge::parse_ranges("3-1").is_err());
        assert!(super::super::merge::parse_ranges("a").is_err());
        assert!(sbatch_value("a\"b").is_err());
        assert_eq!(sbatch_value("1:00:00").unwrap(), "\"1:00:00\"");
    }
}

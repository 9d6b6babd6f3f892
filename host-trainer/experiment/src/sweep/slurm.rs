//! `pacoh sweep slurm DIR`: the jobs not done yet as `sbatch --array` scripts (array index = manifest row),
//! the meta jobs' array first, the episodes' array after it (`--dependency=afterok`), and a merge job after
//! both; with `--submit`, submitted through `sbatch` and the job ids printed.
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
    /// Account (`sbatch --account`).
    #[arg(long)]
    pub account: Option<String>,
    /// At most this many tasks of an array at once (`--array=…%N`).
    #[arg(long)]
    pub throttle: Option<usize>,
    /// The cluster's `MaxArraySize`: array indices stay below it.
    #[arg(long, default_value_t = 1001)]
    pub max_array_size: usize,
    /// The `pacoh` binary the jobs run (default: this one); it must be reachable from the compute nodes.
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

/// The `#SBATCH` lines shared by every script.
fn common(a: &SlurmArgs, name: &str, log: &Path) -> String {
    let mut s = format!(
        "#!/bin/bash\n#SBATCH --job-name={name}\n#SBATCH --output={}\n",
        log.display()
    );
    for (flag, v) in [
        ("partition", &a.partition),
        ("time", &a.time),
        ("mem", &a.mem),
        ("account", &a.account),
    ] {
        if let Some(v) = v {
            s.push_str(&format!("#SBATCH --{flag}={v}\n"));
        }
    }
    s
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
pub fn slurm(a: &SlurmArgs) -> Result<()> {
    if a.max_array_size == 0 || a.cpus_per_task == 0 || a.throttle == Some(0) {
        bail!("--max-array-size, --cpus-per-task and --throttle must be at least 1");
    }
    let dir = super::plan::absolute(&a.dir)?;
    let m = Manifest::load(&dir)?;
    let exe = match &a.pacoh {
        Some(p) => super::plan::absolute(p)?,
        None => std::env::current_exe().context("cannot find the pacoh binary")?,
    };
    let states = state::states(&dir, &m);
    let running: Vec<usize> = (0..m.jobs.len())
        .filter(|&i| matches!(states[i], State::Running(_)))
        .collect();
    let todo = |meta: bool| -> Vec<usize> {
        m.jobs
            .iter()
            .zip(&states)
            .filter(|(j, s)| {
                matches!(j.work, Work::Meta { .. }) == meta
                    && matches!(s, State::Failed(_) | State::Missing)
            })
            .map(|(j, _)| j.index)
            .collect()
    };
    let (meta, episodes) = (todo(true), todo(false));
    if !running.is_empty() {
        eprintln!("jobs {} run already: not submitted again", ranges(&running));
    }
    let scripts = dir.join("slurm");
    let logs = dir.join("logs");
    std::fs::create_dir_all(&scripts)?;
    std::fs::create_dir_all(&logs)?;
    let throttle = a.throttle.map_or(String::new(), |t| format!("%{t}"));
    let dir_q = quote(&dir.to_string_lossy());
    let exe_q = quote(&exe.to_string_lossy());
    let mut plan: Vec<(String, PathBuf, bool)> = Vec::new(); // (name, script, is meta)
    for (kind, rows) in [("meta", &meta), ("episodes", &episodes)] {
        for arr in arrays(kind, rows, a.max_array_size) {
            let spec: Vec<usize> = arr.rows.iter().map(|r| r - arr.offset).collect();
            let mut s = common(
                a,
                &format!("pacoh-sweep-{}", arr.name),
                &logs.join("slurm-%A_%a.log"),
            );
            s.push_str(&format!(
                "#SBATCH --array={}{throttle}\n#SBATCH --cpus-per-task={}\n\
                 # one manifest row per array task: row = SLURM_ARRAY_TASK_ID + {}\n\
                 set -euo pipefail\n\
                 export RAYON_NUM_THREADS=\"${{SLURM_CPUS_PER_TASK:-1}}\"\n\
                 exec {exe_q} sweep run {dir_q} --index \"$((SLURM_ARRAY_TASK_ID + {}))\"\n",
                ranges(&spec),
                a.cpus_per_task,
                arr.offset,
                arr.offset
            ));
            let path = scripts.join(format!("{}.sbatch", arr.name));
            write_atomically(&path, s.as_bytes())?;
            plan.push((arr.name, path, kind == "meta"));
        }
    }
    let mut s = common(a, "pacoh-sweep-merge", &logs.join("slurm-merge-%j.log"));
    s.push_str(&format!(
        "#SBATCH --cpus-per-task=1\nset -euo pipefail\nexec {exe_q} sweep merge {dir_q}\n"
    ));
    let merge_script = scripts.join("merge.sbatch");
    write_atomically(&merge_script, s.as_bytes())?;
    println!(
        "{}: {} meta and {} episodes jobs to run; scripts in {}",
        dir.display(),
        meta.len(),
        episodes.len(),
        scripts.display()
    );
    if !a.submit {
        let names: Vec<String> = plan.iter().map(|(n, _, _)| n.clone()).collect();
        println!(
            "submit them in this order (each array after the ones before it), then the merge:"
        );
        for (n, p, _) in &plan {
            println!(
                "  sbatch --parsable [--dependency=afterok:<ids of the arrays before>] {}  # {n}",
                p.display()
            );
        }
        println!(
            "  sbatch --dependency=afterok:<ids of {}> --kill-on-invalid-dep=yes {}",
            if names.is_empty() {
                "none".into()
            } else {
                names.join(", ")
            },
            merge_script.display()
        );
        println!("or run `pacoh sweep slurm {} --submit`", a.dir.display());
        return Ok(());
    }
    let mut meta_ids: Vec<String> = Vec::new();
    let mut all_ids: Vec<String> = Vec::new();
    let mut log = String::new();
    for (name, path, is_meta) in &plan {
        let mut args = Vec::new();
        if !is_meta && !meta_ids.is_empty() {
            args.push(format!("--dependency=afterok:{}", meta_ids.join(":")));
            args.push("--kill-on-invalid-dep=yes".into());
        }
        args.push(path.to_string_lossy().into_owned());
        let id = sbatch(&args)?;
        println!("submitted {name}: job {id}");
        log.push_str(&format!("{name} = \"{id}\"\n"));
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
    println!("submitted merge: job {id}");
    log.push_str(&format!("merge = \"{id}\"\n"));
    write_atomically(&scripts.join("submitted.toml"), log.as_bytes())?;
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
    }
}

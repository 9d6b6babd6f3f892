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

use anyhow::Result;
use clap::Args;
use pacoh_core::files::write_atomically;

use super::plan::{Manifest, Work};
use super::state::{self, State};
use crate::slurm::{Resources, SlurmOptions, Submission, arrays, quote, ranges};

/// `pacoh sweep slurm`'s options.
#[derive(Debug, Args)]
pub struct SlurmArgs {
    /// The sweep folder (from `pacoh sweep plan`); it must be reachable from the compute nodes.
    pub dir: PathBuf,
    /// The scripts' Slurm options.
    #[command(flatten)]
    pub slurm: SlurmOptions,
    /// Time limit of the meta-training jobs (default: --time).
    #[arg(long)]
    pub meta_time: Option<String>,
    /// CPUs of the meta-training jobs (default: --cpus-per-task).
    #[arg(long)]
    pub meta_cpus_per_task: Option<usize>,
    /// Memory of the meta-training jobs (default: --mem).
    #[arg(long)]
    pub meta_mem: Option<String>,
}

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
    let o = &a.slurm;
    let (scripts, logs) = crate::slurm::script_folders(dir)?;
    let dir_q = quote(&dir.to_string_lossy());
    let exe_q = quote(&exe.to_string_lossy());
    let mut plan = Vec::new();
    for (kind, rows) in [("meta", meta), ("episodes", episodes)] {
        let r = if kind == "meta" {
            Resources {
                time: a.meta_time.as_deref().or(o.time.as_deref()),
                mem: a.meta_mem.as_deref().or(o.mem.as_deref()),
                cpus: a.meta_cpus_per_task.unwrap_or(o.cpus()),
            }
        } else {
            o.resources()
        };
        for arr in arrays(kind, rows, o.max_array()) {
            let s = o.array_script(
                &format!("pacoh-sweep-{}", arr.name),
                &logs,
                &r,
                (&arr, "manifest row"),
                &format!("{exe_q} sweep run {dir_q} --index"),
            )?;
            let path = scripts.join(format!("{}.sbatch", arr.name));
            write_atomically(&path, s.as_bytes())?;
            plan.push((arr.name, path, kind == "meta"));
        }
    }
    let s = o.final_job(
        ("pacoh-sweep-merge", (&logs, "slurm-merge-%j.log")),
        &format!("{exe_q} sweep merge {dir_q}"),
    )?;
    let merge_script = scripts.join("merge.sbatch");
    write_atomically(&merge_script, s.as_bytes())?;
    Ok((plan, merge_script))
}

/// Submits the scripts in order, each array after the ones it needs, the merge after all; the ids go to
/// `slurm/submitted.toml` after each submission.
fn submit((plan, merge_script): &Scripts, scripts: &Path) -> Result<()> {
    let mut sub = Submission::new(scripts);
    let mut meta_ids: Vec<String> = Vec::new();
    for (name, path, is_meta) in plan {
        let mut args = Vec::new();
        if !is_meta && !meta_ids.is_empty() {
            // each episodes job checks its own meta job: one failed meta job stops only its dependants
            args.push(format!("--dependency=afterany:{}", meta_ids.join(":")));
        }
        let id = sub.submit(name, &args, path)?;
        if *is_meta {
            meta_ids.push(id);
        }
    }
    sub.submit_after_all("merge", merge_script).map(drop)
}

/// `pacoh sweep slurm`.
pub fn slurm(a: &SlurmArgs) -> Result<()> {
    a.slurm.check()?;
    if a.meta_cpus_per_task == Some(0) {
        anyhow::bail!("--meta-cpus-per-task must be at least 1");
    }
    let dir = crate::slurm::absolute(&a.dir)?;
    let m = Manifest::load(&dir)?;
    let scripts = dir.join("slurm");
    if a.slurm.submit {
        crate::slurm::refuse_if_queued(&scripts)?;
    }
    let states = state::states(&dir, &m);
    let running: Vec<usize> = (0..m.jobs.len())
        .filter(|&i| matches!(states[i], State::Running(_)))
        .collect();
    if !running.is_empty() {
        eprintln!("jobs {} run already: not submitted again", ranges(&running));
    }
    let (meta, episodes) = (to_run(&m, &states, true), to_run(&m, &states, false));
    let exe = a.slurm.binary(&dir)?;
    let written = write_scripts(a, &dir, &exe, (&meta, &episodes))?;
    println!(
        "{}: {} meta and {} episodes jobs to run; scripts in {}",
        dir.display(),
        meta.len(),
        episodes.len(),
        scripts.display()
    );
    if a.slurm.submit {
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
    use crate::sweep::merge::ranges_capped;

    #[test]
    fn long_job_lists_are_cut_short() {
        let spread: Vec<usize> = (0..100).step_by(2).collect();
        assert_eq!(ranges_capped(&spread, 3), "0,2,4, … and 47 more");
        assert_eq!(ranges_capped(&[1, 2, 3], 3), "1-3");
    }
}

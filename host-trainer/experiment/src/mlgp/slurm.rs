//! `pacoh gp-benchmark --slurm`: the jobs of a benchmark not done yet as Slurm job arrays, one array per
//! model whose index is the initialisation (each task runs `pacoh gp-benchmark --models M --init I` on the
//! folder's `config.toml`, and so resumes a stopped job from its checkpoint), and a report job after them
//! (`--dependency=afterok`, cancelled when a job fails) that writes the table and the curves. With
//! `--submit` the scripts go through `sbatch` and the job ids are printed (and kept in
//! `slurm/submitted.toml`); without, the `sbatch` lines are printed. Done jobs and jobs another process
//! runs are left out; each job's state is printed first.

use std::path::{Path, PathBuf};

use anyhow::Result;
use pacoh_core::files::write_atomically;

use super::protocol::GpModelKind;
use crate::slurm::{SlurmOptions, Submission, arrays, quote, ranges};

/// Where one job of a benchmark stands.
#[derive(Clone, Debug, PartialEq)]
pub enum JobState {
    /// Its trials are written.
    Done,
    /// Another process holds its lock.
    Running,
    /// It failed (why, from its `.failed` file); it runs again, from its checkpoint if it has one.
    Failed(String),
    /// It was stopped after a model update (its checkpoint is there): it goes on from there.
    Stopped,
    /// Never started.
    Missing,
}

impl JobState {
    /// Whether a submission runs it.
    pub fn to_run(&self) -> bool {
        !matches!(self, Self::Done | Self::Running)
    }
}

/// The state of the job at `csv` (its CSV's path) that is not done. Whether it runs is seen by taking its
/// lock for an instant (a job that starts meanwhile waits for it), never creating a lock file.
pub fn undone_state(csv: &Path) -> JobState {
    let lock = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(csv.with_extension("lock"));
    if let Ok(f) = lock
        && matches!(f.try_lock(), Err(std::fs::TryLockError::WouldBlock))
    {
        return JobState::Running;
    }
    if let Ok(why) = std::fs::read_to_string(csv.with_extension("failed")) {
        return JobState::Failed(why.trim().to_string());
    }
    if csv.with_extension("checkpoint").exists() {
        JobState::Stopped
    } else {
        JobState::Missing
    }
}

/// Writes the scripts of the jobs in `states` (model, initialisation, state) of the benchmark in `out`
/// (whose `config.toml` is written), and submits them with `o.submit`.
pub fn submit(
    out: &Path,
    states: &[(GpModelKind, usize, JobState)],
    o: &SlurmOptions,
) -> Result<()> {
    o.check()?;
    let out = crate::slurm::absolute(out)?;
    let mut counts = [0usize; 3];
    for (model, init, s) in states {
        let (i, what) = match s {
            JobState::Done => (0, None),
            JobState::Running => (1, Some("running elsewhere: not submitted".to_string())),
            JobState::Failed(why) => (2, Some(format!("failed ({why}): submitted again"))),
            JobState::Stopped => (2, Some("stopped: goes on from its checkpoint".into())),
            JobState::Missing => (2, None),
        };
        counts[i] += 1;
        if let Some(w) = what {
            println!("  {} initialisation {init}: {w}", model.name());
        }
    }
    let to_run = |model: GpModelKind| -> Vec<usize> {
        states
            .iter()
            .filter(|(m, _, s)| *m == model && s.to_run())
            .map(|s| s.1)
            .collect()
    };
    let mut models: Vec<GpModelKind> = states.iter().map(|s| s.0).collect();
    models.sort();
    models.dedup();
    let described: Vec<String> = models
        .iter()
        .filter_map(|&m| {
            let inits = to_run(m);
            (!inits.is_empty()).then(|| format!("{} {}", m.name(), ranges(&inits)))
        })
        .collect();
    println!(
        "{}: {} jobs done, {} running, {} to run ({})",
        out.display(),
        counts[0],
        counts[1],
        counts[2],
        if described.is_empty() {
            "none".to_string()
        } else {
            described.join("; ")
        }
    );
    let queued = crate::slurm::still_queued(&out.join("slurm"));
    if !queued.is_empty() {
        // `--submit` was refused before this; a listing leaves the queued jobs' scripts and binary alone
        println!(
            "an earlier submission is still queued or running (Slurm ids {}): its pending tasks count \
             as to run above; nothing written",
            queued.join(", ")
        );
        return Ok(());
    }
    if counts[2] == 0 {
        println!("nothing to submit (`--report` writes the tables from the jobs done)");
        return Ok(());
    }
    let (scripts, logs) = crate::slurm::script_folders(&out)?;
    let exe = o.binary(&out)?;
    let (exe_q, out_q) = (quote(&exe.to_string_lossy()), quote(&out.to_string_lossy()));
    let config_q = quote(&out.join("config.toml").to_string_lossy());
    let mut written: Vec<(String, PathBuf)> = Vec::new();
    for model in models {
        for arr in arrays(model.name(), &to_run(model), o.max_array()) {
            let s = o.array_script(
                &format!("pacoh-gp-{}", arr.name),
                &logs,
                &o.resources(),
                (&arr, "initialisation"),
                &format!(
                    "{exe_q} gp-benchmark --config {config_q} --out {out_q} --models {} --init",
                    model.name()
                ),
            )?;
            let path = scripts.join(format!("{}.sbatch", arr.name));
            write_atomically(&path, s.as_bytes())?;
            written.push((arr.name, path));
        }
    }
    let s = o.final_job(
        ("pacoh-gp-report", (&logs, "slurm-report-%j.log")),
        &format!("{exe_q} gp-benchmark --config {config_q} --out {out_q} --report"),
    )?;
    let report = scripts.join("report.sbatch");
    write_atomically(&report, s.as_bytes())?;
    println!("scripts in {}", scripts.display());
    if o.submit {
        let mut sub = Submission::new(&scripts);
        for (name, path) in &written {
            sub.submit(name, &[], path)?;
        }
        return sub.submit_after_all("report", &report).map(drop);
    }
    println!("submit the arrays, then the report after them:");
    for (name, path) in &written {
        println!("  sbatch --parsable {}  # {name}", path.display());
    }
    println!(
        "  sbatch --dependency=afterok:<every array id> --kill-on-invalid-dep=yes {}",
        report.display()
    );
    println!("or add --submit to this command");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_job_s_state_comes_from_its_files() {
        let dir = tempfile::tempdir().unwrap();
        let jobs = dir.path().join("jobs");
        std::fs::create_dir_all(&jobs).unwrap();
        let csv = jobs.join("ml-gp-init01.csv");
        assert_eq!(undone_state(&csv), JobState::Missing);
        std::fs::write(csv.with_extension("checkpoint"), b"x").unwrap();
        assert_eq!(undone_state(&csv), JobState::Stopped);
        std::fs::write(csv.with_extension("failed"), "not positive definite\n").unwrap();
        assert_eq!(
            undone_state(&csv),
            JobState::Failed("not positive definite".into())
        );
        // a lock held by someone else (another open file) is a running job; an idle lock file is not
        use pacoh_core::files::{Locked, try_lock};
        let Ok(Locked::Held(held)) = try_lock(&csv.with_extension("lock")) else {
            panic!("no lock")
        };
        assert_eq!(undone_state(&csv), JobState::Running);
        drop(held);
        assert!(matches!(undone_state(&csv), JobState::Failed(_)));
        // the probe creates no lock file
        let other = jobs.join("sgp-i-init01.csv");
        assert_eq!(undone_state(&other), JobState::Missing);
        assert!(!other.with_extension("lock").exists());
        assert!(JobState::Stopped.to_run() && !JobState::Running.to_run());
    }

    #[test]
    fn the_scripts_run_each_model_s_undone_initialisations_then_the_report() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("b");
        let states = vec![
            (GpModelKind::MlGp, 1, JobState::Done),
            (GpModelKind::MlGp, 2, JobState::Missing),
            (GpModelKind::MlGp, 3, JobState::Stopped),
            (GpModelKind::SgpI, 1, JobState::Running),
            (GpModelKind::SgpI, 2, JobState::Failed("x".into())),
            (GpModelKind::SgpI, 3, JobState::Done),
            (GpModelKind::SgpMl, 1, JobState::Done),
            (GpModelKind::SgpMl, 2, JobState::Running),
        ];
        let o = SlurmOptions {
            throttle: Some(2),
            time: Some("4:00:00".into()),
            pacoh: Some("/opt/pacoh".into()),
            ..SlurmOptions::default()
        };
        // a script of an earlier call whose model has nothing left to run is removed
        std::fs::create_dir_all(out.join("slurm")).unwrap();
        std::fs::write(out.join("slurm/sgp-ml.sbatch"), "old").unwrap();
        submit(&out, &states, &o).unwrap();
        let read = |f: &str| std::fs::read_to_string(out.join("slurm").join(f)).unwrap();
        let ml = read("ml-gp.sbatch");
        assert!(ml.contains("#SBATCH --array=2-3%2\n"), "{ml}");
        assert!(ml.contains("#SBATCH --time=\"4:00:00\"\n"), "{ml}");
        assert!(
            ml.contains("exec '/opt/pacoh' gp-benchmark --config '")
                && ml.contains("/b/config.toml' --out '")
                && ml.contains("' --models ml-gp --init \"$((SLURM_ARRAY_TASK_ID + 0))\"\n"),
            "{ml}"
        );
        let sgp = read("sgp-i.sbatch");
        assert!(sgp.contains("#SBATCH --array=2%2\n"), "{sgp}");
        let report = read("report.sbatch");
        assert!(
            report.contains("--report\n") && report.contains("--cpus-per-task=1"),
            "{report}"
        );
        assert!(!out.join("slurm/sgp-ml.sbatch").exists());
        assert!(!out.join("bin").exists(), "--pacoh given: nothing pinned");
        // initialisations beyond the cluster's MaxArraySize go into further arrays with an offset
        let many: Vec<_> = (1..=5)
            .map(|i| (GpModelKind::MlGp, i, JobState::Missing))
            .collect();
        let small = SlurmOptions {
            max_array_size: Some(3),
            ..o
        };
        submit(&out, &many, &small).unwrap();
        let (a, b) = (read("ml-gp-0.sbatch"), read("ml-gp-1.sbatch"));
        assert!(
            a.contains("#SBATCH --array=0-2%2\n") && a.contains("TASK_ID + 1))"),
            "{a}"
        );
        assert!(
            b.contains("#SBATCH --array=0-1%2\n") && b.contains("TASK_ID + 4))"),
            "{b}"
        );
        assert!(
            !out.join("slurm/ml-gp.sbatch").exists() && !out.join("slurm/sgp-i.sbatch").exists()
        );
        // nothing to run: no scripts, no report
        std::fs::remove_dir_all(out.join("slurm")).unwrap();
        submit(&out, &[(GpModelKind::MlGp, 1, JobState::Done)], &small).unwrap();
        assert!(!out.join("slurm/report.sbatch").exists());
    }
}

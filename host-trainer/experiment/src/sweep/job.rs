//! `pacoh sweep run DIR --index I`: one job of the manifest, as a scheduler runs it.
//!
//! A job that is done already does nothing; one whose dependencies are not done refuses; one running
//! elsewhere (its job lock is held) refuses. Otherwise it takes the lock for its whole run, removes what an
//! earlier attempt left, computes, writes its output atomically and then `done.toml` (with its
//! dependencies' output CRCs and the binary's identity). A failure, a panic included, writes `failed.txt`
//! (the error on one line), so `pacoh sweep status` can say why.

use std::path::Path;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail};
use firmware_sim::plant;
use pacoh_core::files::{sibling, write_atomically};

use super::plan::{Job, Manifest, Work, model_paths};
use super::state::{self, DONE, Done, FAILED, LOCK, RUNNING, Running, State};
use crate::priors::SeedModels;
use crate::progress::Progress;
use crate::results::rows_csv;
use crate::run::run_block;
use crate::seeds::Seeds;
use pacoh_core::files::{Locked, try_lock};
use pacoh_learn::util::hash::crc64_hex;

/// Takes the job lock of `job` (held until the returned file is dropped; released by the kernel if the
/// process dies) and writes `running.toml`; `None` when the job turned out to be done once the lock was held.
fn claim(dir: &Path, m: &Manifest, job: &Job) -> Result<Option<std::fs::File>> {
    let f = state::folder(dir, job);
    std::fs::create_dir_all(&f).with_context(|| format!("cannot create {}", f.display()))?;
    let lock_path = f.join(LOCK);
    let lock = match try_lock(&lock_path)
        .with_context(|| format!("cannot open {}", lock_path.display()))?
    {
        Locked::Held(f) => f,
        Locked::Busy => {
            let who = match state::state(dir, m, job) {
                State::Running(r) => format!(" (process {} on {})", r.pid, r.host),
                _ => String::new(),
            };
            bail!(
                "job {} is running already{who}: two runs of one job never overlap",
                job.index
            );
        }
        // a file system without locks: the running marker alone guards the job
        Locked::Unsupported(f, e) => {
            if let State::Running(r) = state::state(dir, m, job) {
                bail!(
                    "job {} is running already (process {} on {})",
                    job.index,
                    r.pid,
                    r.host
                );
            }
            eprintln!(
                "warning: cannot lock {} ({e}); going on without the lock",
                lock_path.display()
            );
            f
        }
    };
    // under the lock: another run may have finished it meanwhile
    if let State::Done(_) = state::state(dir, m, job) {
        return Ok(None);
    }
    let me = Running {
        pid: std::process::id(),
        host: state::host_name(),
        started: SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_secs()),
        slurm: std::env::var("SLURM_ARRAY_JOB_ID")
            .ok()
            .zip(std::env::var("SLURM_ARRAY_TASK_ID").ok())
            .map(|(j, t)| format!("{j}_{t}")),
    };
    write_atomically(&f.join(RUNNING), toml::to_string(&me)?.as_bytes())?;
    Ok(Some(lock))
}

/// The output CRCs of `job`'s dependencies, or an error naming the first that is not done. Under Slurm
/// the check is retried for a minute: a shared file system may show another node's `done.toml` late.
fn dependencies(dir: &Path, m: &Manifest, job: &Job) -> Result<Vec<String>> {
    let patience = if std::env::var_os("SLURM_JOB_ID").is_some() {
        60
    } else {
        0
    };
    let t0 = Instant::now();
    loop {
        let mut crcs = Vec::new();
        let mut missing = None;
        for &a in &job.after {
            match state::state(dir, m, &m.jobs[a]) {
                State::Done(d) => crcs.push(d.output_crc),
                s => {
                    missing = Some((a, s));
                    break;
                }
            }
        }
        let Some((a, s)) = missing else {
            return Ok(crcs);
        };
        if t0.elapsed().as_secs() >= patience {
            bail!(
                "job {} needs job {a} ({}) first, which is {}: run it (`pacoh sweep run {} --index {a}`)",
                job.index,
                m.describe(&m.jobs[a]),
                s.name(),
                dir.display()
            );
        }
        std::thread::sleep(std::time::Duration::from_secs(2));
    }
}

/// Runs job `index` of the sweep in `dir`.
pub fn run_job(dir: &Path, index: usize) -> Result<()> {
    let m = Manifest::load(dir)?;
    let job = m.job(index)?;
    if let State::Done(_) = state::state(dir, &m, job) {
        eprintln!("job {index} is done already: {}", m.describe(job));
        return Ok(());
    }
    let after = dependencies(dir, &m, job)?;
    let Some(lock) = claim(dir, &m, job)? else {
        eprintln!("job {index} is done already: {}", m.describe(job));
        return Ok(());
    };
    let f = state::folder(dir, job);
    let out = state::output(dir, job);
    // what an earlier attempt left: never taken for a result
    for stale in [
        f.join(DONE),
        f.join(FAILED),
        sibling(&out, ".source"),
        out.clone(),
    ] {
        std::fs::remove_file(stale).ok();
    }
    eprintln!("job {index}: {}", m.describe(job));
    let t0 = Instant::now();
    let computed = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| compute(dir, &m, job)))
        .unwrap_or_else(|p| {
            let what = p
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            Err(anyhow::anyhow!("panicked: {what}"))
        });
    let result = computed.and_then(|bytes| {
        // a meta job's model file is written (atomically, its fingerprint first) by the meta-training itself
        if !matches!(job.work, Work::Meta { .. }) {
            write_atomically(&out, &bytes)?;
        }
        let done = Done {
            hash: job.hash.clone(),
            output_crc: crc64_hex(&bytes),
            seconds: t0.elapsed().as_secs_f64(),
            after: Some(after),
            binary: Some(state::binary_id()),
        };
        write_atomically(&f.join(DONE), toml::to_string(&done)?.as_bytes())?;
        Ok(())
    });
    if let Err(e) = &result {
        let line = state::one_line(&format!("{e:#}"));
        write_atomically(&f.join(FAILED), format!("{line}\n").as_bytes()).ok();
    } else {
        eprintln!("job {index}: done in {:.1} s", t0.elapsed().as_secs_f64());
    }
    std::fs::remove_file(f.join(RUNNING)).ok();
    drop(lock);
    result
}

/// The output of `job`: a meta job's model file, an episodes job's CSV.
fn compute(dir: &Path, m: &Manifest, job: &Job) -> Result<Vec<u8>> {
    let cfg = &m.cells[job.cell].config;
    let e = &cfg.experiment;
    let probe = plant::by_name(&e.env, None)?;
    let shape = cfg
        .model
        .shape(probe.obs_dim() + probe.action_dim(), probe.obs_dim());
    match &job.work {
        Work::Meta { model, seed, file } => {
            let progress = Progress::new(0);
            let mut models = SeedModels::at(cfg, *seed, &shape, model_paths(dir, cfg, *seed));
            models.ensure(*model, &progress)?;
            progress.finish();
            let path = dir.join(file);
            let bytes = std::fs::read(&path)
                .with_context(|| format!("meta-training wrote no {}", path.display()))?;
            Ok(bytes)
        }
        Work::Episodes {
            seed,
            task_index,
            task,
            agent,
        } => {
            let progress = Progress::new(e.episodes as u64);
            let mut models = SeedModels::at(cfg, *seed, &shape, model_paths(dir, cfg, *seed));
            let need = agent.meta_model();
            if let Some(path) = model_paths(dir, cfg, *seed).of(need) {
                // loaded, never made here: making it is its meta job's work
                if !path.exists() {
                    bail!(
                        "the model {} of this job's meta job is missing: redo that job",
                        path.display()
                    );
                }
            }
            // a model without a file (the GP agents') is made here, in memory
            models.ensure(need, &progress)?;
            let meta = models.for_agent(need);
            let rows = run_block(
                cfg,
                *agent,
                (Seeds::new(*seed), *task_index, task),
                meta,
                &progress,
                |r| {
                    progress.run.inc(1);
                    progress.println(&format!(
                        "seed {} task {} {}: episode {} return {:.2} ({} steps, {:.1} s, re-fit {:.1} s)",
                        r.seed, r.task, r.agent, r.episode, r.ret, r.steps, r.seconds, r.fit_seconds
                    ));
                },
            )?;
            progress.finish();
            Ok(rows_csv(&e.env, &rows).into_bytes())
        }
    }
}

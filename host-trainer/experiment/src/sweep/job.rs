//! `pacoh sweep run DIR --index I`: one job of the manifest, as a scheduler runs it.
//!
//! A job that is done already does nothing; one whose dependencies are not done refuses; one running
//! elsewhere (its `running.toml` names a live process) refuses. Otherwise it claims its state folder,
//! removes what an earlier attempt left, computes, writes its output atomically and then `done.toml`.
//! A failure writes `failed.txt` (the error), so `pacoh sweep status` can say why.

use std::path::Path;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail};
use firmware_sim::plant;
use pacoh_core::files::{sibling, write_atomically};

use super::plan::{Job, Manifest, Work, crc64_hex, model_paths};
use super::state::{self, DONE, Done, FAILED, RUNNING, Running, State};
use crate::agents::MetaModel;
use crate::priors::SeedModels;
use crate::progress::Progress;
use crate::results::rows_csv;
use crate::run::run_block;
use crate::seeds::Seeds;

/// Claims `job`'s state folder: writes `running.toml` exclusively, replacing a stale one (dead process).
fn claim(dir: &Path, m: &Manifest, job: &Job) -> Result<()> {
    let f = state::folder(dir, job);
    std::fs::create_dir_all(&f).with_context(|| format!("cannot create {}", f.display()))?;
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
    let path = f.join(RUNNING);
    for _ in 0..2 {
        match std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
        {
            Ok(mut file) => {
                use std::io::Write;
                file.write_all(toml::to_string(&me)?.as_bytes())?;
                return Ok(());
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                if let State::Running(r) = state::state(dir, m, job) {
                    bail!(
                        "job {} is running already (process {} on {}): two runs of one job never overlap",
                        job.index,
                        r.pid,
                        r.host
                    );
                }
                // a stale marker: its process is gone
                std::fs::remove_file(&path).ok();
            }
            Err(e) => return Err(e).with_context(|| format!("cannot write {}", path.display())),
        }
    }
    bail!("cannot claim {}", path.display())
}

/// Runs job `index` of the sweep in `dir`.
pub fn run_job(dir: &Path, index: usize) -> Result<()> {
    let m = Manifest::load(dir)?;
    let job = m.job(index)?;
    if let State::Done(_) = state::state(dir, &m, job) {
        eprintln!("job {index} is done already: {}", m.describe(job));
        return Ok(());
    }
    for &a in &job.after {
        let s = state::state(dir, &m, &m.jobs[a]);
        if !matches!(s, State::Done(_)) {
            bail!(
                "job {index} needs job {a} ({}) first, which is {}: run it (`pacoh sweep run {} --index {a}`)",
                m.describe(&m.jobs[a]),
                s.name(),
                dir.display()
            );
        }
    }
    claim(dir, &m, job)?;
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
    let result = compute(dir, &m, job).and_then(|bytes| {
        write_atomically(&out, &bytes)?;
        let done = Done {
            hash: job.hash.clone(),
            output_crc: crc64_hex(&bytes),
            seconds: t0.elapsed().as_secs_f64(),
        };
        write_atomically(&f.join(DONE), toml::to_string(&done)?.as_bytes())?;
        Ok(())
    });
    if let Err(e) = &result {
        write_atomically(&f.join(FAILED), format!("{e:#}\n").as_bytes()).ok();
    } else {
        eprintln!("job {index}: done in {:.1} s", t0.elapsed().as_secs_f64());
    }
    std::fs::remove_file(f.join(RUNNING)).ok();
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
            // the model file is written by the meta-training itself (with its fingerprint beside it)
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
            if need != MetaModel::Nothing {
                models.ensure(need, &progress)?;
            }
            let meta = (models.priors.as_ref(), models.grbal.as_ref());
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

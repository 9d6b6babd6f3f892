//! `pacoh sweep local DIR -j N`: the manifest on this machine with N workers, with the semantics of the Slurm
//! arrays: each job is its own `pacoh sweep run DIR --index I` process (its log in `logs/job-NNNNN.log`),
//! started once the jobs it depends on are done; done jobs are skipped, failed and missing ones run; the merge
//! follows when every job is done. One local runner per sweep folder at a time (`local.lock`).

use std::path::Path;
use std::process::Command;
use std::sync::{Condvar, Mutex};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};

use super::merge::{merge, ranges_capped};
use super::plan::Manifest;
use super::state::{self, State};
use pacoh_core::files::{Locked, try_lock};

/// The lock of a local runner (`local.lock`, held with `flock` while it runs; released by the kernel however
/// it ends).
struct Lock(#[allow(dead_code)] std::fs::File);

impl Lock {
    /// Takes `dir/local.lock`, refusing while another runner holds it.
    fn take(dir: &Path) -> Result<Self> {
        use std::io::Write;
        let path = dir.join("local.lock");
        let mut f =
            match try_lock(&path).with_context(|| format!("cannot open {}", path.display()))? {
                Locked::Held(f) => f,
                Locked::Busy => {
                    let who = std::fs::read_to_string(&path).unwrap_or_default();
                    bail!(
                        "another `pacoh sweep local` ({}) runs {} already",
                        who.trim(),
                        dir.display()
                    );
                }
                Locked::Unsupported(f, e) => {
                    eprintln!(
                        "warning: cannot lock {} ({e}); going on without the lock",
                        path.display()
                    );
                    f
                }
            };
        f.set_len(0)?;
        writeln!(
            f,
            "process {} on {}",
            std::process::id(),
            state::host_name()
        )?;
        Ok(Self(f))
    }
}

/// Prints `line` above the bar (or plainly, when the bar is hidden: output to a file or a pipe).
fn say(bar: &ProgressBar, line: String) {
    if bar.is_hidden() {
        eprintln!("{line}");
    } else {
        bar.println(line);
    }
}

/// What the workers share.
struct Queue {
    /// Jobs not started yet.
    pending: Vec<usize>,
    /// Per job: `Some(true)` done, `Some(false)` failed or skipped, `None` not finished.
    finished: Vec<Option<bool>>,
    /// Jobs that failed (or were skipped because a dependency failed).
    failed: Vec<usize>,
}

/// `pacoh sweep local`: runs every job not done yet (of `only` and their dependencies, when given) with
/// `workers` processes, then merges (partially, when jobs outside `only` are not done).
pub fn local(dir: &Path, workers: usize, only: Option<&[usize]>) -> Result<()> {
    if workers == 0 {
        bail!("-j must be at least 1");
    }
    let dir = crate::slurm::absolute(dir)?;
    let m = Manifest::load(&dir)?;
    let _lock = Lock::take(&dir)?;
    let states = state::states(&dir, &m);
    if let Some((j, State::Running(r))) = m
        .jobs
        .iter()
        .zip(&states)
        .find(|(_, s)| matches!(s, State::Running(_)))
    {
        bail!(
            "job {} runs already (process {} on {}): wait for it, or stop it, before running the sweep here",
            j.index,
            r.pid,
            r.host
        );
    }
    let finished: Vec<Option<bool>> = states
        .iter()
        .map(|s| matches!(s, State::Done(_)).then_some(true))
        .collect();
    let mut wanted = vec![only.is_none(); m.jobs.len()];
    for &i in only.unwrap_or_default() {
        m.job(i)?;
        wanted[i] = true;
    }
    // the dependencies of a wanted job are wanted (they come before it in the manifest)
    for i in (0..m.jobs.len()).rev() {
        if wanted[i] {
            for &a in &m.jobs[i].after {
                wanted[a] = true;
            }
        }
    }
    let pending: Vec<usize> = (0..m.jobs.len())
        .filter(|&i| wanted[i] && finished[i].is_none())
        .collect();
    let todo = pending.len();
    std::fs::create_dir_all(dir.join("logs"))?;
    let exe = std::env::current_exe().context("cannot find the pacoh binary")?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads =
        std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| (cores / workers).max(1).to_string());
    eprintln!(
        "{}: {todo} of {} jobs to run, {workers} at a time ({threads} threads each)",
        dir.display(),
        m.jobs.len()
    );
    let bar = ProgressBar::new(todo as u64).with_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} jobs, eta {eta} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let queue = Mutex::new(Queue {
        pending,
        finished,
        failed: Vec::new(),
    });
    let wake = Condvar::new();
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                loop {
                    // the next job whose dependencies are done; skip those whose dependencies failed
                    let next = {
                        let mut q = queue.lock().unwrap_or_else(|p| p.into_inner());
                        loop {
                            if q.pending.is_empty() {
                                break None;
                            }
                            let pick = q.pending.iter().position(|&i| {
                                m.jobs[i].after.iter().all(|&a| q.finished[a] == Some(true))
                            });
                            if let Some(p) = pick {
                                break Some(q.pending.remove(p));
                            }
                            let blocked = q.pending.iter().position(|&i| {
                                m.jobs[i]
                                    .after
                                    .iter()
                                    .any(|&a| q.finished[a] == Some(false))
                            });
                            if let Some(p) = blocked {
                                let i = q.pending.remove(p);
                                q.finished[i] = Some(false);
                                q.failed.push(i);
                                bar.inc(1);
                                say(
                                    &bar,
                                    format!(
                                        "job {i} skipped: a job it needs failed ({})",
                                        m.describe(&m.jobs[i])
                                    ),
                                );
                                wake.notify_all();
                                continue;
                            }
                            q = wake.wait(q).unwrap_or_else(|p| p.into_inner());
                        }
                    };
                    let Some(i) = next else { break };
                    let t0 = Instant::now();
                    let log = dir.join("logs").join(format!("job-{i:05}.log"));
                    let ok = std::fs::File::create(&log)
                        .and_then(|f| {
                            let err = f.try_clone()?;
                            Command::new(&exe)
                                .args(["sweep", "run"])
                                .arg(&dir)
                                .args(["--index", &i.to_string()])
                                .env("RAYON_NUM_THREADS", &threads)
                                .stdout(f)
                                .stderr(err)
                                .status()
                        })
                        .map(|s| s.success())
                        .unwrap_or(false);
                    let mut q = queue.lock().unwrap_or_else(|p| p.into_inner());
                    q.finished[i] = Some(ok);
                    let what = m.describe(&m.jobs[i]);
                    if ok {
                        say(
                            &bar,
                            format!(
                                "job {i} done in {:.1} s: {what}",
                                t0.elapsed().as_secs_f64()
                            ),
                        );
                    } else {
                        q.failed.push(i);
                        say(
                            &bar,
                            format!("job {i} failed: {what} (log: {})", log.display()),
                        );
                    }
                    bar.inc(1);
                    wake.notify_all();
                }
            });
        }
    });
    bar.finish_and_clear();
    let mut failed = queue.into_inner().unwrap_or_else(|p| p.into_inner()).failed;
    failed.sort_unstable();
    if !failed.is_empty() {
        bail!(
            "{} of {todo} jobs failed or were skipped (jobs {}; logs in {}); `pacoh sweep local` again retries them",
            failed.len(),
            ranges_capped(&failed, 20),
            dir.join("logs").display()
        );
    }
    let all_done = state::states(&dir, &m)
        .iter()
        .all(|s| matches!(s, State::Done(_)));
    merge(&dir, !all_done)
}

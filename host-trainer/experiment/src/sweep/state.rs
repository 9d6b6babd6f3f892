//! Where a sweep job stands, read from its state folder (`jobs/NNNNN/`):
//!
//! - `running.toml`: written (exclusively) when the job starts: pid, host, start time, Slurm array job;
//! - `failed.txt`: the error of a job that failed;
//! - `done.toml`: written last, after the job's output: the job's hash and the CRC-64 of its output file
//!   (`episodes.csv`, or the model file of a meta job).
//!
//! A job is done only when `done.toml` matches the manifest's hash for it and its output still has the
//! recorded CRC: a truncated or replaced output is redone, never merged. A `running.toml` whose process is
//! gone (a killed or timed-out job) reads as failed.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use super::plan::{Job, Manifest, Work};
use crate::results::read_rows;
use pacoh_learn::util::hash::crc64_hex;

/// The running marker.
pub const RUNNING: &str = "running.toml";
/// The error of a failed job.
pub const FAILED: &str = "failed.txt";
/// The done marker.
pub const DONE: &str = "done.toml";
/// An episodes job's rows.
pub const EPISODES: &str = "episodes.csv";

/// What `running.toml` holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Running {
    /// The job's process.
    pub pid: u32,
    /// Its host.
    pub host: String,
    /// Its start, in seconds since the Unix epoch.
    pub started: u64,
    /// `ARRAYJOB_TASK` under Slurm.
    pub slurm: Option<String>,
}

/// What `done.toml` holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Done {
    /// The job's hash in the manifest that ran it.
    pub hash: String,
    /// CRC-64 of its output file.
    pub output_crc: String,
    /// Its wall time (s).
    pub seconds: f64,
    /// The output CRCs of the jobs it depended on, when it started (a job made from a model that was redone
    /// since is not done). Absent in markers written before this was recorded.
    #[serde(default)]
    pub after: Option<Vec<String>>,
    /// The binary that ran it ([`binary_id`]).
    #[serde(default)]
    pub binary: Option<String>,
}

/// The running binary: its package version and the CRC-64 of its file (jobs of one merge should share it).
pub fn binary_id() -> String {
    let crc = std::env::current_exe()
        .and_then(std::fs::read)
        .map_or_else(|_| "unknown".into(), |b| crc64_hex(&b));
    format!("pacoh {} ({crc})", env!("CARGO_PKG_VERSION"))
}

/// The job lock in a state folder: held (`flock`) by the process that runs the job, released by the kernel
/// when it ends, however it ends.
pub const LOCK: &str = "lock";

/// Where a job stands.
#[derive(Clone, Debug, PartialEq)]
pub enum State {
    /// Its output is there and intact.
    Done(Done),
    /// Its process is running (or, on another host, was not seen to stop).
    Running(Running),
    /// It failed, was stopped while running, or its output is damaged: the reason.
    Failed(String),
    /// It never ran.
    Missing,
}

impl State {
    /// Its name in `pacoh sweep status`.
    pub fn name(&self) -> &'static str {
        match self {
            State::Done(_) => "done",
            State::Running(_) => "running",
            State::Failed(_) => "failed",
            State::Missing => "missing",
        }
    }
}

/// This machine's host name.
pub fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .or_else(|_| std::env::var("HOSTNAME"))
        .unwrap_or_else(|_| "unknown".into())
}

/// Whether the process of `r` still runs: by its pid on this host; on another host by `squeue` when it was a
/// Slurm job and `squeue` is here (otherwise it is taken to run).
pub fn alive(r: &Running) -> bool {
    if r.host == host_name() {
        return Path::new(&format!("/proc/{}", r.pid)).exists();
    }
    match &r.slurm {
        // `squeue` lists a task while it is pending or running, prints nothing for an ended one still in
        // the controller's memory, and fails once the controller has forgotten it: both mean gone
        Some(id) => match std::process::Command::new("squeue")
            .args(["-h", "-j", id, "-o", "%T"])
            .output()
        {
            Ok(o) => {
                o.status.success()
                    && String::from_utf8_lossy(&o.stdout).lines().any(|l| {
                        matches!(
                            l.trim(),
                            "PENDING"
                                | "RUNNING"
                                | "CONFIGURING"
                                | "COMPLETING"
                                | "SUSPENDED"
                                | "REQUEUED"
                                | "RESIZING"
                                | "SIGNALING"
                                | "STAGE_OUT"
                        )
                    })
            }
            // no `squeue` here: it cannot be told, so it is taken to run
            Err(_) => true,
        },
        None => true,
    }
}

/// The state folder of `job` in the sweep folder `dir`.
pub fn folder(dir: &Path, job: &Job) -> PathBuf {
    dir.join(&job.folder)
}

/// The output file of `job`.
pub fn output(dir: &Path, job: &Job) -> PathBuf {
    match &job.work {
        Work::Meta { file, .. } => dir.join(file),
        Work::Episodes { .. } => folder(dir, job).join(EPISODES),
    }
}

/// Reads a TOML marker, `None` when absent or unreadable.
fn marker<T: for<'de> Deserialize<'de>>(path: &Path) -> Option<T> {
    toml::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

/// Where `job` of manifest `m` in the sweep folder `dir` stands.
pub fn state(dir: &Path, m: &Manifest, job: &Job) -> State {
    let f = folder(dir, job);
    if f.join(DONE).exists() {
        return match check_done(dir, m, job) {
            Ok(d) => State::Done(d),
            Err(e) => State::Failed(format!("{e:#}")),
        };
    }
    if let Some(r) = marker::<Running>(&f.join(RUNNING)) {
        return if alive(&r) {
            State::Running(r)
        } else {
            State::Failed(format!(
                "stopped while running (process {} on {} is gone: killed, cancelled or out of time)",
                r.pid, r.host
            ))
        };
    }
    if let Ok(e) = std::fs::read_to_string(f.join(FAILED)) {
        return State::Failed(one_line(&e));
    }
    State::Missing
}

/// `text` on one line (its lines joined by `; `).
pub fn one_line(text: &str) -> String {
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join("; ")
}

/// The output CRC of job `index` when it is done (its marker only: the output itself is checked by
/// [`state`]).
pub fn done_crc(dir: &Path, m: &Manifest, index: usize) -> Option<String> {
    let j = m.jobs.get(index)?;
    marker::<Done>(&folder(dir, j).join(DONE)).map(|d| d.output_crc)
}

/// The done marker of `job` when its output is intact, otherwise why not.
fn check_done(dir: &Path, m: &Manifest, job: &Job) -> Result<Done> {
    let f = folder(dir, job);
    let d: Done = marker(&f.join(DONE)).context("done.toml unreadable")?;
    if d.hash != job.hash {
        bail!(
            "done under another plan (hash {}, this plan {})",
            d.hash,
            job.hash
        );
    }
    let out = output(dir, job);
    let bytes = std::fs::read(&out).with_context(|| format!("output {} missing", out.display()))?;
    if crc64_hex(&bytes) != d.output_crc {
        bail!(
            "output {} damaged (not what the job wrote: truncated or replaced)",
            out.display()
        );
    }
    if let Some(after) = &d.after {
        for (&a, crc) in job.after.iter().zip(after) {
            if done_crc(dir, m, a).as_ref() != Some(crc) {
                bail!("made from an output of job {a} that was redone or removed since: redo it");
            }
        }
    }
    if let Work::Episodes {
        seed, task, agent, ..
    } = &job.work
    {
        let rows = read_rows(&String::from_utf8_lossy(&bytes))?;
        let e = &m.cells[job.cell].config.experiment;
        let ours = rows
            .iter()
            .all(|r| r.seed == *seed && &r.task == task && r.agent == agent.name());
        if rows.len() != e.episodes || !ours {
            bail!(
                "output {} holds other episodes than the job's",
                out.display()
            );
        }
    }
    Ok(d)
}

/// The states of every job of `m`.
pub fn states(dir: &Path, m: &Manifest) -> Vec<State> {
    m.jobs.iter().map(|j| state(dir, m, j)).collect()
}

//! `pacoh sweep` on a real Slurm: a single-node cluster (munged, slurmctld, slurmd from Debian's `slurm-wlm`
//! and `munge`, which `scripts/setup.sh` installs) started by this test with a configuration it writes, a
//! small car sweep submitted with `pacoh sweep slurm --submit`, one array task cancelled mid-run, one job's
//! output truncated; each fault is seen by `pacoh sweep status`, refused by the merge, and repaired by
//! resubmitting only what is missing, and the merged `episodes.csv` equals a single-process
//! `pacoh experiment` of the same grid. Every daemon the test starts is stopped by its pid.
//!
//! Set `PACOH_SKIP_SLURM_TEST=1` to skip it on a machine without Slurm (CI never does).

mod common;

use std::time::Duration;

use common::cluster::{Cluster, job_id, ok, run, skip_without_slurm, stop_and_check, wait_for};
use common::{computed_columns, s};

/// The tiny car grid: 2 seeds × 2 agents (PACOH-RL, whose episode jobs last a few seconds, and the oracle).
const SWEEP: &str = r#"
[sweep]
seeds = 2
[experiment]
env = "car"
agents = ["pacoh-rl", "oracle"]
train_tasks = 2
meta_episodes = 1
test_tasks = 1
episodes = 3
[planner]
horizon = 6
population = 40
iterations = 2
[meta_train]
iterations = 100
[adapt]
iterations = 300
"#;

#[test]
fn a_sweep_on_a_real_slurm_survives_a_cancelled_task_and_a_truncated_output() {
    if skip_without_slurm() {
        return;
    }
    let cluster = Cluster::start();
    let work = tempfile::tempdir().unwrap();
    let sweep = work.path().join("sweep.toml");
    std::fs::write(&sweep, SWEEP).unwrap();
    let dir = work.path().join("sweep");
    ok(
        cluster.pacoh(&["sweep", "plan", "--config", s(&sweep), "--out", s(&dir)]),
        "plan",
    );
    // rows: 0 and 1 the meta jobs of the two seeds; 2 and 3 PACOH-RL and the oracle on the first seed's task,
    // 4 and 5 the same on the second seed's
    let out = ok(
        cluster.pacoh(&["sweep", "slurm", s(&dir), "--submit", "--throttle", "2"]),
        "sweep slurm",
    );
    let episodes = job_id(&out, "episodes").expect(&out);
    assert!(
        job_id(&out, "meta").is_some() && job_id(&out, "merge").is_some(),
        "{out}"
    );
    // cancel array task 4 (PACOH-RL on the second seed's task) while it runs
    let victim = dir.join("jobs/00004/running.toml");
    wait_for("job 4 to start", Duration::from_secs(300), || {
        victim.exists()
    });
    ok(
        run(cluster.cmd("scancel").arg(format!("{episodes}_4"))),
        "scancel",
    );
    cluster.drain();
    let status = ok(cluster.pacoh(&["sweep", "status", s(&dir)]), "status");
    assert!(
        status.contains("5 done, 0 running, 1 failed, 0 missing"),
        "{status}\n{}",
        cluster.log()
    );
    assert!(
        status
            .lines()
            .any(|l| l.trim_start().starts_with("4 failed") && l.contains("stopped while running")),
        "{status}"
    );
    // the merge job never ran (its dependency failed), and a merge by hand is refused
    assert!(!dir.join("episodes.csv").exists());
    let merge = cluster.pacoh(&["sweep", "merge", s(&dir)]);
    assert!(!merge.status.success());
    assert!(String::from_utf8_lossy(&merge.stderr).contains("(jobs 4)"));
    // resubmitting submits job 4 alone, and the merge after it
    let out = ok(
        cluster.pacoh(&["sweep", "slurm", s(&dir), "--submit"]),
        "resubmit",
    );
    assert!(out.contains("0 meta and 1 episodes jobs to run"), "{out}");
    cluster.drain();
    let merged = std::fs::read_to_string(dir.join("episodes.csv"))
        .unwrap_or_else(|_| panic!("no merged episodes.csv\n{}", cluster.log()));
    // the same grid in one process
    let single = work.path().join("single");
    let cell_config = dir.join("cells/c000/config.toml");
    ok(
        cluster.pacoh(&[
            "experiment",
            "--config",
            s(&cell_config),
            "--out",
            s(&single),
        ]),
        "experiment",
    );
    let reference = std::fs::read_to_string(single.join("episodes.csv")).unwrap();
    assert_eq!(computed_columns(&merged), computed_columns(&reference));
    assert_eq!(merged.lines().count(), 1 + 2 * 2 * 3);
    // a truncated output is redone, never merged
    let victim = dir.join("jobs/00003/episodes.csv");
    let text = std::fs::read_to_string(&victim).unwrap();
    std::fs::write(&victim, &text[..text.len() / 2]).unwrap();
    let status = ok(cluster.pacoh(&["sweep", "status", s(&dir)]), "status");
    assert!(
        status
            .lines()
            .any(|l| l.trim_start().starts_with("3 failed") && l.contains("damaged")),
        "{status}"
    );
    assert!(!cluster.pacoh(&["sweep", "merge", s(&dir)]).status.success());
    std::fs::remove_file(dir.join("episodes.csv")).unwrap();
    let out = ok(
        cluster.pacoh(&["sweep", "slurm", s(&dir), "--submit"]),
        "resubmit",
    );
    assert!(out.contains("0 meta and 1 episodes jobs to run"), "{out}");
    cluster.drain();
    let merged = std::fs::read_to_string(dir.join("episodes.csv")).unwrap();
    assert_eq!(computed_columns(&merged), computed_columns(&reference));
    let status = ok(cluster.pacoh(&["sweep", "status", s(&dir)]), "status");
    assert!(
        status.contains("6 done, 0 running, 0 failed, 0 missing"),
        "{status}"
    );
    stop_and_check(cluster);
}

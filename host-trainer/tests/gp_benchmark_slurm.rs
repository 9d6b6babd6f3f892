//! `pacoh gp-benchmark --slurm` on a real Slurm (the single-node cluster of `common::cluster`): a toy
//! benchmark of two models × two initialisations submitted as one array per model and a report job; one
//! array task cancelled after its first checkpoint, one done job's file truncated. Each is listed by
//! `--slurm` without `--submit`, the report never runs while a job is missing, resubmitting submits only
//! what is missing (the cancelled job going on from its checkpoint), and the jobs, the table and the curves
//! equal a single-process `pacoh gp-benchmark` of the same configuration.
//!
//! Set `PACOH_SKIP_SLURM_TEST=1` to skip it on a machine without Slurm (CI never does).

mod common;

use std::path::Path;
use std::time::Duration;

use common::cluster::{Cluster, job_id, ok, run, skip_without_slurm, stop_and_check, wait_for};
use common::{GP_BENCHMARK_TOY as TOY, assert_same_toy_benchmark, read, s};

/// The report job's logs in `dir/logs`.
fn report_logs(dir: &Path) -> usize {
    std::fs::read_dir(dir.join("logs"))
        .map(|d| {
            d.flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with("slurm-report-"))
                .count()
        })
        .unwrap_or(0)
}

#[test]
fn a_gp_benchmark_on_a_real_slurm_survives_a_cancelled_task_and_a_truncated_job() {
    if skip_without_slurm() {
        return;
    }
    let cluster = Cluster::start();
    let work = tempfile::tempdir().unwrap();
    let config = work.path().join("toy.toml");
    std::fs::write(&config, TOY).unwrap();
    let dir = work.path().join("bench");
    let slurm = |extra: &[&str]| {
        let mut args = vec!["gp-benchmark", "--config", s(&config), "--out", s(&dir)];
        args.extend_from_slice(extra);
        cluster.pacoh(&args)
    };
    let out = ok(
        slurm(&["--slurm", "--submit", "--throttle", "2"]),
        "--slurm",
    );
    assert!(
        out.contains("0 jobs done, 0 running, 4 to run (ml-gp 1-2; sgp-i 1-2)"),
        "{out}"
    );
    let ml_gp = job_id(&out, "ml-gp").expect(&out);
    assert!(
        job_id(&out, "sgp-i").is_some() && job_id(&out, "report").is_some(),
        "{out}"
    );
    // while it is queued, another submission is refused, and a listing writes nothing
    let again = slurm(&["--slurm", "--submit"]);
    assert!(
        !again.status.success()
            && String::from_utf8_lossy(&again.stderr).contains("still queued or running"),
        "{again:?}"
    );
    let listed = ok(slurm(&["--slurm"]), "--slurm while queued");
    assert!(listed.contains("nothing written"), "{listed}");
    // cancel ML-GP's second initialisation once it has a checkpoint to go on from
    let victim = dir.join("jobs/ml-gp-init02");
    wait_for(
        "ML-GP's initialisation 2 to checkpoint",
        Duration::from_secs(300),
        || victim.with_extension("checkpoint").exists(),
    );
    ok(
        run(cluster.cmd("scancel").arg(format!("{ml_gp}_2"))),
        "scancel",
    );
    cluster.drain();
    assert!(
        !victim.with_extension("csv").exists(),
        "the job ended before it was cancelled (a faster machine than this test expects)"
    );
    let listed = ok(slurm(&["--slurm"]), "--slurm without --submit");
    assert!(
        listed.contains("ml-gp initialisation 2: stopped: goes on from its checkpoint")
            && listed.contains("3 jobs done, 0 running, 1 to run (ml-gp 2)"),
        "{listed}\n{}",
        cluster.log()
    );
    assert_eq!(
        report_logs(&dir),
        0,
        "the report ran before every job was done"
    );
    let out = ok(slurm(&["--slurm", "--submit"]), "resubmit");
    assert!(
        out.contains("1 to run (ml-gp 2)") && job_id(&out, "sgp-i").is_none(),
        "{out}"
    );
    cluster.drain();
    assert_eq!(report_logs(&dir), 1, "{}", cluster.log());
    assert!(
        read(&victim.with_extension("log")).contains("resumed from"),
        "the cancelled job started over"
    );
    // the same benchmark in one process
    let single = work.path().join("single");
    ok(
        cluster.pacoh(&["gp-benchmark", "--config", s(&config), "--out", s(&single)]),
        "gp-benchmark",
    );
    let same = |what: &str| assert_same_toy_benchmark(&dir, &single, what);
    same("after the resubmission");
    // a truncated job file is run again, and the report follows it
    let damaged = dir.join("jobs/sgp-i-init01.csv");
    let text = read(&damaged);
    std::fs::write(&damaged, &text[..text.len() / 2]).unwrap();
    let out = ok(slurm(&["--slurm", "--submit"]), "resubmit the damaged job");
    assert!(
        out.contains("3 jobs done, 0 running, 1 to run (sgp-i 1)"),
        "{out}"
    );
    cluster.drain();
    assert_eq!(report_logs(&dir), 2, "{}", cluster.log());
    same("after the damaged job");
    stop_and_check(cluster);
}

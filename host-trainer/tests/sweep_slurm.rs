//! `pacoh sweep` on a real Slurm: a single-node cluster (munged, slurmctld, slurmd from Debian's `slurm-wlm`
//! and `munge`, which `scripts/setup.sh` installs) started by this test with a configuration it writes, a
//! small car sweep submitted with `pacoh sweep slurm --submit`, one array task cancelled mid-run, one job's
//! output truncated; each fault is seen by `pacoh sweep status`, refused by the merge, and repaired by
//! resubmitting only what is missing, and the merged `episodes.csv` equals a single-process
//! `pacoh experiment` of the same grid. Every daemon the test starts is stopped by its pid.
//!
//! Set `PACOH_SKIP_SLURM_TEST=1` to skip it on a machine without Slurm (CI never does).

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use common::{computed_columns, s};

/// A single-node Slurm cluster in a temporary folder.
struct Cluster {
    dir: tempfile::TempDir,
    conf: PathBuf,
    /// The daemons' pid files, in the order they started (stopped in the reverse order).
    pid_files: Vec<PathBuf>,
}

/// Runs `cmd` and returns its output, panicking when it cannot start.
fn run(cmd: &mut Command) -> Output {
    cmd.output()
        .unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}"))
}

/// Asserts success, returns stdout.
fn ok(o: Output, what: &str) -> String {
    assert!(
        o.status.success(),
        "{what} failed:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Two free TCP ports on the loopback.
fn free_ports() -> (u16, u16) {
    let a = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let b = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    (
        a.local_addr().unwrap().port(),
        b.local_addr().unwrap().port(),
    )
}

fn wait_for(what: &str, limit: Duration, mut done: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !done() {
        assert!(t0.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn pid_of(file: &Path) -> Option<u32> {
    std::fs::read_to_string(file).ok()?.trim().parse().ok()
}

impl Cluster {
    fn start() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        for sub in ["munge", "state", "spool", "log"] {
            std::fs::create_dir_all(d.join(sub)).unwrap();
        }
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(d.join("munge"), std::fs::Permissions::from_mode(0o700)).unwrap();
        let key = d.join("munge/munge.key");
        ok(
            run(Command::new("mungekey")
                .args(["--create", "--force", "--keyfile"])
                .arg(&key)),
            "mungekey",
        );
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
        let sock = d.join("munge/sock");
        let munge_pid = d.join("munge/munged.pid");
        let mut cluster = Self {
            conf: d.join("slurm.conf"),
            pid_files: vec![],
            dir,
        };
        let d = cluster.dir.path().to_path_buf();
        ok(
            run(Command::new("munged")
                .arg("--force")
                .arg(format!("--socket={}", sock.display()))
                .arg(format!("--key-file={}", key.display()))
                .arg(format!("--log-file={}", d.join("log/munged.log").display()))
                .arg(format!("--pid-file={}", munge_pid.display()))
                .arg(format!("--seed-file={}", d.join("munge/seed").display()))),
            "munged",
        );
        cluster.pid_files.push(munge_pid);
        let host = ok(run(Command::new("hostname").arg("-s")), "hostname")
            .trim()
            .to_string();
        let (ctld_port, d_port) = free_ports();
        let p = |f: &str| d.join(f).display().to_string();
        let conf = format!(
            "ClusterName=pacohtest\nSlurmctldHost={host}\nSlurmctldPort={ctld_port}\nSlurmdPort={d_port}\n\
             AuthType=auth/munge\nAuthInfo=socket={}\nCredType=cred/munge\nSlurmUser=root\nSlurmdUser=root\n\
             StateSaveLocation={}\nSlurmdSpoolDir={}\nSlurmctldPidFile={}\nSlurmdPidFile={}\n\
             SlurmctldLogFile={}\nSlurmdLogFile={}\nProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\n\
             JobAcctGatherType=jobacct_gather/none\nAccountingStorageType=accounting_storage/none\n\
             SchedulerType=sched/backfill\nSelectType=select/cons_tres\nSelectTypeParameters=CR_Core\n\
             ReturnToService=2\nMpiDefault=none\nSwitchType=switch/none\nKillWait=2\n\
             NodeName={host} CPUs=2 RealMemory=4000 State=UNKNOWN\n\
             PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP\n",
            sock.display(),
            p("state"),
            p("spool"),
            p("slurmctld.pid"),
            p("slurmd.pid"),
            p("log/slurmctld.log"),
            p("log/slurmd.log"),
        );
        std::fs::write(&cluster.conf, conf).unwrap();
        for (daemon, pid) in [("slurmctld", "slurmctld.pid"), ("slurmd", "slurmd.pid")] {
            ok(
                run(Command::new(daemon).arg("-f").arg(&cluster.conf)),
                daemon,
            );
            cluster.pid_files.push(d.join(pid));
        }
        wait_for("the node to be idle", Duration::from_secs(60), || {
            let o = cluster.cmd("sinfo").args(["-h", "-o", "%T"]).output();
            o.is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "idle")
        });
        cluster
    }

    /// A command with this cluster's configuration.
    fn cmd(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf);
        c
    }

    /// `pacoh` with this cluster's configuration.
    fn pacoh(&self, args: &[&str]) -> Output {
        let mut c = Command::new(env!("CARGO_BIN_EXE_pacoh"));
        c.env("SLURM_CONF", &self.conf).args(args);
        run(&mut c)
    }

    /// Waits until no job is pending or running.
    fn drain(&self) {
        wait_for("the queue to drain", Duration::from_secs(600), || {
            let o = self.cmd("squeue").args(["-h", "-o", "%i"]).output();
            o.is_ok_and(|o| o.status.success() && o.stdout.trim_ascii().is_empty())
        });
    }

    fn log(&self) -> String {
        let d = self.dir.path().join("log");
        ["slurmctld.log", "slurmd.log"]
            .iter()
            .map(|f| {
                let t = std::fs::read_to_string(d.join(f)).unwrap_or_default();
                let tail: Vec<&str> = t.lines().rev().take(15).collect();
                format!(
                    "--- {f}\n{}",
                    tail.into_iter().rev().collect::<Vec<_>>().join("\n")
                )
            })
            .collect()
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        self.cmd("scancel").arg("--user=root").output().ok();
        // slurmd, then slurmctld, then munged
        for f in self.pid_files.iter().rev() {
            if let Some(pid) = pid_of(f) {
                Command::new("kill").arg(pid.to_string()).output().ok();
                let t0 = Instant::now();
                while Path::new(&format!("/proc/{pid}")).exists() && t0.elapsed().as_secs() < 10 {
                    std::thread::sleep(Duration::from_millis(50));
                }
                if Path::new(&format!("/proc/{pid}")).exists() {
                    Command::new("kill")
                        .args(["-9", &pid.to_string()])
                        .output()
                        .ok();
                }
            }
        }
    }
}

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

/// The id after `submitted NAME: job ` in `pacoh sweep slurm`'s output.
fn job_id(out: &str, name: &str) -> Option<String> {
    let prefix = format!("submitted {name}: job ");
    out.lines()
        .find_map(|l| l.strip_prefix(&prefix).map(str::to_string))
}

#[test]
fn a_sweep_on_a_real_slurm_survives_a_cancelled_task_and_a_truncated_output() {
    if std::env::var_os("PACOH_SKIP_SLURM_TEST").is_some() {
        eprintln!("skipped: PACOH_SKIP_SLURM_TEST is set");
        return;
    }
    assert!(
        Command::new("slurmctld").arg("-V").output().is_ok(),
        "Slurm is not installed: run `bash scripts/setup.sh` (it installs slurm-wlm and munge)"
    );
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
    let pids: Vec<u32> = cluster.pid_files.iter().filter_map(|f| pid_of(f)).collect();
    assert_eq!(
        pids.len(),
        3,
        "munged, slurmctld and slurmd each wrote a pid file"
    );
    drop(cluster);
    for pid in pids {
        assert!(
            !Path::new(&format!("/proc/{pid}")).exists(),
            "daemon {pid} still runs"
        );
    }
}

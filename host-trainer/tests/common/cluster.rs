//! A single-node Slurm cluster for the tests that submit to a real Slurm: munged, slurmctld and slurmd
//! (Debian's `slurm-wlm` and `munge`, which `scripts/setup.sh` installs) started in a temporary folder
//! with a configuration written here, and stopped by their pids when the cluster is dropped.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

/// A single-node Slurm cluster in a temporary folder.
pub struct Cluster {
    dir: tempfile::TempDir,
    /// Its `slurm.conf` (what `SLURM_CONF` names for its clients).
    pub conf: PathBuf,
    /// The daemons' pid files, in the order they started (stopped in the reverse order).
    pub pid_files: Vec<PathBuf>,
}

/// Runs `cmd` and returns its output, panicking when it cannot start.
pub fn run(cmd: &mut Command) -> Output {
    cmd.output()
        .unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}"))
}

/// Asserts success, returns stdout.
pub fn ok(o: Output, what: &str) -> String {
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

/// Waits until `done`, panicking after `limit`.
pub fn wait_for(what: &str, limit: Duration, mut done: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !done() {
        assert!(t0.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The pid in a pid file.
pub fn pid_of(file: &Path) -> Option<u32> {
    std::fs::read_to_string(file).ok()?.trim().parse().ok()
}

impl Cluster {
    /// Starts the daemons and waits for the node to be idle.
    pub fn start() -> Self {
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
    pub fn cmd(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf);
        c
    }

    /// `pacoh` with this cluster's configuration.
    pub fn pacoh(&self, args: &[&str]) -> Output {
        let mut c = Command::new(env!("CARGO_BIN_EXE_pacoh"));
        c.env("SLURM_CONF", &self.conf).args(args);
        run(&mut c)
    }

    /// Waits until no job is pending or running.
    pub fn drain(&self) {
        wait_for("the queue to drain", Duration::from_secs(600), || {
            let o = self.cmd("squeue").args(["-h", "-o", "%i"]).output();
            o.is_ok_and(|o| o.status.success() && o.stdout.trim_ascii().is_empty())
        });
    }

    /// The last lines of the daemons' logs (for failure messages).
    pub fn log(&self) -> String {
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

/// Skips (true) when `PACOH_SKIP_SLURM_TEST` is set; panics with the install step when Slurm is missing.
pub fn skip_without_slurm() -> bool {
    if std::env::var_os("PACOH_SKIP_SLURM_TEST").is_some() {
        eprintln!("skipped: PACOH_SKIP_SLURM_TEST is set");
        return true;
    }
    assert!(
        Command::new("slurmctld").arg("-V").output().is_ok(),
        "Slurm is not installed: run `bash scripts/setup.sh` (it installs slurm-wlm and munge)"
    );
    false
}

/// Stops the cluster and checks that each of its three daemons is gone.
pub fn stop_and_check(cluster: Cluster) {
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

/// The id after `submitted NAME: job ` in a `--submit`'s output.
pub fn job_id(out: &str, name: &str) -> Option<String> {
    let prefix = format!("submitted {name}: job ");
    out.lines()
        .find_map(|l| l.strip_prefix(&prefix).map(str::to_string))
}

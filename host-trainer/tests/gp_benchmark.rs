//! `pacoh gp-benchmark` end to end at toy scale: the files, the table's rows, resuming without rerunning
//! a done job, `--init` running the same job as the whole run, a damaged job run again, a killed job
//! going on from its checkpoint, and the refusals.

use std::path::Path;

use clap::Parser;
use pacoh_host::cli::{Cli, run};

mod common;

use common::{GP_BENCHMARK_TOY as TOY, assert_same_toy_benchmark, read, without_times};

fn bench(dir: &Path, extra: &[&str]) -> anyhow::Result<()> {
    let config = dir.join("toy.toml");
    std::fs::write(&config, TOY).unwrap();
    let mut args = vec![
        "pacoh",
        "gp-benchmark",
        "--config",
        config.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    run(Cli::try_parse_from(args).unwrap())
}

#[test]
fn a_benchmark_writes_its_tables_resumes_and_runs_one_initialisation_alike() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let o = out.to_str().unwrap();
    bench(dir.path(), &["--out", o]).unwrap();
    for f in [
        "config.toml",
        "table.csv",
        "table.md",
        "curve.csv",
        "success.svg",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    let table = read(&out.join("table.csv"));
    let rows: Vec<Vec<&str>> = table
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows.len(), 2, "{table}");
    for (r, model) in rows.iter().zip(["ml-gp", "sgp-i"]) {
        assert_eq!((r[0], r[1]), (model, "2"), "{table}");
        // the figures recounted from the jobs' rows: trials (attempts aside) × 3 s over the tasks of
        // a split, averaged over the two initialisations; single shots over every first-trial row
        // (no SGP-I from scratch here, so no random first test trial)
        let (mut train, mut test, mut shots) = (0.0, 0.0, 0.0);
        for init in ["01", "02"] {
            let job = read(&out.join(format!("jobs/{model}-init{init}.csv")));
            let trials = |split: &str| {
                job.lines()
                    .filter(|l| l.contains(&format!(",{split},")) && !l.contains(",attempt,"))
                    .count() as f64
            };
            train += 3.0 * trials("train") / 6.0 / 2.0;
            test += 3.0 * trials("test") / 4.0 / 2.0;
            let first: Vec<&str> = job.lines().filter(|l| l.contains(",test,1,")).collect();
            let ok = first
                .iter()
                .filter(|l| l.split(',').nth(8) == Some("1"))
                .count();
            shots += ok as f64 / first.len() as f64 / 2.0;
        }
        let num = |c: usize| r[c].parse::<f64>().unwrap();
        assert!((num(2) - train).abs() < 0.006, "{table}: train {train}");
        assert!((num(4) - test).abs() < 0.006, "{table}: test {test}");
        assert!(
            (num(6) - shots).abs() < 0.0006,
            "{table}: single shot {shots}"
        );
        // 2 initialisations × 6 training and 4 test tasks
        assert!(r[8].ends_with("/12") && r[9].ends_with("/8"), "{table}");
    }
    // the curve: 2 models × 2 splits × 2 trials
    let curve = read(&out.join("curve.csv"));
    assert_eq!(curve.lines().count(), 1 + 8);
    // table.md: the trials at which the curve's mean share of test tasks reaches 80 % and 90 %, and
    // the paper's Table 2 beneath
    let md = read(&out.join("table.md"));
    for model in ["ml-gp", "sgp-i"] {
        let share: Vec<f64> = curve
            .lines()
            .filter(|l| l.starts_with(&format!("{model},test,")))
            .map(|l| l.split(',').nth(3).unwrap().parse().unwrap())
            .collect();
        let by = |level: f64| {
            share
                .iter()
                .position(|&s| s >= level - 1e-9)
                .map_or("–".to_string(), |k| (k + 1).to_string())
        };
        let row = md
            .lines()
            .find(|l| l.starts_with(&format!("| {model} | 2 |")))
            .unwrap_or_else(|| panic!("{md}"));
        assert!(
            row.contains(&format!("| {} / {} |", by(0.8), by(0.9))),
            "{row}"
        );
    }
    assert!(
        md.contains("Table 2;") && md.contains("| sgp-i | 18.9 ± 0.7 | 25.9 ± 1.5 | 0.07 ± 0.01 |"),
        "{md}"
    );
    // SGP-I's single shots: every training model on every test task, 6 × 4 rows per initialisation
    let sgp_i = read(&out.join("jobs/sgp-i-init01.csv"));
    let shots = sgp_i
        .lines()
        .filter(|l| l.contains(",test,1,single-shot,") || l.contains(",test,1,attempt,"))
        .count();
    assert_eq!(shots, 24);

    // a rerun runs nothing: the job files (with their wall times) stay as they were
    let before = read(&out.join("jobs/ml-gp-init02.csv"));
    bench(dir.path(), &["--out", o]).unwrap();
    assert_eq!(read(&out.join("jobs/ml-gp-init02.csv")), before);

    // --init 2 alone, elsewhere, runs the same jobs to the same trials
    let two = dir.path().join("two");
    bench(dir.path(), &["--out", two.to_str().unwrap(), "--init", "2"]).unwrap();
    assert!(!two.join("jobs/ml-gp-init01.csv").exists());
    for model in ["ml-gp", "sgp-i"] {
        let job = format!("jobs/{model}-init02.csv");
        assert_eq!(
            without_times(&read(&two.join(&job))),
            without_times(&read(&out.join(&job))),
            "{model}"
        );
    }
    assert!(read(&two.join("table.csv")).contains("ml-gp,1,"));

    // -j 2 runs the jobs as two processes at a time, to the same trials and table
    let par = dir.path().join("par");
    let o2 = std::process::Command::new(env!("CARGO_BIN_EXE_pacoh"))
        .args(["gp-benchmark", "--config"])
        .arg(dir.path().join("toy.toml"))
        .arg("--out")
        .arg(&par)
        .args(["-j", "2"])
        .output()
        .unwrap();
    assert!(
        o2.status.success(),
        "{}",
        String::from_utf8_lossy(&o2.stderr)
    );
    assert_same_toy_benchmark(&par, &out, "-j 2");
    assert!(par.join("jobs/sgp-i-init02.log").exists());
    assert!(par.join("logs/sgp-i-init02.log").exists());

    // a damaged job is run again, to the same trials
    let job = out.join("jobs/sgp-i-init02.csv");
    let whole = read(&job);
    std::fs::write(&job, &whole[..whole.len() / 2]).unwrap();
    bench(dir.path(), &["--out", o]).unwrap();
    assert_eq!(without_times(&read(&job)), without_times(&whole));

    // other settings into the same folder are refused, and the folder is left as it was
    let e = bench(dir.path(), &["--out", o, "--steps", "31"]).unwrap_err();
    assert!(format!("{e:#}").contains("other settings"), "{e:#}");
    assert!(read(&out.join("config.toml")).contains("\nsteps = 30\n"));
    // more initialisations of the same settings are not other settings (--report runs nothing)
    bench(dir.path(), &["--out", o, "--inits", "3", "--report"]).unwrap();
    assert!(!out.join("jobs/ml-gp-init03.csv").exists());
    // a job whose lock another open file holds (here, this process's) is skipped; the table still
    // covers every done job, whatever models this run names
    let lock = out.join("jobs/ml-gp-init03.lock");
    let held = match pacoh_core::files::try_lock(&lock).unwrap() {
        pacoh_core::files::Locked::Held(f) => f,
        _ => panic!("the test cannot lock {}", lock.display()),
    };
    bench(
        dir.path(),
        &["--out", o, "--inits", "3", "--models", "ml-gp"],
    )
    .unwrap();
    assert!(!out.join("jobs/ml-gp-init03.csv").exists());
    let table = read(&out.join("table.csv"));
    assert!(
        table.contains("\nml-gp,2,") && table.contains("\nsgp-i,2,"),
        "{table}"
    );
    // a lock file nobody holds (its process gone, however it ended) is taken, and removed once the job
    // is done
    drop(held);
    assert!(lock.exists());
    bench(
        dir.path(),
        &["--out", o, "--inits", "3", "--models", "ml-gp"],
    )
    .unwrap();
    assert!(out.join("jobs/ml-gp-init03.csv").exists());
    assert!(!lock.exists());
    assert!(read(&out.join("table.csv")).contains("\nml-gp,3,"));
    // a run of one model and more initialisations narrows nothing in the folder's configuration: it
    // keeps every model named so far, and the most initialisations
    let kept = read(&out.join("config.toml"));
    assert!(
        kept.contains("models = [\"ml-gp\", \"sgp-i\"]\n") && kept.contains("\ninits = 3\n"),
        "{kept}"
    );
}

/// A job killed midway (SIGKILL of the `pacoh` process after its first checkpoint and at least one
/// trial logged after it) goes on from its last checkpoint when run again, to the trials of an
/// uninterrupted run, with every trial logged once, and leaves no checkpoint or lock; a checkpoint
/// with a flipped byte, or of other settings, is started over.
#[test]
fn a_killed_job_goes_on_from_its_checkpoint_to_the_same_trials() {
    use std::process::{Command, Stdio};
    let dir = tempfile::tempdir().unwrap();
    let args = |out: &Path, extra: &[&str]| {
        let mut v = vec![
            "--out",
            out.to_str().unwrap(),
            "--init",
            "1",
            "--models",
            "ml-gp",
        ];
        v.extend_from_slice(extra);
        v.into_iter().map(String::from).collect::<Vec<_>>()
    };
    let bench_in = |out: &Path, extra: &[&str]| {
        let a = args(out, extra);
        bench(
            dir.path(),
            &a.iter().map(String::as_str).collect::<Vec<_>>(),
        )
    };
    let whole = dir.path().join("whole");
    bench_in(&whole, &[]).unwrap();
    let job = "jobs/ml-gp-init01.csv";
    let expected = without_times(&read(&whole.join(job)));
    let trial_lines = |log: &str| log.lines().filter(|l| l.contains(" trial ")).count();

    let killed = dir.path().join("killed");
    let ckpt = killed.join("jobs/ml-gp-init01.checkpoint");
    let log_path = killed.join("jobs/ml-gp-init01.log");
    let mut child = Command::new(env!("CARGO_BIN_EXE_pacoh"))
        .args(["gp-benchmark", "--config"])
        .arg(dir.path().join("toy.toml"))
        .args(args(&killed, &[]))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // the first checkpoint comes after the 6 random trials
    let t0 = std::time::Instant::now();
    while !ckpt.exists() || trial_lines(&std::fs::read_to_string(&log_path).unwrap_or_default()) < 7
    {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the job ended before it was killed: the test's job is too small"
        );
        assert!(t0.elapsed().as_secs() < 300, "no checkpoint after 300 s");
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(!killed.join(job).exists());
    let saved = std::fs::read(&ckpt).unwrap();
    bench_in(&killed, &[]).unwrap();
    let log = read(&log_path);
    assert!(log.contains("resumed from"), "{log}");
    assert_eq!(without_times(&read(&killed.join(job))), expected);
    assert!(!ckpt.exists(), "a done job's checkpoint is removed");
    assert!(!killed.join("jobs/ml-gp-init01.lock").exists());
    // every trial once: the lines logged after the checkpoint before the kill are written again
    assert_eq!(trial_lines(&log), expected.len() - 1, "{log}");

    // a checkpoint with one byte flipped, or of other settings: started over
    for (name, extra) in [("damaged", &[][..]), ("other", &["--steps", "31"][..])] {
        let out = dir.path().join(name);
        std::fs::create_dir_all(out.join("jobs")).unwrap();
        let mut bytes = saved.clone();
        if name == "damaged" {
            let mid = bytes.len() / 2;
            bytes[mid] ^= 0x10;
        }
        std::fs::write(out.join("jobs/ml-gp-init01.checkpoint"), bytes).unwrap();
        bench_in(&out, extra).unwrap();
        let log = read(&out.join("jobs/ml-gp-init01.log"));
        assert!(!log.contains("resumed"), "{name}: {log}");
        if name == "damaged" {
            assert_eq!(without_times(&read(&out.join(job))), expected);
        }
    }
}

/// `[benchmark] train_tasks` and `test_tasks` run those tasks alone: the job's rows hold them and no
/// other, and the table says so and leaves out the paper's (whose figures are over the whole grids).
#[test]
fn a_subset_of_the_tasks_runs_those_tasks_alone() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let config = dir.path().join("two.toml");
    let text = TOY.replace(
        "max_trials = 2\n",
        "max_trials = 2\ntrain_tasks = [\"m0.7-l0.4\"]\ntest_tasks = [\"m0.6-l0.8\"]\n",
    );
    std::fs::write(&config, text).unwrap();
    let args = [
        "pacoh",
        "gp-benchmark",
        "--config",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--models",
        "sgp-i",
        "--inits",
        "1",
    ];
    run(Cli::try_parse_from(args).unwrap()).unwrap();
    let csv = read(&out.join("jobs/sgp-i-init01.csv"));
    let mut tasks: Vec<&str> = without_times(&csv)
        .iter()
        .skip(1)
        .map(|l| l.split(',').nth(2).unwrap().to_string())
        .map(|t| {
            if t == "m0.7-l0.4" {
                "train"
            } else if t == "m0.6-l0.8" {
                "test"
            } else {
                "other"
            }
        })
        .collect();
    tasks.dedup();
    assert_eq!(tasks, ["train", "test"], "{csv}");
    let md = read(&out.join("table.md"));
    assert!(
        md.contains("on training tasks m0.7-l0.4 and test tasks m0.6-l0.8 alone"),
        "{md}"
    );
    assert!(!md.contains("The paper"), "{md}");
    assert!(read(&out.join("config.toml")).contains("train_tasks = [\"m0.7-l0.4\"]"));
}

#[test]
fn bad_benchmark_input_is_refused_with_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let o = dir.path().join("out");
    let o = o.to_str().unwrap();
    let err = |extra: &[&str]| format!("{:#}", bench(dir.path(), extra).unwrap_err());
    assert!(err(&["--out", o, "--env", "car"]).contains("cartpole and double-pendulum"));
    assert!(err(&["--out", o, "--init", "3"]).contains("1..=2"));
    assert!(err(&["--out", o, "--inducing", "0"]).contains("inducing"));
    assert!(err(&["--out", o, "--max-trials", "0"]).contains("max_trials"));
    assert!(err(&["--out", o, "--report"]).contains("no job"));
    assert!(err(&["--out", o, "--submit"]).contains("go with --slurm"));
    assert!(err(&["--out", o, "-j", "0"]).contains("at least 1"));
    assert!(
        Cli::try_parse_from(["pacoh", "gp-benchmark", "--out", o, "-j", "2", "--report"]).is_err(),
        "-j with --report parses"
    );
    assert!(err(&["--out", o, "--slurm", "--throttle", "0"]).contains("at least 1"));
    assert!(!Path::new(o).exists(), "a refused run wrote {o}");
    assert!(
        Cli::try_parse_from(["pacoh", "gp-benchmark", "--out", o, "--models", "gp"]).is_err(),
        "an unknown model parses"
    );
}

/// `pacoh gp-prediction` at toy scale: one row per held-out trajectory, the summary per model and size,
/// the plots; a rerun reuses the done runs; other settings into the same folder are refused.
#[test]
fn the_prediction_experiment_scores_every_held_out_trajectory_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("pred");
    let o = out.to_str().unwrap();
    let args = |extra: &[&str]| {
        let mut v = vec![
            "pacoh",
            "gp-prediction",
            "--out",
            o,
            "--inducing",
            "4,6",
            "--seeds",
            "2",
            "--length",
            "14",
            "--observed",
            "4",
            "--steps",
            "20",
            "--infer-steps",
            "5",
            "--online-steps",
            "2",
        ];
        v.extend_from_slice(extra);
        Cli::try_parse_from(v).unwrap()
    };
    run(args(&[])).unwrap();
    let summary = read(&out.join("summary.csv"));
    let rows: Vec<Vec<&str>> = summary
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    let keys: Vec<(&str, &str)> = rows.iter().map(|r| (r[0], r[1])).collect();
    assert_eq!(
        keys,
        [("ml-gp", "4"), ("ml-gp", "6"), ("sgp", "4"), ("sgp", "6")]
    );
    for r in &rows {
        let rmse: f64 = r[2].parse().unwrap();
        let nll: f64 = r[4].parse().unwrap();
        assert!(
            rmse > 0.0 && rmse.is_finite() && nll.is_finite(),
            "{summary}"
        );
    }
    // 14 held-out tasks × 2 starts
    let run_file = out.join("runs/ml-gp-m4.csv");
    let first = read(&run_file);
    assert_eq!(first.lines().count(), 1 + 28);
    assert!(out.join("rmse.svg").exists() && out.join("nll.svg").exists());
    // a damaged run is redone; the others are reused as they are
    std::fs::write(&run_file, &first[..first.len() / 2]).unwrap();
    let other = read(&out.join("runs/sgp-m6.csv"));
    run(args(&[])).unwrap();
    assert_eq!(read(&run_file), first);
    assert_eq!(read(&out.join("runs/sgp-m6.csv")), other);
    let e = run(args(&["--seed", "3"])).unwrap_err();
    assert!(format!("{e:#}").contains("other settings"), "{e:#}");
}

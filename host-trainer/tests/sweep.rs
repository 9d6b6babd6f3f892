//! `pacoh sweep` without a cluster: the local runner gives what a single `pacoh experiment` gives, a grid
//! shares its meta-training across cells, a damaged output is redone and only it, and bad input (an edited
//! manifest, two sweeps in one folder, an index out of range, no `sbatch`) is one clear line.

mod common;

use std::path::Path;
use std::process::Command;

use common::{computed_columns, ok, one_error_line, pacoh, s};

/// The toy car grid of one cell: 2 seeds × (PACOH-RL, the oracle), 2 episodes.
const TOY: &str = r#"
[sweep]
seeds = 2
[experiment]
env = "car"
agents = ["pacoh-rl", "oracle"]
train_tasks = 2
meta_episodes = 1
test_tasks = 1
episodes = 2
[planner]
horizon = 4
population = 20
iterations = 2
[meta_train]
iterations = 20
[adapt]
iterations = 20
"#;

fn plan(dir: &Path, text: &str, name: &str) -> std::path::PathBuf {
    let file = dir.join(format!("{name}.toml"));
    std::fs::write(&file, text).unwrap();
    let out = dir.join(name);
    ok(&pacoh(&[
        "sweep",
        "plan",
        "--config",
        s(&file),
        "--out",
        s(&out),
    ]));
    out
}

#[test]
fn the_local_runner_equals_one_experiment_and_redoes_only_a_damaged_job() {
    let t = tempfile::tempdir().unwrap();
    let dir = plan(t.path(), TOY, "toy");
    let status = ok(&pacoh(&["sweep", "status", s(&dir)]));
    assert!(
        status.contains("6 jobs (1 cells × 2 seeds): 0 done, 0 running, 0 failed, 6 missing")
            && status.contains("missing: jobs 0-5"),
        "{status}"
    );
    // an episodes job before its meta job refuses, naming it
    let err = one_error_line(&pacoh(&["sweep", "run", s(&dir), "--index", "2"]));
    assert!(err.contains("needs job 0"), "{err}");
    // the merge refuses while jobs are missing
    let err = one_error_line(&pacoh(&["sweep", "merge", s(&dir)]));
    assert!(err.contains("6 of 6 jobs are not done (jobs 0-5)"), "{err}");
    ok(&pacoh(&["sweep", "local", s(&dir), "-j", "2"]));
    let merged = std::fs::read_to_string(dir.join("episodes.csv")).unwrap();
    let single = t.path().join("single");
    let cfg = dir.join("cells/c000/config.toml");
    ok(&pacoh(&[
        "experiment",
        "--config",
        s(&cfg),
        "--out",
        s(&single),
    ]));
    let reference = std::fs::read_to_string(single.join("episodes.csv")).unwrap();
    assert_eq!(computed_columns(&merged), computed_columns(&reference));
    assert_eq!(merged.lines().count(), 1 + 2 * 2 * 2);
    // the priors of a meta job are those the experiment made
    let meta: Vec<_> = std::fs::read_dir(dir.join("meta"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "pacoh"))
        .collect();
    assert_eq!(meta.len(), 2);
    let seed0 = meta.iter().find(|p| s(p).contains("seed0")).unwrap();
    assert_eq!(
        std::fs::read(seed0).unwrap(),
        std::fs::read(single.join("priors-seed0.pacoh")).unwrap()
    );
    for f in [
        "summary.csv",
        "returns.svg",
        "cells/c000/summary.csv",
        "cells/c000/returns.svg",
    ] {
        assert!(dir.join(f).exists(), "{f}");
    }
    // a truncated output: status says so, the local runner redoes that job alone
    let victim = dir.join("jobs/00005/episodes.csv");
    let text = std::fs::read_to_string(&victim).unwrap();
    std::fs::write(&victim, &text[..text.len() - 10]).unwrap();
    let status = ok(&pacoh(&["sweep", "status", s(&dir)]));
    assert!(
        status.contains("5 done, 0 running, 1 failed, 0 missing"),
        "{status}"
    );
    assert!(status.contains("damaged"), "{status}");
    let again = pacoh(&["sweep", "local", s(&dir)]);
    ok(&again);
    let log = String::from_utf8_lossy(&again.stderr);
    assert!(log.contains("1 of 6 jobs to run"), "{log}");
    let merged = std::fs::read_to_string(dir.join("episodes.csv")).unwrap();
    assert_eq!(computed_columns(&merged), computed_columns(&reference));
    // an episodes job made from another output of its meta job than the one there now is not done
    let done = dir.join("jobs/00002/done.toml");
    let text = std::fs::read_to_string(&done).unwrap();
    let crc0 = std::fs::read_to_string(dir.join("jobs/00000/done.toml")).unwrap();
    let crc0 = crc0.lines().find(|l| l.starts_with("output_crc")).unwrap();
    let crc0 = crc0.split('"').nth(1).unwrap();
    assert!(text.contains(crc0), "{text}");
    std::fs::write(&done, text.replace(crc0, "0000000000000000")).unwrap();
    let status = ok(&pacoh(&["sweep", "status", s(&dir)]));
    assert!(status.contains("made from an output of job 0"), "{status}");
    std::fs::write(&done, text).unwrap();
    // a done job run again does nothing
    let o = pacoh(&["sweep", "run", s(&dir), "--index", "3"]);
    assert!(String::from_utf8_lossy(&ok_err(&o)).contains("done already"));
}

/// Asserts success and returns stderr.
fn ok_err(o: &std::process::Output) -> Vec<u8> {
    ok(o);
    o.stderr.clone()
}

#[test]
fn a_grid_shares_meta_training_and_merges_with_its_keys_as_columns() {
    let t = tempfile::tempdir().unwrap();
    let grid = TOY.replace(
        "seeds = 2\n",
        "seeds = [1]\n[[sweep.grid]]\n\"planner.horizon\" = [3, 5]\n\"experiment.beta\" = [0.0, 2.0]\n",
    );
    let dir = plan(t.path(), &grid, "grid");
    let status = ok(&pacoh(&["sweep", "status", s(&dir)]));
    // 4 cells × 1 seed × 2 agents, and one meta job for all four cells
    assert!(status.contains("9 jobs (4 cells × 1 seeds)"), "{status}");
    ok(&pacoh(&["sweep", "local", s(&dir), "-j", "2"]));
    let merged = std::fs::read_to_string(dir.join("episodes.csv")).unwrap();
    let mut lines = merged.lines();
    assert_eq!(
        lines.next().unwrap(),
        "cell,experiment.beta,planner.horizon,agent,env,seed,task,episode,return,steps,seconds,fit_seconds,policy_seconds"
    );
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 4 * 2 * 2);
    assert!(
        rows[0].starts_with("c000,0.0,3,pacoh-rl,car,1,"),
        "{}",
        rows[0]
    );
    assert!(rows.last().unwrap().starts_with("c003,2.0,5,oracle,car,1,"));
    // the oracle does not read β: its returns agree between cells of one horizon
    let oracle = |cell: &str| -> Vec<String> {
        rows.iter()
            .filter(|r| r.starts_with(cell) && r.contains(",oracle,"))
            .map(|r| r.split(',').nth(8).unwrap().to_string())
            .collect()
    };
    assert_eq!(oracle("c000"), oracle("c002"));
    let summary = std::fs::read_to_string(dir.join("summary.csv")).unwrap();
    assert_eq!(summary.lines().count(), 1 + 4 * 2);
    for c in ["c000", "c001", "c002", "c003"] {
        assert!(dir.join("cells").join(c).join("returns.svg").exists());
    }
}

#[test]
fn bad_input_is_one_clear_line() {
    let t = tempfile::tempdir().unwrap();
    let dir = plan(t.path(), TOY, "toy");
    let err = one_error_line(&pacoh(&["sweep", "run", s(&dir), "--index", "6"]));
    assert!(
        err.contains("job index 6 is out of range: this sweep has 6 jobs"),
        "{err}"
    );
    // another grid into the same folder
    let other = t.path().join("other.toml");
    std::fs::write(&other, TOY.replace("episodes = 2", "episodes = 3")).unwrap();
    let err = one_error_line(&pacoh(&[
        "sweep",
        "plan",
        "--config",
        s(&other),
        "--out",
        s(&dir),
    ]));
    assert!(err.contains("holds another sweep"), "{err}");
    // the same grid again: nothing to do
    let same = t.path().join("toy.toml");
    ok(&pacoh(&[
        "sweep",
        "plan",
        "--config",
        s(&same),
        "--out",
        s(&dir),
    ]));
    // no sbatch on PATH
    let o = Command::new(env!("CARGO_BIN_EXE_pacoh"))
        .args(["sweep", "slurm", s(&dir), "--submit"])
        .env("PATH", t.path())
        .output()
        .unwrap();
    let err = one_error_line(&o);
    assert!(err.contains("sbatch not found"), "{err}");
    for zero in ["--throttle", "--cpus-per-task", "--meta-cpus-per-task"] {
        let err = one_error_line(&pacoh(&["sweep", "slurm", s(&dir), zero, "0"]));
        assert!(err.contains("at least 1"), "{zero}: {err}");
    }
    // without --submit the scripts are written, one array per kind and the merge
    let out = ok(&Command::new(env!("CARGO_BIN_EXE_pacoh"))
        .args([
            "sweep",
            "slurm",
            s(&dir),
            "--throttle",
            "3",
            "--partition",
            "short",
        ])
        .output()
        .unwrap());
    assert!(out.contains("2 meta and 4 episodes jobs to run"), "{out}");
    let script = std::fs::read_to_string(dir.join("slurm/episodes.sbatch")).unwrap();
    assert!(script.contains("#SBATCH --array=2-5%3"), "{script}");
    assert!(script.contains("#SBATCH --partition=\"short\""), "{script}");
    // every job runs the binary copied into the sweep folder
    let pinned = dir.join("bin/pacoh");
    assert!(
        script.contains(&format!("exec '{}' sweep run", pinned.display())),
        "{script}"
    );
    assert_eq!(
        std::fs::read(&pinned).unwrap(),
        std::fs::read(env!("CARGO_BIN_EXE_pacoh")).unwrap()
    );
    assert!(dir.join("slurm/meta.sbatch").exists() && dir.join("slurm/merge.sbatch").exists());
    // a second local runner while one holds the folder's lock (this test process stands in for it)
    let lock = std::fs::File::create(dir.join("local.lock")).unwrap();
    lock.lock().unwrap();
    let err = one_error_line(&pacoh(&["sweep", "local", s(&dir)]));
    assert!(err.contains("another `pacoh sweep local`"), "{err}");
    drop(lock);
    // a job whose lock is held is running: a second run refuses
    std::fs::create_dir_all(dir.join("jobs/00000")).unwrap();
    let lock = std::fs::File::create(dir.join("jobs/00000/lock")).unwrap();
    lock.lock().unwrap();
    let err = one_error_line(&pacoh(&["sweep", "run", s(&dir), "--index", "0"]));
    assert!(err.contains("job 0 is running already"), "{err}");
    drop(lock);
    // a subset of the jobs, with the jobs they need, then a partial merge
    let err = one_error_line(&pacoh(&["sweep", "local", s(&dir), "--only", "2,9"]));
    assert!(err.contains("job index 9 is out of range"), "{err}");
    let o = pacoh(&["sweep", "local", s(&dir), "--only", "2"]);
    let log = String::from_utf8_lossy(&ok_err(&o)).into_owned();
    assert!(
        log.contains("2 of 6 jobs to run") && log.contains("partial"),
        "{log}"
    );
    let status = ok(&pacoh(&["sweep", "status", s(&dir)]));
    assert!(
        status.contains("2 done, 0 running, 0 failed, 4 missing")
            && status.contains("missing: jobs 1,3-5"),
        "{status}"
    );
    // a manifest edited by hand
    let m = dir.join("manifest.toml");
    let text = std::fs::read_to_string(&m).unwrap();
    std::fs::write(&m, text.replace("population = 20", "population = 30")).unwrap();
    let err = one_error_line(&pacoh(&["sweep", "status", s(&dir)]));
    assert!(err.contains("was edited"), "{err}");
    // a folder that is not a sweep
    let err = one_error_line(&pacoh(&["sweep", "status", s(t.path())]));
    assert!(err.contains("holds no sweep"), "{err}");
    // planning into a folder holding something else
    let err = one_error_line(&pacoh(&[
        "sweep",
        "plan",
        "--config",
        s(&same),
        "--out",
        s(t.path()),
    ]));
    assert!(err.contains("not empty"), "{err}");
}

/// Manifests planned before the GP agents and the integer path existed still load with their recorded
/// hashes: the `[gp]` section and `experiment.integer` are written only when they differ from their defaults.
#[test]
fn a_manifest_from_before_the_gp_section_still_loads() {
    for sweep in ["car-fig2", "sparse-pendulum-optimism"] {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../results/sweeps")
            .join(sweep);
        let m = pacoh_experiment::sweep::plan::Manifest::load(&dir).unwrap();
        assert!(!m.cells.is_empty());
        let text = m.cells[0].config.to_toml();
        assert!(
            !text.contains("[gp") && !text.contains("integer"),
            "{sweep}"
        );
    }
}

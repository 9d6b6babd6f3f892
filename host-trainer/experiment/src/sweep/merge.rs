//! `pacoh sweep merge` and `pacoh sweep status`.
//!
//! The merge writes, per cell, the folder a single `pacoh experiment` of that cell's configuration would
//! have written (`cells/<id>/`: `config.toml`, `episodes.csv` with the rows in the experiment's order — seed,
//! test task, agent, episode — `summary.csv`, `curves.csv`, `returns.svg`), and at the top of the sweep
//! folder one `episodes.csv` and one `summary.csv` of every cell, the varied keys as their leading columns
//! (none for a sweep of one cell, whose top-level files are then the cell's own). It refuses while jobs are
//! not done, naming them, unless asked for a partial merge.

use std::path::Path;

use anyhow::{Context, Result, bail};
use pacoh_core::files::write_atomically;

use super::plan::{Manifest, Work, value_cell};
use super::state::{self, State};
use crate::results::{Row, read_rows, rows_csv, write_summary};
use crate::slurm::ranges;

/// [`ranges`] of at most `cap` ranges, then how many more jobs (error messages stay one readable line).
pub fn ranges_capped(v: &[usize], cap: usize) -> String {
    let all = ranges(v);
    let parts: Vec<&str> = all.split(',').collect();
    if parts.len() <= cap {
        return all;
    }
    let shown = parts[..cap].join(",");
    let last_shown: usize = parts[cap - 1]
        .rsplit('-')
        .next()
        .and_then(|x| x.parse().ok())
        .unwrap_or(0);
    let more = v.iter().filter(|&&i| i > last_shown).count();
    format!("{shown}, … and {more} more")
}

/// How many different binaries made the done jobs (a merge of one sweep should have one).
fn binaries(states: &[State]) -> usize {
    let mut b: Vec<&str> = states
        .iter()
        .filter_map(|s| match s {
            State::Done(d) => d.binary.as_deref(),
            _ => None,
        })
        .collect();
    b.sort_unstable();
    b.dedup();
    b.len()
}

/// `pacoh sweep status`: every job's state, counted, and each job that is not done on its own line.
pub fn status(dir: &Path) -> Result<()> {
    let m = Manifest::load(dir)?;
    let states = state::states(dir, &m);
    let count = |n: &str| states.iter().filter(|s| s.name() == n).count();
    println!(
        "{}: {} jobs ({} cells × {} seeds): {} done, {} running, {} failed, {} missing",
        dir.display(),
        m.jobs.len(),
        m.cells.len(),
        m.seeds.len(),
        count("done"),
        count("running"),
        count("failed"),
        count("missing")
    );
    // running and failed jobs one per line (with the process, or why), the missing ones as ranges
    for (j, s) in m.jobs.iter().zip(&states) {
        let why = match s {
            State::Done(_) | State::Missing => continue,
            State::Running(r) => format!("process {} on {}", r.pid, r.host),
            State::Failed(e) => e.clone(),
        };
        println!("{:>7} {:<8} {}: {why}", j.index, s.name(), m.describe(j));
    }
    let missing: Vec<usize> = (0..m.jobs.len())
        .filter(|&i| states[i] == State::Missing)
        .collect();
    if !missing.is_empty() {
        println!("missing: jobs {}", ranges(&missing));
    }
    print_costs(&m, &states);
    if binaries(&states) > 1 {
        println!(
            "warning: the done jobs were made by {} different pacoh binaries (done.toml, `binary`)",
            binaries(&states)
        );
    }
    Ok(())
}

/// A job's kind for the cost table: the meta-learned model, or the agent with its environment.
fn kind(m: &Manifest, j: &super::plan::Job) -> String {
    let env = &m.cells[j.cell].config.experiment.env;
    match &j.work {
        Work::Meta { model, .. } => format!("meta {} ({env})", model_name(*model)),
        Work::Episodes { agent, .. } => format!("episodes {agent} ({env})"),
    }
}

/// A meta-learned model's name in messages.
pub fn model_name(m: crate::agents::MetaModel) -> &'static str {
    match m {
        crate::agents::MetaModel::PacohPriors => "PACOH-NN priors",
        crate::agents::MetaModel::Grbal => "GrBAL network",
        crate::agents::MetaModel::LatentGp => "ML-GP's GP",
        crate::agents::MetaModel::PooledGp => "SGP-ML's GP",
        crate::agents::MetaModel::Nothing => "nothing",
    }
}

/// The cost model of the sweep: per kind of job, the measured wall time of the done ones (the threads each
/// ran with are the runner's: `RAYON_NUM_THREADS`) and the estimate for the rest at that rate.
fn print_costs(m: &Manifest, states: &[State]) {
    use std::collections::BTreeMap;
    // kind → (done seconds, done count, not-done count)
    let mut kinds: BTreeMap<String, (f64, usize, usize)> = BTreeMap::new();
    for (j, s) in m.jobs.iter().zip(states) {
        let e = kinds.entry(kind(m, j)).or_default();
        match s {
            State::Done(d) => {
                e.0 += d.seconds;
                e.1 += 1;
            }
            _ => e.2 += 1,
        }
    }
    if kinds.values().all(|k| k.1 == 0) {
        return;
    }
    println!("wall time per job (measured on the done ones), and the rest at that rate:");
    let (mut done_s, mut left_s, mut unknown) = (0.0, 0.0, 0);
    for (k, (secs, n, left)) in &kinds {
        if *n == 0 {
            println!("  {k:<40} {left:>6} to run, no measurement yet");
            unknown += left;
            continue;
        }
        let mean = secs / *n as f64;
        done_s += secs;
        left_s += mean * *left as f64;
        println!("  {k:<40} {n:>6} done, {mean:>8.1} s per job, {left:>6} to run");
    }
    println!(
        "  done: {:.2} h of job time; to run: about {:.2} h{}",
        done_s / 3600.0,
        left_s / 3600.0,
        if unknown > 0 {
            format!(" plus {unknown} jobs of kinds not measured yet")
        } else {
            String::new()
        }
    );
}

/// `pacoh sweep merge`: the merged results of the done jobs; with `partial` false, only when every job is done.
pub fn merge(dir: &Path, partial: bool) -> Result<()> {
    let m = Manifest::load(dir)?;
    let states = state::states(dir, &m);
    let not_done: Vec<usize> = m
        .jobs
        .iter()
        .zip(&states)
        .filter(|(_, s)| !matches!(s, State::Done(_)))
        .map(|(j, _)| j.index)
        .collect();
    if !not_done.is_empty() && !partial {
        bail!(
            "cannot merge {}: {} of {} jobs are not done (jobs {}); `pacoh sweep status {}` says why, --partial merges the done ones",
            dir.display(),
            not_done.len(),
            m.jobs.len(),
            ranges_capped(&not_done, 20),
            dir.display()
        );
    }
    let mut all_episodes = String::new();
    let mut all_summary = String::new();
    let prefix_header: String = m.varied.iter().map(|k| format!("{k},")).collect();
    for (ci, cell) in m.cells.iter().enumerate() {
        let cfg = &cell.config;
        let e = &cfg.experiment;
        // the experiment's order: seed, test task, agent (the manifest's order within a cell)
        let mut rows: Vec<Row> = Vec::new();
        for (j, s) in m.jobs.iter().zip(&states) {
            if j.cell != ci || !matches!(s, State::Done(_)) {
                continue;
            }
            if let Work::Episodes { .. } = j.work {
                let path = state::output(dir, j);
                let text = std::fs::read_to_string(&path)
                    .with_context(|| format!("cannot read {}", path.display()))?;
                rows.extend(read_rows(&text)?);
            }
        }
        let out = dir.join("cells").join(&cell.id);
        std::fs::create_dir_all(&out)
            .with_context(|| format!("cannot create {}", out.display()))?;
        write_atomically(&out.join("config.toml"), cfg.to_toml().as_bytes())?;
        let csv = rows_csv(&e.env, &rows);
        write_atomically(&out.join("episodes.csv"), csv.as_bytes())?;
        let label: Vec<String> = cell
            .values
            .iter()
            .map(|(k, v)| format!("{k} = {}", value_cell(v)))
            .collect();
        println!(
            "cell {} ({}): {} episodes",
            cell.id,
            label.join(", "),
            rows.len()
        );
        if rows.is_empty() {
            // nothing of this cell is done: no summary (and none left from an earlier merge)
            for f in ["summary.csv", "curves.csv", "returns.svg"] {
                std::fs::remove_file(out.join(f)).ok();
            }
            continue;
        }
        write_summary(cfg, &out, &rows)?;
        let prefix: String = m
            .varied
            .iter()
            .map(|k| {
                format!(
                    "{},",
                    cell.values.get(k).map(value_cell).unwrap_or_default()
                )
            })
            .collect();
        let summary = std::fs::read_to_string(out.join("summary.csv"))?;
        for (file, text) in [(&mut all_episodes, csv), (&mut all_summary, summary)] {
            let mut lines = text.lines();
            let header = lines.next().unwrap_or_default();
            if file.is_empty() {
                let cell_col = if m.varied.is_empty() { "" } else { "cell," };
                file.push_str(&format!("{cell_col}{prefix_header}{header}\n"));
            }
            for l in lines {
                let cell_col = if m.varied.is_empty() {
                    String::new()
                } else {
                    format!("{},", cell.id)
                };
                file.push_str(&format!("{cell_col}{prefix}{l}\n"));
            }
        }
    }
    if all_episodes.is_empty() {
        // no episode done yet: the header alone
        let cell_col = if m.varied.is_empty() { "" } else { "cell," };
        let header = rows_csv("", &[]);
        all_episodes = format!("{cell_col}{prefix_header}{header}");
    }
    if binaries(&states) > 1 {
        eprintln!(
            "warning: the merged jobs were made by {} different pacoh binaries (see their done.toml)",
            binaries(&states)
        );
    }
    write_atomically(&dir.join("episodes.csv"), all_episodes.as_bytes())?;
    write_atomically(&dir.join("summary.csv"), all_summary.as_bytes())?;
    if let [only] = m.cells.as_slice() {
        // one cell: its plots at the top too
        for f in ["curves.csv", "returns.svg"] {
            let from = dir.join("cells").join(&only.id).join(f);
            if from.exists() {
                std::fs::copy(&from, dir.join(f))?;
            }
        }
    }
    let how = if not_done.is_empty() {
        "every job".to_string()
    } else {
        format!(
            "{} of {} jobs (partial)",
            m.jobs.len() - not_done.len(),
            m.jobs.len()
        )
    };
    eprintln!(
        "merged {how} into {} (episodes.csv, summary.csv; per cell: cells/<id>/)",
        dir.display()
    );
    Ok(())
}

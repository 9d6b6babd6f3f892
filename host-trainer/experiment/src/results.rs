//! The results of an experiment: one row per episode (`episodes.csv`, read back to resume), the summary
//! over seeds and tasks (`summary.csv`), the return curves (`curves.csv`, `returns.svg`).

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result, bail};

use crate::agents::AgentKind;
use crate::config::ExperimentConfig;
use pacoh_core::files::write_atomically;

/// One row of the episodes CSV.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    /// Agent.
    pub agent: String,
    /// Seed.
    pub seed: u64,
    /// Test task.
    pub task: String,
    /// Episode (from 1).
    pub episode: usize,
    /// Return.
    pub ret: f64,
    /// Steps.
    pub steps: usize,
    /// Wall time of the episode (s).
    pub seconds: f64,
    /// Wall time of the re-fit after it (s).
    pub fit_seconds: f64,
    /// Wall time of the SAC training before it (s; 0 for the planning agents). One adaptation round of a SAC
    /// agent is the re-fit after an episode plus the SAC training before the next.
    pub policy_seconds: f64,
}

const HEADER: &str = "agent,env,seed,task,episode,return,steps,seconds,fit_seconds,policy_seconds";
/// The header of runs from before the SAC agents (read for resuming; `policy_seconds` is then 0).
const HEADER_V1: &str = "agent,env,seed,task,episode,return,steps,seconds,fit_seconds";

/// The episodes CSV of `rows`.
pub fn rows_csv(env: &str, rows: &[Row]) -> String {
    let mut csv = format!("{HEADER}\n");
    for r in rows {
        csv.push_str(&format!(
            "{},{},{},{},{},{:.4},{},{:.3},{:.3},{:.3}\n",
            r.agent,
            env,
            r.seed,
            r.task,
            r.episode,
            r.ret,
            r.steps,
            r.seconds,
            r.fit_seconds,
            r.policy_seconds
        ));
    }
    csv
}

/// Reads an episodes CSV written by an earlier run (to resume it).
pub fn read_rows(text: &str) -> Result<Vec<Row>> {
    let mut lines = text.lines();
    let fields = match lines.next() {
        Some(HEADER) => 10,
        Some(HEADER_V1) => 9,
        _ => bail!("not an episodes.csv of pacoh experiment (header differs)"),
    };
    lines
        .enumerate()
        .map(|(i, l)| {
            let f: Vec<&str> = l.split(',').collect();
            if f.len() != fields {
                bail!("line {}: expected {fields} fields", i + 2);
            }
            let num = |k: usize| -> Result<f64> {
                f[k].parse()
                    .with_context(|| format!("line {}: field {} is not a number", i + 2, k + 1))
            };
            Ok(Row {
                agent: f[0].into(),
                seed: num(2)? as u64,
                task: f[3].into(),
                episode: num(4)? as usize,
                ret: num(5)?,
                steps: num(6)? as usize,
                seconds: num(7)?,
                fit_seconds: num(8)?,
                policy_seconds: if fields == 10 { num(9)? } else { 0.0 },
            })
        })
        .collect()
}

/// Mean and std over seeds (each seed: the mean over its test tasks) of the return at each episode.
pub fn curve(rows: &[Row], agent: &str, episodes: usize) -> Vec<(usize, f64, f64)> {
    let seeds: std::collections::BTreeSet<u64> = rows
        .iter()
        .filter(|r| r.agent == agent)
        .map(|r| r.seed)
        .collect();
    (1..=episodes)
        .filter_map(|k| {
            let per_seed: Vec<f64> = seeds
                .iter()
                .filter_map(|&s| {
                    let v: Vec<f64> = rows
                        .iter()
                        .filter(|r| r.agent == agent && r.seed == s && r.episode == k)
                        .map(|r| r.ret)
                        .collect();
                    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
                })
                .collect();
            if per_seed.is_empty() {
                return None;
            }
            let n = per_seed.len() as f64;
            let m = per_seed.iter().sum::<f64>() / n;
            let sd = (per_seed.iter().map(|v| (v - m).powi(2)).sum::<f64>() / n).sqrt();
            Some((k, m, sd))
        })
        .collect()
}

/// The mean of `v` (NaN when empty: a window without episodes, written as an empty cell).
fn mean_of(v: impl Iterator<Item = f64>) -> f64 {
    let (n, s) = v.fold((0usize, 0.0f64), |(n, s), x| (n + 1, s + x));
    if n == 0 { f64::NAN } else { s / n as f64 }
}

/// A summary window: its column name and which episodes (from 1) it holds.
type Window = (&'static str, Box<dyn Fn(usize) -> bool>);

/// The summary windows: episode 1, episodes 1–5, the last episode.
fn windows(last: usize) -> [Window; 3] {
    [
        ("episode_1", Box::new(|k| k == 1)),
        ("episodes_1_5", Box::new(|k| k <= 5)),
        ("final", Box::new(move |k| k == last)),
    ]
}

/// One agent's line of the summary.
struct AgentSummary<'a> {
    agent: &'a str,
    /// Mean return in each window.
    means: [f64; 3],
    /// Percent of the oracle's mean in each window (empty without a positive oracle return).
    pcts: [String; 3],
    /// The first episode whose mean return reaches 80 % of the oracle's mean over all its episodes.
    first_80: Option<usize>,
    /// Mean re-fit and SAC training times over the episodes that had them.
    fit_seconds: f64,
    policy_seconds: f64,
}

/// The summary of every agent of `agents` over `rows` (episodes 1..=`last`).
fn summarize<'a>(agents: &[&'a str], rows: &[Row], last: usize) -> Vec<AgentSummary<'a>> {
    let oracle = AgentKind::Oracle.name();
    let has_oracle = agents.contains(&oracle);
    let mean = |agent: &str, f: &dyn Fn(usize) -> bool| {
        mean_of(
            rows.iter()
                .filter(|r| r.agent == agent && f(r.episode))
                .map(|r| r.ret),
        )
    };
    // Mean wall times: the re-fit after an episode, and the SAC training before one, over the episodes that
    // had it (a SAC agent's exploration episode has none); one adaptation round of a SAC agent is the sum.
    let mean_secs = |agent: &str, f: &dyn Fn(&Row) -> f64| {
        let m = mean_of(
            rows.iter()
                .filter(|r| r.agent == agent)
                .map(f)
                .filter(|&t| t > 0.0),
        );
        if m.is_nan() { 0.0 } else { m }
    };
    let windows = windows(last);
    let oracle_all = mean(oracle, &|_| true);
    agents
        .iter()
        .map(|&agent| {
            let means = windows.each_ref().map(|(_, f)| mean(agent, f.as_ref()));
            let pcts = [0, 1, 2].map(|w| {
                let o = mean(oracle, windows[w].1.as_ref());
                // A percentage of a negative return says nothing: only for positive oracle returns.
                if has_oracle && o > 1e-12 && means[w].is_finite() {
                    format!("{:.1}", 100.0 * means[w] / o)
                } else {
                    String::new()
                }
            });
            let first_80 = (has_oracle && oracle_all > 1e-12)
                .then(|| (1..=last).find(|&k| mean(agent, &|j| j == k) >= 0.8 * oracle_all))
                .flatten();
            AgentSummary {
                agent,
                means,
                pcts,
                first_80,
                fit_seconds: mean_secs(agent, &|r| r.fit_seconds),
                policy_seconds: mean_secs(agent, &|r| r.policy_seconds),
            }
        })
        .collect()
}

/// `summary.csv`.
fn summary_csv(lines: &[AgentSummary<'_>], last: usize) -> String {
    let num = |v: f64| {
        if v.is_finite() {
            format!("{v:.3}")
        } else {
            String::new()
        }
    };
    let names = windows(last).map(|(n, _)| n);
    let mut csv = String::from("agent");
    for n in names {
        csv.push_str(&format!(",{n}"));
    }
    for n in names {
        csv.push_str(&format!(",{n}_pct_oracle"));
    }
    csv.push_str(",first_episode_80pct_oracle,mean_fit_seconds,mean_policy_seconds\n");
    for s in lines {
        csv.push_str(s.agent);
        for v in s.means {
            csv.push_str(&format!(",{}", num(v)));
        }
        for p in &s.pcts {
            csv.push_str(&format!(",{p}"));
        }
        csv.push_str(&format!(
            ",{},{:.3},{:.3}\n",
            s.first_80.map_or(String::new(), |k| k.to_string()),
            s.fit_seconds,
            s.policy_seconds
        ));
    }
    csv
}

/// The summary as a table on stdout.
fn print_table(lines: &[AgentSummary<'_>], last: usize) -> Result<()> {
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "{:<16} {:>12} {:>14} {:>12} {:>10}   (mean return; % of the oracle; first episode at ≥ 80 % of it)",
        "agent",
        "episode 1",
        "episodes 1-5",
        format!("episode {last}"),
        "≥ 80 %"
    )?;
    let cell = |v: f64, p: &str| {
        if !v.is_finite() {
            "–".to_string()
        } else if p.is_empty() {
            format!("{v:.2}")
        } else {
            format!("{v:.2} ({p}%)")
        }
    };
    for s in lines {
        writeln!(
            out,
            "{:<16} {:>12} {:>14} {:>12} {:>10}",
            s.agent,
            cell(s.means[0], &s.pcts[0]),
            cell(s.means[1], &s.pcts[1]),
            cell(s.means[2], &s.pcts[2]),
            s.first_80.map_or("–".to_string(), |k| format!("ep. {k}"))
        )?;
    }
    Ok(())
}

/// `curves.csv` (mean and std over seeds per episode, the plotted numbers) and `returns.svg`.
fn write_curves(cfg: &ExperimentConfig, agents: &[&str], out: &Path, rows: &[Row]) -> Result<()> {
    let e = &cfg.experiment;
    let curves: Vec<pacoh_learn::report::Curve> = agents
        .iter()
        .map(|g| (g.to_string(), curve(rows, g, e.episodes)))
        .collect();
    let mut csv = String::from("agent,episode,mean_return,std_over_seeds\n");
    for (agent, points) in &curves {
        for (k, m, sd) in points {
            csv.push_str(&format!("{agent},{k},{m:.4},{sd:.4}\n"));
        }
    }
    write_atomically(&out.join("curves.csv"), csv.as_bytes())?;
    pacoh_learn::report::returns_svg(
        &out.join("returns.svg"),
        &curves,
        &format!(
            "{}: return per episode (mean ± std over {} seeds)",
            e.env, e.seeds
        ),
    )
}

/// Writes `summary.csv` (mean returns per window, % of the oracle, first episode at 80 % of it, mean wall
/// times), `curves.csv` and `returns.svg` from `rows`, and prints the summary table.
pub fn write_summary(cfg: &ExperimentConfig, out: &Path, rows: &[Row]) -> Result<()> {
    let e = &cfg.experiment;
    let agents: Vec<&str> = e.agents.iter().map(|a| a.name()).collect();
    let lines = summarize(&agents, rows, e.episodes);
    print_table(&lines, e.episodes)?;
    write_atomically(
        &out.join("summary.csv"),
        summary_csv(&lines, e.episodes).as_bytes(),
    )?;
    write_curves(cfg, &agents, out, rows)
}

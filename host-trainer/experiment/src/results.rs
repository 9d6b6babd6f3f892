//! The results of an experiment: one row per episode (`episodes.csv`, read back to resume), the summary
//! over seeds and tasks (`summary.csv`), the return curves (`curves.csv`, `returns.svg`).

use std::io::Write;

use anyhow::{Context, Result, bail};

use crate::agents::AgentKind;
use crate::config::ExperimentConfig;
use pacoh_learn::util::fs::write_atomically;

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

/// Writes `summary.csv` (mean returns per window, % of the oracle, first episode at 80 % of it, mean wall
/// times), `curves.csv` and `returns.svg` from `rows`, and prints the summary table.
pub fn write_summary(cfg: &ExperimentConfig, out: &std::path::Path, rows: &[Row]) -> Result<()> {
    let e = &cfg.experiment;
    let agents: Vec<&str> = e.agents.iter().map(|a| a.name()).collect();
    let oracle = AgentKind::Oracle.name();
    // NaN for a window without episodes (a partial run): written as an empty cell.
    let mean = |agent: &str, f: &dyn Fn(usize) -> bool| -> f64 {
        let v: Vec<f64> = rows
            .iter()
            .filter(|r| r.agent == agent && f(r.episode))
            .map(|r| r.ret)
            .collect();
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let num = |v: f64| {
        if v.is_finite() {
            format!("{v:.3}")
        } else {
            String::new()
        }
    };
    let last = e.episodes;
    let has_oracle = agents.contains(&oracle);
    type Window = (&'static str, Box<dyn Fn(usize) -> bool>);
    let windows: [Window; 3] = [
        ("episode_1", Box::new(|k| k == 1)),
        ("episodes_1_5", Box::new(|k| k <= 5)),
        ("final", Box::new(move |k| k == last)),
    ];
    let mut sum = String::from("agent");
    for (name, _) in &windows {
        sum.push_str(&format!(",{name}"));
    }
    for (name, _) in &windows {
        sum.push_str(&format!(",{name}_pct_oracle"));
    }
    sum.push_str(",first_episode_80pct_oracle,mean_fit_seconds,mean_policy_seconds\n");
    // Mean wall times: the re-fit after an episode, and the SAC training before one, over the episodes that
    // had it (a SAC agent's exploration episode has none); one adaptation round of a SAC agent is the sum.
    let mean_secs = |agent: &str, f: &dyn Fn(&Row) -> f64| -> f64 {
        let v: Vec<f64> = rows
            .iter()
            .filter(|r| r.agent == agent)
            .map(f)
            .filter(|&t| t > 0.0)
            .collect();
        if v.is_empty() {
            0.0
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    // The first episode whose mean return (over seeds and tasks) reaches 80 % of the oracle's mean return
    // over all its episodes (only for a positive oracle return).
    let oracle_all = mean(oracle, &|_| true);
    let first_80 = |agent: &str| -> Option<usize> {
        (has_oracle && oracle_all > 1e-12)
            .then(|| (1..=last).find(|&k| mean(agent, &|j| j == k) >= 0.8 * oracle_all))
            .flatten()
    };
    let mut out_txt = std::io::stdout().lock();
    writeln!(
        out_txt,
        "{:<16} {:>12} {:>14} {:>12} {:>10}   (mean return; % of the oracle; first episode at ≥ 80 % of it)",
        "agent",
        "episode 1",
        "episodes 1-5",
        format!("episode {last}"),
        "≥ 80 %"
    )?;
    for &agent in &agents {
        let vals: Vec<f64> = windows
            .iter()
            .map(|(_, f)| mean(agent, f.as_ref()))
            .collect();
        let pcts: Vec<String> = windows
            .iter()
            .zip(&vals)
            .map(|((_, f), v)| {
                let o = mean(oracle, f.as_ref());
                // A percentage of a negative return says nothing: only for positive oracle returns.
                if has_oracle && o > 1e-12 && v.is_finite() {
                    format!("{:.1}", 100.0 * v / o)
                } else {
                    String::new()
                }
            })
            .collect();
        sum.push_str(agent);
        for v in &vals {
            sum.push_str(&format!(",{}", num(*v)));
        }
        for p in &pcts {
            sum.push_str(&format!(",{p}"));
        }
        let reached = first_80(agent);
        sum.push_str(&format!(
            ",{},{:.3},{:.3}\n",
            reached.map_or(String::new(), |k| k.to_string()),
            mean_secs(agent, &|r| r.fit_seconds),
            mean_secs(agent, &|r| r.policy_seconds)
        ));
        let cell = |v: f64, p: &str| {
            if !v.is_finite() {
                "–".to_string()
            } else if p.is_empty() {
                format!("{v:.2}")
            } else {
                format!("{v:.2} ({p}%)")
            }
        };
        writeln!(
            out_txt,
            "{agent:<16} {:>12} {:>14} {:>12} {:>10}",
            cell(vals[0], &pcts[0]),
            cell(vals[1], &pcts[1]),
            cell(vals[2], &pcts[2]),
            reached.map_or("–".to_string(), |k| format!("ep. {k}"))
        )?;
    }
    write_atomically(&out.join("summary.csv"), sum.as_bytes())?;
    let curves: Vec<pacoh_learn::report::Curve> = agents
        .iter()
        .map(|g| (g.to_string(), curve(rows, g, e.episodes)))
        .collect();
    // The plotted curves as numbers: mean and std over seeds per episode.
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
    )?;
    Ok(())
}

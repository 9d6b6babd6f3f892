//! `pacoh sweep plan`: a sweep file expanded into its manifest, the list of independent jobs.
//!
//! A sweep file is a `pacoh experiment` configuration (its sections, the base of every cell) plus a
//! `[sweep]` section:
//!
//! ```toml
//! [sweep]
//! seeds = 5                      # or a list, [0, 3]; absent: 0..experiment.seeds
//! [[sweep.grid]]                 # each grid: the product of its lists; the sweep: every grid's cells
//! "experiment.action_cost" = [0.0, 0.1]
//! "planner.horizon" = [40, 80]
//!
//! [experiment]
//! env = "sparse-pendulum"
//! agents = ["pacoh-rl", "pacoh-rl-greedy", "oracle"]
//! ```
//!
//! Each combination of a grid's values is a **cell**: one experiment configuration, checked as `pacoh
//! experiment` checks it. The jobs of the manifest are of two kinds:
//!
//! - a **meta** job meta-trains one model (PACOH-NN's priors or GrBAL's network) of one seed and writes it to
//!   `meta/`; cells whose models would be the same (equal fingerprints: same plant, meta-training tasks, data
//!   collection, networks and learner settings) share one meta job, so no job repeats another's
//!   meta-training;
//! - an **episodes** job runs one agent on one test task of one seed of one cell for all its episodes (the
//!   smallest unit that stands alone: each episode depends on the re-fits before it), after the meta job of
//!   its model, and writes that block's rows to `jobs/NNNNN/episodes.csv`.
//!
//! Meta jobs come first in the manifest, so that a scheduler can run them as one array and the episodes as a
//! second one that waits for it. Every job carries a hash of what it computes (its coordinates and its cell's
//! whole configuration); the manifest carries a hash of all of it, checked on every load, so a manifest
//! edited by hand and a changed grid are told apart from the planned one.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use crate::agents::{AgentKind, MetaModel};
use crate::config::ExperimentConfig;
use crate::priors::{ModelPaths, check_disjoint, model_fingerprint, test_tasks};
use pacoh_learn::util::hash::crc64_hex;

/// The manifest's file name in a sweep folder.
pub const MANIFEST: &str = "manifest.toml";
/// The copy of the sweep file that made the manifest.
pub const SOURCE: &str = "sweep.toml";
/// At most this many jobs in one sweep.
pub const MAX_JOBS: usize = 100_000;

/// One experiment configuration of the grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// Its name (`c000`, `c001`, …): its merged results go to `cells/<id>/`.
    pub id: String,
    /// The values of the varied keys in this cell, as the sweep file wrote them (every varied key of the
    /// sweep: the base's value, or the default, where this cell's grid does not vary it; absent where the
    /// key is an option left unset).
    pub values: BTreeMap<String, toml::Value>,
    /// The resolved configuration.
    pub config: ExperimentConfig,
}

/// What a job computes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Work {
    /// Meta-trains `model` of `seed` (with the configuration of the job's cell) into `file`.
    Meta {
        /// Which meta-learned model.
        model: MetaModel,
        /// The experiment seed.
        seed: u64,
        /// The model file, relative to the sweep folder.
        file: String,
    },
    /// Runs `agent` on test task `task` (the `task_index`-th of `seed`) for every episode.
    Episodes {
        /// The experiment seed.
        seed: u64,
        /// Index of the test task within the seed.
        task_index: usize,
        /// The test task.
        task: String,
        /// The agent.
        agent: AgentKind,
    },
}

/// One row of the manifest: an independent job.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Job {
    /// Its row (the Slurm array index).
    pub index: usize,
    /// Index of its cell in [`Manifest::cells`].
    pub cell: usize,
    /// The jobs that must be done before it starts (the meta job of its model).
    pub after: Vec<usize>,
    /// Its state folder, relative to the sweep folder (`jobs/NNNNN`).
    pub folder: String,
    /// CRC-64 of what it computes: its work and its cell's configuration.
    pub hash: String,
    /// What it computes.
    pub work: Work,
}

/// The manifest: every cell and every job of a sweep.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// The experiment seeds every cell runs.
    pub seeds: Vec<u64>,
    /// The varied keys (dotted, `section.key`), the leading columns of the merged CSVs.
    pub varied: Vec<String>,
    /// The cells.
    pub cells: Vec<Cell>,
    /// The jobs: meta jobs first.
    pub jobs: Vec<Job>,
}

/// The `[sweep]` section.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepSection {
    /// The seeds: a count (0..N) or a list.
    seeds: Option<SeedList>,
    /// The grids.
    #[serde(default)]
    grid: Vec<toml::Table>,
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum SeedList {
    Count(u64),
    List(Vec<u64>),
}

/// Sets the dotted `key` (`section.key`) of `table` to `value`.
fn set_dotted(table: &mut toml::Table, key: &str, value: toml::Value) -> Result<()> {
    let parts: Vec<&str> = key.split('.').collect();
    if parts.len() < 2 || parts.iter().any(|p| p.is_empty()) {
        bail!("sweep.grid: key `{key}` is not `section.key` (e.g. `planner.horizon`)");
    }
    let mut t = table;
    for p in &parts[..parts.len() - 1] {
        t = t
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .with_context(|| format!("sweep.grid: `{key}`: `{p}` is not a section"))?;
    }
    t.insert(parts[parts.len() - 1].to_string(), value);
    Ok(())
}

/// The value at the dotted `key` of `table`.
fn get_dotted<'t>(table: &'t toml::Table, key: &str) -> Option<&'t toml::Value> {
    let mut parts = key.split('.');
    let mut v = table.get(parts.next()?)?;
    for p in parts {
        v = v.as_table()?.get(p)?;
    }
    Some(v)
}

/// Every combination of `grid`'s lists, each as (key, value) pairs in key order.
fn combinations(grid: &toml::Table) -> Result<Vec<Vec<(String, toml::Value)>>> {
    let mut out: Vec<Vec<(String, toml::Value)>> = vec![Vec::new()];
    for (key, values) in grid {
        if key == "experiment.seeds" {
            bail!(
                "sweep.grid: the seeds are the sweep's own (`[sweep] seeds = …`), not a grid key"
            );
        }
        let values = values
            .as_array()
            .filter(|v| !v.is_empty())
            .with_context(|| format!("sweep.grid: `{key}` must be a non-empty list of values"))?;
        out = out
            .into_iter()
            .flat_map(|c| {
                values.iter().map(move |v| {
                    let mut c = c.clone();
                    c.push((key.clone(), v.clone()));
                    c
                })
            })
            .collect();
    }
    Ok(out)
}

/// A value as a CSV cell (strings bare, lists joined by `+`).
pub fn value_cell(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        toml::Value::Array(a) => a.iter().map(value_cell).collect::<Vec<_>>().join("+"),
        other => other.to_string(),
    }
}

/// The model file of `m` for `seed` under `cfg`, relative to the sweep folder (named by its fingerprint, so
/// that cells making the same model name the same file).
pub fn meta_file(cfg: &ExperimentConfig, seed: u64, m: MetaModel) -> Option<String> {
    let fp = model_fingerprint(cfg, seed, m)?;
    let name = match m {
        MetaModel::Nothing | MetaModel::LatentGp | MetaModel::PooledGp => return None,
        MetaModel::PacohPriors => "priors",
        MetaModel::Grbal => "grbal",
    };
    Some(format!(
        "meta/{name}-seed{seed}-{}.pacoh",
        &crc64_hex(fp.as_bytes())[..12]
    ))
}

/// Where the meta-learned models of `seed` under `cfg` are in the sweep folder `dir`.
pub fn model_paths(dir: &Path, cfg: &ExperimentConfig, seed: u64) -> ModelPaths {
    let path = |m| dir.join(meta_file(cfg, seed, m).unwrap_or_default());
    ModelPaths {
        priors: path(MetaModel::PacohPriors),
        grbal: path(MetaModel::Grbal),
    }
}

impl Manifest {
    /// Expands the sweep file `text` (its path `source` for messages) into cells and jobs.
    pub fn from_sweep(text: &str, source: &Path) -> Result<Self> {
        let mut base: toml::Table = text
            .parse()
            .with_context(|| format!("{} is not TOML", source.display()))?;
        let sweep: SweepSection = match base.remove("sweep") {
            None => SweepSection::default(),
            Some(v) => v
                .try_into()
                .with_context(|| format!("{}: [sweep]", source.display()))?,
        };
        let grids = if sweep.grid.is_empty() {
            vec![toml::Table::new()]
        } else {
            sweep.grid
        };
        let mut varied: Vec<String> = grids.iter().flat_map(|g| g.keys().cloned()).collect();
        varied.sort();
        varied.dedup();
        let mut cells = Vec::new();
        for grid in &grids {
            for combo in combinations(grid)? {
                let mut table = base.clone();
                for (k, v) in &combo {
                    set_dotted(&mut table, k, v.clone())?;
                }
                let label = combo
                    .iter()
                    .map(|(k, v)| format!("{k} = {v}"))
                    .collect::<Vec<_>>()
                    .join(", ");
                let id = format!("c{:03}", cells.len());
                let what = if label.is_empty() {
                    format!("{}", source.display())
                } else {
                    format!("{}: cell {id} ({label})", source.display())
                };
                let config: ExperimentConfig = table
                    .clone()
                    .try_into()
                    .with_context(|| format!("{what}: not an experiment configuration"))?;
                cells.push((id, table, config, what));
            }
        }
        let seeds: Vec<u64> = match sweep.seeds {
            None => {
                let n = cells.first().map_or(0, |c| c.2.experiment.seeds);
                (0..n).collect()
            }
            Some(SeedList::Count(n)) => (0..n).collect(),
            Some(SeedList::List(mut v)) => {
                v.sort_unstable();
                v.dedup();
                v
            }
        };
        let Some(&last) = seeds.last() else {
            bail!("{}: the sweep has no seeds", source.display());
        };
        let mut done_cells = Vec::new();
        for (id, table, mut config, what) in cells {
            config.experiment.seeds = last + 1;
            let config = config.completed().with_context(|| what.clone())?;
            // a key this cell's grid does not vary: the value the configuration resolves to
            let resolved = toml::Table::try_from(&config).unwrap_or_default();
            let values = varied
                .iter()
                .filter_map(|k| {
                    let v = get_dotted(&table, k).or_else(|| get_dotted(&resolved, k));
                    v.map(|v| (k.clone(), v.clone()))
                })
                .collect();
            if config.meta_learning() {
                for &s in &seeds {
                    check_disjoint(&config.experiment, s).with_context(|| what.clone())?;
                }
            }
            done_cells.push(Cell { id, values, config });
        }
        Self::with_jobs(seeds, varied, done_cells)
    }

    /// The manifest of `cells`: their meta jobs (one per distinct model), then their episode jobs.
    fn with_jobs(seeds: Vec<u64>, varied: Vec<String>, cells: Vec<Cell>) -> Result<Self> {
        let mut jobs: Vec<Job> = Vec::new();
        let mut meta_of: BTreeMap<String, usize> = BTreeMap::new();
        let push = |jobs: &mut Vec<Job>, cell: usize, after: Vec<usize>, work: Work| {
            let index = jobs.len();
            jobs.push(Job {
                index,
                cell,
                after,
                folder: format!("jobs/{index:05}"),
                hash: String::new(),
                work,
            });
            index
        };
        for (ci, c) in cells.iter().enumerate() {
            for &seed in &seeds {
                for m in [MetaModel::PacohPriors, MetaModel::Grbal] {
                    if c.config.needs(m) {
                        let file = meta_file(&c.config, seed, m).context("no model file")?;
                        if let std::collections::btree_map::Entry::Vacant(slot) =
                            meta_of.entry(file.clone())
                        {
                            let work = Work::Meta {
                                model: m,
                                seed,
                                file,
                            };
                            slot.insert(push(&mut jobs, ci, vec![], work));
                        }
                    }
                }
            }
        }
        for (ci, c) in cells.iter().enumerate() {
            let e = &c.config.experiment;
            for &seed in &seeds {
                for (task_index, task) in test_tasks(e, seed).into_iter().enumerate() {
                    for &agent in &e.agents {
                        let after = meta_file(&c.config, seed, agent.meta_model())
                            .map(|f| vec![meta_of[&f]])
                            .unwrap_or_default();
                        let work = Work::Episodes {
                            seed,
                            task_index,
                            task: task.clone(),
                            agent,
                        };
                        push(&mut jobs, ci, after, work);
                        if jobs.len() > MAX_JOBS {
                            bail!("the sweep has more than {MAX_JOBS} jobs: split it");
                        }
                    }
                }
            }
        }
        for j in &mut jobs {
            j.hash = job_hash(j, &cells[j.cell].config);
        }
        Ok(Self {
            seeds,
            varied,
            cells,
            jobs,
        })
    }

    /// The manifest file's text: a comment, the hash of the rest, the rest.
    pub fn to_text(&self) -> Result<String> {
        let body = toml::to_string(self).context("cannot serialise the manifest")?;
        Ok(format!(
            "# pacoh sweep manifest, written by `pacoh sweep plan`; do not edit (the hash below is checked)\n\
             hash = \"{}\"\n\n{body}",
            crc64_hex(body.as_bytes())
        ))
    }

    /// The hash of this manifest (as written in its file).
    pub fn hash(&self) -> Result<String> {
        let body = toml::to_string(self).context("cannot serialise the manifest")?;
        Ok(crc64_hex(body.as_bytes()))
    }

    /// Reads the manifest of the sweep folder `dir`, refusing one whose content does not match its hash.
    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join(MANIFEST);
        let text = std::fs::read_to_string(&path).with_context(|| {
            format!(
                "{} holds no sweep ({} missing): plan one with `pacoh sweep plan --config FILE --out {}`",
                dir.display(),
                MANIFEST,
                dir.display()
            )
        })?;
        let mut table: toml::Table = text
            .parse()
            .with_context(|| format!("{} is not TOML", path.display()))?;
        let stored = table
            .remove("hash")
            .and_then(|h| h.as_str().map(str::to_string))
            .with_context(|| format!("{} has no hash", path.display()))?;
        let m: Manifest = table
            .try_into()
            .with_context(|| format!("{} is not a sweep manifest", path.display()))?;
        let hash = m.hash()?;
        if hash != stored || !m.consistent() {
            bail!(
                "{} was edited after `pacoh sweep plan` wrote it (hash {hash}, recorded {stored}): plan the sweep again into a new folder",
                path.display()
            );
        }
        Ok(m)
    }

    /// Whether every job's row, cell, dependencies and hash are the ones planning gives.
    fn consistent(&self) -> bool {
        self.jobs.iter().enumerate().all(|(i, j)| {
            j.index == i
                && j.cell < self.cells.len()
                && j.after.iter().all(|&a| a < i)
                && j.hash == job_hash(j, &self.cells[j.cell].config)
        })
    }

    /// The job at row `index`, or an error naming the range.
    pub fn job(&self, index: usize) -> Result<&Job> {
        self.jobs.get(index).with_context(|| {
            format!(
                "job index {index} is out of range: this sweep has {} jobs (0..={})",
                self.jobs.len(),
                self.jobs.len().saturating_sub(1)
            )
        })
    }

    /// One line naming job `j` (its kind, cell and coordinates).
    pub fn describe(&self, j: &Job) -> String {
        let cell = &self.cells[j.cell].id;
        match &j.work {
            Work::Meta { model, seed, .. } => {
                let m = super::merge::model_name(*model);
                format!("meta {m}, seed {seed} (cell {cell})")
            }
            Work::Episodes {
                seed, task, agent, ..
            } => format!("episodes {agent}, seed {seed}, task {task} (cell {cell})"),
        }
    }
}

/// The hash of job `j` of a cell configured as `cfg`: its work, its dependencies and the whole configuration.
fn job_hash(j: &Job, cfg: &ExperimentConfig) -> String {
    #[derive(Serialize)]
    struct What<'a> {
        work: &'a Work,
        after: &'a [usize],
        config: &'a ExperimentConfig,
    }
    let text = toml::to_string(&What {
        work: &j.work,
        after: &j.after,
        config: cfg,
    })
    .unwrap_or_default();
    crc64_hex(text.as_bytes())
}

/// `pacoh sweep plan`: writes the manifest of the sweep file `config` into `out` (nothing when `out` holds
/// this very sweep already; an error when it holds another).
pub fn plan(config: &Path, out: &Path) -> Result<Manifest> {
    let text = std::fs::read_to_string(config)
        .with_context(|| format!("cannot read {}", config.display()))?;
    let m = Manifest::from_sweep(&text, config)?;
    let path = out.join(MANIFEST);
    if path.exists() {
        let old = Manifest::load(out)?;
        if old != m {
            bail!(
                "{} holds another sweep (manifest {}, this grid {}): two sweeps never share a folder; use another --out",
                out.display(),
                old.hash()?,
                m.hash()?
            );
        }
        eprintln!(
            "{} holds this sweep already ({} jobs): nothing to plan",
            out.display(),
            m.jobs.len()
        );
        return Ok(m);
    }
    if out.exists()
        && std::fs::read_dir(out)
            .map(|mut d| d.next().is_some())
            .unwrap_or(false)
    {
        bail!(
            "{} is not empty and holds no sweep: plan into a new or empty folder",
            out.display()
        );
    }
    std::fs::create_dir_all(out.join("jobs"))
        .with_context(|| format!("cannot create {}", out.display()))?;
    std::fs::create_dir_all(out.join("meta"))?;
    pacoh_core::files::write_atomically(&out.join(SOURCE), text.as_bytes())?;
    pacoh_core::files::write_atomically(&path, m.to_text()?.as_bytes())?;
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    const GRID: &str = r#"
[sweep]
seeds = 2
[[sweep.grid]]
"planner.horizon" = [4, 6]
"experiment.beta" = [0.0, 1.0]

[experiment]
env = "pendulum"
agents = ["pacoh-rl", "pacoh-rl-greedy", "oracle"]
test_tasks = 1
train_tasks = 2
meta_episodes = 1
"#;

    #[test]
    fn a_grid_expands_into_cells_and_meta_training_is_shared() {
        let m = Manifest::from_sweep(GRID, Path::new("g.toml")).unwrap();
        assert_eq!(m.cells.len(), 4);
        assert_eq!(m.varied, ["experiment.beta", "planner.horizon"]);
        // horizon and β do not make the priors: one meta job per seed for all four cells
        let meta: Vec<&Job> = m
            .jobs
            .iter()
            .filter(|j| matches!(j.work, Work::Meta { .. }))
            .collect();
        assert_eq!(meta.len(), 2);
        assert_eq!(m.jobs.len(), 2 + 4 * 2 * 3);
        // meta jobs first; the meta-learning agents wait for their seed's, the oracle for nothing
        for j in &m.jobs[2..] {
            let Work::Episodes { seed, agent, .. } = &j.work else {
                panic!("meta job after the episodes")
            };
            if *agent == AgentKind::Oracle {
                assert!(j.after.is_empty());
            } else {
                assert_eq!(j.after, vec![*seed as usize]);
            }
        }
        let horizons: Vec<usize> = m.cells.iter().map(|c| c.config.planner.horizon).collect();
        assert_eq!(horizons, [4, 6, 4, 6]);
        assert_eq!(m.cells[1].config.experiment.beta, Some(0.0));
        // every job's hash is its own
        let mut hashes: Vec<&str> = m.jobs.iter().map(|j| j.hash.as_str()).collect();
        hashes.sort_unstable();
        hashes.dedup();
        assert_eq!(hashes.len(), m.jobs.len());
    }

    #[test]
    fn the_manifest_round_trips_and_an_edit_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let m = Manifest::from_sweep(GRID, Path::new("g.toml")).unwrap();
        std::fs::write(dir.path().join(MANIFEST), m.to_text().unwrap()).unwrap();
        assert_eq!(Manifest::load(dir.path()).unwrap(), m);
        let text = m.to_text().unwrap().replace("horizon = 6", "horizon = 7");
        std::fs::write(dir.path().join(MANIFEST), text).unwrap();
        let err = Manifest::load(dir.path()).unwrap_err().to_string();
        assert!(err.contains("was edited"), "{err}");
    }

    #[test]
    fn bad_grids_are_refused_with_the_key() {
        let bad = |grid: &str| {
            let text = format!("[sweep]\n[[sweep.grid]]\n{grid}\n");
            format!(
                "{:#}",
                Manifest::from_sweep(&text, Path::new("g.toml")).unwrap_err()
            )
        };
        assert!(bad("\"planner.horizon\" = 4").contains("non-empty list"));
        assert!(bad("\"planner.horizon\" = []").contains("non-empty list"));
        assert!(bad("horizon = [4]").contains("section.key"));
        assert!(bad("\"planner.horizn\" = [4]").contains("horizn"));
        assert!(bad("\"experiment.seeds\" = [4]").contains("sweep's own"));
        assert!(bad("\"experiment.episodes\" = [0]").contains("cell c000"));
    }
}

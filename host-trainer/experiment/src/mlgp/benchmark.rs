//! `pacoh gp-benchmark`: the protocol of "Meta Reinforcement Learning with Latent Variable Gaussian
//! Processes" (Sæmundsson, Hofmann, Deisenroth, UAI 2018) for several models and random initialisations,
//! and its Tables 1–2 and Figs. 6–7 from the results.
//!
//! One **job** is one model on one initialisation ([`protocol::resume`]). Its trials go to
//! `OUT/jobs/<model>-init<NN>.csv`, written in one piece when the job ends, so a job is either done or
//! absent; its log lines go to `OUT/jobs/<model>-init<NN>.log` as they happen. A rerun into the same
//! folder skips the done jobs (a file that does not read back as a whole job is run again). A running
//! job keeps `OUT/jobs/<model>-init<NN>.checkpoint` (rewritten atomically just before every model
//! update, with a CRC-32; removed when the job is done): a job stopped midway (killed, out of time on a
//! cluster) goes on from its last model update when run again, to the same trials, its log cut back to
//! that point. A damaged checkpoint, or one of other settings or of another version of pacoh, is
//! started over. A job is claimed by an exclusive `flock` on `OUT/jobs/<model>-init<NN>.lock`, which the
//! kernel releases however the process ends; a job another process holds is skipped. `--init I` runs
//! one initialisation only (with `--models M`, one job): the unit of an array job on a cluster, which
//! `--slurm` writes and submits ([`super::slurm`]). The folder's `config.toml` keeps every model and
//! the most initialisations any run into it named.
//!
//! From every done job, `OUT/table.csv` and `OUT/table.md` give per model, as mean ± standard error over
//! initialisations:
//!
//! - **train** and **test**: the interaction time until a task is solved (trials × the episode's
//!   seconds), averaged over the training or the test tasks; a task never solved counts at
//!   `max_trials` trials, the number of trials it had;
//! - **single shot**: the success rate of the test tasks' first trials, on the model of the training tasks
//!   (for SGP-I, with `sgp_i_all_pairs`, over every training task's model on every test task; with
//!   `sgp_i_from_scratch`, whose first test trial is random, over those attempts alone).
//!
//! `OUT/curve.csv` and `OUT/success.svg`: the share of tasks solved within k trials (k = 1…`max_trials`),
//! mean ± standard error over initialisations, for the test and the training tasks. `table.md` also
//! gives the first trials at which that mean share of the test tasks reaches 80 % and 90 % (the figures
//! the paper's text reads off its Figs. 6 and 7), and beneath the measured rows the paper's own table
//! for the plant ([`paper_table`]; not for a run on a subset of the grids, `[benchmark] train_tasks` or
//! `test_tasks`, whose tasks the table names instead).
//! `OUT/config.toml` is the resolved configuration; a rerun with other settings into the same folder is
//! refused.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::{Seek as _, Write as _};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail, ensure};
use firmware_sim::plant::{cartpole, double_pendulum};
use pacoh_core::files::{Locked, try_lock, write_atomically};
use pacoh_learn::gp::mpc::MpcConfig;
use pacoh_learn::gp::train::{Batching, GpConfig};
use serde::{Deserialize, Serialize};

use super::GpPlant;
use super::protocol::{self, GpModelKind, ModelUpdate, ProtocolConfig, TaskOutcome};
use crate::progress::Progress;

/// `pacoh gp-benchmark`'s flags.
#[derive(Debug, clap::Args)]
pub struct GpBenchmarkArgs {
    /// Output folder: config.toml, jobs/, table.csv, table.md, curve.csv, success.svg.
    #[arg(long)]
    pub out: PathBuf,
    /// TOML configuration: `[benchmark]` (env, models, inits, seed, max_trials, sgp_i_all_pairs,
    /// sgp_i_from_scratch, model_update = "refit" or "continue", train_tasks and test_tasks: lists of
    /// the grids' task names to run alone), `[gp]` (inducing, latent_dim, lr,
    /// steps, infer_steps, batch_episodes, initial_noise, batching = "draws" or "epochs",
    /// shared_kernel and infer_as_training_task = true or false), `[mpc]` (polish_steps,
    /// shrink_horizon, warm_from_last_trial and noise_free_rollout = true or false, and
    /// `[mpc.icem]`); absent keys keep their defaults (the paper's values; a fresh model at every
    /// update and steps of one random batch, where the reference code goes on from the last model and
    /// counts steps in epochs; a kernel and inducing inputs per output, where the reference's outputs
    /// share one; a new task's inference on its own transitions' weight, where the reference weighs
    /// them as a training task's share of the data; a fixed horizon and warm starts within a trial,
    /// where the reference's horizon shrinks at the episode's end and its action sequence carries
    /// over from the task's last trial, a random trial's actions standing in for its random initial
    /// sequence; rollouts with the likelihood noise, where the reference's propagate the latent
    /// function's variance alone; SGP-I's first trial of a test task planned with a training task's
    /// model, where with `sgp_i_from_scratch = true` (it needs `sgp_i_all_pairs`) it is random, as
    /// the paper trains SGP-I on each task from scratch); OUT/config.toml of an earlier run is such a
    /// file.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Plant: `cartpole` (the cart-pole in ML-GP's mode: 10 Hz, 30 steps, 15 N) or `double-pendulum`.
    #[arg(long)]
    pub env: Option<String>,
    /// Models, comma-separated: ml-gp, sgp-ml, sgp-i.
    #[arg(long, value_delimiter = ',')]
    pub models: Option<Vec<GpModelKind>>,
    /// Random initialisations 1..=N (the paper's 20).
    #[arg(long)]
    pub inits: Option<usize>,
    /// Run only initialisation I (every model), then write the tables from all done jobs: one array task
    /// on a cluster.
    #[arg(long, conflicts_with = "report")]
    pub init: Option<usize>,
    /// Base seed: initialisation i runs from seed + i.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Trials per task at most (the paper's 15).
    #[arg(long)]
    pub max_trials: Option<usize>,
    /// Inducing points per output GP (the paper's 180).
    #[arg(long)]
    pub inducing: Option<usize>,
    /// Steps per model update (the paper's 5 000): Adam steps, or epochs with `--batching epochs`.
    #[arg(long)]
    pub steps: Option<usize>,
    /// How an update's steps take their batches: `draws` (one Adam step on one random batch of 5
    /// episodes each) or `epochs` (each step an epoch over the shuffled episodes, as the reference
    /// code counts them).
    #[arg(long, value_enum)]
    pub batching: Option<Batching>,
    /// `refit` (a fresh model at every update) or `continue` (every update goes on from the last
    /// one's model, as the reference code does).
    #[arg(long, value_enum)]
    pub model_update: Option<ModelUpdate>,
    /// Run nothing: write the tables and the curves from the jobs done so far.
    #[arg(long)]
    pub report: bool,
    /// Jobs at a time on this machine, each its own `pacoh gp-benchmark --models M --init I` process
    /// (RAYON_NUM_THREADS, unless set, is cores / N for each); their terminal output goes to
    /// OUT/logs/MODEL-initNN.log.
    #[arg(short = 'j', long, default_value_t = 1, conflicts_with_all = ["report", "slurm"])]
    pub jobs: usize,
    /// Run nothing here: write the jobs not done yet as Slurm job arrays (one per model, the array index
    /// the initialisation) and a report job after them into OUT/slurm, print each job's state, and with
    /// --submit submit them.
    #[arg(long, conflicts_with = "report")]
    pub slurm: bool,
    /// The arrays' Slurm options (with --slurm).
    #[command(flatten, next_help_heading = "Slurm (with --slurm)")]
    pub slurm_options: crate::slurm::SlurmOptions,
}

/// The `[benchmark]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BenchmarkSection {
    /// `cartpole` or `double-pendulum`.
    pub env: String,
    /// The models compared.
    pub models: Vec<GpModelKind>,
    /// Initialisations 1..=`inits`.
    pub inits: usize,
    /// Initialisation i runs from seed `seed + i`.
    pub seed: u64,
    /// Trials per task at most.
    pub max_trials: usize,
    /// SGP-I's single shot over every (training model, test task) pair, as the paper defines it.
    pub sgp_i_all_pairs: bool,
    /// SGP-I learns a test task from scratch, as the paper trains it: a random first trial, the
    /// single shot from the training models' attempts alone (needs `sgp_i_all_pairs`; off, also what a
    /// file without the key means: training task `i mod n`'s model plans test task `i`'s first trial).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub sgp_i_from_scratch: bool,
    /// `refit` (a fresh model at every update; also what a file without the key means) or `continue`
    /// (every update goes on from the last one's model, as the reference code does).
    #[serde(skip_serializing_if = "ModelUpdate::is_refit")]
    pub model_update: ModelUpdate,
    /// The training tasks run: a subset of the plant's training grid, run in the grid's order (absent,
    /// also what a file without the key means: the whole grid; [`BenchmarkConfig::resolve`] writes a
    /// set in the grid's order, and the whole grid as the key left out). For experiments on a few
    /// tasks; the paper's tables are over the whole grids.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub train_tasks: Option<Vec<String>>,
    /// The test tasks run: a subset of the plant's test grid, as `train_tasks`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub test_tasks: Option<Vec<String>>,
}

impl Default for BenchmarkSection {
    fn default() -> Self {
        Self {
            env: "cartpole".into(),
            models: vec![GpModelKind::MlGp, GpModelKind::SgpMl, GpModelKind::SgpI],
            inits: 20,
            seed: 0,
            max_trials: 15,
            sgp_i_all_pairs: true,
            sgp_i_from_scratch: false,
            model_update: ModelUpdate::Refit,
            train_tasks: None,
            test_tasks: None,
        }
    }
}

/// The whole configuration (`OUT/config.toml`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BenchmarkConfig {
    /// What runs.
    pub benchmark: BenchmarkSection,
    /// The GP fits.
    pub gp: GpConfig,
    /// The controller.
    pub mpc: MpcConfig,
}

impl BenchmarkConfig {
    /// The configuration of `a`: its file (or the defaults), then its flags; checked.
    pub fn resolve(a: &GpBenchmarkArgs) -> Result<Self> {
        let mut c: Self = match &a.config {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("reading {}", p.display()))?;
                Self::from_toml(&text).with_context(|| format!("{}", p.display()))?
            }
            None => Self::default(),
        };
        if let Some(v) = &a.models {
            // each model once, in the order given
            let mut models: Vec<GpModelKind> = Vec::new();
            for m in v {
                if !models.contains(m) {
                    models.push(*m);
                }
            }
            c.benchmark.models = models;
        }
        let b = &mut c.benchmark;
        if let Some(v) = &a.env {
            b.env.clone_from(v);
        }
        b.inits = a.inits.unwrap_or(b.inits);
        b.seed = a.seed.unwrap_or(b.seed);
        b.max_trials = a.max_trials.unwrap_or(b.max_trials);
        c.gp.inducing = a.inducing.unwrap_or(c.gp.inducing);
        c.gp.steps = a.steps.unwrap_or(c.gp.steps);
        c.gp.batching = a.batching.unwrap_or(c.gp.batching);
        c.benchmark.model_update = a.model_update.unwrap_or(c.benchmark.model_update);
        c.check()?;
        c.canonicalise_tasks()?;
        Ok(c)
    }

    /// Writes `train_tasks` and `test_tasks` in one spelling per task set, so that one set has one
    /// fingerprint: the grid's order, and the whole grid as the key left out.
    fn canonicalise_tasks(&mut self) -> Result<()> {
        let (_, train, test) = plant_of(&self.benchmark.env)?;
        let (_, some_train, some_test) = self.tasks()?;
        let b = &mut self.benchmark;
        b.train_tasks = Some(some_train).filter(|t| *t != train);
        b.test_tasks = Some(some_test).filter(|t| *t != test);
        Ok(())
    }

    /// The configuration of a TOML text: its keys over the defaults, table by table, so that a partial
    /// `[mpc.icem]` keeps `MpcConfig::mlgp`'s other values (not `IcemConfig`'s defaults); unknown keys
    /// are refused.
    pub fn from_toml(text: &str) -> Result<Self> {
        fn merge(base: &mut toml::Value, over: toml::Value) {
            match (base, over) {
                (toml::Value::Table(b), toml::Value::Table(o)) => {
                    for (k, v) in o {
                        match b.get_mut(&k) {
                            Some(bv) => merge(bv, v),
                            None => {
                                b.insert(k, v);
                            }
                        }
                    }
                }
                (b, o) => *b = o,
            }
        }
        let mut base = toml::Value::try_from(Self::default()).context("the defaults")?;
        merge(&mut base, toml::from_str(text)?);
        Ok(base.try_into()?)
    }

    /// Refuses settings the protocol cannot run.
    pub fn check(&self) -> Result<()> {
        let b = &self.benchmark;
        ensure!(!b.models.is_empty(), "[benchmark] models: none given");
        ensure!(b.inits >= 1, "[benchmark] inits must be at least 1");
        ensure!(
            b.max_trials >= 1,
            "[benchmark] max_trials must be at least 1"
        );
        ensure!(
            self.gp.latent_dim >= 1 || !b.models.contains(&GpModelKind::MlGp),
            "[gp] latent_dim must be at least 1 for ml-gp (with 0 it is sgp-ml)"
        );
        ensure!(
            b.sgp_i_all_pairs || !b.sgp_i_from_scratch,
            "[benchmark] sgp_i_from_scratch needs sgp_i_all_pairs: its single shot is the training \
             models' attempts"
        );
        let (plant, train, _) = self.tasks()?;
        let ad = GpPlant::new(plant, &train[0])?.plant.action_dim();
        pacoh_learn::gp::mpc::MomentMpc::new(self.mpc, ad, 0)
            .map_err(|e| anyhow::anyhow!("[mpc.icem] {e}"))?;
        self.gp.check().map_err(|e| anyhow::anyhow!("[gp] {e}"))
    }

    /// The plant's name and the training and test tasks run: the plant's grids ([`plant_of`]), or the
    /// subsets `[benchmark] train_tasks` and `test_tasks` name (each non-empty, without repeats, of its
    /// own grid; run in the grid's order).
    pub fn tasks(&self) -> Result<(&'static str, Vec<String>, Vec<String>)> {
        let b = &self.benchmark;
        let (plant, train, test) = plant_of(&b.env)?;
        let pick =
            |key: &str, grid: Vec<String>, given: &Option<Vec<String>>| -> Result<Vec<String>> {
                let Some(given) = given else {
                    return Ok(grid);
                };
                ensure!(
                    !given.is_empty(),
                    "[benchmark] {key}: empty (leave the key out for the whole grid)"
                );
                for (i, t) in given.iter().enumerate() {
                    ensure!(
                        grid.contains(t),
                        "[benchmark] {key}: '{t}' is not in {}'s grid ({})",
                        b.env,
                        grid.join(", ")
                    );
                    ensure!(
                        !given[..i].contains(t),
                        "[benchmark] {key}: '{t}' is given twice"
                    );
                }
                Ok(grid.into_iter().filter(|t| given.contains(t)).collect())
            };
        Ok((
            plant,
            pick("train_tasks", train, &b.train_tasks)?,
            pick("test_tasks", test, &b.test_tasks)?,
        ))
    }

    /// What decides a job's results: everything but the list of models and the number of
    /// initialisations (a run may be extended by more of either).
    fn identity(&self) -> Self {
        let mut c = self.clone();
        c.benchmark.models.clear();
        c.benchmark.inits = 0;
        c
    }

    /// A fingerprint of what decides a job's results (everything but the models and the number of
    /// initialisations, as TOML, CRC-64), written into every job's file.
    pub fn fingerprint(&self) -> Result<String> {
        let text = toml::to_string(&self.identity()).context("the configuration")?;
        Ok(pacoh_learn::util::hash::crc64_hex(text.as_bytes()))
    }

    /// The protocol's settings.
    pub fn protocol(&self) -> ProtocolConfig {
        ProtocolConfig {
            gp: self.gp.clone(),
            mpc: self.mpc,
            max_trials: self.benchmark.max_trials,
            sgp_i_all_pairs: self.benchmark.sgp_i_all_pairs,
            sgp_i_from_scratch: self.benchmark.sgp_i_from_scratch,
            model_update: self.benchmark.model_update,
        }
    }
}

/// The plant's name and its training and test tasks for `env`.
pub fn plant_of(env: &str) -> Result<(&'static str, Vec<String>, Vec<String>)> {
    Ok(match env {
        "cartpole" | "cartpole-mlgp" => (
            "cartpole-mlgp",
            cartpole::mlgp_train_tasks(),
            cartpole::mlgp_test_tasks(),
        ),
        "double-pendulum" => (
            "double-pendulum",
            double_pendulum::mlgp_train_tasks(),
            double_pendulum::mlgp_test_tasks(),
        ),
        _ => bail!("--env: ML-GP's benchmark runs on cartpole and double-pendulum, not '{env}'"),
    })
}

/// One row of a job's CSV: one trial (or SGP-I attempt) of one task.
#[derive(Clone, Debug, PartialEq)]
pub struct TrialRow {
    /// The model.
    pub model: String,
    /// The initialisation.
    pub init: usize,
    /// The task.
    pub task: String,
    /// Whether it is a test task.
    pub test: bool,
    /// The trial's number (from 1; an attempt carries 1, the first trial's).
    pub trial: usize,
    /// `random`, `single-shot`, `mpc` or `attempt`.
    pub kind: String,
    /// The training task whose model planned it (SGP-I's single shots and attempts), or empty.
    pub planned_with: String,
    /// The tip's distance from its goal at the end (m).
    pub final_tip: f64,
    /// Whether it met the success criterion.
    pub success: bool,
    /// Wall time (s).
    pub seconds: f64,
}

const HEADER: &str = "model,init,task,split,trial,kind,planned_with,final_tip_m,success,seconds";

/// A job's CSV: its rows, then a comment line with the fingerprint of the settings that made it, then one
/// with the job's wall time.
pub fn job_csv(
    model: GpModelKind,
    init: usize,
    out: &[TaskOutcome],
    settings: &str,
    wall: f64,
) -> String {
    let mut csv = format!("{HEADER}\n");
    for o in out {
        let mut trial = 0;
        for t in &o.trials {
            if t.kind != protocol::TrialKind::Attempt {
                trial += 1;
            }
            let _ = writeln!(
                csv,
                "{},{init},{},{},{trial},{},{},{:.4},{},{:.2}",
                model.name(),
                o.task,
                if o.test { "test" } else { "train" },
                t.kind.name(),
                t.planned_with.as_deref().unwrap_or(""),
                t.final_tip,
                u8::from(t.success),
                t.seconds
            );
        }
    }
    let _ = writeln!(csv, "# settings={settings}");
    let _ = writeln!(csv, "# wall_seconds={wall:.1}");
    csv
}

/// One job read back: its rows and wall time.
#[derive(Clone, Debug, PartialEq)]
pub struct Job {
    /// Its trials.
    pub rows: Vec<TrialRow>,
    /// Its wall time (s).
    pub wall: f64,
}

/// Reads a job's CSV; refuses one that is not a whole job of `model` on `init` over exactly `tasks`
/// (every task present and no other, known trial kinds, the wall-time line last) made with the settings
/// fingerprinted `settings` (a job written before jobs carried the fingerprint is taken as it is).
pub fn read_job(
    text: &str,
    model: GpModelKind,
    init: usize,
    tasks: &[String],
    settings: &str,
) -> Result<Job> {
    let mut lines = text.lines();
    ensure!(lines.next() == Some(HEADER), "not a job of gp-benchmark");
    let mut rows = Vec::new();
    let mut wall = None;
    for (i, l) in lines.enumerate() {
        ensure!(wall.is_none(), "line {}: after the wall-time line", i + 2);
        if let Some(w) = l.strip_prefix("# wall_seconds=") {
            wall = Some(w.parse::<f64>().context("the wall-time line")?);
            continue;
        }
        if let Some(f) = l.strip_prefix("# settings=") {
            ensure!(
                f == settings,
                "made with other settings (fingerprint {f}, these {settings})"
            );
            continue;
        }
        let f: Vec<&str> = l.split(',').collect();
        ensure!(f.len() == 10, "line {}: expected 10 fields", i + 2);
        let num = |k: usize| -> Result<f64> {
            f[k].parse()
                .with_context(|| format!("line {}: field {} is not a number", i + 2, k + 1))
        };
        let row = TrialRow {
            model: f[0].into(),
            init: num(1)? as usize,
            task: f[2].into(),
            test: match f[3] {
                "test" => true,
                "train" => false,
                s => bail!("line {}: split '{s}'", i + 2),
            },
            trial: num(4)? as usize,
            kind: f[5].into(),
            planned_with: f[6].into(),
            final_tip: num(7)?,
            success: num(8)? != 0.0,
            seconds: num(9)?,
        };
        ensure!(
            tasks.contains(&row.task),
            "line {}: task {} is not one of this benchmark's",
            i + 2,
            row.task
        );
        ensure!(
            protocol::TrialKind::ALL
                .iter()
                .any(|k| k.name() == row.kind),
            "line {}: unknown trial kind '{}'",
            i + 2,
            row.kind
        );
        ensure!(
            row.model == model.name() && row.init == init,
            "line {}: a row of {} on initialisation {}",
            i + 2,
            row.model,
            row.init
        );
        rows.push(row);
    }
    let wall = wall.context("the wall-time line is missing (the job did not finish)")?;
    for t in tasks {
        ensure!(rows.iter().any(|r| &r.task == t), "task {t} is missing");
    }
    Ok(Job { rows, wall })
}

/// One job's figures: train and test time (s), the single-shot successes, and per task split the number
/// of trials each task took and whether it was solved.
#[derive(Clone, Debug, PartialEq)]
pub struct JobFigures {
    /// Mean interaction time to solve a training task (s).
    pub train_s: f64,
    /// Mean interaction time to solve a test task (s).
    pub test_s: f64,
    /// Single-shot success rate.
    pub single_shot: f64,
    /// `(trials, solved)` of each training task.
    pub train_tasks: Vec<(usize, bool)>,
    /// `(trials, solved)` of each test task.
    pub test_tasks: Vec<(usize, bool)>,
}

/// The figures of one job's rows; `episode_s` is one trial's interaction time.
pub fn figures(rows: &[TrialRow], episode_s: f64) -> JobFigures {
    let mut per_task: BTreeMap<(bool, &str), (usize, bool)> = BTreeMap::new();
    let mut shots = (0usize, 0usize);
    // keep the tasks in their order of appearance
    let mut order: Vec<(bool, &str)> = Vec::new();
    for r in rows {
        let key = (r.test, r.task.as_str());
        if !per_task.contains_key(&key) {
            order.push(key);
        }
        let e = per_task.entry(key).or_insert((0, false));
        if r.kind != "attempt" {
            e.0 += 1;
            e.1 |= r.success;
        }
        let shot = protocol::TrialKind::ALL
            .iter()
            .any(|k| k.is_single_shot() && k.name() == r.kind);
        if r.test && shot {
            shots.0 += 1;
            shots.1 += usize::from(r.success);
        }
    }
    let split = |test: bool| -> Vec<(usize, bool)> {
        order
            .iter()
            .filter(|k| k.0 == test)
            .map(|k| per_task[k])
            .collect()
    };
    let (train_tasks, test_tasks) = (split(false), split(true));
    let time = |t: &[(usize, bool)]| {
        episode_s * t.iter().map(|&(n, _)| n as f64).sum::<f64>() / t.len().max(1) as f64
    };
    JobFigures {
        train_s: time(&train_tasks),
        test_s: time(&test_tasks),
        single_shot: shots.1 as f64 / shots.0.max(1) as f64,
        train_tasks,
        test_tasks,
    }
}

/// One model's row of the paper's Table 1 (cart-pole) or 2 (double pendulum) of "Meta Reinforcement
/// Learning with Latent Variable Gaussian Processes" (Sæmundsson, Hofmann, Deisenroth, UAI 2018): the
/// mean over its 20 initialisations ± the error it gives (its text does not say which; the standard
/// error, as ours, is the likely reading).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PaperRow {
    /// The model.
    pub model: GpModelKind,
    /// Training tasks' interaction time until solved (s): mean, standard error.
    pub train_s: (f64, f64),
    /// Test tasks' interaction time until solved (s).
    pub test_s: (f64, f64),
    /// Single-shot success rate.
    pub single_shot: (f64, f64),
    /// The trials by which 80 % and 90 % of the test tasks were solved (Fig. 6 or 7), where the text
    /// states them; empty otherwise.
    pub test_80_90: &'static str,
}

/// The paper's table for one plant, printed beside the measured rows of `table.md`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PaperTable {
    /// The table's number in the paper.
    pub number: u8,
    /// One row per model.
    pub rows: [PaperRow; 3],
    /// What the text says of the curve beyond the rows.
    pub note: &'static str,
}

/// The paper's table for the plant `plant` (as [`plant_of`] names it); None for another plant.
pub fn paper_table(plant: &str) -> Option<&'static PaperTable> {
    use GpModelKind::{MlGp, SgpI, SgpMl};
    const fn row(
        model: GpModelKind,
        train_s: (f64, f64),
        test_s: (f64, f64),
        single_shot: (f64, f64),
        test_80_90: &'static str,
    ) -> PaperRow {
        PaperRow {
            model,
            train_s,
            test_s,
            single_shot,
            test_80_90,
        }
    }
    const CARTPOLE: PaperTable = PaperTable {
        number: 1,
        rows: [
            row(MlGp, (15.1, 0.5), (8.1, 0.6), (0.35, 0.05), "3 / 6"),
            row(SgpMl, (23.7, 1.4), (20.8, 1.2), (0.38, 0.04), ""),
            row(SgpI, (16.1, 0.4), (17.5, 0.4), (0.08, 0.01), "7 / 8"),
        ],
        note: "Its text (Fig. 6): ML-GP solves 80 % of the test tasks after 3 trials and 90 % after 6, \
               SGP-I after 7 and 8; SGP-ML stagnates.",
    };
    const DOUBLE_PENDULUM: PaperTable = PaperTable {
        number: 2,
        rows: [
            row(MlGp, (16.6, 1.1), (10.2, 1.6), (0.43, 0.06), ""),
            row(SgpMl, (17.9, 1.3), (13.7, 2.2), (0.36, 0.06), ""),
            row(SgpI, (18.9, 0.7), (25.9, 1.5), (0.07, 0.01), ""),
        ],
        note: "Its text (Fig. 7): ML-GP reaches 90 % of the test tasks \"about four trials before the \
               SGP-ML, around trial nine\" (which of the two is at nine, it does not make clear).",
    };
    match plant {
        "cartpole-mlgp" => Some(&CARTPOLE),
        "double-pendulum" => Some(&DOUBLE_PENDULUM),
        _ => None,
    }
}

/// The first trial `k` (from 1) at which `share[k - 1]` reaches `level`, if any (a little below `level`
/// counts, so that 4 of 5 reach 0.8 whatever the rounding).
pub fn first_reaching(share: &[f64], level: f64) -> Option<usize> {
    share.iter().position(|&s| s >= level - 1e-9).map(|i| i + 1)
}

/// `m ± se` with `digits` decimals, or `m` alone where the standard error is NaN (one value).
fn plus_minus(m: f64, se: f64, digits: usize) -> String {
    if se.is_nan() {
        format!("{m:.digits$}")
    } else {
        format!("{m:.digits$} ± {se:.digits$}")
    }
}

/// Mean and standard error (sample std / √n; NaN for fewer than 2 values).
pub fn mean_se(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    if v.len() < 2 {
        return (m, f64::NAN);
    }
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, (var / n).sqrt())
}

/// The share of tasks solved within `k` trials for k = 1..=`max_trials`.
pub fn solved_within(tasks: &[(usize, bool)], max_trials: usize) -> Vec<f64> {
    (1..=max_trials)
        .map(|k| {
            tasks.iter().filter(|&&(n, s)| s && n <= k).count() as f64 / tasks.len().max(1) as f64
        })
        .collect()
}

/// A running job's checkpoint on disk (`jobs/<model>-init<NN>.checkpoint`): the protocol's state with
/// the settings it runs under, the wall time spent up to it and the length its log had, in postcard,
/// followed by the CRC-32 of those bytes.
#[derive(Debug, Serialize, Deserialize)]
struct SavedJob {
    /// [`SAVED_FORMAT`].
    format: u32,
    settings: String,
    wall: f64,
    log_bytes: u64,
    checkpoint: protocol::Checkpoint,
}

/// The layout of [`SavedJob`]; a file of another is started over, but for layout 1 (the same without
/// the checkpoint's model, from before updates could go on from one), which is read.
const SAVED_FORMAT: u32 = 2;

/// The CRC-32 (ISO-HDLC, the zip one) that ends a checkpoint file.
const SAVED_CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

impl SavedJob {
    /// The file's bytes.
    fn encode(&self) -> Result<Vec<u8>> {
        let mut bytes = postcard::to_stdvec(self).context("encoding the checkpoint")?;
        let crc = SAVED_CRC.checksum(&bytes);
        bytes.extend_from_slice(&crc.to_le_bytes());
        Ok(bytes)
    }

    /// The checkpoint of `job` under `settings` at `path`: `Ok(None)` when there is none, an error
    /// when it is damaged or of another job or settings (the job then starts over).
    fn read(path: &Path, job: &protocol::Job<'_>, settings: &str) -> Result<Option<Self>> {
        let bytes = match std::fs::read(path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
        };
        let (body, crc) = bytes
            .split_last_chunk::<4>()
            .context("damaged (shorter than its checksum)")?;
        ensure!(
            SAVED_CRC.checksum(body) == u32::from_le_bytes(*crc),
            "damaged (its checksum does not match)"
        );
        // the layout first: a file of another one need not decode as this one
        let (format, _): (u32, _) =
            postcard::take_from_bytes(body).context("does not decode (no layout)")?;
        ensure!(
            format == 1 || format == SAVED_FORMAT,
            "written by another version of pacoh (layout {format}, not {SAVED_FORMAT})"
        );
        // layout 1 is this one without the model an update goes on from, at the very end (its
        // updates all refitted): the same bytes with an empty one
        let body: std::borrow::Cow<'_, [u8]> = if format == 1 {
            [body, &[0]].concat().into()
        } else {
            body.into()
        };
        let (s, rest): (Self, _) = postcard::take_from_bytes(&body)
            .context("does not decode (from another version of pacoh?)")?;
        ensure!(
            rest.is_empty(),
            "does not decode: {} bytes too many",
            rest.len()
        );
        ensure!(
            s.settings == settings && s.checkpoint.belongs_to(job),
            "of other settings, model, initialisation or tasks"
        );
        Ok(Some(s))
    }
}

/// The CSV of the job of `model` on `init` in the benchmark folder `out` (its lock, checkpoint, log and
/// `.failed` files are beside it, with those extensions).
fn job_path(out: &Path, model: GpModelKind, init: usize) -> PathBuf {
    out.join("jobs")
        .join(format!("{}-init{init:02}.csv", model.name()))
}

/// The job of `model` on `init` in `out`, if it is done (its file reads back as a whole job of these
/// tasks and settings).
fn done(
    out: &Path,
    (model, init): (GpModelKind, usize),
    tasks: &[String],
    settings: &str,
) -> Result<Job> {
    let path = job_path(out, model, init);
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    read_job(&text, model, init, tasks, settings)
}

/// A job's claim: an exclusive `flock` on `jobs/<model>-init<NN>.lock`, held while the file is open and
/// released by the kernel when the process ends, however it ends (a kill, a cluster's time limit).
enum Lock {
    /// Held while the file is open.
    Held { _file: std::fs::File },
    /// The file system has no locks: the job runs unguarded.
    Unsupported,
}

impl Lock {
    /// Claims the job at `csv` for this process; `Ok(None)` when another process holds it (for
    /// longer than the instant `pacoh gp-benchmark --slurm` holds a lock to see whether it is free).
    fn take(csv: &Path, bar: &Progress) -> Result<Option<Self>> {
        let path = csv.with_extension("lock");
        let mut tries = 0;
        let taken = loop {
            match try_lock(&path).with_context(|| format!("opening {}", path.display()))? {
                Locked::Busy if tries < 10 => {
                    tries += 1;
                    std::thread::sleep(std::time::Duration::from_millis(100));
                }
                other => break other,
            }
        };
        Ok(match taken {
            Locked::Held(f) => Some(Self::Held { _file: f }),
            Locked::Busy => None,
            Locked::Unsupported(_, e) => {
                bar.println(&format!(
                    "warning: cannot lock {} ({e}); going on without the lock",
                    path.display()
                ));
                Some(Self::Unsupported)
            }
        })
    }

    /// Releases the claim of the done job at `csv` and removes its lock file: whoever takes the lock
    /// afterwards (through this file or a new one) finds the job done.
    fn release_done(self, csv: &Path) {
        std::fs::remove_file(csv.with_extension("lock")).ok();
        drop(self);
    }
}

/// The jobs of one `pacoh gp-benchmark` run: where they go and what they share.
struct Jobs<'a> {
    out: &'a Path,
    plant: &'a str,
    train: &'a [String],
    test: &'a [String],
    /// The training then the test tasks.
    tasks: &'a [String],
    /// [`BenchmarkConfig::fingerprint`].
    settings: &'a str,
    protocol: ProtocolConfig,
    max_trials: usize,
    /// The base seed (initialisation `i` runs from `seed + i`).
    seed: u64,
}

/// How one job ended.
enum JobEnd {
    /// Its trials are written; the wall time (s) over all its runs.
    Done(f64),
    /// Not run here: why.
    Skipped(&'static str),
    /// It failed after that many seconds (its `.failed` file says why; it runs again next time).
    Failed(f64, anyhow::Error),
}

impl Jobs<'_> {
    /// Runs the job of `model` on `init` (from its checkpoint if it has one), unless another process
    /// holds it or has done it.
    fn run(&self, model: GpModelKind, init: usize, bar: &Progress) -> Result<JobEnd> {
        let csv = job_path(self.out, model, init);
        // another process (another --init, or a cluster's array task) may have done it meanwhile, or
        // be running it
        let Some(lock) = Lock::take(&csv, bar)? else {
            return Ok(JobEnd::Skipped("being run elsewhere"));
        };
        if done(self.out, (model, init), self.tasks, self.settings).is_ok() {
            lock.release_done(&csv);
            return Ok(JobEnd::Skipped("done meanwhile"));
        }
        let job = protocol::Job {
            plant: self.plant,
            train: self.train,
            test: self.test,
            kind: model,
            seed: self.seed + init as u64,
        };
        let ckpt = csv.with_extension("checkpoint");
        let from = SavedJob::read(&ckpt, &job, self.settings).unwrap_or_else(|e| {
            bar.println(&format!("{}: {e:#}; starting over", ckpt.display()));
            None
        });
        // the log as it was at the checkpoint: the lines of the trials after it are written again
        let log_path = csv.with_extension("log");
        let mut log = std::fs::OpenOptions::new()
            .create(true)
            .write(true)
            .truncate(false)
            .open(&log_path)
            .with_context(|| format!("opening {}", log_path.display()))?;
        log.set_len(from.as_ref().map_or(0, |s| s.log_bytes))
            .and_then(|()| log.seek(std::io::SeekFrom::End(0)).map(drop))
            .with_context(|| format!("rewinding {}", log_path.display()))?;
        let before = from.as_ref().map_or(0.0, |s| s.wall);
        bar.start(
            format!("trials of {} initialisation {init}", model.name()),
            self.tasks.len() * self.max_trials,
        );
        if let Some(s) = &from {
            let n = s.checkpoint.trials();
            bar.episode.inc(n as u64);
            let _ = writeln!(
                log,
                "[{before:7.1} s] resumed from {} after {n} trials and attempts",
                ckpt.display()
            );
        }
        let logged = std::cell::Cell::new(log.stream_position().unwrap_or(0));
        let t0 = Instant::now();
        let mut warned = false;
        let out = protocol::resume(
            &job,
            &self.protocol,
            from.map(|s| s.checkpoint),
            |c| {
                let s = SavedJob {
                    format: SAVED_FORMAT,
                    settings: self.settings.to_string(),
                    wall: before + t0.elapsed().as_secs_f64(),
                    log_bytes: logged.get(),
                    checkpoint: c,
                };
                // a checkpoint that cannot be written costs a restart, not the job
                let written = s.encode().and_then(|b| {
                    write_atomically(&ckpt, &b)
                        .with_context(|| format!("writing {}", ckpt.display()))
                });
                if let Err(e) = written
                    && !std::mem::replace(&mut warned, true)
                {
                    bar.println(&format!(
                        "warning: {e:#}; the job goes on without checkpoints"
                    ));
                }
                Ok(())
            },
            |line| {
                let at = before + t0.elapsed().as_secs_f64();
                let line = format!("[{at:7.1} s] {line}\n");
                if log.write_all(line.as_bytes()).is_ok() {
                    logged.set(logged.get() + line.len() as u64);
                }
                bar.tick();
            },
        );
        let wall = before + t0.elapsed().as_secs_f64();
        let failure = csv.with_extension("failed");
        Ok(match out {
            Ok(out) => {
                let text = job_csv(model, init, &out, self.settings, wall);
                write_atomically(&csv, text.as_bytes())?;
                std::fs::remove_file(&failure).ok();
                std::fs::remove_file(&ckpt).ok();
                lock.release_done(&csv);
                JobEnd::Done(wall)
            }
            Err(e) => {
                // the other jobs go on; this one is run again next time (from its checkpoint)
                write_atomically(&failure, format!("{e:#}\n").as_bytes())?;
                JobEnd::Failed(wall, e)
            }
        })
    }
}

/// Runs `pacoh gp-benchmark`.
pub fn run(a: &GpBenchmarkArgs) -> Result<()> {
    let given = a.slurm_options.given();
    ensure!(
        a.slurm || given.is_empty(),
        "{} go with --slurm",
        given.join(", ")
    );
    a.slurm_options.check()?;
    ensure!(a.jobs >= 1, "-j must be at least 1");
    let cfg = BenchmarkConfig::resolve(a)?;
    let b = &cfg.benchmark;
    if let Some(i) = a.init {
        ensure!(
            (1..=b.inits).contains(&i),
            "--init {i}: initialisations are 1..={}",
            b.inits
        );
    }
    if !a.report {
        std::fs::create_dir_all(a.out.join("jobs"))
            .with_context(|| format!("creating {}", a.out.display()))?;
    }
    let cfg_path = a.out.join("config.toml");
    // what the folder's config.toml keeps: this run's settings, and every model and initialisation
    // any run into it named (so that one model's or initialisation's run narrows nothing)
    let mut kept = cfg.clone();
    if let Ok(text) = std::fs::read_to_string(&cfg_path) {
        let old = BenchmarkConfig::from_toml(&text)
            .with_context(|| format!("{} (an earlier run's)", cfg_path.display()))?;
        ensure!(
            old.identity() == cfg.identity(),
            "{} holds a run of other settings (see its config.toml); use another --out, or pass \
             --config {} to go on with it",
            a.out.display(),
            cfg_path.display()
        );
        let k = &mut kept.benchmark;
        let mut models = old.benchmark.models.clone();
        models.extend(
            k.models
                .iter()
                .filter(|m| !old.benchmark.models.contains(m)),
        );
        k.models = models;
        k.inits = k.inits.max(old.benchmark.inits);
    }
    if a.slurm && a.slurm_options.submit {
        crate::slurm::refuse_if_queued(&a.out.join("slurm"))?;
    }
    let kept = toml::to_string(&kept).context("the configuration")?;
    // rewritten only when it changes (array tasks running at once leave it alone)
    if !a.report && std::fs::read_to_string(&cfg_path).ok().as_deref() != Some(kept.as_str()) {
        write_atomically(&cfg_path, kept.as_bytes())?;
    }
    let settings = cfg.fingerprint()?;
    let (plant, train, test) = cfg.tasks()?;
    let tasks: Vec<String> = train.iter().chain(&test).cloned().collect();
    let inits: Vec<usize> = match a.init {
        Some(i) => vec![i],
        None => (1..=b.inits).collect(),
    };
    let mut todo = Vec::new();
    for &init in &inits {
        for &model in &b.models {
            let path = job_path(&a.out, model, init);
            match done(&a.out, (model, init), &tasks, &settings) {
                // a job killed between its CSV and its checkpoint's removal
                Ok(_) => std::fs::remove_file(path.with_extension("checkpoint")).unwrap_or(()),
                Err(e) => {
                    if path.exists() {
                        eprintln!("{}: {e:#}; running it again", path.display());
                    }
                    todo.push((model, init));
                }
            }
        }
    }
    if a.slurm {
        let states: Vec<(GpModelKind, usize, super::slurm::JobState)> = inits
            .iter()
            .flat_map(|&init| b.models.iter().map(move |&m| (m, init)))
            .map(|(m, init)| {
                let s = if todo.contains(&(m, init)) {
                    super::slurm::undone_state(&job_path(&a.out, m, init))
                } else {
                    super::slurm::JobState::Done
                };
                (m, init, s)
            })
            .collect();
        return super::slurm::submit(&a.out, &states, &a.slurm_options);
    }
    let mut failed = Vec::new();
    if !a.report && a.jobs > 1 && todo.len() > 1 {
        failed = in_processes(&a.out, &todo, a.jobs)?;
    } else if !a.report && !todo.is_empty() {
        let jobs = Jobs {
            out: &a.out,
            plant,
            train: &train,
            test: &test,
            tasks: &tasks,
            settings: &settings,
            protocol: cfg.protocol(),
            max_trials: b.max_trials,
            seed: b.seed,
        };
        let bar = Progress::counting(todo.len() as u64, "jobs");
        for &(model, init) in &todo {
            let name = format!("{} initialisation {init}", model.name());
            match jobs.run(model, init, &bar)? {
                JobEnd::Done(wall) => bar.println(&format!("{name}: done in {wall:.0} s")),
                JobEnd::Skipped(why) => bar.println(&format!("{name}: {why}, skipped")),
                JobEnd::Failed(wall, e) => {
                    bar.println(&format!("{name}: failed after {wall:.0} s: {e:#}"));
                    failed.push(name);
                }
            }
            bar.run.inc(1);
        }
        bar.finish();
    }
    // the failures first: with every job failed there is nothing to report
    let reported = report(&a.out, &cfg, plant, &tasks, &settings);
    if !failed.is_empty() {
        bail!(
            "{} job(s) failed (see their .failed files in {}): {}",
            failed.len(),
            a.out.join("jobs").display(),
            failed.join("; ")
        );
    }
    reported
}

/// Runs the jobs `todo` of the benchmark in `out` (its `config.toml` written) as `workers` processes at
/// a time, each `pacoh gp-benchmark --models M --init I` on that file, and returns the jobs that failed.
fn in_processes(out: &Path, todo: &[(GpModelKind, usize)], workers: usize) -> Result<Vec<String>> {
    use std::sync::Mutex;
    let exe = std::env::current_exe().context("cannot find the pacoh binary")?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads =
        std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| (cores / workers).max(1).to_string());
    let logs = out.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    let bar = Progress::counting(todo.len() as u64, "jobs");
    bar.println(&format!(
        "{}: {} jobs, {workers} at a time ({threads} threads each)",
        out.display(),
        todo.len()
    ));
    let queue = Mutex::new(
        todo.iter()
            .copied()
            .collect::<std::collections::VecDeque<_>>(),
    );
    let running = Mutex::new(Vec::<String>::new());
    let failed = Mutex::new(Vec::new());
    let show = |r: &[String]| {
        bar.episode
            .set_message(format!("running: {}", r.join(", ")))
    };
    std::thread::scope(|scope| {
        for _ in 0..workers.min(todo.len()) {
            scope.spawn(|| {
                loop {
                    let next = queue.lock().unwrap_or_else(|p| p.into_inner()).pop_front();
                    let Some((model, init)) = next else { break };
                    let name = format!("{} initialisation {init}", model.name());
                    {
                        let mut r = running.lock().unwrap_or_else(|p| p.into_inner());
                        r.push(name.clone());
                        show(&r);
                    }
                    let log = logs.join(format!("{}-init{init:02}.log", model.name()));
                    let t0 = Instant::now();
                    let ok = std::fs::File::create(&log)
                        .and_then(|f| {
                            let err = f.try_clone()?;
                            std::process::Command::new(&exe)
                                .arg("gp-benchmark")
                                .arg("--config")
                                .arg(out.join("config.toml"))
                                .arg("--out")
                                .arg(out)
                                .args(["--models", model.name(), "--init", &init.to_string()])
                                .env("RAYON_NUM_THREADS", &threads)
                                .stdout(f)
                                .stderr(err)
                                .status()
                        })
                        .is_ok_and(|s| s.success());
                    let secs = t0.elapsed().as_secs_f64();
                    if ok {
                        bar.println(&format!("{name}: done in {secs:.0} s"));
                    } else {
                        bar.println(&format!(
                            "{name}: failed after {secs:.0} s (see {})",
                            log.display()
                        ));
                        failed
                            .lock()
                            .unwrap_or_else(|p| p.into_inner())
                            .push(name.clone());
                    }
                    let mut r = running.lock().unwrap_or_else(|p| p.into_inner());
                    r.retain(|n| *n != name);
                    show(&r);
                    bar.run.inc(1);
                }
            });
        }
    });
    bar.finish();
    Ok(failed.into_inner().unwrap_or_else(|p| p.into_inner()))
}

/// The `(model, initialisation)` of every job file in `out/jobs/`, in model then initialisation order.
fn jobs_found(out: &Path) -> Vec<(GpModelKind, usize)> {
    let mut found: Vec<(GpModelKind, usize)> = std::fs::read_dir(out.join("jobs"))
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let (model, init) = name.strip_suffix(".csv")?.rsplit_once("-init")?;
            let model = <GpModelKind as clap::ValueEnum>::from_str(model, false).ok()?;
            Some((model, init.parse().ok()?))
        })
        .collect();
    found.sort();
    found
}

/// Writes the table and the curves from every done job in `out/jobs/` (whatever models and
/// initialisations this run named), and prints the table.
fn report(
    out: &Path,
    cfg: &BenchmarkConfig,
    plant: &str,
    tasks: &[String],
    settings: &str,
) -> Result<()> {
    let b = &cfg.benchmark;
    let probe = GpPlant::new(plant, &tasks[0])?;
    let episode_s = probe.plant.max_steps() as f64 * probe.plant.dt();
    let mut table = String::from(
        "model,inits,train_s,train_s_se,test_s,test_s_se,single_shot,single_shot_se,\
         train_solved,test_solved,wall_s_per_init\n",
    );
    let subset = if b.train_tasks.is_some() || b.test_tasks.is_some() {
        let (_, train, test) = cfg.tasks()?;
        format!(
            "; on training tasks {} and test tasks {} alone",
            train.join(", "),
            test.join(", ")
        )
    } else {
        String::new()
    };
    let mut md = format!(
        "{} ({} s episodes; mean ± standard error over initialisations{subset})\n\n\
         | model | inits | train (s) | test (s) | single shot | test 80 % / 90 % by trial | train solved | test solved | wall per init (s) |\n\
         |---|---|---|---|---|---|---|---|---|\n",
        b.env, episode_s
    );
    let mut curve = String::from("model,split,trial,solved_share,se,inits\n");
    let mut plots: Vec<pacoh_learn::report::Curve> = Vec::new();
    let found = jobs_found(out);
    let mut models: Vec<GpModelKind> = found.iter().map(|j| j.0).collect();
    models.dedup();
    for model in models {
        let jobs: Vec<Job> = found
            .iter()
            .filter(|j| j.0 == model)
            .filter_map(|&j| done(out, j, tasks, settings).ok())
            .collect();
        if jobs.is_empty() {
            continue;
        }
        let figs: Vec<JobFigures> = jobs.iter().map(|j| figures(&j.rows, episode_s)).collect();
        let col = |f: &dyn Fn(&JobFigures) -> f64| mean_se(&figs.iter().map(f).collect::<Vec<_>>());
        let (tr, tr_se) = col(&|f| f.train_s);
        let (te, te_se) = col(&|f| f.test_s);
        let (ss, ss_se) = col(&|f| f.single_shot);
        let share = |pick: &dyn Fn(&JobFigures) -> &[(usize, bool)]| {
            let (s, n) = figs
                .iter()
                .flat_map(pick)
                .fold((0, 0), |(s, n), t| (s + usize::from(t.1), n + 1));
            format!("{s}/{n}")
        };
        let (tr_ok, te_ok) = (share(&|f| &f.train_tasks), share(&|f| &f.test_tasks));
        let wall = jobs.iter().map(|j| j.wall).sum::<f64>() / jobs.len() as f64;
        let _ = writeln!(
            table,
            "{},{},{tr:.2},{tr_se:.2},{te:.2},{te_se:.2},{ss:.3},{ss_se:.3},{tr_ok},{te_ok},{wall:.0}",
            model.name(),
            jobs.len()
        );
        let mut test_share = Vec::new();
        for (split, pick) in [
            (
                "test",
                (|f: &JobFigures| f.test_tasks.clone()) as fn(&JobFigures) -> _,
            ),
            ("train", |f: &JobFigures| f.train_tasks.clone()),
        ] {
            let per_init: Vec<Vec<f64>> = figs
                .iter()
                .map(|f| solved_within(&pick(f), b.max_trials))
                .collect();
            let mut points = Vec::new();
            for k in 0..b.max_trials {
                let (m, se) = mean_se(&per_init.iter().map(|v| v[k]).collect::<Vec<_>>());
                let _ = writeln!(
                    curve,
                    "{},{split},{},{m:.4},{},{}",
                    model.name(),
                    k + 1,
                    if se.is_nan() {
                        String::new()
                    } else {
                        format!("{se:.4}")
                    },
                    jobs.len()
                );
                if split == "test" {
                    points.push((k + 1, m, if se.is_nan() { 0.0 } else { se }));
                    test_share.push(m);
                }
            }
            if split == "test" {
                plots.push((model.name().to_string(), points));
            }
        }
        let by = |level| first_reaching(&test_share, level).map_or("–".into(), |k| k.to_string());
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} / {} | {tr_ok} | {te_ok} | {wall:.0} |",
            model.name(),
            jobs.len(),
            plus_minus(tr, tr_se, 1),
            plus_minus(te, te_se, 1),
            plus_minus(ss, ss_se, 2),
            by(0.8),
            by(0.9)
        );
    }
    if plots.is_empty() {
        bail!("no job of this benchmark is done yet in {}", out.display());
    }
    // the paper's figures are over the whole grids
    if let Some(paper) = paper_table(plant).filter(|_| subset.is_empty()) {
        let _ = writeln!(
            md,
            "\nThe paper (Sæmundsson, Hofmann, Deisenroth, UAI 2018, Table {}; the mean over 20 \
             initialisations ± an error it does not name):\n\n\
             | model | train (s) | test (s) | single shot | test 80 % / 90 % by trial |\n\
             |---|---|---|---|---|",
            paper.number
        );
        for r in &paper.rows {
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {} |",
                r.model.name(),
                plus_minus(r.train_s.0, r.train_s.1, 1),
                plus_minus(r.test_s.0, r.test_s.1, 1),
                plus_minus(r.single_shot.0, r.single_shot.1, 2),
                r.test_80_90
            );
        }
        let _ = writeln!(md, "\n{}", paper.note);
    }
    write_atomically(&out.join("table.csv"), table.as_bytes())?;
    write_atomically(&out.join("table.md"), md.as_bytes())?;
    write_atomically(&out.join("curve.csv"), curve.as_bytes())?;
    pacoh_learn::report::lines_svg(
        &out.join("success.svg"),
        &plots,
        &format!(
            "{}: test tasks solved within k trials (mean ± s.e. over initialisations)",
            b.env
        ),
        ("trial", "share of test tasks solved"),
    )?;
    print!("{md}");
    std::io::stdout().flush()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mlgp::protocol::{TrialKind, TrialOutcome};

    fn trial(kind: TrialKind, success: bool, with: Option<&str>) -> TrialOutcome {
        TrialOutcome {
            kind,
            planned_with: with.map(str::to_string),
            final_tip: if success { 0.05 } else { 0.5 },
            success,
            seconds: 1.5,
        }
    }

    fn outcomes() -> Vec<TaskOutcome> {
        use TrialKind::*;
        vec![
            // a training task solved at its third trial
            TaskOutcome {
                task: "a".into(),
                test: false,
                solved_at: Some(3),
                single_shot: false,
                trials: vec![
                    trial(Random, false, None),
                    trial(Mpc, false, None),
                    trial(Mpc, true, None),
                ],
            },
            // a training task never solved in 4 trials
            TaskOutcome {
                task: "b".into(),
                test: false,
                solved_at: None,
                single_shot: false,
                trials: vec![
                    trial(Random, false, None),
                    trial(Mpc, false, None),
                    trial(Mpc, false, None),
                    trial(Mpc, false, None),
                ],
            },
            // a test task: single shot fails on a's model, the attempt on b's succeeds, solved at 2
            TaskOutcome {
                task: "c".into(),
                test: true,
                solved_at: Some(2),
                single_shot: false,
                trials: vec![
                    trial(SingleShot, false, Some("a")),
                    trial(Attempt, true, Some("b")),
                    trial(Mpc, true, None),
                ],
            },
            // a test task solved by its single shot
            TaskOutcome {
                task: "d".into(),
                test: true,
                solved_at: Some(1),
                single_shot: true,
                trials: vec![trial(SingleShot, true, Some("b"))],
            },
        ]
    }

    /// A checkpoint file of an unknown layout is refused as such, whatever follows its layout number; one
    /// of layout 1 (no model at the end) reads as the same checkpoint.
    #[test]
    fn a_checkpoint_of_another_layout_is_named_so_and_layout_1_is_read() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("old.checkpoint");
        let write = |body: &[u8]| {
            let mut bytes = body.to_vec();
            bytes.extend_from_slice(&SAVED_CRC.checksum(&bytes).to_le_bytes());
            std::fs::write(&path, &bytes).unwrap();
        };
        write(&postcard::to_stdvec(&(7u32, "settings", 2.5f64)).unwrap());
        let train = ["m0.5-l0.4".to_string()];
        let job = protocol::Job {
            plant: "double-pendulum",
            train: &train,
            test: &[],
            kind: GpModelKind::MlGp,
            seed: 1,
        };
        let e = SavedJob::read(&path, &job, "settings").unwrap_err();
        assert!(format!("{e:#}").contains("layout 7, not 2"), "{e:#}");
        // the job's first checkpoint (before any fit: the random trials only)
        let mut first = None;
        let cfg = BenchmarkConfig::default().protocol();
        let stop = protocol::resume(
            &job,
            &cfg,
            None,
            |c| {
                first = Some(c);
                bail!("stop")
            },
            |_| {},
        );
        assert!(stop.is_err());
        let saved = SavedJob {
            format: SAVED_FORMAT,
            settings: "settings".into(),
            wall: 2.5,
            log_bytes: 40,
            checkpoint: first.unwrap(),
        };
        let mut v2 = postcard::to_stdvec(&saved).unwrap();
        write(&v2);
        let back = SavedJob::read(&path, &job, "settings").unwrap().unwrap();
        assert_eq!(back.checkpoint, saved.checkpoint);
        // layout 1: the layout number 1, and no empty model at the end
        assert_eq!((v2[0], v2.pop()), (2, Some(0)));
        v2[0] = 1;
        write(&v2);
        let back = SavedJob::read(&path, &job, "settings").unwrap().unwrap();
        assert_eq!((back.checkpoint, back.log_bytes), (saved.checkpoint, 40));
        assert!(
            SavedJob::read(&dir.path().join("none"), &job, "settings")
                .unwrap()
                .is_none()
        );
    }

    /// A job's CSV reads back to the same trials, and the figures are the hand-counted ones.
    #[test]
    fn a_job_round_trips_and_its_figures_are_counted_as_the_paper_counts() {
        let tasks: Vec<String> = ["a", "b", "c", "d"].map(String::from).to_vec();
        let csv = job_csv(GpModelKind::SgpI, 3, &outcomes(), "f00d", 12.5);
        let job = read_job(&csv, GpModelKind::SgpI, 3, &tasks, "f00d").unwrap();
        assert_eq!(job.wall, 12.5);
        assert_eq!(job.rows.len(), 3 + 4 + 3 + 1);
        let c: Vec<(usize, &str, &str)> = job
            .rows
            .iter()
            .filter(|r| r.task == "c")
            .map(|r| (r.trial, r.kind.as_str(), r.planned_with.as_str()))
            .collect();
        assert_eq!(
            c,
            [(1, "single-shot", "a"), (1, "attempt", "b"), (2, "mpc", "")]
        );
        let f = figures(&job.rows, 3.0);
        // train: (3 + 4) / 2 trials × 3 s; test: (2 + 1) / 2 × 3 s
        assert_eq!(f.train_s, 10.5);
        assert_eq!(f.test_s, 4.5);
        // single shots: c on a (fail), c on b (success), d on b (success)
        assert!((f.single_shot - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(f.train_tasks, [(3, true), (4, false)]);
        assert_eq!(f.test_tasks, [(2, true), (1, true)]);
        assert_eq!(solved_within(&f.test_tasks, 3), [0.5, 1.0, 1.0]);
        assert_eq!(solved_within(&f.train_tasks, 4), [0.0, 0.0, 0.5, 0.5]);
    }

    /// SGP-I from scratch: a test task's random first trial counts as a trial, not as a single shot;
    /// the attempts after it are the single shots. The key is written only when on, changes the
    /// fingerprint, and is refused without `sgp_i_all_pairs`.
    #[test]
    fn a_random_first_test_trial_is_a_trial_and_not_a_single_shot() {
        use TrialKind::*;
        let tasks: Vec<String> = ["a", "b", "c", "d"].map(String::from).to_vec();
        let mut out = outcomes();
        // c: random (fails), attempts on a (fails) and b (succeeds), solved by MPC at trial 2
        out[2].trials = vec![
            trial(Random, false, None),
            trial(Attempt, false, Some("a")),
            trial(Attempt, true, Some("b")),
            trial(Mpc, true, None),
        ];
        // d: random (fails), attempts on a and b (both succeed), solved by MPC at trial 2
        out[3] = TaskOutcome {
            solved_at: Some(2),
            single_shot: false,
            trials: vec![
                trial(Random, false, None),
                trial(Attempt, true, Some("a")),
                trial(Attempt, true, Some("b")),
                trial(Mpc, true, None),
            ],
            ..out[3].clone()
        };
        assert_eq!(out[2].single_shots(), [false, true]);
        let csv = job_csv(GpModelKind::SgpI, 1, &out, "f00d", 1.0);
        let job = read_job(&csv, GpModelKind::SgpI, 1, &tasks, "f00d").unwrap();
        let f = figures(&job.rows, 3.0);
        assert!(
            (f.single_shot - 3.0 / 4.0).abs() < 1e-12,
            "{}",
            f.single_shot
        );
        assert_eq!(f.test_tasks, [(2, true), (2, true)]);
        assert_eq!(f.test_s, 6.0);

        let plain = BenchmarkConfig::default();
        assert!(
            !toml::to_string(&plain)
                .unwrap()
                .contains("sgp_i_from_scratch")
        );
        let mut scratch = plain.clone();
        scratch.benchmark.sgp_i_from_scratch = true;
        assert_ne!(scratch.fingerprint().unwrap(), plain.fingerprint().unwrap());
        let text = toml::to_string(&scratch).unwrap();
        assert_eq!(BenchmarkConfig::from_toml(&text).unwrap(), scratch);
        assert!(scratch.protocol().sgp_i_from_scratch);
        scratch.check().unwrap();
        scratch.benchmark.sgp_i_all_pairs = false;
        let e = scratch.check().unwrap_err().to_string();
        assert!(
            e.contains("sgp_i_from_scratch needs sgp_i_all_pairs"),
            "{e}"
        );
    }

    /// `train_tasks` and `test_tasks` pick tasks of their own grids, in the grid's order; without them
    /// the whole grids run under the fingerprint of before the keys; a task of no grid, of the other
    /// grid, a repeat or an empty list is refused by name.
    #[test]
    fn a_subset_of_the_grid_runs_in_the_grids_order() {
        let plain = BenchmarkConfig {
            benchmark: BenchmarkSection {
                env: "double-pendulum".into(),
                ..BenchmarkSection::default()
            },
            ..BenchmarkConfig::default()
        };
        let (_, train, test) = plain.tasks().unwrap();
        assert_eq!((train.len(), test.len()), (6, 4));
        assert!(!toml::to_string(&plain).unwrap().contains("_tasks"));
        let mut some = plain.clone();
        some.benchmark.train_tasks = Some(vec![train[3].clone(), train[0].clone()]);
        some.benchmark.test_tasks = Some(vec![test[1].clone()]);
        some.check().unwrap();
        let (plant, t, u) = some.tasks().unwrap();
        assert_eq!(plant, "double-pendulum");
        assert_eq!(t, [train[0].clone(), train[3].clone()]);
        assert_eq!(u, [test[1].clone()]);
        assert_ne!(some.fingerprint().unwrap(), plain.fingerprint().unwrap());
        let back = BenchmarkConfig::from_toml(&toml::to_string(&some).unwrap()).unwrap();
        assert_eq!(back, some);
        // one set, one spelling: the grid's order, the whole grid as no key
        let mut canonical = some.clone();
        canonical.canonicalise_tasks().unwrap();
        assert_eq!(
            canonical.benchmark.train_tasks,
            Some(vec![train[0].clone(), train[3].clone()])
        );
        assert_eq!(canonical.benchmark.test_tasks, some.benchmark.test_tasks);
        let mut whole = canonical.clone();
        whole.benchmark.train_tasks = Some(train.iter().rev().cloned().collect());
        whole.canonicalise_tasks().unwrap();
        assert_eq!(whole.benchmark.train_tasks, None);
        whole.benchmark.test_tasks = None;
        assert_eq!(whole.fingerprint().unwrap(), plain.fingerprint().unwrap());
        let refused = |train_tasks: Option<Vec<String>>, test_tasks: Option<Vec<String>>| {
            let mut c = plain.clone();
            c.benchmark.train_tasks = train_tasks;
            c.benchmark.test_tasks = test_tasks;
            c.check().unwrap_err().to_string()
        };
        let e = refused(Some(vec!["m9-l9".into()]), None);
        assert!(
            e.contains("train_tasks: 'm9-l9' is not in double-pendulum's grid"),
            "{e}"
        );
        let e = refused(None, Some(vec![train[0].clone()]));
        assert!(e.contains("test_tasks") && e.contains("is not in"), "{e}");
        let e = refused(Some(vec![train[1].clone(), train[1].clone()]), None);
        assert!(e.contains("given twice"), "{e}");
        let e = refused(None, Some(vec![]));
        assert!(e.contains("test_tasks: empty"), "{e}");
    }

    /// A truncated job, another model's, initialisation's or settings', one missing a task or holding
    /// another, or one with an unknown trial kind is refused.
    #[test]
    fn an_unfinished_or_foreign_job_is_refused() {
        let tasks: Vec<String> = ["a", "b", "c", "d"].map(String::from).to_vec();
        let csv = job_csv(GpModelKind::MlGp, 1, &outcomes(), "f00d", 1.0);
        let read = |text: &str, model, init, tasks: &[String], settings| {
            read_job(text, model, init, tasks, settings).is_ok()
        };
        assert!(read(&csv, GpModelKind::MlGp, 1, &tasks, "f00d"));
        let cut = &csv[..csv.rfind("# wall").unwrap()];
        assert!(!read(cut, GpModelKind::MlGp, 1, &tasks, "f00d"));
        let half = &csv[..csv.len() / 2];
        assert!(!read(half, GpModelKind::MlGp, 1, &tasks, "f00d"));
        assert!(!read(&csv, GpModelKind::SgpMl, 1, &tasks, "f00d"));
        assert!(!read(&csv, GpModelKind::MlGp, 2, &tasks, "f00d"));
        assert!(!read(&csv, GpModelKind::MlGp, 1, &tasks, "beef"));
        let more: Vec<String> = ["a", "b", "c", "d", "e"].map(String::from).to_vec();
        assert!(!read(&csv, GpModelKind::MlGp, 1, &more, "f00d"));
        let fewer: Vec<String> = ["a", "b", "c"].map(String::from).to_vec();
        assert!(!read(&csv, GpModelKind::MlGp, 1, &fewer, "f00d"));
        let odd = csv.replacen(",mpc,", ",nap,", 1);
        assert!(!read(&odd, GpModelKind::MlGp, 1, &tasks, "f00d"));
        // a job from before the fingerprint line is taken as it is
        let legacy = csv.replace("# settings=f00d\n", "");
        assert!(read(&legacy, GpModelKind::MlGp, 1, &tasks, "beef"));
    }

    /// A partial `[mpc.icem]` keeps the paper controller's other values; unknown keys are refused.
    #[test]
    fn a_partial_section_keeps_the_other_defaults() {
        let c =
            BenchmarkConfig::from_toml("[mpc.icem]\nhorizon = 3\n[gp]\ninducing = 7\n").unwrap();
        assert_eq!(c.mpc.icem.horizon, 3);
        assert_eq!(c.mpc.icem.population, MpcConfig::mlgp().icem.population);
        assert_eq!(c.mpc.polish_steps, MpcConfig::mlgp().polish_steps);
        assert_eq!(c.gp.inducing, 7);
        assert_eq!(c.gp.steps, GpConfig::default().steps);
        assert_eq!(c.benchmark, BenchmarkSection::default());
        assert!(BenchmarkConfig::from_toml("[gp]\ninduce = 7\n").is_err());
    }

    /// The results committed under `results/mlgp/` were made before `model_update` and `batching`
    /// existed: their configurations still mean the same settings (a fresh model at every update, steps
    /// of one random batch) and give the fingerprint their jobs were written with, and a configuration
    /// that names the other values gives another one.
    #[test]
    fn configurations_written_before_the_update_keys_keep_their_fingerprint() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../results/mlgp");
        for run in ["cartpole-m50", "double-pendulum-m50"] {
            let dir = root.join(run);
            let text = std::fs::read_to_string(dir.join("config.toml")).unwrap();
            assert!(!text.contains("model_update") && !text.contains("batching"));
            let c = BenchmarkConfig::from_toml(&text).unwrap();
            assert_eq!(c.benchmark.model_update, ModelUpdate::Refit);
            assert_eq!(c.gp.batching, Batching::Draws);
            let print = c.fingerprint().unwrap();
            // every job written with a fingerprint (the earliest have none) has this one
            let mut with = 0;
            for f in std::fs::read_dir(dir.join("jobs")).unwrap() {
                let path = f.unwrap().path();
                let text = std::fs::read_to_string(&path).unwrap();
                if let Some(l) = text.lines().find(|l| l.starts_with("# settings=")) {
                    assert_eq!(l, format!("# settings={print}"), "{}", path.display());
                    with += 1;
                }
            }
            assert!(with >= 4, "{run}: {with} jobs with a fingerprint");
            let mut other = c.clone();
            other.benchmark.model_update = ModelUpdate::Continue;
            assert_ne!(other.fingerprint().unwrap(), print);
            other.benchmark.model_update = ModelUpdate::Refit;
            other.gp.batching = Batching::Epochs;
            assert_ne!(other.fingerprint().unwrap(), print);
            // and the other values survive the resolved file
            let back = BenchmarkConfig::from_toml(&toml::to_string(&other).unwrap()).unwrap();
            assert_eq!(back, other);
        }
    }

    /// `--batching` and `--model-update` set their keys over the file's; an unknown value is refused.
    #[test]
    fn the_update_flags_set_their_keys() {
        use clap::Parser;
        #[derive(Parser)]
        struct Args {
            #[command(flatten)]
            a: GpBenchmarkArgs,
        }
        let parse = |extra: &[&str]| {
            let mut v = vec!["gp-benchmark", "--out", "x"];
            v.extend_from_slice(extra);
            Args::try_parse_from(v).map(|a| BenchmarkConfig::resolve(&a.a).unwrap())
        };
        let c = parse(&[]).unwrap();
        assert_eq!(
            (c.benchmark.model_update, c.gp.batching),
            (ModelUpdate::Refit, Batching::Draws)
        );
        let c = parse(&["--model-update", "continue", "--batching", "epochs"]).unwrap();
        assert_eq!(
            (c.benchmark.model_update, c.gp.batching),
            (ModelUpdate::Continue, Batching::Epochs)
        );
        assert!(parse(&["--model-update", "sometimes"]).is_err());
    }

    /// The first trial reaching a share counts from 1, takes a share a rounding below the level, and is
    /// None when the share never gets there; the paper's tables are the plants'.
    #[test]
    fn the_first_trial_reaching_a_share_counts_from_one_and_takes_exact_fifths() {
        let share = [0.25, 0.5, 0.8, 0.8, 1.0];
        assert_eq!(first_reaching(&share, 0.8), Some(3));
        assert_eq!(first_reaching(&share, 0.9), Some(5));
        assert_eq!(first_reaching(&share, 0.2), Some(1));
        // 0.1 + 0.7 is 0.7999999999999999
        assert_eq!(first_reaching(&[0.1 + 0.7, 0.85], 0.8), Some(1));
        assert_eq!(first_reaching(&share[..4], 0.9), None);
        let cartpole = paper_table("cartpole-mlgp").expect("Table 1");
        assert_eq!((cartpole.number, cartpole.rows[0].test_s), (1, (8.1, 0.6)));
        let dp = paper_table("double-pendulum").expect("Table 2");
        assert_eq!((dp.number, dp.rows[2].model), (2, GpModelKind::SgpI));
        assert!(paper_table("pendulum").is_none());
    }

    /// The standard error is the sample std over √n.
    #[test]
    fn mean_and_standard_error() {
        let (m, se) = mean_se(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(m, 2.5);
        // sample variance 5/3, over n = 4
        assert!((se - (5.0f64 / 3.0 / 4.0).sqrt()).abs() < 1e-12);
        assert!(mean_se(&[7.0]).1.is_nan());
    }
}

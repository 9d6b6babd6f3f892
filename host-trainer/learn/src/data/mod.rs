//! Datasets: regression tasks and transition datasets, read from CSV, normalised, and batched.
//!
//! # CSV formats (plain comma-separated values, one header line, no quoted fields)
//!
//! - **Regression** (`task,x…,y…`): one row per point. `task` is the task label (any text without a comma);
//!   the input columns are those whose name is `x` or starts with `x` (`x`, `x0`, `x1`, …), the output
//!   columns those whose name is `y` or starts with `y`, each in file order. The sinusoid benchmark is
//!   `task,x,y`.
//! - **Transitions** (`task,episode,s…,a…,next_s…`): one row per transition of a dynamics dataset, grouped
//!   by task (a dynamics setting) and episode. State columns `s0, s1, …`, action columns `a0, a1, …`, next
//!   state columns `next_s0, next_s1, …` (as many as state columns). The model's input is (state, action)
//!   and its target the state change `next_s − s` ([`Target::Delta`]).
//!
//! Every value must be a finite number; a task must have at least one point. A directory given as data
//! means its `meta_train.csv` if it has one (the layout `pacoh gen-data` writes), otherwise its `*.pcohlog`
//! car logs if it has any (the layout `firmware-sim collect` writes), otherwise every `*.csv` file in it. Tasks with the same label in different CSV files are different tasks.
//!
//! # Car log files
//!
//! A `*.pcohlog` file ([`pacoh_core::link::logfile`]: what `pacoh pull-logs` stores and `firmware-sim collect`
//! writes) is a transition dataset of one task, the header's task name: observations `s0…`, actions `a0…`,
//! and the change of the observation as the target, the records' episodes kept. Its CRCs and end entry
//! are checked, so a damaged or cut file is an error. Several log files of the same task (pulled one after
//! the other from the same car setting) are one task.
//!
//! # Normalisation
//!
//! Inputs and outputs are standardised with the mean and population std of all meta-training points (as the
//! reference does); a column whose std is (numerically) zero gets std 1. The statistics travel with every
//! model as a [`NormStats`], the same type the model image stores.

pub mod sinusoid;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use nalgebra::DMatrix;
use pacoh_core::files::shorten;
use pacoh_core::model::arch::MAX_DIM;
use pacoh_core::{NormStats, Target};
use rand::Rng;
use rand::seq::SliceRandom;

/// One task: its points, row by row.
#[derive(Clone, Debug, PartialEq)]
pub struct Task {
    /// Label (the file's `task` column; prefixed by the file name when several files are read).
    pub label: String,
    /// Inputs, `n × input_dim` row-major.
    pub x: Vec<f32>,
    /// Targets, `n × output_dim` row-major.
    pub y: Vec<f32>,
    /// Episode of every point (transition datasets only).
    pub episodes: Option<Vec<u32>>,
}

/// A set of tasks with the same input and output columns.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    /// Names of the input columns.
    pub input_names: Vec<String>,
    /// Names of the output columns (for transitions: the state columns, the target being their change).
    pub output_names: Vec<String>,
    /// What the outputs are.
    pub target: Target,
    /// The tasks, in order of first appearance.
    pub tasks: Vec<Task>,
}

impl Task {
    /// Number of points.
    pub fn len(&self, input_dim: usize) -> usize {
        self.x.len() / input_dim.max(1)
    }

    /// `true` if the task has no points.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }
}

impl Dataset {
    /// Input dimension.
    pub fn input_dim(&self) -> usize {
        self.input_names.len()
    }

    /// Output dimension.
    pub fn output_dim(&self) -> usize {
        self.output_names.len()
    }

    /// Number of points of task `i`.
    pub fn task_len(&self, i: usize) -> usize {
        self.tasks[i].len(self.input_dim())
    }

    /// Total number of points.
    pub fn n_points(&self) -> usize {
        (0..self.tasks.len()).map(|i| self.task_len(i)).sum()
    }

    /// Checks that `other` has the same columns (for context/query and train/test pairs).
    pub fn check_same_columns(&self, other: &Dataset, what: &str) -> Result<()> {
        if self.input_names != other.input_names
            || self.output_names != other.output_names
            || self.target != other.target
        {
            bail!(
                "{what}: columns differ (inputs {:?} → outputs {:?} vs {:?} → {:?})",
                self.input_names,
                self.output_names,
                other.input_names,
                other.output_names
            );
        }
        Ok(())
    }

    /// The task with label `label`.
    pub fn task(&self, label: &str) -> Option<&Task> {
        self.tasks.iter().find(|t| t.label == label)
    }
}

/// Reads a dataset from files and directories (see the module docs); all must have the same columns.
pub fn read_paths(paths: &[PathBuf]) -> Result<Dataset> {
    let mut files = Vec::new();
    for p in paths {
        if p.is_dir() {
            let train = p.join("meta_train.csv");
            if train.is_file() {
                files.push(train);
                continue;
            }
            let entries: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("cannot read directory {}", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .collect();
            let with_ext = |ext: &str| -> Vec<PathBuf> {
                entries
                    .iter()
                    .filter(|f| f.extension().is_some_and(|e| e == ext))
                    .cloned()
                    .collect()
            };
            // Car logs if there are any (a collection folder also holds an episodes.csv summary).
            let mut found = with_ext(LOG_EXT);
            if found.is_empty() {
                found = with_ext("csv");
            }
            if found.is_empty() {
                bail!(
                    "{}: no .csv or .{LOG_EXT} file in this directory",
                    p.display()
                );
            }
            found.sort();
            files.extend(found);
        } else {
            files.push(p.clone());
        }
    }
    if files.is_empty() {
        bail!("no data file given");
    }
    let prefix = files.len() > 1;
    let mut out: Option<Dataset> = None;
    // The same records in two files would count twice: refused, naming both files.
    let mut seen: std::collections::HashMap<u64, (&PathBuf, String)> = Default::default();
    // The plant and control period of the first log: transitions of another plant or period are another
    // dynamics, never more data of the same task.
    let mut first_log: Option<(String, f32, &PathBuf)> = None;
    for f in &files {
        let is_log = f.extension().is_some_and(|e| e == LOG_EXT);
        let mut d = if is_log {
            let log = read_log(f)?;
            let (plant, dt) = (log.header.plant.to_string(), log.header.dt);
            match &first_log {
                None => first_log = Some((plant, dt, f)),
                // Periods compared in whole microseconds: the car writes `µs · 1e-6`, the simulator its
                // `f32` period, which differ in the last bits for the same 30 Hz.
                Some((p0, dt0, f0)) if *p0 != plant || period_us(*dt0) != period_us(dt) => bail!(
                    "{}: logged on plant {plant} at a {dt} s control period, but {} on plant {p0} at {dt0} s: \
                     logs of different plants or periods cannot be one dataset",
                    f.display(),
                    f0.display()
                ),
                Some(_) => {}
            }
            log_dataset(&log).with_context(|| format!("{}", f.display()))?
        } else {
            read_csv(f)?
        };
        for task in &d.tasks {
            let key = points_hash(task);
            if let Some((f0, label0)) = seen.get(&key).filter(|(f0, _)| *f0 != f) {
                bail!(
                    "{} holds the same {} points as {} (task {label0}): remove one of the two files",
                    f.display(),
                    task.y.len() / d.output_names.len().max(1),
                    f0.display()
                );
            }
            seen.insert(key, (f, task.label.clone()));
        }
        if let (true, Some(acc)) = (is_log, &mut out) {
            // Logs of the same task are more data of that task.
            acc.check_same_columns(&d, &f.display().to_string())?;
            for t in d.tasks {
                match acc.tasks.iter_mut().find(|a| a.label == t.label) {
                    Some(a) => merge(a, t),
                    None => acc.tasks.push(t),
                }
            }
            continue;
        }
        if prefix && !is_log {
            let stem = f
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            for t in &mut d.tasks {
                t.label = format!("{stem}/{}", t.label);
            }
        }
        match &mut out {
            None => out = Some(d),
            Some(acc) => {
                acc.check_same_columns(&d, &f.display().to_string())?;
                acc.tasks.extend(d.tasks);
            }
        }
    }
    out.context("no data file given")
}

/// Extension of the car's log files.
pub const LOG_EXT: &str = "pcohlog";

/// A control period in seconds as whole microseconds (for comparing logs' periods).
fn period_us(dt: f32) -> i64 {
    (f64::from(dt) * 1e6).round() as i64
}

/// Appends `t`'s points to `into` (the same task); `t`'s episodes are renumbered after `into`'s, so that two
/// logs that both start at episode 0 stay separate episodes.
fn merge(into: &mut Task, t: Task) {
    into.x.extend(t.x);
    into.y.extend(t.y);
    if let (Some(a), Some(b)) = (into.episodes.as_mut(), t.episodes) {
        let offset = a.iter().max().map_or(0, |m| m.saturating_add(1));
        let first = b.iter().min().copied().unwrap_or(0);
        a.extend(b.iter().map(|e| offset.saturating_add(e - first)));
    }
}

fn read_log(path: &Path) -> Result<pacoh_core::link::logfile::LogFile> {
    let mut f =
        std::fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    pacoh_core::link::logfile::read_log(&mut std::io::BufReader::new(&mut f))
        .with_context(|| format!("{}", path.display()))
}

/// Reads a car log file as a transition dataset of one task (see the module docs).
pub fn read_log_file(path: &Path) -> Result<Dataset> {
    log_dataset(&read_log(path)?).with_context(|| format!("{}", path.display()))
}

/// The transition dataset of a log file's contents.
pub fn log_dataset(log: &pacoh_core::link::logfile::LogFile) -> Result<Dataset> {
    transitions_dataset(
        &log.header.task,
        usize::from(log.header.obs_dim),
        usize::from(log.header.action_dim),
        log.records
            .iter()
            .map(|r| (r.episode, &r.obs[..], &r.action[..], &r.next_obs[..])),
    )
}

/// One dataset task labelled `label` from transitions `(episode, obs, action, next_obs)` of `ds` observation
/// and `da` action components: inputs `[obs, action]`, targets the change `next_obs − obs`, as
/// [`log_dataset`] reads a log. Errors when there is no transition or one has other lengths.
pub fn transitions_dataset<'a>(
    label: &str,
    ds: usize,
    da: usize,
    rows: impl IntoIterator<Item = (u32, &'a [f32], &'a [f32], &'a [f32])>,
) -> Result<Dataset> {
    let mut task = Task {
        label: label.to_string(),
        x: Vec::new(),
        y: Vec::new(),
        episodes: Some(Vec::new()),
    };
    for (episode, obs, action, next_obs) in rows {
        if obs.len() != ds || next_obs.len() != ds || action.len() != da {
            bail!(
                "task {label}: a transition of {}, {} and {} values, not {ds}, {da} and {ds}",
                obs.len(),
                action.len(),
                next_obs.len()
            );
        }
        task.x.extend(obs.iter().chain(action));
        task.y.extend(next_obs.iter().zip(obs).map(|(n, o)| n - o));
        if let Some(e) = task.episodes.as_mut() {
            e.push(episode);
        }
    }
    if task.x.is_empty() {
        bail!("the log holds no transitions");
    }
    let names = |p: &str, n: usize| (0..n).map(|i| format!("{p}{i}")).collect::<Vec<_>>();
    let mut input_names = names("s", ds);
    input_names.extend(names("a", da));
    Ok(Dataset {
        input_names,
        output_names: names("s", ds),
        target: Target::Delta,
        tasks: vec![task],
    })
}

enum Layout {
    Regression {
        xs: Vec<usize>,
        ys: Vec<usize>,
    },
    Transitions {
        episode: usize,
        s: Vec<usize>,
        a: Vec<usize>,
        next: Vec<usize>,
    },
}

fn numbered(header: &[&str], prefix: &str) -> Vec<usize> {
    let mut cols: Vec<(usize, usize)> = header
        .iter()
        .enumerate()
        .filter_map(|(i, h)| {
            h.strip_prefix(prefix)
                .and_then(|rest| rest.parse::<usize>().ok())
                .map(|k| (k, i))
        })
        .collect();
    cols.sort();
    cols.into_iter().map(|(_, i)| i).collect()
}

/// Reads one CSV file (see the module docs for the formats).
pub fn read_csv(path: &Path) -> Result<Dataset> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    parse_csv(&text).with_context(|| format!("{}", path.display()))
}

/// Parses CSV text (see the module docs for the formats).
pub fn parse_csv(text: &str) -> Result<Dataset> {
    // A spreadsheet's UTF-8 byte-order mark is not part of the first column's name.
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let Some((_, header)) = lines.next() else {
        bail!("empty file (expected a header line such as `task,x,y`)");
    };
    let header: Vec<&str> = header.split(',').map(str::trim).collect();
    let Some(task_col) = header.iter().position(|h| *h == "task") else {
        bail!(
            "no `task` column in the header {:?}",
            shorten(&header.join(","))
        );
    };
    let layout = layout_of(&header)?;
    let names = |cols: &[usize]| {
        cols.iter()
            .map(|&i| header[i].to_string())
            .collect::<Vec<_>>()
    };
    let (input_names, output_names, target) = match &layout {
        Layout::Regression { xs, ys } => (names(xs), names(ys), Target::Absolute),
        Layout::Transitions { s, a, .. } => {
            let mut inp = names(s);
            inp.extend(names(a));
            (inp, names(s), Target::Delta)
        }
    };
    let mut order: Vec<String> = Vec::new();
    let mut tasks: BTreeMap<String, Task> = BTreeMap::new();
    for (lineno, line) in lines {
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let at = || format!("line {}", lineno + 1);
        if fields.len() != header.len() {
            bail!(
                "{}: {} fields, the header has {}",
                at(),
                fields.len(),
                header.len()
            );
        }
        let label = fields[task_col];
        if label.is_empty() {
            bail!("{}: empty task label", at());
        }
        let task = tasks.entry(label.to_string()).or_insert_with(|| {
            order.push(label.to_string());
            Task {
                label: label.to_string(),
                x: vec![],
                y: vec![],
                episodes: None,
            }
        });
        push_row(&layout, &header, &fields, &at(), task)?;
    }
    if order.is_empty() {
        bail!("no data rows after the header");
    }
    let tasks = order.into_iter().filter_map(|l| tasks.remove(&l)).collect();
    Ok(Dataset {
        input_names,
        output_names,
        target,
        tasks,
    })
}

/// A hash of a task's points (inputs and outputs, bit for bit), to find the same data in two files.
fn points_hash(t: &Task) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    for v in t.x.iter().chain(&t.y) {
        v.to_bits().hash(&mut h);
    }
    t.x.len().hash(&mut h);
    h.finish()
}

/// Which columns are what: transitions if there is an `episode` column, regression otherwise. A model takes
/// at most [`MAX_DIM`] inputs and outputs (the normalisation's and the image format's bound).
fn layout_of(header: &[&str]) -> Result<Layout> {
    let joined = || shorten(&header.join(","));
    if let Some(episode) = header.iter().position(|h| *h == "episode") {
        let (s, a, next) = (
            numbered(header, "s"),
            numbered(header, "a"),
            numbered(header, "next_s"),
        );
        if s.is_empty() || a.is_empty() || next.len() != s.len() {
            bail!(
                "a transition file needs columns s0.., a0.. and as many next_s0.. as s columns; header {:?}",
                joined()
            );
        }
        if s.len() + a.len() > MAX_DIM {
            bail!(
                "{} state and {} action columns: a model takes at most {MAX_DIM} inputs",
                s.len(),
                a.len()
            );
        }
        return Ok(Layout::Transitions {
            episode,
            s,
            a,
            next,
        });
    }
    let cols = |p: char| -> Vec<usize> {
        (0..header.len())
            .filter(|&i| header[i].starts_with(p))
            .collect()
    };
    let (xs, ys) = (cols('x'), cols('y'));
    if xs.is_empty() || ys.is_empty() {
        bail!(
            "need input columns x… and output columns y… (or a transition file with an `episode` column); header {:?}",
            joined()
        );
    }
    if xs.len() > MAX_DIM || ys.len() > MAX_DIM {
        bail!(
            "{} input and {} output columns: a model takes at most {MAX_DIM} of each",
            xs.len(),
            ys.len()
        );
    }
    Ok(Layout::Regression { xs, ys })
}

/// Appends one data row (`fields`, at `at`) to `task`.
fn push_row(
    layout: &Layout,
    header: &[&str],
    fields: &[&str],
    at: &str,
    task: &mut Task,
) -> Result<()> {
    let at = || at.to_string();
    let num = |i: usize| -> Result<f32> {
        let v: f64 = fields[i].parse().with_context(|| {
            format!(
                "{}: column `{}`: `{}` is not a number",
                at(),
                shorten(header[i]),
                shorten(fields[i])
            )
        })?;
        if !v.is_finite() || !(v as f32).is_finite() {
            bail!(
                "{}: column `{}`: {} is not a finite value",
                at(),
                shorten(header[i]),
                shorten(fields[i])
            );
        }
        Ok(v as f32)
    };
    match layout {
        Layout::Regression { xs, ys } => {
            for &i in xs {
                task.x.push(num(i)?);
            }
            for &i in ys {
                task.y.push(num(i)?);
            }
        }
        Layout::Transitions {
            episode,
            s,
            a,
            next,
        } => {
            let ep: u32 = fields[*episode].parse().with_context(|| {
                format!(
                    "{}: episode `{}` is not a non-negative integer",
                    at(),
                    shorten(fields[*episode])
                )
            })?;
            for &i in s.iter().chain(a) {
                task.x.push(num(i)?);
            }
            for (&n, &c) in next.iter().zip(s) {
                task.y.push(num(n)? - num(c)?);
            }
            task.episodes.get_or_insert_with(Vec::new).push(ep);
        }
    }
    Ok(())
}

fn mean_std(values: impl Iterator<Item = f32> + Clone) -> (f32, f32) {
    let (n, sum) = values
        .clone()
        .fold((0usize, 0.0f64), |(n, s), v| (n + 1, s + f64::from(v)));
    let mean = sum / n.max(1) as f64;
    let var = values.map(|v| (f64::from(v) - mean).powi(2)).sum::<f64>() / n.max(1) as f64;
    let std = var.sqrt();
    let std = if std <= 1e-6 * (1.0 + mean.abs()) {
        1.0
    } else {
        std
    };
    (mean as f32, std as f32)
}

/// Standardisation statistics of all points of `data` (see the module docs).
pub fn fit_normalization(data: &Dataset) -> NormStats {
    let (di, d_o) = (data.input_dim(), data.output_dim());
    let col = |get: fn(&Task) -> &Vec<f32>, dim: usize, k: usize| {
        mean_std(
            data.tasks
                .iter()
                .flat_map(move |t| get(t).iter().skip(k).step_by(dim).copied()),
        )
    };
    let xs: Vec<(f32, f32)> = (0..di).map(|k| col(|t| &t.x, di, k)).collect();
    let ys: Vec<(f32, f32)> = (0..d_o).map(|k| col(|t| &t.y, d_o, k)).collect();
    let split = |v: &[(f32, f32)]| -> (Vec<f32>, Vec<f32>) { v.iter().copied().unzip() };
    let ((xm, xs), (ym, ys)) = (split(&xs), split(&ys));
    NormStats {
        input_mean: xm.iter().copied().collect(),
        input_std: xs.iter().copied().collect(),
        output_mean: ym.iter().copied().collect(),
        output_std: ys.iter().copied().collect(),
    }
}

/// A task's points in normalised units, one column per point.
#[derive(Clone, Debug)]
pub struct NormTask {
    /// Inputs, `input_dim × n`.
    pub x: DMatrix<f32>,
    /// Targets, `output_dim × n`.
    pub y: DMatrix<f32>,
}

impl NormTask {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.x.ncols()
    }

    /// `true` if there are no points.
    pub fn is_empty(&self) -> bool {
        self.x.ncols() == 0
    }
}

/// Normalised inputs (`input_dim × n`) of row-major `x` (`n × input_dim`).
pub fn normalize_inputs(norm: &NormStats, x: &[f32]) -> DMatrix<f32> {
    let d = norm.input_mean.len();
    DMatrix::from_fn(d, x.len() / d.max(1), |r, c| {
        (x[c * d + r] - norm.input_mean[r]) / norm.input_std[r]
    })
}

/// The standardisation of all of `data`'s points, and every task normalised with it: what meta-training
/// takes.
pub fn normalize_all(data: &Dataset) -> (NormStats, Vec<NormTask>) {
    let norm = fit_normalization(data);
    let tasks = data
        .tasks
        .iter()
        .map(|t| normalize_task(&norm, t))
        .collect();
    (norm, tasks)
}

/// Normalises task `t` of a dataset.
pub fn normalize_task(norm: &NormStats, t: &Task) -> NormTask {
    let d = norm.output_mean.len();
    let y = DMatrix::from_fn(d, t.y.len() / d.max(1), |r, c| {
        (t.y[c * d + r] - norm.output_mean[r]) / norm.output_std[r]
    });
    NormTask {
        x: normalize_inputs(norm, &t.x),
        y,
    }
}

/// An endless stream of indices `0..n`: shuffled epochs back to back (the reference's
/// `shuffle().repeat().batch()`), so batches may straddle two epochs.
#[derive(Clone, Debug)]
pub struct EpochStream {
    order: Vec<usize>,
    pos: usize,
}

impl EpochStream {
    /// A stream over `0..n` (n > 0).
    pub fn new(n: usize) -> Self {
        Self {
            order: (0..n).collect(),
            pos: n,
        }
    }

    /// The next index.
    pub fn next_index<R: Rng>(&mut self, rng: &mut R) -> usize {
        if self.pos >= self.order.len() {
            self.order.shuffle(rng);
            self.pos = 0;
        }
        self.pos += 1;
        self.order[self.pos - 1]
    }

    /// The next `k` indices; when `k ≥ n` exactly one epoch, i.e. every index once (a full batch).
    pub fn next_batch<R: Rng>(&mut self, k: usize, rng: &mut R) -> Vec<usize> {
        if k >= self.order.len() {
            return (0..self.order.len()).collect();
        }
        (0..k).map(|_| self.next_index(rng)).collect()
    }
}

/// Columns `idx` of a normalised task, appended to `(x, y)` column buffers.
pub fn gather(t: &NormTask, idx: &[usize], x: &mut Vec<f32>, y: &mut Vec<f32>) {
    for &i in idx {
        x.extend(t.x.column(i).iter());
        y.extend(t.y.column(i).iter());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn parses_regression_files_in_task_order() {
        let d = parse_csv("task,x,y\nb,1,2\na,3,4\nb,5,6\n").unwrap();
        assert_eq!(d.input_names, ["x"]);
        assert_eq!(d.tasks.len(), 2);
        assert_eq!(d.tasks[0].label, "b");
        assert_eq!(d.tasks[0].x, [1.0, 5.0]);
        assert_eq!(d.tasks[0].y, [2.0, 6.0]);
        assert_eq!(d.n_points(), 3);
    }

    #[test]
    fn parses_transitions_into_state_changes() {
        let d = parse_csv("task,episode,s0,s1,a0,next_s0,next_s1\n0,0,1,2,0.5,1.5,1\n").unwrap();
        assert_eq!(d.target, Target::Delta);
        assert_eq!(d.input_names, ["s0", "s1", "a0"]);
        assert_eq!(d.tasks[0].x, [1.0, 2.0, 0.5]);
        assert_eq!(d.tasks[0].y, [0.5, -1.0]);
        assert_eq!(d.tasks[0].episodes.as_deref(), Some(&[0u32][..]));
    }

    #[test]
    fn bad_files_give_one_clear_error() {
        for (text, want) in [
            ("", "empty file"),
            ("x,y\n1,2\n", "no `task` column"),
            ("task,x\n0,1\n", "need input columns"),
            ("task,x,y\n0,1\n", "line 2: 2 fields"),
            ("task,x,y\n0,1,abc\n", "`abc` is not a number"),
            ("task,x,y\n0,1,NaN\n", "not a finite value"),
            ("task,x,y\n0,inf,1\n", "not a finite value"),
            ("task,x,y\n", "no data rows"),
            ("task,episode,s0,a0\n0,0,1,2\n", "transition file needs"),
        ] {
            let e = format!("{:#}", parse_csv(text).unwrap_err());
            assert!(e.contains(want), "{text:?}: {e}");
        }
    }

    #[test]
    fn logs_of_one_task_merge_with_distinct_episodes_and_other_plants_are_refused() {
        use pacoh_core::link::log::Transition;
        use pacoh_core::link::logfile::{LogHeader, write_log};
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, plant: &str, dt: f32, shift: f32| {
            let header = LogHeader {
                plant: plant.try_into().unwrap(),
                task: "default".try_into().unwrap(),
                obs_dim: 1,
                action_dim: 1,
                dt,
            };
            let records: Vec<Transition> = (0..4u32)
                .map(|k| {
                    let mut r = Transition::new(
                        k / 2,
                        k % 2,
                        &[k as f32 + shift],
                        &[0.5],
                        &[k as f32 + shift + 1.0],
                        k % 2 == 1,
                    )
                    .unwrap();
                    r.seq = k;
                    r
                })
                .collect();
            let path = dir.path().join(name);
            write_log(
                &mut std::fs::File::create(&path).unwrap(),
                &header,
                &records,
            )
            .unwrap();
            path
        };
        let a = write("a.pcohlog", "car", 1.0 / 30.0, 0.0);
        // The same 30 Hz written as the car does (`µs · 1e-6`, other bits): the same plant.
        let b = write("b.pcohlog", "car", 33_333.0f32 * 1e-6, 10.0);
        assert_ne!((1.0f32 / 30.0).to_bits(), (33_333.0f32 * 1e-6).to_bits());
        let d = read_paths(&[a.clone(), b]).unwrap();
        assert_eq!(d.tasks.len(), 1);
        // Both logs hold episodes 0 and 1: the second file's become 2 and 3.
        assert_eq!(
            d.tasks[0].episodes.as_deref(),
            Some(&[0u32, 0, 1, 1, 2, 2, 3, 3][..])
        );
        for (name, plant, dt) in [
            ("c.pcohlog", "pendulum", 1.0 / 30.0),
            ("d.pcohlog", "car", 0.05),
        ] {
            let other = write(name, plant, dt, 20.0);
            let e = read_paths(&[a.clone(), other]).unwrap_err();
            assert!(
                format!("{e:#}").contains("logs of different plants or periods"),
                "{e:#}"
            );
        }
    }

    #[test]
    fn normalisation_standardises_every_column() {
        let d = parse_csv("task,x,y\n0,1,10\n0,3,10\n1,5,40\n").unwrap();
        let n = fit_normalization(&d);
        assert!((n.input_mean[0] - 3.0).abs() < 1e-6);
        assert!((n.input_std[0] - (8.0f32 / 3.0).sqrt()).abs() < 1e-5);
        let t = normalize_task(&n, &d.tasks[0]);
        assert!((t.x[(0, 0)] + 2.0 / (8.0f32 / 3.0).sqrt()).abs() < 1e-5);
        let c = parse_csv("task,x,y\n0,2,1\n0,2,3\n").unwrap();
        assert_eq!(
            fit_normalization(&c).input_std[0],
            1.0,
            "constant column gets std 1"
        );
    }

    #[test]
    fn epoch_stream_visits_every_index_once_per_epoch() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut s = EpochStream::new(5);
        let mut seen: Vec<usize> = (0..10).map(|_| s.next_index(&mut rng)).collect();
        let (a, b) = seen.split_at_mut(5);
        a.sort();
        b.sort();
        assert_eq!(a, [0, 1, 2, 3, 4]);
        assert_eq!(b, [0, 1, 2, 3, 4]);
        assert_eq!(s.next_batch(8, &mut rng), [0, 1, 2, 3, 4]);
    }

    #[test]
    fn a_byte_order_mark_and_crlf_line_ends_are_read_as_plain_csv() {
        let plain = parse_csv("task,x,y\n0,1,2\n0,3,4\n").unwrap();
        let marked = parse_csv("\u{feff}task,x,y\r\n0,1,2\r\n0,3,4\r\n").unwrap();
        assert_eq!(marked.tasks, plain.tasks);
        assert_eq!(marked.input_names, ["x"]);
    }

    #[test]
    fn more_columns_than_a_model_takes_are_refused_not_a_panic() {
        let wide = |n: usize| {
            let xs: Vec<String> = (0..n).map(|i| format!("x{i}")).collect();
            let vals = vec!["1"; n].join(",");
            format!("task,{},y\n0,{vals},2\n", xs.join(","))
        };
        let ok = parse_csv(&wide(MAX_DIM)).unwrap();
        fit_normalization(&ok);
        let e = parse_csv(&wide(MAX_DIM + 1)).unwrap_err().to_string();
        assert!(e.contains("at most 64"), "{e}");
    }

    #[test]
    fn the_same_records_in_two_files_are_refused() {
        let dir = std::env::temp_dir().join(format!("pacoh-dup-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let text = "task,x,y\n0,1,2\n0,3,4\n";
        std::fs::write(dir.join("a.csv"), text).unwrap();
        std::fs::write(dir.join("b.csv"), text.replace("0,3,4", "0,3,5")).unwrap();
        assert_eq!(
            read_paths(std::slice::from_ref(&dir)).unwrap().tasks.len(),
            2
        );
        std::fs::write(dir.join("c.csv"), text).unwrap();
        let e = read_paths(std::slice::from_ref(&dir))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("c.csv") && e.contains("a.csv") && e.contains("same 2 points"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_huge_bad_field_is_not_echoed_whole() {
        let field = "a".repeat(10 << 20);
        let e = parse_csv(&format!("task,x,y\n0,{field},2\n"))
            .unwrap_err()
            .to_string();
        assert!(
            e.len() < 200 && e.contains("not a number"),
            "{}",
            &e[..e.len().min(300)]
        );
    }
}

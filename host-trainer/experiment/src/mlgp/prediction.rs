//! `pacoh gp-prediction`: the model-quality experiment of "Meta Reinforcement Learning with Latent
//! Variable Gaussian Processes" (Sæmundsson, Hofmann, Deisenroth, UAI 2018; §4.1, Fig. 3): how well
//! ML-GP and the sparse GP without a latent variable (SGP) predict the dynamics of cart-poles they were
//! not trained on, against the number of inducing points.
//!
//! - **Data**: one fixed sequence of controls (ML-GP's controller on the true dynamics of a cart-pole in
//!   neither set, `m0.5-l0.6`, from one start: a sequence that swings that pole up), run for
//!   `length` steps on the six training tasks `m ∈ {0.4, 0.6, 0.8} × l ∈ {0.5, 0.7}`, one trajectory
//!   each.
//! - **Models**: ML-GP (with one `q(h)` per training task) and SGP fitted on them, for each number of
//!   inducing points.
//! - **Test**: the same controls on the 14 held-out tasks `m ∈ {0.4, 0.6, 0.7, 0.8, 0.9} × l ∈ {0.4, 0.5,
//!   0.6, 0.7}` less the training ones, from `seeds` starts each. ML-GP infers the new task's `q(h)`
//!   from the first `observed` transitions, then predicts every later transition one step ahead, and
//!   re-infers `q(h)` after each (warm-started, `online_steps` Adam steps). SGP predicts from the start.
//! - **Scores**: per trajectory, the RMSE of the predicted mean state change and the NLL of the true
//!   one under the predictive marginals (the GP noise and, for ML-GP, the latent's uncertainty
//!   included), both in the training data's standardised units and averaged over the state's
//!   components and the predicted steps. Per start seed, the mean over the 14 tasks; then mean and two
//!   standard deviations over the start seeds (the paper's error bars).
//!
//! The paper's third model, the full GP, is not run: on 600 points its exact marginal likelihood needs
//! a 600 × 600 Cholesky factor per output and gradient step, which the sparse model with M = N covers
//! in principle; see `results/mlgp/`.
//!
//! Files: `OUT/runs/<model>-m<M>.csv` (one row per test trajectory, written when that model is done, so
//! a rerun skips it), `OUT/summary.csv`, `OUT/rmse.svg`, `OUT/nll.svg`, `OUT/config.toml`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, ensure};
use nalgebra::{DMatrix, DVector};
use pacoh_core::files::write_atomically;
use pacoh_learn::gp::propagate::{GpDynamics, Scaling};
use pacoh_learn::gp::svgp::Svgp;
use pacoh_learn::gp::train::{GpConfig, GpTask, fit_new, infer_latent};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::benchmark::mean_se;
use super::{Episode, GpPlant, Trial, oracle_trial, run_steps, scale, standardise, transitions};
use crate::progress::Progress;

/// `pacoh gp-prediction`'s flags.
#[derive(Debug, clap::Args)]
pub struct GpPredictionArgs {
    /// Output folder: config.toml, runs/, summary.csv, rmse.svg, nll.svg.
    #[arg(long)]
    pub out: PathBuf,
    /// Numbers of inducing points, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "10,25,50,100")]
    pub inducing: Vec<usize>,
    /// Start seeds of the test trajectories (the paper's 10).
    #[arg(long, default_value_t = 10)]
    pub seeds: usize,
    /// Steps per trajectory (the paper's 100).
    #[arg(long, default_value_t = 100)]
    pub length: usize,
    /// Transitions observed before the first prediction (the paper's 10).
    #[arg(long, default_value_t = 10)]
    pub observed: usize,
    /// Adam steps of a model fit (the paper's 5 000).
    #[arg(long, default_value_t = 5000)]
    pub steps: usize,
    /// Adam steps of the first inference of a test task's q(h).
    #[arg(long, default_value_t = 100)]
    pub infer_steps: usize,
    /// Adam steps of each online re-inference after a step (warm-started).
    #[arg(long, default_value_t = 10)]
    pub online_steps: usize,
    /// Seed of the controls' start, the training trajectories and the model fits.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// The resolved settings (`OUT/config.toml`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredictionConfig {
    /// Numbers of inducing points.
    pub inducing: Vec<usize>,
    /// Start seeds of the test trajectories, 1..=seeds.
    pub seeds: usize,
    /// Steps per trajectory.
    pub length: usize,
    /// Transitions observed before the first prediction.
    pub observed: usize,
    /// Seed of the controls, the training data and the fits.
    pub seed: u64,
    /// Adam steps of each online re-inference of a test task's `q(h)`.
    pub online_steps: usize,
    /// The fits (`inducing` and `latent_dim` set per model).
    pub gp: GpConfig,
}

/// The plant, the task whose oracle trajectory gives the controls, and the task grids.
const PLANT: &str = "cartpole-mlgp";
const CONTROL_TASK: &str = "m0.5-l0.6";
const TRAIN_MASSES: [f64; 3] = [0.4, 0.6, 0.8];
const TRAIN_LENGTHS: [f64; 2] = [0.5, 0.7];
const TEST_MASSES: [f64; 5] = [0.4, 0.6, 0.7, 0.8, 0.9];
const TEST_LENGTHS: [f64; 4] = [0.4, 0.5, 0.6, 0.7];

fn grid(masses: &[f64], lengths: &[f64]) -> Vec<(f64, f64)> {
    masses
        .iter()
        .flat_map(|&m| lengths.iter().map(move |&l| (m, l)))
        .collect()
}

fn task_name((m, l): (f64, f64)) -> String {
    format!("m{m}-l{l}")
}

/// The six training tasks and the 14 held-out ones.
pub fn tasks() -> (Vec<String>, Vec<String>) {
    let train = grid(&TRAIN_MASSES, &TRAIN_LENGTHS);
    let test = grid(&TEST_MASSES, &TEST_LENGTHS)
        .into_iter()
        .filter(|t| !train.contains(t))
        .map(task_name)
        .collect();
    (train.into_iter().map(task_name).collect(), test)
}

/// One model of the experiment.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PredModel {
    /// With a latent task variable.
    MlGp,
    /// Without.
    Sgp,
}

impl PredModel {
    /// Its name in the files.
    pub fn name(self) -> &'static str {
        match self {
            Self::MlGp => "ml-gp",
            Self::Sgp => "sgp",
        }
    }
}

/// One test trajectory's scores.
#[derive(Clone, Debug, PartialEq)]
pub struct Score {
    /// The task.
    pub task: String,
    /// The start seed.
    pub seed: u64,
    /// RMSE of the mean state change (standardised units).
    pub rmse: f64,
    /// Mean NLL per component and step (standardised units).
    pub nll: f64,
}

/// The one-step scores of `dynamics` on the transitions `from..` of `trial`, in the units of
/// `scaling`'s outputs: `(Σ err², Σ nll, count)`.
fn score_steps(
    dynamics: &GpDynamics,
    trial: &Trial,
    range: std::ops::Range<usize>,
) -> (f64, f64, usize) {
    let n = dynamics.map.state_dim;
    let zero = DMatrix::zeros(n, n);
    let sd = &dynamics.scaling.out_std;
    let (mut se, mut nll, mut count) = (0.0, 0.0, 0);
    for t in range {
        let s = DVector::from_column_slice(&trial.states[t]);
        let (mean, cov) = dynamics.step(&s, &zero, &trial.actions[t]);
        for d in 0..n {
            let err = (trial.states[t + 1][d] - mean[d]) / sd[d];
            let var = (cov[(d, d)] / (sd[d] * sd[d])).max(1e-12);
            se += err * err;
            nll += 0.5 * ((2.0 * std::f64::consts::PI * var).ln() + err * err / var);
            count += 1;
        }
    }
    (se, nll, count)
}

/// The scores `(RMSE, NLL)` of one fitted model on one test trajectory. ML-GP (re-)infers the `q(h)`
/// of the model's last task, the test slot, on the trajectory's transitions so far.
fn score_trajectory(
    model: &Svgp,
    scaling: &Scaling,
    gp: &GpPlant,
    trial: &Trial,
    kind: PredModel,
    cfg: &PredictionConfig,
    rng_seed: u64,
) -> Result<(f64, f64)> {
    let ad = trial.actions[0].len();
    let dynamics = |m: &Svgp, slot: Option<usize>| {
        GpDynamics::new(
            gp.map.clone(),
            ad,
            scaling.clone(),
            &m.outputs,
            slot.map(|p| m.tasks[p].clone()),
        )
        .context("gp-prediction: the model cannot predict")
    };
    let (mut se, mut nll, mut count) = (0.0, 0.0, 0);
    match kind {
        PredModel::Sgp => {
            let d = dynamics(model, None)?;
            (se, nll, count) = score_steps(&d, trial, cfg.observed..trial.actions.len());
        }
        PredModel::MlGp => {
            let mut m = model.clone();
            let slot = m.tasks.len() - 1;
            let mut rng = ChaCha8Rng::seed_from_u64(rng_seed);
            let mut infer = |m: &mut Svgp, upto: usize, steps: usize| -> Result<()> {
                let seen = Trial {
                    states: trial.states[..=upto].to_vec(),
                    actions: trial.actions[..upto].to_vec(),
                };
                let data: Vec<Episode> = transitions(&gp.map, std::slice::from_ref(&seen));
                let task = GpTask {
                    label: "test".into(),
                    episodes: data.iter().map(|e| scale(scaling, e)).collect(),
                };
                infer_latent(m, slot, task, &cfg.gp, steps, &mut rng)
                    .map(|_| ())
                    .context("gp-prediction: inferring a test task's latent")
            };
            infer(&mut m, cfg.observed, cfg.gp.infer_steps)?;
            for t in cfg.observed..trial.actions.len() {
                let d = dynamics(&m, Some(slot))?;
                let (a, b, c) = score_steps(&d, trial, t..t + 1);
                (se, nll, count) = (se + a, nll + b, count + c);
                if t + 1 < trial.actions.len() {
                    infer(&mut m, t + 1, cfg.online_steps)?;
                }
            }
        }
    }
    Ok(((se / count as f64).sqrt(), nll / count as f64))
}

/// Fits `kind` with `inducing` points on the training trajectories (ML-GP gets one more, empty task:
/// the slot a test task's `q(h)` is inferred in) and scores it on every test trajectory.
fn run_model(
    kind: PredModel,
    inducing: usize,
    cfg: &PredictionConfig,
    train: &[(String, Trial)],
    test: &[(String, u64, Trial)],
    progress: &Progress,
) -> Result<Vec<Score>> {
    let map = GpPlant::new(PLANT, &train[0].0)?.map;
    let latent = if kind == PredModel::MlGp {
        cfg.gp.latent_dim
    } else {
        0
    };
    let mut data: Vec<Vec<Episode>> = train
        .iter()
        .map(|(_, t)| transitions(&map, std::slice::from_ref(t)))
        .collect();
    if latent > 0 {
        data.push(Vec::new());
    }
    let (scaling, scaled) = standardise(&data, latent);
    let tasks: Vec<GpTask> = scaled
        .into_iter()
        .enumerate()
        .map(|(p, episodes)| GpTask {
            label: train.get(p).map_or("test slot".into(), |t| t.0.clone()),
            episodes,
        })
        .collect();
    let gcfg = GpConfig {
        inducing,
        latent_dim: latent,
        ..cfg.gp.clone()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    progress.start(format!("{} M={inducing}: fit", kind.name()), gcfg.steps);
    let model = fit_new(&tasks, &gcfg, &mut rng, |_, _| progress.tick())
        .with_context(|| format!("gp-prediction: fitting {} with M = {inducing}", kind.name()))?;
    progress.start(
        format!("{} M={inducing}: test trajectories", kind.name()),
        test.len(),
    );
    let run_cfg = PredictionConfig {
        gp: gcfg,
        ..cfg.clone()
    };
    test.par_iter()
        .enumerate()
        .map(|(i, (task, seed, trial))| {
            let gp = GpPlant::new(PLANT, task)?;
            let (rmse, nll) = score_trajectory(
                &model,
                &scaling,
                &gp,
                trial,
                kind,
                &run_cfg,
                cfg.seed.wrapping_add(1000 + i as u64),
            )?;
            progress.tick();
            Ok(Score {
                task: task.clone(),
                seed: *seed,
                rmse,
                nll,
            })
        })
        .collect()
}

const HEADER: &str = "model,inducing,task,seed,rmse,nll";

fn run_path(out: &Path, kind: PredModel, m: usize) -> PathBuf {
    out.join("runs").join(format!("{}-m{m}.csv", kind.name()))
}

/// Reads a model's scores back; `None` unless it is whole: one row of `kind` with `m` inducing points for
/// every test trajectory of `expected` (task and start seed), in order.
fn read_run(
    path: &Path,
    (kind, m): (PredModel, usize),
    expected: &[(String, u64, Trial)],
) -> Option<Vec<Score>> {
    let text = std::fs::read_to_string(path).ok()?;
    let mut lines = text.lines();
    (lines.next()? == HEADER).then_some(())?;
    let rows: Option<Vec<Score>> = lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f.len() == 6 && f[0] == kind.name() && f[1] == m.to_string()).then_some(())?;
            Some(Score {
                task: f[2].into(),
                seed: f[3].parse().ok()?,
                rmse: f[4].parse().ok()?,
                nll: f[5].parse().ok()?,
            })
        })
        .collect();
    rows.filter(|r| {
        r.len() == expected.len()
            && r.iter()
                .zip(expected)
                .all(|(s, (task, seed, _))| &s.task == task && s.seed == *seed)
    })
}

/// Runs `pacoh gp-prediction`.
pub fn run(a: &GpPredictionArgs) -> Result<()> {
    ensure!(
        !a.inducing.is_empty() && a.inducing.iter().all(|&m| m >= 1),
        "--inducing: numbers of at least 1"
    );
    ensure!(a.seeds >= 1, "--seeds must be at least 1");
    ensure!(
        a.observed >= 1 && a.observed < a.length,
        "--observed must lie in 1..{} (--length)",
        a.length
    );
    let cfg = PredictionConfig {
        inducing: a.inducing.clone(),
        seeds: a.seeds,
        length: a.length,
        observed: a.observed,
        seed: a.seed,
        online_steps: a.online_steps,
        gp: GpConfig {
            steps: a.steps,
            infer_steps: a.infer_steps,
            ..GpConfig::default()
        },
    };
    std::fs::create_dir_all(a.out.join("runs"))
        .with_context(|| format!("creating {}", a.out.display()))?;
    let cfg_path = a.out.join("config.toml");
    if let Ok(text) = std::fs::read_to_string(&cfg_path) {
        let old: PredictionConfig = toml::from_str(&text)
            .with_context(|| format!("{} (an earlier run's)", cfg_path.display()))?;
        let same = |c: &PredictionConfig| PredictionConfig {
            inducing: Vec::new(),
            ..c.clone()
        };
        ensure!(
            same(&old) == same(&cfg),
            "{} holds a run of other settings (see its config.toml); use another --out",
            a.out.display()
        );
    }
    write_atomically(&cfg_path, toml::to_string(&cfg)?.as_bytes())?;

    // the controls: the oracle's on a task of neither grid
    let mut control = GpPlant::new(PLANT, CONTROL_TASK)?;
    let controls = oracle_trial(&mut control, cfg.seed, cfg.length).actions;
    let replay = |task: &str, seed: u64| -> Result<Trial> {
        let mut gp = GpPlant::new(PLANT, task)?;
        let mut k = 0;
        Ok(run_steps(&mut gp, seed, cfg.length, |_| {
            k += 1;
            controls[k - 1].clone()
        }))
    };
    let (train_names, test_names) = tasks();
    let train: Vec<(String, Trial)> = train_names
        .iter()
        .map(|t| Ok((t.clone(), replay(t, cfg.seed)?)))
        .collect::<Result<_>>()?;
    let test: Vec<(String, u64, Trial)> = test_names
        .iter()
        .flat_map(|t| (1..=cfg.seeds as u64).map(move |s| (t, s)))
        .map(|(t, s)| Ok((t.clone(), s, replay(t, s)?)))
        .collect::<Result<_>>()?;

    let models = [PredModel::MlGp, PredModel::Sgp];
    let progress = Progress::counting((models.len() * cfg.inducing.len()) as u64, "models");
    let mut all: Vec<(PredModel, usize, Vec<Score>)> = Vec::new();
    for &m in &cfg.inducing {
        for kind in models {
            let path = run_path(&a.out, kind, m);
            let scores = match read_run(&path, (kind, m), &test) {
                Some(s) => s,
                None => {
                    let s = run_model(kind, m, &cfg, &train, &test, &progress)?;
                    let mut csv = format!("{HEADER}\n");
                    for r in &s {
                        let _ = writeln!(
                            csv,
                            "{},{m},{},{},{:.6},{:.6}",
                            kind.name(),
                            r.task,
                            r.seed,
                            r.rmse,
                            r.nll
                        );
                    }
                    write_atomically(&path, csv.as_bytes())?;
                    progress.println(&format!("{} M={m}: done", kind.name()));
                    s
                }
            };
            progress.run.inc(1);
            all.push((kind, m, scores));
        }
    }
    progress.finish();
    summarise(&a.out, &cfg, &all)
}

/// `summary.csv` (per model and M: mean and two standard deviations over start seeds of the per-seed
/// mean over tasks), the two plots, and the table on stdout.
fn summarise(
    out: &Path,
    cfg: &PredictionConfig,
    all: &[(PredModel, usize, Vec<Score>)],
) -> Result<()> {
    let mut csv = String::from("model,inducing,rmse,rmse_2sd,nll,nll_2sd,seeds\n");
    let mut rmse_curves: Vec<pacoh_learn::report::Curve> = Vec::new();
    let mut nll_curves: Vec<pacoh_learn::report::Curve> = Vec::new();
    println!("model   M     RMSE (± 2 sd)        NLL (± 2 sd)   (one-step, standardised units)");
    for kind in [PredModel::MlGp, PredModel::Sgp] {
        let (mut rc, mut nc) = (Vec::new(), Vec::new());
        for (k, m, scores) in all.iter().filter(|(k, _, _)| *k == kind) {
            let per_seed = |f: &dyn Fn(&Score) -> f64| -> Vec<f64> {
                (1..=cfg.seeds as u64)
                    .map(|s| {
                        let v: Vec<f64> = scores.iter().filter(|r| r.seed == s).map(f).collect();
                        v.iter().sum::<f64>() / v.len().max(1) as f64
                    })
                    .collect()
            };
            let two_sd = |v: &[f64]| {
                let (m, se) = mean_se(v);
                // the standard error times √n is the sample std
                (
                    m,
                    if se.is_nan() {
                        0.0
                    } else {
                        2.0 * se * (v.len() as f64).sqrt()
                    },
                )
            };
            let (r, r2) = two_sd(&per_seed(&|s| s.rmse));
            let (n, n2) = two_sd(&per_seed(&|s| s.nll));
            let _ = writeln!(
                csv,
                "{},{m},{r:.5},{r2:.5},{n:.5},{n2:.5},{}",
                k.name(),
                cfg.seeds
            );
            println!(
                "{:<6} {m:>4}   {r:.4} ± {r2:.4}   {n:>8.3} ± {n2:.3}",
                k.name()
            );
            rc.push((*m, r, r2));
            nc.push((*m, n, n2));
        }
        rmse_curves.push((kind.name().to_string(), rc));
        nll_curves.push((kind.name().to_string(), nc));
    }
    write_atomically(&out.join("summary.csv"), csv.as_bytes())?;
    let title = |what: &str| {
        format!(
            "cart-pole, 14 held-out tasks: one-step {what} after {} observed steps (± 2 sd over {} starts)",
            cfg.observed, cfg.seeds
        )
    };
    pacoh_learn::report::lines_svg(
        &out.join("rmse.svg"),
        &rmse_curves,
        &title("RMSE"),
        ("inducing points", "RMSE (standardised)"),
    )?;
    pacoh_learn::report::lines_svg(
        &out.join("nll.svg"),
        &nll_curves,
        &title("NLL"),
        ("inducing points", "NLL per component (standardised)"),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper's grids: six training tasks, fourteen held-out ones, none in both, the controls' task in
    /// neither.
    #[test]
    fn the_task_grids_are_the_papers() {
        let (train, test) = tasks();
        assert_eq!(train.len(), 6);
        assert_eq!(test.len(), 14);
        assert!(train.iter().all(|t| !test.contains(t)));
        assert!(!train.contains(&CONTROL_TASK.to_string()));
        assert!(!test.contains(&CONTROL_TASK.to_string()));
        assert!(test.contains(&"m0.9-l0.4".to_string()));
        assert!(!test.contains(&"m0.4-l0.5".to_string()));
    }
}

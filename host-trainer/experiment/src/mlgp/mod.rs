//! The plants of "Meta Reinforcement Learning with Latent Variable Gaussian Processes" (Sæmundsson,
//! Hofmann, Deisenroth, UAI 2018) as its controller sees them: which state components are angles, the
//! squared tip distance as a cost quadratic in the state's features, the paper's success criterion, and
//! the true plant's mean dynamics as a [`MomentModel`] (the oracle's model).
//!
//! Two plants take part: `cartpole-mlgp` (the cart-pole in the paper's mode) and `double-pendulum`.
//! The cost uses the task's true lengths; the paper's `W` comes from the pole length too.

use std::sync::Mutex;

use anyhow::{Result, bail};
use firmware_sim::plant::Plant;
use firmware_sim::plant::cartpole::{self, CartPole, CartPoleTask};
use firmware_sim::plant::double_pendulum::{self, DoublePendulum, DoublePendulumTask};
use nalgebra::{DMatrix, DVector};
use pacoh_learn::gp::mpc::{MomentModel, MomentMpc, MpcConfig, QuadraticCost};
use pacoh_learn::gp::propagate::{Scaling, StateMap};

pub mod benchmark;
pub mod meta;
pub mod prediction;
pub mod protocol;
pub mod slurm;

/// Steps at the end of an episode the tip must stay within the success radius (the paper's 10).
pub const SUCCESS_STEPS: usize = 10;

/// A plant and task of ML-GP's protocol, with what its controller needs.
pub struct GpPlant {
    /// The plant, in its task.
    pub plant: Box<dyn Plant>,
    /// Angles of the state (their sine and cosine are the GP's inputs).
    pub map: StateMap,
    /// The squared distance of the tip from its goal, in the state's features.
    pub cost: QuadraticCost,
    /// The success radius (m) around the goal.
    pub radius: f64,
}

impl GpPlant {
    /// `plant` (`cartpole-mlgp` or `double-pendulum`) in `task`.
    pub fn new(plant: &str, task: &str) -> Result<Self> {
        // (the plant, its angles, the tip cost's rows on the features, the success radius)
        let (p, angles, rows, radius): (Box<dyn Plant>, _, _, _) = match plant {
            "cartpole-mlgp" => {
                let p = CartPole::mlgp(CartPoleTask::parse(task)?);
                let l = p.params().pole_length;
                // state [x, θ, ẋ, θ̇]; features [x, ẋ, θ̇, sin θ, cos θ]; tip (x + l sin θ, −l cos θ), goal (0, l)
                let rows = vec![
                    (vec![1.0, 0.0, 0.0, l, 0.0], 0.0),
                    (vec![0.0, 0.0, 0.0, 0.0, -l], -l),
                ];
                (Box::new(p), vec![1], rows, cartpole::MLGP_SUCCESS_RADIUS)
            }
            "double-pendulum" => {
                let p = DoublePendulum::new(DoublePendulumTask::parse(task)?);
                let (l1, l2) = (p.params().l1, p.params().l2);
                // state [θ₁, θ₂, θ̇₁, θ̇₂]; features [θ̇₁, θ̇₂, sin θ₁, cos θ₁, sin θ₂, cos θ₂]
                let rows = vec![
                    (vec![0.0, 0.0, l1, 0.0, l2, 0.0], 0.0),
                    (vec![0.0, 0.0, 0.0, l1, 0.0, l2], -(l1 + l2)),
                ];
                (
                    Box::new(p),
                    vec![0, 1],
                    rows,
                    double_pendulum::SUCCESS_RADIUS,
                )
            }
            _ => bail!("ML-GP's protocol runs on cartpole-mlgp and double-pendulum, not '{plant}'"),
        };
        let map = StateMap {
            state_dim: p.state_dim(),
            angles,
        };
        Ok(Self {
            plant: p,
            cost: QuadraticCost {
                map: map.clone(),
                rows,
            },
            map,
            radius,
        })
    }

    /// The tip's distance from its goal at state `s` (the square root of the cost).
    pub fn tip_distance(&self, s: &[f64]) -> f64 {
        self.cost.at(s).sqrt()
    }

    /// Whether an episode's states (after each step) meet the paper's criterion: the tip within the
    /// radius for at least the last [`SUCCESS_STEPS`] steps.
    pub fn solved(&self, states: &[Vec<f64>]) -> bool {
        states.len() >= SUCCESS_STEPS
            && states[states.len() - SUCCESS_STEPS..]
                .iter()
                .all(|s| self.tip_distance(s) <= self.radius)
    }
}

/// The true plant's mean dynamics as a moment model: the mean goes through one plant step, the
/// covariance stays zero. Copies of the plant, one per rayon thread, so that a population is rolled out
/// in parallel.
pub struct PlantMean {
    copies: Vec<Mutex<Box<dyn Plant>>>,
}

impl PlantMean {
    /// The mean dynamics of `plant` (its task; copies are made).
    pub fn new(plant: &dyn Plant) -> Self {
        let n = rayon::current_num_threads().max(1);
        Self {
            copies: (0..n).map(|_| Mutex::new(plant.boxed_clone())).collect(),
        }
    }
}

impl MomentModel for PlantMean {
    fn state_dim(&self) -> usize {
        self.copies[0].lock().expect("a plant copy").state_dim()
    }

    fn step(
        &self,
        mu: &DVector<f64>,
        _sigma: &DMatrix<f64>,
        action: &[f64],
    ) -> (DVector<f64>, DMatrix<f64>) {
        let i = rayon::current_thread_index().unwrap_or(0) % self.copies.len();
        let mut p = self.copies[i].lock().expect("a plant copy");
        let n = mu.len();
        if p.set_state(mu.as_slice()).is_err() {
            // a diverged rollout: a state the cost ranks last
            return (DVector::from_element(n, f64::NAN), DMatrix::zeros(n, n));
        }
        p.step(action);
        (DVector::from_column_slice(p.state()), DMatrix::zeros(n, n))
    }
}

/// `steps` steps of ML-GP's controller on the true plant's mean dynamics ([`PlantMean`]) from the reset
/// of `seed`: the oracle's trial.
pub fn oracle_trial(gp: &mut GpPlant, seed: u64, steps: usize) -> Trial {
    oracle_trial_with(gp, seed, steps, MpcConfig::mlgp(), None)
        .expect("MpcConfig::mlgp is a valid controller")
}

/// [`oracle_trial`] with the controller `cfg`, after a trial of the same task that took `last`'s
/// actions (see [`MomentMpc::start_episode`]); an error for invalid controller settings. The
/// controller counts its episode as the plant's length (`max_steps`), whatever `steps` runs.
pub fn oracle_trial_with(
    gp: &mut GpPlant,
    seed: u64,
    steps: usize,
    cfg: MpcConfig,
    last: Option<&[Vec<f64>]>,
) -> anyhow::Result<Trial> {
    let model = PlantMean::new(gp.plant.as_ref());
    let mut mpc = MomentMpc::new(cfg, gp.plant.action_dim(), seed)
        .map_err(|e| anyhow::anyhow!("controller settings: {e}"))?;
    mpc.start_episode(gp.plant.max_steps(), last);
    let n = gp.plant.state_dim();
    let zero = DMatrix::zeros(n, n);
    let cost = gp.cost.clone();
    Ok(run_steps(gp, seed, steps, |s| {
        mpc.act(&model, &cost, &DVector::from_column_slice(s), &zero)
            .0
    }))
}

/// One episode as the GP's data: inputs (features and action, one column per step) and targets (state
/// changes).
pub type Episode = (DMatrix<f64>, DMatrix<f64>);

/// One episode's record: the states before and after every step, and the actions.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Trial {
    /// `states[t]` before step `t`; one more than `actions` (the last is after the last step).
    pub states: Vec<Vec<f64>>,
    /// The actions applied.
    pub actions: Vec<Vec<f64>>,
}

impl Trial {
    /// The states after each step (what [`GpPlant::solved`] reads).
    pub fn after_steps(&self) -> &[Vec<f64>] {
        &self.states[1..]
    }
}

/// Runs one episode of `gp.plant` from the reset of `seed`, choosing each action with `policy(state)`.
pub fn run_trial(gp: &mut GpPlant, seed: u64, policy: impl FnMut(&[f64]) -> Vec<f64>) -> Trial {
    let steps = gp.plant.max_steps();
    run_steps(gp, seed, steps, policy)
}

/// Runs `steps` steps of `gp.plant` (past its episode length if need be) from the reset of `seed`,
/// choosing each action with `policy(state)`.
pub fn run_steps(
    gp: &mut GpPlant,
    seed: u64,
    steps: usize,
    mut policy: impl FnMut(&[f64]) -> Vec<f64>,
) -> Trial {
    gp.plant.reset(seed);
    let mut trial = Trial {
        states: vec![gp.plant.state().to_vec()],
        actions: Vec::new(),
    };
    for _ in 0..steps {
        let a = policy(gp.plant.state());
        gp.plant.step(&a);
        trial.actions.push(a);
        trial.states.push(gp.plant.state().to_vec());
    }
    trial
}

/// A task's trials as the GP's data: inputs (features and action) and targets (state changes), one
/// episode each, not yet standardised.
pub fn transitions(map: &StateMap, trials: &[Trial]) -> Vec<Episode> {
    trials
        .iter()
        .map(|t| {
            let n = t.actions.len();
            let nf = map.feature_dim();
            let na = t.actions.first().map_or(0, Vec::len);
            let mut x = DMatrix::zeros(nf + na, n);
            let mut y = DMatrix::zeros(map.state_dim, n);
            for c in 0..n {
                for (r, v) in map.features(&t.states[c]).into_iter().enumerate() {
                    x[(r, c)] = v;
                }
                for (r, &v) in t.actions[c].iter().enumerate() {
                    x[(nf + r, c)] = v;
                }
                for r in 0..map.state_dim {
                    y[(r, c)] = t.states[c + 1][r] - t.states[c][r];
                }
            }
            (x, y)
        })
        .collect()
}

/// The standardisation of all tasks' data (per coordinate mean and std, std floored at 1e-6), with
/// `latent_dim` latent inputs left as they are (mean 0, std 1), and the data standardised by it.
pub fn standardise(data: &[Vec<Episode>], latent_dim: usize) -> (Scaling, Vec<Vec<Episode>>) {
    let all: Vec<&Episode> = data.iter().flatten().collect();
    let stats = |rows: usize, pick: &dyn Fn(&Episode) -> &DMatrix<f64>| {
        let n: usize = all.iter().map(|e| pick(e).ncols()).sum::<usize>().max(1);
        let mean = DVector::from_fn(rows, |r, _| {
            all.iter().map(|e| pick(e).row(r).sum()).sum::<f64>() / n as f64
        });
        let std = DVector::from_fn(rows, |r, _| {
            let v = all
                .iter()
                .map(|e| {
                    pick(e)
                        .row(r)
                        .iter()
                        .map(|x| (x - mean[r]).powi(2))
                        .sum::<f64>()
                })
                .sum::<f64>()
                / n as f64;
            v.sqrt().max(1e-6)
        });
        (mean, std)
    };
    let (nx, ny) = all.first().map_or((0, 0), |e| (e.0.nrows(), e.1.nrows()));
    let (xm, xs) = stats(nx, &|e| &e.0);
    let (ym, ys) = stats(ny, &|e| &e.1);
    let pad = |v: DVector<f64>, fill: f64| {
        let n = v.len();
        DVector::from_fn(n + latent_dim, |r, _| if r < n { v[r] } else { fill })
    };
    let scaling = Scaling {
        in_mean: pad(xm, 0.0),
        in_std: pad(xs, 1.0),
        out_mean: ym,
        out_std: ys,
    };
    let scaled = data
        .iter()
        .map(|task| task.iter().map(|e| scale(&scaling, e)).collect())
        .collect();
    (scaling, scaled)
}

/// One episode's data standardised by `scaling` (its inputs' first coordinates, its outputs).
pub fn scale(scaling: &Scaling, (x, y): &Episode) -> Episode {
    (
        DMatrix::from_fn(x.nrows(), x.ncols(), |r, c| {
            (x[(r, c)] - scaling.in_mean[r]) / scaling.in_std[r]
        }),
        DMatrix::from_fn(y.nrows(), y.ncols(), |r, c| {
            (y[(r, c)] - scaling.out_mean[r]) / scaling.out_std[r]
        }),
    )
}

//! ML-GP and SGP-ML as meta-learned models of `pacoh experiment`: the sparse GP ("Meta Reinforcement
//! Learning with Latent Variable Gaussian Processes", Sæmundsson, Hofmann, Deisenroth, UAI 2018) fitted
//! on the experiment's meta-training transitions (observation and action → change of the observation,
//! the transitions PACOH-RL and GrBAL meta-learn from), with one more task slot for the test task: its
//! `q(h)` for ML-GP, nothing for SGP-ML (the same model without `h`, every task pooled).

use anyhow::{Context, Result};
use nalgebra::DMatrix;
use pacoh_learn::data::Dataset;
use pacoh_learn::gp::propagate::Scaling;
use pacoh_learn::gp::svgp::Svgp;
use pacoh_learn::gp::train::{GpConfig, GpTask, fit_new};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{Episode, scale, standardise};

/// The `[gp]` section of `pacoh experiment`: the GP agents' fits and online inference.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GpAgentConfig {
    /// The meta-training fit (`[gp.fit]`; `steps` Adam steps; `latent_dim` is ML-GP's).
    pub fit: GpConfig,
    /// Adam steps of the refit on the meta-training and the test task's data after every episode
    /// (warm-started).
    pub refit_steps: usize,
    /// ML-GP re-infers the test task's `q(h)` (`fit.infer_steps` Adam steps) every this many steps of an
    /// episode, on the task's transitions so far.
    pub infer_every: usize,
}

impl Default for GpAgentConfig {
    /// 50 inducing points and 2 000 meta-training steps (the paper's 180 and 5 000 cost minutes per fit
    /// on these data sizes), 500 refit steps, `q(h)` re-inferred every 10 steps.
    fn default() -> Self {
        Self {
            fit: GpConfig {
                inducing: 50,
                steps: 2000,
                ..GpConfig::default()
            },
            refit_steps: 500,
            infer_every: 10,
        }
    }
}

impl GpAgentConfig {
    /// Whether every value is the default's.
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

/// A dataset task's transitions as the GP's episodes (inputs: observation and action; targets: the
/// observation's change), split where its episode number changes (one episode without numbers);
/// refuses inputs, targets or episode numbers of other lengths than `dx`, `dy` and one per point.
pub fn task_episodes(task: &pacoh_learn::data::Task, dx: usize, dy: usize) -> Result<Vec<Episode>> {
    let n = task.y.len() / dy.max(1);
    anyhow::ensure!(
        task.y.len() == n * dy && task.x.len() == n * dx,
        "task {}: {} inputs and {} targets are not {n} points of {dx} and {dy}",
        task.label,
        task.x.len(),
        task.y.len()
    );
    let mut bounds = vec![0];
    if let Some(e) = &task.episodes {
        anyhow::ensure!(
            e.len() == n,
            "task {}: {} episode numbers for {n} points",
            task.label,
            e.len()
        );
        bounds.extend((1..n).filter(|&i| e[i] != e[i - 1]));
    }
    bounds.push(n);
    Ok(bounds
        .windows(2)
        .filter(|w| w[1] > w[0])
        .map(|w| {
            let len = w[1] - w[0];
            (
                DMatrix::from_fn(dx, len, |r, c| f64::from(task.x[(w[0] + c) * dx + r])),
                DMatrix::from_fn(dy, len, |r, c| f64::from(task.y[(w[0] + c) * dy + r])),
            )
        })
        .collect())
}

/// A GP meta-learned on the meta-training tasks, ready for a test task.
#[derive(Clone, Debug)]
pub struct MetaGp {
    /// The fitted model; its last task is the test task's slot.
    pub model: Svgp,
    /// The standardisation of the meta-training data (the test data is scaled by it too).
    pub scaling: Scaling,
    /// The meta-training tasks' standardised episodes, then the (empty) test slot.
    pub tasks: Vec<GpTask>,
}

impl MetaGp {
    /// Fits the model on `meta`'s tasks with `latent_dim` latent dimensions (0: SGP-ML) from `seed`;
    /// `progress` sees every Adam step.
    pub fn fit(
        meta: &Dataset,
        latent_dim: usize,
        cfg: &GpConfig,
        seed: u64,
        progress: impl FnMut(usize, f64),
    ) -> Result<Self> {
        let (dx, dy) = (meta.input_names.len(), meta.output_names.len());
        let mut data: Vec<Vec<Episode>> = meta
            .tasks
            .iter()
            .map(|t| task_episodes(t, dx, dy))
            .collect::<Result<_>>()?;
        data.push(Vec::new());
        let (scaling, scaled) = standardise(&data, latent_dim);
        let tasks: Vec<GpTask> = scaled
            .into_iter()
            .zip(
                meta.tasks
                    .iter()
                    .map(|t| t.label.clone())
                    .chain(["test".into()]),
            )
            .map(|(episodes, label)| GpTask { label, episodes })
            .collect();
        let cfg = GpConfig {
            latent_dim,
            ..cfg.clone()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let model = fit_new(&tasks, &cfg, &mut rng, progress).context("meta-training the GP")?;
        Ok(Self {
            model,
            scaling,
            tasks,
        })
    }

    /// The test task's slot among the model's tasks.
    pub fn slot(&self) -> usize {
        self.tasks.len() - 1
    }

    /// Episodes of the test task standardised as the meta-training data were.
    pub fn scaled(&self, test: &[Episode]) -> Vec<Episode> {
        test.iter().map(|e| scale(&self.scaling, e)).collect()
    }

    /// The meta-training tasks' data with `test` (unstandardised episodes) in the test slot.
    pub fn with_test(&self, test: &[Episode]) -> Vec<GpTask> {
        let mut tasks = self.tasks.clone();
        let slot = self.slot();
        tasks[slot].episodes = self.scaled(test);
        tasks
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_task_splits_where_its_episode_number_changes() {
        let t = pacoh_learn::data::Task {
            label: "t".into(),
            // inputs of 2, targets of 1, five points in episodes 0, 0, 3, 3, 4
            x: (0..10).map(|v| v as f32).collect(),
            y: (0..5).map(|v| 10.0 * v as f32).collect(),
            episodes: Some(vec![0, 0, 3, 3, 4]),
        };
        let eps = task_episodes(&t, 2, 1).unwrap();
        let sizes: Vec<usize> = eps.iter().map(|e| e.0.ncols()).collect();
        assert_eq!(sizes, [2, 2, 1]);
        // the second episode: points 2 and 3, inputs (4, 5) and (6, 7) as columns
        assert_eq!(
            eps[1].0,
            DMatrix::from_row_slice(2, 2, &[4.0, 6.0, 5.0, 7.0])
        );
        assert_eq!(eps[1].1, DMatrix::from_row_slice(1, 2, &[20.0, 30.0]));
        let whole = task_episodes(
            &pacoh_learn::data::Task {
                episodes: None,
                ..t.clone()
            },
            2,
            1,
        )
        .unwrap();
        assert_eq!(whole.len(), 1);
        let short = pacoh_learn::data::Task {
            episodes: Some(vec![0, 0]),
            ..t.clone()
        };
        assert!(task_episodes(&short, 2, 1).is_err());
        assert!(task_episodes(&t, 3, 1).is_err());
        assert_eq!(whole[0].0.ncols(), 5);
    }
}

//! Planning on a model: the [`crate::control::icem::Objective`] that rolls action sequences through a dynamics model
//! with a mean and an epistemic std — the BNN ensemble, a host posterior, or the true plant (the oracle) —
//! and scores them with the task's reward ([`crate::control::reward`]).
//!
//! How the next state is formed ([`Exploration`]):
//! - **greedy**: the predictive mean `μ`;
//! - **optimistic** (H-UCRL; the PACOH-RL paper, Bhardwaj et al., 2024, eq. 3): `μ + β·η⊙σ`, where the hallucinated controls `η ∈ [−1, 1]^{d_s}`
//!   are planned dimensions after the true actions; the reward sees the true actions only;
//! - **sampled** (PETS-DS): `μ + σ⊙ε`, `ε ~ N(0, I)` drawn per step of every sequence.
//!
//! An imagined episode stops accumulating reward once the task says the state is terminal (the car out of
//! bounds or parked).
//!
//! ```
//! use pacoh_core::control::planning::{DynamicsModel, Exploration, ModelObjective};
//! use pacoh_core::control::icem::Objective;
//! use pacoh_core::control::reward::Task;
//! /// A pendulum-shaped toy: the observation does not move, the model is unsure by 0.1 everywhere.
//! struct Still;
//! impl DynamicsModel for Still {
//!     fn predict(&mut self, obs: &[f32], _a: &[f32], mean: &mut [f32], std: &mut [f32]) {
//!         mean.copy_from_slice(obs);
//!         std.iter_mut().for_each(|s| *s = 0.1);
//!     }
//! }
//! let mut m = Still;
//! let upright = [1.0, 0.0, 0.0]; // cos θ, sin θ, ω
//! let mut obj = ModelObjective::new(&mut m, &upright, 1, Task::pendulum(false), Exploration::Greedy).unwrap();
//! let mut r = [0.0f32];
//! obj.returns(&[0.0, 0.0], 1, 2, 1, &mut r);
//! assert_eq!(r[0], 0.0); // upright, still, no torque: the dense reward's maximum, twice
//! ```

use crate::control::reward::Task;
use crate::control::rng::SplitMix64;
use crate::control::{MAX_OBS, ObsVec};
use crate::model::ensemble::{Ensemble, EnsembleScratch, Prediction};

/// A dynamics model: the next observation's predictive mean and epistemic std.
pub trait DynamicsModel {
    /// Writes the mean and epistemic std of the observation after `action` from `obs`.
    fn predict(&mut self, obs: &[f32], action: &[f32], mean: &mut [f32], std: &mut [f32]);
}

/// The car's ensemble as a [`DynamicsModel`]: input `[observation (OUT values) | action]`, the ensemble's
/// predictive mean and epistemic std of the next observation (a delta-state image adds the change).
pub struct EnsembleModel<
    'e,
    'a,
    const IN: usize,
    const OUT: usize,
    const H: usize,
    const D: usize,
    const P: usize,
> {
    ensemble: &'e Ensemble<'a, IN, OUT, H, D, P>,
    scratch: EnsembleScratch<IN, OUT, H, P>,
    pred: Prediction<OUT>,
    /// Forward passes made (for instruction counts per forward).
    pub forwards: u32,
}

impl<'e, 'a, const IN: usize, const OUT: usize, const H: usize, const D: usize, const P: usize>
    EnsembleModel<'e, 'a, IN, OUT, H, D, P>
{
    /// Wraps `ensemble`.
    pub fn new(ensemble: &'e Ensemble<'a, IN, OUT, H, D, P>) -> Self {
        Self {
            ensemble,
            scratch: EnsembleScratch::new(),
            pred: Prediction::default(),
            forwards: 0,
        }
    }
}

impl<const IN: usize, const OUT: usize, const H: usize, const D: usize, const P: usize>
    DynamicsModel for EnsembleModel<'_, '_, IN, OUT, H, D, P>
{
    fn predict(&mut self, obs: &[f32], action: &[f32], mean: &mut [f32], std: &mut [f32]) {
        let mut x = [0.0f32; IN];
        for (d, v) in x.iter_mut().zip(obs.iter().take(OUT).chain(action)) {
            *d = *v;
        }
        self.ensemble.predict(&x, &mut self.scratch, &mut self.pred);
        self.forwards = self.forwards.wrapping_add(1);
        mean.iter_mut()
            .zip(&self.pred.mean)
            .for_each(|(d, s)| *d = *s);
        std.iter_mut()
            .zip(&self.pred.epistemic_std)
            .for_each(|(d, s)| *d = *s);
    }
}

/// How imagined transitions use the model's uncertainty.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Exploration {
    /// The mean.
    Greedy,
    /// Mean plus `beta·η⊙σ` with planned hallucinated controls `η`.
    Optimistic {
        /// Optimism scale β.
        beta: f32,
    },
    /// A sample `μ + σ⊙ε`, seeded.
    Sampled {
        /// Seed of the samples.
        seed: u64,
    },
}

impl Exploration {
    /// One component of an imagined next state from the model's `mean` and epistemic `std`: the mean
    /// (greedy), `mean + β·η·std` with the hallucinated control `eta` clipped to [−1, 1] (optimistic), or
    /// `mean + std·ε` with `ε` drawn from `rng` (sampled).
    pub fn next_state(&self, mean: f32, std: f32, eta: f32, rng: &mut SplitMix64) -> f32 {
        match *self {
            Exploration::Greedy => mean,
            Exploration::Optimistic { beta } => mean + beta * eta.clamp(-1.0, 1.0) * std,
            Exploration::Sampled { .. } => mean + std * rng.normal(),
        }
    }

    /// Planned dimensions for `action_dim` true actions and `obs_dim` observations.
    pub fn plan_dim(&self, action_dim: usize, obs_dim: usize) -> usize {
        match self {
            Exploration::Optimistic { .. } => action_dim + obs_dim,
            _ => action_dim,
        }
    }
}

/// The objective of planning on a model from one start observation.
pub struct ModelObjective<'m, M: ?Sized> {
    model: &'m mut M,
    start: ObsVec,
    action_dim: usize,
    task: Task,
    mode: Exploration,
    rng: SplitMix64,
}

impl<'m, M: DynamicsModel + ?Sized> ModelObjective<'m, M> {
    /// The objective from `start` with `action_dim` true actions; `None` if the observation is longer than
    /// [`MAX_OBS`].
    pub fn new(
        model: &'m mut M,
        start: &[f32],
        action_dim: usize,
        task: Task,
        mode: Exploration,
    ) -> Option<Self> {
        let seed = match mode {
            Exploration::Sampled { seed } => seed,
            _ => 0,
        };
        Some(Self {
            model,
            start: ObsVec::from_slice(start).ok()?,
            action_dim,
            task,
            mode,
            rng: SplitMix64::new(seed),
        })
    }
}

impl<M: DynamicsModel + ?Sized> crate::control::icem::Objective for ModelObjective<'_, M> {
    fn returns(&mut self, seqs: &[f32], n: usize, horizon: usize, dim: usize, out: &mut [f32]) {
        let ds = self.start.len();
        let da = self.action_dim.min(dim);
        let mut s = [0.0f32; MAX_OBS];
        let mut mean = [0.0f32; MAX_OBS];
        let mut std = [0.0f32; MAX_OBS];
        for (i, ret) in out.iter_mut().enumerate().take(n) {
            s.iter_mut().zip(&self.start).for_each(|(d, v)| *d = *v);
            let mut total = 0.0f32;
            for t in 0..horizon {
                let Some(step) = seqs.get((i * horizon + t) * dim..(i * horizon + t + 1) * dim)
                else {
                    break;
                };
                let (action, eta) = step.split_at(da);
                let (Some(cur), Some(mu), Some(sd)) =
                    (s.get_mut(..ds), mean.get_mut(..ds), std.get_mut(..ds))
                else {
                    break;
                };
                self.model.predict(cur, action, mu, sd);
                // Without hallucinated controls (greedy, sampled) η is 0, which only optimism would read.
                let etas = eta.iter().copied().chain(core::iter::repeat(0.0));
                for ((next, (&m, &sg)), e) in cur.iter_mut().zip(mu.iter().zip(sd.iter())).zip(etas)
                {
                    *next = self.mode.next_state(m, sg, e, &mut self.rng);
                }
                total += self.task.reward(cur, action);
                if self.task.terminated(cur) {
                    break;
                }
            }
            *ret = total;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::icem::Objective;

    /// x' = x + a (1-D), std 0.5 wherever x > 0, else 0.
    struct Line {
        std: f32,
    }

    impl DynamicsModel for Line {
        fn predict(&mut self, obs: &[f32], a: &[f32], mean: &mut [f32], std: &mut [f32]) {
            for k in 0..obs.len() {
                mean[k] = obs[k] + a.first().copied().unwrap_or(0.0);
                std[k] = self.std;
            }
        }
    }

    fn rets(model: &mut Line, mode: Exploration, seqs: &[f32], dim: usize) -> Vec<f32> {
        let start = [1.0, 0.0, 0.0];
        let n = seqs.len() / (3 * dim);
        let mut obj = ModelObjective::new(model, &start, 1, Task::pendulum(false), mode).unwrap();
        let mut out = vec![0.0; n];
        obj.returns(seqs, n, 3, dim, &mut out);
        out
    }

    #[test]
    fn optimism_with_zero_std_equals_greedy() {
        // Sequences of (action, η0, η1, η2) × 3 steps.
        let seqs: Vec<f32> = (0..24).map(|k| ((k * 7 % 11) as f32 - 5.0) / 6.0).collect();
        let greedy = rets(
            &mut Line { std: 0.0 },
            Exploration::Greedy,
            &seqs_greedy(&seqs),
            1,
        );
        let opt = rets(
            &mut Line { std: 0.0 },
            Exploration::Optimistic { beta: 2.0 },
            &seqs,
            4,
        );
        assert_eq!(greedy, opt);
        // With uncertainty, optimism can only help at its best η (here it changes the return).
        let opt_unsure = rets(
            &mut Line { std: 0.5 },
            Exploration::Optimistic { beta: 2.0 },
            &seqs,
            4,
        );
        assert_ne!(opt, opt_unsure);
    }

    /// The action part of 4-dimensional plan steps.
    fn seqs_greedy(seqs: &[f32]) -> Vec<f32> {
        seqs.chunks(4).map(|c| c[0]).collect()
    }

    #[test]
    fn rewards_follow_the_imagined_states() {
        // Pendulum observation [cos θ, sin θ, ω]; the toy model adds the action to every component.
        let r = rets(
            &mut Line { std: 0.0 },
            Exploration::Greedy,
            &[0.0, 0.0, 0.0],
            1,
        );
        assert_eq!(r, [0.0]);
        // One step of +0.1 then zeros: the state stays at (1.1, 0.1, 0.1).
        let r = rets(
            &mut Line { std: 0.0 },
            Exploration::Greedy,
            &[0.1, 0.0, 0.0],
            1,
        );
        let s = [1.1f32, 0.1, 0.1];
        let one = Task::pendulum(false).reward(&s, &[0.1]);
        let zero = Task::pendulum(false).reward(&s, &[0.0]);
        assert!((r[0] - (one + 2.0 * zero)).abs() < 1e-6);
        // Sampled: seeded, and different from the mean.
        let a = rets(
            &mut Line { std: 0.3 },
            Exploration::Sampled { seed: 4 },
            &[0.1, 0.0, 0.0],
            1,
        );
        let b = rets(
            &mut Line { std: 0.3 },
            Exploration::Sampled { seed: 4 },
            &[0.1, 0.0, 0.0],
            1,
        );
        assert_eq!(a, b);
        assert_ne!(a, r);
    }
}

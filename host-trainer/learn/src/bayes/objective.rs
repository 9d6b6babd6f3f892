//! The posterior as a batched iCEM planning objective: all sequences advance one step at a time, every
//! particle's network evaluated on the whole batch at once; the next state is the mean, the optimistic
//! `μ + β·η⊙σ` (H-UCRL) or a draw from `N(μ, σ²)` (PETS-DS), as [`Exploration`] says.

use pacoh_core::control::icem::Objective;
use pacoh_core::control::planning::Exploration;
use pacoh_core::control::reward::Task as RewardTask;

use crate::bayes::bnn::Posterior;

/// The posterior as a batched planning objective: all sequences advance one step at a time, every
/// particle's network evaluated on the whole batch at once.
pub struct PosteriorObjective<'a> {
    post: &'a Posterior,
    start: Vec<f32>,
    action_dim: usize,
    task: RewardTask,
    mode: Exploration,
    rng: pacoh_core::control::rng::SplitMix64,
}

impl<'a> PosteriorObjective<'a> {
    /// Planning from `start` with the posterior `post`, `action_dim` true actions, `task`'s reward, and the
    /// exploration `mode`.
    pub fn new(
        post: &'a Posterior,
        start: &[f32],
        action_dim: usize,
        task: RewardTask,
        mode: Exploration,
        seed: u64,
    ) -> Self {
        Self {
            post,
            start: start.to_vec(),
            action_dim,
            task,
            mode,
            rng: pacoh_core::control::rng::SplitMix64::new(seed),
        }
    }
}

impl Objective for PosteriorObjective<'_> {
    fn returns(&mut self, seqs: &[f32], n: usize, h: usize, dim: usize, out: &mut [f32]) {
        let ds = self.start.len();
        let da = self.action_dim;
        let mut s: Vec<f32> = (0..n).flat_map(|_| self.start.iter().copied()).collect();
        let mut actions = vec![0.0f32; n * da];
        let (mut mean, mut std) = (vec![0.0f32; n * ds], vec![0.0f32; n * ds]);
        let mut alive = vec![true; n];
        out.iter_mut().take(n).for_each(|r| *r = 0.0);
        for t in 0..h {
            let step = |i: usize| &seqs[(i * h + t) * dim..(i * h + t + 1) * dim];
            for (i, a) in actions.chunks_exact_mut(da).enumerate() {
                a.copy_from_slice(&step(i)[..da]);
            }
            self.post
                .next_state_moments(&s, &actions, n, &mut mean, &mut std);
            for i in 0..n {
                let (action, eta) = step(i).split_at(da);
                let next = &mut s[i * ds..(i + 1) * ds];
                for (k, nk) in next.iter_mut().enumerate() {
                    let e = eta.get(k).copied().unwrap_or(0.0);
                    *nk = self
                        .mode
                        .next_state(mean[i * ds + k], std[i * ds + k], e, &mut self.rng);
                }
                if alive[i] {
                    out[i] += self.task.reward(next, action);
                    alive[i] = !self.task.terminated(next);
                }
            }
        }
    }
}

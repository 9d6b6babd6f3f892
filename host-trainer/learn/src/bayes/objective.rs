//! The posterior as a batched iCEM planning objective: all sequences advance one step at a time through
//! the packed particles ([`Ensemble`]); the next state is the mean, the optimistic `μ + β·η⊙σ` (H-UCRL)
//! or a draw from `N(μ, σ²)` (PETS-DS), as [`Exploration`] says.
//!
//! The packed layers add the products in the order of the training's forward pass (bias first, then the
//! inputs in order, one fused multiply-add each), so the moments are the same bits as
//! `net::forward` gives.
//!
//! The population of a batch is split over rayon's threads in whole panels, each thread rolling its
//! sequences out over the whole horizon (one synchronisation per batch, not per step). The sampled mode
//! takes its draws from one stream in the order of a sequential rollout (step, then sequence, then state
//! component), each thread jumping to its draws' positions ([`SplitMix64::advanced`]), so the returns are
//! the same bits on any number of threads, and the same as one sequence after the other.

use pacoh_core::control::icem::Objective;
use pacoh_core::control::planning::Exploration;
use pacoh_core::control::reward::Task as RewardTask;
use pacoh_core::control::rng::SplitMix64;
use rayon::prelude::*;

use crate::bayes::bnn::Posterior;
use crate::bayes::ensemble::{Ensemble, Workspace, chunk_points};

/// The posterior as a batched planning objective (see the module docs).
pub struct PosteriorObjective {
    ens: Ensemble,
    start: Vec<f32>,
    task: RewardTask,
    mode: Exploration,
    rng: SplitMix64,
    /// One thread's buffers per chunk of the population, kept between batches.
    chunks: Vec<Chunk>,
    /// Points per chunk the buffers were made for.
    per: usize,
}

/// One thread's share of a batch: its sequences' states, the model step's buffers, and the ensemble's
/// workspace.
struct Chunk {
    ws: Workspace,
    states: Vec<f32>,
    actions: Vec<f32>,
    mean: Vec<f32>,
    std: Vec<f32>,
    alive: Vec<bool>,
}

/// What every chunk of one batch shares.
struct Batch<'a> {
    ens: &'a Ensemble,
    start: &'a [f32],
    task: RewardTask,
    mode: Exploration,
    /// The sampled mode's stream at the batch's first draw.
    rng: SplitMix64,
    /// Sequences in the batch (the draws' stride per step).
    n: usize,
    seqs: &'a [f32],
    h: usize,
    dim: usize,
}

impl PosteriorObjective {
    /// Planning from `start` with the posterior `post` (packed here, once), `action_dim` true actions,
    /// `task`'s reward, and the exploration `mode`; `seed` seeds the sampled mode's draws.
    ///
    /// # Panics
    /// If `action_dim` or `start`'s length disagrees with the posterior's network shape.
    pub fn new(
        post: &Posterior,
        start: &[f32],
        action_dim: usize,
        task: RewardTask,
        mode: Exploration,
        seed: u64,
    ) -> Self {
        let ens = post.ensemble();
        assert!(
            ens.action_dim() == action_dim && ens.state_dim() == start.len(),
            "PosteriorObjective: {} states and {action_dim} actions for a model of {} and {}",
            start.len(),
            ens.state_dim(),
            ens.action_dim()
        );
        Self {
            ens,
            start: start.to_vec(),
            task,
            mode,
            rng: SplitMix64::new(seed),
            chunks: Vec::new(),
            per: 0,
        }
    }
}

impl Chunk {
    fn new(ens: &Ensemble, n: usize) -> Self {
        let (ds, da) = (ens.state_dim(), ens.action_dim());
        Self {
            ws: ens.workspace(),
            states: vec![0.0; n * ds],
            actions: vec![0.0; n * da],
            mean: vec![0.0; n * ds],
            std: vec![0.0; n * ds],
            alive: vec![true; n],
        }
    }

    /// The returns of sequences `i0..i0 + out.len()` of the batch.
    fn run(&mut self, b: &Batch<'_>, i0: usize, out: &mut [f32]) {
        let (ds, da) = (b.ens.state_dim(), b.ens.action_dim());
        let n = out.len();
        let (h, dim) = (b.h, b.dim);
        for s in self.states.chunks_exact_mut(ds).take(n) {
            s.copy_from_slice(b.start);
        }
        self.alive[..n].fill(true);
        out.fill(0.0);
        // the stream's position of a draw: two uniforms per normal (Box–Muller)
        let draw = |t: usize, i: usize, k: usize| {
            b.rng.advanced((2 * ((t * b.n + i0 + i) * ds + k)) as u64)
        };
        for t in 0..h {
            let step = |i: usize| &b.seqs[((i0 + i) * h + t) * dim..((i0 + i) * h + t + 1) * dim];
            for (i, a) in self.actions.chunks_exact_mut(da).take(n).enumerate() {
                a.copy_from_slice(&step(i)[..da]);
            }
            b.ens.next_state_moments(
                &mut self.ws,
                &self.states,
                &self.actions,
                n,
                &mut self.mean,
                &mut self.std,
            );
            for (i, ret) in out.iter_mut().enumerate() {
                let (action, eta) = step(i).split_at(da);
                let next = &mut self.states[i * ds..(i + 1) * ds];
                for (k, nk) in next.iter_mut().enumerate() {
                    let e = eta.get(k).copied().unwrap_or(0.0);
                    let (m, sd) = (self.mean[i * ds + k], self.std[i * ds + k]);
                    *nk = b.mode.next_state(m, sd, e, &mut draw(t, i, k));
                }
                if self.alive[i] {
                    *ret += b.task.reward(next, action);
                    self.alive[i] = !b.task.terminated(next);
                }
            }
        }
    }
}

impl Objective for PosteriorObjective {
    fn returns(&mut self, seqs: &[f32], n: usize, h: usize, dim: usize, out: &mut [f32]) {
        if n == 0 {
            return;
        }
        let per = chunk_points(n, rayon::current_num_threads());
        let chunks = n.div_ceil(per);
        if per != self.per || self.chunks.len() < chunks {
            self.chunks = (0..chunks).map(|_| Chunk::new(&self.ens, per)).collect();
            self.per = per;
        }
        let batch = Batch {
            ens: &self.ens,
            start: &self.start,
            task: self.task,
            mode: self.mode,
            rng: self.rng.clone(),
            n,
            seqs,
            h,
            dim,
        };
        if matches!(self.mode, Exploration::Sampled { .. }) {
            let ds = self.ens.state_dim();
            self.rng = self.rng.advanced((2 * h * n * ds) as u64);
        }
        out[..n]
            .par_chunks_mut(per)
            .zip(self.chunks.par_iter_mut())
            .enumerate()
            .for_each(|(c, (out, chunk))| chunk.run(&batch, c * per, out));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bayes::bnn::{PosteriorConfig, fixed_prior_init};
    use crate::numerics::net::MlpShape;
    use pacoh_core::{Activation, NormStats, Target};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn car_posterior() -> Posterior {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let shape = MlpShape {
            input_dim: 8,
            hidden: vec![32, 32],
            output_dim: 6,
            activation: Activation::Tanh,
        };
        Posterior {
            particles: fixed_prior_init(&shape, &PosteriorConfig::default(), 9, &mut rng),
            shape,
            norm: NormStats::identity(8, 6),
            target: Target::Delta,
        }
    }

    /// Every mode's returns, on one thread or three, and against a sequence-by-sequence rollout through
    /// the posterior's own next-state moments.
    #[test]
    fn returns_match_a_sequential_rollout_and_ignore_the_thread_count() {
        let post = car_posterior();
        let start = [-1.0f32, -1.4, 1.5, 0.1, 0.0, 0.0];
        let (n, h) = (37, 6);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for mode in [
            Exploration::Greedy,
            Exploration::Optimistic { beta: 1.0 },
            Exploration::Sampled { seed: 0 },
        ] {
            let dim = mode.plan_dim(2, 6);
            let seqs: Vec<f32> = (0..n * h * dim)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let run = |threads: usize| {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let mut obj =
                    PosteriorObjective::new(&post, &start, 2, RewardTask::car_parking(), mode, 8);
                let mut out = vec![0.0f32; n];
                pool.install(|| {
                    obj.returns(&seqs, n, h, dim, &mut out);
                    // a second batch from the same objective reuses its buffers
                    obj.returns(&seqs, n, h, dim, &mut out);
                });
                out
            };
            let one = run(1);
            assert_eq!(one, run(3), "{mode:?}");
            // the sequential reference: one sequence at a time through the posterior, the sampled
            // mode's draws taken from one stream in the order step, sequence, component (of the second
            // batch: the first took 2·h·n·6 draws)
            let second = SplitMix64::new(8).advanced((2 * h * n * 6) as u64);
            for i in [0usize, 16, 36] {
                let mut s = start.to_vec();
                let mut ret = 0.0f32;
                let mut alive = true;
                let task = RewardTask::car_parking();
                for t in 0..h {
                    let st = &seqs[(i * h + t) * dim..(i * h + t + 1) * dim];
                    let (a, eta) = st.split_at(2);
                    let (mut mean, mut std) = ([0.0f32; 6], [0.0f32; 6]);
                    post.next_state_moments(&s, a, 1, &mut mean, &mut std);
                    for k in 0..6 {
                        let e = eta.get(k).copied().unwrap_or(0.0);
                        let mut at = second.advanced((2 * ((t * n + i) * 6 + k)) as u64);
                        s[k] = mode.next_state(mean[k], std[k], e, &mut at);
                    }
                    if alive {
                        ret += task.reward(&s, a);
                        alive = !task.terminated(&s);
                    }
                }
                assert_eq!(ret, one[i], "{mode:?} sequence {i}");
            }
        }
    }
}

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
use crate::model::ensemble::{Ensemble, EnsembleBlockScratch, EnsembleScratch, Prediction};
use crate::model::quant::{DualMac, Portable, QuantEnsemble};

/// A dynamics model: the next observation's predictive mean and epistemic std. Predictions must be pure:
/// the same query gives the same answer whatever was asked before (the planner asks its queries time step
/// by time step across several sequences, not sequence by sequence).
pub trait DynamicsModel {
    /// Writes the mean and epistemic std of the observation after `action` from `obs`.
    fn predict(&mut self, obs: &[f32], action: &[f32], mean: &mut [f32], std: &mut [f32]);

    /// [`DynamicsModel::predict`] for several queries at once: row `r` of `mean` and `std` (its first
    /// `queries[r].obs.len()` values) for `queries[r]`. Must give what `predict` gives for each query; a
    /// model that evaluates several inputs faster together (the ensemble, [`EnsembleModel`]) overrides it.
    /// The default predicts one query at a time.
    fn predict_many(
        &mut self,
        queries: &[Query<'_>],
        mean: &mut [[f32; MAX_OBS]],
        std: &mut [[f32; MAX_OBS]],
    ) {
        for (q, (m, s)) in queries.iter().zip(mean.iter_mut().zip(std.iter_mut())) {
            let n = q.obs.len();
            if let (Some(m), Some(s)) = (m.get_mut(..n), s.get_mut(..n)) {
                self.predict(q.obs, q.action, m, s);
            }
        }
    }
}

/// One query of [`DynamicsModel::predict_many`]: an observation and the action taken from it.
#[derive(Clone, Copy, Debug)]
pub struct Query<'q> {
    /// The observation.
    pub obs: &'q [f32],
    /// The action.
    pub action: &'q [f32],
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
    block: Block,
    /// Forward passes made (for instruction counts per forward): one per input, whatever the block.
    pub forwards: u32,
}

/// How many inputs [`EnsembleModel::predict_many`] evaluates together ([`Ensemble::predict_block`]): the
/// results are the same bits for every choice, only the speed differs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Block {
    /// One input at a time ([`Ensemble::predict`]).
    One,
    /// Two at a time.
    Two,
    /// Four at a time (the default: the fewest loads per multiply-add on the Cortex-M4F).
    #[default]
    Four,
}

impl Block {
    /// Every block size, smallest first.
    pub const ALL: [Block; 3] = [Block::One, Block::Two, Block::Four];

    /// Inputs per block.
    pub const fn size(self) -> usize {
        match self {
            Block::One => 1,
            Block::Two => 2,
            Block::Four => 4,
        }
    }
}

impl<'e, 'a, const IN: usize, const OUT: usize, const H: usize, const D: usize, const P: usize>
    EnsembleModel<'e, 'a, IN, OUT, H, D, P>
{
    /// Wraps `ensemble`, evaluating queries in blocks of [`Block::default`].
    pub fn new(ensemble: &'e Ensemble<'a, IN, OUT, H, D, P>) -> Self {
        Self {
            ensemble,
            scratch: EnsembleScratch::new(),
            pred: Prediction::default(),
            block: Block::default(),
            forwards: 0,
        }
    }

    /// The model evaluating [`DynamicsModel::predict_many`]'s queries in blocks of `block` (the same
    /// results, at another speed).
    pub fn with_block(mut self, block: Block) -> Self {
        self.block = block;
        self
    }

    /// One query through [`Ensemble::predict`]: `mean` and `std` as far as they reach.
    fn one(&mut self, obs: &[f32], action: &[f32], mean: &mut [f32], std: &mut [f32]) {
        let mut x = [0.0f32; IN];
        fill_input::<IN, OUT>(&mut x, obs, action);
        self.ensemble.predict(&x, &mut self.scratch, &mut self.pred);
        copy_prediction(&self.pred, mean, std);
    }

    /// `B` queries through one [`Ensemble::predict_block`].
    fn block_of<const B: usize>(
        &mut self,
        queries: &[Query<'_>],
        mean: &mut [[f32; MAX_OBS]],
        std: &mut [[f32; MAX_OBS]],
    ) {
        let mut x = [[0.0f32; IN]; B];
        for (xb, q) in x.iter_mut().zip(queries) {
            fill_input::<IN, OUT>(xb, q.obs, q.action);
        }
        let mut preds = [Prediction::default(); B];
        let mut scratch = EnsembleBlockScratch::<IN, OUT, H, P, B>::new();
        self.ensemble.predict_block(&x, &mut scratch, &mut preds);
        for ((p, m), s) in preds.iter().zip(mean.iter_mut()).zip(std.iter_mut()) {
            copy_prediction(p, m, s);
        }
    }
}

/// A prediction's mean and epistemic std into `mean` and `std`, as far as they reach.
fn copy_prediction<const OUT: usize>(p: &Prediction<OUT>, mean: &mut [f32], std: &mut [f32]) {
    mean.iter_mut().zip(&p.mean).for_each(|(d, v)| *d = *v);
    std.iter_mut()
        .zip(&p.epistemic_std)
        .for_each(|(d, v)| *d = *v);
}

/// The integer copy of an ensemble ([`QuantEnsemble`]) as a [`DynamicsModel`], its multiply-adds by the
/// kernel `K`: the input and outputs of [`EnsembleModel`], one query at a time.
pub struct QuantModel<
    'e,
    'a,
    const IN: usize,
    const OUT: usize,
    const H: usize,
    const D: usize,
    const P: usize,
    K = Portable,
> {
    ensemble: &'e QuantEnsemble<'a, IN, OUT, H, D, P>,
    particles: [[f32; OUT]; P],
    pred: Prediction<OUT>,
    kernel: core::marker::PhantomData<K>,
    /// Forward passes made.
    pub forwards: u32,
}

impl<'e, 'a, const IN: usize, const OUT: usize, const H: usize, const D: usize, const P: usize, K>
    QuantModel<'e, 'a, IN, OUT, H, D, P, K>
{
    /// Wraps `ensemble`.
    pub fn new(ensemble: &'e QuantEnsemble<'a, IN, OUT, H, D, P>) -> Self {
        Self {
            ensemble,
            particles: [[0.0; OUT]; P],
            pred: Prediction::default(),
            kernel: core::marker::PhantomData,
            forwards: 0,
        }
    }
}

impl<const IN: usize, const OUT: usize, const H: usize, const D: usize, const P: usize, K: DualMac>
    DynamicsModel for QuantModel<'_, '_, IN, OUT, H, D, P, K>
{
    fn predict(&mut self, obs: &[f32], action: &[f32], mean: &mut [f32], std: &mut [f32]) {
        let mut x = [0.0f32; IN];
        fill_input::<IN, OUT>(&mut x, obs, action);
        self.ensemble
            .predict::<K>(&x, &mut self.particles, &mut self.pred);
        copy_prediction(&self.pred, mean, std);
        self.forwards = self.forwards.wrapping_add(1);
    }
}

/// The ensemble input `[observation (its first OUT values) | action]`.
fn fill_input<const IN: usize, const OUT: usize>(x: &mut [f32; IN], obs: &[f32], action: &[f32]) {
    for (d, v) in x.iter_mut().zip(obs.iter().take(OUT).chain(action)) {
        *d = *v;
    }
}

impl<const IN: usize, const OUT: usize, const H: usize, const D: usize, const P: usize>
    DynamicsModel for EnsembleModel<'_, '_, IN, OUT, H, D, P>
{
    fn predict(&mut self, obs: &[f32], action: &[f32], mean: &mut [f32], std: &mut [f32]) {
        self.one(obs, action, mean, std);
        self.forwards = self.forwards.wrapping_add(1);
    }

    fn predict_many(
        &mut self,
        queries: &[Query<'_>],
        mean: &mut [[f32; MAX_OBS]],
        std: &mut [[f32; MAX_OBS]],
    ) {
        let (mut q, mut m, mut s) = (queries, mean, std);
        // Blocks of the configured size, then smaller ones for the rest.
        while !q.is_empty() {
            let b = match self.block {
                Block::Four if q.len() >= 4 => 4,
                Block::Four | Block::Two if q.len() >= 2 => 2,
                _ => 1,
            };
            let (Some((qb, qr)), Some((mb, mr)), Some((sb, sr))) = (
                q.split_at_checked(b),
                m.split_at_mut_checked(b),
                s.split_at_mut_checked(b),
            ) else {
                return;
            };
            match b {
                4 => self.block_of::<4>(qb, mb, sb),
                2 => self.block_of::<2>(qb, mb, sb),
                _ => {
                    if let (Some(q1), Some(m1), Some(s1)) =
                        (qb.first(), mb.first_mut(), sb.first_mut())
                    {
                        self.one(q1.obs, q1.action, m1, s1);
                    }
                }
            }
            self.forwards = self.forwards.wrapping_add(b as u32);
            (q, m, s) = (qr, mr, sr);
        }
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

/// Sequences [`ModelObjective`] steps together (greedy and optimistic modes): their queries of one time step
/// go to [`DynamicsModel::predict_many`] at once.
const MEMBERS: usize = 8;

impl<M: DynamicsModel + ?Sized> ModelObjective<'_, M> {
    /// One sequence at a time (the sampled mode, whose noise is drawn sequence by sequence in order).
    fn returns_one_by_one(
        &mut self,
        seqs: &[f32],
        n: usize,
        horizon: usize,
        dim: usize,
        out: &mut [f32],
    ) {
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
                total += self.step(cur, mu, sd, action, eta);
                if self.task.terminated(cur) {
                    break;
                }
            }
            *ret = total;
        }
    }

    /// [`MEMBERS`] sequences at a time, their model queries of each time step together. Each sequence's
    /// arithmetic is the one-by-one order's, so the returns are the same bits.
    fn returns_together(
        &mut self,
        seqs: &[f32],
        n: usize,
        horizon: usize,
        dim: usize,
        out: &mut [f32],
    ) {
        let ds = self.start.len();
        let da = self.action_dim.min(dim);
        let seq_len = horizon * dim;
        // A sequence `seqs` does not hold is empty: it earns nothing, as in the one-by-one order.
        let sequences = (0..).map(|i: usize| seqs.get(i * seq_len..).unwrap_or(&[]));
        let mut rest = out.iter_mut().take(n).zip(sequences);
        loop {
            // The next group of up to MEMBERS sequences (returns and their action sequences).
            let mut group: [Option<(&mut f32, &[f32])>; MEMBERS] = Default::default();
            let mut count = 0;
            for (slot, m) in group.iter_mut().zip(rest.by_ref()) {
                *slot = Some(m);
                count += 1;
            }
            if count == 0 {
                return;
            }
            let mut states = [[0.0f32; MAX_OBS]; MEMBERS];
            let mut totals = [0.0f32; MEMBERS];
            let mut alive = [false; MEMBERS];
            for ((st, a), g) in states.iter_mut().zip(alive.iter_mut()).zip(&group) {
                st.iter_mut().zip(&self.start).for_each(|(d, v)| *d = *v);
                *a = g.is_some();
            }
            let mut mean = [[0.0f32; MAX_OBS]; MEMBERS];
            let mut std = [[0.0f32; MAX_OBS]; MEMBERS];
            for t in 0..horizon {
                // The queries of the live sequences, in sequence order, and whose they are.
                let mut who = [0usize; MEMBERS];
                let mut steps: [&[f32]; MEMBERS] = [&[]; MEMBERS];
                let mut live = 0;
                for (k, (g, a)) in group.iter().zip(alive.iter_mut()).enumerate() {
                    if !*a {
                        continue;
                    }
                    match g
                        .as_ref()
                        .and_then(|(_, seq)| seq.get(t * dim..(t + 1) * dim))
                    {
                        Some(step) => {
                            if let (Some(w), Some(sl)) = (who.get_mut(live), steps.get_mut(live)) {
                                *w = k;
                                *sl = step;
                                live += 1;
                            }
                        }
                        None => *a = false,
                    }
                }
                if live == 0 {
                    break;
                }
                {
                    let mut queries = [Query {
                        obs: &[],
                        action: &[],
                    }; MEMBERS];
                    for ((q, &k), step) in queries.iter_mut().zip(&who).zip(&steps).take(live) {
                        let obs = states.get(k).and_then(|st| st.get(..ds)).unwrap_or(&[]);
                        *q = Query {
                            obs,
                            action: step.get(..da).unwrap_or(step),
                        };
                    }
                    let queries = queries.get(..live).unwrap_or(&[]);
                    self.model.predict_many(queries, &mut mean, &mut std);
                }
                for ((&k, step), (mu, sd)) in
                    who.iter().zip(&steps).zip(mean.iter().zip(&std)).take(live)
                {
                    let (action, eta) = step.split_at(da.min(step.len()));
                    let (Some(st), Some(total), Some(a)) =
                        (states.get_mut(k), totals.get_mut(k), alive.get_mut(k))
                    else {
                        continue;
                    };
                    let (Some(cur), Some(mu), Some(sd)) =
                        (st.get_mut(..ds), mu.get(..ds), sd.get(..ds))
                    else {
                        continue;
                    };
                    *total += self.step(cur, mu, sd, action, eta);
                    if self.task.terminated(cur) {
                        *a = false;
                    }
                }
            }
            for (g, total) in group.iter_mut().zip(totals) {
                if let Some((ret, _)) = g {
                    **ret = total;
                }
            }
        }
    }

    /// The imagined next state into `cur` from the model's `mu` and `sd` (η from `eta`, zeros beyond it);
    /// the step's reward.
    fn step(
        &mut self,
        cur: &mut [f32],
        mu: &[f32],
        sd: &[f32],
        action: &[f32],
        eta: &[f32],
    ) -> f32 {
        // Without hallucinated controls (greedy, sampled) η is 0, which only optimism would read.
        let etas = eta.iter().copied().chain(core::iter::repeat(0.0));
        for ((next, (&m, &sg)), e) in cur.iter_mut().zip(mu.iter().zip(sd.iter())).zip(etas) {
            *next = self.mode.next_state(m, sg, e, &mut self.rng);
        }
        self.task.reward(cur, action)
    }
}

impl<M: DynamicsModel + ?Sized> crate::control::icem::Objective for ModelObjective<'_, M> {
    fn returns(&mut self, seqs: &[f32], n: usize, horizon: usize, dim: usize, out: &mut [f32]) {
        match self.mode {
            Exploration::Sampled { .. } => self.returns_one_by_one(seqs, n, horizon, dim, out),
            Exploration::Greedy | Exploration::Optimistic { .. } => {
                self.returns_together(seqs, n, horizon, dim, out)
            }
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

    /// A random 2×32 car ensemble (8 → 6, 9 particles, delta-state), its weights as bytes.
    fn car_weights() -> std::vec::Vec<u8> {
        let n = 9 * crate::model::mlp::mlp_params(8, 32, 2, 6);
        crate::model::testing::xorshift_bytes(n, 0x9e37_79b9, 1.0, 0)
    }

    #[test]
    fn planning_in_blocks_gives_the_one_by_one_returns_bit_for_bit() {
        use crate::model::arch::{Activation, Target};
        use crate::model::norm::{NormStats, Normalizer};
        use crate::model::weights::F32Slice;
        let w = car_weights();
        let norm = Normalizer::new(&NormStats::identity(8, 6)).unwrap();
        let ens = Ensemble::<8, 6, 32, 2, 9>::new(
            F32Slice::new(&w),
            None,
            Activation::Relu,
            Target::Delta,
            norm,
        )
        .unwrap();
        // 13 optimistic sequences (not a multiple of any block) of 10 steps × (2 actions + 6 η).
        let (n, horizon, dim) = (13, 10, 8);
        let seqs: std::vec::Vec<f32> = (0..n * horizon * dim)
            .map(|k| ((k * 37) % 101) as f32 / 50.0 - 1.0)
            .collect();
        let start = [-1.04f32, -1.42, 1.5707964, 0.0, 0.0, 0.0];
        for mode in [Exploration::Greedy, Exploration::Optimistic { beta: 0.5 }] {
            let mut one = EnsembleModel::new(&ens).with_block(Block::One);
            let mut want = std::vec![0.0f32; n];
            ModelObjective::new(&mut one, &start, 2, Task::car_parking(), mode)
                .unwrap()
                .returns_one_by_one(&seqs, n, horizon, dim, &mut want);
            // Some imagined car leaves the arena: termination is exercised.
            assert!((one.forwards as usize) < n * horizon, "{}", one.forwards);
            for block in Block::ALL {
                let mut model = EnsembleModel::new(&ens).with_block(block);
                let mut got = std::vec![0.0f32; n];
                ModelObjective::new(&mut model, &start, 2, Task::car_parking(), mode)
                    .unwrap()
                    .returns(&seqs, n, horizon, dim, &mut got);
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<std::vec::Vec<_>>();
                assert_eq!(bits(&want), bits(&got), "{mode:?} {block:?}");
                assert_eq!(one.forwards, model.forwards, "{mode:?} {block:?}");
            }
        }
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

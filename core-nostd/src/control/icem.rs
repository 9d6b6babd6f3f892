//! iCEM (Pinneri et al., CoRL 2020): the improved cross-entropy method for model-predictive control, in fixed
//! memory — the caller provides the storage ([`Icem::storage_len`] floats: a `Vec` on the host, an array on
//! the car), nothing is allocated.
//!
//! One [`Icem::plan`] call, at every control step:
//! 1. for each of `iterations` iterations, sample action sequences `clip(mean + std ⊙ noise)` with colored
//!    noise of exponent `noise_beta` along time ([`crate::control::noise`]); the population decays as
//!    `N_i = max(2·elites, ⌊N_{i−1}/γ⌋)`;
//! 2. the first sequences of the batch are replaced by reused elites: at iteration 0 a fraction
//!    `keep_fraction` of the previous control step's elites, shifted by one step (their last step repeats);
//!    at later iterations the same fraction of the previous iteration's elites; at the last iteration the
//!    final sequence is replaced by the mean itself;
//! 3. the objective scores every sequence (its return); the `elites` best update the sampling distribution,
//!    `mean ← (1−α)·mean(elites) + α·mean`, `std ← (1−α)·std(elites) + α·std` — the elites' **standard
//!    deviation** (the PACOH-RL reference multiplies its noise by the elites' covariance instead, see
//!    `reference/algorithm-anchors.md` §4 and §9; we do not copy that);
//! 4. the first action of the best sequence seen in this call is returned (not the mean), and the mean is
//!    shifted by one step for the next call (warm start; its last step repeats), the std reset to
//!    `init_std·(high − low)/2`.
//!
//! Differences from the reference, on purpose: reused elites and the mean *replace* sampled sequences
//! instead of being appended, so the batch never exceeds the population and the storage is fixed.
//!
//! Memory and errors: [`Icem::new`] checks the configuration and the storage once (a storage shorter than
//! [`Icem::storage_len`] is [`IcemError::Storage`]; every other setting has its own variant) and records
//! the storage's regions: the mean and the std (one sequence each), the population, its returns, the
//! elites and the best sequence. Each [`Icem::plan`] splits the storage into those named slices first and
//! then works on them with iterators and checked splits: no index is computed, no value is made up, and
//! nothing panics (the bounds are finite with `low < high`, so even clamping cannot). What `new` cannot
//! check is that `S` keeps its length: a storage whose `as_mut` later returns a shorter slice makes
//! [`Icem::plan`], [`Icem::mean`] and [`Icem::best`] return [`IcemError::Storage`] — never the case for a
//! `Vec`, an array, a boxed or a borrowed slice, which the planner owns.
//!
//! The planned dimensions may include H-UCRL's hallucinated controls η ∈ [−1, 1]^{d_s} after the true
//! actions: the bounds say so, and the [`Objective`] decides what they mean.
//!
//! ```
//! use pacoh_core::control::icem::{Icem, IcemConfig, Objective};
//! // Reward −Σ (a − 0.3)²: the best first action is 0.3.
//! struct Quadratic;
//! impl Objective for Quadratic {
//!     fn returns(&mut self, seqs: &[f32], n: usize, horizon: usize, dim: usize, out: &mut [f32]) {
//!         for (i, r) in out.iter_mut().enumerate().take(n) {
//!             let s = &seqs[i * horizon * dim..(i + 1) * horizon * dim];
//!             *r = -s.iter().map(|a| (a - 0.3) * (a - 0.3)).sum::<f32>();
//!         }
//!     }
//! }
//! let cfg = IcemConfig { horizon: 5, population: 64, elites: 8, iterations: 4, ..IcemConfig::default() };
//! let mut storage = vec![0.0f32; Icem::<Vec<f32>>::storage_len(&cfg, 1)];
//! let mut icem = Icem::new(cfg, &[-1.0], &[1.0], 7, storage).unwrap();
//! let mut a = [0.0f32];
//! icem.plan(&mut Quadratic, &mut a).unwrap();
//! assert!((a[0] - 0.3).abs() < 0.1);
//! ```

use core::num::NonZeroUsize;

use crate::control::noise::colored_noise;
use crate::control::rng::SplitMix64;

/// Most planned dimensions (true actions and hallucinated controls): 32 holds the optimistic planner of
/// the MuJoCo pusher (7 torques and 23 hallucinated controls).
pub const MAX_PLAN_DIM: usize = 32;
/// Largest population (sequences sampled at the first iteration): far above what any planner here uses,
/// low enough that the storage of the longest horizon and the most dimensions stays near 1 GB.
pub const MAX_POPULATION: usize = 1 << 16;

/// Most iterations per control step.
pub const MAX_ITERATIONS: usize = 100;

/// Longest horizon.
pub const MAX_HORIZON: usize = 128;
/// Most elites.
pub const MAX_ELITES: usize = 64;

/// iCEM's settings (defaults: the PACOH-RL reference's iCEM, with the car's horizon and population). As a
/// configuration file section, absent keys keep these defaults and unknown keys are refused.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IcemConfig {
    /// Planning horizon (steps).
    pub horizon: usize,
    /// Sequences sampled at the first iteration.
    pub population: usize,
    /// Elites kept per iteration.
    pub elites: usize,
    /// Iterations per control step.
    pub iterations: usize,
    /// Population decay factor γ (≥ 1).
    pub decay: f32,
    /// Low-pass weight α of the previous mean and std.
    pub alpha: f32,
    /// Initial std, as a fraction of half the action range.
    pub init_std: f32,
    /// Power-law exponent of the sampling noise along time.
    pub noise_beta: f32,
    /// Fraction of the elites reused (shifted at iteration 0, kept at later ones).
    pub keep_fraction: f32,
}

impl IcemConfig {
    /// Checks the configuration for `dim` planned dimensions, before any storage is allocated: horizon
    /// 1..=[`MAX_HORIZON`], 1..=[`MAX_ELITES`] elites, a population of at least twice the elites and at most
    /// [`MAX_POPULATION`], 1..=[`MAX_ITERATIONS`] iterations, 1..=[`MAX_PLAN_DIM`] dimensions, and the rates
    /// in range.
    pub fn check(&self, dim: usize) -> Result<(), IcemError> {
        if self.horizon == 0 || self.horizon > MAX_HORIZON {
            return Err(IcemError::Horizon);
        }
        if dim == 0 || dim > MAX_PLAN_DIM {
            return Err(IcemError::Bounds);
        }
        if self.elites == 0
            || self.elites > MAX_ELITES
            || self.population < 2 * self.elites
            || self.population > MAX_POPULATION
            || self.iterations == 0
            || self.iterations > MAX_ITERATIONS
        {
            return Err(IcemError::Population);
        }
        let unit = |v: f32| (0.0..=1.0).contains(&v);
        let valid = self.decay >= 1.0
            && self.decay.is_finite()
            && unit(self.alpha)
            && unit(self.keep_fraction)
            && self.init_std > 0.0
            && self.init_std.is_finite()
            && self.noise_beta.abs() <= crate::control::noise::MAX_BETA;
        if !valid {
            return Err(IcemError::Setting);
        }
        Ok(())
    }
}

impl Default for IcemConfig {
    fn default() -> Self {
        Self {
            horizon: 16,
            population: 100,
            elites: 10,
            iterations: 3,
            decay: 1.25,
            alpha: 0.1,
            init_std: 0.5,
            noise_beta: 2.0,
            keep_fraction: 0.3,
        }
    }
}

/// A configuration iCEM cannot run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum IcemError {
    /// Horizon 0 or above [`MAX_HORIZON`].
    Horizon,
    /// No planned dimension, more than [`MAX_PLAN_DIM`], or bounds of different lengths or with low ≥ high.
    Bounds,
    /// Elites 0 or above [`MAX_ELITES`], population below 2·elites, or no iteration.
    Population,
    /// Decay < 1, α or keep fraction outside [0, 1], a std ≤ 0, |noise β| > [`crate::control::noise::MAX_BETA`], or a
    /// non-finite setting.
    Setting,
    /// The storage is shorter than [`Icem::storage_len`] (or, after [`Icem::new`], no longer as long as
    /// it was).
    Storage,
}

impl core::fmt::Display for IcemError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            IcemError::Horizon => "iCEM horizon must be between 1 and 128",
            IcemError::Bounds => "iCEM action bounds must have 1 to 16 dimensions with low < high",
            IcemError::Population => {
                "iCEM needs 1 ≤ elites ≤ 64, 2·elites ≤ population ≤ 65536 and 1 ≤ iterations ≤ 100"
            }
            IcemError::Setting => {
                "iCEM decay must be ≥ 1, alpha and keep fraction in [0, 1], init std > 0"
            }
            IcemError::Storage => "iCEM storage too small",
        })
    }
}

impl core::error::Error for IcemError {}

/// What iCEM optimises: the return of each action sequence from the current state.
pub trait Objective {
    /// Writes into `out[i]` the return of sequence `i < n`; sequence `i` is
    /// `seqs[i·horizon·dim .. (i+1)·horizon·dim]`, step-major (`dim` values per step).
    fn returns(&mut self, seqs: &[f32], n: usize, horizon: usize, dim: usize, out: &mut [f32]);
}

/// The planner over storage `S` (`AsMut<[f32]>`).
#[derive(Clone, Debug)]
pub struct Icem<S> {
    cfg: IcemConfig,
    layout: Layout,
    low: [f32; MAX_PLAN_DIM],
    high: [f32; MAX_PLAN_DIM],
    rng: SplitMix64,
    storage: S,
    /// Elites of the previous control step are stored (for the shift).
    have_elites: bool,
}

/// What the steps of [`Icem::plan`] read besides the storage.
struct Planner<'p> {
    cfg: &'p IcemConfig,
    layout: &'p Layout,
    low: &'p [f32; MAX_PLAN_DIM],
    high: &'p [f32; MAX_PLAN_DIM],
}

/// What the steps of one [`Icem::plan`] call write besides the storage.
struct Work<'w> {
    rng: &'w mut SplitMix64,
    /// One dimension's noise along the horizon.
    noise: &'w mut [f32],
    /// The elites' `(index, return)`, best first (`elites` entries).
    top: &'w mut [(usize, f32)],
}

/// The sequences of one iteration.
#[derive(Clone, Copy, Debug)]
struct Batch {
    /// Sequences sampled.
    n: usize,
    /// Leading sequences replaced by reused elites.
    reuse: usize,
    /// The first iteration of the call (the reused elites are the previous step's, shifted).
    first: bool,
    /// The last iteration of the call (the last sequence is replaced by the mean).
    last: bool,
}

#[cfg(feature = "std")]
impl Icem<std::vec::Vec<f32>> {
    /// A planner with its storage allocated on the heap (host side): the configuration is checked before
    /// anything is allocated, so that a huge horizon or population is an error, not an abort.
    pub fn allocated(
        cfg: IcemConfig,
        low: &[f32],
        high: &[f32],
        seed: u64,
    ) -> Result<Self, IcemError> {
        cfg.check(low.len())?;
        let storage = std::vec![0.0; Self::storage_len(&cfg, low.len())];
        Self::new(cfg, low, high, seed, storage)
    }
}

impl<S: AsMut<[f32]> + AsRef<[f32]>> Icem<S> {
    /// Floats of storage needed for `cfg` with `dim` planned dimensions (`usize::MAX` if that overflows).
    pub fn storage_len(cfg: &IcemConfig, dim: usize) -> usize {
        let per_seq = cfg.population.saturating_add(cfg.elites).saturating_add(3);
        cfg.horizon
            .saturating_mul(dim)
            .saturating_mul(per_seq)
            .saturating_add(cfg.population)
    }

    /// A planner for actions within `[low, high]` (one bound per planned dimension), seeded.
    pub fn new(
        cfg: IcemConfig,
        low: &[f32],
        high: &[f32],
        seed: u64,
        storage: S,
    ) -> Result<Self, IcemError> {
        let dim = low.len();
        cfg.check(dim)?;
        if high.len() != dim
            || low
                .iter()
                .zip(high)
                .any(|(l, h)| l >= h || !l.is_finite() || !h.is_finite())
        {
            return Err(IcemError::Bounds);
        }
        // Sizes whose storage length would overflow are refused too.
        let layout = Layout::of(&cfg, dim)
            .filter(|l| l.len <= storage.as_ref().len())
            .ok_or(IcemError::Storage)?;
        let mut lo = [0.0; MAX_PLAN_DIM];
        let mut hi = [0.0; MAX_PLAN_DIM];
        copy(&mut lo, low);
        copy(&mut hi, high);
        let mut icem = Self {
            cfg,
            layout,
            low: lo,
            high: hi,
            rng: SplitMix64::new(seed),
            storage,
            have_elites: false,
        };
        icem.reset();
        Ok(icem)
    }

    /// The configuration.
    pub fn config(&self) -> &IcemConfig {
        &self.cfg
    }

    /// Planned dimensions.
    pub fn dim(&self) -> usize {
        self.layout.dim.get()
    }

    /// Re-seeds the sampling noise.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = SplitMix64::new(seed);
    }

    /// Forgets the warm start (new episode): mean at the middle of the bounds, std at its initial value. (A
    /// storage that lost its checked length is left alone here; [`Icem::plan`] refuses it.)
    pub fn reset(&mut self) {
        let (icem, parts, _, have_elites) = self.split();
        *have_elites = false;
        if let Some(parts) = parts {
            for step in parts.mean.chunks_exact_mut(icem.layout.dim.get()) {
                for (m, (l, h)) in step.iter_mut().zip(icem.low.iter().zip(icem.high)) {
                    *m = 0.5 * (l + h);
                }
            }
            reset_std(parts.std, &icem);
        }
    }

    /// The current sampling mean (`horizon × dim`, step-major); [`IcemError::Storage`] as for
    /// [`Icem::plan`].
    pub fn mean(&self) -> Result<&[f32], IcemError> {
        let range = self.layout.mean();
        self.storage.as_ref().get(range).ok_or(IcemError::Storage)
    }

    /// The best sequence of the last [`Icem::plan`] call; [`IcemError::Storage`] as for [`Icem::plan`].
    pub fn best(&self) -> Result<&[f32], IcemError> {
        let range = self.layout.best();
        self.storage.as_ref().get(range).ok_or(IcemError::Storage)
    }

    /// The planner's parts: its settings, the storage's regions (`None` if the storage lost the length
    /// checked by [`Icem::new`]), the noise generator and the warm-start flag.
    fn split(&mut self) -> (Planner<'_>, Option<Parts<'_>>, &mut SplitMix64, &mut bool) {
        let planner = Planner {
            cfg: &self.cfg,
            layout: &self.layout,
            low: &self.low,
            high: &self.high,
        };
        let parts = self.layout.split(self.storage.as_mut());
        (planner, parts, &mut self.rng, &mut self.have_elites)
    }

    /// Plans one control step: writes the first action of the best sequence into `action` (its first
    /// `min(action.len(), dim)` values) and returns that sequence's return. The only error is
    /// [`IcemError::Storage`], for a storage that no longer has the length [`Icem::new`] checked (never
    /// for a `Vec`, an array, a boxed or a borrowed slice).
    pub fn plan<O: Objective + ?Sized>(
        &mut self,
        objective: &mut O,
        action: &mut [f32],
    ) -> Result<f32, IcemError> {
        let mut noise = [0.0f32; MAX_HORIZON];
        let mut top = [(0usize, f32::NEG_INFINITY); MAX_ELITES];
        let (icem, parts, rng, have_elites) = self.split();
        let cfg = *icem.cfg;
        // The horizon and the elites were checked against these capacities by `new`.
        let (Some(noise), Some(top), Some(mut parts)) = (
            noise.get_mut(..cfg.horizon),
            top.get_mut(..cfg.elites),
            parts,
        ) else {
            return Err(IcemError::Storage);
        };
        let mut work = Work { rng, noise, top };
        let keep = ((cfg.elites as f32) * cfg.keep_fraction) as usize;
        let mut best_ret = f32::NEG_INFINITY;
        let mut n = cfg.population;
        for it in 0..cfg.iterations {
            if it > 0 {
                n = ((n as f32 / cfg.decay) as usize).max(2 * cfg.elites);
            }
            let reuse = if it > 0 || *have_elites {
                keep.min(n)
            } else {
                0
            };
            let batch = Batch {
                n,
                reuse,
                first: it == 0,
                last: it + 1 == cfg.iterations,
            };
            best_ret = parts.iteration(objective, &icem, &mut work, batch, best_ret)?;
        }
        *have_elites = true;
        let dim = icem.layout.dim;
        for (a, b) in action.iter_mut().zip(parts.best.iter()).take(dim.get()) {
            *a = *b;
        }
        // Warm start: shift the mean by one step, repeat its last step; reset the std.
        shift_one_step(parts.mean, dim);
        reset_std(parts.std, &icem);
        Ok(best_ret)
    }
}

/// The std at its initial value, `init_std · (high − low)/2` per dimension.
fn reset_std(std: &mut [f32], icem: &Planner<'_>) {
    let s0 = icem.cfg.init_std;
    for step in std.chunks_exact_mut(icem.layout.dim.get()) {
        for (s, (l, h)) in step.iter_mut().zip(icem.low.iter().zip(icem.high)) {
            *s = s0 * 0.5 * (h - l);
        }
    }
}

/// The regions of the storage, back to back: mean, std (one sequence each), the population (`population`
/// sequences), their returns (`population` values), the elites (`elites` sequences), the best sequence.
/// Only [`Layout::of`] makes one, with every length computed without overflow.
#[derive(Clone, Copy, Debug)]
struct Layout {
    /// Planned dimensions (values per step).
    dim: NonZeroUsize,
    /// Values per sequence (`horizon × dim`).
    seq: NonZeroUsize,
    /// Values of the population region.
    pop: usize,
    /// Values of the returns region (the population size).
    ret: usize,
    /// Values of the elites region.
    elites: usize,
    /// Values of the whole storage.
    len: usize,
}

/// The storage split into its regions, each exactly as long as [`Layout`] says.
struct Parts<'s> {
    mean: &'s mut [f32],
    std: &'s mut [f32],
    pop: &'s mut [f32],
    ret: &'s mut [f32],
    elites: &'s mut [f32],
    best: &'s mut [f32],
}

impl Layout {
    /// The regions for `cfg` with `dim` planned dimensions; `None` if a size is 0 or a length overflows.
    fn of(cfg: &IcemConfig, dim: usize) -> Option<Self> {
        let dim = NonZeroUsize::new(dim)?;
        let seq = NonZeroUsize::new(cfg.horizon.checked_mul(dim.get())?)?;
        let pop = cfg.population.checked_mul(seq.get())?;
        let elites = cfg.elites.checked_mul(seq.get())?;
        let len = pop
            .checked_add(cfg.population)?
            .checked_add(elites)?
            .checked_add(seq.get().checked_mul(3)?)?;
        Some(Self {
            dim,
            seq,
            pop,
            ret: cfg.population,
            elites,
            len,
        })
    }

    /// Splits `st` into its regions; `None` if it is shorter than [`Layout::len`].
    fn split<'s>(&self, st: &'s mut [f32]) -> Option<Parts<'s>> {
        let seq = self.seq.get();
        let (mean, rest) = st.split_at_mut_checked(seq)?;
        let (std, rest) = rest.split_at_mut_checked(seq)?;
        let (pop, rest) = rest.split_at_mut_checked(self.pop)?;
        let (ret, rest) = rest.split_at_mut_checked(self.ret)?;
        let (elites, rest) = rest.split_at_mut_checked(self.elites)?;
        let best = rest.get_mut(..seq)?;
        Some(Parts {
            mean,
            std,
            pop,
            ret,
            elites,
            best,
        })
    }

    /// Where the mean lies in the storage (the first region).
    fn mean(&self) -> core::ops::Range<usize> {
        0..self.seq.get()
    }

    /// Where the best sequence lies in the storage (the last region).
    fn best(&self) -> core::ops::Range<usize> {
        self.len - self.seq.get()..self.len
    }
}

/// `dst ← src`, value by value.
fn copy(dst: &mut [f32], src: &[f32]) {
    dst.iter_mut().zip(src).for_each(|(d, s)| *d = *s);
}

/// Shifts a sequence one step (`dim` values) earlier; its last step repeats.
fn shift_one_step(seq: &mut [f32], dim: NonZeroUsize) {
    let mut rest = seq;
    while let Some((step, later)) = rest.split_at_mut_checked(dim.get()) {
        copy(step, later);
        rest = later;
    }
}

/// The elites: the `top.len()` best `(index, return)` of `rets`, descending (insertion into a short sorted
/// list; a tie keeps the earlier sequence). Returns how many were found (`min(top.len(), rets.len())`).
fn select_elites(rets: &[f32], top: &mut [(usize, f32)]) -> usize {
    let mut count = 0usize;
    for (i, &r) in rets.iter().enumerate() {
        let full = count == top.len();
        if full && top.last().is_some_and(|&(_, worst)| r <= worst) {
            continue;
        }
        // `top[..count]` is sorted (returns are never NaN), so the sequences at least as good form a prefix.
        let end = count.min(top.len().saturating_sub(1));
        let at = top.iter().take(end).take_while(|&&(_, q)| q >= r).count();
        if let Some(window) = top.get_mut(at..=end) {
            window.rotate_right(1);
            if let Some(slot) = window.first_mut() {
                *slot = (i, r);
            }
        }
        count = (count + 1).min(top.len());
    }
    count
}

impl Parts<'_> {
    /// One iteration over the first `batch.n` sequences: sample them, put back the reused elites (shifted
    /// at the first iteration) and, at the last, the mean; score them; keep the best sequence if it beats
    /// `best_ret`; select the elites and update the sampling distribution. Returns the best return so far.
    fn iteration<O: Objective + ?Sized>(
        &mut self,
        objective: &mut O,
        icem: &Planner<'_>,
        work: &mut Work<'_>,
        batch: Batch,
        best_ret: f32,
    ) -> Result<f32, IcemError> {
        let (seq, dim) = (icem.layout.seq.get(), icem.layout.dim);
        let Parts {
            mean,
            std,
            pop,
            ret,
            elites,
            best,
        } = self;
        // The batch never exceeds the population (it decays from it).
        let (Some(pop), Some(rets)) = (
            batch.n.checked_mul(seq).and_then(|len| pop.get_mut(..len)),
            ret.get_mut(..batch.n),
        ) else {
            return Err(IcemError::Storage);
        };
        for out in pop.chunks_exact_mut(seq) {
            sample(out, mean, std, icem, work);
        }
        put_back(pop, elites, mean, batch, icem.layout);
        objective.returns(pop, batch.n, icem.cfg.horizon, dim.get(), rets);
        // Non-finite returns rank last.
        rets.iter_mut()
            .filter(|r| !r.is_finite())
            .for_each(|r| *r = f32::NEG_INFINITY);
        let count = select_elites(rets, work.top);
        let mut best_ret = best_ret;
        if let Some(&(i0, r0)) = work.top.first()
            && (r0 > best_ret || batch.first)
        {
            best_ret = r0;
            // Every index in `top` is one of the batch's `n` sequences.
            if let Some(src) = pop.chunks_exact(seq).nth(i0) {
                copy(best, src);
            }
        }
        for (elite, &(i, _)) in elites
            .chunks_exact_mut(seq)
            .zip(work.top.iter().take(count))
        {
            if let Some(src) = pop.chunks_exact(seq).nth(i) {
                copy(elite, src);
            }
        }
        update(mean, std, elites, count, seq, icem.cfg.alpha);
        Ok(best_ret)
    }
}

/// Reused elites (the previous step's shifted by one step at the first iteration) replace the batch's
/// first sequences, and at the last iteration the mean replaces its last one.
fn put_back(pop: &mut [f32], elites: &[f32], mean: &[f32], batch: Batch, layout: &Layout) {
    let seq = layout.seq.get();
    let reused = pop.chunks_exact_mut(seq).zip(elites.chunks_exact(seq));
    for (out, elite) in reused.take(batch.reuse) {
        copy(out, elite);
        if batch.first {
            shift_one_step(out, layout.dim);
        }
    }
    if batch.last
        && batch.n > batch.reuse
        && let Some(out) = pop.chunks_exact_mut(seq).last()
    {
        copy(out, mean);
    }
}

/// One sequence of the population: `clip(mean + std ⊙ noise)`, colored noise along time, drawn one
/// dimension after the other.
fn sample(out: &mut [f32], mean: &[f32], std: &[f32], icem: &Planner<'_>, work: &mut Work<'_>) {
    let stride = icem.layout.dim.get();
    let bounds = icem.low.iter().zip(icem.high).take(stride);
    for (d, (&lo, &hi)) in bounds.enumerate() {
        colored_noise(icem.cfg.noise_beta, work.rng, work.noise);
        let cells = out.iter_mut().skip(d).step_by(stride);
        let means = mean.iter().skip(d).step_by(stride);
        let stds = std.iter().skip(d).step_by(stride);
        for (((p, &m), &s), &z) in cells.zip(means).zip(stds).zip(work.noise.iter()) {
            // The bounds are finite with low < high (checked by `new`): the clamp cannot panic.
            *p = (m + s * z).clamp(lo, hi);
        }
    }
}

/// The elites' mean and standard deviation, low-pass filtered into the sampling distribution.
fn update(mean: &mut [f32], std: &mut [f32], elites: &[f32], count: usize, seq: usize, alpha: f32) {
    let inv = 1.0 / count.max(1) as f32;
    for (k, (m, s)) in mean.iter_mut().zip(std.iter_mut()).enumerate() {
        let column = || {
            elites
                .chunks_exact(seq)
                .take(count)
                .filter_map(move |e| e.get(k))
        };
        let mu = column().fold(0.0f32, |acc, v| acc + v) * inv;
        let var = column().fold(0.0f32, |acc, v| acc + (v - mu) * (v - mu));
        let sd = libm::sqrtf(var * inv);
        *m = (1.0 - alpha) * mu + alpha * *m;
        *s = (1.0 - alpha) * sd + alpha * *s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// −Σ_t |a_t − target_t|², recording every batch it sees.
    struct Track {
        target: Vec<f32>,
        batches: Vec<Vec<f32>>,
    }

    impl Objective for Track {
        fn returns(&mut self, seqs: &[f32], n: usize, h: usize, dim: usize, out: &mut [f32]) {
            let len = h * dim;
            self.batches.push(seqs[..n * len].to_vec());
            for i in 0..n {
                let s = &seqs[i * len..(i + 1) * len];
                out[i] = -s
                    .iter()
                    .zip(&self.target)
                    .map(|(a, t)| (a - t) * (a - t))
                    .sum::<f32>();
            }
        }
    }

    fn planner(cfg: IcemConfig, dim: usize, seed: u64) -> Icem<Vec<f32>> {
        let storage = vec![0.0; Icem::<Vec<f32>>::storage_len(&cfg, dim)];
        Icem::new(cfg, &vec![-1.0; dim], &vec![1.0; dim], seed, storage).unwrap()
    }

    fn target(h: usize, dim: usize) -> Vec<f32> {
        (0..h * dim)
            .map(|k| 0.7 * ((k / dim) as f32 * 0.4 + (k % dim) as f32).sin())
            .collect()
    }

    #[test]
    fn finds_the_optimum_of_a_quadratic() {
        let cfg = IcemConfig {
            horizon: 8,
            population: 100,
            elites: 10,
            iterations: 5,
            ..IcemConfig::default()
        };
        let mut icem = planner(cfg, 2, 1);
        // A constant optimum per dimension, reached over a few warm-started control steps.
        let mut obj = Track {
            target: (0..16)
                .map(|k| if k % 2 == 0 { 0.3 } else { -0.6 })
                .collect(),
            batches: vec![],
        };
        let mut a = [0.0; 2];
        let mut r = 0.0;
        for _ in 0..6 {
            r = icem.plan(&mut obj, &mut a).unwrap();
        }
        let err = icem
            .best()
            .unwrap()
            .iter()
            .zip(&obj.target)
            .map(|(b, t)| (b - t).abs())
            .fold(0.0f32, f32::max);
        assert!(err < 0.1, "largest deviation {err}");
        assert!(r > -0.02, "return {r}");
        assert_eq!(a, [icem.best().unwrap()[0], icem.best().unwrap()[1]]);
    }

    #[test]
    fn population_decays_to_twice_the_elites_and_stays_in_bounds() {
        let cfg = IcemConfig {
            horizon: 4,
            population: 50,
            elites: 10,
            iterations: 5,
            ..IcemConfig::default()
        };
        let mut icem = planner(cfg, 3, 2);
        let mut obj = Track {
            target: vec![3.0; 12], // outside the bounds: sequences must still be clipped
            batches: vec![],
        };
        icem.plan(&mut obj, &mut [0.0; 3]).unwrap();
        let sizes: Vec<usize> = obj.batches.iter().map(|b| b.len() / 12).collect();
        assert_eq!(sizes, [50, 40, 32, 25, 20]);
        assert!(
            obj.batches
                .iter()
                .flatten()
                .all(|v| (-1.0..=1.0).contains(v))
        );
        // Pushed to the upper bound over a few control steps (warm started).
        for _ in 0..5 {
            icem.plan(&mut obj, &mut [0.0; 3]).unwrap();
        }
        assert!(
            icem.best().unwrap().iter().all(|&v| v > 0.9),
            "{:?}",
            icem.best().unwrap()
        );
    }

    #[test]
    fn warm_start_shifts_the_mean_and_reuses_shifted_elites() {
        let cfg = IcemConfig {
            horizon: 6,
            population: 40,
            elites: 10,
            iterations: 3,
            ..IcemConfig::default()
        };
        let mut icem = planner(cfg, 1, 3);
        let mut obj = Track {
            target: target(6, 1),
            batches: vec![],
        };
        icem.plan(&mut obj, &mut [0.0]).unwrap();
        let best = icem.best().unwrap().to_vec();
        // The mean after the call is the updated mean shifted by one step, the last step repeated.
        let m = icem.mean().unwrap().to_vec();
        assert_eq!(m[4], m[5]);
        obj.batches.clear();
        icem.plan(&mut obj, &mut [0.0]).unwrap();
        // The first sequence of the next call's first batch is the previous best, shifted.
        let first = &obj.batches[0][..6];
        assert_eq!(&first[..5], &best[1..]);
        assert_eq!(first[5], best[5]);
        // keep_fraction 0.3 of 10 elites: 3 reused sequences, then sampled ones.
        assert_ne!(&obj.batches[0][18..24], &obj.batches[0][12..18]);
    }

    #[test]
    fn seeded_and_refuses_bad_settings() {
        let cfg = IcemConfig::default();
        let run = |seed| {
            let mut icem = planner(cfg, 2, seed);
            let mut obj = Track {
                target: target(16, 2),
                batches: vec![],
            };
            let mut a = [0.0; 2];
            icem.plan(&mut obj, &mut a).unwrap();
            a
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5), run(6));
        let storage = |c: &IcemConfig| vec![0.0; Icem::<Vec<f32>>::storage_len(c, 1)];
        let bad = |c: IcemConfig| Icem::new(c, &[-1.0], &[1.0], 0, storage(&c)).unwrap_err();
        assert_eq!(bad(IcemConfig { horizon: 0, ..cfg }), IcemError::Horizon);
        assert_eq!(
            bad(IcemConfig {
                population: 19,
                ..cfg
            }),
            IcemError::Population
        );
        assert_eq!(bad(IcemConfig { decay: 0.5, ..cfg }), IcemError::Setting);
        assert_eq!(
            Icem::new(cfg, &[1.0], &[-1.0], 0, storage(&cfg)).unwrap_err(),
            IcemError::Bounds
        );
        assert_eq!(
            Icem::new(cfg, &[-1.0], &[1.0], 0, vec![0.0; 3]).unwrap_err(),
            IcemError::Storage
        );
    }
}

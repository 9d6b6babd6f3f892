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
//! icem.plan(&mut Quadratic, &mut a);
//! assert!((a[0] - 0.3).abs() < 0.1);
//! ```

use crate::control::noise::colored_noise;
use crate::control::rng::SplitMix64;

/// Most planned dimensions (true actions and hallucinated controls).
pub const MAX_PLAN_DIM: usize = 16;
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
    /// The storage is shorter than [`Icem::storage_len`].
    Storage,
}

impl core::fmt::Display for IcemError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            IcemError::Horizon => "iCEM horizon must be between 1 and 128",
            IcemError::Bounds => "iCEM action bounds must have 1 to 16 dimensions with low < high",
            IcemError::Population => {
                "iCEM needs 1 ≤ elites ≤ 64, population ≥ 2·elites and iterations ≥ 1"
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
    dim: usize,
    low: [f32; MAX_PLAN_DIM],
    high: [f32; MAX_PLAN_DIM],
    rng: SplitMix64,
    storage: S,
    /// Elites of the previous control step are stored (for the shift).
    have_elites: bool,
}

/// Offsets of the regions of the storage.
struct Layout {
    seq: usize,
    mean: usize,
    std: usize,
    pop: usize,
    ret: usize,
    elites: usize,
    best: usize,
    end: usize,
}

impl Layout {
    fn of(cfg: &IcemConfig, dim: usize) -> Self {
        let seq = cfg.horizon * dim;
        let mean = 0;
        let std = mean + seq;
        let pop = std + seq;
        let ret = pop + cfg.population * seq;
        let elites = ret + cfg.population;
        let best = elites + cfg.elites * seq;
        let end = best + seq;
        Self {
            seq,
            mean,
            std,
            pop,
            ret,
            elites,
            best,
            end,
        }
    }
}

impl<S: AsMut<[f32]> + AsRef<[f32]>> Icem<S> {
    /// Floats of storage needed for `cfg` with `dim` planned dimensions.
    pub fn storage_len(cfg: &IcemConfig, dim: usize) -> usize {
        Layout::of(cfg, dim).end
    }

    /// A planner for actions within `[low, high]` (one bound per planned dimension), seeded.
    pub fn new(
        cfg: IcemConfig,
        low: &[f32],
        high: &[f32],
        seed: u64,
        storage: S,
    ) -> Result<Self, IcemError> {
        if cfg.horizon == 0 || cfg.horizon > MAX_HORIZON {
            return Err(IcemError::Horizon);
        }
        let dim = low.len();
        if dim == 0
            || dim > MAX_PLAN_DIM
            || high.len() != dim
            || low
                .iter()
                .zip(high)
                .any(|(l, h)| l >= h || !l.is_finite() || !h.is_finite())
        {
            return Err(IcemError::Bounds);
        }
        if cfg.elites == 0
            || cfg.elites > MAX_ELITES
            || cfg.population < 2 * cfg.elites
            || cfg.iterations == 0
        {
            return Err(IcemError::Population);
        }
        let unit = |v: f32| (0.0..=1.0).contains(&v);
        let valid = cfg.decay >= 1.0
            && cfg.decay.is_finite()
            && unit(cfg.alpha)
            && unit(cfg.keep_fraction)
            && cfg.init_std > 0.0
            && cfg.init_std.is_finite()
            && cfg.noise_beta.abs() <= crate::control::noise::MAX_BETA;
        if !valid {
            return Err(IcemError::Setting);
        }
        // Sizes whose storage length would overflow are refused too.
        let seq = cfg.horizon.checked_mul(dim);
        let fits = seq
            .and_then(|q| q.checked_mul(cfg.population + cfg.elites + 3))
            .and_then(|v| v.checked_add(cfg.population))
            .is_some();
        if !fits || storage.as_ref().len() < Self::storage_len(&cfg, dim) {
            return Err(IcemError::Storage);
        }
        let mut lo = [0.0; MAX_PLAN_DIM];
        let mut hi = [0.0; MAX_PLAN_DIM];
        lo.iter_mut().zip(low).for_each(|(d, s)| *d = *s);
        hi.iter_mut().zip(high).for_each(|(d, s)| *d = *s);
        let mut icem = Self {
            cfg,
            dim,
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
        self.dim
    }

    /// Re-seeds the sampling noise.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = SplitMix64::new(seed);
    }

    /// Forgets the warm start (new episode): mean at the middle of the bounds, std at its initial value.
    pub fn reset(&mut self) {
        let (l, dim) = (Layout::of(&self.cfg, self.dim), self.dim);
        let (low, high) = (self.low, self.high);
        let st = self.storage.as_mut();
        if let Some(mean) = st.get_mut(l.mean..l.mean + l.seq) {
            for (i, m) in mean.iter_mut().enumerate() {
                let d = i % dim;
                *m = 0.5 * (low.get(d).unwrap_or(&0.0) + high.get(d).unwrap_or(&0.0));
            }
        }
        self.reset_std();
        self.have_elites = false;
    }

    fn reset_std(&mut self) {
        let (l, dim) = (Layout::of(&self.cfg, self.dim), self.dim);
        let (low, high, s0) = (self.low, self.high, self.cfg.init_std);
        if let Some(std) = self.storage.as_mut().get_mut(l.std..l.std + l.seq) {
            for (i, s) in std.iter_mut().enumerate() {
                let d = i % dim;
                *s = s0 * 0.5 * (high.get(d).unwrap_or(&1.0) - low.get(d).unwrap_or(&0.0));
            }
        }
    }

    /// The current sampling mean (`horizon × dim`, step-major).
    pub fn mean(&self) -> &[f32] {
        let l = Layout::of(&self.cfg, self.dim);
        self.storage
            .as_ref()
            .get(l.mean..l.mean + l.seq)
            .unwrap_or_default()
    }

    /// The best sequence of the last [`Icem::plan`] call.
    pub fn best(&self) -> &[f32] {
        let l = Layout::of(&self.cfg, self.dim);
        self.storage
            .as_ref()
            .get(l.best..l.best + l.seq)
            .unwrap_or_default()
    }

    /// Plans one control step: writes the first action of the best sequence into `action` (its first
    /// `min(action.len(), dim)` values) and returns that sequence's return.
    pub fn plan<O: Objective + ?Sized>(&mut self, objective: &mut O, action: &mut [f32]) -> f32 {
        let cfg = self.cfg;
        let (l, dim, h) = (Layout::of(&cfg, self.dim), self.dim, cfg.horizon);
        let keep = ((cfg.elites as f32) * cfg.keep_fraction) as usize;
        let mut best_ret = f32::NEG_INFINITY;
        let mut n = cfg.population;
        let mut noise = [0.0f32; MAX_HORIZON];
        for it in 0..cfg.iterations {
            if it > 0 {
                n = ((n as f32 / cfg.decay) as usize).max(2 * cfg.elites);
            }
            let st = self.storage.as_mut();
            // 1. Sample n sequences around the mean.
            for i in 0..n {
                for d in 0..dim {
                    let buf = noise.get_mut(..h).unwrap_or_default();
                    colored_noise(cfg.noise_beta, &mut self.rng, buf);
                    for (t, z) in buf.iter().enumerate() {
                        let k = t * dim + d;
                        let (m, s) = (
                            st.get(l.mean + k).copied().unwrap_or(0.0),
                            st.get(l.std + k).copied().unwrap_or(0.0),
                        );
                        let v = (m + s * z).clamp(
                            self.low.get(d).copied().unwrap_or(-1.0),
                            self.high.get(d).copied().unwrap_or(1.0),
                        );
                        if let Some(p) = st.get_mut(l.pop + i * l.seq + k) {
                            *p = v;
                        }
                    }
                }
            }
            // 2. Reused elites and the mean replace sampled sequences.
            let reuse = if it > 0 || self.have_elites {
                keep.min(n)
            } else {
                0
            };
            for e in 0..reuse {
                for k in 0..l.seq {
                    // At iteration 0 the previous step's elites, shifted by one step (last step repeated).
                    let src = if it == 0 {
                        (k + dim).min(l.seq - dim + k % dim)
                    } else {
                        k
                    };
                    let v = st.get(l.elites + e * l.seq + src).copied().unwrap_or(0.0);
                    if let Some(p) = st.get_mut(l.pop + e * l.seq + k) {
                        *p = v;
                    }
                }
            }
            if it + 1 == cfg.iterations && n > reuse {
                let last = n - 1;
                for k in 0..l.seq {
                    let v = st.get(l.mean + k).copied().unwrap_or(0.0);
                    if let Some(p) = st.get_mut(l.pop + last * l.seq + k) {
                        *p = v;
                    }
                }
            }
            // 3. Score, select the elites, update the distribution.
            {
                let (head, tail) = st.split_at_mut(l.ret);
                let seqs = head.get(l.pop..l.pop + n * l.seq).unwrap_or_default();
                let rets = tail.get_mut(..n).unwrap_or_default();
                objective.returns(seqs, n, h, dim, rets);
                // Non-finite returns rank last.
                rets.iter_mut()
                    .filter(|r| !r.is_finite())
                    .for_each(|r| *r = f32::NEG_INFINITY);
            }
            // The elites: indices of the best returns, descending (insertion into a short sorted list; a
            // tie keeps the earlier sequence).
            let ne = cfg.elites.min(n);
            let mut top = [0usize; MAX_ELITES];
            let mut count = 0usize;
            let ret =
                |st: &[f32], i: usize| st.get(l.ret + i).copied().unwrap_or(f32::NEG_INFINITY);
            for i in 0..n {
                let r = ret(st, i);
                let last = top.get(ne.saturating_sub(1)).copied().unwrap_or(0);
                if count == ne && r <= ret(st, last) {
                    continue;
                }
                let mut pos = count.min(ne - 1);
                while pos > 0 {
                    let prev = top.get(pos - 1).copied().unwrap_or(0);
                    if ret(st, prev) >= r {
                        break;
                    }
                    if let Some(t) = top.get_mut(pos) {
                        *t = prev;
                    }
                    pos -= 1;
                }
                if let Some(t) = top.get_mut(pos) {
                    *t = i;
                }
                count = (count + 1).min(ne);
            }
            // Best so far.
            let i0 = top.first().copied().unwrap_or(0);
            let r0 = st.get(l.ret + i0).copied().unwrap_or(f32::NEG_INFINITY);
            if r0 > best_ret || it == 0 {
                best_ret = r0;
                st.copy_within(l.pop + i0 * l.seq..l.pop + (i0 + 1) * l.seq, l.best);
            }
            // Elites, best first.
            for (e, &i) in top.iter().take(count).enumerate() {
                st.copy_within(
                    l.pop + i * l.seq..l.pop + (i + 1) * l.seq,
                    l.elites + e * l.seq,
                );
            }
            let inv = 1.0 / count.max(1) as f32;
            for k in 0..l.seq {
                let mut mu = 0.0f32;
                for e in 0..count {
                    mu += st.get(l.elites + e * l.seq + k).copied().unwrap_or(0.0);
                }
                mu *= inv;
                let mut var = 0.0f32;
                for e in 0..count {
                    let dv = st.get(l.elites + e * l.seq + k).copied().unwrap_or(0.0) - mu;
                    var += dv * dv;
                }
                let sd = libm::sqrtf(var * inv);
                if let Some(m) = st.get_mut(l.mean + k) {
                    *m = (1.0 - cfg.alpha) * mu + cfg.alpha * *m;
                }
                if let Some(s) = st.get_mut(l.std + k) {
                    *s = (1.0 - cfg.alpha) * sd + cfg.alpha * *s;
                }
            }
        }
        self.have_elites = true;
        let st = self.storage.as_mut();
        for (d, a) in action.iter_mut().enumerate().take(dim) {
            *a = st.get(l.best + d).copied().unwrap_or(0.0);
        }
        // Warm start: shift the mean by one step, repeat its last step; reset the std.
        st.copy_within(l.mean + dim..l.mean + l.seq, l.mean);
        self.reset_std();
        best_ret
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
            r = icem.plan(&mut obj, &mut a);
        }
        let err = icem
            .best()
            .iter()
            .zip(&obj.target)
            .map(|(b, t)| (b - t).abs())
            .fold(0.0f32, f32::max);
        assert!(err < 0.1, "largest deviation {err}");
        assert!(r > -0.02, "return {r}");
        assert_eq!(a, [icem.best()[0], icem.best()[1]]);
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
        icem.plan(&mut obj, &mut [0.0; 3]);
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
            icem.plan(&mut obj, &mut [0.0; 3]);
        }
        assert!(icem.best().iter().all(|&v| v > 0.9), "{:?}", icem.best());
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
        icem.plan(&mut obj, &mut [0.0]);
        let best = icem.best().to_vec();
        // The mean after the call is the updated mean shifted by one step, the last step repeated.
        let m = icem.mean().to_vec();
        assert_eq!(m[4], m[5]);
        obj.batches.clear();
        icem.plan(&mut obj, &mut [0.0]);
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
            icem.plan(&mut obj, &mut a);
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

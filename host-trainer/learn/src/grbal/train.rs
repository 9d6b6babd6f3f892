//! GrBAL's meta-training (MAML over segments of consecutive transitions) and its adaptation step.
//!
//! One meta-step samples `segments` segments of `past + future` consecutive transitions (M + K), each from
//! one episode of one task (a task drawn uniformly, then a start uniformly). For every segment the inner
//! step adapts the shared θ on its first M transitions, `θ'ᵢ = θ − α∇L(θ; Mᵢ)`, and the outer loss is the
//! mean over segments of `L(θ'ᵢ; Kᵢ)`. Its gradient, second order through the inner step, is
//! `(I − α·H_M(θ))·∇L(θ'ᵢ; Kᵢ)` with the exact Hessian-vector product of
//! [`crate::numerics::curvature`]; the first-order option drops the `H` term. The mean gradient is clipped
//! to a global norm, weight decay is added as an L2 term (`+ λθ`, as PyTorch's `Adam(weight_decay)` of the
//! PACOH-RL re-implementation), and Adam descends.
//!
//! The segments of a step are independent: they run on rayon's threads, each into its own buffer, and are
//! summed in segment order, so that the result does not depend on the number of threads.

use anyhow::{Result, bail};
use nalgebra::DMatrix;
use rand::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::GrbalModel;
use crate::data::{Dataset, NormTask, normalize_task};
use crate::numerics::curvature::MseCurvature;
use crate::numerics::net::MlpShape;
use crate::numerics::optim::{Adam, AdamConfig};
use crate::util::check::{at_least_one, positive, steps};
use pacoh_core::NormStats;

/// Most segments per meta-step: each holds four parameter-sized buffers, so that a step of the largest
/// networks stays within a few GiB (the references use 10 and 16).
pub const MAX_SEGMENTS: usize = 4096;

/// GrBAL's settings (the `[grbal]` section); the defaults are the PACOH-RL re-implementation's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GrbalConfig {
    /// M: transitions of the inner (adaptation) step, in meta-training and at run time.
    pub past: usize,
    /// K: transitions after them whose loss the adapted network is meta-trained on.
    pub future: usize,
    /// α: step size of the inner step.
    pub inner_lr: f64,
    /// Segments per meta-step.
    pub segments: usize,
    /// Adam's step size of the meta-step.
    pub lr: f64,
    /// L2 weight decay added to the meta-gradient.
    pub weight_decay: f64,
    /// Global-norm clip of the meta-gradient.
    pub clip: f64,
    /// Meta-steps.
    pub iterations: usize,
    /// Drop the second-order term (first-order MAML).
    pub first_order: bool,
    /// Meta-steps on the test task's own transitions after every episode (0: off), as the PACOH-RL
    /// re-implementation's evaluation does; the adaptation before every control step runs either way.
    pub refit_iterations: usize,
}

impl Default for GrbalConfig {
    fn default() -> Self {
        Self {
            past: 32,
            future: 32,
            inner_lr: 0.003,
            segments: 16,
            lr: 1e-3,
            weight_decay: 1e-4,
            clip: 2.0,
            iterations: 20_000,
            first_order: false,
            refit_iterations: 0,
        }
    }
}

impl GrbalConfig {
    /// Every value in its range, or an error naming the key.
    pub fn check(&self) -> Result<()> {
        at_least_one(self.past, "grbal.past")?;
        at_least_one(self.future, "grbal.future")?;
        if self.segments == 0 || self.segments > MAX_SEGMENTS {
            bail!(
                "grbal.segments must be between 1 and {MAX_SEGMENTS}, got {}",
                self.segments
            );
        }
        positive(self.inner_lr, "grbal.inner_lr")?;
        positive(self.lr, "grbal.lr")?;
        positive(self.clip, "grbal.clip")?;
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            bail!(
                "grbal.weight_decay must be a number ≥ 0, got {}",
                self.weight_decay
            );
        }
        steps(self.iterations, "grbal.iterations")?;
        if self.refit_iterations > 0 {
            steps(self.refit_iterations, "grbal.refit_iterations")?;
        }
        Ok(())
    }

    /// Transitions of one segment (M + K).
    pub fn segment_len(&self) -> usize {
        self.past + self.future
    }
}

/// The segments meta-training samples from: every task normalised, and the first columns at which a
/// segment of the requested length lies inside one episode.
#[derive(Clone, Debug)]
pub struct Segments {
    norm: NormStats,
    tasks: Vec<NormTask>,
    /// Labels of the tasks without a segment (no episode long enough).
    left_out: Vec<String>,
    /// Per task, the columns where a segment may start (tasks without one are left out).
    starts: Vec<Vec<usize>>,
    len: usize,
}

impl Segments {
    /// The segments of `len` consecutive transitions of `data`'s tasks in the units of `norm`. A task's
    /// points must be in time order; with episode numbers a segment stays inside one episode, without them a
    /// task is one sequence. An error when no episode of any task is that long.
    pub fn new(data: &Dataset, norm: &NormStats, len: usize) -> Result<Self> {
        let mut tasks = Vec::new();
        let mut starts = Vec::new();
        let mut left_out = Vec::new();
        let mut longest = 0usize;
        for (i, t) in data.tasks.iter().enumerate() {
            let n = data.task_len(i);
            let mut s = Vec::new();
            // runs of equal episode numbers
            let mut run_start = 0;
            for j in 1..=n {
                let ends = j == n
                    || t.episodes
                        .as_ref()
                        .is_some_and(|e| e.get(j) != e.get(j - 1));
                if ends {
                    longest = longest.max(j - run_start);
                    if j - run_start >= len {
                        s.extend(run_start..=j - len);
                    }
                    run_start = j;
                }
            }
            if s.is_empty() {
                left_out.push(t.label.clone());
            } else {
                tasks.push(normalize_task(norm, t));
                starts.push(s);
            }
        }
        if tasks.is_empty() {
            bail!(
                "a GrBAL segment of {len} transitions (grbal.past + grbal.future) is longer than every episode of the meta-training data (the longest has {longest})"
            );
        }
        Ok(Self {
            norm: norm.clone(),
            tasks,
            left_out,
            starts,
            len,
        })
    }

    /// The tasks left out because none of their episodes holds a segment (a caller says so).
    pub fn left_out(&self) -> &[String] {
        &self.left_out
    }

    /// Number of tasks with at least one segment.
    pub fn n_tasks(&self) -> usize {
        self.tasks.len()
    }

    /// A random segment: (task, first column).
    fn sample<R: Rng>(&self, rng: &mut R) -> (usize, usize) {
        let t = rng.random_range(0..self.tasks.len());
        let s = &self.starts[t];
        (t, s[rng.random_range(0..s.len())])
    }
}

/// Columns `from..from + n` of a normalised task into `(x, y)` (their buffers reused from step to step).
fn columns(t: &NormTask, from: usize, n: usize, x: &mut DMatrix<f32>, y: &mut DMatrix<f32>) {
    for (dst, src) in [(x, &t.x), (y, &t.y)] {
        let rows = src.nrows();
        if dst.shape() != (rows, n) {
            *dst = DMatrix::zeros(rows, n);
        }
        dst.as_mut_slice()
            .copy_from_slice(&src.as_slice()[from * rows..(from + n) * rows]);
    }
}

/// The buffers of one segment's part of a meta-step.
#[derive(Clone, Debug, Default)]
struct SegmentWork {
    inner: MseCurvature,
    outer: MseCurvature,
    xm: DMatrix<f32>,
    ym: DMatrix<f32>,
    xk: DMatrix<f32>,
    yk: DMatrix<f32>,
    g_inner: Vec<f32>,
    adapted: Vec<f32>,
    /// ∇L(θ'; K), then the segment's meta-gradient.
    meta: Vec<f32>,
    hv: Vec<f32>,
    loss: f64,
}

impl SegmentWork {
    /// The meta-gradient of one segment into `self.meta`, its outer loss into `self.loss`.
    fn run(&mut self, shape: &MlpShape, theta: &[f32], alpha: f32, first_order: bool) {
        let n = theta.len();
        for v in [
            &mut self.g_inner,
            &mut self.adapted,
            &mut self.meta,
            &mut self.hv,
        ] {
            v.resize(n, 0.0);
        }
        self.inner
            .gradient(shape, theta, &self.xm, &self.ym, &mut self.g_inner);
        for ((a, &t), &g) in self.adapted.iter_mut().zip(theta).zip(&self.g_inner) {
            *a = t - alpha * g;
        }
        self.loss = self
            .outer
            .gradient(shape, &self.adapted, &self.xk, &self.yk, &mut self.meta);
        if !first_order {
            self.inner
                .hvp(shape, theta, &self.xm, &self.meta, &mut self.hv);
            for (m, &h) in self.meta.iter_mut().zip(&self.hv) {
                *m -= alpha * h;
            }
        }
    }
}

/// GrBAL meta-training in progress: θ, Adam's state and the per-segment buffers.
pub struct MetaTrainer {
    shape: MlpShape,
    cfg: GrbalConfig,
    /// θ, the meta-learned initial weights.
    pub params: Vec<f32>,
    adam: Adam,
    work: Vec<SegmentWork>,
    grad: Vec<f32>,
}

impl MetaTrainer {
    /// Meta-training from Glorot-initialised weights (Keras' defaults, as every network here).
    pub fn new<R: Rng>(shape: &MlpShape, cfg: &GrbalConfig, rng: &mut R) -> Result<Self> {
        cfg.check()?;
        let mut params = vec![0.0; shape.n_params()];
        shape.glorot_init(rng, &mut params);
        Ok(Self::from_params(shape, cfg, params))
    }

    /// Meta-training that continues from `params` (a fresh Adam state).
    pub fn from_params(shape: &MlpShape, cfg: &GrbalConfig, params: Vec<f32>) -> Self {
        let n = params.len();
        Self {
            shape: shape.clone(),
            cfg: cfg.clone(),
            adam: Adam::new(AdamConfig::with_lr(cfg.lr), n),
            work: vec![SegmentWork::default(); cfg.segments],
            grad: vec![0.0; n],
            params,
        }
    }

    /// One meta-step on segments drawn from `segs` with `rng`; returns the mean outer loss (before the step).
    pub fn step<R: Rng>(&mut self, segs: &Segments, rng: &mut R) -> f64 {
        let (m, k) = (self.cfg.past, self.cfg.future);
        debug_assert_eq!(segs.len, m + k);
        for w in &mut self.work {
            let (t, s) = segs.sample(rng);
            let task = &segs.tasks[t];
            columns(task, s, m, &mut w.xm, &mut w.ym);
            columns(task, s + m, k, &mut w.xk, &mut w.yk);
        }
        let (shape, theta) = (&self.shape, &self.params[..]);
        let alpha = self.cfg.inner_lr as f32;
        let first_order = self.cfg.first_order;
        self.work
            .par_iter_mut()
            .for_each(|w| w.run(shape, theta, alpha, first_order));
        // summed in segment order: the same numbers on any number of threads
        let b = self.work.len() as f32;
        self.grad.fill(0.0);
        let mut loss = 0.0;
        for w in &self.work {
            loss += w.loss;
            for (g, &v) in self.grad.iter_mut().zip(&w.meta) {
                *g += v;
            }
        }
        for g in &mut self.grad {
            *g /= b;
        }
        descent_direction(
            &mut self.grad,
            &self.params,
            self.cfg.clip,
            self.cfg.weight_decay as f32,
        );
        self.adam.ascend(&mut self.params, &self.grad);
        loss / f64::from(b)
    }
}

/// Turns the mean meta-gradient `grad` at `params` into the direction Adam ascends: clipped to the global
/// norm `clip`, plus the L2 weight decay `wd·θ`, negated.
fn descent_direction(grad: &mut [f32], params: &[f32], clip: f64, wd: f32) {
    let norm = grad
        .iter()
        .map(|&g| f64::from(g) * f64::from(g))
        .sum::<f64>()
        .sqrt();
    let scale = if norm > clip {
        (clip / norm) as f32
    } else {
        1.0
    };
    for (g, &t) in grad.iter_mut().zip(params) {
        *g = -(*g * scale + wd * t);
    }
}

/// Meta-trains GrBAL on the segments `segs` (of `cfg.segment_len()` transitions, [`Segments::new`]):
/// `cfg.iterations` meta-steps, `on_step(step, outer loss)` after each.
pub fn meta_train<R: Rng>(
    shape: &MlpShape,
    cfg: &GrbalConfig,
    segs: &Segments,
    rng: &mut R,
    mut on_step: impl FnMut(usize, f64),
) -> Result<GrbalModel> {
    if segs.len != cfg.segment_len() {
        bail!(
            "segments of {} transitions for grbal.past + grbal.future = {}",
            segs.len,
            cfg.segment_len()
        );
    }
    let mut trainer = MetaTrainer::new(shape, cfg, rng)?;
    for it in 0..cfg.iterations {
        let loss = trainer.step(segs, rng);
        on_step(it, loss);
    }
    Ok(GrbalModel {
        shape: shape.clone(),
        norm: segs.norm.clone(),
        params: trainer.params,
        inner_lr: cfg.inner_lr as f32,
        window: cfg.past,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::Task;
    use crate::numerics::naive::{naive_grad, naive_loss};
    use pacoh_core::{Activation, Target};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn shape(act: Activation) -> MlpShape {
        MlpShape {
            input_dim: 3,
            hidden: vec![12, 10],
            output_dim: 2,
            activation: act,
        }
    }

    /// The outer loss of one segment in f64, `L(θ − α∇L(θ; M); K)` (the function whose derivative the
    /// meta-gradient is), the inner gradient by the naive f64 backpropagation.
    fn outer_loss(s: &MlpShape, theta: &[f64], w: &SegmentWork, alpha: f64) -> f64 {
        let g = naive_grad(s, theta, &w.xm, &w.ym);
        let adapted: Vec<f64> = theta.iter().zip(&g).map(|(t, g)| t - alpha * g).collect();
        naive_loss(s, &adapted, &w.xk, &w.yk)
    }

    fn segment(s: &MlpShape, seed: u64) -> (Vec<f32>, SegmentWork) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut theta = vec![0.0; s.n_params()];
        s.glorot_init(&mut rng, &mut theta);
        for t in &mut theta {
            *t += rng.random_range(-0.2f32..0.2);
        }
        let mut w = SegmentWork::default();
        let r = |rows, n, rng: &mut ChaCha8Rng| {
            DMatrix::from_fn(rows, n, |_, _| rng.random_range(-1.0f32..1.0))
        };
        w.xm = r(3, 6, &mut rng);
        w.ym = r(2, 6, &mut rng);
        w.xk = r(3, 5, &mut rng);
        w.yk = r(2, 5, &mut rng);
        (theta, w)
    }

    #[test]
    fn the_second_order_meta_gradient_matches_central_differences_of_the_outer_loss() {
        // a large α so that the second-order term matters, and the first-order gradient is measurably off
        let alpha = 0.5;
        for act in [Activation::Tanh, Activation::Relu] {
            let s = shape(act);
            let (theta, mut w) = segment(&s, 11);
            w.run(&s, &theta, alpha as f32, false);
            let second = w.meta.clone();
            let outer_at = w.loss;
            w.run(&s, &theta, alpha as f32, true);
            let first = w.meta.clone();
            let th64: Vec<f64> = theta.iter().map(|&v| f64::from(v)).collect();
            assert!((outer_at - outer_loss(&s, &th64, &w, alpha)).abs() < 1e-4);
            let h = 1e-4;
            let mut q = th64.clone();
            let (mut err2, mut err1, mut scale) = (0.0f64, 0.0f64, 0.0f64);
            for k in 0..th64.len() {
                q[k] = th64[k] + h;
                let up = outer_loss(&s, &q, &w, alpha);
                q[k] = th64[k] - h;
                let dn = outer_loss(&s, &q, &w, alpha);
                q[k] = th64[k];
                let fd = (up - dn) / (2.0 * h);
                err2 = err2.max((f64::from(second[k]) - fd).abs());
                err1 = err1.max((f64::from(first[k]) - fd).abs());
                scale = scale.max(fd.abs());
            }
            assert!(scale > 1e-2, "{act:?}: a trivial gradient proves nothing");
            assert!(
                err2 < 2e-3 * (1.0 + scale),
                "{act:?}: second order off by {err2}"
            );
            assert!(
                err1 > 10.0 * err2,
                "{act:?}: the first-order gradient ({err1}) should differ where the second-order one ({err2}) agrees"
            );
        }
    }

    fn toy_data(n_tasks: usize, episodes: u32, len: usize) -> Dataset {
        // x_{t+1} = x_t + 0.1·(a_t − c·x_t) per task c: the adaptation has something to find
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let tasks = (0..n_tasks)
            .map(|i| {
                let c = 0.2 + 1.6 * i as f32 / n_tasks as f32;
                let (mut x, mut y, mut ep) = (Vec::new(), Vec::new(), Vec::new());
                for e in 0..episodes {
                    let mut s = rng.random_range(-1.0f32..1.0);
                    for _ in 0..len {
                        let a = rng.random_range(-1.0f32..1.0);
                        let d = 0.1 * (a - c * s);
                        x.extend([s, a]);
                        y.push(d);
                        ep.push(e);
                        s += d;
                    }
                }
                Task {
                    label: format!("c{i}"),
                    x,
                    y,
                    episodes: Some(ep),
                }
            })
            .collect();
        Dataset {
            input_names: vec!["s".into(), "a".into()],
            output_names: vec!["s".into()],
            target: Target::Delta,
            tasks,
        }
    }

    #[test]
    fn segments_stay_inside_episodes_and_a_too_long_one_is_refused() {
        let data = toy_data(2, 3, 10);
        let norm = crate::data::fit_normalization(&data);
        let segs = Segments::new(&data, &norm, 4).unwrap();
        // 3 episodes of 10 points: starts 0..=6, 10..=16, 20..=26 per task
        let want: Vec<usize> = (0..3).flat_map(|e| e * 10..=e * 10 + 6).collect();
        assert_eq!(segs.starts[0], want);
        assert_eq!(segs.n_tasks(), 2);
        // a task whose episodes are all too short is left out, by name
        let mut mixed = data.clone();
        mixed.tasks[1].x.truncate(3 * 2);
        mixed.tasks[1].y.truncate(3);
        mixed.tasks[1].episodes.as_mut().unwrap().truncate(3);
        let segs = Segments::new(&mixed, &norm, 4).unwrap();
        assert_eq!(
            (segs.n_tasks(), segs.left_out()),
            (1, &["c1".to_string()][..])
        );
        let err = Segments::new(&data, &norm, 11).unwrap_err().to_string();
        assert!(
            err.contains("11 transitions") && err.contains("longest has 10"),
            "{err}"
        );
    }

    #[test]
    fn meta_training_lowers_the_adapted_loss_and_is_the_same_on_one_thread() {
        let data = toy_data(6, 4, 40);
        let norm = crate::data::fit_normalization(&data);
        let s = MlpShape {
            input_dim: 2,
            hidden: vec![16, 16],
            output_dim: 1,
            activation: Activation::Tanh,
        };
        let cfg = GrbalConfig {
            past: 8,
            future: 8,
            inner_lr: 0.1,
            segments: 6,
            lr: 3e-3,
            iterations: 300,
            ..GrbalConfig::default()
        };
        let mut losses = Vec::new();
        let segs = Segments::new(&data, &norm, 16).unwrap();
        assert!(segs.left_out().is_empty());
        let m = meta_train(
            &s,
            &cfg,
            &segs,
            &mut ChaCha8Rng::seed_from_u64(1),
            |_, l| losses.push(l),
        )
        .unwrap();
        let early: f64 = losses[..30].iter().sum::<f64>() / 30.0;
        let late: f64 = losses[270..].iter().sum::<f64>() / 30.0;
        assert!(late < 0.5 * early, "outer loss {early} → {late}");
        assert_eq!(m.window, 8);
        // what GrBAL is for: after meta-training, the inner step on M lowers the loss on the next K
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (mut before, mut after) = (0.0, 0.0);
        let mut w = SegmentWork::default();
        let mut g = vec![0.0; s.n_params()];
        for _ in 0..50 {
            let (t, st) = segs.sample(&mut rng);
            columns(&segs.tasks[t], st, 8, &mut w.xm, &mut w.ym);
            columns(&segs.tasks[t], st + 8, 8, &mut w.xk, &mut w.yk);
            w.run(&s, &m.params, m.inner_lr, true);
            after += w.loss;
            before += w.outer.gradient(&s, &m.params, &w.xk, &w.yk, &mut g);
        }
        assert!(after < before, "adapted {after} vs unadapted {before}");
        // explicit pools: the numbers of one thread and of four, whatever the machine has
        for threads in [1, 4] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let other = pool.install(|| {
                meta_train(
                    &s,
                    &cfg,
                    &segs,
                    &mut ChaCha8Rng::seed_from_u64(1),
                    |_, _| {},
                )
                .unwrap()
            });
            assert_eq!(
                other.params, m.params,
                "{threads} threads changed the numbers"
            );
        }
    }

    #[test]
    fn the_meta_gradient_is_clipped_to_its_global_norm_then_decayed() {
        // ‖(3, 4)‖ = 5 > clip 2: scaled to (1.2, 1.6), then + 0.1·θ, negated
        let mut g = [3.0f32, 4.0];
        descent_direction(&mut g, &[1.0, -2.0], 2.0, 0.1);
        assert!(
            (g[0] + 1.3).abs() < 1e-6 && (g[1] + 1.4).abs() < 1e-6,
            "{g:?}"
        );
        // under the clip: unscaled
        let mut g = [0.3f32, -0.4];
        descent_direction(&mut g, &[0.0, 10.0], 2.0, 0.01);
        assert!(
            (g[0] + 0.3).abs() < 1e-6 && (g[1] - 0.3).abs() < 1e-6,
            "{g:?}"
        );
    }

    #[test]
    fn bad_settings_are_refused_with_their_key() {
        for (cfg, key) in [
            (
                GrbalConfig {
                    past: 0,
                    ..GrbalConfig::default()
                },
                "grbal.past",
            ),
            (
                GrbalConfig {
                    inner_lr: f64::NAN,
                    ..GrbalConfig::default()
                },
                "grbal.inner_lr",
            ),
            (
                GrbalConfig {
                    weight_decay: -1.0,
                    ..GrbalConfig::default()
                },
                "grbal.weight_decay",
            ),
            (
                GrbalConfig {
                    iterations: 0,
                    ..GrbalConfig::default()
                },
                "grbal.iterations",
            ),
        ] {
            let err = cfg.check().unwrap_err().to_string();
            assert!(err.contains(key), "{err}");
        }
    }
}

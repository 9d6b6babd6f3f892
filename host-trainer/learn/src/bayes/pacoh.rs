//! PACOH-NN (the PACOH-RL paper §IV, eq. (2)): meta-learns K Gaussian priors over the network parameters and the
//! likelihood log-std from a handful of tasks, by SVGD over the K prior particles.
//!
//! A prior particle is `φ_k = [mean (D) | log-variance (D)]` over the posterior particle vector
//! `θ = [network parameters | log σ per output]` (`D = P + d_out`). Its log-density under the
//! hyper-posterior, for a meta-batch `B` of tasks with minibatches `b_i`, is estimated as (reference §1.3)
//!
//! ```text
//! θ_{k,j} = μ_k + exp(½ lv_k) ⊙ ε_{k,j},   ε ~ N(0, I),  j = 1..S        (reparameterised)
//! ll_{i,k,j} = (1/|b_i|) Σ_{b_i} Σ_d ln N(y; f_θ(x), σ²)
//! mll_{i,k}  = logsumexp_j(√m_i · ll_{i,k,j}) − ln S                    (m_i = size of task i)
//! log q_k    = 1/(√(n·m̃) + 1) · (n/|B|) · Σ_{i∈B} mll_{i,k} + ln P(φ_k)    (m̃ = harmonic mean of m_i)
//! ```
//!
//! with the hyper-prior `P` a diagonal Gaussian: network means `N(0, 0.4²)`, network log-variances
//! `N(−3, 0.4²)` (both weighted by 1e-4), likelihood means `N(−8, 1)`, likelihood log-variances
//! `N(−4, 0.2²)`. The score `∇_φ log q_k` flows through the samples (`∂θ/∂μ = 1`,
//! `∂θ/∂lv = ½ exp(½ lv) ε`); SVGD (eq. (1), RBF kernel) moves the K particles with Adam.

use nalgebra::DMatrix;
use rand::Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::bayes::bnn::{Work, particle_log_lik, particle_log_lik_grad};
use crate::bayes::svgd::{self, Bandwidth};
use crate::data::{EpochStream, NormTask, gather};
use crate::numerics::density::{DiagGaussian, WeightedGaussian};
use crate::numerics::net::MlpShape;
use crate::numerics::optim::{Adam, AdamConfig};

/// Settings of meta-training (the reference's regression defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MetaConfig {
    /// Number of priors K (hyper-posterior particles).
    pub priors: usize,
    /// Networks sampled per prior for the MLL estimate (S).
    pub samples_per_prior: usize,
    /// Tasks per meta-batch (all tasks when there are fewer).
    pub meta_batch_size: usize,
    /// Points per task and meta-batch (all points when a task has fewer).
    pub batch_size: usize,
    /// Adam step size on the prior particles.
    pub lr: f64,
    /// SVGD steps.
    pub iterations: usize,
    /// RBF kernel length scale over prior particles.
    pub bandwidth: Bandwidth,
    /// Weight of the hyper-prior's network terms.
    pub hyper_prior_weight: f64,
    /// Std of the hyper-prior over the network means (and over the network log-variances).
    pub hyper_prior_nn_std: f64,
    /// Mean of the hyper-prior over the network log-variances.
    pub hyper_prior_log_var_mean: f64,
    /// Mean of the hyper-prior over the likelihood log-std's prior mean.
    pub hyper_prior_likelihood_mean_mean: f64,
    /// Std of the hyper-prior over the likelihood log-std's prior mean.
    pub hyper_prior_likelihood_mean_std: f64,
    /// Mean of the hyper-prior over the likelihood log-std's prior log-variance.
    pub hyper_prior_likelihood_log_var_mean: f64,
    /// Std of the hyper-prior over the likelihood log-std's prior log-variance.
    pub hyper_prior_likelihood_log_var_std: f64,
}

impl Default for MetaConfig {
    fn default() -> Self {
        Self {
            priors: 3,
            samples_per_prior: 10,
            meta_batch_size: 4,
            batch_size: 5,
            lr: 2e-3,
            iterations: 30_000,
            bandwidth: Bandwidth::Fixed(10.0),
            hyper_prior_weight: 1e-4,
            hyper_prior_nn_std: 0.4,
            hyper_prior_log_var_mean: -3.0,
            hyper_prior_likelihood_mean_mean: -8.0,
            hyper_prior_likelihood_mean_std: 1.0,
            hyper_prior_likelihood_log_var_mean: -4.0,
            hyper_prior_likelihood_log_var_std: 0.2,
        }
    }
}

/// The hyper-prior over one prior particle `[mean | log-var]` as a diagonal Gaussian plus the per-coordinate
/// weights (network terms × `hyper_prior_weight`).
#[derive(Clone, Debug)]
pub struct HyperPrior {
    /// Mean and log-variance per coordinate of the prior particle.
    pub dist: DiagGaussian,
    /// Weight per coordinate.
    pub weight: Vec<f64>,
    prepared: WeightedGaussian,
}

impl HyperPrior {
    /// The hyper-prior of `cfg` for networks of `n_params` parameters and `d_out` outputs.
    pub fn new(cfg: &MetaConfig, n_params: usize, d_out: usize) -> Self {
        let dim = n_params + d_out;
        let (mut mean, mut lv, mut weight) = (Vec::new(), Vec::new(), Vec::new());
        let lvf = |s: f64| (2.0 * s.ln()) as f32;
        let mut push = |m: f64, s: f64, w: f64, n: usize| {
            mean.extend(std::iter::repeat_n(m as f32, n));
            lv.extend(std::iter::repeat_n(lvf(s), n));
            weight.extend(std::iter::repeat_n(w, n));
        };
        let w = cfg.hyper_prior_weight;
        // means of θ
        push(0.0, cfg.hyper_prior_nn_std, w, n_params);
        push(
            cfg.hyper_prior_likelihood_mean_mean,
            cfg.hyper_prior_likelihood_mean_std,
            1.0,
            d_out,
        );
        // log-variances of θ
        push(
            cfg.hyper_prior_log_var_mean,
            cfg.hyper_prior_nn_std,
            w,
            n_params,
        );
        push(
            cfg.hyper_prior_likelihood_log_var_mean,
            cfg.hyper_prior_likelihood_log_var_std,
            1.0,
            d_out,
        );
        debug_assert_eq!(mean.len(), 2 * dim);
        let dist = DiagGaussian { mean, log_var: lv };
        let prepared = WeightedGaussian::new(&dist, |i| weight[i]);
        Self {
            dist,
            weight,
            prepared,
        }
    }

    /// Weighted log-density of a prior particle, adding its gradient into `grad`.
    pub fn log_prob(&self, phi: &[f32], grad: Option<&mut [f32]>) -> f64 {
        self.prepared.log_prob(phi, grad)
    }
}

/// The reference's initial prior particles (§1.2): weight means from the first of S Glorot-initialised
/// networks, weight log-variances `2 ln(½ · std over the S networks)`, bias means `N(0, 0.1²)`, bias
/// log-variances `2 ln 0.05`, likelihood means `ln 0.01 + N(0, 0.1²)`, likelihood log-variances `N(0, 0.1²)`.
pub fn init_priors<R: Rng>(shape: &MlpShape, k: usize, s: usize, rng: &mut R) -> Vec<DiagGaussian> {
    let p = shape.n_params();
    let d = shape.output_dim;
    let mask = shape.weight_mask();
    fn normal<R: Rng>(rng: &mut R, std: f64) -> f32 {
        (std * rng.sample::<f64, _>(StandardNormal)) as f32
    }
    let mut out = Vec::with_capacity(k);
    for _ in 0..k {
        let mut nets = vec![vec![0.0f32; p]; s.max(1)];
        for net in &mut nets {
            shape.glorot_init(rng, net);
        }
        let mut mean = Vec::with_capacity(p + d);
        let mut log_var = Vec::with_capacity(p + d);
        for (i, &is_weight) in mask.iter().enumerate() {
            if is_weight {
                let vals: Vec<f64> = nets.iter().map(|n| f64::from(n[i])).collect();
                let m = vals.iter().sum::<f64>() / vals.len() as f64;
                let sd =
                    (vals.iter().map(|v| (v - m).powi(2)).sum::<f64>() / vals.len() as f64).sqrt();
                mean.push(nets[0][i]);
                log_var.push((2.0 * (0.5 * (sd + 1e-8)).ln()) as f32);
            } else {
                mean.push(normal(rng, 0.1));
                log_var.push((2.0 * 0.05f64.ln()) as f32);
            }
        }
        for _ in 0..d {
            mean.push(0.01f32.ln() + normal(rng, 0.1));
        }
        for _ in 0..d {
            log_var.push(normal(rng, 0.1));
        }
        out.push(DiagGaussian { mean, log_var });
    }
    out
}

/// `1/(√(n · harmonic_mean(m_i)) + 1)`, the factor of eq. (2).
pub fn mll_prefactor(task_sizes: &[usize]) -> f64 {
    let n = task_sizes.len() as f64;
    let hm = n / task_sizes.iter().map(|&m| 1.0 / m as f64).sum::<f64>();
    1.0 / ((n * hm).sqrt() + 1.0)
}

/// Statistics of one meta-training step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepStats {
    /// Mean over the K priors of the estimated `log q_k` (the objective).
    pub log_prob: f64,
    /// Mean over the K priors of the MLL part alone.
    pub mll: f64,
}

/// A meta-batch: inputs and targets of the chosen tasks' minibatches side by side, their column segments,
/// and the task indices.
type MetaBatch = (DMatrix<f32>, DMatrix<f32>, Vec<(usize, usize)>, Vec<usize>);

/// The meta-learner: K prior particles moved by SVGD.
pub struct MetaLearner<'a> {
    shape: &'a MlpShape,
    cfg: &'a MetaConfig,
    tasks: &'a [NormTask],
    hyper: HyperPrior,
    /// Prior particles, one column `[mean | log-var]` each (`2D × K`).
    phi: DMatrix<f32>,
    adam: Adam,
    task_stream: EpochStream,
    point_streams: Vec<EpochStream>,
    prefactor: f64,
    samples: Vec<NetSample>,
    /// Buffers kept across steps: `exp(½ lv)` per prior, the score and the SVGD direction (`2D × K`).
    sig: Vec<Vec<f32>>,
    score: DMatrix<f32>,
    dir: DMatrix<f32>,
}

impl NetSample {
    /// Draws `eps` (`dim` standard normals) from `seed`: the vectorised Box–Muller of [`crate::numerics::normal`] on
    /// SplitMix64 (a fixed, documented algorithm; ~10⁵ normals are drawn per step).
    fn draw(&mut self, dim: usize) {
        let mut r = pacoh_core::control::rng::SplitMix64::new(self.seed);
        self.eps.resize(dim, 0.0);
        crate::numerics::normal::fill(&mut r, &mut self.eps);
        self.fresh = false;
    }
}

/// One sampled network of the MLL estimate and its buffers (kept across steps).
#[derive(Clone, Debug, Default)]
struct NetSample {
    seed: u64,
    /// `eps` must be drawn from `seed` before use.
    fresh: bool,
    eps: Vec<f32>,
    theta: Vec<f32>,
    ll: Vec<f64>,
    seg_w: Vec<f64>,
    grad: Vec<f32>,
    work: Work,
}

impl<'a> MetaLearner<'a> {
    /// A learner over `tasks` (normalised) starting from `init` priors.
    pub fn new(
        shape: &'a MlpShape,
        cfg: &'a MetaConfig,
        tasks: &'a [NormTask],
        init: &[DiagGaussian],
    ) -> Self {
        assert!(
            !tasks.is_empty() && tasks.iter().all(|t| !t.is_empty()),
            "meta-learner: empty task"
        );
        let dim = shape.n_params() + shape.output_dim;
        let phi = DMatrix::from_fn(2 * dim, init.len(), |r, c| {
            if r < dim {
                init[c].mean[r]
            } else {
                init[c].log_var[r - dim]
            }
        });
        let sizes: Vec<usize> = tasks.iter().map(NormTask::len).collect();
        Self {
            shape,
            cfg,
            tasks,
            hyper: HyperPrior::new(cfg, shape.n_params(), shape.output_dim),
            adam: Adam::new(AdamConfig::with_lr(cfg.lr), phi.len()),
            phi,
            task_stream: EpochStream::new(tasks.len()),
            point_streams: sizes.iter().map(|&m| EpochStream::new(m)).collect(),
            prefactor: mll_prefactor(&sizes),
            samples: vec![
                NetSample {
                    fresh: true,
                    ..Default::default()
                };
                init.len() * cfg.samples_per_prior
            ],
            sig: vec![Vec::new(); init.len()],
            score: DMatrix::zeros(0, 0),
            dir: DMatrix::zeros(0, 0),
        }
    }

    /// The current priors.
    pub fn priors(&self) -> Vec<DiagGaussian> {
        let dim = self.phi.nrows() / 2;
        self.phi
            .column_iter()
            .map(|c| DiagGaussian {
                mean: c.rows(0, dim).iter().copied().collect(),
                log_var: c.rows(dim, dim).iter().copied().collect(),
            })
            .collect()
    }

    /// Draws a meta-batch: the chosen tasks' minibatches side by side and their column segments.
    fn meta_batch<R: Rng>(&mut self, rng: &mut R) -> MetaBatch {
        let ids = self.task_stream.next_batch(self.cfg.meta_batch_size, rng);
        let (mut bx, mut by, mut segs) = (Vec::new(), Vec::new(), Vec::new());
        for &t in &ids {
            let idx = self.point_streams[t].next_batch(self.cfg.batch_size, rng);
            segs.push((bx.len() / self.shape.input_dim, idx.len()));
            gather(&self.tasks[t], &idx, &mut bx, &mut by);
        }
        let n = bx.len() / self.shape.input_dim;
        (
            DMatrix::from_column_slice(self.shape.input_dim, n, &bx),
            DMatrix::from_column_slice(self.shape.output_dim, n, &by),
            segs,
            ids,
        )
    }

    /// The estimated `log q_k` of every prior, the MLL part alone, and the gradient of `log q_k` (`2D × K`)
    /// on a given meta-batch with the current noise, without moving anything (the estimator that [`MetaLearner::step`] ascends).
    pub fn log_prob_and_score(
        &mut self,
        x: &DMatrix<f32>,
        y: &DMatrix<f32>,
        segs: &[(usize, usize)],
        ids: &[usize],
    ) -> (Vec<f64>, Vec<f64>, DMatrix<f32>) {
        let (log_prob, mll) = self.estimate(x, y, segs, ids);
        (log_prob, mll, self.score.clone())
    }

    /// [`MetaLearner::log_prob_and_score`] with the score left in `self.score`.
    #[allow(clippy::needless_range_loop)] // priors and tasks index several parallel arrays
    fn estimate(
        &mut self,
        x: &DMatrix<f32>,
        y: &DMatrix<f32>,
        segs: &[(usize, usize)],
        ids: &[usize],
    ) -> (Vec<f64>, Vec<f64>) {
        self.sample_networks(x, y, segs);
        let mll = self.mll_and_weights(segs, ids);
        self.network_gradients(x, y, segs);
        self.sum_scores();
        let (dim, phi, score) = (
            self.shape.n_params() + self.shape.output_dim,
            &self.phi,
            &mut self.score,
        );
        let mut log_prob = mll.clone();
        for (k, col) in score.as_mut_slice().chunks_exact_mut(2 * dim).enumerate() {
            let phik = &phi.as_slice()[k * 2 * dim..(k + 1) * 2 * dim];
            log_prob[k] += self.hyper.log_prob(phik, Some(col));
        }
        (log_prob, mll)
    }

    /// Draws every prior's networks `θ = μ + σ ⊙ ε` (fresh noise where due) and their per-task
    /// log-likelihoods on the batch.
    fn sample_networks(&mut self, x: &DMatrix<f32>, y: &DMatrix<f32>, segs: &[(usize, usize)]) {
        let shape = self.shape;
        let dim = shape.n_params() + shape.output_dim;
        let s_n = self.cfg.samples_per_prior;
        let phi = &self.phi;
        for (sg, c) in self
            .sig
            .iter_mut()
            .zip(phi.as_slice().chunks_exact(2 * dim))
        {
            sg.clear();
            sg.extend(
                c[dim..]
                    .iter()
                    .map(|&lv| pacoh_core::model::math::exp(0.5 * lv)),
            );
        }
        let sig = &self.sig;
        self.samples
            .par_iter_mut()
            .enumerate()
            .for_each(|(kj, sm)| {
                let k = kj / s_n;
                if sm.fresh {
                    sm.draw(dim);
                }
                let mean = &phi.as_slice()[k * 2 * dim..k * 2 * dim + dim];
                sm.theta.clear();
                sm.theta.extend(
                    mean.iter()
                        .zip(&sig[k])
                        .zip(&sm.eps)
                        .map(|((&m, &s), &e)| m + s * e),
                );
                sm.ll = particle_log_lik(shape, &sm.theta, x, y, segs, &mut sm.work);
            });
    }

    /// Per prior, the MLL estimate; per sampled network, the weight of each task's log-likelihood in its
    /// gradient (the softmax over the prior's samples, scaled as the MLL is).
    fn mll_and_weights(&mut self, segs: &[(usize, usize)], ids: &[usize]) -> Vec<f64> {
        let k_n = self.phi.ncols();
        let s_n = self.cfg.samples_per_prior;
        let sqrt_m: Vec<f64> = ids
            .iter()
            .map(|&t| (self.tasks[t].len() as f64).sqrt())
            .collect();
        let c = self.prefactor * self.tasks.len() as f64 / ids.len() as f64;
        (0..k_n)
            .map(|k| {
                let group = &mut self.samples[k * s_n..(k + 1) * s_n];
                for sm in group.iter_mut() {
                    sm.seg_w.clear();
                    sm.seg_w.resize(segs.len(), 0.0);
                }
                let mut mll = 0.0f64;
                for (i, &sq) in sqrt_m.iter().enumerate().take(segs.len()) {
                    let a: Vec<f64> = group.iter().map(|sm| sq * sm.ll[i]).collect();
                    let mx = a.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    let z: f64 = a.iter().map(|v| (v - mx).exp()).sum();
                    mll += c * (mx + z.ln() - (s_n as f64).ln());
                    for (sm, &aj) in group.iter_mut().zip(&a) {
                        sm.seg_w[i] = c * sq * (aj - mx).exp() / z;
                    }
                }
                mll
            })
            .collect()
    }

    /// Per sampled network, ∂/∂θ of its weighted log-likelihoods.
    fn network_gradients(&mut self, x: &DMatrix<f32>, y: &DMatrix<f32>, segs: &[(usize, usize)]) {
        let shape = self.shape;
        let dim = shape.n_params() + shape.output_dim;
        // per network: ∂/∂θ; through θ = μ + σ ⊙ ε it is ∂/∂μ, and ∂/∂lv = ∂/∂θ ⊙ ½σ ⊙ ε
        self.samples.par_iter_mut().for_each(|sm| {
            sm.grad.resize(dim, 0.0);
            particle_log_lik_grad(
                shape,
                &sm.theta,
                x,
                y,
                segs,
                &sm.seg_w,
                &mut sm.work,
                &mut sm.grad,
            );
        });
    }

    /// The score of every prior from its networks' gradients: through `θ = μ + σ ⊙ ε`, `Σ_j g_j` for the means
    /// and `½σ ⊙ Σ_j g_j ⊙ ε_j` for the log-variances.
    fn sum_scores(&mut self) {
        let dim = self.shape.n_params() + self.shape.output_dim;
        let k_n = self.phi.ncols();
        let s_n = self.cfg.samples_per_prior;
        let sig = &self.sig;
        let score = &mut self.score;
        if score.shape() != (2 * dim, k_n) {
            *score = DMatrix::zeros(2 * dim, k_n);
        }
        // the sums over each prior's networks, in network order (the same bits for any number of threads),
        // by blocks of coordinates in parallel: Σ_j g_j for the means, ½σ ⊙ Σ_j g_j ⊙ ε_j for the log-variances
        const BLOCK: usize = 1024;
        let samples = &self.samples;
        score
            .as_mut_slice()
            .par_chunks_mut(2 * dim)
            .enumerate()
            .for_each(|(k, col)| {
                let group = &samples[k * s_n..(k + 1) * s_n];
                let (col_m, col_lv) = col.split_at_mut(dim);
                let means = || {
                    col_m
                        .par_chunks_mut(BLOCK)
                        .enumerate()
                        .for_each(|(b, out)| {
                            out.fill(0.0);
                            for sm in group {
                                for (c, g) in out.iter_mut().zip(&sm.grad[b * BLOCK..]) {
                                    *c += g;
                                }
                            }
                        })
                };
                let log_vars = || {
                    col_lv
                        .par_chunks_mut(BLOCK)
                        .enumerate()
                        .for_each(|(b, out)| {
                            out.fill(0.0);
                            for sm in group {
                                let (g, e) = (&sm.grad[b * BLOCK..], &sm.eps[b * BLOCK..]);
                                for ((c, g), e) in out.iter_mut().zip(g).zip(e) {
                                    *c += g * e;
                                }
                            }
                            for (c, s) in out.iter_mut().zip(&sig[k][b * BLOCK..]) {
                                *c *= 0.5 * s;
                            }
                        })
                };
                rayon::join(means, log_vars);
            });
    }

    /// Draws fresh noise `ε` for every sampled network: one seed per network drawn in order from `rng`,
    /// so that the noise does not depend on the number of threads.
    fn draw_noise<R: Rng>(&mut self, rng: &mut R) {
        for sm in &mut self.samples {
            sm.seed = rng.random();
            // drawn inside the next forward pass, in parallel (one region per step fewer)
            sm.fresh = true;
        }
    }

    /// One SVGD step on the priors.
    pub fn step<R: Rng>(&mut self, rng: &mut R) -> StepStats {
        let (x, y, segs, ids) = self.meta_batch(rng);
        self.draw_noise(rng);
        let (log_prob, mll) = self.estimate(&x, &y, &segs, &ids);
        svgd::ascend(
            &mut self.phi,
            &mut self.score,
            self.cfg.bandwidth,
            1.0,
            &mut self.adam,
            &mut self.dir,
        );
        let k = log_prob.len() as f64;
        StepStats {
            log_prob: log_prob.iter().sum::<f64>() / k,
            mll: mll.iter().sum::<f64>() / k,
        }
    }
}

/// Meta-trains priors: `cfg.iterations` SVGD steps from the reference's initialisation; `progress(step,
/// stats, learner)` after every step (the learner, e.g. to save intermediate priors).
pub fn meta_train<R: Rng + Send>(
    shape: &MlpShape,
    cfg: &MetaConfig,
    tasks: &[NormTask],
    rng: &mut R,
    mut progress: impl FnMut(usize, StepStats, &MetaLearner<'_>) + Send,
) -> Vec<DiagGaussian> {
    let init = init_priors(shape, cfg.priors, cfg.samples_per_prior, rng);
    let mut learner = MetaLearner::new(shape, cfg, tasks, &init);
    svgd::on_worker(|| {
        for it in 0..cfg.iterations {
            let st = learner.step(rng);
            progress(it, st, &learner);
        }
    });
    learner.priors()
}

/// Meta-learned priors as saved by `pacoh meta-train`: the network shape, the normalisation fitted on the
/// meta-training data, what the outputs are, and the K priors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Priors {
    /// Network shape.
    pub shape: MlpShape,
    /// Standardisation of the meta-training data (adaptation and prediction use it too).
    pub norm: pacoh_core::NormStats,
    /// What the outputs are.
    pub target: pacoh_core::Target,
    /// The K priors over `[network parameters | log σ per output]`.
    pub priors: Vec<DiagGaussian>,
}

impl Priors {
    /// Checks that the sizes agree and every value is finite.
    pub fn validate(&self) -> anyhow::Result<()> {
        let dim = self.shape.n_params() + self.shape.output_dim;
        crate::bayes::bnn::check_shape_and_norm(&self.shape, &self.norm)?;
        if self.priors.is_empty() {
            anyhow::bail!("no prior in the file");
        }
        for (k, p) in self.priors.iter().enumerate() {
            if p.mean.len() != dim || p.log_var.len() != dim {
                anyhow::bail!(
                    "prior {k} has {} coordinates, the network needs {dim}",
                    p.mean.len()
                );
            }
            if !p.mean.iter().chain(&p.log_var).all(|v| v.is_finite()) {
                anyhow::bail!("prior {k} has a non-finite value");
            }
        }
        Ok(())
    }

    /// Posterior inference on a target task (data units): `cfg.particles_per_prior` particles drawn from
    /// each prior, then SVGD, particle `l` of group `k` under prior `k` → K·L networks.
    pub fn adapt<R: Rng + Send>(
        &self,
        task: &crate::data::Task,
        cfg: &crate::bayes::bnn::PosteriorConfig,
        rng: &mut R,
        progress: impl FnMut(usize, f64) + Send,
    ) -> crate::bayes::bnn::Posterior {
        let t = crate::data::normalize_task(&self.norm, task);
        let l = cfg.particles_per_prior;
        let init = crate::bayes::bnn::sample_from_priors(&self.priors, l, rng);
        let particles =
            crate::bayes::bnn::fit(&self.shape, &self.priors, l, init, &t, cfg, rng, progress);
        crate::bayes::bnn::Posterior {
            shape: self.shape.clone(),
            norm: self.norm.clone(),
            target: self.target,
            particles,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pacoh_core::Activation;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn prefactor_is_that_of_eq_2() {
        assert!((mll_prefactor(&[5; 20]) - 1.0 / 11.0).abs() < 1e-12);
        // harmonic mean of 2 and 6 is 3 → 1/(√6 + 1)
        assert!((mll_prefactor(&[2, 6]) - 1.0 / (6f64.sqrt() + 1.0)).abs() < 1e-12);
    }

    #[test]
    fn hyper_prior_gradient_matches_finite_differences() {
        let cfg = MetaConfig::default();
        let hp = HyperPrior::new(&cfg, 3, 1);
        let phi = [0.1f32, -0.2, 0.3, -7.5, -2.0, -3.5, -2.5, -4.1];
        let mut g = vec![0.0f32; 8];
        hp.log_prob(&phi, Some(&mut g));
        for k in 0..8 {
            let (mut a, mut b) = (phi, phi);
            a[k] += 1e-2;
            b[k] -= 1e-2;
            let fd = (hp.log_prob(&a, None) - hp.log_prob(&b, None)) / 2e-2;
            assert!(
                (fd - f64::from(g[k])).abs() < 1e-3 * (1.0 + fd.abs()),
                "{k}: {fd} vs {}",
                g[k]
            );
        }
    }

    /// The score of the MLL estimator (fixed meta-batch and noise) against central finite differences of
    /// the estimate itself, over every coordinate of every prior particle.
    #[test]
    fn mll_score_matches_central_finite_differences() {
        check_mll_score(vec![6, 5], |dim| (0..2 * dim).collect());
    }

    #[test]
    fn mll_score_matches_finite_differences_across_coordinate_blocks() {
        // 1 154 coordinates per half: the score's sums run in blocks of 1 024, so the coordinates around the
        // block boundary, in the mean half and in the log-variance half, go through both blocks' offsets
        check_mll_score(vec![32, 32], |dim| {
            assert!(dim > 1024);
            [0, 1]
                .into_iter()
                .chain(1020..1027)
                .chain([dim - 2, dim - 1])
                .flat_map(|c| [c, dim + c])
                .collect()
        });
    }

    /// The meta-learner's score of a 1 → `hidden` → 1 tanh network against central differences of its
    /// `log q_k`, at the coordinates `coords(dim)` of both priors' `[mean | log-var]` columns (`dim` entries
    /// each).
    fn check_mll_score(hidden: Vec<usize>, coords: impl FnOnce(usize) -> Vec<usize>) {
        let shape = MlpShape {
            input_dim: 1,
            hidden,
            output_dim: 1,
            activation: Activation::Tanh,
        };
        let shape = &shape;
        let dim = shape.n_params() + 1;
        let coords = coords(dim);
        let cfg = MetaConfig {
            priors: 2,
            samples_per_prior: 3,
            meta_batch_size: 2,
            batch_size: 3,
            ..Default::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let tasks: Vec<NormTask> = (0..3)
            .map(|t| NormTask {
                x: DMatrix::from_fn(1, 4, |_, c| c as f32 * 0.5 - 1.0),
                y: DMatrix::from_fn(1, 4, |_, c| (c as f32 + t as f32).sin()),
            })
            .collect();
        let mut init = init_priors(shape, 2, 3, &mut rng);
        // likelihood std near 0.3 so that the log-likelihoods (and their softmax) are moderate
        for p in &mut init {
            let d = p.dim();
            p.mean[d - 1] = -1.2;
            p.log_var[d - 1] = -3.0;
        }
        let mut learner = MetaLearner::new(shape, &cfg, &tasks, &init);
        let (x, y, segs, ids) = learner.meta_batch(&mut rng);
        assert_eq!(dim, learner.phi.nrows() / 2);
        learner.draw_noise(&mut rng);
        let (lp, _, score) = learner.log_prob_and_score(&x, &y, &segs, &ids);
        let base = learner.phi.clone();
        let h = 1e-2f32;
        let mut worst = 0.0f64;
        for k in 0..2 {
            for &r in &coords {
                learner.phi = base.clone();
                learner.phi[(r, k)] += h;
                let up = learner.log_prob_and_score(&x, &y, &segs, &ids).0[k];
                learner.phi = base.clone();
                learner.phi[(r, k)] -= h;
                let dn = learner.log_prob_and_score(&x, &y, &segs, &ids).0[k];
                let fd = (up - dn) / (2.0 * f64::from(h));
                worst = worst.max((fd - f64::from(score[(r, k)])).abs() / (1.0 + fd.abs()));
            }
        }
        assert!(lp.iter().all(|v| v.is_finite()));
        assert!(worst < 5e-3, "worst relative error {worst}");
    }
}

/// End-to-end statistics of the learners on the sinusoid family (small sizes so that they run in seconds).
#[cfg(test)]
mod learning_tests {
    use super::*;
    use crate::bayes::bnn::{Posterior, PosteriorConfig};
    use crate::bayes::metrics::evaluate;
    use crate::data::sinusoid::SinusoidTask;
    use crate::data::{Dataset, Task, normalize_all};
    use pacoh_core::{Activation, Target};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// `n` sinusoid tasks of `points` points each, roughly standardised (x / 3, y − 5).
    fn sinusoid_tasks(n: usize, points: usize, rng: &mut ChaCha8Rng) -> Vec<NormTask> {
        (0..n)
            .map(|_| {
                let t = SinusoidTask::draw(rng);
                let p = t.points(points, rng);
                NormTask {
                    x: nalgebra::DMatrix::from_fn(1, points, |_, c| (p[c].0 / 3.0) as f32),
                    y: nalgebra::DMatrix::from_fn(1, points, |_, c| (p[c].1 - 5.0) as f32),
                }
            })
            .collect()
    }

    /// A narrow family: `A·sin(x) + c` with `A ~ U(0.9, 1.1)`, `c ~ N(0, 0.1²)`, `x ~ U(−3, 3)`, noise 0.05.
    fn narrow_task(n: usize, label: &str, rng: &mut ChaCha8Rng) -> (Task, Task) {
        let a: f64 = rng.random_range(0.9..1.1);
        let c: f64 = 0.1 * rng.sample::<f64, _>(rand_distr::StandardNormal);
        let mut draw = |n: usize| {
            let xs: Vec<f64> = (0..n).map(|_| rng.random_range(-3.0..3.0)).collect();
            let ys: Vec<f64> = xs
                .iter()
                .map(|&x| a * x.sin() + c + 0.05 * rng.sample::<f64, _>(rand_distr::StandardNormal))
                .collect();
            Task {
                label: label.into(),
                x: xs.iter().map(|&v| v as f32).collect(),
                y: ys.iter().map(|&v| v as f32).collect(),
                episodes: None,
            }
        };
        (draw(n), draw(100))
    }

    /// Priors meta-learned on tasks of a narrow family give a lower test NLL (and RMSE) on new tasks of
    /// that family than the fixed prior does, from the same few context points. Summed over 10 tasks: a
    /// 5-point posterior's NLL is heavy-tailed (one overconfident task can score 20 where most score 1), and
    /// with 5 tasks the comparison turned on the random stream alone.
    #[test]
    fn meta_learned_prior_beats_the_fixed_prior_on_a_narrow_family() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let train = Dataset {
            input_names: vec!["x".into()],
            output_names: vec!["y".into()],
            target: Target::Absolute,
            tasks: (0..12)
                .map(|i| narrow_task(20, &i.to_string(), &mut rng).0)
                .collect(),
        };
        let (norm, tasks) = normalize_all(&train);
        let shape = MlpShape {
            input_dim: 1,
            hidden: vec![16, 16],
            output_dim: 1,
            activation: Activation::Tanh,
        };
        let mcfg = MetaConfig {
            priors: 2,
            samples_per_prior: 4,
            batch_size: 10,
            iterations: 1500,
            lr: 5e-3,
            ..Default::default()
        };
        let priors = Priors {
            priors: meta_train(&shape, &mcfg, &tasks, &mut rng, |_, _, _| {}),
            shape: shape.clone(),
            norm,
            target: Target::Absolute,
        };
        let pcfg = PosteriorConfig {
            iterations: 300,
            lr: 1e-2,
            particles_per_prior: 3,
            particles: 6,
            ..Default::default()
        };
        let (mut meta_nll, mut flat_nll, mut meta_rmse, mut flat_rmse) = (0.0, 0.0, 0.0, 0.0);
        for i in 0..10 {
            let (ctx, q) = narrow_task(5, "t", &mut rng);
            let ctx = Dataset {
                tasks: vec![ctx],
                ..train.clone()
            };
            let meta = priors.adapt(&ctx.tasks[0], &pcfg, &mut rng, |_, _| {});
            let flat = Posterior::fit_fixed_prior(&shape, &ctx, 0, &pcfg, &mut rng, |_, _| {});
            let (m, f) = (
                evaluate(&meta.predict(&q.x), &q.y),
                evaluate(&flat.predict(&q.x), &q.y),
            );
            eprintln!("task {i}: meta {m:?} flat {f:?}");
            meta_nll += m.nll;
            flat_nll += f.nll;
            meta_rmse += m.rmse;
            flat_rmse += f.rmse;
        }
        assert!(
            meta_nll < flat_nll,
            "NLL meta {meta_nll} vs fixed prior {flat_nll}"
        );
        assert!(
            meta_rmse < flat_rmse,
            "RMSE meta {meta_rmse} vs fixed prior {flat_rmse}"
        );
    }

    #[test]
    fn the_same_seed_gives_the_same_priors_and_posterior() {
        let run = |seed: u64| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let tasks = sinusoid_tasks(4, 6, &mut rng);
            let shape = MlpShape {
                input_dim: 1,
                hidden: vec![8],
                output_dim: 1,
                activation: Activation::Relu,
            };
            let cfg = MetaConfig {
                priors: 2,
                samples_per_prior: 3,
                iterations: 20,
                meta_batch_size: 2,
                batch_size: 3,
                ..Default::default()
            };
            let pr = meta_train(&shape, &cfg, &tasks, &mut rng, |_, _, _| {});
            let pcfg = PosteriorConfig {
                iterations: 20,
                batch_size: 4,
                particles_per_prior: 2,
                ..Default::default()
            };
            let post = crate::bayes::bnn::fit(
                &shape,
                &pr,
                2,
                crate::bayes::bnn::sample_from_priors(&pr, 2, &mut rng),
                &tasks[0],
                &pcfg,
                &mut rng,
                |_, _| {},
            );
            (pr, post)
        };
        let (a, b) = (run(7), run(7));
        assert_eq!(a.0, b.0);
        assert_eq!(a.1, b.1);
        assert_ne!(a.0, run(8).0);
    }

    #[test]
    fn priors_do_not_depend_on_the_number_of_threads() {
        // 1 → 32 → 32 → 1: 2·D = 2 308 coordinates per prior, more than one block of the parallel score sum
        let shape = MlpShape {
            input_dim: 1,
            hidden: vec![32, 32],
            output_dim: 1,
            activation: Activation::Relu,
        };
        let tasks = sinusoid_tasks(5, 5, &mut ChaCha8Rng::seed_from_u64(3));
        let cfg = MetaConfig {
            iterations: 15,
            ..Default::default()
        };
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("thread pool");
            pool.install(|| {
                let mut rng = ChaCha8Rng::seed_from_u64(11);
                meta_train(&shape, &cfg, &tasks, &mut rng, |_, _, _| {})
            })
        };
        let one = run(1);
        assert!(one.iter().all(|p| p.mean.iter().all(|v| v.is_finite())));
        assert_eq!(one, run(3), "1 thread vs 3 threads");
    }
}

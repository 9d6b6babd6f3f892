//! BNN posteriors by SVGD (the PACOH-RL paper §III): L particles, each a network plus its likelihood log-std, moved by
//! eq. (1) towards `p(θ | D) ∝ p(D | θ)^τ · P(θ)`.
//!
//! A particle is one flat vector `θ = [network parameters (training layout, see [`crate::numerics::net`]) | log σ per
//! output]`. The score of a particle on a minibatch `B` of the task's `n` points is the gradient of
//!
//! ```text
//! (1/|B|) Σ_{(x,y)∈B} Σ_d ln N(y_d; f_θ(x)_d, σ_d²)  +  c(n) · [ w · ln P_nn(θ_nn) + ln P_σ(log σ) ]
//! ```
//!
//! with `c(n) = 1/n` (the reference's BNN: exactly the log-posterior divided by `n`, the prior term scaled
//! by the **dataset** size, not the minibatch size as in the reference's RL agent) or `1/√n` (the tempered
//! posterior `p(D|θ)^{1/√n} P(θ)` of the PACOH-RL paper §IV, `prior_scaling = "sqrt-dataset-size"`), and the prior weight `w`
//! (0.1). The prior is a fixed isotropic Gaussian, or, after meta-learning, particle `l` of group `k` uses
//! the `k`-th meta-learned prior (`K·L` particles in all).

use nalgebra::DMatrix;
use pacoh_core::{NormStats, Target};
use rand::Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::bayes::ensemble::Ensemble;
use crate::bayes::svgd::{self, Bandwidth};
use crate::data::{EpochStream, NormTask, gather, normalize_inputs};
use crate::numerics::density::{
    DiagGaussian, Segment, WeightedGaussian, segment_log_lik, segment_log_lik_grad,
};
use crate::numerics::net::{self, MlpShape, Tape};
use crate::numerics::optim::{Adam, AdamConfig};

/// How the prior term is scaled against the average log-likelihood.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PriorScaling {
    /// `1/n`: the log-posterior divided by the dataset size (the reference's regression BNN).
    DatasetSize,
    /// `1/√n`: the tempered posterior `p(D|θ)^{1/√n} P(θ)` (the PACOH-RL paper §IV).
    SqrtDatasetSize,
}

/// Settings of posterior inference (the reference's meta-test defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PosteriorConfig {
    /// SVGD steps.
    pub iterations: usize,
    /// Adam step size.
    pub lr: f64,
    /// Points per minibatch (all points when the task has fewer).
    pub batch_size: usize,
    /// RBF kernel length scale.
    pub bandwidth: Bandwidth,
    /// Weight `w` of the network parameters' prior term (the likelihood std's prior has weight 1).
    pub prior_weight: f64,
    /// Scaling of the prior term.
    pub prior_scaling: PriorScaling,
    /// Posterior particles per meta-learned prior (L; K·L in all).
    pub particles_per_prior: usize,
    /// Particles of the BNN with the fixed prior (no meta-learning).
    pub particles: usize,
    /// Weight of SVGD's repulsion term (1: eq. (1) of the PACOH-RL paper; see [`crate::bayes::svgd::weighted_direction`]).
    pub repulsion: f64,
    /// Std of the fixed isotropic prior over the network parameters.
    pub prior_std: f64,
    /// Mean of the fixed prior over the likelihood log-std (also the particles' initial log-std).
    pub likelihood_prior_mean: f64,
    /// Std of the fixed prior over the likelihood log-std.
    pub likelihood_prior_std: f64,
}

impl Default for PosteriorConfig {
    fn default() -> Self {
        Self {
            iterations: 5000,
            lr: 1e-3,
            batch_size: 5,
            bandwidth: Bandwidth::Fixed(10.0),
            prior_weight: 0.1,
            prior_scaling: PriorScaling::DatasetSize,
            particles_per_prior: 5,
            particles: 15,
            repulsion: 1.0,
            prior_std: 0.1,
            likelihood_prior_mean: 0.1f64.ln(),
            likelihood_prior_std: 1.0,
        }
    }
}

/// Scratch of one particle's forward and backward pass.
#[derive(Clone, Debug, Default)]
pub(crate) struct Work {
    tape: Tape,
    d_out: DMatrix<f32>,
}

/// Forward pass of particle `theta` on `x`: the average log-likelihood of each segment of `y`.
pub(crate) fn particle_log_lik(
    shape: &MlpShape,
    theta: &[f32],
    x: &DMatrix<f32>,
    y: &DMatrix<f32>,
    segs: &[Segment],
    work: &mut Work,
) -> Vec<f64> {
    let p = shape.n_params();
    net::forward(shape, &theta[..p], x, &mut work.tape);
    segment_log_lik(work.tape.output(), y, &theta[p..], segs)
}

/// Backward pass after [`particle_log_lik`]: writes the gradient of `Σ_seg w_seg · ll_seg` with respect to
/// `theta` into `grad` (overwritten).
#[allow(clippy::too_many_arguments)]
pub(crate) fn particle_log_lik_grad(
    shape: &MlpShape,
    theta: &[f32],
    x: &DMatrix<f32>,
    y: &DMatrix<f32>,
    segs: &[Segment],
    seg_weights: &[f64],
    work: &mut Work,
    grad: &mut [f32],
) {
    let p = shape.n_params();
    let (g_nn, g_s) = grad.split_at_mut(p);
    g_s.fill(0.0);
    segment_log_lik_grad(
        work.tape.output(),
        y,
        &theta[p..],
        segs,
        seg_weights,
        &mut work.d_out,
        g_s,
    );
    net::backward(shape, &theta[..p], x, &mut work.tape, &work.d_out, g_nn);
}

/// The fixed isotropic prior of the BNN without meta-learning: `N(0, prior_std²)` over the network
/// parameters, `N(likelihood_prior_mean, likelihood_prior_std²)` over each log-std.
pub fn fixed_prior(shape: &MlpShape, cfg: &PosteriorConfig) -> DiagGaussian {
    let (p, d) = (shape.n_params(), shape.output_dim);
    let mut mean = vec![0.0f32; p];
    mean.extend(std::iter::repeat_n(cfg.likelihood_prior_mean as f32, d));
    let mut log_var = vec![(2.0 * cfg.prior_std.ln()) as f32; p];
    log_var.extend(std::iter::repeat_n(
        (2.0 * cfg.likelihood_prior_std.ln()) as f32,
        d,
    ));
    DiagGaussian { mean, log_var }
}

/// Initial particles of the BNN without meta-learning: the reference's network initialisation (Glorot
/// weights, zero biases) and log-std `likelihood_prior_mean`.
pub fn fixed_prior_init<R: Rng>(
    shape: &MlpShape,
    cfg: &PosteriorConfig,
    n: usize,
    rng: &mut R,
) -> Vec<Vec<f32>> {
    let p = shape.n_params();
    (0..n)
        .map(|_| {
            let mut th = vec![0.0f32; p + shape.output_dim];
            shape.glorot_init(rng, &mut th[..p]);
            th[p..].fill(cfg.likelihood_prior_mean as f32);
            th
        })
        .collect()
}

/// `per_prior` draws `θ = μ + exp(½ log_var) ⊙ ε` from each prior, prior by prior.
pub fn sample_from_priors<R: Rng>(
    priors: &[DiagGaussian],
    per_prior: usize,
    rng: &mut R,
) -> Vec<Vec<f32>> {
    let mut out = Vec::with_capacity(priors.len() * per_prior);
    for pr in priors {
        for _ in 0..per_prior {
            out.push(
                pr.mean
                    .iter()
                    .zip(&pr.log_var)
                    .map(|(&m, &lv)| {
                        let e: f64 = rng.sample(StandardNormal);
                        (f64::from(m) + (0.5 * f64::from(lv)).exp() * e) as f32
                    })
                    .collect(),
            );
        }
    }
    out
}

/// A trained posterior: `particles` networks (with their learned likelihood std), the normalisation they
/// were trained in, and what their outputs mean.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Posterior {
    /// The network shape of every particle.
    pub shape: MlpShape,
    /// Input/output standardisation (the particles work in normalised units).
    pub norm: NormStats,
    /// What the outputs are.
    pub target: Target,
    /// The particles, `[network parameters | log σ per output]` each.
    pub particles: Vec<Vec<f32>>,
}

/// Per-particle predictions in data units.
#[derive(Clone, Debug)]
pub struct ParticlePredictions {
    /// Mean of particle `p` for output `d` at point `i`: `means[p][(d, i)]`.
    pub means: Vec<DMatrix<f32>>,
    /// Likelihood std of particle `p` for output `d`: `stds[p][d]`.
    pub stds: Vec<Vec<f32>>,
}

impl Posterior {
    /// Predictions of every particle at the points `x` (`n × input_dim`, row-major, data units).
    pub fn predict(&self, x: &[f32]) -> ParticlePredictions {
        let xn = normalize_inputs(&self.norm, x);
        let p = self.shape.n_params();
        let (means, stds) = self
            .particles
            .par_iter()
            .map(|th| {
                let mut tape = Tape::default();
                net::forward(&self.shape, &th[..p], &xn, &mut tape);
                let mut m = tape.output().clone();
                for (d, mut row) in m.row_iter_mut().enumerate() {
                    let (mu, sd) = (self.norm.output_mean[d], self.norm.output_std[d]);
                    row.apply(|v| *v = mu + sd * *v);
                }
                let s: Vec<f32> = th[p..]
                    .iter()
                    .zip(&self.norm.output_std)
                    .map(|(&ls, &sd)| ls.exp() * sd)
                    .collect();
                (m, s)
            })
            .unzip();
        ParticlePredictions { means, stds }
    }

    /// The dynamics model's predictive mean and epistemic std of the next state (the PACOH-RL paper §III: mean and
    /// population std of the particles' predictions; a delta-state model adds the state) for `n` points:
    /// `states` `n × d_s` and `actions` `n × d_a`, row-major, data units; `mean` and `std` `n × d_s`.
    /// Packs the particles ([`Ensemble`]) and splits the points over rayon's threads; a caller that
    /// predicts many batches with one posterior keeps an [`Ensemble`] instead.
    pub fn next_state_moments(
        &self,
        states: &[f32],
        actions: &[f32],
        n: usize,
        mean: &mut [f32],
        std: &mut [f32],
    ) {
        self.ensemble()
            .next_state_moments_par(states, actions, n, mean, std);
    }

    /// The particles packed for batched next-state prediction (planning).
    pub fn ensemble(&self) -> Ensemble {
        Ensemble::new(&self.shape, &self.norm, self.target, &self.particles)
    }
}

/// The posterior as the model SAC's rollouts step (its predictive mean and epistemic std of the next state).
impl crate::dynamics::BatchModel for Posterior {
    fn state_dim(&self) -> usize {
        self.shape.output_dim
    }

    fn action_dim(&self) -> usize {
        self.shape.input_dim - self.shape.output_dim
    }

    fn next_state_moments(
        &self,
        states: &[f32],
        actions: &[f32],
        n: usize,
        mean: &mut [f32],
        std: &mut [f32],
    ) {
        Posterior::next_state_moments(self, states, actions, n, mean, std);
    }
}

/// SVGD posterior inference in progress: the particles (one column each), the priors prepared with their
/// weights, Adam's state and the minibatch stream.
pub struct PosteriorSvgd<'a> {
    shape: &'a MlpShape,
    task: &'a NormTask,
    cfg: &'a PosteriorConfig,
    per_prior: usize,
    prepared: Vec<WeightedGaussian>,
    x: DMatrix<f32>,
    scores: DMatrix<f32>,
    dir: DMatrix<f32>,
    works: Vec<Work>,
    adam: Adam,
    stream: EpochStream,
}

impl<'a> PosteriorSvgd<'a> {
    /// Starts from `particles`, particle `i` under prior `priors[i / per_prior]`, on the normalised `task`.
    pub fn new(
        shape: &'a MlpShape,
        priors: &[DiagGaussian],
        per_prior: usize,
        particles: Vec<Vec<f32>>,
        task: &'a NormTask,
        cfg: &'a PosteriorConfig,
    ) -> Self {
        let n_part = particles.len();
        assert!(
            n_part > 0 && per_prior > 0 && priors.len() * per_prior >= n_part,
            "bnn: not enough priors for the particles"
        );
        assert!(!task.is_empty(), "bnn: empty task");
        let p = shape.n_params();
        let dim = p + shape.output_dim;
        let n = task.len();
        let factor = match cfg.prior_scaling {
            PriorScaling::DatasetSize => 1.0 / n as f64,
            PriorScaling::SqrtDatasetSize => 1.0 / (n as f64).sqrt(),
        };
        let w = cfg.prior_weight;
        let weight = |i: usize| if i < p { w * factor } else { factor };
        Self {
            shape,
            task,
            cfg,
            per_prior,
            prepared: priors
                .iter()
                .map(|pr| WeightedGaussian::new(pr, weight))
                .collect(),
            x: DMatrix::from_fn(dim, n_part, |r, c| particles[c][r]),
            scores: DMatrix::zeros(dim, n_part),
            dir: DMatrix::zeros(dim, n_part),
            works: vec![Work::default(); n_part],
            adam: Adam::new(AdamConfig::with_lr(cfg.lr), dim * n_part),
            stream: EpochStream::new(n),
        }
    }

    /// One SVGD step on a fresh minibatch; returns the mean (over particles) of the objective.
    pub fn step<R: Rng>(&mut self, rng: &mut R) -> f64 {
        let (shape, task) = (self.shape, self.task);
        let dim = self.x.nrows();
        let n_part = self.x.ncols();
        let batch;
        let (xb, yb) = if self.cfg.batch_size >= task.len() {
            (&task.x, &task.y)
        } else {
            let idx = self.stream.next_batch(self.cfg.batch_size, rng);
            let (mut bx, mut by) = (Vec::new(), Vec::new());
            gather(task, &idx, &mut bx, &mut by);
            batch = (
                DMatrix::from_column_slice(task.x.nrows(), idx.len(), &bx),
                DMatrix::from_column_slice(task.y.nrows(), idx.len(), &by),
            );
            (&batch.0, &batch.1)
        };
        let (prepared, per_prior) = (&self.prepared, self.per_prior);
        let objective: f64 = self
            .scores
            .as_mut_slice()
            .par_chunks_mut(dim)
            .zip(self.x.as_slice().par_chunks(dim))
            .zip(self.works.par_iter_mut())
            .enumerate()
            .map(|(i, ((g, th), work))| {
                particle_objective(shape, &prepared[i / per_prior], th, xb, yb, work, g)
            })
            .sum::<f64>()
            / n_part as f64;
        svgd::ascend(
            &mut self.x,
            &mut self.scores,
            self.cfg.bandwidth,
            self.cfg.repulsion,
            &mut self.adam,
            &mut self.dir,
        );
        objective
    }

    /// The particles.
    pub fn particles(&self) -> Vec<Vec<f32>> {
        self.x
            .column_iter()
            .map(|c| c.iter().copied().collect())
            .collect()
    }
}

/// The objective of one particle on a batch (average log-likelihood plus the weighted, scaled prior term;
/// see the module docs), its gradient written into `grad`.
fn particle_objective(
    shape: &MlpShape,
    prior: &WeightedGaussian,
    theta: &[f32],
    x: &DMatrix<f32>,
    y: &DMatrix<f32>,
    work: &mut Work,
    grad: &mut [f32],
) -> f64 {
    let segs = [(0usize, x.ncols())];
    let ll = particle_log_lik(shape, theta, x, y, &segs, work)[0];
    particle_log_lik_grad(shape, theta, x, y, &segs, &[1.0], work, grad);
    ll + prior.log_prob(theta, Some(grad))
}

impl PosteriorSvgd<'_> {
    /// Particle `i`'s objective on the whole task and its gradient (what [`PosteriorSvgd::step`] ascends
    /// on a full batch).
    pub fn objective(&self, i: usize, theta: &[f32], grad: &mut [f32]) -> f64 {
        grad.fill(0.0);
        let mut work = Work::default();
        particle_objective(
            self.shape,
            &self.prepared[i / self.per_prior],
            theta,
            &self.task.x,
            &self.task.y,
            &mut work,
            grad,
        )
    }
}

/// Runs `cfg.iterations` SVGD steps ([`PosteriorSvgd`]) and returns the particles; `progress(step,
/// objective)` after every step.
#[allow(clippy::too_many_arguments)]
pub fn fit<R: Rng + Send>(
    shape: &MlpShape,
    priors: &[DiagGaussian],
    per_prior: usize,
    particles: Vec<Vec<f32>>,
    task: &NormTask,
    cfg: &PosteriorConfig,
    rng: &mut R,
    mut progress: impl FnMut(usize, f64) + Send,
) -> Vec<Vec<f32>> {
    let mut post = PosteriorSvgd::new(shape, priors, per_prior, particles, task, cfg);
    svgd::on_worker(|| {
        for it in 0..cfg.iterations {
            let obj = post.step(rng);
            progress(it, obj);
        }
    });
    post.particles()
}

/// Checks that a shape is usable and that normalisation statistics fit it.
pub fn check_shape_and_norm(shape: &MlpShape, norm: &NormStats) -> anyhow::Result<()> {
    if shape.input_dim == 0
        || shape.output_dim == 0
        || shape.hidden.is_empty()
        || shape.hidden.contains(&0)
    {
        anyhow::bail!("unusable network shape {shape:?}");
    }
    norm.validate(shape.input_dim, shape.output_dim)
        .map_err(|e| anyhow::anyhow!("normalisation statistics: {e}"))
}

impl Posterior {
    /// Checks that the sizes agree and every value is finite.
    pub fn validate(&self) -> anyhow::Result<()> {
        check_shape_and_norm(&self.shape, &self.norm)?;
        let dim = self.shape.n_params() + self.shape.output_dim;
        if self.particles.is_empty() {
            anyhow::bail!("no particle in the posterior");
        }
        for (i, p) in self.particles.iter().enumerate() {
            if p.len() != dim {
                anyhow::bail!(
                    "particle {i} has {} values, the network needs {dim}",
                    p.len()
                );
            }
            if !p.iter().all(|v| v.is_finite()) {
                anyhow::bail!("particle {i} has a non-finite value");
            }
        }
        Ok(())
    }

    /// The BNN without meta-learning on a task (data units): normalisation fitted on the task itself,
    /// `cfg.particles` particles from the reference's initialisation, the fixed isotropic prior.
    pub fn fit_fixed_prior<R: Rng + Send>(
        shape: &MlpShape,
        data: &crate::data::Dataset,
        task: usize,
        cfg: &PosteriorConfig,
        rng: &mut R,
        progress: impl FnMut(usize, f64) + Send,
    ) -> Posterior {
        let one = crate::data::Dataset {
            input_names: data.input_names.clone(),
            output_names: data.output_names.clone(),
            target: data.target,
            tasks: vec![data.tasks[task].clone()],
        };
        let norm = crate::data::fit_normalization(&one);
        let t = crate::data::normalize_task(&norm, &one.tasks[0]);
        let init = fixed_prior_init(shape, cfg, cfg.particles, rng);
        let prior = fixed_prior(shape, cfg);
        let particles = fit(
            shape,
            std::slice::from_ref(&prior),
            cfg.particles,
            init,
            &t,
            cfg,
            rng,
            progress,
        );
        Posterior {
            shape: shape.clone(),
            norm,
            target: data.target,
            particles,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::normalize_task;
    use pacoh_core::Activation;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn shape() -> MlpShape {
        MlpShape {
            input_dim: 1,
            hidden: vec![16, 16],
            output_dim: 1,
            activation: Activation::Tanh,
        }
    }

    #[test]
    fn score_matches_central_finite_differences() {
        let s = shape();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let cfg = PosteriorConfig::default();
        let prior = fixed_prior(&s, &cfg);
        let th = sample_from_priors(std::slice::from_ref(&prior), 1, &mut rng).remove(0);
        let x = DMatrix::from_fn(1, 6, |_, c| c as f32 * 0.3 - 0.8);
        let y = DMatrix::from_fn(1, 6, |_, c| (c as f32 * 0.7).sin());
        let segs = [(0, 2), (2, 4)];
        let sw = [0.4, 1.7];
        let obj = |th: &[f32]| -> f64 {
            let mut w = Work::default();
            let ll = particle_log_lik(&s, th, &x, &y, &segs, &mut w);
            ll[0] * sw[0] + ll[1] * sw[1] + prior.log_prob(th, |_| 0.05, None)
        };
        let mut w = Work::default();
        particle_log_lik(&s, &th, &x, &y, &segs, &mut w);
        let mut g = vec![0.0; th.len()];
        particle_log_lik_grad(&s, &th, &x, &y, &segs, &sw, &mut w, &mut g);
        prior.log_prob(&th, |_| 0.05, Some(&mut g));
        let h = 1e-2f32;
        let mut worst = 0.0f64;
        for k in 0..th.len() {
            let (mut a, mut b) = (th.clone(), th.clone());
            a[k] += h;
            b[k] -= h;
            let fd = (obj(&a) - obj(&b)) / (2.0 * f64::from(h));
            worst = worst.max((fd - f64::from(g[k])).abs() / (1.0 + fd.abs()));
        }
        assert!(worst < 5e-3, "worst relative error {worst}");
    }

    /// The objective the posterior ascends: the average log-likelihood plus c(n)·(w·ln P_nn + ln P_σ), for
    /// both scalings, and its gradient against central differences.
    #[test]
    fn posterior_objective_weights_the_prior_terms_and_matches_finite_differences() {
        let s = shape();
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let task = NormTask {
            x: DMatrix::from_fn(1, 7, |_, c| c as f32 * 0.3 - 1.0),
            y: DMatrix::from_fn(1, 7, |_, c| (c as f32).cos()),
        };
        for (scaling, c) in [
            (PriorScaling::DatasetSize, 1.0 / 7.0),
            (PriorScaling::SqrtDatasetSize, 1.0 / 7f64.sqrt()),
        ] {
            let cfg = PosteriorConfig {
                prior_weight: 0.3,
                prior_scaling: scaling,
                ..Default::default()
            };
            let prior = fixed_prior(&s, &cfg);
            let th = sample_from_priors(std::slice::from_ref(&prior), 1, &mut rng).remove(0);
            let post = PosteriorSvgd::new(
                &s,
                std::slice::from_ref(&prior),
                1,
                vec![th.clone()],
                &task,
                &cfg,
            );
            let mut g = vec![0.0; th.len()];
            let obj = post.objective(0, &th, &mut g);
            let p = s.n_params();
            let mut w = Work::default();
            let ll = particle_log_lik(&s, &th, &task.x, &task.y, &[(0, 7)], &mut w)[0];
            let nn = prior.log_prob(&th, |i| if i < p { 1.0 } else { 0.0 }, None);
            let lik = prior.log_prob(&th, |i| if i < p { 0.0 } else { 1.0 }, None);
            let want = ll + c * (0.3 * nn + lik);
            assert!(
                (obj - want).abs() < 1e-6 * (1.0 + want.abs()),
                "{obj} vs {want}"
            );
            let h = 1e-2f32;
            for k in [0, 5, 17, p - 1, p] {
                let (mut a, mut b) = (th.clone(), th.clone());
                a[k] += h;
                b[k] -= h;
                let mut tmp = vec![0.0; th.len()];
                let fd = (post.objective(0, &a, &mut tmp) - post.objective(0, &b, &mut tmp))
                    / (2.0 * f64::from(h));
                assert!(
                    (fd - f64::from(g[k])).abs() < 5e-3 * (1.0 + fd.abs()),
                    "coordinate {k}: {fd} vs {}",
                    g[k]
                );
            }
        }
    }

    /// A BNN fitted to points in [−1, 1] is more uncertain (particles disagree more) at x = ±4.
    #[test]
    fn epistemic_std_grows_away_from_the_data() {
        let s = shape();
        let text: String = std::iter::once("task,x,y\n".to_string())
            .chain((0..16).map(|i| {
                let x = -1.0 + 2.0 * i as f64 / 15.0;
                format!("0,{x},{}\n", (2.0 * x).sin())
            }))
            .collect();
        let d = crate::data::parse_csv(&text).unwrap();
        let norm = crate::data::fit_normalization(&d);
        let task = normalize_task(&norm, &d.tasks[0]);
        let cfg = PosteriorConfig {
            iterations: 600,
            lr: 1e-2,
            batch_size: 16,
            prior_std: 1.0,
            ..Default::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let init = fixed_prior_init(&s, &cfg, 10, &mut rng);
        let prior = fixed_prior(&s, &cfg);
        let parts = fit(
            &s,
            std::slice::from_ref(&prior),
            10,
            init,
            &task,
            &cfg,
            &mut rng,
            |_, _| {},
        );
        let post = Posterior {
            shape: s,
            norm,
            target: Target::Absolute,
            particles: parts,
        };
        let pr = post.predict(&[-4.0, -0.5, 0.0, 0.5, 4.0]);
        let spread = |i: usize| {
            let v: Vec<f64> = pr.means.iter().map(|m| f64::from(m[(0, i)])).collect();
            let mu = v.iter().sum::<f64>() / v.len() as f64;
            (v.iter().map(|a| (a - mu).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
        };
        let near = spread(1).max(spread(2)).max(spread(3));
        let far = spread(0).min(spread(4));
        assert!(far > 3.0 * near, "far {far} near {near}");
        // and the fit is good near the data
        let mean0: f64 = pr.means.iter().map(|m| f64::from(m[(0, 3)])).sum::<f64>() / 10.0;
        assert!((mean0 - 1.0f64.sin()).abs() < 0.15, "{mean0}");
    }
}

//! A posterior's particles packed for planning: the next state's predictive mean and epistemic std of
//! many points, every particle's network run on point panels ([`crate::numerics::panel`]).
//!
//! [`Ensemble::new`] packs the particles' weights once; [`Ensemble::next_state_moments`] then evaluates
//! any number of points on one thread with a caller-owned [`Workspace`] (no allocation), and
//! [`Ensemble::next_state_moments_par`] splits the points over rayon's threads. Every point's result is
//! computed by the same operations in the same order whatever the split, so both agree bit for bit with
//! each other and across thread counts.

use pacoh_core::{NormStats, Target};
use rayon::prelude::*;

use crate::numerics::net::MlpShape;
use crate::numerics::panel::{LANES, PackedLayer};

/// Panels that go through one layer before the next layer starts: a particle's layer weights are read
/// once per group, and the group's activations stay in the second-level cache at the widest layers
/// (4 × 200 × 16 values, 51 KB a buffer).
const GROUP: usize = 4;

/// A posterior's particles packed for batched next-state prediction.
#[derive(Clone, Debug)]
pub struct Ensemble {
    ds: usize,
    da: usize,
    delta: bool,
    norm: NormStats,
    /// Every particle's layers, input layer first.
    particles: Vec<Vec<PackedLayer>>,
    /// The rows of the widest hidden layer's output panels.
    width: usize,
    /// The rows of an output panel ([`PackedLayer::rows`] of the output layer).
    out_rows: usize,
}

/// Scratch space of one thread's [`Ensemble::next_state_moments`]: a group of input panels, two hidden
/// buffers, and every particle's outputs for the group.
#[derive(Clone, Debug, Default)]
pub struct Workspace {
    input: Vec<f32>,
    hidden: [Vec<f32>; 2],
    outputs: Vec<f32>,
}

impl Ensemble {
    /// Packs the networks `particles` of shape `shape` (training layout, with anything after the
    /// network's parameters ignored: a posterior particle's likelihood std is not used, the planner's std
    /// is epistemic), trained in the normalisation `norm`, predicting `target`
    /// ([`crate::bayes::bnn::Posterior::ensemble`] packs a posterior).
    ///
    /// # Panics
    /// If a particle has fewer parameters than `shape` needs, or there are no particles.
    pub fn new(shape: &MlpShape, norm: &NormStats, target: Target, particles: &[Vec<f32>]) -> Self {
        assert!(!particles.is_empty(), "Ensemble: no particles");
        let n_layers = shape.n_layers();
        let particles: Vec<Vec<PackedLayer>> = particles
            .iter()
            .map(|theta| {
                let mut off = 0;
                (0..n_layers)
                    .map(|l| {
                        let (fi, fo) = shape.layer(l);
                        let w = &theta[off..off + fi * fo];
                        let b = &theta[off + fi * fo..off + fi * fo + fo];
                        off += fi * fo + fo;
                        let act = (l + 1 < n_layers).then_some(shape.activation);
                        PackedLayer::new(fi, fo, w, b, act)
                    })
                    .collect()
            })
            .collect();
        Self {
            ds: shape.output_dim,
            da: shape.input_dim - shape.output_dim,
            delta: matches!(target, Target::Delta),
            norm: norm.clone(),
            width: particles[0][..n_layers - 1]
                .iter()
                .map(PackedLayer::rows)
                .max()
                .unwrap_or(0),
            out_rows: particles[0][n_layers - 1].rows(),
            particles,
        }
    }

    /// State dimension (the networks' outputs).
    pub fn state_dim(&self) -> usize {
        self.ds
    }

    /// Action dimension.
    pub fn action_dim(&self) -> usize {
        self.da
    }

    /// A workspace sized for this ensemble.
    pub fn workspace(&self) -> Workspace {
        let fi = self.ds + self.da;
        let p = self.particles.len();
        Workspace {
            input: vec![0.0; GROUP * fi * LANES],
            hidden: std::array::from_fn(|_| vec![0.0; GROUP * self.width * LANES]),
            outputs: vec![0.0; p * GROUP * self.out_rows * LANES],
        }
    }

    /// Predictive mean and epistemic std of the next state (the PACOH-RL paper §III: the mean and the
    /// population std of the particles' predictions; a delta-state model adds the state) for `n` points:
    /// `states` `n × d_s` and `actions` `n × d_a`, row-major, data units; `mean` and `std` `n × d_s`.
    /// Runs on the calling thread; `ws` must come from [`Ensemble::workspace`] of this ensemble.
    pub fn next_state_moments(
        &self,
        ws: &mut Workspace,
        states: &[f32],
        actions: &[f32],
        n: usize,
        mean: &mut [f32],
        std: &mut [f32],
    ) {
        let (ds, da) = (self.ds, self.da);
        assert!(
            states.len() >= n * ds
                && actions.len() >= n * da
                && mean.len() >= n * ds
                && std.len() >= n * ds,
            "Ensemble::next_state_moments: buffer sizes"
        );
        for g0 in (0..n).step_by(GROUP * LANES) {
            let pts = (n - g0).min(GROUP * LANES);
            let panels = pts.div_ceil(LANES);
            self.load_inputs(ws, &states[g0 * ds..], &actions[g0 * da..], pts);
            self.run_networks(ws, panels);
            self.moments(
                ws,
                &states[g0 * ds..],
                pts,
                &mut mean[g0 * ds..],
                &mut std[g0 * ds..],
            );
        }
    }

    /// [`Ensemble::next_state_moments`] with the points split over rayon's threads (whole panels each).
    pub fn next_state_moments_par(
        &self,
        states: &[f32],
        actions: &[f32],
        n: usize,
        mean: &mut [f32],
        std: &mut [f32],
    ) {
        let (ds, da) = (self.ds, self.da);
        let per = chunk_points(n, rayon::current_num_threads());
        mean[..n * ds]
            .par_chunks_mut(per * ds)
            .zip(std[..n * ds].par_chunks_mut(per * ds))
            .enumerate()
            .for_each_init(
                || self.workspace(),
                |ws, (c, (mean, std))| {
                    let i0 = c * per;
                    let k = mean.len() / ds;
                    self.next_state_moments(
                        ws,
                        &states[i0 * ds..(i0 + k) * ds],
                        &actions[i0 * da..(i0 + k) * da],
                        k,
                        mean,
                        std,
                    );
                },
            );
    }

    /// The normalised inputs of `pts` points into the group's input panels (padding lanes zero).
    fn load_inputs(&self, ws: &mut Workspace, states: &[f32], actions: &[f32], pts: usize) {
        let (ds, da) = (self.ds, self.da);
        let fi = ds + da;
        let norm = &self.norm;
        for (q, panel) in ws
            .input
            .chunks_exact_mut(fi * LANES)
            .take(pts.div_ceil(LANES))
            .enumerate()
        {
            for l in 0..LANES {
                let i = q * LANES + l;
                for f in 0..fi {
                    panel[f * LANES + l] = if i >= pts {
                        0.0
                    } else if f < ds {
                        (states[i * ds + f] - norm.input_mean[f]) / norm.input_std[f]
                    } else {
                        (actions[i * da + f - ds] - norm.input_mean[f]) / norm.input_std[f]
                    };
                }
            }
        }
    }

    /// Every particle's network on the group's first `panels` input panels; the outputs (normalised)
    /// into `ws.outputs`, particle after particle, panel after panel.
    fn run_networks(&self, ws: &mut Workspace, panels: usize) {
        let Workspace {
            input,
            hidden,
            outputs,
        } = ws;
        let out_len = GROUP * self.out_rows * LANES;
        for (layers, out) in self.particles.iter().zip(outputs.chunks_exact_mut(out_len)) {
            let last = layers.len() - 1;
            for (l, layer) in layers.iter().enumerate() {
                // the input panels' rows: the input's width, or the previous layer's whole blocks
                let x_rows = if l == 0 {
                    layer.fan_in()
                } else {
                    layers[l - 1].rows()
                };
                let [h0, h1] = &mut *hidden;
                let (src, dst): (&[f32], &mut [f32]) = match (l, l == last, l % 2) {
                    (0, true, _) => (input, &mut *out),
                    (0, false, _) => (input, h0),
                    (_, true, 1) => (h0, &mut *out),
                    (_, true, _) => (h1, &mut *out),
                    (_, false, 1) => (h0, h1),
                    (_, false, _) => (h1, h0),
                };
                layer.apply(src, x_rows, dst, panels);
            }
        }
    }

    /// Mean and population std over the particles of the group's `pts` points, in data units: the
    /// sums run over the particles in order, lane by lane, so that every point's moments are the same
    /// bits as one point's alone.
    fn moments(
        &self,
        ws: &Workspace,
        states: &[f32],
        pts: usize,
        mean: &mut [f32],
        std: &mut [f32],
    ) {
        let ds = self.ds;
        let np = self.particles.len() as f32;
        let panel_len = self.out_rows * LANES;
        let out_len = GROUP * panel_len;
        for q in 0..pts.div_ceil(LANES) {
            let lanes = (pts - q * LANES).min(LANES);
            for k in 0..ds {
                let (om, os) = (self.norm.output_mean[k], self.norm.output_std[k]);
                let at = q * panel_len + k * LANES;
                let ys = ws.outputs.chunks_exact(out_len).map(|out| {
                    let z: &[f32; LANES] = out[at..at + LANES].try_into().expect("a panel row");
                    z.map(|z| om + os * z)
                });
                // sums from −0.0, as `Iterator::sum` of `f32` starts
                let mut mu = [-0.0f32; LANES];
                for y in ys.clone() {
                    for (m, y) in mu.iter_mut().zip(y) {
                        *m += y;
                    }
                }
                let mu = mu.map(|m| m / np);
                let mut var = [-0.0f32; LANES];
                for y in ys {
                    for ((v, y), m) in var.iter_mut().zip(y).zip(mu) {
                        *v += (y - m) * (y - m);
                    }
                }
                for l in 0..lanes {
                    let i = q * LANES + l;
                    let base = if self.delta { states[i * ds + k] } else { 0.0 };
                    mean[i * ds + k] = mu[l] + base;
                    std[i * ds + k] = (var[l] / np).sqrt();
                }
            }
        }
    }
}

/// The packed particles as the model SAC's rollouts step: packed once, then every batch through
/// [`Ensemble::next_state_moments_par`] (a `Posterior` as a `BatchModel` packs on every call).
impl crate::dynamics::BatchModel for Ensemble {
    fn state_dim(&self) -> usize {
        self.ds
    }

    fn action_dim(&self) -> usize {
        self.da
    }

    fn next_state_moments(
        &self,
        states: &[f32],
        actions: &[f32],
        n: usize,
        mean: &mut [f32],
        std: &mut [f32],
    ) {
        self.next_state_moments_par(states, actions, n, mean, std);
    }
}

/// Points per thread when `n` points are split over `threads`: whole panels, as even as they go.
pub fn chunk_points(n: usize, threads: usize) -> usize {
    let panels = n.div_ceil(LANES).max(1);
    panels.div_ceil(threads.clamp(1, panels)) * LANES
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bayes::bnn::{Posterior, PosteriorConfig, fixed_prior_init};
    use crate::numerics::net::{Tape, forward};
    use nalgebra::DMatrix;
    use pacoh_core::Activation;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn posterior(hidden: Vec<usize>, particles: usize, activation: Activation) -> Posterior {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let shape = MlpShape {
            input_dim: 5,
            hidden,
            output_dim: 3,
            activation,
        };
        let mut norm = NormStats::identity(5, 3);
        for (d, v) in norm.input_mean.iter_mut().enumerate() {
            *v = 0.1 * d as f32;
        }
        for v in norm.output_std.iter_mut() {
            *v = 0.5;
        }
        Posterior {
            particles: fixed_prior_init(&shape, &PosteriorConfig::default(), particles, &mut rng),
            shape,
            norm,
            target: Target::Delta,
        }
    }

    /// The moments of every point against the training forward pass of each particle (column by
    /// column, `net::forward`), for point counts around the panel and group boundaries.
    #[test]
    fn moments_match_the_per_particle_forward_pass() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for (hidden, particles, act) in [
            (vec![32, 32], 9, Activation::Relu),
            (vec![7, 13], 1, Activation::Tanh),
            (vec![200, 6, 12], 4, Activation::Tanh),
        ] {
            let post = posterior(hidden, particles, act);
            let ens = post.ensemble();
            let mut ws = ens.workspace();
            for n in [1usize, 15, 16, 17, 64, 65, 130] {
                let states: Vec<f32> = (0..n * 3).map(|_| rng.random_range(-2.0..2.0)).collect();
                let actions: Vec<f32> = (0..n * 2).map(|_| rng.random_range(-1.0..1.0)).collect();
                let (mut mean, mut std) = (vec![0.0; n * 3], vec![0.0; n * 3]);
                ens.next_state_moments(&mut ws, &states, &actions, n, &mut mean, &mut std);
                let x = DMatrix::from_fn(5, n, |r, i| {
                    let v = if r < 3 {
                        states[i * 3 + r]
                    } else {
                        actions[i * 2 + r - 3]
                    };
                    (v - post.norm.input_mean[r]) / post.norm.input_std[r]
                });
                let outs: Vec<DMatrix<f32>> = post
                    .particles
                    .iter()
                    .map(|th| {
                        let mut tape = Tape::default();
                        forward(&post.shape, &th[..post.shape.n_params()], &x, &mut tape);
                        tape.output().clone()
                    })
                    .collect();
                for i in 0..n {
                    for k in 0..3 {
                        let ys: Vec<f64> = outs
                            .iter()
                            .map(|m| {
                                0.5 * f64::from(m[(k, i)]) + f64::from(post.norm.output_mean[k])
                            })
                            .collect();
                        let mu = ys.iter().sum::<f64>() / ys.len() as f64;
                        let sd = (ys.iter().map(|y| (y - mu).powi(2)).sum::<f64>()
                            / ys.len() as f64)
                            .sqrt();
                        let want = mu + f64::from(states[i * 3 + k]);
                        let at = i * 3 + k;
                        assert!(
                            (f64::from(mean[at]) - want).abs() < 1e-4,
                            "n {n} point {i} dim {k}: mean {} vs {want}",
                            mean[at]
                        );
                        assert!(
                            (f64::from(std[at]) - sd).abs() < 1e-4,
                            "n {n} point {i} dim {k}: std {} vs {sd}",
                            std[at]
                        );
                    }
                }
            }
        }
    }

    /// One thread or several, whole or in pieces: the same bits.
    #[test]
    fn the_split_over_threads_changes_no_bit() {
        let post = posterior(vec![32, 32], 9, Activation::Tanh);
        let ens = post.ensemble();
        let n = 150;
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let states: Vec<f32> = (0..n * 3).map(|_| rng.random_range(-2.0..2.0)).collect();
        let actions: Vec<f32> = (0..n * 2).map(|_| rng.random_range(-1.0..1.0)).collect();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let (mut mean, mut std) = (vec![0.0; n * 3], vec![0.0; n * 3]);
            pool.install(|| ens.next_state_moments_par(&states, &actions, n, &mut mean, &mut std));
            (mean, std)
        };
        let one = run(1);
        assert_eq!(one, run(2));
        assert_eq!(one, run(3));
        let mut ws = ens.workspace();
        let (mut mean, mut std) = (vec![0.0; n * 3], vec![0.0; n * 3]);
        ens.next_state_moments(&mut ws, &states, &actions, n, &mut mean, &mut std);
        assert_eq!(one, (mean, std));
    }

    #[test]
    fn chunks_are_whole_panels_covering_every_point() {
        for (n, threads) in [(1, 2), (16, 2), (100, 2), (500, 2), (32, 3), (17, 8)] {
            let per = chunk_points(n, threads);
            assert_eq!(per % LANES, 0, "{n} {threads}");
            assert!(per * threads >= n, "{n} {threads}");
            assert!(n.div_ceil(per) <= threads, "{n} {threads}");
        }
    }
}

//! Batched MLP forward and backward on the host, by hand over [`crate::numerics::matmul`]'s small products.
//!
//! One network's parameters are a flat `f32` slice (the **training layout**): for each layer in order the
//! weight matrix `W` (`fan_out × fan_in`, column-major, so `W[r, c]` is at `c·fan_out + r`) followed by the
//! `fan_out` biases. Column-major `W` is exactly the panel layout of `pacoh-core` for layers of at most 8
//! outputs; [`crate::formats::export`] maps the rest through [`pacoh_core::model::mlp::weight_index`].
//!
//! A batch is a matrix with one column per point (`dim × n`, column-major), so that every layer is one
//! product `Z = W·A + b·1ᵀ` and the backward pass two more (`dW = dZ·Aᵀ`, `dA = Wᵀ·dZ`). The
//! activation after every hidden layer, none after the output layer (as in the image format).

use nalgebra::DMatrix;

use crate::numerics::matmul::{Strided, mm_nn};
use clap::ValueEnum;
use pacoh_core::Activation;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Hidden-layer activation, as named on the command line and in the configuration.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ActivationName {
    /// max(x, 0)
    Relu,
    /// tanh(x)
    Tanh,
}

impl From<ActivationName> for Activation {
    fn from(a: ActivationName) -> Self {
        match a {
            ActivationName::Relu => Activation::Relu,
            ActivationName::Tanh => Activation::Tanh,
        }
    }
}

/// The shape of a fully connected network: `input_dim → hidden[0] → … → output_dim`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MlpShape {
    /// Number of inputs.
    pub input_dim: usize,
    /// Widths of the hidden layers (at least one).
    pub hidden: Vec<usize>,
    /// Number of outputs.
    pub output_dim: usize,
    /// Activation after every hidden layer.
    pub activation: Activation,
}

impl MlpShape {
    /// `(fan_in, fan_out)` of every layer, input layer first.
    pub fn layers(&self) -> Vec<(usize, usize)> {
        (0..self.n_layers()).map(|l| self.layer(l)).collect()
    }

    /// Number of layers (hidden layers plus the output layer).
    pub fn n_layers(&self) -> usize {
        self.hidden.len() + 1
    }

    /// `(fan_in, fan_out)` of layer `l` (0: the input layer), without building [`MlpShape::layers`]'
    /// vector ([`forward`] and the backward passes ask for it per network and step).
    pub fn layer(&self, l: usize) -> (usize, usize) {
        let width = |i: usize| match i {
            0 => self.input_dim,
            i if i <= self.hidden.len() => self.hidden[i - 1],
            _ => self.output_dim,
        };
        (width(l), width(l + 1))
    }

    /// Number of parameters of one network.
    pub fn n_params(&self) -> usize {
        (0..self.n_layers())
            .map(|l| {
                let (i, o) = self.layer(l);
                i * o + o
            })
            .sum()
    }

    /// `true` for every parameter that is a weight (a "kernel" entry), `false` for biases.
    pub fn weight_mask(&self) -> Vec<bool> {
        let mut mask = Vec::with_capacity(self.n_params());
        for (i, o) in self.layers() {
            mask.extend(std::iter::repeat_n(true, i * o));
            mask.extend(std::iter::repeat_n(false, o));
        }
        mask
    }

    /// Writes the reference's initialisation into `out`: weights Glorot-uniform
    /// `U(±√(6/(fan_in+fan_out)))`, biases zero (Keras' `Dense` defaults).
    pub fn glorot_init<R: Rng>(&self, rng: &mut R, out: &mut [f32]) {
        let mut off = 0;
        for (i, o) in self.layers() {
            let limit = (6.0 / (i + o) as f64).sqrt() as f32;
            for w in &mut out[off..off + i * o] {
                *w = rng.random_range(-limit..limit);
            }
            off += i * o;
            out[off..off + o].fill(0.0);
            off += o;
        }
    }

    /// Multiply-accumulates of one forward pass per point (the backward pass costs about twice that).
    pub fn macs_per_point(&self) -> usize {
        self.layers().iter().map(|&(i, o)| i * o).sum()
    }
}

/// The activations a forward pass keeps for its backward pass: the output of every layer (after the
/// activation for hidden layers; the last entry is the network's output).
#[derive(Clone, Debug, Default)]
pub struct Tape {
    outs: Vec<DMatrix<f32>>,
    grad_a: DMatrix<f32>,
    grad_b: DMatrix<f32>,
    /// A layer's transposed weights.
    trans: Vec<f32>,
}

impl Tape {
    /// The network's output of the last forward pass (`output_dim × n`).
    pub fn output(&self) -> &DMatrix<f32> {
        // `forward` always pushes one matrix per layer, and a shape has at least two layers.
        &self.outs[self.outs.len() - 1]
    }

    /// The output of layer `l` of the last forward pass (after the activation for hidden layers).
    pub(crate) fn layer_output(&self, l: usize) -> &DMatrix<f32> {
        &self.outs[l]
    }
}

pub(crate) fn resize(m: &mut DMatrix<f32>, r: usize, c: usize) {
    if m.shape() != (r, c) {
        *m = DMatrix::zeros(r, c);
    }
}

/// Forward pass of one network with parameters `params` (training layout) on the batch `x`
/// (`input_dim × n`). The output is [`Tape::output`].
pub fn forward(shape: &MlpShape, params: &[f32], x: &DMatrix<f32>, tape: &mut Tape) {
    let n_layers = shape.n_layers();
    let n = x.ncols();
    // the products read their operands in place by these sizes: a wrong shape must not pass silently
    assert_eq!(x.nrows(), shape.input_dim, "net::forward: input rows");
    assert_eq!(
        params.len(),
        shape.n_params(),
        "net::forward: parameter count"
    );
    tape.outs.resize_with(n_layers, DMatrix::default);
    let mut off = 0;
    for l in 0..n_layers {
        let (fi, fo) = shape.layer(l);
        let w = &params[off..off + fi * fo];
        let b = &params[off + fi * fo..off + fi * fo + fo];
        off += fi * fo + fo;
        let (done, rest) = tape.outs.split_at_mut(l);
        let z = &mut rest[0];
        resize(z, fo, n);
        for col in z.as_mut_slice().chunks_exact_mut(fo) {
            col.copy_from_slice(b);
        }
        let a = if l == 0 { x } else { &done[l - 1] };
        mm_nn(
            fo,
            n,
            fi,
            w,
            Strided::col_major(a.as_slice(), fi),
            z.as_mut_slice(),
            true,
        );
        if l + 1 < n_layers {
            shape.activation.apply(z.as_mut_slice());
        }
    }
}

/// Backward pass: given `d_out` = ∂L/∂output (`output_dim × n`) of the last [`forward`] on `x`, writes
/// ∂L/∂params into `grad` (overwritten, training layout).
pub fn backward(
    shape: &MlpShape,
    params: &[f32],
    x: &DMatrix<f32>,
    tape: &mut Tape,
    d_out: &DMatrix<f32>,
    grad: &mut [f32],
) {
    backward_impl(shape, params, Some(x), tape, d_out, Some(grad), None);
}

/// [`backward`] that also writes ∂L/∂x, the gradient with respect to the network's input, into `d_x`
/// (resized to `input_dim × n`); `grad` gets exactly what [`backward`] writes.
pub fn backward_with_input(
    shape: &MlpShape,
    params: &[f32],
    x: &DMatrix<f32>,
    tape: &mut Tape,
    d_out: &DMatrix<f32>,
    grad: &mut [f32],
    d_x: &mut DMatrix<f32>,
) {
    backward_impl(shape, params, Some(x), tape, d_out, Some(grad), Some(d_x));
}

/// Only ∂L/∂x (`input_dim × n`, into `d_x`) of the last [`forward`], given `d_out` = ∂L/∂output: the
/// parameter gradients are not formed, which saves their products (about a third of a full backward pass).
/// For a loss that flows *through* a network into its input, such as SAC's actor loss through the critic.
pub fn backward_input(
    shape: &MlpShape,
    params: &[f32],
    tape: &mut Tape,
    d_out: &DMatrix<f32>,
    d_x: &mut DMatrix<f32>,
) {
    backward_impl(shape, params, None, tape, d_out, None, Some(d_x));
}

/// `da = Wᵀ·dz` for the weights `w` (`fo × fi`, column-major) of one layer: `Wᵀ` copied into `wt`
/// (`fi × fo`, column-major; a small copy next to the product), then one product.
pub(crate) fn weights_t_times(
    w: &[f32],
    fi: usize,
    fo: usize,
    dz: &DMatrix<f32>,
    wt: &mut Vec<f32>,
    da: &mut DMatrix<f32>,
) {
    let n = dz.ncols();
    resize(da, fi, n);
    wt.resize(fi * fo, 0.0);
    // 8 columns of W at a time: each step p gathers their entries p into 8 consecutive entries of Wᵀ (the
    // slices are checked once, so the loop has no bounds checks), then the columns left over
    const T: usize = 8;
    let fi8 = fi - fi % T;
    for r0 in (0..fi8).step_by(T) {
        let cols: [&[f32]; T] = std::array::from_fn(|q| &w[(r0 + q) * fo..(r0 + q + 1) * fo]);
        for (p, out) in wt.chunks_exact_mut(fi).enumerate().take(fo) {
            let out = &mut out[r0..r0 + T];
            for (o, c) in out.iter_mut().zip(&cols) {
                *o = c[p];
            }
        }
    }
    for r in fi8..fi {
        for p in 0..fo {
            wt[p * fi + r] = w[r * fo + p];
        }
    }
    mm_nn(
        fi,
        n,
        fo,
        wt,
        Strided::col_major(dz.as_slice(), fo),
        da.as_mut_slice(),
        false,
    );
}

/// The backward pass behind [`backward`], [`backward_with_input`] and [`backward_input`]: parameter
/// gradients into `grad` when given (then `x` must be given too), ∂L/∂x into `d_x` when given.
fn backward_impl(
    shape: &MlpShape,
    params: &[f32],
    x: Option<&DMatrix<f32>>,
    tape: &mut Tape,
    d_out: &DMatrix<f32>,
    mut grad: Option<&mut [f32]>,
    d_x: Option<&mut DMatrix<f32>>,
) {
    let n = d_out.ncols();
    assert_eq!(
        tape.outs.last().map(DMatrix::shape),
        Some((shape.output_dim, n)),
        "net::backward: d_out must have the shape of the last forward pass's output"
    );
    if let Some(x) = x {
        assert_eq!(
            x.shape(),
            (shape.input_dim, n),
            "net::backward: input shape"
        );
    }
    assert_eq!(
        params.len(),
        shape.n_params(),
        "net::backward: parameter count"
    );
    // layer l's parameters end where layer l + 1's begin: walked from the back
    let mut end = params.len();
    let Tape {
        outs,
        grad_a,
        grad_b,
        trans,
    } = tape;
    // `dz` holds ∂L/∂Z of the current layer; it alternates between the two scratch matrices.
    resize(grad_a, d_out.nrows(), n);
    grad_a.copy_from(d_out);
    let (mut dz, mut da) = (grad_a, grad_b);
    for l in (0..shape.n_layers()).rev() {
        let (fi, fo) = shape.layer(l);
        let o = end - (fi * fo + fo);
        end = o;
        if let Some(grad) = grad.as_deref_mut() {
            let (gw, gb) = grad[o..o + fi * fo + fo].split_at_mut(fi * fo);
            gb.fill(0.0);
            for col in dz.as_slice().chunks_exact(fo) {
                for (g, &v) in gb.iter_mut().zip(col) {
                    *g += v;
                }
            }
            // dW = dZ·Aᵀ, Aᵀ read in place from the previous layer's output (or the input)
            let a = if l == 0 {
                x.expect("backward_impl: parameter gradients need the input")
            } else {
                &outs[l - 1]
            };
            mm_nn(
                fo,
                fi,
                n,
                dz.as_slice(),
                Strided::transposed(a.as_slice(), fi),
                gw,
                false,
            );
        }
        let w = &params[o..o + fi * fo];
        if l == 0 {
            // The input has no activation: ∂L/∂x = W₀ᵀ·dZ₀.
            if let Some(d_x) = d_x {
                weights_t_times(w, fi, fo, dz, trans, d_x);
            }
            break;
        }
        let prev = &outs[l - 1];
        weights_t_times(w, fi, fo, dz, trans, da);
        match shape.activation {
            Activation::Relu => {
                // a select, not a conditional store (see `Activation::apply`)
                for (g, &a) in da.as_mut_slice().iter_mut().zip(prev.as_slice()) {
                    *g = if a <= 0.0 { 0.0 } else { *g };
                }
            }
            Activation::Tanh => {
                for (g, &a) in da.as_mut_slice().iter_mut().zip(prev.as_slice()) {
                    *g *= 1.0 - a * a;
                }
            }
        }
        std::mem::swap(&mut dz, &mut da);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn shape(act: Activation) -> MlpShape {
        MlpShape {
            input_dim: 3,
            hidden: vec![7, 9],
            output_dim: 2,
            activation: act,
        }
    }

    /// Loss `Σ c ⊙ f(x)` so that ∂L/∂f = c.
    fn loss(s: &MlpShape, p: &[f32], x: &DMatrix<f32>, c: &DMatrix<f32>) -> f64 {
        let mut t = Tape::default();
        forward(s, p, x, &mut t);
        t.output()
            .iter()
            .zip(c.iter())
            .map(|(&a, &b)| a as f64 * b as f64)
            .sum()
    }

    /// How many coordinates of the gradient `g` of `f` at `v` differ from central differences with step `h`
    /// by more than `tol·(1 + |fd|)`.
    fn fd_mismatches(v: &[f32], g: &[f32], h: f32, tol: f64, f: impl Fn(&[f32]) -> f64) -> usize {
        let mut q = v.to_vec();
        (0..v.len())
            .filter(|&k| {
                q[k] = v[k] + h;
                let up = f(&q);
                q[k] = v[k] - h;
                let dn = f(&q);
                q[k] = v[k];
                let fd = (up - dn) / (2.0 * h as f64);
                (fd - g[k] as f64).abs() > tol * (1.0 + fd.abs())
            })
            .count()
    }

    #[test]
    fn backward_matches_central_finite_differences() {
        // 11 points (two full column blocks of the products and a remainder), 4 points (one block)
        for (act, n) in [
            (Activation::Tanh, 11),
            (Activation::Relu, 11),
            (Activation::Tanh, 4),
            (Activation::Relu, 4),
        ] {
            let s = shape(act);
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let mut p = vec![0.0; s.n_params()];
            s.glorot_init(&mut rng, &mut p);
            for b in p.iter_mut() {
                *b += rng.random_range(-0.3f32..0.3);
            }
            let x = DMatrix::from_fn(3, n, |_, _| rng.random_range(-1.0f32..1.0));
            let c = DMatrix::from_fn(2, n, |_, _| rng.random_range(-1.0f32..1.0));
            let mut t = Tape::default();
            forward(&s, &p, &x, &mut t);
            let mut g = vec![0.0; s.n_params()];
            backward(&s, &p, &x, &mut t, &c, &mut g);
            // ReLU is piecewise linear: a small step, and a few coordinates whose difference straddles a
            // kink are allowed to disagree; tanh is smooth and every coordinate must agree.
            let (h, tol, allowed) = match act {
                Activation::Tanh => (1e-2f32, 2e-3, 0),
                Activation::Relu => (1e-3f32, 1e-2, p.len() / 50),
            };
            let bad = fd_mismatches(&p, &g, h, tol, |q| loss(&s, q, &x, &c));
            assert!(
                bad <= allowed,
                "{act:?}: {bad} of {} coordinates disagree",
                p.len()
            );
        }
    }

    #[test]
    fn input_gradient_matches_central_finite_differences() {
        // 11 points (two full column blocks and a remainder of the products), 4 points (one block)
        for (act, n, input_dim) in [
            (Activation::Tanh, 11, 7),
            (Activation::Relu, 11, 7),
            (Activation::Tanh, 4, 3),
            (Activation::Relu, 4, 3),
        ] {
            let s = MlpShape {
                input_dim,
                ..shape(act)
            };
            let mut rng = ChaCha8Rng::seed_from_u64(8);
            let mut p = vec![0.0; s.n_params()];
            s.glorot_init(&mut rng, &mut p);
            for b in p.iter_mut() {
                *b += rng.random_range(-0.3f32..0.3);
            }
            let x = DMatrix::from_fn(input_dim, n, |_, _| rng.random_range(-1.0f32..1.0));
            let c = DMatrix::from_fn(2, n, |_, _| rng.random_range(-1.0f32..1.0));
            let mut t = Tape::default();
            forward(&s, &p, &x, &mut t);
            let (mut g, mut g_ref) = (vec![0.0; s.n_params()], vec![0.0; s.n_params()]);
            let mut dx = DMatrix::zeros(0, 0);
            backward_with_input(&s, &p, &x, &mut t, &c, &mut g, &mut dx);
            // the parameter gradient is exactly `backward`'s, and the input-only pass gives the same ∂L/∂x
            backward(&s, &p, &x, &mut t, &c, &mut g_ref);
            assert_eq!(g, g_ref);
            let mut dx_only = DMatrix::from_element(1, 1, f32::NAN);
            backward_input(&s, &p, &mut t, &c, &mut dx_only);
            assert_eq!(dx, dx_only);
            assert_eq!(dx.shape(), (input_dim, n));
            let (h, tol, allowed) = match act {
                Activation::Tanh => (1e-2f32, 2e-3, 0),
                Activation::Relu => (1e-3f32, 1e-2, x.len() / 20),
            };
            let bad = fd_mismatches(x.as_slice(), dx.as_slice(), h, tol, |q| {
                loss(
                    &s,
                    &p,
                    &DMatrix::from_column_slice(x.nrows(), x.ncols(), q),
                    &c,
                )
            });
            assert!(
                bad <= allowed,
                "{act:?}, n {n}: {bad} of {} input coordinates disagree",
                x.len()
            );
        }
    }

    #[test]
    fn transposed_weight_products_match_a_naive_loop() {
        // full 8-column strips, columns left over, and layers narrower than a strip
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for (fi, fo) in [
            (32, 32),
            (16, 13),
            (13, 16),
            (9, 2),
            (8, 8),
            (17, 9),
            (3, 1),
        ] {
            let w: Vec<f32> = (0..fi * fo)
                .map(|_| rng.random_range(-1.0f32..1.0))
                .collect();
            let dz = DMatrix::from_fn(fo, 5, |_, _| rng.random_range(-1.0f32..1.0));
            let (mut wt, mut da) = (Vec::new(), DMatrix::zeros(0, 0));
            weights_t_times(&w, fi, fo, &dz, &mut wt, &mut da);
            for j in 0..5 {
                for i in 0..fi {
                    // W is fo × fi column-major: W[o, i] = w[i * fo + o]
                    let want: f64 = (0..fo)
                        .map(|o| w[i * fo + o] as f64 * dz[(o, j)] as f64)
                        .sum();
                    assert!(
                        (da[(i, j)] as f64 - want).abs() < 1e-5,
                        "{fi}x{fo} at ({i}, {j})"
                    );
                }
            }
        }
    }

    #[test]
    fn forward_matches_a_naive_loop() {
        let s = shape(Activation::Tanh);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut p = vec![0.0; s.n_params()];
        s.glorot_init(&mut rng, &mut p);
        let x = DMatrix::from_fn(3, 8, |_, _| rng.random_range(-1.0f32..1.0));
        let mut t = Tape::default();
        forward(&s, &p, &x, &mut t);
        for col in 0..8 {
            let mut h: Vec<f64> = x.column(col).iter().map(|&v| v as f64).collect();
            let mut off = 0;
            let layers = s.layers();
            for (l, &(fi, fo)) in layers.iter().enumerate() {
                let mut z = vec![0.0f64; fo];
                for (r, zr) in z.iter_mut().enumerate() {
                    *zr = p[off + fi * fo + r] as f64;
                    for (c, hc) in h.iter().enumerate() {
                        *zr += p[off + c * fo + r] as f64 * hc;
                    }
                    if l + 1 < layers.len() {
                        *zr = zr.tanh();
                    }
                }
                off += fi * fo + fo;
                h = z;
            }
            for (r, v) in h.iter().enumerate() {
                assert!((t.output()[(r, col)] as f64 - v).abs() < 1e-5);
            }
        }
    }
}

//! GrBAL's adaptation step for one fixed-size network, in caller-provided memory: one plain SGD step
//! `θ' = θ − α ∇L(θ; D)` of the mean squared error of the normalised state change over a window `D` of
//! transitions ("Learning to Adapt in Dynamic, Real-World Environments through Meta-Reinforcement Learning",
//! Nagabandi et al., ICLR 2019).
//!
//! The loss, the one the host's GrBAL meta-trains (`pacoh_learn::grbal`): for inputs `x = (input −
//! input_mean) / input_std` and targets `y = (Δs − output_mean) / output_std`,
//! `L(θ; D) = 1/(|D|·d) Σ_{(x,y)∈D} ‖f_θ(x) − y‖²` with `d` the output dimension (a mean over points and
//! outputs), so `∂L/∂f = 2(f − y)/(|D|·d)`. An empty window takes no step (`θ' = θ`).
//!
//! θ is read in place (flash, any alignment) and never written; θ' is written into a caller's buffer of
//! [`MlpParams::LEN`] values in the same panel layout ([`crate::model::mlp`]), so that it can be viewed as
//! an [`crate::Ensemble`] of one particle for planning. The step is batched over the window: a forward pass
//! over every point keeps the normalised inputs, each hidden layer's activations and the output residuals
//! in scratch ([`adapt_scratch_len`] values for a window of `points`), then the backward pass goes layer by
//! layer from the output, each weight's gradient summed over the window in registers, and the deltas of a
//! layer overwrite the activations that are no longer needed. Arithmetic is plain `f32`, multiply then add,
//! in a fixed order: the x86 and Cortex-M4F builds give the same bits.
//!
//! ```
//! use pacoh_core::model::adapt::adapt_scratch_len;
//! use pacoh_core::model::{arch::Activation, mlp::{MlpParams, mlp_params}, norm::{NormStats, Normalizer},
//!                         weights::F32Slice};
//! let theta = vec![0.0f32; mlp_params(2, 3, 1, 1)];
//! let bytes: Vec<u8> = theta.iter().flat_map(|v| v.to_le_bytes()).collect();
//! let net = MlpParams::<2, 3, 1, 1>::new(F32Slice::new(&bytes)).unwrap();
//! let norm = Normalizer::<2, 1>::new(&NormStats::identity(2, 1)).unwrap();
//! let mut scratch = vec![0.0f32; adapt_scratch_len(2, 3, 1, 1, 4)];
//! let mut adapted = vec![0.0f32; theta.len()];
//! // One point whose target is 1: the zero network's output bias moves by α·2·(0 − 1)·(−1) = 2α.
//! let n = net.sgd_step(Activation::Tanh, &norm, [([0.5, -0.5], [1.0])], 0.25, &mut scratch, &mut adapted)
//!     .unwrap();
//! assert_eq!(n, 1);
//! assert_eq!(adapted[adapted.len() - 1], 0.5);
//! ```

use crate::model::arch::Activation;
use crate::model::mlp::{DenseParams, MlpParams, PANEL, dense, dense_params};
use crate::model::norm::Normalizer;

/// Scratch values one window point needs: its normalised input, its activations in each of the `depth`
/// hidden layers, one more hidden-width buffer for the backward pass, and its output residual.
pub const fn adapt_scratch_per_point(
    input: usize,
    width: usize,
    depth: usize,
    output: usize,
) -> usize {
    input + (depth + 1) * width + output
}

/// Scratch values of an adaptation step over a window of at most `points` transitions.
pub const fn adapt_scratch_len(
    input: usize,
    width: usize,
    depth: usize,
    output: usize,
    points: usize,
) -> usize {
    points * adapt_scratch_per_point(input, width, depth, output)
}

/// Why an adaptation step did not run (nothing is written then, except possibly the scratch).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum AdaptError {
    /// The window holds more points than the scratch has room for.
    WindowTooLarge {
        /// Points the scratch holds ([`adapt_scratch_len`]).
        capacity: usize,
    },
    /// The buffer for θ' does not hold exactly the network's parameters.
    Params {
        /// Values the network has.
        expected: usize,
        /// Values given.
        found: usize,
    },
    /// The step size is not a finite positive number.
    StepSize,
}

impl core::fmt::Display for AdaptError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            AdaptError::WindowTooLarge { capacity } => write!(
                f,
                "the adaptation window is larger than the {capacity} points its memory holds"
            ),
            AdaptError::Params { expected, found } => write!(
                f,
                "{found} values for the adapted weights where the network has {expected}"
            ),
            AdaptError::StepSize => f.write_str("the step size is not finite and positive"),
        }
    }
}

impl core::error::Error for AdaptError {}

impl<const IN: usize, const H: usize, const D: usize, const OUT: usize>
    MlpParams<'_, IN, H, D, OUT>
{
    /// One SGD step of GrBAL's loss (module docs) over `points`, each the raw network input (state, then
    /// action, in data units) and the raw target (the state change in data units; both are normalised
    /// here with `norm`): writes `θ' = θ − inner_lr·∇L(θ)` into `adapted` ([`Self::LEN`] values, panel
    /// layout) and returns the number of points. `scratch` holds the window ([`adapt_scratch_len`]); a
    /// window it cannot hold is refused with [`AdaptError::WindowTooLarge`] before anything is written to
    /// `adapted`. With no points, `θ' = θ`.
    pub fn sgd_step<I>(
        &self,
        activation: Activation,
        norm: &Normalizer<IN, OUT>,
        points: I,
        inner_lr: f32,
        scratch: &mut [f32],
        adapted: &mut [f32],
    ) -> Result<usize, AdaptError>
    where
        I: IntoIterator<Item = ([f32; IN], [f32; OUT])>,
    {
        if adapted.len() != Self::LEN {
            return Err(AdaptError::Params {
                expected: Self::LEN,
                found: adapted.len(),
            });
        }
        if !(inner_lr.is_finite() && inner_lr > 0.0) {
            return Err(AdaptError::StepSize);
        }
        let capacity = scratch.len() / adapt_scratch_per_point(IN, H, D, OUT);
        let mut window = Window::<IN, H, OUT>::new(scratch, capacity, D);
        let n = self.forward_window(activation, norm, points, &mut window)?;
        self.copy_to(adapted);
        if n == 0 {
            return Ok(0);
        }
        let scale = 2.0 / (n as f32 * OUT as f32);
        for r in window.residuals.iter_mut().take(n).flatten() {
            *r *= scale;
        }
        window.backward(activation, n, inner_lr, adapted);
        Ok(n)
    }

    /// The forward pass over the window: normalised inputs, hidden activations and the unscaled output
    /// residuals `f − y` into `w`; the number of points.
    fn forward_window<I>(
        &self,
        activation: Activation,
        norm: &Normalizer<IN, OUT>,
        points: I,
        w: &mut Window<'_, IN, H, OUT>,
    ) -> Result<usize, AdaptError>
    where
        I: IntoIterator<Item = ([f32; IN], [f32; OUT])>,
    {
        let capacity = w.capacity;
        let mut n = 0;
        for (input, delta) in points {
            let (Some(x), Some(r)) = (w.inputs.get_mut(n), w.residuals.get_mut(n)) else {
                return Err(AdaptError::WindowTooLarge { capacity });
            };
            norm.normalize_input(&input, x);
            let mut layers = w.hidden.chunks_exact_mut(capacity);
            let Some(first) = layers.next().and_then(|l| l.get_mut(n)) else {
                return Err(AdaptError::WindowTooLarge { capacity });
            };
            dense(self.first, x, first);
            activation.apply(first);
            let mut prev: &[f32; H] = first;
            let mut rest = self.hidden;
            for layer in layers {
                let (Some((params, tail)), Some(cur)) =
                    (DenseParams::<H, H>::take(rest), layer.get_mut(n))
                else {
                    break;
                };
                dense(params, prev, cur);
                activation.apply(cur);
                prev = cur;
                rest = tail;
            }
            dense(self.last, prev, r);
            let mut y = [0.0f32; OUT];
            norm.normalize_output(&delta, &mut y);
            for (ri, yi) in r.iter_mut().zip(y) {
                *ri -= yi;
            }
            n += 1;
        }
        Ok(n)
    }
}

/// The window's scratch, carved from the caller's buffer: for each of `capacity` points its normalised
/// input, its activations in every hidden layer (layer-major: layer `l`'s points are `hidden[l·capacity..]`),
/// a spare hidden-width row, and its output residual.
struct Window<'s, const IN: usize, const H: usize, const OUT: usize> {
    capacity: usize,
    inputs: &'s mut [[f32; IN]],
    /// `depth + 1` blocks of `capacity` rows: the hidden activations, then the spare block.
    hidden: &'s mut [[f32; H]],
    residuals: &'s mut [[f32; OUT]],
}

impl<'s, const IN: usize, const H: usize, const OUT: usize> Window<'s, IN, H, OUT> {
    fn new(scratch: &'s mut [f32], capacity: usize, depth: usize) -> Self {
        let (inputs, rest) = scratch.split_at_mut(capacity * IN);
        let (hidden, rest) = rest.split_at_mut(capacity * (depth + 1) * H);
        Self {
            capacity,
            inputs: inputs.as_chunks_mut::<IN>().0,
            hidden: hidden.as_chunks_mut::<H>().0,
            residuals: rest.as_chunks_mut::<OUT>().0,
        }
    }

    /// The backward pass over the first `n` points, from the output layer down, updating `adapted`
    /// (which holds θ on entry) layer by layer; `residuals` hold `∂L/∂f` on entry.
    ///
    /// Hidden block `j` holds the activations of hidden layer `j + 1`, block `depth` is the spare. Layer `k`
    /// (layer 0 maps the input to hidden layer 1, layer `depth` the last hidden layer to the output) reads
    /// its input from block `k − 1` (the normalised inputs for `k = 0`) and its deltas from block `k + 1`
    /// (the residuals for `k = depth`), and writes the deltas of its input into block `k`, whose
    /// activations were last needed by layer `k + 1`. The deltas are formed with the layer's weights before
    /// they are updated.
    fn backward(&mut self, activation: Activation, n: usize, lr: f32, adapted: &mut [f32]) {
        let cap = self.capacity;
        let blocks = &mut *self.hidden;
        let depth = (blocks.len() / cap.max(1)).saturating_sub(1);
        let (first, rest) = adapted.split_at_mut(dense_params(IN, H).min(adapted.len()));
        let (hidden, last) = rest.split_at_mut(rest.len().saturating_sub(dense_params(H, OUT)));
        let mut params = hidden.chunks_exact_mut(dense_params(H, H));
        for k in (1..=depth).rev() {
            let (below, above) = blocks.split_at_mut(k * cap);
            let input = below.get((k - 1) * cap..).unwrap_or_default();
            let (out, deltas) = above.split_at_mut(cap.min(above.len()));
            let out = out.get_mut(..n).unwrap_or_default();
            if k == depth {
                layer_step::<H, OUT>(activation, input, self.residuals, n, out, lr, last);
            } else {
                let Some(layer) = params.next_back() else {
                    return;
                };
                layer_step::<H, H>(activation, input, deltas, n, out, lr, layer);
            }
        }
        let deltas = blocks.get(cap..2 * cap).unwrap_or_default();
        layer_step::<IN, H>(activation, self.inputs, deltas, n, &mut [], lr, first);
    }
}

/// One layer `FI → FO` of the backward pass over `n` points: `inputs` (the layer's input per point) and
/// `deltas` (`∂L/∂` of its pre-activation outputs per point). First the deltas of its input,
/// `(Wᵀ δ) ⊙ act'(input)`, into `input_deltas` (skipped when empty), with the weights of `params` as they
/// are on entry; then `params` (`W` in panels, then the biases: [`dense_params`]`(FI, FO)` values, nothing
/// happens otherwise) takes the SGD step `p ← p − lr·∂L/∂p`.
///
/// The sizes are the layer's constants and the panels fixed arrays, so that the loops need no bounds
/// checks; each sum runs in the same order as in the naive formulation: `Wᵀδ` over the rows from 0,
/// each gradient over the points from 0.
fn layer_step<const FI: usize, const FO: usize>(
    activation: Activation,
    inputs: &[[f32; FI]],
    deltas: &[[f32; FO]],
    n: usize,
    input_deltas: &mut [[f32; FI]],
    lr: f32,
    params: &mut [f32],
) {
    let inputs = inputs.get(..n).unwrap_or_default();
    let deltas = deltas.get(..n).unwrap_or_default();
    if params.len() != dense_params(FI, FO) {
        return;
    }
    let full = FO / PANEL;
    let rows = FO - full * PANEL;
    let (panels, rest) = params.split_at_mut(full * PANEL * FI);
    let (tail, bias) = rest.split_at_mut(rows * FI);
    // Full panels as fixed arrays: panel `p` is `FI` columns of its 8 rows.
    let panels = panels.as_chunks_mut::<PANEL>().0.as_chunks_mut::<FI>().0;
    for ((a, d), out) in inputs.iter().zip(deltas).zip(input_deltas.iter_mut()) {
        let (dp, dt) = d.as_chunks::<PANEL>();
        *out = [0.0; FI];
        for (panel, &dk) in panels.iter().zip(dp) {
            // The panel's 8 deltas in registers for all its columns.
            for (o, column) in out.iter_mut().zip(panel) {
                let mut s = *o;
                for (w, x) in column.iter().zip(dk) {
                    s += w * x;
                }
                *o = s;
            }
        }
        if rows > 0 {
            for (o, column) in out.iter_mut().zip(tail.chunks_exact(rows)) {
                let mut s = *o;
                for (w, x) in column.iter().zip(dt) {
                    s += w * x;
                }
                *o = s;
            }
        }
        match activation {
            Activation::Relu => {
                for (o, &h) in out.iter_mut().zip(a) {
                    *o = if h <= 0.0 { 0.0 } else { *o };
                }
            }
            Activation::Tanh => {
                for (o, &h) in out.iter_mut().zip(a) {
                    *o *= 1.0 - h * h;
                }
            }
        }
    }
    let points = || inputs.iter().zip(deltas);
    for (p, panel) in panels.iter_mut().enumerate().take(full) {
        fn panel_of<const FO: usize>(d: &[f32; FO], p: usize) -> Option<&[f32]> {
            d.as_chunks::<PANEL>().0.get(p).map(|v| v.as_slice())
        }
        // Two columns at a time: each point's 8 deltas are loaded once for 16 multiply-adds.
        let (pairs, odd) = panel.as_chunks_mut::<2>();
        for (c, [c0, c1]) in pairs.iter_mut().enumerate() {
            let x = |a: &[f32; FI]| a.as_chunks::<2>().0.get(c).copied();
            let pts = points().filter_map(|(a, d)| Some((x(a)?, panel_of(d, p)?)));
            sgd_columns([c0, c1], pts, lr);
        }
        for column in odd {
            let pts = points().filter_map(|(a, d)| Some(([*a.last()?], panel_of(d, p)?)));
            sgd_columns([column], pts, lr);
        }
    }
    for (c, column) in tail.chunks_exact_mut(rows.max(1)).enumerate().take(FI) {
        let pts = points().filter_map(|(a, d)| Some(([*a.get(c)?], d.as_chunks::<PANEL>().1)));
        sgd_columns([column], pts, lr);
    }
    for (r, b) in bias.iter_mut().enumerate().take(FO) {
        let mut g = 0.0f32;
        for d in deltas {
            g += d.get(r).copied().unwrap_or(0.0);
        }
        *b -= lr * g;
    }
}

/// The SGD step of `C` columns of one weight panel: `w[k] ← w[k] − lr·Σ d_k·x` over `points`, each the
/// column inputs `x` (one per column) and the panel's deltas `d` (as many as a column has rows), the sums
/// from 0 in point order. Inlined into fixed-size callers, so that the accumulators stay in registers.
#[inline(always)]
fn sgd_columns<'d, const C: usize>(
    columns: [&mut [f32]; C],
    points: impl Iterator<Item = ([f32; C], &'d [f32])>,
    lr: f32,
) {
    let mut g = [[0.0f32; PANEL]; C];
    for (x, d) in points {
        for (gc, xc) in g.iter_mut().zip(x) {
            for (gk, &dk) in gc.iter_mut().zip(d) {
                *gk += dk * xc;
            }
        }
    }
    for (column, gc) in columns.into_iter().zip(g) {
        for (w, gk) in column.iter_mut().zip(gc) {
            *w -= lr * gk;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::mlp::{mlp_params, weight_index};
    use crate::model::norm::NormStats;
    use crate::model::weights::F32Slice;

    use crate::model::testing::xorshift_values as values;

    fn bytes(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    /// A window of `n` points and statistics that are not the identity.
    struct Case {
        norm: NormStats,
        points: Vec<(Vec<f32>, Vec<f32>)>,
    }

    fn case(input: usize, output: usize, n: usize, seed: u32) -> Case {
        let m = values(input + output, seed + 1, 2.0);
        let s: Vec<f32> = values(input + output, seed + 2, 1.0)
            .iter()
            .map(|v| 0.75 + v)
            .collect();
        let norm =
            NormStats::from_slices(&m[..input], &s[..input], &m[input..], &s[input..]).unwrap();
        let points = (0..n as u32)
            .map(|k| {
                (
                    values(input, seed + 10 + 2 * k, 4.0),
                    values(output, seed + 11 + 2 * k, 3.0),
                )
            })
            .collect();
        Case { norm, points }
    }

    /// The naive reference in f64, one point at a time: the loss and its gradient (image layout) for the
    /// layer sizes `sizes` (input, hidden…, output).
    fn naive(
        params: &[f32],
        sizes: &[usize],
        act: Activation,
        c: &Case,
        p_override: Option<&[f64]>,
    ) -> (f64, Vec<f64>) {
        let p: Vec<f64> = match p_override {
            Some(p) => p.to_vec(),
            None => params.iter().map(|&v| v as f64).collect(),
        };
        let (input, output) = (sizes[0], sizes[sizes.len() - 1]);
        let nd = (c.points.len() * output) as f64;
        let mut grad = vec![0.0f64; p.len()];
        let mut loss = 0.0;
        let offsets: Vec<usize> = sizes
            .windows(2)
            .scan(0, |off, w| {
                let o = *off;
                *off += w[0] * w[1] + w[1];
                Some(o)
            })
            .collect();
        for (inp, delta) in &c.points {
            let mut h: Vec<Vec<f64>> = vec![
                (0..input)
                    .map(|j| {
                        (inp[j] as f64 - c.norm.input_mean[j] as f64) / c.norm.input_std[j] as f64
                    })
                    .collect(),
            ];
            for (l, w) in sizes.windows(2).enumerate() {
                let (fi, fo) = (w[0], w[1]);
                let off = offsets[l];
                let out: Vec<f64> = (0..fo)
                    .map(|r| {
                        let z = p[off + fi * fo + r]
                            + (0..fi)
                                .map(|cc| p[off + weight_index(fi, fo, r, cc)] * h[l][cc])
                                .sum::<f64>();
                        match (l + 2 < sizes.len(), act) {
                            (false, _) => z,
                            (true, Activation::Relu) => z.max(0.0),
                            (true, Activation::Tanh) => z.tanh(),
                        }
                    })
                    .collect();
                h.push(out);
            }
            let f = h.last().unwrap();
            let mut d: Vec<f64> = (0..output)
                .map(|o| {
                    let y = (delta[o] as f64 - c.norm.output_mean[o] as f64)
                        / c.norm.output_std[o] as f64;
                    loss += (f[o] - y) * (f[o] - y) / nd;
                    2.0 * (f[o] - y) / nd
                })
                .collect();
            for l in (0..sizes.len() - 1).rev() {
                let (fi, fo) = (sizes[l], sizes[l + 1]);
                let off = offsets[l];
                let mut prev = vec![0.0f64; fi];
                for r in 0..fo {
                    grad[off + fi * fo + r] += d[r];
                    for cc in 0..fi {
                        let at = off + weight_index(fi, fo, r, cc);
                        grad[at] += d[r] * h[l][cc];
                        prev[cc] += p[at] * d[r];
                    }
                }
                for (cc, g) in prev.iter_mut().enumerate() {
                    let a = h[l][cc];
                    *g *= match act {
                        Activation::Relu => (a > 0.0) as u8 as f64,
                        Activation::Tanh => 1.0 - a * a,
                    };
                }
                d = prev;
            }
        }
        (loss, grad)
    }

    /// The core step on `case` with step size `lr`: θ' and the number of points.
    fn core_step<const IN: usize, const H: usize, const D: usize, const OUT: usize>(
        theta: &[u8],
        act: Activation,
        c: &Case,
        lr: f32,
    ) -> (Vec<f32>, usize) {
        let net = MlpParams::<IN, H, D, OUT>::new(F32Slice::new(theta)).unwrap();
        let norm = Normalizer::<IN, OUT>::new(&c.norm).unwrap();
        let mut scratch = vec![f32::NAN; adapt_scratch_len(IN, H, D, OUT, c.points.len())];
        let mut out = vec![f32::NAN; MlpParams::<IN, H, D, OUT>::LEN];
        let pts = c.points.iter().map(|(i, d)| {
            (
                <[f32; IN]>::try_from(&i[..]).unwrap(),
                <[f32; OUT]>::try_from(&d[..]).unwrap(),
            )
        });
        let n = net
            .sgd_step(act, &norm, pts, lr, &mut scratch, &mut out)
            .unwrap();
        (out, n)
    }

    fn check_against_naive<const IN: usize, const H: usize, const D: usize, const OUT: usize>(
        n: usize,
        seed: u32,
    ) {
        let sizes: Vec<usize> = [IN].into_iter().chain([H; D]).chain([OUT]).collect();
        for act in [Activation::Relu, Activation::Tanh] {
            let theta = values(mlp_params(IN, H, D, OUT), seed, 1.0);
            let c = case(IN, OUT, n, seed);
            let lr = 0.05f32;
            let (adapted, got_n) = core_step::<IN, H, D, OUT>(&bytes(&theta), act, &c, lr);
            assert_eq!(got_n, n);
            let (_, g) = naive(&theta, &sizes, act, &c, None);
            let gmax = g.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            for (i, ((&a, &t), &gi)) in adapted.iter().zip(&theta).zip(&g).enumerate() {
                let want = t as f64 - lr as f64 * gi;
                let err = (a as f64 - want).abs();
                assert!(
                    err <= 1e-6 * (1.0 + want.abs()) + 1e-5 * lr as f64 * gmax,
                    "{act:?} {sizes:?} param {i}: {a} vs {want}"
                );
            }
        }
    }

    #[test]
    fn step_matches_a_naive_per_point_loop() {
        check_against_naive::<8, 32, 2, 6>(32, 3);
        // Partial panels (width 11), several output panels (10 outputs), depth 1 and 3, one point.
        check_against_naive::<3, 11, 1, 10>(7, 5);
        check_against_naive::<5, 9, 3, 2>(1, 9);
        check_against_naive::<2, 17, 2, 1>(20, 11);
    }

    #[test]
    fn gradient_matches_central_differences() {
        const SIZES: [usize; 4] = [4, 12, 12, 3];
        for act in [Activation::Tanh, Activation::Relu] {
            let theta = values(mlp_params(4, 12, 2, 3), 21, 1.0);
            let c = case(4, 3, 9, 21);
            // With α = 1, θ − θ' is the gradient.
            let (adapted, _) = core_step::<4, 12, 2, 3>(&bytes(&theta), act, &c, 1.0);
            let h = 1e-6;
            let base: Vec<f64> = theta.iter().map(|&v| v as f64).collect();
            let mut bad = 0;
            for i in 0..theta.len() {
                let mut p = base.clone();
                p[i] = base[i] + h;
                let up = naive(&theta, &SIZES, act, &c, Some(&p)).0;
                p[i] = base[i] - h;
                let down = naive(&theta, &SIZES, act, &c, Some(&p)).0;
                let fd = (up - down) / (2.0 * h);
                let g = theta[i] as f64 - adapted[i] as f64;
                if (g - fd).abs() > 1e-5 + 1e-3 * fd.abs() {
                    bad += 1;
                }
            }
            // ReLU units exactly at a kink could disagree; none of these points sits on one.
            assert_eq!(bad, 0, "{act:?}: {bad} coordinates disagree");
        }
    }

    #[test]
    fn empty_window_keeps_theta_and_bad_calls_are_refused() {
        let theta = values(mlp_params(3, 5, 2, 2), 4, 1.0);
        let b = bytes(&theta);
        let net = MlpParams::<3, 5, 2, 2>::new(F32Slice::new(&b)).unwrap();
        let norm = Normalizer::<3, 2>::new(&NormStats::identity(3, 2)).unwrap();
        let mut scratch = vec![0.0f32; adapt_scratch_len(3, 5, 2, 2, 2)];
        let mut out = vec![f32::NAN; theta.len()];
        let none = core::iter::empty();
        let r = net.sgd_step(Activation::Relu, &norm, none, 0.1, &mut scratch, &mut out);
        assert_eq!(r, Ok(0));
        assert_eq!(out, theta);
        let three = [([1.0f32; 3], [0.5f32; 2]); 3];
        let mut fresh = vec![7.0f32; theta.len()];
        assert_eq!(
            net.sgd_step(
                Activation::Relu,
                &norm,
                three,
                0.1,
                &mut scratch,
                &mut fresh
            ),
            Err(AdaptError::WindowTooLarge { capacity: 2 })
        );
        assert!(fresh.iter().all(|&v| v == 7.0), "nothing written");
        for lr in [0.0, -0.1, f32::NAN, f32::INFINITY] {
            assert_eq!(
                net.sgd_step(Activation::Relu, &norm, three, lr, &mut scratch, &mut fresh),
                Err(AdaptError::StepSize)
            );
        }
        assert_eq!(
            net.sgd_step(
                Activation::Relu,
                &norm,
                three,
                0.1,
                &mut scratch,
                &mut [0.0; 3]
            ),
            Err(AdaptError::Params {
                expected: theta.len(),
                found: 3
            })
        );
    }

    #[test]
    fn aligned_and_byte_weights_adapt_to_the_same_bits() {
        let theta = values(mlp_params(8, 32, 2, 6), 8, 1.0);
        let c = case(8, 6, 16, 8);
        let mut buf = vec![0u8; theta.len() * 4 + 4];
        let mut outs = Vec::new();
        for off in 0..4 {
            buf[off..off + theta.len() * 4].copy_from_slice(&bytes(&theta));
            let (a, _) = core_step::<8, 32, 2, 6>(
                &buf[off..off + theta.len() * 4],
                Activation::Tanh,
                &c,
                0.01,
            );
            outs.push(a.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
        }
        assert!(outs.windows(2).all(|w| w[0] == w[1]));
    }
}

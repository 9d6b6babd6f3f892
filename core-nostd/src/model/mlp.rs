//! Fixed-size dense MLP forward, weights read in place.
//!
//! ```
//! use pacoh_core::model::{arch::Activation, mlp::{MlpParams, MlpScratch, mlp_params}, weights::F32Slice};
//! // 2 → 3 → 1 with every parameter 0.5 (little-endian bytes, as in an image).
//! let bytes: Vec<u8> = (0..mlp_params(2, 3, 1, 1)).flat_map(|_| 0.5f32.to_le_bytes()).collect();
//! let net = MlpParams::<2, 3, 1, 1>::new(F32Slice::new(&bytes)).unwrap();
//! let mut y = [0.0f32];
//! net.forward(Activation::Relu, &[1.0, -1.0], &mut MlpScratch::new(), &mut y);
//! assert_eq!(y, [0.5 + 3.0 * 0.5 * 0.5]); // each hidden unit is 0.5 + 0.5 − 0.5
//! assert!(MlpParams::<2, 3, 1, 1>::new(F32Slice::new(&bytes[4..])).is_err());
//! ```
//!
//! Parameter layout of one network (the model image's payload is `particles` of these back to back): for each
//! layer in order (`input → width`, `depth − 1` times `width → width`, `width → output`), the weight matrix
//! `W` (`fan_out × fan_in`) in **panels** of [`PANEL`] = 8 rows, followed by the `fan_out` biases. Panel `p`
//! holds rows `8p .. min(8p + 8, fan_out)`, stored column by column: the panel's weights that multiply input
//! 0, then those that multiply input 1, and so on ([`weight_index`] gives the position of `W[row, col]`).
//! A layer with at most 8 outputs is therefore plain column-major. The panel layout lets the kernel keep 8
//! accumulators in FPU registers and read the weights strictly sequentially, one load per multiply-add with
//! small address offsets on a Cortex-M4F.
//!
//! Sizes are checked once, where the parameter view is made: [`MlpParams::new`] refuses a view that is not
//! exactly [`mlp_params`]`(IN, H, D, OUT)` values long with a typed [`LayoutError`] and splits it into its
//! layers. After that no size can be wrong: [`MlpParams::forward`] has no error path and no fallback value,
//! and nothing in this module panics, whatever the values (the crate denies indexing, `unwrap` and `panic`
//! outside tests). The ensemble and the actor hold their networks as [`MlpParams`], made by their own checked
//! constructors.
//!
//! Arithmetic is plain `f32` multiply then add (never a fused multiply-add), accumulated from the bias over
//! the inputs in index order, so every build (x86 host, Cortex-M4F) gives bit-identical results.

use crate::model::arch::Activation;
use crate::model::weights::F32Slice;

/// Number of parameters of a dense layer `fan_in → fan_out`.
pub const fn dense_params(fan_in: usize, fan_out: usize) -> usize {
    fan_in * fan_out + fan_out
}

/// Number of parameters of an MLP `IN → H (×D) → OUT` (see the module docs for the layout).
pub const fn mlp_params(input: usize, width: usize, depth: usize, output: usize) -> usize {
    dense_params(input, width)
        + depth.saturating_sub(1) * dense_params(width, width)
        + dense_params(width, output)
}

/// A parameter view whose length is not what the network it is meant for needs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum LayoutError {
    /// The network parameters.
    Params {
        /// Values the layout needs.
        expected: usize,
        /// Values given.
        found: usize,
    },
    /// The per-particle aleatoric standard deviations.
    AleatoricStd {
        /// Values the layout needs.
        expected: usize,
        /// Values given.
        found: usize,
    },
    /// The input standardisation statistics (fewer than the network's inputs).
    Stats {
        /// Values needed.
        expected: usize,
        /// Values given.
        found: usize,
    },
    /// A delta-state model whose inputs do not start with its state (no more inputs than outputs).
    StateInputs {
        /// Network inputs.
        inputs: usize,
        /// Network outputs (the state).
        outputs: usize,
    },
    /// The action bounds.
    Bounds {
        /// Values needed.
        expected: usize,
        /// Values given.
        found: usize,
    },
}

impl core::fmt::Display for LayoutError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let (what, expected, found) = match *self {
            LayoutError::Params { expected, found } => ("network parameters", expected, found),
            LayoutError::AleatoricStd { expected, found } => ("aleatoric stds", expected, found),
            LayoutError::Stats { expected, found } => ("normalisation statistics", expected, found),
            LayoutError::Bounds { expected, found } => ("action bounds", expected, found),
            LayoutError::StateInputs { inputs, outputs } => {
                return write!(
                    f,
                    "a delta-state model needs more inputs ({inputs}) than outputs ({outputs})"
                );
            }
        };
        write!(f, "{found} {what} where the layout needs {expected}")
    }
}

impl core::error::Error for LayoutError {}

/// Rows per weight panel (see the module docs): the accumulators of one panel stay in FPU registers while
/// the kernel walks over the inputs, and the panel's weights are read strictly sequentially.
pub const PANEL: usize = 8;

/// Position of `W[row, col]` of a `fan_in → fan_out` layer within the layer's weights (panel layout).
///
/// ```
/// use pacoh_core::model::mlp::weight_index;
/// // 3 inputs, 10 outputs: panel 0 holds rows 0..8, panel 1 rows 8..10.
/// assert_eq!(weight_index(3, 10, 0, 0), 0);
/// assert_eq!(weight_index(3, 10, 7, 0), 7);
/// assert_eq!(weight_index(3, 10, 0, 1), 8);
/// assert_eq!(weight_index(3, 10, 8, 0), 24);
/// assert_eq!(weight_index(3, 10, 9, 2), 29);
/// ```
pub const fn weight_index(fan_in: usize, fan_out: usize, row: usize, col: usize) -> usize {
    let panel = row / PANEL;
    let start = panel * PANEL;
    let rows = if fan_out - start < PANEL {
        fan_out - start
    } else {
        PANEL
    };
    start * fan_in + col * rows + (row - start)
}

/// `acc[k] += w[k] · x` for one panel column.
#[inline(always)]
fn axpy(acc: &mut [f32], w: &[f32], x: f32) {
    for (a, &wk) in acc.iter_mut().zip(w) {
        *a += wk * x;
    }
}

/// The parameters of one dense layer `IN → OUT`: exactly `IN·OUT` weights (panel layout) and `OUT` biases.
#[derive(Clone, Copy, Debug)]
pub(crate) struct DenseParams<'a, const IN: usize, const OUT: usize> {
    pub(crate) weights: F32Slice<'a>,
    pub(crate) bias: F32Slice<'a>,
}

impl<'a, const IN: usize, const OUT: usize> DenseParams<'a, IN, OUT> {
    /// The layer at the front of `values` and what follows it; `None` if `values` is too short.
    pub(crate) fn take(values: F32Slice<'a>) -> Option<(Self, F32Slice<'a>)> {
        let (weights, rest) = values.split_at(IN * OUT)?;
        let (bias, rest) = rest.split_at(OUT)?;
        Some((Self { weights, bias }, rest))
    }
}

/// One dense layer `y = W x + b`. Every output accumulates its bias and then its terms in input order, on
/// both storage paths.
#[inline]
pub(crate) fn dense<const IN: usize, const OUT: usize>(
    layer: DenseParams<'_, IN, OUT>,
    x: &[f32; IN],
    y: &mut [f32; OUT],
) {
    layer.bias.copy_into(y);
    let (panels, tail) = y.as_chunks_mut::<PANEL>();
    let mut blocks = layer.weights.chunks(IN * PANEL);
    for (acc, block) in panels.iter_mut().zip(&mut blocks) {
        match block {
            F32Slice::Aligned(p) => {
                // A local copy that nothing else borrows, so that the accumulators live in registers.
                let mut a = *acc;
                for (col, &xj) in p.as_chunks::<PANEL>().0.iter().zip(x) {
                    axpy(&mut a, col, xj);
                }
                *acc = a;
            }
            F32Slice::Bytes(p) => panel_from_bytes(acc, p, x),
        }
    }
    if tail.is_empty() {
        return;
    }
    // The last, partial panel: the `rows · IN` weights the full panels left.
    let rows = tail.len();
    match blocks.next() {
        Some(F32Slice::Aligned(p)) => {
            for (col, &xj) in p.chunks_exact(rows).zip(x) {
                axpy(tail, col, xj);
            }
        }
        Some(F32Slice::Bytes(p)) => panel_from_bytes(tail, p, x),
        None => {}
    }
}

/// The panel kernel for weights of any alignment: each column of `acc.len()` weights is decoded from its
/// bytes first. Kept out of line on purpose: inlined, LLVM merges it with the aligned path and then loads
/// the aligned weights through integer registers too (one extra instruction per multiply-add).
#[inline(never)]
fn panel_from_bytes(acc: &mut [f32], bytes: &[u8], x: &[f32]) {
    let rows = acc.len().min(PANEL);
    for (col, &xj) in bytes.chunks_exact(4 * rows).zip(x) {
        let mut c = [0.0f32; PANEL];
        for (ck, v) in c.iter_mut().zip(col.as_chunks::<4>().0) {
            *ck = f32::from_le_bytes(*v);
        }
        axpy(acc, &c, xj);
    }
}

/// Activation buffers for an MLP of hidden width `H`, provided by the caller (no heap, nothing hidden on the
/// stack beyond a few scalars).
#[derive(Clone, Debug)]
pub struct MlpScratch<const H: usize> {
    a: [f32; H],
    b: [f32; H],
}

impl<const H: usize> Default for MlpScratch<H> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const H: usize> MlpScratch<H> {
    /// Zeroed buffers.
    pub const fn new() -> Self {
        Self {
            a: [0.0; H],
            b: [0.0; H],
        }
    }
}

/// The parameters of one MLP `IN → H (×D hidden layers) → OUT`, checked once: a view of exactly
/// [`mlp_params`]`(IN, H, D, OUT)` values, split into its layers. Only [`MlpParams::new`] (and the ensemble,
/// for its particles) makes one, so [`MlpParams::forward`] has nothing left to check.
#[derive(Clone, Copy, Debug)]
pub struct MlpParams<'a, const IN: usize, const H: usize, const D: usize, const OUT: usize> {
    pub(crate) first: DenseParams<'a, IN, H>,
    /// The `D − 1` layers `H → H`, back to back.
    pub(crate) hidden: F32Slice<'a>,
    pub(crate) last: DenseParams<'a, H, OUT>,
}

impl<'a, const IN: usize, const H: usize, const D: usize, const OUT: usize>
    MlpParams<'a, IN, H, D, OUT>
{
    /// Values of one network's parameters.
    pub const LEN: usize = mlp_params(IN, H, D, OUT);

    /// Checks that `values` holds exactly [`Self::LEN`] values and splits them into layers;
    /// [`LayoutError::Params`] otherwise. Every size is at least 1 (a zero size does not compile).
    pub fn new(values: F32Slice<'a>) -> Result<Self, LayoutError> {
        let wrong = LayoutError::Params {
            expected: Self::LEN,
            found: values.len(),
        };
        if values.len() != Self::LEN {
            return Err(wrong);
        }
        Self::take(values).map(|(net, _)| net).ok_or(wrong)
    }

    /// The network at the front of `values` and what follows it; `None` if `values` is too short.
    pub(crate) fn take(values: F32Slice<'a>) -> Option<(Self, F32Slice<'a>)> {
        const {
            assert!(
                IN >= 1 && H >= 1 && D >= 1 && OUT >= 1,
                "an MLP needs at least one input, hidden unit, hidden layer and output"
            )
        };
        let (first, rest) = DenseParams::take(values)?;
        let (hidden, rest) = rest.split_at((D - 1) * dense_params(H, H))?;
        let (last, rest) = DenseParams::take(rest)?;
        Some((
            Self {
                first,
                hidden,
                last,
            },
            rest,
        ))
    }

    /// Copies every parameter value into `out`, in the layout order of the module docs (as far as `out`
    /// reaches).
    pub(crate) fn copy_to(&self, out: &mut [f32]) {
        let parts = [
            self.first.weights,
            self.first.bias,
            self.hidden,
            self.last.weights,
            self.last.bias,
        ];
        let mut dst = out.iter_mut();
        for part in parts {
            // The part first: a zip that ends on it takes nothing more from `dst`.
            for (v, d) in part.iter().zip(dst.by_ref()) {
                *d = v;
            }
        }
    }

    /// Forward pass: `y` from `x`, both in the network's own (normalised) units, the activation after every
    /// hidden layer and none after the output layer.
    pub fn forward(
        &self,
        activation: Activation,
        x: &[f32; IN],
        scratch: &mut MlpScratch<H>,
        y: &mut [f32; OUT],
    ) {
        let (mut cur, mut nxt) = (&mut scratch.a, &mut scratch.b);
        dense(self.first, x, cur);
        activation.apply(cur);
        // `hidden` holds exactly D − 1 layers (checked by `take`), each at least 2 values long (H ≥ 1).
        let mut rest = self.hidden;
        while let Some((layer, tail)) = DenseParams::<H, H>::take(rest) {
            dense(layer, cur, nxt);
            activation.apply(nxt);
            core::mem::swap(&mut cur, &mut nxt);
            rest = tail;
        }
        dense(self.last, cur, y);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Naive reference: row-by-row dot products over a row-major copy, in f64 then rounded.
    fn naive(params: &[f32], act: Activation, x: &[f32], sizes: &[usize]) -> Vec<f64> {
        let mut h: Vec<f64> = x.iter().map(|&v| v as f64).collect();
        let mut off = 0;
        for (l, win) in sizes.windows(2).enumerate() {
            let (fi, fo) = (win[0], win[1]);
            let w: Vec<f32> = (0..fi * fo)
                .map(|k| params[off + weight_index(fi, fo, k % fo, k / fo)])
                .collect();
            let b = &params[off + fi * fo..off + fi * fo + fo];
            off += fi * fo + fo;
            let mut out = vec![0.0f64; fo];
            for o in 0..fo {
                let mut acc = b[o] as f64;
                for j in 0..fi {
                    acc += w[j * fo + o] as f64 * h[j];
                }
                out[o] = acc;
            }
            if l + 2 < sizes.len() {
                for v in &mut out {
                    *v = match act {
                        Activation::Relu => v.max(0.0),
                        Activation::Tanh => v.tanh(),
                    };
                }
            }
            h = out;
        }
        h
    }

    #[test]
    fn forward_matches_naive_loops() {
        for act in [Activation::Relu, Activation::Tanh] {
            let p = crate::model::testing::xorshift_values(mlp_params(5, 19, 3, 4), 7, 1.0);
            let x = [0.3f32, -1.2, 2.0, 0.0, 0.7];
            let mut y = [0.0f32; 4];
            let mut s = MlpScratch::<19>::new();
            let bytes: Vec<u8> = p.iter().flat_map(|v| v.to_le_bytes()).collect();
            MlpParams::<5, 19, 3, 4>::new(F32Slice::new(&bytes))
                .unwrap()
                .forward(act, &x, &mut s, &mut y);
            let want = naive(&p, act, &x, &[5, 19, 19, 19, 4]);
            for (a, b) in y.iter().zip(&want) {
                assert!((*a as f64 - b).abs() < 1e-5, "{act:?}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn aligned_and_byte_paths_are_bit_identical() {
        let p = crate::model::testing::xorshift_values(mlp_params(8, 20, 2, 6), 3, 1.0);
        let mut buf = vec![0u8; p.len() * 4 + 4];
        let x = [0.5f32, -0.25, 1.0, 2.0, -3.0, 0.1, 0.9, -0.7];
        let mut outs = Vec::new();
        for off in 0..4 {
            for (i, v) in p.iter().enumerate() {
                buf[off + 4 * i..off + 4 * i + 4].copy_from_slice(&v.to_le_bytes());
            }
            let view = F32Slice::new(&buf[off..off + p.len() * 4]);
            let mut y = [0.0f32; 6];
            MlpParams::<8, 20, 2, 6>::new(view).unwrap().forward(
                Activation::Tanh,
                &x,
                &mut MlpScratch::new(),
                &mut y,
            );
            outs.push(y.map(f32::to_bits));
        }
        assert!(outs.windows(2).all(|w| w[0] == w[1]));
    }

    #[test]
    fn wrong_parameter_count_is_refused() {
        let p = vec![0u8; (mlp_params(2, 3, 1, 1) - 1) * 4];
        assert_eq!(
            MlpParams::<2, 3, 1, 1>::new(F32Slice::new(&p)).err(),
            Some(LayoutError::Params {
                expected: 13,
                found: 12
            })
        );
        let longer = vec![0u8; (mlp_params(2, 3, 1, 1) + 1) * 4];
        assert!(MlpParams::<2, 3, 1, 1>::new(F32Slice::new(&longer)).is_err());
    }

    #[test]
    fn relu_keeps_nan_and_zeroes_negatives() {
        let mut v = [-1.0f32, 0.5, f32::NAN, -0.0];
        Activation::Relu.apply(&mut v);
        assert_eq!(v[0], 0.0);
        assert_eq!(v[1], 0.5);
        assert!(v[2].is_nan());
    }
}

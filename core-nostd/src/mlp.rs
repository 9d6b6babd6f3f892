//! Fixed-size dense MLP forward, weights read in place.
//!
//! Parameter layout of one network (the model image's payload is `particles` of these back to back): for each
//! layer in order (`input → width`, `depth − 1` times `width → width`, `width → output`), the weight matrix
//! `W` (`fan_out × fan_in`) in **column-major** order — the `fan_out` weights that multiply input 0, then those
//! that multiply input 1, … — followed by the `fan_out` biases. Column-major lets the kernel stream one
//! contiguous column per input (`y += x_j · W[:, j]`), which keeps the accumulators in registers and the loads
//! sequential on a Cortex-M4F; it is also nalgebra's native storage order on the host.
//!
//! Arithmetic is plain `f32` multiply then add (never a fused multiply-add), accumulated from the bias over
//! the inputs in index order, so every build (x86 host, Cortex-M4F) gives bit-identical results.

use crate::arch::Activation;
use crate::weights::F32Slice;

/// Number of parameters of a dense layer `fan_in → fan_out`.
pub const fn dense_params(fan_in: usize, fan_out: usize) -> usize {
    fan_in * fan_out + fan_out
}

/// Number of parameters of an MLP `IN → H (×D) → OUT` (see the module docs for the layout).
pub const fn mlp_params(input: usize, width: usize, depth: usize, output: usize) -> usize {
    dense_params(input, width)
        + if depth > 1 { depth - 1 } else { 0 } * dense_params(width, width)
        + dense_params(width, output)
}

/// `y += x · col`, element by element.
#[inline(always)]
fn axpy(y: &mut [f32], col: &[f32], x: f32) {
    for (yo, &w) in y.iter_mut().zip(col) {
        *yo += w * x;
    }
}

/// One dense layer `y = W x + b` with `W`, `b` read from `params` (layout in the module docs).
///
/// `params` must hold exactly `dense_params(IN, OUT)` values; a shorter slice leaves the missing terms out
/// rather than panicking (the image decoder has already checked every size).
#[inline]
pub fn dense<const IN: usize, const OUT: usize>(
    params: F32Slice<'_>,
    x: &[f32; IN],
    y: &mut [f32; OUT],
) {
    let (w, b) = params
        .split_at(IN * OUT)
        .unwrap_or((F32Slice::Aligned(&[]), F32Slice::Aligned(&[])));
    for (o, yo) in y.iter_mut().enumerate() {
        *yo = b.get(o).unwrap_or(0.0);
    }
    match w {
        F32Slice::Aligned(w) => {
            for (col, &xj) in w.chunks_exact(OUT).zip(x) {
                axpy(y, col, xj);
            }
        }
        F32Slice::Bytes(w) => {
            let mut col = [0.0f32; OUT];
            for (bytes, &xj) in w.chunks_exact(4 * OUT).zip(x) {
                for (c, v) in col.iter_mut().zip(bytes.as_chunks::<4>().0) {
                    *c = f32::from_le_bytes(*v);
                }
                axpy(y, &col, xj);
            }
        }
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

/// Forward pass of one MLP `IN → H (×D hidden layers) → OUT` whose parameters are `params`.
///
/// Inputs and outputs are in the network's own (normalised) units. Returns `false` (and leaves `y`
/// unspecified) only if `params` does not hold exactly `mlp_params(IN, H, D, OUT)` values.
pub fn mlp_forward<const IN: usize, const H: usize, const D: usize, const OUT: usize>(
    params: F32Slice<'_>,
    activation: Activation,
    x: &[f32; IN],
    scratch: &mut MlpScratch<H>,
    y: &mut [f32; OUT],
) -> bool {
    if D == 0 || params.len() != mlp_params(IN, H, D, OUT) {
        return false;
    }
    let Some((first, mut rest)) = params.split_at(dense_params(IN, H)) else {
        return false;
    };
    let (mut cur, mut nxt) = (&mut scratch.a, &mut scratch.b);
    dense::<IN, H>(first, x, cur);
    activation.apply(cur);
    for _ in 1..D {
        let Some((layer, tail)) = rest.split_at(dense_params(H, H)) else {
            return false;
        };
        dense::<H, H>(layer, cur, nxt);
        activation.apply(nxt);
        core::mem::swap(&mut cur, &mut nxt);
        rest = tail;
    }
    dense::<H, OUT>(rest, cur, y);
    true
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
            let w = &params[off..off + fi * fo];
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

    fn params(n: usize, seed: u32) -> Vec<f32> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 17;
                s ^= s << 5;
                (s >> 8) as f32 / (1u32 << 24) as f32 - 0.5
            })
            .collect()
    }

    #[test]
    fn forward_matches_naive_loops() {
        for act in [Activation::Relu, Activation::Tanh] {
            let p = params(mlp_params(5, 7, 3, 4), 7);
            let x = [0.3f32, -1.2, 2.0, 0.0, 0.7];
            let mut y = [0.0f32; 4];
            let mut s = MlpScratch::<7>::new();
            let bytes: Vec<u8> = p.iter().flat_map(|v| v.to_le_bytes()).collect();
            assert!(mlp_forward::<5, 7, 3, 4>(
                F32Slice::new(&bytes),
                act,
                &x,
                &mut s,
                &mut y
            ));
            let want = naive(&p, act, &x, &[5, 7, 7, 7, 4]);
            for (a, b) in y.iter().zip(&want) {
                assert!((*a as f64 - b).abs() < 1e-5, "{act:?}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn aligned_and_byte_paths_are_bit_identical() {
        let p = params(mlp_params(8, 16, 2, 6), 3);
        let mut buf = vec![0u8; p.len() * 4 + 4];
        let x = [0.5f32, -0.25, 1.0, 2.0, -3.0, 0.1, 0.9, -0.7];
        let mut outs = Vec::new();
        for off in 0..4 {
            for (i, v) in p.iter().enumerate() {
                buf[off + 4 * i..off + 4 * i + 4].copy_from_slice(&v.to_le_bytes());
            }
            let view = F32Slice::new(&buf[off..off + p.len() * 4]);
            let mut y = [0.0f32; 6];
            assert!(mlp_forward::<8, 16, 2, 6>(
                view,
                Activation::Tanh,
                &x,
                &mut MlpScratch::new(),
                &mut y
            ));
            outs.push(y.map(f32::to_bits));
        }
        assert!(outs.windows(2).all(|w| w[0] == w[1]));
    }

    #[test]
    fn wrong_parameter_count_is_refused() {
        let p = vec![0u8; (mlp_params(2, 3, 1, 1) - 1) * 4];
        let mut y = [0.0f32; 1];
        assert!(!mlp_forward::<2, 3, 1, 1>(
            F32Slice::new(&p),
            Activation::Relu,
            &[1.0, 2.0],
            &mut MlpScratch::new(),
            &mut y
        ));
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

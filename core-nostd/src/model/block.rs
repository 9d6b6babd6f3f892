//! The MLP forward for a block of `B` inputs at once: every weight is loaded once and used for the `B`
//! members, which is what makes a planner's population cheap to evaluate on a microcontroller (a one-input
//! forward needs one load per multiply-add, because every weight is used once).
//!
//! Results are **bit for bit** those of [`MlpParams::forward`] for each member: every output starts from its
//! bias and adds its terms in input order, `f32` multiply then add, exactly as the one-input kernel does; only
//! the order in which the members' operations interleave changes, which no member's value depends on.
//!
//! Layout: the block's activations are stored member-minor, `[[f32; B]; H]` (unit `j`'s values of the `B`
//! members side by side), so that the kernel reads the `B` values of one input column together. A panel of
//! [`PANEL`] rows is processed in register blocks of [`block_rows`]`(B)` rows: `R·B ≤ 16` accumulators plus
//! `R` weights and `B` inputs stay within the Cortex-M4F's 32 single-precision registers, and each block
//! column costs `R + B` loads for `R·B` multiply-adds (one load per multiply-add at `B = 1`, half a load at
//! `B = 4`).
//!
//! ```
//! use pacoh_core::model::{arch::Activation, block::MlpBlockScratch, mlp::{MlpParams, MlpScratch, mlp_params}, weights::F32Slice};
//! let bytes: Vec<u8> = (0..mlp_params(2, 3, 1, 1)).flat_map(|k| (k as f32 * 0.1 - 0.3).to_le_bytes()).collect();
//! let net = MlpParams::<2, 3, 1, 1>::new(F32Slice::new(&bytes)).unwrap();
//! let xs = [[1.0, -1.0], [0.5, 2.0], [0.0, 0.25], [-3.0, 1.0]];
//! let mut ys = [[0.0f32]; 4];
//! net.forward_block(Activation::Relu, &xs, &mut MlpBlockScratch::new(), &mut ys);
//! for (x, y) in xs.iter().zip(&ys) {
//!     let mut one = [0.0f32];
//!     net.forward(Activation::Relu, x, &mut MlpScratch::new(), &mut one);
//!     assert_eq!(one[0].to_bits(), y[0].to_bits());
//! }
//! ```

use crate::model::arch::Activation;
use crate::model::mlp::{DenseParams, MlpParams, PANEL, dense};
use crate::model::weights::F32Slice;

/// Largest block the planner uses ([`crate::control::planning::EnsembleModel`]).
pub const MAX_BLOCK: usize = 4;

/// Rows per register block of the `B`-member kernel: 8 for `B ≤ 2`, 4 for `B ≤ 4`, 2 above, so that the
/// `R·B` accumulators stay at or below 16 registers.
pub const fn block_rows(b: usize) -> usize {
    if b <= 2 {
        8
    } else if b <= 4 {
        4
    } else {
        2
    }
}

/// Activation buffers of a block forward of hidden width `H` and `B` members, provided by the caller.
#[derive(Clone, Debug)]
pub struct MlpBlockScratch<const H: usize, const B: usize> {
    a: [[f32; B]; H],
    b: [[f32; B]; H],
}

impl<const H: usize, const B: usize> Default for MlpBlockScratch<H, B> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const H: usize, const B: usize> MlpBlockScratch<H, B> {
    /// Zeroed buffers.
    pub const fn new() -> Self {
        Self {
            a: [[0.0; B]; H],
            b: [[0.0; B]; H],
        }
    }
}

/// `acc[k] += w[k] · x` over the shorter of the two.
#[inline(always)]
fn axpy(acc: &mut [f32], w: &[f32], x: f32) {
    for (a, &wk) in acc.iter_mut().zip(w) {
        *a += wk * x;
    }
}

/// Rows `c·R .. (c+1)·R` of one full panel for the `B` members: `cols` are the panel's `IN` columns of
/// [`PANEL`] weights, `xt` the members' inputs (member-minor), `bias` the panel's biases, `out` the panel's
/// rows (member-minor).
#[inline(always)]
fn panel_rows<const B: usize, const R: usize>(
    c: usize,
    cols: &[[f32; PANEL]],
    xt: &[[f32; B]],
    bias: &[f32; PANEL],
    out: &mut [[f32; B]; PANEL],
) {
    let (Some(b0), Some(dst)) = (
        bias.as_chunks::<R>().0.get(c),
        out.as_chunks_mut::<R>().0.get_mut(c),
    ) else {
        return;
    };
    // Local accumulators that nothing else borrows, so that they live in registers.
    let mut acc = [*b0; B];
    for (col, xj) in cols.iter().zip(xt) {
        let Some(w) = col.as_chunks::<R>().0.get(c) else {
            return;
        };
        for (a, &x) in acc.iter_mut().zip(xj) {
            axpy(a, w, x);
        }
    }
    store_rows(&acc, dst);
}

/// One dense layer `y = W x + b` for `B` members (member-minor `xt` and `yt`); the per-member order of
/// operations is [`dense`]'s. Weights that are not aligned `f32`s take the one-member kernel per member.
#[inline]
fn dense_block<const IN: usize, const OUT: usize, const B: usize>(
    layer: DenseParams<'_, IN, OUT>,
    xt: &[[f32; B]; IN],
    yt: &mut [[f32; B]; OUT],
) {
    let F32Slice::Aligned(weights) = layer.weights else {
        return dense_per_member(layer, xt, yt);
    };
    let mut bias = [0.0f32; OUT];
    layer.bias.copy_into(&mut bias);
    let (panels, tail) = yt.as_chunks_mut::<PANEL>();
    let (bias_panels, bias_tail) = bias.as_chunks::<PANEL>();
    let mut blocks = weights.chunks_exact(IN * PANEL);
    for ((out, b), block) in panels.iter_mut().zip(bias_panels).zip(&mut blocks) {
        let cols = block.as_chunks::<PANEL>().0;
        let r = block_rows(B);
        if r == PANEL {
            panel_rows::<B, PANEL>(0, cols, xt, b, out);
        } else if r == 4 {
            for c in 0..PANEL / 4 {
                panel_rows::<B, 4>(c, cols, xt, b, out);
            }
        } else {
            for c in 0..PANEL / 2 {
                panel_rows::<B, 2>(c, cols, xt, b, out);
            }
        }
    }
    if tail.is_empty() {
        return;
    }
    // The last, partial panel (`rows < 8` outputs, the `rows · IN` weights the full panels left, column
    // by column): pairs of rows for all the members at once, then the odd row.
    let rest = blocks.remainder();
    let rows = tail.len();
    let (pairs, odd) = tail.as_chunks_mut::<2>();
    let (bias_pairs, bias_odd) = bias_tail.as_chunks::<2>();
    for (c, (out, b)) in pairs.iter_mut().zip(bias_pairs).enumerate() {
        let mut acc = [*b; B];
        for (col, xj) in rest.chunks_exact(rows).zip(xt) {
            let Some(w) = col.get(2 * c..2 * c + 2) else {
                return;
            };
            for (a, &x) in acc.iter_mut().zip(xj) {
                axpy(a, w, x);
            }
        }
        store_rows(&acc, out);
    }
    if let (Some(out), Some(&b)) = (odd.first_mut(), bias_odd.first()) {
        let mut acc = [[b]; B];
        for (col, xj) in rest.chunks_exact(rows).zip(xt) {
            let Some(w) = col.last() else {
                return;
            };
            for (a, &x) in acc.iter_mut().zip(xj) {
                axpy(a, core::slice::from_ref(w), x);
            }
        }
        store_rows(&acc, core::slice::from_mut(out));
    }
}

/// Writes register-block accumulators (`acc[member][row]`) into member-minor rows.
#[inline(always)]
fn store_rows<const B: usize, const R: usize>(acc: &[[f32; R]; B], out: &mut [[f32; B]]) {
    for (member, a) in acc.iter().enumerate() {
        for (row, &v) in out.iter_mut().zip(a) {
            if let Some(d) = row.get_mut(member) {
                *d = v;
            }
        }
    }
}

/// [`dense`] for each member in turn (weights of any alignment).
fn dense_per_member<const IN: usize, const OUT: usize, const B: usize>(
    layer: DenseParams<'_, IN, OUT>,
    xt: &[[f32; B]; IN],
    yt: &mut [[f32; B]; OUT],
) {
    for member in 0..B {
        let mut x = [0.0f32; IN];
        for (d, col) in x.iter_mut().zip(xt) {
            if let Some(&v) = col.get(member) {
                *d = v;
            }
        }
        let mut y = [0.0f32; OUT];
        dense(layer, &x, &mut y);
        for (row, v) in yt.iter_mut().zip(y) {
            if let Some(d) = row.get_mut(member) {
                *d = v;
            }
        }
    }
}

/// Member-minor copy of `B` inputs: `xt[j][b] = xs[b][j]`.
pub(crate) fn transpose_in<const N: usize, const B: usize>(
    xs: &[[f32; N]; B],
    xt: &mut [[f32; B]; N],
) {
    for (member, x) in xs.iter().enumerate() {
        for (col, &v) in xt.iter_mut().zip(x) {
            if let Some(d) = col.get_mut(member) {
                *d = v;
            }
        }
    }
}

/// Member-major copy of `B` outputs: `ys[b][k] = yt[k][b]`.
pub(crate) fn transpose_out<const N: usize, const B: usize>(
    yt: &[[f32; B]; N],
    ys: &mut [[f32; N]; B],
) {
    for (member, y) in ys.iter_mut().enumerate() {
        for (d, col) in y.iter_mut().zip(yt) {
            if let Some(&v) = col.get(member) {
                *d = v;
            }
        }
    }
}

impl<const IN: usize, const H: usize, const D: usize, const OUT: usize>
    MlpParams<'_, IN, H, D, OUT>
{
    /// [`MlpParams::forward`] for `B` inputs at once: `ys[b]` from `xs[b]`, bit for bit what `forward`
    /// gives for `xs[b]` (see the module docs).
    pub fn forward_block<const B: usize>(
        &self,
        activation: Activation,
        xs: &[[f32; IN]; B],
        scratch: &mut MlpBlockScratch<H, B>,
        ys: &mut [[f32; OUT]; B],
    ) {
        let mut xt = [[0.0f32; B]; IN];
        transpose_in(xs, &mut xt);
        let mut yt = [[0.0f32; B]; OUT];
        self.forward_block_t(activation, &xt, scratch, &mut yt);
        transpose_out(&yt, ys);
    }

    /// The block forward on member-minor inputs and outputs (what the ensemble calls per particle).
    pub(crate) fn forward_block_t<const B: usize>(
        &self,
        activation: Activation,
        xt: &[[f32; B]; IN],
        scratch: &mut MlpBlockScratch<H, B>,
        yt: &mut [[f32; B]; OUT],
    ) {
        let (mut cur, mut nxt) = (&mut scratch.a, &mut scratch.b);
        dense_block(self.first, xt, cur);
        activation.apply(cur.as_flattened_mut());
        let mut rest = self.hidden;
        while let Some((layer, tail)) = DenseParams::<H, H>::take(rest) {
            dense_block(layer, cur, nxt);
            activation.apply(nxt.as_flattened_mut());
            core::mem::swap(&mut cur, &mut nxt);
            rest = tail;
        }
        dense_block(self.last, cur, yt);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::mlp::{MlpScratch, mlp_params};

    /// Every member of a block forward equals the one-input forward, bit for bit.
    fn check<const IN: usize, const H: usize, const D: usize, const OUT: usize, const B: usize>(
        act: Activation,
        offset: usize,
    ) {
        let p = crate::model::testing::xorshift_values(
            mlp_params(IN, H, D, OUT),
            (IN * 31 + H + B) as u32,
            1.0,
        );
        let mut buf = vec![0u8; p.len() * 4 + 4];
        for (i, v) in p.iter().enumerate() {
            buf[offset + 4 * i..offset + 4 * i + 4].copy_from_slice(&v.to_le_bytes());
        }
        let net =
            MlpParams::<IN, H, D, OUT>::new(F32Slice::new(&buf[offset..offset + p.len() * 4]))
                .unwrap();
        // Inputs of every sign and size, some large enough to saturate tanh, and exact zeros.
        let xs: [[f32; IN]; B] = core::array::from_fn(|b| {
            core::array::from_fn(|j| {
                if (b + j) % 5 == 0 {
                    0.0
                } else {
                    ((b * 7 + j * 3) % 11) as f32 * 0.37 - 1.9
                }
            })
        });
        let mut ys = [[0.0f32; OUT]; B];
        net.forward_block(act, &xs, &mut MlpBlockScratch::new(), &mut ys);
        for (x, y) in xs.iter().zip(&ys) {
            let mut one = [0.0f32; OUT];
            net.forward(act, x, &mut MlpScratch::new(), &mut one);
            assert_eq!(
                one.map(f32::to_bits),
                y.map(f32::to_bits),
                "{act:?} B {B} offset {offset}"
            );
        }
    }

    #[test]
    fn every_block_size_equals_the_one_input_forward_bit_for_bit() {
        for act in [Activation::Relu, Activation::Tanh] {
            for offset in [0, 1] {
                // The car's shapes, a width that is not a multiple of the panel, a single hidden layer.
                check::<8, 32, 2, 6, 1>(act, offset);
                check::<8, 32, 2, 6, 2>(act, offset);
                check::<8, 32, 2, 6, 3>(act, offset);
                check::<8, 32, 2, 6, 4>(act, offset);
                check::<8, 64, 2, 6, 4>(act, offset);
                check::<5, 19, 3, 4, 4>(act, offset);
                check::<5, 19, 3, 11, 2>(act, offset);
                check::<3, 12, 1, 9, 5>(act, offset);
                check::<3, 12, 1, 9, 8>(act, offset);
            }
        }
    }

    #[test]
    fn register_blocks_fit_sixteen_accumulators() {
        for b in 1..=8 {
            let r = block_rows(b);
            assert!(PANEL.is_multiple_of(r) && r * b <= 16, "B {b}: R {r}");
        }
        assert_eq!(block_rows(4) * 4, 16);
    }
}

//! Dense layers on point panels: the planner's products, with the weights packed once and the bias and
//! activation fused into the product.
//!
//! A planner evaluates the same few networks on thousands of points per control step, so here the weights
//! are packed once (by [`PackedLayer::new`]) and the points are the vector lanes. A **panel** holds
//! [`LANES`] points, feature after feature: entry `(f, l)` (feature `f` of the panel's point `l`) at
//! `f · LANES + l`, so that one feature of all its points is one contiguous run of `LANES` values. A layer
//! maps an input panel (`fan_in × LANES`) to an output panel (`fan_out × LANES`) of the same layout, ready
//! for the next layer.
//!
//! The register block is [`MR`] output units × [`LANES`] points: every step `p` of the inner dimension
//! loads the `LANES` values of input feature `p` once and broadcasts `MR` packed weights, `MR · LANES`
//! multiply-adds on `MR · LANES / 8` accumulator registers of eight lanes (12 of AVX2's 16 at 6 × 16).
//! The weights are packed in blocks of `MR` rows, `p`-major, zero rows padding the last block, so the
//! broadcasts read consecutive memory. The accumulators start at the bias, and the activation is applied
//! to them before the one store of the block.

use pacoh_core::Activation;

use crate::numerics::matmul::fma;

/// Points per panel: the vector lanes of a register block (two AVX2 registers of eight `f32`).
pub const LANES: usize = 16;

/// Output units per register block.
pub const MR: usize = 6;

/// The register block: `bias + W·x` for one block of `MR` rows over one panel, the inner dimension
/// being the entries of `xs` (one row of `LANES` points each) and `ws` (`MR` packed weights each).
#[inline(always)]
fn block(xs: &[[f32; LANES]], ws: &[[f32; MR]], bias: &[f32; MR]) -> [[f32; LANES]; MR] {
    // element by element (`array::map` was left as a call returning through memory)
    let mut acc = [[0.0f32; LANES]; MR];
    for (row, &b) in acc.iter_mut().zip(bias) {
        for v in row {
            *v = b;
        }
    }
    for (xp, w) in xs.iter().zip(ws) {
        for t in 0..MR {
            let wt = w[t];
            for l in 0..LANES {
                acc[t][l] = fma(wt, xp[l], acc[t][l]);
            }
        }
    }
    acc
}

/// One dense layer `z = act(W·x + b)` packed for [`PackedLayer::apply`].
#[derive(Clone, Debug, PartialEq)]
pub struct PackedLayer {
    fan_in: usize,
    fan_out: usize,
    /// `W` in blocks of [`MR`] rows: entry `(r, p)` at `((r / MR) · fan_in + p) · MR + r % MR`; zero rows
    /// beyond `fan_out`.
    weights: Vec<f32>,
    /// The biases, zero beyond `fan_out`.
    bias: Vec<f32>,
    /// `None` for the output layer.
    activation: Option<Activation>,
}

impl PackedLayer {
    /// Packs the layer with weights `w` (`fan_out × fan_in`, column-major: `W[r, p]` at `p · fan_out + r`,
    /// the training layout of [`crate::numerics::net`]) and biases `b`; `activation` after the product,
    /// or none.
    ///
    /// # Panics
    /// If `w` or `b` is not of the stated size.
    pub fn new(
        fan_in: usize,
        fan_out: usize,
        w: &[f32],
        b: &[f32],
        activation: Option<Activation>,
    ) -> Self {
        assert_eq!(w.len(), fan_in * fan_out, "PackedLayer: weight count");
        assert_eq!(b.len(), fan_out, "PackedLayer: bias count");
        let blocks = fan_out.div_ceil(MR);
        let mut weights = vec![0.0f32; blocks * fan_in * MR];
        for r in 0..fan_out {
            for p in 0..fan_in {
                weights[((r / MR) * fan_in + p) * MR + r % MR] = w[p * fan_out + r];
            }
        }
        let mut bias = vec![0.0f32; blocks * MR];
        bias[..fan_out].copy_from_slice(b);
        Self {
            fan_in,
            fan_out,
            weights,
            bias,
            activation,
        }
    }

    /// Inputs per point.
    pub fn fan_in(&self) -> usize {
        self.fan_in
    }

    /// Outputs per point.
    pub fn fan_out(&self) -> usize {
        self.fan_out
    }

    /// Rows of an output panel: `fan_out` rounded up to whole register blocks (the rows beyond `fan_out`
    /// hold the activation of zero, and the next layer does not read them).
    pub fn rows(&self) -> usize {
        self.fan_out.div_ceil(MR) * MR
    }

    /// `out = act(W · x + b)` for `panels` panels: input panel `q` is `x[q·x_rows·LANES ..]`, of which
    /// the first `fan_in × LANES` values are read (`x_rows ≥ fan_in`: the previous layer's
    /// [`PackedLayer::rows`], or the input's width); output panel `q` is
    /// `out[q·rows·LANES .. (q+1)·rows·LANES]` with `rows` = [`PackedLayer::rows`], whole register blocks
    /// (see the module docs for the layout).
    ///
    /// # Panics
    /// If `x_rows < fan_in`, or `x` or `out` is shorter than that.
    // Not inlined, and over all the panels of a layer at once: compiled once, the same code in every
    // caller (inlined per panel, the register blocks came out differently in different callers, some with
    // the accumulators on the stack).
    #[inline(never)]
    pub fn apply(&self, x: &[f32], x_rows: usize, out: &mut [f32], panels: usize) {
        assert!(x_rows >= self.fan_in, "PackedLayer::apply: input rows");
        let (x, out) = (
            &x[..panels * x_rows * LANES],
            &mut out[..panels * self.rows() * LANES],
        );
        // The activation chosen once per layer, so that each variant's epilogue is straight-line code on
        // the accumulators.
        match self.activation {
            None => self.run(x, x_rows, out, |v| v),
            // a select, not `max` (which would turn NaN into 0)
            Some(Activation::Relu) => self.run(x, x_rows, out, |v| if v < 0.0 { 0.0 } else { v }),
            Some(Activation::Tanh) => self.run(x, x_rows, out, pacoh_core::model::math::tanh),
        }
    }

    /// [`PackedLayer::apply`] with the activation `act` applied to every row of a block before its store.
    #[inline(always)]
    fn run(&self, x: &[f32], x_rows: usize, out: &mut [f32], act: impl Fn(f32) -> f32 + Copy) {
        let fi = self.fan_in;
        let rows = self.rows();
        for (xp, op) in x
            .chunks_exact(x_rows * LANES)
            .zip(out.chunks_exact_mut(rows * LANES))
        {
            self.panel(&xp[..fi * LANES], op, act);
        }
    }

    /// One panel of [`PackedLayer::run`].
    #[inline(always)]
    fn panel(&self, x: &[f32], out: &mut [f32], act: impl Fn(f32) -> f32 + Copy) {
        let fi = self.fan_in;
        let (xs, _) = x.as_chunks::<LANES>();
        let (outs, _) = out.as_chunks_mut::<LANES>();
        let blocks = self
            .weights
            .chunks_exact(fi * MR)
            .zip(self.bias.as_chunks::<MR>().0);
        for ((wp, bias), dst) in blocks.zip(outs.as_chunks_mut::<MR>().0) {
            let (ws, _) = wp.as_chunks::<MR>();
            // The activation on the way out, element by element: a copy of the whole block (or
            // `array::map` on it) became a call to `memmove` through a stack copy.
            let acc = block(xs, ws, bias);
            #[allow(clippy::needless_range_loop)] // constant indices keep `acc` in registers
            for t in 0..MR {
                for l in 0..LANES {
                    dst[t][l] = act(acc[t][l]);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Every shape around the block boundaries (fan-outs 1 to 13 and 200) against a naive loop in f64.
    #[test]
    fn a_panel_layer_matches_a_naive_product() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let outs = (1..=13).chain([31, 32, 200]);
        for fo in outs {
            for fi in [1usize, 2, 7, 8, 33, 200] {
                for act in [None, Some(Activation::Relu), Some(Activation::Tanh)] {
                    let w: Vec<f32> = (0..fo * fi).map(|_| rng.random_range(-1.0..1.0)).collect();
                    let b: Vec<f32> = (0..fo).map(|_| rng.random_range(-1.0..1.0)).collect();
                    let x: Vec<f32> = (0..fi * LANES)
                        .map(|_| rng.random_range(-1.0..1.0))
                        .collect();
                    let layer = PackedLayer::new(fi, fo, &w, &b, act);
                    // the output is written only where it belongs: a sentinel after it stays
                    let rows = layer.rows();
                    assert!(rows >= fo && rows.is_multiple_of(MR) && rows < fo + MR);
                    let mut out = vec![f32::NAN; rows * LANES + 1];
                    out[rows * LANES] = 1234.5;
                    layer.apply(&x, fi, &mut out, 1);
                    assert_eq!(out[rows * LANES], 1234.5, "wrote past the panel");
                    for r in 0..fo {
                        for l in 0..LANES {
                            let z: f64 = f64::from(b[r])
                                + (0..fi)
                                    .map(|p| f64::from(w[p * fo + r]) * f64::from(x[p * LANES + l]))
                                    .sum::<f64>();
                            let want = match act {
                                None => z,
                                Some(Activation::Relu) => z.max(0.0),
                                Some(Activation::Tanh) => z.tanh(),
                            };
                            let got = f64::from(out[r * LANES + l]);
                            let tol = 1e-5 * (1.0 + (fi as f64).sqrt());
                            assert!(
                                (got - want).abs() < tol,
                                "{fi}→{fo} {act:?} [{r},{l}]: {got} vs {want}"
                            );
                        }
                    }
                }
            }
        }
    }
}

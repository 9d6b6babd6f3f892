//! A 16-bit fixed-point copy of an MLP: integer weights and activations, 32-bit accumulators, exact and
//! therefore bit-identical on every build — the groundwork of the integer path where the Cortex-M4's DSP
//! multiply-adds (`SMLAD`: two 16 × 16 products added to a 32-bit accumulator in one cycle) pay.
//!
//! The scheme, per layer `IN → OUT` with inputs `x = s_x · x_q`:
//! - weights row by row, `w[r][j] = s_r · w_q[r][j]` with `s_r = max_j |w[r][j]| / 32767` (16-bit, row-major,
//!   the inputs of a row side by side, so that pairs of weights and pairs of inputs are single 32-bit loads);
//! - the bias in the accumulator's units, `b_q[r] = round(b[r] / (s_r s_x))`;
//! - `acc[r] = b_q[r] + Σ_j w_q[r][j] · x_q[j]` in `i32`;
//! - hidden layers: ReLU, then `x'_q = sat(round(acc · M_r))` with `M_r = s_r s_x / s_x'` as a 32-bit
//!   multiplier and a right shift (rounding half up), saturated to the next layer's range; the output layer:
//!   `y[r] = acc[r] as f32 · (s_r s_x)`.
//!
//! The activation range of every layer is chosen at quantisation so that no accumulator can overflow: with
//! `|x_q| ≤ X` guaranteed (the inputs are clamped to the declared range, the hidden activations saturated),
//! `|acc[r]| ≤ |b_q[r]| + X · Σ_j |w_q[r][j]|`; [`QuantMlp::quantise`] picks the largest `X ≤ 32767` that keeps
//! the weight terms within three quarters of 2³¹ for every row, requires `|b_q[r]| < 2²⁹` (the last quarter),
//! and refuses the network ([`QuantError`], with the layer) when the declared range leaves fewer than
//! [`MIN_BITS`] bits. Hidden ranges come from interval bounds of the layer before
//! (`|y[r]| ≤ |b[r]| + Σ_j |w[r][j]| · R`); the rounding of weights and biases can exceed them by a few units,
//! which the saturation absorbs. On an error the network is left partly overwritten: use it only after `Ok`.
//!
//! Only ReLU networks: `tanh` has no exact integer form here (a table would be the next step).

use crate::model::arch::Activation;
use crate::model::mlp::{MlpParams, weight_index};

/// The largest 16-bit magnitude used (symmetric range).
const Q_MAX: i32 = 32_767;
/// Fewest bits of activation resolution a layer may be left with before quantisation is refused.
pub const MIN_BITS: u32 = 8;
/// Fractional bits of the requantisation multipliers.
const MULT_BITS: u32 = 30;

/// Why a network cannot be quantised.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub enum QuantError {
    /// A `tanh` network (only ReLU has an exact integer form here).
    Activation,
    /// The declared input range is not a positive finite number.
    Range,
    /// A weight or bias is not finite.
    NotFinite {
        /// Layer, 0 = the first.
        layer: usize,
    },
    /// The layer's accumulators would overflow unless its inputs kept fewer than [`MIN_BITS`] bits.
    Overflow {
        /// Layer, 0 = the first.
        layer: usize,
        /// The largest input magnitude the accumulators allow.
        max_input: i32,
    },
}

impl core::fmt::Display for QuantError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            QuantError::Activation => f.write_str("only ReLU networks have an integer form"),
            QuantError::Range => {
                f.write_str("the declared input range must be positive and finite")
            }
            QuantError::NotFinite { layer } => {
                write!(f, "layer {layer} has a non-finite parameter")
            }
            QuantError::Overflow { layer, max_input } => write!(
                f,
                "layer {layer}'s 32-bit accumulators overflow for its declared input range unless its inputs keep at most ±{max_input} ({MIN_BITS} bits needed)"
            ),
        }
    }
}

impl core::error::Error for QuantError {}

/// Most inputs of a quantised layer.
pub const MAX_QUANT_INPUTS: usize = 64;
/// Pairs of 16-bit values per row at most.
const MAX_PAIRS: usize = MAX_QUANT_INPUTS / 2;

/// Two 16-bit values in one word: `lo` in the low half (what a little-endian 32-bit load of two adjacent
/// `i16` gives).
#[inline(always)]
fn pack(lo: i16, hi: i16) -> u32 {
    u32::from(lo as u16) | (u32::from(hi as u16) << 16)
}

/// `acc + lo(w)·lo(x) + hi(w)·hi(x)`, wrapping: what the Cortex-M4's `SMLAD` computes (LLVM emits a
/// bottom × bottom and a top × top multiply-accumulate for it).
#[inline(always)]
fn dual_mac(acc: i32, w: u32, x: u32) -> i32 {
    let lo = |v: u32| i32::from(v as u16 as i16);
    let hi = |v: u32| (v as i32) >> 16;
    acc.wrapping_add(lo(w) * lo(x)).wrapping_add(hi(w) * hi(x))
}

/// One quantised dense layer `IN → OUT` (`IN ≤ MAX_QUANT_INPUTS`).
#[derive(Clone, Debug)]
pub struct QuantLayer<const IN: usize, const OUT: usize> {
    /// `w_q`, row-major, pairs of adjacent inputs packed in words (`OUT` rows of `⌈IN/2⌉` words).
    weights: [[u32; MAX_PAIRS]; OUT],
    /// `b_q` in accumulator units.
    bias: [i32; OUT],
    /// Requantisation multiplier per row (`M_r · 2^MULT_BITS`, hidden layers), or 0.
    mult: [i32; OUT],
    /// Dequantisation factor per row (`s_r s_x`, the output layer).
    scale: [f32; OUT],
    /// The largest magnitude of this layer's integer inputs.
    max_input: i32,
}

impl<const IN: usize, const OUT: usize> QuantLayer<IN, OUT> {
    const fn zero() -> Self {
        const {
            assert!(
                IN <= MAX_QUANT_INPUTS,
                "a quantised layer has at most 64 inputs"
            )
        };
        Self {
            weights: [[0; MAX_PAIRS]; OUT],
            bias: [0; OUT],
            mult: [0; OUT],
            scale: [0.0; OUT],
            max_input: 0,
        }
    }

    /// `acc = b_q + W_q x_q` (`x` packed in pairs like the weights; exact: no overflow by construction, and
    /// wrapping integer sums do not depend on their order).
    #[inline]
    fn accumulate(&self, x: &[u32; MAX_PAIRS], acc: &mut [i32; OUT]) {
        let pairs = IN.div_ceil(2);
        let xs = x.get(..pairs).unwrap_or(x);
        // Four rows at a time share each loaded pair of inputs.
        let (rows4, rest) = self.weights.as_chunks::<4>();
        let (acc4, acc_rest) = acc.as_chunks_mut::<4>();
        let (bias4, bias_rest) = self.bias.as_chunks::<4>();
        for ((a, w), b) in acc4.iter_mut().zip(rows4).zip(bias4) {
            let mut s = *b;
            for (k, &v) in xs.iter().enumerate() {
                for (sr, row) in s.iter_mut().zip(w) {
                    if let Some(&wk) = row.get(k) {
                        *sr = dual_mac(*sr, wk, v);
                    }
                }
            }
            *a = s;
        }
        for ((a, row), &b) in acc_rest.iter_mut().zip(rest).zip(bias_rest) {
            let mut s = b;
            for (&w, &v) in row.iter().zip(xs) {
                s = dual_mac(s, w, v);
            }
            *a = s;
        }
    }
}

/// ReLU, then `sat(round(acc · mult / 2^MULT_BITS))` into `[0, max]`.
#[inline]
fn requantise(acc: i32, mult: i32, max: i32) -> i16 {
    let v = (i64::from(acc.max(0)) * i64::from(mult) + (1i64 << (MULT_BITS - 1))) >> MULT_BITS;
    v.clamp(0, i64::from(max)) as i16
}

/// A quantised MLP `IN → H (×D) → OUT` (ReLU), made by [`QuantMlp::quantise`] from an `f32` network.
#[derive(Clone, Debug)]
pub struct QuantMlp<const IN: usize, const H: usize, const D: usize, const OUT: usize> {
    first: QuantLayer<IN, H>,
    hidden: [QuantLayer<H, H>; D],
    last: QuantLayer<H, OUT>,
    /// `1 / s_x` of the first layer.
    input_inv_scale: f32,
}

/// Per-row weight scales and integer weights of one `f32` layer, and its interval bound per row.
fn quantise_layer<const IN: usize, const OUT: usize>(
    get: impl Fn(usize, usize) -> f32,
    bias: impl Fn(usize) -> f32,
    layer: usize,
    input_range: f32,
    q: &mut QuantLayer<IN, OUT>,
    row_scale: &mut [f32; OUT],
) -> Result<f32, QuantError> {
    let mut out_bound = 0.0f32;
    let mut max_abs_sum = 0i64;
    for (r, (row, s_r)) in q.weights.iter_mut().zip(row_scale.iter_mut()).enumerate() {
        let mut m = 0.0f32;
        let mut l1 = 0.0f32;
        for j in 0..IN {
            let w = get(r, j);
            if !w.is_finite() {
                return Err(QuantError::NotFinite { layer });
            }
            m = m.max(w.abs());
            l1 += w.abs();
        }
        let b = bias(r);
        if !b.is_finite() {
            return Err(QuantError::NotFinite { layer });
        }
        out_bound = out_bound.max(b.abs() + l1 * input_range);
        *s_r = if m > 0.0 { m / Q_MAX as f32 } else { 1.0 };
        let mut sum = 0i64;
        let q = |j: usize| {
            if j < IN {
                libm::roundf(get(r, j) / *s_r).clamp(-(Q_MAX as f32), Q_MAX as f32) as i16
            } else {
                0
            }
        };
        for (k, word) in row.iter_mut().enumerate().take(IN.div_ceil(2)) {
            let (lo, hi) = (q(2 * k), q(2 * k + 1));
            *word = pack(lo, hi);
            sum += i64::from(lo).abs() + i64::from(hi).abs();
        }
        max_abs_sum = max_abs_sum.max(sum);
    }
    // Leave room for the biases (at most a quarter of the range, see below).
    let room = (i64::from(i32::MAX) * 3 / 4) / max_abs_sum.max(1);
    let max_input = room.min(i64::from(Q_MAX)) as i32;
    if max_input < (1 << (MIN_BITS - 1)) - 1 {
        return Err(QuantError::Overflow { layer, max_input });
    }
    q.max_input = max_input;
    let s_x = input_range / max_input as f32;
    for (r, ((bq, sc), &s_r)) in q
        .bias
        .iter_mut()
        .zip(q.scale.iter_mut())
        .zip(row_scale.iter())
        .enumerate()
    {
        *sc = s_r * s_x;
        let v = libm::roundf(bias(r) / *sc);
        // Strictly below 2²⁹: with the weight terms below ¾·2³¹ the sum stays below 2³¹.
        if v.is_nan() || v.abs() >= (1u32 << 29) as f32 {
            return Err(QuantError::Overflow { layer, max_input });
        }
        *bq = v as i32;
    }
    Ok(out_bound)
}

impl<const IN: usize, const H: usize, const D: usize, const OUT: usize> QuantMlp<IN, H, D, OUT> {
    /// An all-zero network (storage for [`QuantMlp::quantise`]).
    pub const fn zeroed() -> Self {
        Self {
            first: QuantLayer::zero(),
            hidden: [const { QuantLayer::zero() }; D],
            last: QuantLayer::zero(),
            input_inv_scale: 0.0,
        }
    }

    /// Quantises `net` (ReLU) into `self` for inputs (normalised units) within `±input_range`; the
    /// [`QuantError`] names the layer that cannot be held. `D − 1` of the `D` hidden slots are used.
    pub fn quantise(
        &mut self,
        net: &MlpParams<'_, IN, H, D, OUT>,
        activation: Activation,
        input_range: f32,
    ) -> Result<(), QuantError> {
        if activation != Activation::Relu {
            return Err(QuantError::Activation);
        }
        if !(input_range > 0.0 && input_range.is_finite()) {
            return Err(QuantError::Range);
        }
        let first = net.first;
        let mut s_h = [0.0f32; H];
        let mut range = quantise_layer(
            |r, j| {
                first
                    .weights
                    .get(weight_index(IN, H, r, j))
                    .unwrap_or(f32::NAN)
            },
            |r| first.bias.get(r).unwrap_or(f32::NAN),
            0,
            input_range,
            &mut self.first,
            &mut s_h,
        )?;
        self.input_inv_scale = self.first.max_input as f32 / input_range;
        let mut prev_scale = s_h;
        let mut prev_sx = input_range / self.first.max_input as f32;
        let mut prev_mult = &mut self.first.mult;
        let mut rest = net.hidden;
        let mut layer = 1;
        for q in self.hidden.iter_mut().take(D - 1) {
            let Some((l, tail)) = crate::model::mlp::DenseParams::<H, H>::take(rest) else {
                return Err(QuantError::NotFinite { layer });
            };
            let mut s = [0.0f32; H];
            let out = quantise_layer(
                |r, j| l.weights.get(weight_index(H, H, r, j)).unwrap_or(f32::NAN),
                |r| l.bias.get(r).unwrap_or(f32::NAN),
                layer,
                range,
                q,
                &mut s,
            )?;
            set_mults(prev_mult, &prev_scale, prev_sx, range / q.max_input as f32);
            prev_sx = range / q.max_input as f32;
            prev_scale = s;
            prev_mult = &mut q.mult;
            range = out;
            rest = tail;
            layer += 1;
        }
        let last = net.last;
        let mut s_o = [0.0f32; OUT];
        quantise_layer(
            |r, j| {
                last.weights
                    .get(weight_index(H, OUT, r, j))
                    .unwrap_or(f32::NAN)
            },
            |r| last.bias.get(r).unwrap_or(f32::NAN),
            layer,
            range,
            &mut self.last,
            &mut s_o,
        )?;
        set_mults(
            prev_mult,
            &prev_scale,
            prev_sx,
            range / self.last.max_input as f32,
        );
        Ok(())
    }

    /// The forward pass on `x` (normalised units, clamped to the declared range): `y` in the network's
    /// normalised output units, bit for bit the same on every build.
    pub fn forward(&self, x: &[f32; IN], y: &mut [f32; OUT]) {
        let max = self.first.max_input;
        let quantise = |v: f32| {
            let t = libm::roundf(v * self.input_inv_scale);
            // NaN goes to 0.
            if t >= max as f32 {
                max as i16
            } else if t <= -(max as f32) {
                -max as i16
            } else if !t.is_nan() {
                t as i16
            } else {
                0
            }
        };
        let mut xq = [0u32; MAX_PAIRS];
        for (k, word) in xq.iter_mut().enumerate().take(IN.div_ceil(2)) {
            let at = |j: usize| x.get(j).map_or(0, |&v| quantise(v));
            *word = pack(at(2 * k), at(2 * k + 1));
        }
        let mut acc = [0i32; H];
        self.first.accumulate(&xq, &mut acc);
        let mut h = [0u32; MAX_PAIRS];
        let next_max = self
            .hidden
            .first()
            .filter(|_| D > 1)
            .map_or(self.last.max_input, |l| l.max_input);
        requantise_into(&acc, &self.first.mult, next_max, &mut h);
        for (k, l) in self.hidden.iter().enumerate().take(D - 1) {
            l.accumulate(&h, &mut acc);
            let next_max = if k + 2 < D {
                self.hidden
                    .get(k + 1)
                    .map_or(self.last.max_input, |n| n.max_input)
            } else {
                self.last.max_input
            };
            requantise_into(&acc, &l.mult, next_max, &mut h);
        }
        let mut out = [0i32; OUT];
        self.last.accumulate(&h, &mut out);
        for ((d, &a), &s) in y.iter_mut().zip(&out).zip(&self.last.scale) {
            *d = a as f32 * s;
        }
    }
}

/// A hidden layer's accumulators through ReLU and requantisation, packed in pairs into `h`.
fn requantise_into<const N: usize>(
    acc: &[i32; N],
    mult: &[i32; N],
    max: i32,
    h: &mut [u32; MAX_PAIRS],
) {
    let mut vals = acc.iter().zip(mult).map(|(&a, &m)| requantise(a, m, max));
    for word in h.iter_mut().take(N.div_ceil(2)) {
        let lo = vals.next().unwrap_or(0);
        let hi = vals.next().unwrap_or(0);
        *word = pack(lo, hi);
    }
}

/// The requantisation multipliers of a hidden layer whose rows have weight scales `s_r`, inputs of scale
/// `s_x`, outputs of scale `s_next`: `M_r = s_r s_x / s_next` in units of `2^-MULT_BITS`.
fn set_mults<const N: usize>(mult: &mut [i32; N], s_r: &[f32; N], s_x: f32, s_next: f32) {
    for (m, &s) in mult.iter_mut().zip(s_r) {
        let v = (f64::from(s) * f64::from(s_x) / f64::from(s_next)) * f64::from(1u32 << MULT_BITS);
        *m = libm::round(v).clamp(0.0, f64::from(i32::MAX)) as i32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::mlp::{MlpScratch, mlp_params};
    use crate::model::weights::F32Slice;

    #[test]
    fn the_integer_network_follows_the_float_one() {
        let b = crate::model::testing::xorshift_bytes(mlp_params(8, 32, 2, 6), 3, 0.8, 0);
        let net = MlpParams::<8, 32, 2, 6>::new(F32Slice::new(&b)).unwrap();
        let mut q = QuantMlp::<8, 32, 2, 6>::zeroed();
        q.quantise(&net, Activation::Relu, 4.0).unwrap();
        let mut worst = 0.0f32;
        let mut spread = 0.0f32;
        for k in 0..200 {
            let x: [f32; 8] = core::array::from_fn(|j| ((k * 7 + j * 13) % 41) as f32 / 5.0 - 4.0);
            let mut want = [0.0f32; 6];
            net.forward(Activation::Relu, &x, &mut MlpScratch::new(), &mut want);
            let mut got = [0.0f32; 6];
            q.forward(&x, &mut got);
            for (a, b) in want.iter().zip(&got) {
                worst = worst.max((a - b).abs());
                spread = spread.max(a.abs());
            }
        }
        // Interval bounds are loose, so the hidden layers keep fewer bits than 16: still within 2 % of the
        // outputs' range.
        assert!(worst < 0.02 * spread, "worst {worst} of {spread}");
        assert!(worst > 0.0);
    }

    #[test]
    fn refusals_name_their_reason_and_layer() {
        let b = crate::model::testing::xorshift_bytes(mlp_params(8, 32, 2, 6), 3, 0.8, 0);
        let net = MlpParams::<8, 32, 2, 6>::new(F32Slice::new(&b)).unwrap();
        let mut q = QuantMlp::<8, 32, 2, 6>::zeroed();
        assert_eq!(
            q.quantise(&net, Activation::Tanh, 4.0),
            Err(QuantError::Activation)
        );
        assert_eq!(
            q.quantise(&net, Activation::Relu, 0.0),
            Err(QuantError::Range)
        );
        // A huge bias makes the first layer's bias alone overflow its accumulator.
        let mut big = b.clone();
        let at = 4 * (8 * 32);
        big[at..at + 4].copy_from_slice(&1e30f32.to_le_bytes());
        let net = MlpParams::<8, 32, 2, 6>::new(F32Slice::new(&big)).unwrap();
        assert!(matches!(
            q.quantise(&net, Activation::Relu, 4.0),
            Err(QuantError::Overflow { layer: 0, .. })
        ));
    }
}

//! A 16-bit fixed-point copy of an MLP: integer weights and activations, 32-bit accumulators, exact and
//! therefore bit-identical on every build — the integer path where the Cortex-M4's DSP multiply-adds
//! (`SMLAD`: two 16 × 16 products added to a 32-bit accumulator in one cycle) pay.
//!
//! # The arithmetic
//!
//! Per layer `IN → OUT` with inputs `x = s_x · x_q`, `|x_q| ≤ X` (the layer's `max_input`):
//! - weights row by row, `w[r][j] = s_r · w_q[r][j]` with `s_r = max_j |w[r][j]| / 32767`;
//! - the bias in the accumulator's units, `b_q[r] = round(b[r] / (s_r s_x))`;
//! - `acc[r] = b_q[r] + Σ_j w_q[r][j] · x_q[j]` in `i32`;
//! - hidden layers: ReLU, then `x'_q = sat(round(acc · M_r / 2^30))` with the multiplier
//!   `M_r = round(2^30 · s_r s_x / s_x')`, saturated to `[0, X']` of the next layer; the output layer:
//!   `y[r] = acc[r] as f32 · (s_r s_x)`.
//!
//! No accumulator can overflow: `X` is the largest value `≤ 32767` with `X · Σ_j |w_q[r][j]| ≤ ¾·2³¹` for
//! every row (it depends on the weights only), and `|b_q[r]| < 2²⁹`, so every partial sum stays below 2³¹
//! in magnitude. Integer sums do not depend on their order, so every kernel ([`DualMac`]) gives the same
//! bits. A layer whose `X` would keep fewer than [`MIN_BITS`] bits, or whose bias does not fit, is refused
//! ([`QuantError::Overflow`], naming the layer).
//!
//! The scales `s_x` come from the declared **ranges**: `s_x = range / X` per layer input, `ranges[0]` for
//! the network's (normalised) input, `ranges[l]` for the activations after hidden layer `l`. Inputs beyond
//! a range saturate. [`interval_ranges`] gives ranges nothing can exceed (loose: the hidden layers then
//! keep few bits); [`observe_ranges`] the largest magnitudes seen on data, which export pads by a margin
//! (calibration).
//!
//! # The encoding (read in place, from an image or any byte buffer)
//!
//! ```text
//! network = input_inv_scale: f32 (1 / s_x of the first layer) | first layer | D − 1 hidden layers | last layer
//! layer   = max_input: i32 (X)
//!         | weights: ⌈OUT/4⌉ panels × ⌈IN/2⌉ pairs × 4 rows of u32 (a row's inputs 2j, 2j+1 as the low and
//!           the high half; the rows of a panel side by side, so one pair of inputs serves four rows; rows
//!           past OUT and the high half past an odd IN are zero)
//!         | bias: R × i32 | mult: R × i32 (M_r, hidden layers; 0 in the last) | scale: R × f32 (s_r s_x),
//!           with R = 4⌈OUT/4⌉ rows (those past OUT zero)
//! ```
//!
//! Everything little-endian, every field 4 bytes. [`QuantNet::new`] checks what the arithmetic relies on
//! (the overflow bound of every row against its `X`, the bias bound, `X` and multipliers in range, finite
//! positive scales), so that a crafted buffer cannot make an accumulator wrap.
//!
//! Only ReLU networks: `tanh` has no exact integer form here.

use crate::model::arch::{Activation, Target};
use crate::model::ensemble::{Prediction, summarise};
use crate::model::mlp::{DenseParams, MlpParams, dense, weight_index};
use crate::model::norm::Normalizer;
use crate::model::weights::F32Slice;

/// The largest 16-bit magnitude used (symmetric range).
const Q_MAX: i32 = 32_767;
/// Fewest bits of activation resolution a layer may be left with before quantisation is refused.
pub const MIN_BITS: u32 = 8;
/// Fractional bits of the requantisation multipliers.
const MULT_BITS: u32 = 30;
/// The bound of the weight terms of an accumulator: `X · Σ|w_q| ≤` this.
const WEIGHT_ROOM: i64 = i32::MAX as i64 * 3 / 4;
/// Biases are strictly below this in magnitude.
const BIAS_ROOM: i64 = 1 << 29;
/// Rows per weight panel: one loaded pair of inputs serves this many rows' accumulators.
pub const QUANT_ROWS: usize = 4;
/// Most inputs of a quantised layer.
pub const MAX_QUANT_INPUTS: usize = 64;
/// Pairs of 16-bit values per row at most.
const MAX_PAIRS: usize = MAX_QUANT_INPUTS / 2;
/// Panels of a layer at most (a layer has at most [`MAX_QUANT_INPUTS`] outputs too).
const MAX_PANELS: usize = MAX_QUANT_INPUTS / QUANT_ROWS;

/// Why a network cannot be quantised, or why bytes are not a quantised network.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum QuantError {
    /// A `tanh` network (only ReLU has an exact integer form here).
    Activation,
    /// A declared range is not a positive finite number, or there are not `D + 1` of them.
    Range,
    /// A layer has more than [`MAX_QUANT_INPUTS`] inputs or outputs.
    TooWide,
    /// A weight or bias is not finite.
    NotFinite {
        /// Layer, 0 = the first.
        layer: usize,
    },
    /// The layer's accumulators would overflow unless its inputs kept fewer than [`MIN_BITS`] bits, or a
    /// bias does not fit in its accumulator at the declared input range.
    Overflow {
        /// Layer, 0 = the first.
        layer: usize,
        /// The largest input magnitude the accumulators allow.
        max_input: i32,
    },
    /// The bytes are not a quantised network of the expected shape (length), or a field of this layer is
    /// out of range.
    Malformed {
        /// Layer, 0 = the first (for a wrong length: the number of layers).
        layer: usize,
    },
}

impl core::fmt::Display for QuantError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            QuantError::Activation => f.write_str("only ReLU networks have an integer form"),
            QuantError::Range => f.write_str(
                "the declared ranges must be positive and finite, one for the input and one per hidden layer",
            ),
            QuantError::TooWide => write!(
                f,
                "a quantised layer has at most {MAX_QUANT_INPUTS} inputs"
            ),
            QuantError::NotFinite { layer } => {
                write!(f, "layer {layer} has a non-finite parameter")
            }
            QuantError::Overflow { layer, max_input } => write!(
                f,
                "layer {layer}'s 32-bit accumulators overflow for its declared input range (inputs may keep at most ±{max_input}, {MIN_BITS} bits needed, biases below 2^29)"
            ),
            QuantError::Malformed { layer } => {
                write!(f, "quantised layer {layer} is malformed or out of range")
            }
        }
    }
}

impl core::error::Error for QuantError {}

/// The two-products-per-instruction multiply-add the integer forward is built on:
/// `acc + lo(w)·lo(x) + hi(w)·hi(x)` with the halves as signed 16-bit values, wrapping (what the Cortex-M4's
/// `SMLAD` computes). The accumulators never overflow (see the module docs), so every implementation gives
/// the same bits; a firmware supplies one that emits the instruction.
pub trait DualMac {
    /// `acc + lo(w)·lo(x) + hi(w)·hi(x)`, wrapping.
    fn dual_mac(acc: i32, w: u32, x: u32) -> i32;
}

/// [`DualMac`] in portable Rust (every build; LLVM emits two 16 × 16 multiply-accumulates for it on the M4).
#[derive(Clone, Copy, Debug, Default)]
pub struct Portable;

impl DualMac for Portable {
    #[inline(always)]
    fn dual_mac(acc: i32, w: u32, x: u32) -> i32 {
        let lo = |v: u32| i32::from(v as u16 as i16);
        let hi = |v: u32| (v as i32) >> 16;
        acc.wrapping_add(lo(w) * lo(x)).wrapping_add(hi(w) * hi(x))
    }
}

/// Two 16-bit values in one word: `lo` in the low half.
#[inline(always)]
fn pack(lo: i16, hi: i16) -> u32 {
    u32::from(lo as u16) | (u32::from(hi as u16) << 16)
}

/// Bytes of one quantised layer `fan_in → fan_out` (see the module docs).
pub const fn layer_len(fan_in: usize, fan_out: usize) -> usize {
    let rows = fan_out.div_ceil(QUANT_ROWS) * QUANT_ROWS;
    4 + 4 * rows * fan_in.div_ceil(2) + 12 * rows
}

/// Bytes of one quantised network `input → width (×depth) → output`.
pub const fn net_len(input: usize, width: usize, depth: usize, output: usize) -> usize {
    4 + layer_len(input, width)
        + depth.saturating_sub(1) * layer_len(width, width)
        + layer_len(width, output)
}

#[inline(always)]
fn word(b: &[u8], at: usize) -> [u8; 4] {
    b.get(at..at + 4)
        .and_then(|s| s.first_chunk::<4>())
        .copied()
        .unwrap_or([0; 4])
}

#[inline(always)]
fn read_i32(b: &[u8], at: usize) -> i32 {
    i32::from_le_bytes(word(b, at))
}

#[inline(always)]
fn read_f32(b: &[u8], at: usize) -> f32 {
    f32::from_le_bytes(word(b, at))
}

fn put(b: &mut [u8], at: usize, v: [u8; 4]) {
    if let Some(d) = b.get_mut(at..at + 4) {
        d.copy_from_slice(&v);
    }
}

/// One layer's fields within its bytes (the layer was checked by [`check_layer`]).
#[derive(Clone, Copy, Debug)]
struct LayerView<'a> {
    max_input: i32,
    /// `panels × pairs × 4` words.
    weights: &'a [u8],
    /// `fan_out` words each.
    bias: &'a [u8],
    mult: &'a [u8],
    scale: &'a [u8],
}

impl<'a> LayerView<'a> {
    fn split(b: &'a [u8], fan_in: usize, fan_out: usize) -> Option<(Self, &'a [u8])> {
        let (layer, rest) = b.split_at_checked(layer_len(fan_in, fan_out))?;
        let rows = fan_out.div_ceil(QUANT_ROWS) * QUANT_ROWS;
        let (head, body) = layer.split_at_checked(4)?;
        let (weights, tail) = body.split_at_checked(4 * rows * fan_in.div_ceil(2))?;
        let (bias, tail) = tail.split_at_checked(4 * rows)?;
        let (mult, scale) = tail.split_at_checked(4 * rows)?;
        Some((
            Self {
                max_input: read_i32(head, 0),
                weights,
                bias,
                mult,
                scale,
            },
            rest,
        ))
    }

    fn bias(&self, r: usize) -> i32 {
        read_i32(self.bias, 4 * r)
    }

    fn mult(&self, r: usize) -> i32 {
        read_i32(self.mult, 4 * r)
    }

    fn scale(&self, r: usize) -> f32 {
        read_f32(self.scale, 4 * r)
    }

    /// `acc[r] = b_q[r] + Σ w_q[r][·] x_q[·]` for the layer's rows, padded to whole panels, `x` packed in
    /// pairs (`pairs` words).
    #[inline]
    fn accumulate<K: DualMac>(&self, x: &[u32], acc: &mut [[i32; QUANT_ROWS]]) {
        let pairs = x.len();
        let (x2, x1) = x.as_chunks::<2>();
        let panels = self.weights.chunks_exact(16 * pairs.max(1));
        for ((panel, out), bias) in panels
            .zip(acc.iter_mut())
            .zip(self.bias.as_chunks::<16>().0)
        {
            let mut s: [i32; QUANT_ROWS] =
                core::array::from_fn(|i| i32::from_le_bytes(word(bias, 4 * i)));
            // Two pairs of inputs per pass: eight weights, eight products for four rows.
            let (w2, w1) = panel.as_chunks::<32>();
            for (w, xs) in w2.iter().zip(x2) {
                let at = |i: usize| u32::from_le_bytes(word(w, 4 * i));
                s[0] = K::dual_mac(s[0], at(0), xs[0]);
                s[1] = K::dual_mac(s[1], at(1), xs[0]);
                s[2] = K::dual_mac(s[2], at(2), xs[0]);
                s[3] = K::dual_mac(s[3], at(3), xs[0]);
                s[0] = K::dual_mac(s[0], at(4), xs[1]);
                s[1] = K::dual_mac(s[1], at(5), xs[1]);
                s[2] = K::dual_mac(s[2], at(6), xs[1]);
                s[3] = K::dual_mac(s[3], at(7), xs[1]);
            }
            // An odd number of pairs leaves one.
            if let (Some(&xk), Some(w)) = (x1.first(), w1.first_chunk::<16>()) {
                let at = |i: usize| u32::from_le_bytes(word(w, 4 * i));
                s[0] = K::dual_mac(s[0], at(0), xk);
                s[1] = K::dual_mac(s[1], at(1), xk);
                s[2] = K::dual_mac(s[2], at(2), xk);
                s[3] = K::dual_mac(s[3], at(3), xk);
            }
            *out = s;
        }
    }
}

/// Checks one layer's fields (module docs) for inputs saturated to its `X`; `next_max` is the next layer's
/// `X` for a hidden layer (`None`: the output layer). Returns the layer's `X`.
fn check_layer(
    b: &[u8],
    fan_in: usize,
    fan_out: usize,
    layer: usize,
    hidden: bool,
) -> Result<i32, QuantError> {
    let bad = QuantError::Malformed { layer };
    let (v, _) = LayerView::split(b, fan_in, fan_out).ok_or(bad)?;
    let x = v.max_input;
    if !(1..=Q_MAX).contains(&x) {
        return Err(bad);
    }
    let pairs = fan_in.div_ceil(2);
    for r in 0..fan_out {
        let (panel, i) = (r / QUANT_ROWS, r % QUANT_ROWS);
        let mut l1 = 0i64;
        for k in 0..pairs {
            let w = u32::from_le_bytes(word(v.weights, 4 * ((panel * pairs + k) * QUANT_ROWS + i)));
            let (lo, hi) = (i64::from(w as u16 as i16), i64::from((w as i32) >> 16));
            l1 += lo.abs() + hi.abs();
        }
        if i64::from(x) * l1 > WEIGHT_ROOM || i64::from(v.bias(r)).abs() >= BIAS_ROOM {
            return Err(QuantError::Overflow {
                layer,
                max_input: x,
            });
        }
        let m = v.mult(r);
        let s = v.scale(r);
        if m < 0 || (!hidden && m != 0) || !(s.is_finite() && s > 0.0) {
            return Err(bad);
        }
    }
    // The rows that pad the last panel are zero, weights and all, as the encoder writes them: the kernels
    // compute them too, so they must not be able to wrap either.
    let rows = fan_out.div_ceil(QUANT_ROWS) * QUANT_ROWS;
    for r in fan_out..rows {
        let (panel, i) = (r / QUANT_ROWS, r % QUANT_ROWS);
        let weights_zero = (0..pairs)
            .all(|k| word(v.weights, 4 * ((panel * pairs + k) * QUANT_ROWS + i)) == [0; 4]);
        let tail_zero = [v.bias, v.mult, v.scale]
            .iter()
            .all(|a| word(a, 4 * r) == [0; 4]);
        if !(weights_zero && tail_zero) {
            return Err(bad);
        }
    }
    Ok(x)
}

/// Checks that `b` is a quantised network `input → width (×depth) → output` (length and every field the
/// arithmetic relies on, module docs): the image decoder's check of a quantised section, with the
/// dimensions of its header.
pub fn check_net(
    b: &[u8],
    input: usize,
    width: usize,
    depth: usize,
    output: usize,
) -> Result<(), QuantError> {
    if input > MAX_QUANT_INPUTS || width > MAX_QUANT_INPUTS || output > MAX_QUANT_INPUTS {
        return Err(QuantError::TooWide);
    }
    if depth == 0 || b.len() != net_len(input, width, depth, output) {
        return Err(QuantError::Malformed { layer: depth + 1 });
    }
    let inv = read_f32(b, 0);
    if !(inv.is_finite() && inv > 0.0) {
        return Err(QuantError::Malformed { layer: 0 });
    }
    let mut rest = b.get(4..).unwrap_or(&[]);
    for layer in 0..=depth {
        let (fi, fo) = match layer {
            0 => (input, width),
            l if l == depth => (width, output),
            _ => (width, width),
        };
        check_layer(rest, fi, fo, layer, layer < depth)?;
        rest = rest.get(layer_len(fi, fo)..).unwrap_or(&[]);
    }
    Ok(())
}

/// A quantised MLP `IN → H (×D) → OUT` (ReLU) read in place from its encoding (module docs), made by
/// [`quantise`] from an `f32` network.
#[derive(Clone, Copy, Debug)]
pub struct QuantNet<'a, const IN: usize, const H: usize, const D: usize, const OUT: usize> {
    bytes: &'a [u8],
}

impl<'a, const IN: usize, const H: usize, const D: usize, const OUT: usize>
    QuantNet<'a, IN, H, D, OUT>
{
    /// Bytes of the encoding.
    pub const LEN: usize = net_len(IN, H, D, OUT);

    /// The network encoded in `bytes` (exactly [`QuantNet::LEN`] of them), checked ([`check_net`]).
    pub fn new(bytes: &'a [u8]) -> Result<Self, QuantError> {
        check_net(bytes, IN, H, D, OUT)?;
        Ok(Self { bytes })
    }

    /// The network at the front of `bytes` (checked) and the bytes after it.
    pub fn take(bytes: &'a [u8]) -> Result<(Self, &'a [u8]), QuantError> {
        let (net, rest) = bytes
            .split_at_checked(Self::LEN)
            .ok_or(QuantError::Malformed { layer: D + 1 })?;
        Ok((Self::new(net)?, rest))
    }

    /// The forward pass on `x` (normalised units, saturated to the declared input range): `y` in the
    /// network's normalised output units, the same bits on every build and for every kernel `K`.
    pub fn forward<K: DualMac>(&self, x: &[f32; IN], y: &mut [f32; OUT]) {
        let inv = read_f32(self.bytes, 0);
        let mut rest = self.bytes.get(4..).unwrap_or(&[]);
        let mut next = |fi: usize, fo: usize| {
            let (v, tail) = LayerView::split(rest, fi, fo)?;
            rest = tail;
            Some(v)
        };
        let Some(first) = next(IN, H) else { return };
        let max = first.max_input;
        let quantise = |v: f32| {
            // Rounding half away from zero by `t ± 0.5` and truncation (the same IEEE operations on every
            // build; it differs from `roundf` only where the sum itself rounds up, just below one half,
            // e.g. 0.49999997 → 1); `as` saturates and sends NaN to 0, then the clamp to ±X.
            let t = v * inv;
            ((t + 0.5f32.copysign(t)) as i32).clamp(-max, max) as i16
        };
        let mut xq = [0u32; MAX_PAIRS];
        for (k, w) in xq.iter_mut().enumerate().take(IN.div_ceil(2)) {
            let at = |j: usize| x.get(j).map_or(0, |&v| quantise(v));
            *w = pack(at(2 * k), at(2 * k + 1));
        }
        let mut acc = [[0i32; QUANT_ROWS]; MAX_PANELS];
        let mut layer = first;
        let mut input = xq;
        let mut pairs = IN.div_ceil(2);
        let panels = |n: usize| n.div_ceil(QUANT_ROWS);
        for l in 1..=D {
            let fo = if l == D { OUT } else { H };
            let Some(n) = next(H, fo) else { return };
            let (Some(x), Some(a)) = (input.get(..pairs), acc.get_mut(..panels(H))) else {
                return;
            };
            layer.accumulate::<K>(x, a);
            requantise_into(acc.as_flattened(), H, &layer, n.max_input, &mut input);
            pairs = H.div_ceil(2);
            layer = n;
        }
        let (Some(x), Some(a)) = (input.get(..pairs), acc.get_mut(..panels(OUT))) else {
            return;
        };
        layer.accumulate::<K>(x, a);
        let scales = layer.scale.as_chunks::<4>().0;
        for ((d, &a), s) in y.iter_mut().zip(acc.as_flattened()).zip(scales) {
            *d = a as f32 * f32::from_le_bytes(*s);
        }
    }
}

/// A hidden layer's accumulators through ReLU and requantisation (`sat(round(acc · M_r / 2^30))` into
/// `[0, max]`), packed in pairs into `h`.
fn requantise_into(
    acc: &[i32],
    n: usize,
    layer: &LayerView<'_>,
    max: i32,
    h: &mut [u32; MAX_PAIRS],
) {
    let acc = acc.get(..n).unwrap_or(acc);
    // Both factors are non-negative (ReLU; multipliers checked), so the product is an unsigned one.
    let one = |a: i32, m: &[u8; 4]| -> i16 {
        let v = (u64::from(a.max(0) as u32) * u64::from(i32::from_le_bytes(*m) as u32)
            + (1u64 << (MULT_BITS - 1)))
            >> MULT_BITS;
        v.min(max as u64) as i16
    };
    // One multiplier per row (the array is padded to whole panels: pair rows with it, not its length).
    let mults = layer.mult.as_chunks::<4>().0;
    let (a2, a1) = acc.as_chunks::<2>();
    let (m2, m1) = mults.split_at(a2.len().min(mults.len() / 2) * 2);
    for ((w, a), m) in h.iter_mut().zip(a2).zip(m2.as_chunks::<2>().0) {
        *w = pack(one(a[0], &m[0]), one(a[1], &m[1]));
    }
    // An odd width: the last row alone, the high half zero.
    if let (Some(&a), Some(m), Some(w)) = (a1.first(), m1.first(), h.get_mut(a2.len())) {
        *w = pack(one(a, m), 0);
    }
}

/// One `f32` layer as the quantiser reads it: `W[r][j]` and `b[r]`.
struct FloatLayer<'p, const IN: usize, const OUT: usize>(DenseParams<'p, IN, OUT>);

impl<const IN: usize, const OUT: usize> FloatLayer<'_, IN, OUT> {
    fn w(&self, r: usize, j: usize) -> f32 {
        self.0
            .weights
            .get(weight_index(IN, OUT, r, j))
            .unwrap_or(f32::NAN)
    }

    fn b(&self, r: usize) -> f32 {
        self.0.bias.get(r).unwrap_or(f32::NAN)
    }

    /// Row scales `s_r`, and `X` from the rounded weights (module docs).
    fn row_scale(&self, r: usize) -> f32 {
        let m = (0..IN).fold(0.0f32, |m, j| m.max(self.w(r, j).abs()));
        if m > 0.0 { m / Q_MAX as f32 } else { 1.0 }
    }

    fn wq(&self, r: usize, j: usize) -> i16 {
        if j < IN {
            libm::roundf(self.w(r, j) / self.row_scale(r)).clamp(-(Q_MAX as f32), Q_MAX as f32)
                as i16
        } else {
            0
        }
    }

    fn max_input(&self, layer: usize) -> Result<i32, QuantError> {
        let mut worst = 1i64;
        for r in 0..OUT {
            if !(0..IN).all(|j| self.w(r, j).is_finite()) || !self.b(r).is_finite() {
                return Err(QuantError::NotFinite { layer });
            }
            let l1: i64 = (0..IN).map(|j| i64::from(self.wq(r, j)).abs()).sum();
            worst = worst.max(l1);
        }
        let x = (WEIGHT_ROOM / worst).min(i64::from(Q_MAX)) as i32;
        if x < (1 << (MIN_BITS - 1)) - 1 {
            return Err(QuantError::Overflow {
                layer,
                max_input: x,
            });
        }
        Ok(x)
    }

    /// Writes the layer at input scale `s_x`; `next_sx` is the scale of the next layer's inputs (hidden
    /// layers) or `None` (the output layer).
    fn write(
        &self,
        out: &mut [u8],
        layer: usize,
        max_input: i32,
        s_x: f32,
        next_sx: Option<f32>,
    ) -> Result<(), QuantError> {
        put(out, 0, max_input.to_le_bytes());
        let pairs = IN.div_ceil(2);
        let panels = OUT.div_ceil(QUANT_ROWS);
        for p in 0..panels {
            for k in 0..pairs {
                for i in 0..QUANT_ROWS {
                    let r = p * QUANT_ROWS + i;
                    let w = if r < OUT {
                        pack(self.wq(r, 2 * k), self.wq(r, 2 * k + 1))
                    } else {
                        0
                    };
                    put(
                        out,
                        4 + 4 * ((p * pairs + k) * QUANT_ROWS + i),
                        w.to_le_bytes(),
                    );
                }
            }
        }
        let tail = 4 + 16 * panels * pairs;
        for r in 0..OUT {
            let scale = self.row_scale(r) * s_x;
            let bq = libm::roundf(self.b(r) / scale);
            if !(bq.is_finite() && scale > 0.0 && scale.is_finite())
                || f64::from(bq).abs() >= BIAS_ROOM as f64
            {
                return Err(QuantError::Overflow { layer, max_input });
            }
            let mult = match next_sx {
                None => 0,
                Some(s_next) => {
                    let v = libm::round(
                        f64::from(scale) / f64::from(s_next) * f64::from(1u32 << MULT_BITS),
                    );
                    // A ratio of 2 or more does not fit the multiplier: the next range is too narrow.
                    if !(0.0..=f64::from(i32::MAX)).contains(&v) {
                        return Err(QuantError::Overflow { layer, max_input });
                    }
                    v as i32
                }
            };
            let rows = panels * QUANT_ROWS;
            put(out, tail + 4 * r, (bq as i32).to_le_bytes());
            put(out, tail + 4 * (rows + r), mult.to_le_bytes());
            put(out, tail + 4 * (2 * rows + r), scale.to_le_bytes());
        }
        Ok(())
    }
}

/// The layers of `net` in order, as the quantiser reads them: the first, the hidden ones, the last.
fn float_layers<'p, const IN: usize, const H: usize, const D: usize, const OUT: usize>(
    net: &MlpParams<'p, IN, H, D, OUT>,
) -> (
    FloatLayer<'p, IN, H>,
    impl Iterator<Item = FloatLayer<'p, H, H>>,
    FloatLayer<'p, H, OUT>,
) {
    let mut rest = net.hidden;
    let hidden = core::iter::from_fn(move || {
        let (l, tail) = DenseParams::<H, H>::take(rest)?;
        rest = tail;
        Some(FloatLayer(l))
    });
    (FloatLayer(net.first), hidden, FloatLayer(net.last))
}

/// Quantises `net` (ReLU) into `out` (exactly [`QuantNet::LEN`] bytes) for the declared `ranges` (module
/// docs: `D + 1` values, the input's in normalised units first); the [`QuantError`] names the layer that
/// cannot be held. On an error `out` is left partly written.
pub fn quantise<const IN: usize, const H: usize, const D: usize, const OUT: usize>(
    net: &MlpParams<'_, IN, H, D, OUT>,
    activation: Activation,
    ranges: &[f32],
    out: &mut [u8],
) -> Result<(), QuantError> {
    if activation != Activation::Relu {
        return Err(QuantError::Activation);
    }
    if IN > MAX_QUANT_INPUTS || H > MAX_QUANT_INPUTS || OUT > MAX_QUANT_INPUTS {
        return Err(QuantError::TooWide);
    }
    if D > crate::model::arch::MAX_DEPTH
        || ranges.len() != D + 1
        || !ranges.iter().all(|r| r.is_finite() && *r > 0.0)
    {
        return Err(QuantError::Range);
    }
    if out.len() != net_len(IN, H, D, OUT) {
        return Err(QuantError::Malformed { layer: D + 1 });
    }
    let (first, hidden, last) = float_layers(net);
    let hidden: heapless::Vec<FloatLayer<'_, H, H>, { crate::model::arch::MAX_DEPTH }> =
        hidden.collect();
    // X of every layer (from its weights alone), then the input scale of every layer.
    let mut xs: heapless::Vec<i32, { crate::model::arch::MAX_DEPTH + 1 }> = heapless::Vec::new();
    let mut push = |x: i32| xs.push(x).map_err(|_| QuantError::Range);
    push(first.max_input(0)?)?;
    for (l, layer) in hidden.iter().enumerate() {
        push(layer.max_input(l + 1)?)?;
    }
    push(last.max_input(D)?)?;
    let x_of = |l: usize| xs.get(l).copied().unwrap_or(1);
    let sx = |l: usize| ranges.get(l).copied().unwrap_or(1.0) / x_of(l) as f32;
    let first_range = ranges.first().copied().unwrap_or(1.0);
    put(out, 0, (x_of(0) as f32 / first_range).to_le_bytes());
    let bad = QuantError::Malformed { layer: D + 1 };
    let (_, rest) = out.split_at_mut_checked(4).ok_or(bad)?;
    let (dst, mut rest) = rest.split_at_mut_checked(layer_len(IN, H)).ok_or(bad)?;
    first.write(dst, 0, x_of(0), sx(0), Some(sx(1)))?;
    for (l, layer) in hidden.iter().enumerate() {
        let (dst, tail) = rest.split_at_mut_checked(layer_len(H, H)).ok_or(bad)?;
        layer.write(dst, l + 1, x_of(l + 1), sx(l + 1), Some(sx(l + 2)))?;
        rest = tail;
    }
    last.write(rest, D, x_of(D), sx(D), None)
}

/// Ranges nothing can exceed for inputs within `±input_range`: interval bounds layer by layer,
/// `|y[r]| ≤ |b[r]| + Σ_j |w[r][j]| · R` (ReLU keeps them). Writes `D + 1` values into `ranges`.
pub fn interval_ranges<const IN: usize, const H: usize, const D: usize, const OUT: usize>(
    net: &MlpParams<'_, IN, H, D, OUT>,
    input_range: f32,
    ranges: &mut [f32],
) -> Result<(), QuantError> {
    if ranges.len() != D + 1 || !(input_range.is_finite() && input_range > 0.0) {
        return Err(QuantError::Range);
    }
    let bound = |w: &dyn Fn(usize, usize) -> f32, b: &dyn Fn(usize) -> f32, n_in, n_out, r: f32| {
        (0..n_out).fold(0.0f32, |m, row| {
            m.max(b(row).abs() + (0..n_in).map(|j| w(row, j).abs()).sum::<f32>() * r)
        })
    };
    let (first, hidden, _) = float_layers(net);
    if let Some(r0) = ranges.first_mut() {
        *r0 = input_range;
    }
    let mut r = bound(&|a, b| first.w(a, b), &|a| first.b(a), IN, H, input_range);
    if let Some(d) = ranges.get_mut(1) {
        *d = r;
    }
    for (l, layer) in hidden.enumerate() {
        r = bound(&|a, b| layer.w(a, b), &|a| layer.b(a), H, H, r);
        if let Some(d) = ranges.get_mut(l + 2) {
            *d = r;
        }
    }
    Ok(())
}

/// Raises `ranges` (`D + 1` values) to the magnitudes `net` (ReLU) produces on the normalised input `z`:
/// `|z|`'s largest value, then the largest activation after each hidden layer (calibration: call it over
/// data, then pad by a margin before [`quantise`]).
pub fn observe_ranges<const IN: usize, const H: usize, const D: usize, const OUT: usize>(
    net: &MlpParams<'_, IN, H, D, OUT>,
    z: &[f32; IN],
    ranges: &mut [f32],
) {
    let raise = |slot: Option<&mut f32>, v: &[f32]| {
        if let Some(s) = slot {
            *s = v.iter().fold(*s, |m, x| m.max(x.abs()));
        }
    };
    raise(ranges.get_mut(0), z);
    let (mut a, mut b) = ([0.0f32; H], [0.0f32; H]);
    dense(net.first, z, &mut a);
    Activation::Relu.apply(&mut a);
    raise(ranges.get_mut(1), &a);
    let mut rest = net.hidden;
    let mut l = 2;
    while let Some((layer, tail)) = DenseParams::<H, H>::take(rest) {
        dense(layer, &a, &mut b);
        Activation::Relu.apply(&mut b);
        raise(ranges.get_mut(l), &b);
        core::mem::swap(&mut a, &mut b);
        rest = tail;
        l += 1;
    }
}

/// The integer copy of an ensemble ([`crate::model::ensemble::Ensemble`]): `P` quantised particles read in
/// place (`P` encodings of [`QuantNet::LEN`] bytes back to back), the same standardisation, target and
/// aleatoric stds, and the same summary (mean, epistemic std as the particles' population spread).
#[derive(Clone, Copy, Debug)]
pub struct QuantEnsemble<
    'a,
    const IN: usize,
    const OUT: usize,
    const H: usize,
    const D: usize,
    const P: usize,
> {
    nets: &'a [u8],
    aleatoric: Option<F32Slice<'a>>,
    target: Target,
    norm: Normalizer<IN, OUT>,
}

impl<'a, const IN: usize, const OUT: usize, const H: usize, const D: usize, const P: usize>
    QuantEnsemble<'a, IN, OUT, H, D, P>
{
    /// The ensemble over `nets` (exactly `P` checked encodings, [`QuantNet::new`]) and, if given, the
    /// particles' aleatoric std (`P × OUT` values, normalised units); a delta-state model needs more
    /// inputs than outputs. [`QuantError::Malformed`] (layer `D + 1`) for a wrong length or target.
    pub fn new(
        nets: &'a [u8],
        aleatoric_std: Option<F32Slice<'a>>,
        target: Target,
        norm: Normalizer<IN, OUT>,
    ) -> Result<Self, QuantError> {
        let ensemble = Self::from_checked(nets, aleatoric_std, target, norm)?;
        for net in nets.chunks(QuantNet::<IN, H, D, OUT>::LEN) {
            QuantNet::<IN, H, D, OUT>::new(net)?;
        }
        Ok(ensemble)
    }

    /// [`QuantEnsemble::new`] for encodings a decoded image has checked already (its quantised section):
    /// only the lengths and the target are checked again, so that a control step does not re-check every
    /// particle.
    pub(crate) fn from_checked(
        nets: &'a [u8],
        aleatoric_std: Option<F32Slice<'a>>,
        target: Target,
        norm: Normalizer<IN, OUT>,
    ) -> Result<Self, QuantError> {
        if nets.len() != P * QuantNet::<IN, H, D, OUT>::LEN
            || (target == Target::Delta && IN <= OUT)
            || aleatoric_std.is_some_and(|a| a.len() != P * OUT)
            || IN > MAX_QUANT_INPUTS
            || H > MAX_QUANT_INPUTS
            || OUT > MAX_QUANT_INPUTS
        {
            return Err(QuantError::Malformed { layer: D + 1 });
        }
        Ok(Self {
            nets,
            aleatoric: aleatoric_std,
            target,
            norm,
        })
    }

    /// Predicts mean, epistemic std and (if present) aleatoric std for `input` (data units) with the
    /// multiply-add kernel `K`; `particles` receives each particle's prediction (data units, the change for
    /// delta models).
    pub fn predict<K: DualMac>(
        &self,
        input: &[f32; IN],
        particles: &mut [[f32; OUT]; P],
        out: &mut Prediction<OUT>,
    ) {
        let mut z = [0.0f32; IN];
        self.norm.normalize_input(input, &mut z);
        for (y, net) in particles
            .iter_mut()
            .zip(self.nets.chunks_exact(QuantNet::<IN, H, D, OUT>::LEN))
        {
            // Checked by `new`.
            QuantNet::<IN, H, D, OUT> { bytes: net }.forward::<K>(&z, y);
            self.norm.denormalize_output(y);
        }
        summarise(
            self.target,
            self.aleatoric,
            &self.norm,
            input,
            particles,
            out,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::mlp::{MlpScratch, mlp_params};

    type Net<'a> = QuantNet<'a, 8, 32, 2, 6>;

    fn float_net(b: &[u8]) -> MlpParams<'_, 8, 32, 2, 6> {
        MlpParams::<8, 32, 2, 6>::new(F32Slice::new(b)).unwrap()
    }

    fn inputs() -> impl Iterator<Item = [f32; 8]> {
        (0..200).map(|k| core::array::from_fn(|j| ((k * 7 + j * 13) % 41) as f32 / 5.0 - 4.0))
    }

    /// The largest error against the `f32` forward, and the outputs' largest magnitude.
    fn error(net: &MlpParams<'_, 8, 32, 2, 6>, q: &Net<'_>) -> (f32, f32) {
        let mut worst = 0.0f32;
        let mut spread = 0.0f32;
        for x in inputs() {
            let mut want = [0.0f32; 6];
            net.forward(Activation::Relu, &x, &mut MlpScratch::new(), &mut want);
            let mut got = [0.0f32; 6];
            q.forward::<Portable>(&x, &mut got);
            for (a, b) in want.iter().zip(&got) {
                worst = worst.max((a - b).abs());
                spread = spread.max(a.abs());
            }
        }
        (worst, spread)
    }

    /// A naive integer reference: row by row, input by input, in `i64` over the `f32` network's rounding.
    fn naive(bytes: &[u8], x: &[f32; 8]) -> [f32; 6] {
        let mut rest = &bytes[4..];
        let inv = read_f32(bytes, 0);
        let mut layers = vec![];
        for (fi, fo) in [(8, 32), (32, 32), (32, 6)] {
            let (v, tail) = LayerView::split(rest, fi, fo).unwrap();
            layers.push((v, fi, fo));
            rest = tail;
        }
        let max0 = layers[0].0.max_input as f32;
        let mut h: Vec<i64> = x
            .iter()
            .map(|&v| libm::roundf(v * inv).clamp(-max0, max0) as i64)
            .collect();
        let n = layers.len();
        for (l, &(v, fi, fo)) in layers.iter().enumerate() {
            let pairs = fi.div_ceil(2);
            let wq = |r: usize, j: usize| {
                let w = u32::from_le_bytes(word(
                    v.weights,
                    4 * (((r / 4) * pairs + j / 2) * 4 + r % 4),
                ));
                if j.is_multiple_of(2) {
                    (w as u16 as i16) as i64
                } else {
                    ((w as i32) >> 16) as i64
                }
            };
            let acc: Vec<i64> = (0..fo)
                .map(|r| i64::from(v.bias(r)) + (0..fi).map(|j| wq(r, j) * h[j]).sum::<i64>())
                .collect();
            if l + 1 == n {
                return core::array::from_fn(|r| acc[r] as i32 as f32 * v.scale(r));
            }
            let max = i64::from(layers[l + 1].0.max_input);
            h = acc
                .iter()
                .enumerate()
                .map(|(r, &a)| ((a.max(0) * i64::from(v.mult(r)) + (1 << 29)) >> 30).clamp(0, max))
                .collect();
        }
        unreachable!()
    }

    #[test]
    fn the_panel_kernel_equals_a_naive_integer_loop_and_follows_the_float_network() {
        let b = crate::model::testing::xorshift_bytes(mlp_params(8, 32, 2, 6), 3, 0.8, 0);
        let net = float_net(&b);
        let mut ranges = [0.0f32; 3];
        interval_ranges(&net, 4.0, &mut ranges).unwrap();
        let mut bytes = vec![0u8; Net::LEN];
        quantise(&net, Activation::Relu, &ranges, &mut bytes).unwrap();
        let q = Net::new(&bytes).unwrap();
        for x in inputs() {
            let mut got = [0.0f32; 6];
            q.forward::<Portable>(&x, &mut got);
            assert_eq!(got.map(f32::to_bits), naive(&bytes, &x).map(f32::to_bits));
        }
        let (worst, spread) = error(&net, &q);
        // Interval bounds are loose, so the hidden layers keep fewer bits than 16: still within 2 % of the
        // outputs' range.
        assert!(worst < 0.02 * spread, "worst {worst} of {spread}");
        assert!(worst > 0.0);
    }

    /// The largest error of a quantised `IN → H (×D) → OUT` network against its `f32` forward, relative to
    /// the outputs' largest magnitude, on inputs within ±3.
    fn relative_error<const IN: usize, const H: usize, const D: usize, const OUT: usize>() -> f32 {
        let b = crate::model::testing::xorshift_bytes(mlp_params(IN, H, D, OUT), 5, 0.8, 0);
        let net = MlpParams::<IN, H, D, OUT>::new(F32Slice::new(&b)).unwrap();
        let mut ranges = vec![0.0f32; D + 1];
        interval_ranges(&net, 3.0, &mut ranges).unwrap();
        let mut bytes = vec![0u8; QuantNet::<IN, H, D, OUT>::LEN];
        quantise(&net, Activation::Relu, &ranges, &mut bytes).unwrap();
        let q = QuantNet::<IN, H, D, OUT>::new(&bytes).unwrap();
        let (mut worst, mut spread) = (0.0f32, 0.0f32);
        for k in 0..100 {
            let x: [f32; IN] = core::array::from_fn(|j| ((k * 7 + j * 13) % 31) as f32 / 5.0 - 3.0);
            let (mut want, mut got) = ([0.0f32; OUT], [0.0f32; OUT]);
            net.forward(Activation::Relu, &x, &mut MlpScratch::new(), &mut want);
            q.forward::<Portable>(&x, &mut got);
            for (a, b) in want.iter().zip(&got) {
                worst = worst.max((a - b).abs());
                spread = spread.max(a.abs());
            }
        }
        worst / spread
    }

    #[test]
    fn odd_and_uneven_shapes_follow_the_float_network() {
        // Odd widths (the last activation of a hidden layer alone in its pair), odd inputs, outputs that
        // leave a panel partly empty, and a third hidden layer.
        let errors = [
            relative_error::<8, 5, 2, 6>(),
            relative_error::<7, 7, 2, 3>(),
            relative_error::<3, 6, 3, 5>(),
            relative_error::<8, 32, 2, 6>(),
        ];
        for e in errors {
            assert!(e < 0.02, "{errors:?}");
        }
    }

    #[test]
    fn calibrated_ranges_are_tighter_and_more_accurate_than_interval_bounds() {
        let b = crate::model::testing::xorshift_bytes(mlp_params(8, 32, 2, 6), 3, 0.8, 0);
        let net = float_net(&b);
        let mut loose = [0.0f32; 3];
        interval_ranges(&net, 4.0, &mut loose).unwrap();
        let mut seen = [0.0f32; 3];
        for x in inputs() {
            observe_ranges(&net, &x, &mut seen);
        }
        assert_eq!(seen[0], 4.0);
        for (s, l) in seen.iter().zip(&loose).skip(1) {
            assert!(*s > 0.0 && s < l, "{seen:?} {loose:?}");
        }
        // The observed ranges hold every activation seen: nothing saturates on the same inputs.
        let (mut a, mut c) = (vec![0u8; Net::LEN], vec![0u8; Net::LEN]);
        quantise(&net, Activation::Relu, &loose, &mut a).unwrap();
        quantise(&net, Activation::Relu, &seen, &mut c).unwrap();
        let (worst_loose, _) = error(&net, &Net::new(&a).unwrap());
        let (worst_cal, _) = error(&net, &Net::new(&c).unwrap());
        assert!(
            worst_cal < 0.5 * worst_loose,
            "{worst_cal} vs {worst_loose}"
        );
    }

    #[test]
    fn a_different_kernel_gives_the_same_bits() {
        /// The products in the other order and through `i64`: exact sums cannot tell.
        struct Swapped;
        impl DualMac for Swapped {
            fn dual_mac(acc: i32, w: u32, x: u32) -> i32 {
                let p = i64::from((w as i32) >> 16) * i64::from((x as i32) >> 16)
                    + i64::from(w as u16 as i16) * i64::from(x as u16 as i16);
                (i64::from(acc) + p) as i32
            }
        }
        let b = crate::model::testing::xorshift_bytes(mlp_params(8, 32, 2, 6), 7, 0.8, 0);
        let net = float_net(&b);
        let mut bytes = vec![0u8; Net::LEN];
        quantise(&net, Activation::Relu, &[4.0, 6.0, 6.0], &mut bytes).unwrap();
        let q = Net::new(&bytes).unwrap();
        for x in inputs() {
            let (mut a, mut c) = ([0.0f32; 6], [0.0f32; 6]);
            q.forward::<Portable>(&x, &mut a);
            q.forward::<Swapped>(&x, &mut c);
            assert_eq!(a.map(f32::to_bits), c.map(f32::to_bits));
        }
    }

    #[test]
    fn refusals_name_their_reason_and_layer() {
        let b = crate::model::testing::xorshift_bytes(mlp_params(8, 32, 2, 6), 3, 0.8, 0);
        let net = float_net(&b);
        let mut out = vec![0u8; Net::LEN];
        let r = [4.0, 6.0, 6.0];
        assert_eq!(
            quantise(&net, Activation::Tanh, &r, &mut out),
            Err(QuantError::Activation)
        );
        assert_eq!(
            quantise(&net, Activation::Relu, &[4.0, 0.0, 6.0], &mut out),
            Err(QuantError::Range)
        );
        assert_eq!(
            quantise(&net, Activation::Relu, &[4.0, 6.0], &mut out),
            Err(QuantError::Range)
        );
        // A huge bias makes the first layer's bias alone overflow its accumulator.
        let mut big = b.clone();
        let at = 4 * (8 * 32);
        big[at..at + 4].copy_from_slice(&1e30f32.to_le_bytes());
        assert!(matches!(
            quantise(&float_net(&big), Activation::Relu, &r, &mut out),
            Err(QuantError::Overflow { layer: 0, .. })
        ));
        // A tiny declared range of a hidden layer's activations: the multipliers into it do not fit 32 bits.
        assert!(matches!(
            quantise(&net, Activation::Relu, &[4.0, 1e-9, 6.0], &mut out),
            Err(QuantError::Overflow { layer: 0, .. })
        ));
        assert!(matches!(
            quantise(&net, Activation::Relu, &[4.0, 6.0, 1e-9], &mut out),
            Err(QuantError::Overflow { layer: 1, .. })
        ));
        assert!(matches!(
            quantise(&net, Activation::Relu, &r, &mut out[1..]),
            Err(QuantError::Malformed { .. })
        ));
    }

    #[test]
    fn crafted_bytes_that_could_wrap_an_accumulator_are_refused() {
        let b = crate::model::testing::xorshift_bytes(mlp_params(8, 32, 2, 6), 3, 0.8, 0);
        let net = float_net(&b);
        let mut bytes = vec![0u8; Net::LEN];
        quantise(&net, Activation::Relu, &[4.0, 6.0, 6.0], &mut bytes).unwrap();
        assert!(Net::new(&bytes).is_ok());
        let first = 4;
        let second = first + layer_len(8, 32);
        let last = second + layer_len(32, 32);
        let cases: [(usize, [u8; 4], QuantError); 6] = [
            // The second layer's X raised to the 16-bit maximum: its rows' weight sums no longer fit.
            (
                second,
                32_767i32.to_le_bytes(),
                QuantError::Overflow {
                    layer: 1,
                    max_input: 32_767,
                },
            ),
            (
                first,
                0i32.to_le_bytes(),
                QuantError::Malformed { layer: 0 },
            ),
            (
                0,
                f32::NAN.to_le_bytes(),
                QuantError::Malformed { layer: 0 },
            ),
            // A multiplier in the output layer.
            (
                last + 4 + 16 * 2 * 16 + 4 * 8,
                1i32.to_le_bytes(),
                QuantError::Malformed { layer: 2 },
            ),
            // A weight in a row that pads the last layer's second panel (row 6 of 8).
            (
                last + 4 + 16 * 16 + 4 * 2,
                1i32.to_le_bytes(),
                QuantError::Malformed { layer: 2 },
            ),
            // A bias of 2^29 in the first layer.
            (
                first + 4 + 16 * 8 * 4,
                (1i32 << 29).to_le_bytes(),
                QuantError::Overflow {
                    layer: 0,
                    max_input: read_i32(&bytes, first),
                },
            ),
        ];
        for (at, v, want) in cases {
            let mut bad = bytes.clone();
            bad[at..at + 4].copy_from_slice(&v);
            let got = Net::new(&bad).unwrap_err();
            if let QuantError::Overflow { layer, .. } = want {
                assert!(
                    matches!(got, QuantError::Overflow { layer: l, .. } if l == layer),
                    "{got:?}"
                );
            } else {
                assert_eq!(got, want);
            }
        }
        assert!(Net::new(&bytes[..Net::LEN - 4]).is_err());
    }
}

//! Elementary functions written for the networks' inner loops: branch-free, so that a loop over a layer's
//! units vectorises on the host, and made of `f32` multiplies, adds and divides only (no fused operations, no
//! table), so that the x86 host build and the Cortex-M4F build give the same bits.
//!
//! [`tanh`] is the networks' `tanh` activation (and the SAC actor's squashing). `libm::tanhf` is a scalar
//! routine with branches on the argument's range, which keeps the compiler from vectorising the activation
//! loop: with it, a `tanh` network made planning ~4× slower than the same network with ReLU units.
//!
//! ```
//! use pacoh_core::math::tanh;
//! assert_eq!(tanh(0.0), 0.0);
//! assert!((tanh(0.5) - 0.462_117_16).abs() < 1e-7);
//! assert_eq!(tanh(-30.0), -1.0);
//! assert!(tanh(f32::NAN).is_nan());
//! ```

/// Below this magnitude [`tanh`] uses its rational (Padé) form, above it `1 − 2/(e^{2|x|} + 1)`.
const TANH_SPLIT: f32 = 0.625;

/// `2|x|` is capped here: `2/(e^{20} + 1) ≈ 4·10⁻⁹` is below half an ulp of 1, so `tanh` is `±1` beyond.
const TANH_EXP_CAP: f32 = 20.0;

/// `1.5·2²³`: a float in [2²³, 2²⁴) has unit spacing, so adding this rounds to an integer.
const ROUND_MAGIC: f32 = 12_582_912.0;
/// `log₂ e`.
const LOG2_E: f32 = core::f32::consts::LOG2_E;
/// `ln 2` split in a part with few significant bits (so that `n·LN2_HI` is exact for the `n` used here) and
/// the rest (Cody–Waite reduction).
const LN2_HI: f32 = 0.693_145_75;
/// `ln 2 − LN2_HI`.
const LN2_LO: f32 = 1.428_606_8e-6;

/// `tanh(x)` in single precision, within 2·10⁻⁷ of the exact value everywhere (the unit test checks a
/// dense sweep against `f64::tanh`); odd, `±1` for `|x| ≥ 10`, NaN for NaN.
///
/// For `|x| < 0.625` the [7/6] Padé approximant of `tanh` (the continued fraction
/// `x/(1 + x²/(3 + x²/(5 + x²/(7 + …))))` cut after 13),
/// `x·(135135 + 17325x² + 378x⁴ + x⁶) / (135135 + 62370x² + 3150x⁴ + 28x⁶)`; otherwise
/// `1 − 2/(e^{2|x|} + 1)` with the sign of `x`, where `e^y = 2ⁿ·e^r`, `r = y − n·ln 2 ∈ [−ln 2/2, ln 2/2]`
/// and `e^r` by its Taylor polynomial of degree 7 (truncation below 6·10⁻⁹). Both forms are computed and
/// one is selected, which keeps the function free of branches.
#[inline]
pub fn tanh(x: f32) -> f32 {
    let a = f32::from_bits(x.to_bits() & 0x7fff_ffff);
    // Small |x|: the Padé form p/q, odd in x, so the sign comes for free; NaN stays NaN through it.
    let x2 = x * x;
    let p = x * (135_135.0 + x2 * (17_325.0 + x2 * (378.0 + x2)));
    let q = 135_135.0 + x2 * (62_370.0 + x2 * (3_150.0 + x2 * 28.0));
    // Large |x|: 1 − 2/(e^y + 1) with y = 2|x| (capped), e^y = 2ⁿ·e^r.
    let y = if 2.0 * a < TANH_EXP_CAP {
        2.0 * a
    } else {
        TANH_EXP_CAP
    };
    // n = round(y·log₂e) ∈ [0, 29] without a float-to-integer conversion (which does not vectorise): adding
    // 1.5·2²³ leaves n in the low mantissa bits.
    let shifted = y * LOG2_E + ROUND_MAGIC;
    let nf = shifted - ROUND_MAGIC;
    let n = shifted.to_bits().wrapping_sub(ROUND_MAGIC.to_bits());
    let r = (y - nf * LN2_HI) - nf * LN2_LO;
    let er = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    let big = 1.0 - 2.0 / (er * f32::from_bits((n + 127) << 23) + 1.0);
    let big = f32::from_bits(big.to_bits() | (x.to_bits() & 0x8000_0000));
    // NaN fails the comparison: it takes the Padé side and stays NaN.
    if a >= TANH_SPLIT { big } else { p / q }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The largest |tanh(x) − tanh_f64(x)| over `count` points evenly spread on [lo, hi], with its argument.
    fn worst(lo: f32, hi: f32, count: u32) -> (f64, f32) {
        let mut w = (0.0f64, lo);
        for i in 0..=count {
            let x = lo + (hi - lo) * (i as f32 / count as f32);
            let e = (tanh(x) as f64 - (x as f64).tanh()).abs();
            if e > w.0 {
                w = (e, x);
            }
        }
        w
    }

    #[test]
    fn within_two_tenths_of_a_millionth_everywhere() {
        // Dense around the switch between the two forms and where the curve bends, sparser beyond.
        for (lo, hi, n) in [
            (0.0f32, 0.7f32, 400_000u32),
            (0.6, 3.0, 400_000),
            (3.0, 12.0, 200_000),
        ] {
            let (e, at) = worst(lo, hi, n);
            assert!(e < 2e-7, "error {e:e} at x = {at} on [{lo}, {hi}]");
            let (e, at) = worst(-hi, -lo, n);
            assert!(e < 2e-7, "error {e:e} at x = {at} on [{}, {}]", -hi, -lo);
        }
    }

    #[test]
    fn relative_accuracy_near_zero() {
        // Where tanh(x) ≈ x the absolute bound says little: the Padé form must hold a few ulps relative.
        let mut x = 1e-30f32;
        while x < 0.6 {
            for v in [x, -x] {
                let want = (v as f64).tanh();
                let rel = ((tanh(v) as f64 - want) / want).abs();
                assert!(
                    rel < 4.0 * f32::EPSILON as f64,
                    "relative error {rel:e} at {v:e}"
                );
            }
            x *= 1.001;
        }
    }

    #[test]
    fn odd_bounded_monotone_and_special_values() {
        assert_eq!(tanh(0.0).to_bits(), 0.0f32.to_bits());
        assert_eq!(tanh(-0.0).to_bits(), (-0.0f32).to_bits());
        assert_eq!(tanh(f32::INFINITY), 1.0);
        assert_eq!(tanh(f32::NEG_INFINITY), -1.0);
        assert_eq!(tanh(f32::MAX), 1.0);
        assert_eq!(tanh(10.0), 1.0);
        assert!(tanh(f32::NAN).is_nan());
        let mut prev = -1.0f32;
        let mut x = -12.0f32;
        while x <= 12.0 {
            let t = tanh(x);
            assert_eq!(t.to_bits(), (-tanh(-x)).to_bits(), "not odd at {x}");
            assert!((-1.0..=1.0).contains(&t), "out of [-1, 1] at {x}");
            assert!(t >= prev, "decreases at {x}: {t} after {prev}");
            prev = t;
            x += 1e-4;
        }
    }
}

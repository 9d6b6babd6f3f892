//! Elementary functions written for the networks' inner loops: branch-free, so that a loop over a layer's
//! units vectorises on the host, and made of `f32` multiplies, adds and divides only (no fused operations, no
//! table), so that the x86 host build and the Cortex-M4F build give the same bits.
//!
//! [`tanh`] is the networks' `tanh` activation (and the SAC actor's squashing); [`exp`] serves it and the
//! trainer's element-wise exponentials (the priors' standard deviations). `libm::tanhf` is a scalar
//! routine with branches on the argument's range, which keeps the compiler from vectorising the activation
//! loop: with it, a `tanh` network made planning ~4× slower than the same network with ReLU units.
//!
//! ```
//! use pacoh_core::model::math::tanh;
//! assert_eq!(tanh(0.0), 0.0);
//! assert!((tanh(0.5) - 0.462_117_16).abs() < 1e-7);
//! assert_eq!(tanh(-30.0), -1.0);
//! assert!(tanh(f32::NAN).is_nan());
//! assert!((pacoh_core::model::math::exp(1.0) - core::f32::consts::E).abs() < 1e-6);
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
/// [`exp`]'s argument is clamped to this range first: `e^{−104}` is below half the smallest subnormal and
/// `e^{89}` above `f32::MAX`, so the clamp changes no result, and `n` stays where `2ⁿ` splits into two normal
/// factors.
const EXP_MIN: f32 = -104.0;
/// See [`EXP_MIN`].
const EXP_MAX: f32 = 89.0;

/// `e^x` in single precision, within 3 ulp of the exact value for normal results (the unit test checks a
/// sweep of [−87, 88] against `f64::exp`), subnormal below `e^{−87.3}`, 0 below `e^{−103.97}` (2⁻¹⁵⁰), `+∞`
/// above `e^{88.72}`, NaN for NaN; free of branches.
///
/// `e^x = 2ⁿ·e^r` with `n = round(x·log₂e)`, `r = x − n·ln 2 ∈ [−ln 2/2, ln 2/2]` (Cody–Waite, `ln 2` in two
/// parts) and `e^r` by its Taylor polynomial of degree 7 (truncation below 6·10⁻⁹); `2ⁿ` is applied as two
/// exact factors `2^⌊n/2⌋·2^{n−⌊n/2⌋}`, so that subnormal and overflowing results round once.
#[inline]
pub fn exp(x: f32) -> f32 {
    // NaN passes both comparisons and stays NaN through r.
    let x = if x < EXP_MIN { EXP_MIN } else { x };
    let x = if x > EXP_MAX { EXP_MAX } else { x };
    // n = round(x·log₂e) ∈ [−150, 128] without a float-to-integer conversion (which does not vectorise):
    // adding 1.5·2²³ leaves n in the low mantissa bits.
    let shifted = x * LOG2_E + ROUND_MAGIC;
    let nf = shifted - ROUND_MAGIC;
    let n = shifted.to_bits().wrapping_sub(ROUND_MAGIC.to_bits()) as i32;
    let r = (x - nf * LN2_HI) - nf * LN2_LO;
    let er = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    let n1 = n >> 1;
    let n2 = n.wrapping_sub(n1);
    let pow2 = |k: i32| f32::from_bits((k.wrapping_add(127) as u32) << 23);
    er * pow2(n1) * pow2(n2)
}

/// `tanh(x)` in single precision, within 2·10⁻⁷ of the exact value everywhere (the unit test checks a
/// dense sweep against `f64::tanh`); odd, `±1` for `|x| ≥ 10`, NaN for NaN.
///
/// For `|x| < 0.625` the [7/6] Padé approximant of `tanh` (the continued fraction
/// `x/(1 + x²/(3 + x²/(5 + x²/(7 + …))))` cut after 13),
/// `x·(135135 + 17325x² + 378x⁴ + x⁶) / (135135 + 62370x² + 3150x⁴ + 28x⁶)`; otherwise
/// `1 − 2/(e^{2|x|} + 1)` with the sign of `x` and [`exp`]. Both forms are computed and one is selected,
/// which keeps the function free of branches.
#[inline]
pub fn tanh(x: f32) -> f32 {
    let a = f32::from_bits(x.to_bits() & 0x7fff_ffff);
    // Small |x|: the Padé form p/q, odd in x, so the sign comes for free; NaN stays NaN through it.
    let x2 = x * x;
    let p = x * (135_135.0 + x2 * (17_325.0 + x2 * (378.0 + x2)));
    let q = 135_135.0 + x2 * (62_370.0 + x2 * (3_150.0 + x2 * 28.0));
    // Large |x|: 1 − 2/(e^y + 1) with y = 2|x| (capped).
    let y = if 2.0 * a < TANH_EXP_CAP {
        2.0 * a
    } else {
        TANH_EXP_CAP
    };
    let big = 1.0 - 2.0 / (exp(y) + 1.0);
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

    /// Distance in ulps between `got` and the correctly rounded `want`.
    fn ulps(got: f32, want: f64) -> f64 {
        let w = want as f32;
        let ulp = f32::from_bits(w.to_bits() + 1) - w;
        (got as f64 - want).abs() / ulp as f64
    }

    #[test]
    fn exp_within_three_ulp_over_the_normal_range() {
        let mut worst = (0.0f64, 0.0f32);
        for i in 0..=2_000_000u32 {
            let x = -87.0 + 175.0 * (i as f32 / 2_000_000.0);
            let u = ulps(exp(x), (x as f64).exp());
            if u > worst.0 {
                worst = (u, x);
            }
        }
        assert!(worst.0 < 3.0, "{} ulp at x = {}", worst.0, worst.1);
        // near 0, where e^x ≈ 1 + x must keep x's bits
        for x in [1e-8f32, -1e-8, 1e-4, -1e-4, 0.1, -0.1] {
            assert!(ulps(exp(x), (x as f64).exp()) < 1.5, "at {x}");
        }
    }

    #[test]
    fn exp_special_values_and_range_ends() {
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(f32::INFINITY), f32::INFINITY);
        assert_eq!(exp(89.0), f32::INFINITY);
        assert_eq!(exp(f32::NEG_INFINITY), 0.0);
        assert_eq!(exp(-104.0), 0.0);
        assert!(exp(f32::NAN).is_nan());
        assert!(exp(88.5).is_finite());
        // subnormal results: within one step of the smallest subnormal of the exact value
        for x in [-88.0f32, -95.0, -100.0, -103.0] {
            let want = (x as f64).exp();
            let got = exp(x) as f64;
            assert!(
                got > 0.0 && (got - want).abs() <= 1.5e-45 + want * 1e-6,
                "at {x}: {got:e} vs {want:e}"
            );
        }
        // monotone at steps of 10⁻⁴ across the reduction's switch points (a coarse check: adjacent floats may
        // step back by an ulp where the rounding of r changes)
        let mut prev = 0.0f32;
        let mut x = -20.0f32;
        while x < 20.0 {
            let v = exp(x);
            assert!(v >= prev, "decreases at {x}");
            prev = v;
            x += 1e-4;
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
        // monotone at steps of 10⁻⁴ (coarse: just below the switch at 0.625 the Padé form's rounding steps
        // back by one ulp between some adjacent floats; nothing depends on monotonicity at that scale)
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

//! `eˣ` over a slice of f64, written so that the compiler vectorises it (no branch, no call, no
//! float-to-integer conversion): the moment matching of the Gaussian processes takes one exponential per
//! pair of inducing points, and the scalar `f64::exp` call was most of its time.
//!
//! Range reduction `x = k ln 2 + r` with `|r| ≤ ln 2 / 2` (`k` rounded by the `1.5·2⁵²` trick, `ln 2` in
//! two parts), a degree-13 Taylor polynomial of `eʳ` by Horner's rule (truncation below 2·10⁻¹⁷
//! relative), and the scaling by `2ᵏ` through the exponent bits. Inputs are clamped to
//! `[−708, 709]` first: below, the result is the smallest normal number's order instead of a
//! subnormal or 0 (callers add such terms to sums where they vanish); NaN stays NaN.

/// `1.5 · 2⁵²`: adding it rounds a float of magnitude below 2⁵¹ to an integer, kept in the low bits.
const ROUND: f64 = 6_755_399_441_055_744.0;
const LN2_HI: f64 = 6.931_471_803_691_238e-1;
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;

/// Replaces every `x` of `xs` by `eˣ` (relative error a few ulp; see the module docs for the range).
pub fn exp_in_place(xs: &mut [f64]) {
    for x in xs {
        *x = exp(*x);
    }
}

/// `a · b + c`, fused where the target has it.
#[inline(always)]
fn fma(a: f64, b: f64, c: f64) -> f64 {
    if cfg!(target_feature = "fma") {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

#[inline(always)]
fn exp(x: f64) -> f64 {
    let x = x.clamp(-708.0, 709.0);
    let t = x * std::f64::consts::LOG2_E + ROUND;
    let k = t - ROUND;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    // Σ_{n ≤ 13} rⁿ/n!
    let mut p = 1.0 / 6_227_020_800.0;
    for d in [
        479_001_600.0,
        39_916_800.0,
        3_628_800.0,
        362_880.0,
        40_320.0,
        5_040.0,
        720.0,
        120.0,
        24.0,
        6.0,
        2.0,
        1.0,
        1.0,
    ] {
        p = fma(p, r, 1.0 / d);
    }
    // 2ᵏ: k sits in the low bits of t's representation (two's complement within the mantissa)
    let kbits = t.to_bits().wrapping_sub(ROUND.to_bits());
    let scale = f64::from_bits(kbits.wrapping_add(1023).wrapping_shl(52));
    p * scale
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_library_exponential_to_a_few_ulp() {
        let mut worst: f64 = 0.0;
        let xs: Vec<f64> = (0..200_001)
            .map(|i| -700.0 + 1409.0 * i as f64 / 200_000.0)
            .collect();
        let mut got = xs.clone();
        exp_in_place(&mut got);
        for (x, g) in xs.iter().zip(&got) {
            let want = x.exp();
            worst = worst.max(((g - want) / want).abs());
        }
        assert!(worst < 1e-15, "worst relative error {worst:e}");
        // the small arguments the moment matching mostly sees, and exact points
        let mut v = [0.0, 1.0, -1.0, 1e-300, -1e-12, 0.5f64.ln()];
        exp_in_place(&mut v);
        assert_eq!(v[0], 1.0);
        assert!((v[1] - std::f64::consts::E).abs() < 1e-15);
        assert!((v[2] - (-1.0f64).exp()).abs() < 1e-16);
        assert!((v[5] - 0.5).abs() < 1e-16);
        // clamped ends and NaN
        let mut e = [-1e4, 1e4, f64::NAN];
        exp_in_place(&mut e);
        assert!(e[0] > 0.0 && e[0] < 1e-307 && e[1].is_finite() && e[2].is_nan());
    }
}

//! Standard normal `f32` draws by the Box–Muller transform, two draws per 64 random bits, vectorised.
//!
//! The meta-learner draws ~10⁵ normals per step (one noise vector per sampled network);
//! `rand_distr::StandardNormal` spends one 64-bit word and double-precision arithmetic per `f32` draw, and a
//! ziggurat needs table lookups and a rejection path that does not vectorise. Here each word gives two 24-bit
//! uniforms, `u₁ ∈ (0, 1]` and `v ∈ [0, 1)`, and the pair `√(−2 ln u₁)·(cos 2πv, sin 2πv)` (Box & Muller
//! 1958), with `ln`, `cos` and `sin` by short polynomials (errors of a few 10⁻⁷, tested) and no branches, so
//! that a block of draws runs as vector code (its rate against a ziggurat and `rand_distr`: bench
//! `normals/*`, figures in `docs/performance.md`).
//!
//! The 24-bit grid of `u₁` bounds the draws: `|z| ≤ √(48 ln 2) = 5.77`, a cut of the tails at a
//! probability of 8·10⁻⁹.

use pacoh_core::control::rng::SplitMix64;

/// `ln u` for `u ∈ [2⁻²⁴, 1]` (normal floats): `u = 2ᵉ·m` with `m ∈ [√½, √2)`, `ln m = 2·atanh(s)`,
/// `s = (m − 1)/(m + 1) ∈ [−0.172, 0.172]`, by its series to `s⁹` (truncation below 10⁻⁹).
#[inline(always)]
fn ln_unit(u: f32) -> f32 {
    let bits = u.to_bits();
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    let e = ((bits >> 23) as i32 - 127) as f32;
    let high = m > std::f32::consts::SQRT_2;
    let m = if high { 0.5 * m } else { m };
    let e = if high { e + 1.0 } else { e };
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let series =
        s * (2.0 + s2 * (2.0 / 3.0 + s2 * (2.0 / 5.0 + s2 * (2.0 / 7.0 + s2 * (2.0 / 9.0)))));
    e * std::f32::consts::LN_2 + series
}

/// `(cos 2πv, sin 2πv)` for `v ∈ [0, 1)`: the quadrant `q = round(4v)`, the rest `a = (4v − q)·π/2 ∈
/// [−π/4, π/4]` (exact up to the last multiply), Taylor polynomials of degree 10 and 9 (truncation below
/// 2·10⁻⁹), then the quadrant's swap and signs.
#[inline(always)]
fn cos_sin_turn(v: f32) -> (f32, f32) {
    const MAGIC: f32 = 12_582_912.0;
    let t = 4.0 * v;
    let shifted = t + MAGIC;
    let qf = shifted - MAGIC;
    let q = shifted.to_bits().wrapping_sub(MAGIC.to_bits());
    let a = (t - qf) * std::f32::consts::FRAC_PI_2;
    let a2 = a * a;
    let sa = a
        * (1.0
            + a2 * (-1.0 / 6.0
                + a2 * (1.0 / 120.0 + a2 * (-1.0 / 5040.0 + a2 * (1.0 / 362_880.0)))));
    let ca = 1.0
        + a2 * (-0.5
            + a2 * (1.0 / 24.0
                + a2 * (-1.0 / 720.0 + a2 * (1.0 / 40_320.0 + a2 * (-1.0 / 3_628_800.0)))));
    // θ = q·π/2 + a: odd q swaps cos and sin (cos θ = −sin a, sin θ = cos a for q = 1), q = 2 or 3 negates
    let (c, s) = if q & 1 != 0 { (-sa, ca) } else { (ca, sa) };
    if q & 2 != 0 { (-c, -s) } else { (c, s) }
}

/// Two independent standard normal draws from 24-bit integers `hi`, `lo` by the Box–Muller transform:
/// `u₁ = (1 + hi)/2²⁴ ∈ (0, 1]`, `v = lo/2²⁴ ∈ [0, 1)`, `r = √(−2 ln u₁)`, `(r cos 2πv, r sin 2πv)`.
#[inline(always)]
fn box_muller(hi: i32, lo: i32) -> (f32, f32) {
    const STEP: f32 = 1.0 / 16_777_216.0;
    let u1 = (hi + 1) as f32 * STEP;
    let v = lo as f32 * STEP;
    let r = (-2.0 * ln_unit(u1)).sqrt();
    let (c, s) = cos_sin_turn(v);
    (r * c, r * s)
}

/// Draws per block: the block's words are drawn first (the generator's state stays in registers), split
/// into 24-bit halves, then turned into pairs of draws in one vectorised pass.
const BLOCK: usize = 256;

/// Fills `out` with independent standard normal draws from `rng`'s stream: per block of 256 draws (the last
/// one shorter), word `j` gives the Box–Muller pair whose cosine part is draw `j` and whose sine part is draw
/// `⌈len/2⌉ + j` of the block.
pub fn fill(rng: &mut SplitMix64, out: &mut [f32]) {
    const HALF: usize = BLOCK / 2;
    let mut words = [0u64; HALF];
    let mut his = [0i32; HALF];
    let mut los = [0i32; HALF];
    let mut buf = [0.0f32; BLOCK];
    for chunk in out.chunks_mut(BLOCK) {
        let pairs = chunk.len().div_ceil(2);
        rng.fill(&mut words[..pairs]);
        for ((h, l), &w) in his.iter_mut().zip(los.iter_mut()).zip(words.iter()) {
            *h = (w >> 40) as i32;
            *l = (w & 0x00ff_ffff) as i32;
        }
        let (cs, ss) = buf.split_at_mut(HALF);
        for (((c, s), &h), &l) in cs
            .iter_mut()
            .zip(ss.iter_mut())
            .zip(his.iter())
            .zip(los.iter())
        {
            (*c, *s) = box_muller(h, l);
        }
        let rest = chunk.len() - pairs;
        chunk[..pairs].copy_from_slice(&cs[..pairs]);
        chunk[pairs..].copy_from_slice(&ss[..rest]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Φ(x) by the complementary error function (libm's erfc is accurate to a few ulps).
    fn phi(x: f64) -> f64 {
        0.5 * libm::erfc(-x / std::f64::consts::SQRT_2)
    }

    #[test]
    fn elementary_functions_match_f64() {
        // ln over the whole (0, 1] grid's range, evenly spaced
        for i in 0..=1_000_000u32 {
            let u = ((i as f32 / 1e6) * 16_777_215.0 + 1.0).floor() / 16_777_216.0;
            let e = (f64::from(ln_unit(u)) - f64::from(u).ln()).abs();
            assert!(
                e < 2e-7 * f64::from(u).ln().abs().max(1.0),
                "ln {u}: error {e:e}"
            );
        }
        // and log-spaced over the grid, so that every binade down to 2⁻²⁴ is visited
        let mut k = 1.0f64;
        while k < 16_777_216.0 {
            let u = (k.floor() / 16_777_216.0) as f32;
            let e = (f64::from(ln_unit(u)) - f64::from(u).ln()).abs();
            assert!(
                e < 2e-7 * f64::from(u).ln().abs().max(1.0),
                "ln {u}: error {e:e}"
            );
            k *= 1.001;
        }
        for k in 1..=1000u32 {
            let u = 1.0 - k as f32 / 16_777_216.0;
            let want = f64::from(u).ln();
            let rel = ((f64::from(ln_unit(u)) - want) / want).abs();
            assert!(rel < 1e-6, "ln near 1 at {u}: relative error {rel:e}");
        }
        for i in 0..16_777_216u32 / 64 {
            let v = (i * 64) as f32 / 16_777_216.0;
            let (c, s) = cos_sin_turn(v);
            let th = 2.0 * std::f64::consts::PI * f64::from(v);
            assert!((f64::from(c) - th.cos()).abs() < 2e-7, "cos at {v}");
            assert!((f64::from(s) - th.sin()).abs() < 2e-7, "sin at {v}");
        }
    }

    #[test]
    fn draws_follow_the_standard_normal() {
        let mut rng = SplitMix64::new(7);
        let n = 2_000_001; // odd: the remainder path runs too
        let mut v = vec![0.0f32; n];
        fill(&mut rng, &mut v);
        let nf = n as f64;
        let mean = v.iter().map(|&x| f64::from(x)).sum::<f64>() / nf;
        let m2 = v.iter().map(|&x| f64::from(x).powi(2)).sum::<f64>() / nf;
        let m4 = v.iter().map(|&x| f64::from(x).powi(4)).sum::<f64>() / nf;
        // standard errors: mean 1/√n = 7e-4, m2 √2/√n = 1e-3, m4 √96/√n = 7e-3
        assert!(mean.abs() < 4e-3, "mean {mean}");
        assert!((m2 - 1.0).abs() < 5e-3, "second moment {m2}");
        assert!((m4 - 3.0).abs() < 4e-2, "fourth moment {m4}");
        // Kolmogorov–Smirnov distance against Φ: 1.63/√n is the 1 % critical value
        let mut s: Vec<f64> = v.iter().map(|&x| f64::from(x)).collect();
        s.sort_by(f64::total_cmp);
        let d = s
            .iter()
            .enumerate()
            .map(|(i, &x)| {
                let c = phi(x);
                (c - i as f64 / nf)
                    .abs()
                    .max(((i + 1) as f64 / nf - c).abs())
            })
            .fold(0.0, f64::max);
        assert!(d < 1.63 / nf.sqrt(), "KS distance {d}");
        // the tails beyond 2, 3 and 4 at their probabilities, each side on its own (a quadrant's sign
        // wrong would show here)
        for cut in [2.0, 3.0, 4.0] {
            let p = 1.0 - phi(cut);
            let sd = (nf * p * (1.0 - p)).sqrt();
            for (side, count) in [
                ("x > ", s.iter().filter(|&&x| x > cut).count()),
                ("x < −", s.iter().filter(|&&x| x < -cut).count()),
            ] {
                let count = count as f64;
                assert!(
                    (count - nf * p).abs() < 5.0 * sd,
                    "{side}{cut}: {count} draws, expected {}",
                    nf * p
                );
            }
        }
        assert!(s[0] >= -5.78 && s[n - 1] <= 5.78, "beyond the grid's bound");
    }

    #[test]
    fn pairs_are_uncorrelated_and_the_angle_uniform() {
        // the two draws of a word are independent: their correlation and that of their squares vanish
        let mut rng = SplitMix64::new(9);
        let n = 1_000_000;
        let mut v = vec![0.0f32; n];
        fill(&mut rng, &mut v);
        let (mut c1, mut c2, mut quad) = (0.0f64, 0.0f64, [0usize; 4]);
        for block in v.chunks(BLOCK) {
            let half = block.len().div_ceil(2);
            for j in 0..block.len() - half {
                let (a, b) = (f64::from(block[j]), f64::from(block[half + j]));
                c1 += a * b;
                c2 += (a * a - 1.0) * (b * b - 1.0);
                quad[usize::from(a < 0.0) * 2 + usize::from(b < 0.0)] += 1;
            }
        }
        let pairs = (n / 2) as f64;
        // standard errors 1/√pairs = 1.4e-3 and 2/√pairs = 2.8e-3
        assert!((c1 / pairs).abs() < 7e-3, "correlation {}", c1 / pairs);
        assert!(
            (c2 / pairs).abs() < 1.4e-2,
            "correlation of squares {}",
            c2 / pairs
        );
        for q in quad {
            assert!((q as f64 / pairs - 0.25).abs() < 3e-3, "quadrants {quad:?}");
        }
    }

    #[test]
    fn blocks_match_a_pair_by_pair_reference() {
        // the words consumed in order, pair j of a block at draws j and ⌈len/2⌉ + j; short last blocks
        // after full ones
        let reference = |rng: &mut SplitMix64, n: usize| {
            let mut out = vec![0.0f32; n];
            for chunk in out.chunks_mut(BLOCK) {
                let half = chunk.len().div_ceil(2);
                for j in 0..half {
                    let w = rng.next_u64();
                    let (c, s) = box_muller((w >> 40) as i32, (w & 0x00ff_ffff) as i32);
                    chunk[j] = c;
                    if half + j < chunk.len() {
                        chunk[half + j] = s;
                    }
                }
            }
            out
        };
        let (mut a, mut b) = (SplitMix64::new(11), SplitMix64::new(11));
        for n in (0..300).chain([511, 512, 513, 1023, 1024, 1025, 5000]) {
            let mut v = vec![f32::NAN; n];
            fill(&mut a, &mut v);
            let want = reference(&mut b, n);
            assert!(
                v.iter().zip(&want).all(|(x, y)| x.to_bits() == y.to_bits()),
                "length {n}"
            );
        }
    }

    #[test]
    fn same_seed_same_draws() {
        let draw = |seed| {
            let mut r = SplitMix64::new(seed);
            let mut v = vec![0.0; 1001];
            fill(&mut r, &mut v);
            v
        };
        assert_eq!(draw(3), draw(3));
        assert_ne!(draw(3), draw(4));
    }
}

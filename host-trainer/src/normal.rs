//! Standard normal `f32` draws by the ziggurat method (Marsaglia & Tsang, "The ziggurat method for
//! generating random variables", J. Stat. Softw. 5(8), 2000), two draws per 64 random bits.
//!
//! The meta-learner draws ~10⁵ normals per step (one noise vector per sampled network);
//! `rand_distr::StandardNormal` spends one 64-bit word and double-precision arithmetic per `f32` draw. Here every 32-bit half of a word is one draw: 8 bits choose one of 256 layers of equal
//! area, 1 bit the sign, 23 bits the magnitude. The draw is exact up to that 23-bit grid within its layer
//! (steps of at most 4.7e-7): a point that falls outside the layer's inner rectangle is accepted or rejected against
//! the density itself, and the base layer's tail beyond `R` is sampled by Marsaglia's exponential method.
//!
//! The index bits and the magnitude bits are disjoint (the original code took both from the same bits, a
//! known defect).

use std::sync::LazyLock;

use pacoh_core::rng::SplitMix64;

/// Number of layers.
const LAYERS: usize = 256;
/// Right edge of the base layer's rectangle (where the tail begins), for 256 layers.
const R: f64 = 3.654_152_885_361_009;
/// Area of every layer under the unnormalised density `exp(−x²/2)`, for 256 layers.
const AREA: f64 = 4.928_673_233_99e-3;
/// Magnitudes are integers in `[0, 2²³)`.
const SCALE: f64 = 8_388_608.0;

/// The ziggurat's tables: layer `i`'s right edge `x[i]` (x[255] = R, decreasing to the top layer 1; layer 0
/// is the base with the tail), the magnitude below which a draw is inside the layer's inner rectangle, the
/// magnitude-to-value factor, and the density at each edge.
struct Tables {
    /// Fast-accept bound on the 23-bit magnitude, per layer.
    k: [u32; LAYERS],
    /// Value of one magnitude step, per layer (`x[i] / 2²³`).
    w: [f32; LAYERS],
    /// `exp(−x[i]²/2)`, per layer (`f[0] = 1`).
    f: [f32; LAYERS],
}

/// `exp(−x²/2)`, by the `libm` crate (the same digits on every platform, so are the tables).
fn density(x: f64) -> f64 {
    libm::exp(-0.5 * x * x)
}

/// The layers' right edges `x[1..]` (`x[0]` unused: the base layer's rectangle is `AREA / f(R)` wide).
fn edges() -> [f64; LAYERS] {
    let mut x = [0.0f64; LAYERS];
    x[LAYERS - 1] = R;
    for i in (1..LAYERS - 1).rev() {
        // layer i+1's rectangle [0, x[i+1]] × [f(x[i+1]), f(x[i])] has area AREA
        x[i] = libm::sqrt(-2.0 * libm::log(AREA / x[i + 1] + density(x[i + 1])));
    }
    x
}

static TABLES: LazyLock<Tables> = LazyLock::new(|| {
    let x = edges();
    // the base layer: a rectangle of width AREA / f(R) (its part beyond R stands for the tail)
    let base = AREA / density(R);
    let mut t = Tables {
        k: [0; LAYERS],
        w: [0.0; LAYERS],
        f: [0.0; LAYERS],
    };
    t.k[0] = ((R / base) * SCALE) as u32;
    t.w[0] = (base / SCALE) as f32;
    t.f[0] = 1.0;
    // the top layer has no inner rectangle (its left neighbour edge is 0): k[1] = 0
    for i in 1..LAYERS {
        if i >= 2 {
            t.k[i] = ((x[i - 1] / x[i]) * SCALE) as u32;
        }
        t.w[i] = (x[i] / SCALE) as f32;
        t.f[i] = density(x[i]) as f32;
    }
    t
});

/// A uniform `f64` in (0, 1] from 53 random bits (never 0, so its logarithm is finite).
fn open_uniform(rng: &mut SplitMix64) -> f64 {
    ((rng.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
}

/// The rare path, for a draw outside its layer's inner rectangle: the tail beyond `R`, or the density
/// test in a layer's wedge; then fresh bits until a draw is accepted.
#[cold]
#[inline(never)]
fn slow(t: &Tables, mut bits: u32, rng: &mut SplitMix64) -> f32 {
    loop {
        let i = (bits & 0xff) as usize;
        let mag = bits >> 9;
        let neg = bits & 0x100 != 0;
        let sign = |v: f64| (if neg { -v } else { v }) as f32;
        let x = f64::from(mag) * f64::from(t.w[i]);
        if mag < t.k[i] {
            return sign(x);
        }
        if i == 0 {
            // the tail |x| > R (Marsaglia 1964): x = R + e₁/R with e₁, e₂ ~ Exp(1), accepted when 2e₂ > e₁²/R²
            loop {
                let e1 = -libm::log(open_uniform(rng)) / R;
                let e2 = -libm::log(open_uniform(rng));
                if e2 + e2 > e1 * e1 {
                    return sign(R + e1);
                }
            }
        }
        // the wedge of layer i between x[i−1] and x[i]: accept under the density
        let (fi, fa) = (f64::from(t.f[i]), f64::from(t.f[i - 1]));
        if fi + open_uniform(rng) * (fa - fi) < density(x) {
            return sign(x);
        }
        bits = rng.next_u64() as u32;
    }
}

/// Outputs per block: the random words of a block are drawn first (the generator's state stays in
/// registers), then turned into draws without branches, then the few draws outside the inner rectangles
/// are redone one by one.
const BLOCK: usize = 256;

/// Fills `out` with independent standard normal draws from `rng`'s stream.
pub fn fill(rng: &mut SplitMix64, out: &mut [f32]) {
    let t = &*TABLES;
    let mut words = [0u64; BLOCK / 2];
    let mut bits = [0u32; BLOCK];
    // 1 where a draw is outside its layer's inner rectangle
    let mut miss = [0u8; BLOCK];
    for chunk in out.chunks_mut(BLOCK) {
        let words = &mut words[..chunk.len().div_ceil(2)];
        rng.fill(words);
        for (b, &w) in bits.chunks_exact_mut(2).zip(words.iter()) {
            b[0] = w as u32;
            b[1] = (w >> 32) as u32;
        }
        let bits = &bits[..chunk.len()];
        for ((v, &b), m) in chunk.iter_mut().zip(bits).zip(miss.iter_mut()) {
            let i = (b & 0xff) as usize;
            let mag = b >> 9;
            let x = mag as f32 * t.w[i];
            *v = f32::from_bits(x.to_bits() | ((b & 0x100) << 23));
            *m = u8::from(mag >= t.k[i]);
        }
        // about 1.5 % of the draws: find them 8 flags at a time
        miss[chunk.len()..chunk.len().next_multiple_of(8)].fill(0);
        for (g, flags) in miss[..chunk.len().next_multiple_of(8)]
            .chunks_exact(8)
            .enumerate()
        {
            let mut word = u64::from_le_bytes(flags.try_into().unwrap_or_default());
            while word != 0 {
                let j = g * 8 + (word.trailing_zeros() / 8) as usize;
                chunk[j] = slow(t, bits[j], rng);
                word &= word - 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Φ(x) by the complementary error function (Abramowitz–Stegun 7.1.26 is too coarse here; libm's
    /// erfc is accurate to a few ulps).
    fn phi(x: f64) -> f64 {
        0.5 * libm::erfc(-x / std::f64::consts::SQRT_2)
    }

    #[test]
    fn layers_have_equal_area_and_meet_the_tail() {
        let e = edges();
        let x = |i: usize| e[i];
        // the top layer's edge: its rectangle [0, x1] × [f(x1), 1] has the common area
        let top = x(1) * (1.0 - density(x(1)));
        assert!((top - AREA).abs() < 1e-6 * AREA, "top layer area {top}");
        // the tables: every step of a layer's magnitude is x / 2²³
        let t = &*TABLES;
        for i in 1..LAYERS {
            assert!((f64::from(t.w[i]) * SCALE / x(i) - 1.0).abs() < 1e-7);
        }
        for i in 2..LAYERS {
            let a = x(i) * (density(x(i - 1)) - density(x(i)));
            assert!((a - AREA).abs() < 1e-9 * AREA, "layer {i}: area {a}");
        }
        // the base: rectangle up to R plus the tail ∫_R^∞ exp(−x²/2)
        let tail = (2.0 * std::f64::consts::PI).sqrt() * (1.0 - phi(R));
        let base = R * density(R) + tail;
        assert!((base - AREA).abs() < 1e-6 * AREA, "base layer area {base}");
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
        // the tail beyond R (sampled by the slow path), beyond 4 and beyond 2 at their probabilities,
        // each side on its own (a sign lost in the slow path alone would show here)
        for cut in [R, 4.0, 2.0] {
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
        // both signs of every layer: the sign bit is not tied to the value
        let neg = s.iter().filter(|&&x| x < 0.0).count() as f64;
        assert!(
            (neg / nf - 0.5).abs() < 2e-3,
            "fraction negative {}",
            neg / nf
        );
    }

    #[test]
    fn blocks_match_a_draw_by_draw_reference() {
        // the same words consumed in the same order, draw by draw: fast accepts in place, then the misses of
        // each block in order through the slow path; short last blocks after full ones (a block's flags
        // must not leak into the next)
        let t = &*TABLES;
        let reference = |rng: &mut SplitMix64, n: usize| {
            let mut out = vec![0.0f32; n];
            for chunk in out.chunks_mut(BLOCK) {
                let words: Vec<u64> = (0..chunk.len().div_ceil(2))
                    .map(|_| rng.next_u64())
                    .collect();
                let bits: Vec<u32> = (0..chunk.len())
                    .map(|j| (words[j / 2] >> (32 * (j % 2))) as u32)
                    .collect();
                let mut missed = Vec::new();
                for (j, &b) in bits.iter().enumerate() {
                    let (i, mag) = ((b & 0xff) as usize, b >> 9);
                    if mag < t.k[i] {
                        let x = mag as f32 * t.w[i];
                        chunk[j] = if b & 0x100 != 0 { -x } else { x };
                    } else {
                        missed.push(j);
                    }
                }
                for j in missed {
                    chunk[j] = slow(t, bits[j], rng);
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

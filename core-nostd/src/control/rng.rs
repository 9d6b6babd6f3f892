//! A small seeded random-number generator for the car: SplitMix64 (Steele, Lea & Flood, 2014), 64 bits of
//! state, one multiply-xorshift chain per draw. Good enough for exploration noise and sampling; not for
//! cryptography. The same seed gives the same numbers on the host and on the Cortex-M build.
//!
//! ```
//! use pacoh_core::control::rng::SplitMix64;
//! let mut r = SplitMix64::new(1234567);
//! // First output of the reference SplitMix64 for seed 1234567.
//! assert_eq!(r.next_u64(), 6457827717110365317);
//! let u = r.uniform();
//! assert!((0.0..1.0).contains(&u));
//! ```

/// SplitMix64's state increment (the odd integer closest to 2⁶⁴/φ).
const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64's output function of a state.
#[inline(always)]
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// SplitMix64 generator.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A generator seeded with `seed`.
    pub const fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN_GAMMA);
        mix(self.state)
    }

    /// The generator as it will be after `n` more calls of [`SplitMix64::next_u64`] (each output depends
    /// on its position only): lets several threads take their draws of one stream.
    pub const fn advanced(&self, n: u64) -> Self {
        Self {
            state: self.state.wrapping_add(n.wrapping_mul(GOLDEN_GAMMA)),
        }
    }

    /// Fills `out` with the next `out.len()` outputs of [`SplitMix64::next_u64`] (the same numbers). Each
    /// output depends on its position only, so the loop vectorises.
    pub fn fill(&mut self, out: &mut [u64]) {
        let base = self.state;
        for (i, w) in out.iter_mut().enumerate() {
            *w = mix(base.wrapping_add((i as u64).wrapping_add(1).wrapping_mul(GOLDEN_GAMMA)));
        }
        self.state = base.wrapping_add((out.len() as u64).wrapping_mul(GOLDEN_GAMMA));
    }

    /// Uniform in [0, 1), 24 random bits.
    pub fn uniform(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / 16_777_216.0)
    }

    /// Two independent standard normals from one pair of uniforms, by the Box–Muller transform with
    /// [`sin_cos_turns`] for the angle: cheaper than two [`SplitMix64::normal`] calls (no `libm` sine or
    /// cosine, which compute in double precision, in software on a Cortex-M4F).
    pub fn normal_pair(&mut self) -> (f32, f32) {
        // u1 in (0, 1] so that the logarithm is finite.
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        let r = libm::sqrtf(-2.0 * libm::logf(u1));
        let (s, c) = sin_cos_turns(u2);
        (r * c, r * s)
    }

    /// Standard normal, by the Box–Muller transform (one draw per call; `libm` for the transcendentals).
    pub fn normal(&mut self) -> f32 {
        // u1 in (0, 1] so that the logarithm is finite.
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        libm::sqrtf(-2.0 * libm::logf(u1)) * libm::cosf(core::f32::consts::TAU * u2)
    }
}

/// `(sin 2πt, cos 2πt)` in single precision, for any finite `t` (in turns): the argument is reduced to the
/// nearest whole turn, then to the nearest quarter turn and the remainder (within ±π/4) goes through Taylor polynomials (degree 9 for the
/// sine, 10 for the cosine), so the error is a few units in the last place — about 1e-7, well below what
/// noise generation needs, and about 40 single-precision operations instead of `libm`'s double-precision
/// kernels.
///
/// ```
/// # use pacoh_core::control::rng::sin_cos_turns;
/// let (s, c) = sin_cos_turns(0.125);
/// assert!((s - core::f32::consts::FRAC_1_SQRT_2).abs() < 1e-6);
/// assert!((c - core::f32::consts::FRAC_1_SQRT_2).abs() < 1e-6);
/// ```
pub fn sin_cos_turns(t: f32) -> (f32, f32) {
    // Whole turns first (exact): then q is −2..=2 and `4t + 0.5` has no rounding ties.
    let t = t - libm::roundf(t);
    let q = libm::floorf(4.0 * t + 0.5);
    let x = core::f32::consts::TAU * (t - 0.25 * q);
    let x2 = x * x;
    let s = x * (1.0 - x2 / 6.0 * (1.0 - x2 / 20.0 * (1.0 - x2 / 42.0 * (1.0 - x2 / 72.0))));
    let c = 1.0
        - x2 / 2.0 * (1.0 - x2 / 12.0 * (1.0 - x2 / 30.0 * (1.0 - x2 / 56.0 * (1.0 - x2 / 90.0))));
    // The quadrant: q mod 4 (q may be negative; rem_euclid keeps it in 0..4).
    match (q as i32).rem_euclid(4) {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fill_gives_the_stream_of_next_u64() {
        for n in [0usize, 1, 7, 64, 1001] {
            let (mut a, mut b) = (SplitMix64::new(0xDEAD_BEEF), SplitMix64::new(0xDEAD_BEEF));
            let mut out = [0u64; 1001];
            // a first output from each, then a block, then one more: the state after `fill` is right too
            assert_eq!(a.next_u64(), b.next_u64());
            a.fill(&mut out[..n]);
            for &w in &out[..n] {
                assert_eq!(w, b.next_u64());
            }
            assert_eq!(a.next_u64(), b.next_u64());
        }
    }

    #[test]
    fn moments_of_the_normal() {
        let mut r = SplitMix64::new(7);
        let n = 200_000;
        let (mut s, mut s2) = (0.0f64, 0.0f64);
        for _ in 0..n {
            let x = f64::from(r.normal());
            s += x;
            s2 += x * x;
        }
        let mean = s / f64::from(n);
        let var = s2 / f64::from(n) - mean * mean;
        // Standard errors: 1/sqrt(n) = 0.0022 for the mean, sqrt(2/n) = 0.0032 for the variance.
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.015, "variance {var}");
    }

    #[test]
    fn sin_cos_turns_matches_the_double_precision_functions() {
        let mut worst = 0.0f64;
        for i in -20_000..=20_000 {
            let t = i as f32 / 7_919.0;
            let (s, c) = sin_cos_turns(t);
            let x = std::f64::consts::TAU * f64::from(t);
            worst = worst
                .max((f64::from(s) - x.sin()).abs())
                .max((f64::from(c) - x.cos()).abs());
        }
        assert!(worst < 2e-7, "largest error {worst}");
        assert_eq!(sin_cos_turns(0.0), (0.0, 1.0));
        // Quarter-turn boundaries, whole turns far from 0 and ties of the quarter rounding.
        for (t, s, c) in [
            (0.25f32, 1.0f64, 0.0f64),
            (-0.25, -1.0, 0.0),
            (0.5, 0.0, -1.0),
            (-0.75, 1.0, 0.0),
            (2f32.powi(61), 0.0, 1.0),
            (2f32.powi(21) + 0.25, 1.0, 0.0),
            (-(2f32.powi(21) + 0.75), 1.0, 0.0),
        ] {
            let (gs, gc) = sin_cos_turns(t);
            assert!(
                (f64::from(gs) - s).abs() < 2e-7 && (f64::from(gc) - c).abs() < 2e-7,
                "t {t}: ({gs}, {gc})"
            );
            assert!(gs.abs() <= 1.0 && gc.abs() <= 1.0);
        }
    }

    #[test]
    fn advancing_skips_exactly_that_many_draws() {
        let mut r = SplitMix64::new(42);
        for n in [0u64, 1, 2, 7, 1000] {
            let mut stepped = r.clone();
            for _ in 0..n {
                stepped.next_u64();
            }
            assert_eq!(r.advanced(n), stepped, "{n}");
        }
        let ahead = r.advanced(3);
        r.normal();
        r.normal();
        assert_eq!(r.advanced(0), SplitMix64::new(42).advanced(4));
        assert_ne!(ahead, r);
    }

    #[test]
    fn normal_pairs_are_independent_standard_normals() {
        let mut r = SplitMix64::new(9);
        let n = 100_000;
        let (mut sa, mut sb, mut saa, mut sbb, mut sab) = (0.0f64, 0.0, 0.0, 0.0, 0.0);
        for _ in 0..n {
            let (a, b) = r.normal_pair();
            let (a, b) = (f64::from(a), f64::from(b));
            sa += a;
            sb += b;
            saa += a * a;
            sbb += b * b;
            sab += a * b;
        }
        let n = f64::from(n);
        // Standard errors: 0.0032 for the means and the covariance, 0.0045 for the variances.
        assert!((sa / n).abs() < 0.015 && (sb / n).abs() < 0.015);
        assert!((saa / n - 1.0).abs() < 0.02 && (sbb / n - 1.0).abs() < 0.02);
        assert!((sab / n).abs() < 0.015);
    }

    #[test]
    fn uniform_is_in_range_and_seeded() {
        let mut a = SplitMix64::new(3);
        let mut b = SplitMix64::new(3);
        for _ in 0..1000 {
            let u = a.uniform();
            assert!((0.0..1.0).contains(&u));
            assert_eq!(u.to_bits(), b.uniform().to_bits());
        }
        assert_ne!(SplitMix64::new(4).next_u64(), SplitMix64::new(3).next_u64());
    }
}

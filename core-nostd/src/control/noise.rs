//! Colored (power-law) noise: sequences whose power spectrum falls as `1/f^β` — white for β = 0, pink for
//! β = 1, Brownian-like for β = 2. Exploration with β ≈ 2 moves a car far more than white noise of the same
//! variance, because consecutive actions agree (iCEM, Pinneri et al. 2020, §3.1).
//!
//! Generated as Timmer & König (1995) do: Gaussian Fourier coefficients with amplitude `f^(−β/2)` at the
//! frequencies `k/n`, `k = 1 … n/2`, the zero frequency with the amplitude of `1/n`, transformed back to time,
//! then scaled so that every sample has
//! unit variance. The inverse transform is a direct sum, `O(n²)` multiply-adds with one single-precision sine and
//! cosine per frequency ([`crate::control::rng::sin_cos_turns`]), and each frequency's two coefficients come from one
//! Box–Muller pair ([`SplitMix64::normal_pair`]): no double-precision `libm` kernel, which a Cortex-M4F runs in
//! software. Exponents beyond ±[`MAX_BETA`] are refused by the callers (the car, iCEM); if the amplitudes still
//! overflow, the sequence falls back to white noise instead of NaN.
//!
//! ```
//! use pacoh_core::control::{noise::colored_noise, rng::SplitMix64};
//! let mut rng = SplitMix64::new(1);
//! let mut x = [0.0f32; 64];
//! colored_noise(2.0, &mut rng, &mut x);
//! let lag1: f32 = x.windows(2).map(|w| w[0] * w[1]).sum::<f32>() / x.iter().map(|v| v * v).sum::<f32>();
//! assert!(lag1 > 0.8); // neighbouring samples agree
//! ```

use crate::control::rng::SplitMix64;

/// Largest |β| the car and the planner accept (β = 2 is Brownian-like; iCEM's tables use at most 3.5).
pub const MAX_BETA: f32 = 4.0;

/// Fills `out` with one power-law noise sequence of exponent `beta` (unit variance per sample in
/// expectation). An empty or one-sample `out` gets white noise.
pub fn colored_noise(beta: f32, rng: &mut SplitMix64, out: &mut [f32]) {
    let n = out.len();
    if n < 2 {
        out.iter_mut().for_each(|v| *v = rng.normal());
        return;
    }
    let nf = n as f32;
    // The zero frequency gets the amplitude of the lowest one (as Timmer–König implementations do): without
    // it every sequence would average to exactly zero over its length, and a planner sampling around a mean
    // could never move that mean's average.
    // Real, so half the power of a complex bin: the periodogram stays continuous at f = 0.
    let dc =
        libm::powf(1.0 / nf, -beta / 2.0) * core::f32::consts::FRAC_1_SQRT_2 * rng.normal_pair().0;
    out.iter_mut().for_each(|v| *v = dc);
    let mut power = 0.5 * libm::powf(1.0 / nf, -beta);
    for k in 1..=n / 2 {
        let amp = libm::powf(k as f32 / nf, -beta / 2.0);
        let nyquist = 2 * k == n;
        let (za, zb) = rng.normal_pair();
        let a = amp * za;
        let b = if nyquist { 0.0 } else { amp * zb };
        power += amp * amp;
        // e^{iφt} by rotation: one sine and cosine per frequency instead of per sample (the rounding error
        // grows like t·ε, about 1e-5 after 256 samples: irrelevant for noise).
        let (rs, rc) = crate::control::rng::sin_cos_turns(k as f32 / nf);
        let (mut c, mut s) = (1.0f32, 0.0f32);
        for v in out.iter_mut() {
            *v += a * c + b * s;
            let c2 = c * rc - s * rs;
            s = s * rc + c * rs;
            c = c2;
        }
    }
    let scale = 1.0 / libm::sqrtf(power);
    if !(scale.is_finite() && scale > 0.0) || out.iter().any(|v| !v.is_finite()) {
        // An exponent so large that the amplitudes overflow: white noise rather than NaN or silence.
        out.iter_mut().for_each(|v| *v = rng.normal());
        return;
    }
    out.iter_mut().for_each(|v| *v *= scale);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Mean periodogram over many sequences, at the frequencies k/n.
    fn mean_periodogram(beta: f32, n: usize, reps: usize) -> Vec<f64> {
        let mut rng = SplitMix64::new(11);
        let mut x = vec![0.0f32; n];
        let mut p = vec![0.0f64; n / 2 + 1];
        for _ in 0..reps {
            colored_noise(beta, &mut rng, &mut x);
            for (k, pk) in p.iter_mut().enumerate() {
                let (mut re, mut im) = (0.0f64, 0.0f64);
                for (t, &v) in x.iter().enumerate() {
                    let ph = std::f64::consts::TAU * (k * t) as f64 / n as f64;
                    re += f64::from(v) * ph.cos();
                    im -= f64::from(v) * ph.sin();
                }
                *pk += (re * re + im * im) / reps as f64;
            }
        }
        p
    }

    /// Least-squares slope of log power against log frequency.
    fn slope(p: &[f64], n: usize) -> f64 {
        let pts: Vec<(f64, f64)> = (1..n / 2)
            .map(|k| ((k as f64 / n as f64).ln(), p[k].ln()))
            .collect();
        let mx = pts.iter().map(|p| p.0).sum::<f64>() / pts.len() as f64;
        let my = pts.iter().map(|p| p.1).sum::<f64>() / pts.len() as f64;
        let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
        let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
        sxy / sxx
    }

    #[test]
    fn spectrum_has_the_requested_exponent() {
        for beta in [0.0f32, 1.0, 2.0] {
            let p = mean_periodogram(beta, 64, 300);
            let s = slope(&p, 64);
            assert!((s + f64::from(beta)).abs() < 0.1, "β {beta}: slope {s}");
            // The zero frequency carries the power of the lowest one.
            assert!((p[0] / p[1]).ln().abs() < 0.4, "DC {} vs f1 {}", p[0], p[1]);
        }
    }

    #[test]
    fn unit_variance_per_sample() {
        let mut rng = SplitMix64::new(5);
        let mut x = vec![0.0f32; 50];
        let reps = 2000;
        let mut var = vec![0.0f64; 50];
        for _ in 0..reps {
            colored_noise(2.0, &mut rng, &mut x);
            for (v, &s) in var.iter_mut().zip(&x) {
                *v += f64::from(s * s) / f64::from(reps);
            }
        }
        let mean_var = var.iter().sum::<f64>() / 50.0;
        assert!((mean_var - 1.0).abs() < 0.05, "variance {mean_var}");
    }
}

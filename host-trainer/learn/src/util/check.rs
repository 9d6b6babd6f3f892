//! Range checks of configuration values: every count has one stated bound, checked before anything is
//! allocated, and every error names the key.

use anyhow::{Result, bail};

/// `v` is finite and above 0, or an error naming `what`.
pub fn positive(v: f64, what: &str) -> Result<()> {
    if !(v.is_finite() && v > 0.0) {
        bail!("{what} must be a positive number, got {v}");
    }
    Ok(())
}

/// Upper bound of every count in the configuration (particles, samples, batch sizes, layer widths): far above
/// any useful value, low enough that no product of counts overflows or exhausts memory before a step runs.
pub const MAX_COUNT: usize = 1 << 16;

/// `v` is between 1 and [`MAX_COUNT`], or an error naming `what`.
pub fn at_least_one(v: usize, what: &str) -> Result<()> {
    if v == 0 || v > MAX_COUNT {
        bail!("{what} must be between 1 and {MAX_COUNT}, got {v}");
    }
    Ok(())
}

/// `v` is finite, or an error naming `what`.
pub fn finite(v: f64, what: &str) -> Result<()> {
    if !v.is_finite() {
        bail!("{what} must be a finite number, got {v}");
    }
    Ok(())
}

/// Upper bound of every step count (SVGD and gradient steps): days of training, far from an overflow.
pub const MAX_STEPS: usize = 100_000_000;

/// `v` is between 1 and [`MAX_STEPS`], or an error naming `what`.
pub fn steps(v: usize, what: &str) -> Result<()> {
    if v == 0 || v > MAX_STEPS {
        bail!("{what} must be between 1 and {MAX_STEPS}, got {v}");
    }
    Ok(())
}

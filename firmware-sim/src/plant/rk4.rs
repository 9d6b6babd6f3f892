//! The classic fourth-order Runge–Kutta step, for autonomous ODEs `ẋ = f(x)` on fixed-size `f64` states
//! (the action is held constant over a control period, so the plants close over it).
//!
//! This is the textbook scheme (`k₂ = f(x + h/2·k₁)`, `k₃ = f(x + h/2·k₂)`, `k₄ = f(x + h·k₃)`), not the
//! reference RC-car simulator's variant, which accumulates the stages into one running state (its second
//! stage is evaluated at `x + h/2·k₁`, its third at `x + h/2·(k₁ + k₂)`, ...) and is no longer fourth
//! order. The test below checks the order: halving the step divides the error by about 2⁴ = 16.

/// `x + s·k`, component-wise.
fn axpy<const N: usize>(x: &[f64; N], s: f64, k: &[f64; N]) -> [f64; N] {
    core::array::from_fn(|i| x[i] + s * k[i])
}

/// One classic RK4 step of size `h` for `ẋ = f(x)` from `x`.
///
/// ```
/// use firmware_sim::plant::rk4::rk4_step;
/// // ẋ = −x from 1 over 0.1: e^−0.1 to within the method's local error O(h⁵).
/// let x = rk4_step(|x: &[f64; 1]| [-x[0]], &[1.0], 0.1);
/// assert!((x[0] - (-0.1f64).exp()).abs() < 1e-7);
/// ```
pub fn rk4_step<const N: usize>(
    f: impl Fn(&[f64; N]) -> [f64; N],
    x: &[f64; N],
    h: f64,
) -> [f64; N] {
    let k1 = f(x);
    let k2 = f(&axpy(x, 0.5 * h, &k1));
    let k3 = f(&axpy(x, 0.5 * h, &k2));
    let k4 = f(&axpy(x, h, &k3));
    core::array::from_fn(|i| x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
}

/// `substeps` RK4 steps of size `dt / substeps` from `x`: integrates `ẋ = f(x)` over `dt`.
pub fn rk4<const N: usize>(
    f: impl Fn(&[f64; N]) -> [f64; N],
    x: &[f64; N],
    dt: f64,
    substeps: usize,
) -> [f64; N] {
    let n = substeps.max(1);
    let h = dt / n as f64;
    (0..n).fold(*x, |x, _| rk4_step(&f, &x, h))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Harmonic oscillator ẍ = −x: exact solution (cos t, −sin t) from (1, 0).
    fn oscillator(x: &[f64; 2]) -> [f64; 2] {
        [x[1], -x[0]]
    }

    fn error_at(t: f64, steps: usize) -> f64 {
        let x = rk4(oscillator, &[1.0, 0.0], t, steps);
        ((x[0] - t.cos()).powi(2) + (x[1] + t.sin()).powi(2)).sqrt()
    }

    #[test]
    fn fourth_order_convergence() {
        // Global error at t = 2 with h = 0.2, 0.1, 0.05: each halving divides it by ≈ 2⁴.
        let e: Vec<f64> = [10, 20, 40].iter().map(|&n| error_at(2.0, n)).collect();
        for w in e.windows(2) {
            let ratio = w[0] / w[1];
            assert!((15.0..17.0).contains(&ratio), "error ratio {ratio} ({e:?})");
        }
        // A first- or second-order scheme would give 2 or 4; the absolute error is also tiny.
        assert!(e[2] < 1e-6, "{e:?}");
    }

    #[test]
    fn nonlinear_convergence() {
        // ẋ = x²  from 1: x(t) = 1/(1 − t); at t = 0.5 the exact value is 2.
        let err = |n| (rk4(|x: &[f64; 1]| [x[0] * x[0]], &[1.0], 0.5, n)[0] - 2.0).abs();
        let ratio = err(20) / err(40);
        assert!((14.0..18.0).contains(&ratio), "error ratio {ratio}");
    }

    #[test]
    fn zero_substeps_means_one() {
        assert_eq!(
            rk4(oscillator, &[1.0, 0.0], 0.1, 0),
            rk4(oscillator, &[1.0, 0.0], 0.1, 1)
        );
    }
}

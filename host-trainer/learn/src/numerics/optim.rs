//! Adam, the optimiser of every learner here (on the SVGD particles, as in the reference).

use serde::{Deserialize, Serialize};

/// Adam's hyperparameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamConfig {
    /// Step size.
    pub lr: f64,
    /// Decay of the first-moment average.
    pub beta1: f64,
    /// Decay of the second-moment average.
    pub beta2: f64,
    /// Added to the root of the second moment.
    pub eps: f64,
}

impl AdamConfig {
    /// Adam with step size `lr` and the reference's (Keras') β₁ = 0.9, β₂ = 0.999, ε = 1e-7.
    pub fn with_lr(lr: f64) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-7,
        }
    }
}

/// The floating-point types Adam runs in: f32 for the networks, f64 for the Gaussian processes.
pub trait AdamFloat:
    Copy
    + std::fmt::Debug
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Div<Output = Self>
    + std::ops::AddAssign
{
    /// The value of `v` in this type (rounded for f32).
    fn of(v: f64) -> Self;
    /// The square root.
    fn sqrt(self) -> Self;
}

impl AdamFloat for f32 {
    fn of(v: f64) -> Self {
        v as f32
    }
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
}

impl AdamFloat for f64 {
    fn of(v: f64) -> Self {
        v
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
}

/// Adam's state for one flat parameter vector of `T`s (f32 unless named).
#[derive(Clone, Debug)]
pub struct Adam<T: AdamFloat = f32> {
    cfg: AdamConfig,
    m: Vec<T>,
    v: Vec<T>,
    t: i32,
}

impl<T: AdamFloat> Adam<T> {
    /// Fresh state for `n` parameters.
    pub fn new(cfg: AdamConfig, n: usize) -> Self {
        Self {
            cfg,
            m: vec![T::of(0.0); n],
            v: vec![T::of(0.0); n],
            t: 0,
        }
    }

    /// One step that **ascends** along `direction` (a gradient of something to maximise, or an SVGD
    /// direction), in Keras' form (the reference's optimiser): `x += lr·√(1−β₂ᵗ)/(1−β₁ᵗ) · m / (√v + ε)`.
    pub fn ascend(&mut self, x: &mut [T], direction: &[T]) {
        assert_eq!(x.len(), self.m.len(), "Adam: parameter count changed");
        assert_eq!(direction.len(), self.m.len(), "Adam: direction length");
        let (step, m, v) = self.begin_step();
        step.apply(x, direction, m, v);
    }

    /// Starts one step without applying it: the step's constants and the two moment vectors, so that a
    /// caller can apply the step part by part ([`AdamStep::apply`] on matching slices of `x`, the
    /// direction and both moments), for example each part right after its direction is computed. Applied
    /// to every coordinate once, it is exactly [`Adam::ascend`].
    pub fn begin_step(&mut self) -> (AdamStep<T>, &mut [T], &mut [T]) {
        self.t += 1;
        let c = &self.cfg;
        // bias corrections folded into the step size, in T so that the loop vectorises
        let bc1 = 1.0 - c.beta1.powi(self.t);
        let bc2 = 1.0 - c.beta2.powi(self.t);
        let step = AdamStep {
            step: T::of(c.lr * bc2.sqrt() / bc1),
            eps: T::of(c.eps),
            b1: T::of(c.beta1),
            b2: T::of(c.beta2),
        };
        (step, &mut self.m, &mut self.v)
    }
}

/// One Adam step's constants (from [`Adam::begin_step`]), to apply to a part of the parameters.
#[derive(Clone, Copy, Debug)]
pub struct AdamStep<T: AdamFloat = f32> {
    step: T,
    eps: T,
    b1: T,
    b2: T,
}

impl<T: AdamFloat> AdamStep<T> {
    /// Updates the moments `m`, `v` and the parameters `x` of one part along `direction` (all four the
    /// same length: the same coordinates of the parameters, the direction and the moments).
    pub fn apply(&self, x: &mut [T], direction: &[T], m: &mut [T], v: &mut [T]) {
        assert!(
            direction.len() == x.len() && m.len() == x.len() && v.len() == x.len(),
            "Adam: part lengths"
        );
        let Self { step, eps, b1, b2 } = *self;
        let one = T::of(1.0);
        for (((xi, &g), m), v) in x.iter_mut().zip(direction).zip(m).zip(v) {
            *m = b1 * *m + (one - b1) * g;
            *v = b2 * *v + (one - b2) * g * g;
            *xi += step * *m / (v.sqrt() + eps);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adam_climbs_a_concave_quadratic_to_its_top() {
        // maximise −Σ (x − c)²
        let c = [1.5f32, -2.0, 0.25];
        let mut x = [0.0f32; 3];
        let mut adam = Adam::new(AdamConfig::with_lr(0.05), 3);
        for _ in 0..2000 {
            let g: Vec<f32> = x.iter().zip(&c).map(|(&a, &b)| -2.0 * (a - b)).collect();
            adam.ascend(&mut x, &g);
        }
        for (a, b) in x.iter().zip(&c) {
            assert!((a - b).abs() < 1e-3, "{a} vs {b}");
        }
    }

    #[test]
    fn the_first_step_has_length_lr_in_every_coordinate() {
        let mut x = [0.0f32; 2];
        let mut adam = Adam::new(AdamConfig::with_lr(0.01), 2);
        adam.ascend(&mut x, &[3.0, -1e-3]);
        assert!(
            (x[0] - 0.01).abs() < 1e-6 && (x[1] + 0.01).abs() < 1e-4,
            "{x:?}"
        );
    }
}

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

/// Adam's state for one flat parameter vector.
#[derive(Clone, Debug)]
pub struct Adam {
    cfg: AdamConfig,
    m: Vec<f32>,
    v: Vec<f32>,
    t: i32,
}

impl Adam {
    /// Fresh state for `n` parameters.
    pub fn new(cfg: AdamConfig, n: usize) -> Self {
        Self {
            cfg,
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
        }
    }

    /// One step that **ascends** along `direction` (a gradient of something to maximise, or an SVGD
    /// direction), in Keras' form (the reference's optimiser): `x += lr·√(1−β₂ᵗ)/(1−β₁ᵗ) · m / (√v + ε)`.
    pub fn ascend(&mut self, x: &mut [f32], direction: &[f32]) {
        assert_eq!(x.len(), self.m.len(), "Adam: parameter count changed");
        assert_eq!(direction.len(), self.m.len(), "Adam: direction length");
        let (step, m, v) = self.begin_step();
        step.apply(x, direction, m, v);
    }

    /// Starts one step without applying it: the step's constants and the two moment vectors, so that a
    /// caller can apply the step part by part ([`AdamStep::apply`] on matching slices of `x`, the
    /// direction and both moments), for example each part right after its direction is computed. Applied
    /// to every coordinate once, it is exactly [`Adam::ascend`].
    pub fn begin_step(&mut self) -> (AdamStep, &mut [f32], &mut [f32]) {
        self.t += 1;
        let c = &self.cfg;
        // bias corrections folded into the step size, in f32 so that the loop vectorises
        let bc1 = 1.0 - c.beta1.powi(self.t);
        let bc2 = 1.0 - c.beta2.powi(self.t);
        let step = AdamStep {
            step: (c.lr * bc2.sqrt() / bc1) as f32,
            eps: c.eps as f32,
            b1: c.beta1 as f32,
            b2: c.beta2 as f32,
        };
        (step, &mut self.m, &mut self.v)
    }
}

/// One Adam step's constants (from [`Adam::begin_step`]), to apply to a part of the parameters.
#[derive(Clone, Copy, Debug)]
pub struct AdamStep {
    step: f32,
    eps: f32,
    b1: f32,
    b2: f32,
}

impl AdamStep {
    /// Updates the moments `m`, `v` and the parameters `x` of one part along `direction` (all four the
    /// same length: the same coordinates of the parameters, the direction and the moments).
    pub fn apply(&self, x: &mut [f32], direction: &[f32], m: &mut [f32], v: &mut [f32]) {
        assert!(
            direction.len() == x.len() && m.len() == x.len() && v.len() == x.len(),
            "Adam: part lengths"
        );
        let Self { step, eps, b1, b2 } = *self;
        for (((xi, &g), m), v) in x.iter_mut().zip(direction).zip(m).zip(v) {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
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

//! The Bayesian-network ensemble: P particles (K·L posterior networks), predictive mean and epistemic std.
//!
//! Following the PACOH-RL paper ("Data-Efficient Task Generalization via Probabilistic Model-based Meta
//! Reinforcement Learning", Bhardwaj et al., 2024, §III), the predictive mean is the mean of the particles'
//! predictions and the epistemic variance is their mean squared deviation from it (population variance, divided by P, not P − 1),
//! computed per output in data units. When the image carries an aleatoric section (the learned likelihood std
//! of each particle, in normalised output units), the aleatoric std of an output is
//! `output_std · sqrt(mean_p σ_p²)`.
//!
//! For a delta-state model ([`Target::Delta`]) the first `OUT` inputs are the state and each particle
//! predicts the change; the returned mean is `state + mean change` (the std is unaffected by the shift).
//!
//! Sizes are checked once, by [`Ensemble::new`] (or `Ensemble::from_image`, which calls it): the weights
//! are exactly `P` networks' parameters, the aleatoric section `P × OUT` values, a delta-state model has
//! more inputs than outputs; anything else is a typed [`LayoutError`]. [`Ensemble::predict`] then cannot
//! fail and never panics.

use crate::model::arch::{Activation, Arch, Target};
use crate::model::mlp::{LayoutError, MlpParams, MlpScratch};
use crate::model::norm::Normalizer;
use crate::model::weights::F32Slice;

/// An ensemble `IN → H (×D) → OUT` of `P` particles, weights read in place (from an image:
/// `Ensemble::from_image`).
#[derive(Clone, Copy, Debug)]
pub struct Ensemble<
    'a,
    const IN: usize,
    const OUT: usize,
    const H: usize,
    const D: usize,
    const P: usize,
> {
    weights: F32Slice<'a>,
    aleatoric: Option<F32Slice<'a>>,
    activation: Activation,
    target: Target,
    norm: Normalizer<IN, OUT>,
}

/// Caller-provided working memory of [`Ensemble::predict`].
#[derive(Clone, Debug)]
pub struct EnsembleScratch<const IN: usize, const OUT: usize, const H: usize, const P: usize> {
    z: [f32; IN],
    mlp: MlpScratch<H>,
    /// Each particle's prediction in data units (the change of the state for delta models), filled by the
    /// last [`Ensemble::predict`] call; trajectory samplers (PETS-style) read it.
    pub particles: [[f32; OUT]; P],
}

impl<const IN: usize, const OUT: usize, const H: usize, const P: usize> Default
    for EnsembleScratch<IN, OUT, H, P>
{
    fn default() -> Self {
        Self::new()
    }
}

impl<const IN: usize, const OUT: usize, const H: usize, const P: usize>
    EnsembleScratch<IN, OUT, H, P>
{
    /// Zeroed buffers.
    pub const fn new() -> Self {
        Self {
            z: [0.0; IN],
            mlp: MlpScratch::new(),
            particles: [[0.0; OUT]; P],
        }
    }
}

/// The ensemble's prediction for one input.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prediction<const OUT: usize> {
    /// Predictive mean per output (the next state for delta-state models).
    pub mean: [f32; OUT],
    /// Epistemic standard deviation per output: spread of the particles' predictions.
    pub epistemic_std: [f32; OUT],
    /// Aleatoric standard deviation per output, if the image carries one.
    pub aleatoric_std: Option<[f32; OUT]>,
}

impl<const OUT: usize> Default for Prediction<OUT> {
    fn default() -> Self {
        Self {
            mean: [0.0; OUT],
            epistemic_std: [0.0; OUT],
            aleatoric_std: None,
        }
    }
}

impl<'a, const IN: usize, const OUT: usize, const H: usize, const D: usize, const P: usize>
    Ensemble<'a, IN, OUT, H, D, P>
{
    /// The architecture this type is compiled for, with the given activation and target.
    pub const fn arch(activation: Activation, target: Target) -> Arch {
        Arch {
            input_dim: IN as u16,
            output_dim: OUT as u16,
            width: H as u16,
            depth: D as u8,
            activation,
            particles: P as u16,
            target,
        }
    }

    /// An ensemble over `weights` (the `P` particles' parameters back to back, each laid out as in
    /// [`crate::model::mlp`]) and, if given, the particles' aleatoric std (`P × OUT` values, normalised
    /// units); [`LayoutError`] if a length is not the compiled one, or if a delta-state model has no more
    /// inputs than outputs.
    pub fn new(
        weights: F32Slice<'a>,
        aleatoric_std: Option<F32Slice<'a>>,
        activation: Activation,
        target: Target,
        norm: Normalizer<IN, OUT>,
    ) -> Result<Self, LayoutError> {
        let params = P * MlpParams::<IN, H, D, OUT>::LEN;
        if weights.len() != params {
            return Err(LayoutError::Params {
                expected: params,
                found: weights.len(),
            });
        }
        if target == Target::Delta && IN <= OUT {
            return Err(LayoutError::StateInputs {
                inputs: IN,
                outputs: OUT,
            });
        }
        if let Some(found) = aleatoric_std.map(|a| a.len()).filter(|&n| n != P * OUT) {
            return Err(LayoutError::AleatoricStd {
                expected: P * OUT,
                found,
            });
        }
        Ok(Self {
            weights,
            aleatoric: aleatoric_std,
            activation,
            target,
            norm,
        })
    }

    /// The particles' networks, in order: exactly `P` (the length is checked by [`Ensemble::new`]).
    fn particles(
        &self,
    ) -> impl Iterator<Item = MlpParams<'a, IN, H, D, OUT>> + use<'a, IN, OUT, H, D, P> {
        let mut rest = self.weights;
        core::iter::from_fn(move || {
            let (net, tail) = MlpParams::take(rest)?;
            rest = tail;
            Some(net)
        })
    }

    /// Predicts mean, epistemic std and (if present) aleatoric std for `input` (data units).
    pub fn predict(
        &self,
        input: &[f32; IN],
        scratch: &mut EnsembleScratch<IN, OUT, H, P>,
        out: &mut Prediction<OUT>,
    ) {
        self.norm.normalize_input(input, &mut scratch.z);
        for (y, net) in scratch.particles.iter_mut().zip(self.particles()) {
            net.forward(self.activation, &scratch.z, &mut scratch.mlp, y);
            self.norm.denormalize_output(y);
        }
        let inv_p = 1.0 / P as f32;
        // A delta-state model has more inputs than outputs (checked by `new`): `state` is its first OUT inputs.
        let state = input.iter().copied().chain(core::iter::repeat(0.0));
        let outputs = out.mean.iter_mut().zip(out.epistemic_std.iter_mut());
        for (o, ((m, s), x)) in outputs.zip(state).enumerate() {
            let column = || {
                scratch
                    .particles
                    .iter()
                    .filter_map(move |y| y.get(o).copied())
            };
            let mean = column().sum::<f32>() * inv_p;
            let var = column().map(|v| (v - mean) * (v - mean)).sum::<f32>() * inv_p;
            let shift = match self.target {
                Target::Delta => x,
                Target::Absolute => 0.0,
            };
            *m = shift + mean;
            *s = libm::sqrtf(var);
        }
        out.aleatoric_std = self.aleatoric.map(|sig| {
            let mut a = [0.0f32; OUT];
            for particle in sig.chunks(OUT) {
                let mut p = [0.0f32; OUT];
                particle.copy_into(&mut p);
                for (acc, s) in a.iter_mut().zip(p) {
                    *acc += s * s;
                }
            }
            for (acc, scale) in a.iter_mut().zip(self.norm.output_std()) {
                *acc = scale * libm::sqrtf(*acc * inv_p);
            }
            a
        });
    }
}

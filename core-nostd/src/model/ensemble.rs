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
use crate::model::block::{MlpBlockScratch, transpose_in};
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

/// Caller-provided working memory of [`Ensemble::predict_block`] for blocks of `B` inputs.
#[derive(Clone, Debug)]
pub struct EnsembleBlockScratch<
    const IN: usize,
    const OUT: usize,
    const H: usize,
    const P: usize,
    const B: usize,
> {
    zt: [[f32; B]; IN],
    mlp: MlpBlockScratch<H, B>,
    yt: [[f32; B]; OUT],
    /// Each member's particles' predictions in data units, filled by the last [`Ensemble::predict_block`]
    /// call.
    pub particles: [[[f32; OUT]; P]; B],
}

impl<const IN: usize, const OUT: usize, const H: usize, const P: usize, const B: usize> Default
    for EnsembleBlockScratch<IN, OUT, H, P, B>
{
    fn default() -> Self {
        Self::new()
    }
}

impl<const IN: usize, const OUT: usize, const H: usize, const P: usize, const B: usize>
    EnsembleBlockScratch<IN, OUT, H, P, B>
{
    /// Zeroed buffers.
    pub const fn new() -> Self {
        Self {
            zt: [[0.0; B]; IN],
            mlp: MlpBlockScratch::new(),
            yt: [[0.0; B]; OUT],
            particles: [[[0.0; OUT]; P]; B],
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
        summarise(
            self.target,
            self.aleatoric,
            &self.norm,
            input,
            &scratch.particles,
            out,
        );
    }

    /// [`Ensemble::predict`] for `B` inputs at once (each particle's weights loaded once for the block,
    /// [`crate::model::block`]): `out[b]` for `inputs[b]`, bit for bit what `predict` gives for it.
    pub fn predict_block<const B: usize>(
        &self,
        inputs: &[[f32; IN]; B],
        scratch: &mut EnsembleBlockScratch<IN, OUT, H, P, B>,
        out: &mut [Prediction<OUT>; B],
    ) {
        let mut z = [[0.0f32; IN]; B];
        for (zb, x) in z.iter_mut().zip(inputs) {
            self.norm.normalize_input(x, zb);
        }
        transpose_in(&z, &mut scratch.zt);
        for (p, net) in self.particles().enumerate() {
            net.forward_block_t(
                self.activation,
                &scratch.zt,
                &mut scratch.mlp,
                &mut scratch.yt,
            );
            for (member, particles) in scratch.particles.iter_mut().enumerate() {
                let Some(y) = particles.get_mut(p) else {
                    continue;
                };
                for (d, col) in y.iter_mut().zip(&scratch.yt) {
                    if let Some(&v) = col.get(member) {
                        *d = v;
                    }
                }
                self.norm.denormalize_output(y);
            }
        }
        for ((o, x), particles) in out.iter_mut().zip(inputs).zip(&scratch.particles) {
            summarise(self.target, self.aleatoric, &self.norm, x, particles, o);
        }
    }
}

/// Mean, epistemic and aleatoric std of one input from its particles' predictions (data units): the
/// summary every ensemble gives (this module's and the integer one of [`crate::model::quant`]).
pub(crate) fn summarise<const IN: usize, const OUT: usize, const P: usize>(
    target: Target,
    aleatoric: Option<F32Slice<'_>>,
    norm: &Normalizer<IN, OUT>,
    input: &[f32; IN],
    particles: &[[f32; OUT]; P],
    out: &mut Prediction<OUT>,
) {
    let inv_p = 1.0 / P as f32;
    // A delta-state model has more inputs than outputs (checked by `new`): `state` is its first OUT inputs.
    let state = input.iter().copied().chain(core::iter::repeat(0.0));
    let outputs = out.mean.iter_mut().zip(out.epistemic_std.iter_mut());
    for (o, ((m, s), x)) in outputs.zip(state).enumerate() {
        let column = || particles.iter().filter_map(move |y| y.get(o).copied());
        let mean = column().sum::<f32>() * inv_p;
        let var = column().map(|v| (v - mean) * (v - mean)).sum::<f32>() * inv_p;
        let shift = match target {
            Target::Delta => x,
            Target::Absolute => 0.0,
        };
        *m = shift + mean;
        *s = libm::sqrtf(var);
    }
    out.aleatoric_std = aleatoric.map(|sig| {
        let mut a = [0.0f32; OUT];
        for particle in sig.chunks(OUT) {
            let mut p = [0.0f32; OUT];
            particle.copy_into(&mut p);
            for (acc, s) in a.iter_mut().zip(p) {
                *acc += s * s;
            }
        }
        for (acc, scale) in a.iter_mut().zip(norm.output_std()) {
            *acc = scale * libm::sqrtf(*acc * inv_p);
        }
        a
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::norm::NormStats;
    use crate::model::testing::xorshift_bytes;

    /// The car's shape (8 → 2×32 → 6, 9 particles), delta-state, with standardisation and aleatoric stds:
    /// every member of a block equals its one-input prediction bit for bit, on aligned and unaligned weights.
    fn block_equals_one_by_one<const B: usize>(activation: Activation, offset: usize) {
        type Car<'a> = Ensemble<'a, 8, 6, 32, 2, 9>;
        let w = xorshift_bytes(
            9 * MlpParams::<8, 32, 2, 6>::LEN,
            11 + B as u32,
            1.0,
            offset,
        );
        let sig = xorshift_bytes(9 * 6, 5, 1.0, offset);
        let stats = NormStats::from_slices(
            &[0.1, -0.2, 0.0, 0.5, 0.3, -0.1, 0.0, 0.2],
            &[1.5, 0.7, 2.0, 1.0, 0.9, 1.1, 0.5, 0.8],
            &[0.01, -0.02, 0.0, 0.05, 0.0, 0.1],
            &[0.2, 0.3, 0.1, 0.4, 0.25, 0.15],
        )
        .unwrap();
        let norm = Normalizer::new(&stats).unwrap();
        let ens = Car::new(
            F32Slice::new(&w[offset..]),
            Some(F32Slice::new(&sig[offset..])),
            activation,
            Target::Delta,
            norm,
        )
        .unwrap();
        let inputs: [[f32; 8]; B] = core::array::from_fn(|b| {
            core::array::from_fn(|j| ((b * 5 + j * 3) % 13) as f32 * 0.41 - 2.3)
        });
        let mut out = [Prediction::default(); B];
        ens.predict_block(&inputs, &mut EnsembleBlockScratch::new(), &mut out);
        for (x, got) in inputs.iter().zip(&out) {
            let mut want = Prediction::default();
            ens.predict(x, &mut EnsembleScratch::new(), &mut want);
            assert_eq!(want.mean.map(f32::to_bits), got.mean.map(f32::to_bits));
            assert_eq!(
                want.epistemic_std.map(f32::to_bits),
                got.epistemic_std.map(f32::to_bits)
            );
            assert_eq!(
                want.aleatoric_std.map(|a| a.map(f32::to_bits)),
                got.aleatoric_std.map(|a| a.map(f32::to_bits))
            );
            assert!(want.epistemic_std.iter().all(|s| *s > 0.0));
        }
    }

    #[test]
    fn block_predictions_equal_one_input_predictions_bit_for_bit() {
        for activation in [Activation::Relu, Activation::Tanh] {
            for offset in [0, 2] {
                block_equals_one_by_one::<1>(activation, offset);
                block_equals_one_by_one::<2>(activation, offset);
                block_equals_one_by_one::<3>(activation, offset);
                block_equals_one_by_one::<4>(activation, offset);
            }
        }
    }
}

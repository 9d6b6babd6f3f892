//! The SAC actor at deployment: the deterministic action `mid + half·tanh(μ(z))` of a model image's actor
//! section (seed 1 §IV "Model-based control": the policy trained on the learned model runs on the car instead
//! of the planner).
//!
//! `z` is the observation standardised by the state part of the image's input normalisation
//! (`z = (obs − input_mean) / input_std`, the first `S` inputs of the dynamics model), `μ` the actor network
//! (the mean head of SAC's Gaussian policy; the log-std head is not needed at deployment and is not exported),
//! and `mid = (high + low)/2`, `half = (high − low)/2` the action bounds of the section. `tanh` is
//! [`crate::math::tanh`] (plain `f32` arithmetic), so the host's and the Cortex-M's actions agree bit for bit.

use crate::arch::Activation;
use crate::error::ImageError;
use crate::image::{ActorArch, ModelImage};
use crate::mlp::{MlpScratch, mlp_forward};
use crate::weights::F32Slice;

/// A deterministic actor `S → H (×D) → A`, weights read in place from an image.
#[derive(Clone, Copy, Debug)]
pub struct Actor<'a, const S: usize, const H: usize, const D: usize, const A: usize> {
    weights: F32Slice<'a>,
    activation: Activation,
    in_mean: [f32; S],
    in_std: [f32; S],
    mid: [f32; A],
    half: [f32; A],
}

impl<'a, const S: usize, const H: usize, const D: usize, const A: usize> Actor<'a, S, H, D, A> {
    /// The actor architecture this type is compiled for, with the given activation.
    pub const fn arch(activation: Activation) -> ActorArch {
        ActorArch {
            state_dim: S as u16,
            action_dim: A as u16,
            width: H as u16,
            depth: D as u8,
            activation,
        }
    }

    /// Binds the actor of a validated image to this compiled architecture: [`ImageError::MissingSection`] if the
    /// image has no actor, [`ImageError::InvalidActor`] if its sizes are not the compiled ones.
    pub fn from_image(image: &ModelImage<'a>) -> Result<Self, ImageError> {
        let view = image.actor().ok_or(ImageError::MissingSection {
            kind: crate::image::SECTION_ACTOR,
        })?;
        if view.arch != Self::arch(view.arch.activation) {
            return Err(ImageError::InvalidActor);
        }
        let norm = image.norm();
        let mut in_mean = [0.0f32; S];
        let mut in_std = [1.0f32; S];
        for (i, (m, s)) in in_mean.iter_mut().zip(in_std.iter_mut()).enumerate() {
            *m = norm
                .input_mean
                .get(i)
                .copied()
                .ok_or(ImageError::SizeMismatch)?;
            *s = norm
                .input_std
                .get(i)
                .copied()
                .ok_or(ImageError::SizeMismatch)?;
        }
        let mut mid = [0.0f32; A];
        let mut half = [0.0f32; A];
        for ((m, h), (l, u)) in mid
            .iter_mut()
            .zip(half.iter_mut())
            .zip(view.low.iter().zip(view.high.iter()))
        {
            (*m, *h) = bounds_to_mid_half(l, u);
        }
        Ok(Self {
            weights: view.weights,
            activation: view.arch.activation,
            in_mean,
            in_std,
            mid,
            half,
        })
    }

    /// The deterministic action for observation `obs` (data units) into `action`.
    pub fn act(&self, obs: &[f32; S], scratch: &mut ActorScratch<S, H, A>, action: &mut [f32; A]) {
        for (((z, &x), &m), &s) in scratch
            .z
            .iter_mut()
            .zip(obs)
            .zip(&self.in_mean)
            .zip(&self.in_std)
        {
            *z = (x - m) / s;
        }
        if !mlp_forward::<S, H, D, A>(
            self.weights,
            self.activation,
            &scratch.z,
            &mut scratch.mlp,
            &mut scratch.u,
        ) {
            // sizes are checked in `from_image`; a safe action if they were not
            action.copy_from_slice(&self.mid);
            return;
        }
        for (((a, &u), &m), &h) in action
            .iter_mut()
            .zip(&scratch.u)
            .zip(&self.mid)
            .zip(&self.half)
        {
            *a = squash(u, m, h);
        }
    }
}

/// `(mid, half)` of the bounds `[low, high]` (shared with the host, which computes the same action).
pub fn bounds_to_mid_half(low: f32, high: f32) -> (f32, f32) {
    (0.5 * (high + low), 0.5 * (high - low))
}

/// The squashed action `mid + half·tanh(u)` (shared with the host).
#[inline]
pub fn squash(u: f32, mid: f32, half: f32) -> f32 {
    mid + half * crate::math::tanh(u)
}

/// Caller-provided working memory of [`Actor::act`].
#[derive(Clone, Debug)]
pub struct ActorScratch<const S: usize, const H: usize, const A: usize> {
    z: [f32; S],
    u: [f32; A],
    mlp: MlpScratch<H>,
}

impl<const S: usize, const H: usize, const A: usize> Default for ActorScratch<S, H, A> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const S: usize, const H: usize, const A: usize> ActorScratch<S, H, A> {
    /// Zeroed buffers.
    pub const fn new() -> Self {
        Self {
            z: [0.0; S],
            u: [0.0; A],
            mlp: MlpScratch::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arch::{Arch, Target};
    use crate::image::{ActorContents, ImageContents};
    use crate::mlp::{mlp_params, weight_index};
    use crate::norm::NormStats;

    const MODEL: Arch = Arch {
        input_dim: 3,
        output_dim: 2,
        width: 4,
        depth: 1,
        activation: Activation::Relu,
        particles: 1,
        target: Target::Delta,
    };

    fn image(actor_arch: &ActorArch, weights: &[f32], low: &[f32], high: &[f32]) -> Vec<u8> {
        let norm =
            NormStats::from_slices(&[1.0, -2.0, 0.0], &[2.0, 0.5, 1.0], &[0.0; 2], &[1.0; 2])
                .unwrap();
        let model = vec![0.1f32; MODEL.params_per_particle()];
        let c = ImageContents {
            arch: &MODEL,
            norm: &norm,
            weights: &model,
            aleatoric_std: None,
            actor: Some(ActorContents {
                arch: actor_arch,
                weights,
                low,
                high,
            }),
        };
        let mut out = vec![0u8; c.encoded_len().unwrap()];
        c.encode(&mut out).unwrap();
        out
    }

    #[test]
    fn action_is_the_squashed_network_mean_on_standardised_observations() {
        // 2 → 3 (tanh) → 1, weights by hand
        type A1<'a> = Actor<'a, 2, 3, 1, 1>;
        let arch = A1::arch(Activation::Tanh);
        assert_eq!(arch.params(), mlp_params(2, 3, 1, 1));
        let w1 = [[0.5f32, -1.0], [0.25, 0.75], [-0.5, 0.1]]; // rows: hidden units
        let b1 = [0.1f32, -0.2, 0.3];
        let w2 = [1.5f32, -0.5, 2.0];
        let b2 = 0.05f32;
        let mut p = vec![0.0f32; arch.params()];
        for (r, row) in w1.iter().enumerate() {
            for (c, &v) in row.iter().enumerate() {
                p[weight_index(2, 3, r, c)] = v;
            }
        }
        p[6..9].copy_from_slice(&b1);
        p[9..12].copy_from_slice(&w2);
        p[12] = b2;
        let bytes = image(&arch, &p, &[-2.0], &[4.0]);
        let img = ModelImage::parse(&bytes).unwrap();
        assert_eq!(img.version(), 2);
        let actor = A1::from_image(&img).unwrap();
        let obs = [3.0f32, -1.0];
        let z = [(3.0 - 1.0) / 2.0, (-1.0 + 2.0) / 0.5]; // 1.0, 2.0
        let h: Vec<f64> = (0..3)
            .map(|r| (b1[r] as f64 + w1[r][0] as f64 * z[0] + w1[r][1] as f64 * z[1]).tanh())
            .collect();
        let u = b2 as f64 + (0..3).map(|r| w2[r] as f64 * h[r]).sum::<f64>();
        let want = 1.0 + 3.0 * u.tanh();
        let mut a = [0.0f32; 1];
        actor.act(&obs, &mut ActorScratch::new(), &mut a);
        assert!((a[0] as f64 - want).abs() < 1e-5, "{} vs {want}", a[0]);
    }

    #[test]
    fn actions_stay_within_the_bounds_for_huge_outputs() {
        type A1<'a> = Actor<'a, 2, 4, 2, 1>;
        let arch = A1::arch(Activation::Relu);
        let p = vec![1.0e3f32; arch.params()];
        let bytes = image(&arch, &p, &[-0.3], &[0.7]);
        let img = ModelImage::parse(&bytes).unwrap();
        let actor = A1::from_image(&img).unwrap();
        for obs in [[1e6f32, 1e6], [-1e6, 1e6], [0.0, 0.0]] {
            let mut a = [0.0f32; 1];
            actor.act(&obs, &mut ActorScratch::new(), &mut a);
            assert!((-0.3..=0.7).contains(&a[0]), "{a:?}");
        }
    }

    #[test]
    fn other_compiled_sizes_and_images_without_actor_are_refused() {
        let arch = Actor::<'_, 2, 4, 1, 1>::arch(Activation::Relu);
        let bytes = image(&arch, &vec![0.0; arch.params()], &[-1.0], &[1.0]);
        let img = ModelImage::parse(&bytes).unwrap();
        assert_eq!(
            Actor::<'_, 2, 8, 1, 1>::from_image(&img).err(),
            Some(ImageError::InvalidActor)
        );
        assert_eq!(
            Actor::<'_, 2, 4, 2, 1>::from_image(&img).err(),
            Some(ImageError::InvalidActor)
        );
        let norm = NormStats::identity(3, 2);
        let model = vec![0.1f32; MODEL.params_per_particle()];
        let c = ImageContents {
            arch: &MODEL,
            norm: &norm,
            weights: &model,
            aleatoric_std: None,
            actor: None,
        };
        let mut out = vec![0u8; c.encoded_len().unwrap()];
        c.encode(&mut out).unwrap();
        let img = ModelImage::parse(&out).unwrap();
        assert_eq!(img.version(), 1);
        assert_eq!(
            Actor::<'_, 2, 4, 1, 1>::from_image(&img).err(),
            Some(ImageError::MissingSection {
                kind: crate::image::SECTION_ACTOR
            })
        );
    }
}

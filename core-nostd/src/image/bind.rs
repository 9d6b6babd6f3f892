//! Building the model layer's networks from a decoded image: the image layer's side of
//! [`Ensemble::new`], [`QuantEnsemble::new`] and [`Actor::new`].
//!
//! [`ModelImage::parse`] has already checked every size against the image's own architecture; binding
//! checks that this architecture is the one the caller's types are compiled for.

use crate::image::error::ImageError;
use crate::image::format::{ModelImage, SECTION_ACTOR, SECTION_QUANT};
use crate::model::actor::Actor;
use crate::model::ensemble::Ensemble;
use crate::model::norm::Normalizer;
use crate::model::quant::QuantEnsemble;

impl<'a, const IN: usize, const OUT: usize, const H: usize, const D: usize, const P: usize>
    Ensemble<'a, IN, OUT, H, D, P>
{
    /// Binds a validated image to this compiled architecture.
    ///
    /// Returns [`ImageError::ArchMismatch`] if the image's sizes (dimensions, width, depth, particles) are not
    /// the compiled ones; the activation and target are taken from the image.
    pub fn from_image(image: &ModelImage<'a>) -> Result<Self, ImageError> {
        let found = *image.arch();
        let expected = Self::arch(found.activation, found.target);
        if found != expected {
            return Err(ImageError::ArchMismatch { expected, found });
        }
        let norm = Normalizer::new(image.norm()).ok_or(ImageError::SizeMismatch)?;
        Self::new(
            image.ensemble_weights(),
            image.aleatoric_std(),
            found.activation,
            found.target,
            norm,
        )
        .map_err(|_| ImageError::SizeMismatch)
    }
}

impl<'a, const IN: usize, const OUT: usize, const H: usize, const D: usize, const P: usize>
    QuantEnsemble<'a, IN, OUT, H, D, P>
{
    /// Binds the integer copy of a validated image (version 4) to this compiled architecture:
    /// [`ImageError::MissingSection`] if the image has none, [`ImageError::ArchMismatch`] as
    /// [`Ensemble::from_image`].
    pub fn from_image(image: &ModelImage<'a>) -> Result<Self, ImageError> {
        let found = *image.arch();
        let expected = Ensemble::<IN, OUT, H, D, P>::arch(found.activation, found.target);
        if found != expected {
            return Err(ImageError::ArchMismatch { expected, found });
        }
        let nets = image.quant().ok_or(ImageError::MissingSection {
            kind: SECTION_QUANT,
        })?;
        let norm = Normalizer::new(image.norm()).ok_or(ImageError::SizeMismatch)?;
        // The decoder checked every particle's encoding (`ModelImage` is only made by it).
        Self::from_checked(nets, image.aleatoric_std(), found.target, norm)
            .map_err(|error| ImageError::InvalidQuant { particle: 0, error })
    }
}

impl<'a, const S: usize, const H: usize, const D: usize, const A: usize> Actor<'a, S, H, D, A> {
    /// Binds the actor of a validated image to this compiled architecture: [`ImageError::MissingSection`] if the
    /// image has no actor, [`ImageError::InvalidActor`] if its sizes are not the compiled ones.
    pub fn from_image(image: &ModelImage<'a>) -> Result<Self, ImageError> {
        let view = image.actor().ok_or(ImageError::MissingSection {
            kind: SECTION_ACTOR,
        })?;
        if view.arch != Self::arch(view.arch.activation) {
            return Err(ImageError::InvalidActor);
        }
        Self::new(
            view.weights,
            view.arch.activation,
            image.norm(),
            view.low,
            view.high,
        )
        .map_err(|_| ImageError::SizeMismatch)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::format::{ActorContents, ImageContents};
    use crate::model::actor::{ActorArch, ActorScratch};
    use crate::model::arch::Activation;
    use crate::model::arch::{Arch, Target};
    use crate::model::mlp::{mlp_params, weight_index};
    use crate::model::norm::NormStats;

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
            grbal: None,
            quant: None,
            target: None,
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
            grbal: None,
            quant: None,
            target: None,
        };
        let mut out = vec![0u8; c.encoded_len().unwrap()];
        c.encode(&mut out).unwrap();
        let img = ModelImage::parse(&out).unwrap();
        assert_eq!(img.version(), 1);
        assert_eq!(
            Actor::<'_, 2, 4, 1, 1>::from_image(&img).err(),
            Some(ImageError::MissingSection {
                kind: crate::image::format::SECTION_ACTOR
            })
        );
    }
}

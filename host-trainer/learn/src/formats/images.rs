//! Model images on the host: building them, reading them from disk, and running them with `pacoh-core`.

use anyhow::{Context, Result, bail};
use pacoh_core::device::presets::{CarInput, predict_car};
use pacoh_core::{ActorArch, Arch, ImageContents, ModelImage, NormStats};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::formats::export::encode;

/// Parameters of an untrained ensemble: every particle drawn independently, weights Glorot-uniform
/// (`U(±√(6/(fan_in+fan_out)))`, the reference's initialisation), biases `U(±0.1)`, so that the particles
/// disagree and the epistemic std is non-zero. Deterministic in `seed` (ChaCha8).
pub fn random_weights(arch: &Arch, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (i, o, w) = (
        usize::from(arch.input_dim),
        usize::from(arch.output_dim),
        usize::from(arch.width),
    );
    let mut layers = vec![(i, w)];
    layers.extend(std::iter::repeat_n(
        (w, w),
        usize::from(arch.depth).saturating_sub(1),
    ));
    layers.push((w, o));
    let mut out = Vec::with_capacity(usize::from(arch.particles) * arch.params_per_particle());
    for _ in 0..arch.particles {
        for &(fan_in, fan_out) in &layers {
            let limit = (6.0 / (fan_in + fan_out) as f64).sqrt() as f32;
            out.extend((0..fan_in * fan_out).map(|_| rng.random_range(-limit..limit)));
            out.extend((0..fan_out).map(|_| rng.random_range(-0.1f32..0.1)));
        }
    }
    out
}

/// An untrained ensemble image for `arch` with an untrained actor `actor` (Glorot weights as
/// [`random_weights`], bounds [−1, 1]) and a non-trivial input normalisation (means 0.1·i, stds 1 + 0.25·i),
/// so that firmware tests exercise the actor's standardisation.
pub fn random_actor_image(arch: &Arch, actor: &ActorArch, seed: u64) -> Result<Vec<u8>> {
    let weights = random_weights(arch, seed);
    let net = Arch {
        input_dim: actor.state_dim,
        output_dim: actor.action_dim,
        width: actor.width,
        depth: actor.depth,
        activation: actor.activation,
        particles: 1,
        target: pacoh_core::Target::Absolute,
    };
    let actor_weights = random_weights(&net, seed ^ 0xAC70);
    let (i, o) = (usize::from(arch.input_dim), usize::from(arch.output_dim));
    let mean: Vec<f32> = (0..i).map(|k| 0.1 * k as f32).collect();
    let std: Vec<f32> = (0..i).map(|k| 1.0 + 0.25 * k as f32).collect();
    let norm = NormStats::from_slices(&mean, &std, &vec![0.0; o], &vec![1.0; o])
        .map_err(|e| anyhow::anyhow!("normalisation: {e}"))?;
    let a = usize::from(actor.action_dim);
    encode(&ImageContents {
        arch,
        norm: &norm,
        weights: &weights,
        aleatoric_std: None,
        actor: Some(pacoh_core::ActorContents {
            arch: actor,
            weights: &actor_weights,
            low: &vec![-1.0; a],
            high: &vec![1.0; a],
        }),
        grbal: None,
        quant: None,
        target: None,
    })
}

/// An untrained ensemble image for `arch` (identity normalisation, optional constant aleatoric std).
pub fn random_image(arch: &Arch, seed: u64, aleatoric_std: Option<f32>) -> Result<Vec<u8>> {
    let weights = random_weights(arch, seed);
    let norm = NormStats::identity(arch.input_dim.into(), arch.output_dim.into());
    let ale =
        aleatoric_std.map(|s| vec![s; usize::from(arch.particles) * usize::from(arch.output_dim)]);
    encode(&ImageContents {
        arch,
        norm: &norm,
        weights: &weights,
        aleatoric_std: ale.as_deref(),
        actor: None,
        grbal: None,
        quant: None,
        target: None,
    })
}

/// An untrained GrBAL image (format version 3) of the network `arch` describes (its particle count is
/// ignored: a GrBAL image holds one network): Glorot weights as [`random_weights`], identity
/// normalisation, step size `inner_lr` and window `window`, through [`crate::formats::export::grbal_image`].
pub fn random_grbal_image(arch: &Arch, seed: u64, inner_lr: f32, window: usize) -> Result<Vec<u8>> {
    let one = Arch {
        particles: 1,
        ..*arch
    };
    let (input_dim, output_dim) = (usize::from(arch.input_dim), usize::from(arch.output_dim));
    crate::formats::export::grbal_image(&crate::grbal::GrbalModel {
        shape: crate::numerics::net::MlpShape {
            input_dim,
            hidden: vec![usize::from(arch.width); usize::from(arch.depth)],
            output_dim,
            activation: arch.activation,
        },
        norm: NormStats::identity(input_dim, output_dim),
        params: random_weights(&one, seed),
        inner_lr,
        window,
    })
}

/// A prediction of an image's ensemble: per output, the mean, the epistemic std and (if the image has one) the
/// aleatoric std.
#[derive(Clone, Debug, PartialEq)]
pub struct ImagePrediction {
    /// Predictive mean (the next state for delta-state models).
    pub mean: Vec<f32>,
    /// Epistemic std (spread of the particles).
    pub epistemic_std: Vec<f32>,
    /// Aleatoric std.
    pub aleatoric_std: Option<Vec<f32>>,
    /// The mean and epistemic std of the image's 16-bit integer copy (format version 4: what the car plans
    /// on), if it carries one.
    pub integer: Option<(Vec<f32>, Vec<f32>)>,
}

/// Runs the image's ensemble on one input: with `pacoh-core`'s own code (what the firmware computes, bit for
/// bit) for the car's firmware architectures, with the host's network code for any other architecture.
pub fn predict(image: &ModelImage<'_>, input: &[f32]) -> Result<ImagePrediction> {
    let arch = image.arch();
    if input.len() != usize::from(arch.input_dim) {
        bail!(
            "the model takes {} inputs, {} given",
            arch.input_dim,
            input.len()
        );
    }
    if pacoh_core::device::presets::Preset::of(arch).is_some() {
        let x: CarInput = input.try_into().context("car input")?;
        let p = predict_car(image, &x)?;
        let integer = pacoh_core::device::presets::predict_car_integer(image, &x)?;
        return Ok(ImagePrediction {
            mean: p.mean.to_vec(),
            epistemic_std: p.epistemic_std.to_vec(),
            aleatoric_std: p.aleatoric_std.map(|a| a.to_vec()),
            integer: integer.map(|q| (q.mean.to_vec(), q.epistemic_std.to_vec())),
        });
    }
    let post = crate::formats::export::posterior_from_image(image);
    let pred = post.predict(input);
    let np = pred.means.len() as f32;
    let d = post.shape.output_dim;
    let mut mean = vec![0.0f32; d];
    let mut epi = vec![0.0f32; d];
    for o in 0..d {
        let col = || pred.means.iter().map(|m| m[(o, 0)]);
        let m = col().sum::<f32>() / np;
        epi[o] = (col().map(|v| (v - m) * (v - m)).sum::<f32>() / np).sqrt();
        let shift = if post.target == pacoh_core::Target::Delta {
            input[o]
        } else {
            0.0
        };
        mean[o] = shift + m;
    }
    let aleatoric_std = image.aleatoric_std().map(|_| {
        (0..d)
            .map(|o| (pred.stds.iter().map(|s| s[o] * s[o]).sum::<f32>() / np).sqrt())
            .collect()
    });
    Ok(ImagePrediction {
        mean,
        epistemic_std: epi,
        aleatoric_std,
        integer: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use pacoh_core::Activation;
    use pacoh_core::device::presets::Preset;

    #[test]
    fn random_images_are_valid_deterministic_and_seed_dependent() {
        let arch = Preset::by_name("car-2x32").unwrap().arch(Activation::Relu);
        let a = random_image(&arch, 1, None).unwrap();
        assert_eq!(a, random_image(&arch, 1, None).unwrap());
        assert_ne!(a, random_image(&arch, 2, None).unwrap());
        let img = ModelImage::parse(&a).unwrap();
        assert_eq!(img.arch(), &arch);
        let p = predict(&img, &[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8]).unwrap();
        assert!(p.epistemic_std.iter().all(|&s| s > 0.0));
        assert!(predict(&img, &[0.0; 7]).is_err());
    }

    #[test]
    fn any_architecture_predicts_like_the_core() {
        // A non-car image: the host path must agree with the core ensemble to rounding.
        let arch = pacoh_core::Arch {
            input_dim: 3,
            output_dim: 2,
            width: 7,
            depth: 2,
            activation: Activation::Tanh,
            particles: 4,
            target: pacoh_core::Target::Delta,
        };
        let bytes = random_image(&arch, 5, Some(0.3)).unwrap();
        let img = ModelImage::parse(&bytes).unwrap();
        let x = [0.3f32, -0.7, 1.1];
        let host = predict(&img, &x).unwrap();
        let core = pacoh_core::Ensemble::<3, 2, 7, 2, 4>::from_image(&img).unwrap();
        let mut out = pacoh_core::Prediction::default();
        core.predict(&x, &mut pacoh_core::EnsembleScratch::new(), &mut out);
        for o in 0..2 {
            assert!((host.mean[o] - out.mean[o]).abs() < 1e-5);
            assert!((host.epistemic_std[o] - out.epistemic_std[o]).abs() < 1e-5);
            let (a, b) = (
                host.aleatoric_std.as_ref().unwrap()[o],
                out.aleatoric_std.unwrap()[o],
            );
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }
}

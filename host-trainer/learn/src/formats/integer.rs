//! The integer path at export: a car planning image given the 16-bit integer copy of its ensemble
//! (`pacoh_core::model::quant`, image format version 4), its activation ranges calibrated on data, and
//! the integer copy's accuracy against the `f32` ensemble on transitions.
//!
//! Calibration: for every particle, the largest magnitude of the normalised input and of each hidden
//! layer's activations over the calibration inputs and a fixed set of synthetic inputs (uniform within
//! ±[`SYNTHETIC_SPAN`] standard deviations, so that an image has ranges before any data), each padded by
//! the margin and at least [`MIN_RANGE`] (the input's at least [`MIN_INPUT_RANGE`]). Values beyond a range
//! saturate on the car.

use anyhow::{Context, Result, bail};
use pacoh_core::device::presets::{CAR_DEPTH, CAR_INPUT_DIM, CAR_PARTICLES, CAR_STATE_DIM, Preset};
use pacoh_core::model::mlp::MlpParams;
use pacoh_core::model::norm::Normalizer;
use pacoh_core::model::quant::{Portable, QuantEnsemble, QuantNet, observe_ranges, quantise};
use pacoh_core::{Activation, Ensemble, EnsembleScratch, ModelImage, Prediction};

/// The default padding of the calibrated ranges (the largest value seen times this).
pub const DEFAULT_MARGIN: f32 = 2.0;
/// The smallest range of the normalised input (standard deviations): inputs within it never saturate.
pub const MIN_INPUT_RANGE: f32 = 4.0;
/// Half-width, in standard deviations of the normalised inputs, of the synthetic calibration inputs.
pub const SYNTHETIC_SPAN: f32 = 2.5;
/// The smallest range a layer is given (normalised units; a layer dead on the calibration data).
pub const MIN_RANGE: f32 = 0.1;
/// Synthetic calibration inputs.
const SYNTHETIC: usize = 256;

/// `image` (a car planning image: ReLU, a preset's shape, no actor, no GrBAL section) with the integer
/// copy of its ensemble, calibrated on `inputs` (model inputs `[state | action]` in data units) padded by
/// `margin`: a version-4 image. Refused, naming the particle and the layer, when a layer cannot be held in
/// 32-bit accumulators at its calibrated range.
pub fn integer_image(image: &[u8], inputs: &[Vec<f32>], margin: f32) -> Result<Vec<u8>> {
    let img = ModelImage::parse(image).context("the image to make integer")?;
    if img.actor().is_some() || img.grbal().is_some() {
        bail!(
            "the integer path is for planning images: this one carries a SAC actor or is a GrBAL image"
        );
    }
    if img.arch().activation != Activation::Relu {
        bail!("only ReLU ensembles have an integer copy (this image's activation is tanh)");
    }
    if !(margin.is_finite() && margin >= 1.0) {
        bail!("the calibration margin must be at least 1 (got {margin})");
    }
    let quant = match Preset::of(img.arch()).map(|p| p.width) {
        Some(32) => particles::<32>(&img, inputs, margin)?,
        Some(64) => particles::<64>(&img, inputs, margin)?,
        _ => bail!(
            "the integer path covers the car's presets (2×32 and 2×64, 9 particles); this image is {}",
            img.arch()
        ),
    };
    crate::formats::export::reencode(&img, Some(&quant), img.target())
}

/// A uniform draw in `[0, 1)`.
fn unit(rng: &mut pacoh_core::control::rng::SplitMix64) -> f32 {
    (rng.next_u64() >> 40) as f32 / (1u32 << 24) as f32
}

/// The synthetic calibration inputs (normalised units), the same for every image.
fn synthetic() -> impl Iterator<Item = [f32; CAR_INPUT_DIM]> {
    let mut rng = pacoh_core::control::rng::SplitMix64::new(0x5eed_0fca_11b7);
    (0..SYNTHETIC)
        .map(move |_| core::array::from_fn(|_| (2.0 * unit(&mut rng) - 1.0) * SYNTHETIC_SPAN))
}

fn particles<const H: usize>(
    img: &ModelImage<'_>,
    inputs: &[Vec<f32>],
    margin: f32,
) -> Result<Vec<u8>> {
    type Net<'a, const H: usize> = MlpParams<'a, CAR_INPUT_DIM, H, CAR_DEPTH, CAR_STATE_DIM>;
    let norm = Normalizer::<CAR_INPUT_DIM, CAR_STATE_DIM>::new(img.norm())
        .context("the image's normalisation")?;
    let mut zs: Vec<[f32; CAR_INPUT_DIM]> = synthetic().collect();
    for (k, x) in inputs.iter().enumerate() {
        let x: &[f32; CAR_INPUT_DIM] = x.as_slice().try_into().with_context(|| {
            format!(
                "calibration input {k} has {} values, the model {CAR_INPUT_DIM}",
                x.len()
            )
        })?;
        let mut z = [0.0f32; CAR_INPUT_DIM];
        norm.normalize_input(x, &mut z);
        if z.iter().all(|v| v.is_finite()) {
            zs.push(z);
        }
    }
    let len = QuantNet::<CAR_INPUT_DIM, H, CAR_DEPTH, CAR_STATE_DIM>::LEN;
    let mut out = vec![0u8; CAR_PARTICLES * len];
    let mut rest = img.ensemble_weights();
    for (p, dst) in out.chunks_mut(len).enumerate() {
        let (w, tail) = rest
            .split_at(Net::<H>::LEN)
            .context("the image holds fewer particles than its header says")?;
        rest = tail;
        let net = Net::<H>::new(w).map_err(|e| anyhow::anyhow!("particle {p}: {e}"))?;
        let mut ranges = [0.0f32; CAR_DEPTH + 1];
        for z in &zs {
            observe_ranges(&net, z, &mut ranges);
        }
        for r in &mut ranges {
            *r = (*r * margin).max(MIN_RANGE);
        }
        ranges[0] = ranges[0].max(MIN_INPUT_RANGE);
        quantise(&net, Activation::Relu, &ranges, dst)
            .map_err(|e| anyhow::anyhow!("particle {p}: {e}"))?;
    }
    Ok(out)
}

/// How the integer copy of an image's ensemble predicts against its `f32` ensemble on transitions, every
/// figure in units of the image's output standard deviation (per state dimension, then the root mean
/// square over the dimensions and the transitions).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IntegerAccuracy {
    /// Transitions scored.
    pub transitions: usize,
    /// RMSE of the `f32` ensemble's mean against the observed next state.
    pub rmse_f32: f64,
    /// RMSE of the integer ensemble's mean against the observed next state.
    pub rmse_int: f64,
    /// RMS difference of the two means.
    pub mean_gap: f64,
    /// RMS of the `f32` ensemble's epistemic std.
    pub std_f32: f64,
    /// RMS difference of the two epistemic stds.
    pub std_gap: f64,
}

/// [`IntegerAccuracy`] of the version-4 image `image` on `transitions` (`([state | action], next state)`,
/// data units).
pub fn integer_accuracy(
    image: &[u8],
    transitions: &[(Vec<f32>, Vec<f32>)],
) -> Result<IntegerAccuracy> {
    let img = ModelImage::parse(image).context("the integer image")?;
    match Preset::of(img.arch()).map(|p| p.width) {
        Some(32) => accuracy::<32>(&img, transitions),
        Some(64) => accuracy::<64>(&img, transitions),
        _ => bail!("not a car preset's image: {}", img.arch()),
    }
}

fn accuracy<const H: usize>(
    img: &ModelImage<'_>,
    transitions: &[(Vec<f32>, Vec<f32>)],
) -> Result<IntegerAccuracy> {
    let f = Ensemble::<CAR_INPUT_DIM, CAR_STATE_DIM, H, CAR_DEPTH, CAR_PARTICLES>::from_image(img)?;
    let q = QuantEnsemble::<CAR_INPUT_DIM, CAR_STATE_DIM, H, CAR_DEPTH, CAR_PARTICLES>::from_image(
        img,
    )?;
    let sd: Vec<f64> = img
        .norm()
        .output_std
        .iter()
        .map(|&s| f64::from(s))
        .collect();
    let (mut pf, mut pq) = (Prediction::default(), Prediction::default());
    let mut scratch = EnsembleScratch::new();
    let mut particles = [[0.0f32; CAR_STATE_DIM]; CAR_PARTICLES];
    let mut sums = [0.0f64; 5];
    let mut n = 0usize;
    for (k, (x, next)) in transitions.iter().enumerate() {
        let (Ok(x), true) = (
            <&[f32; CAR_INPUT_DIM]>::try_from(x.as_slice()),
            next.len() == CAR_STATE_DIM,
        ) else {
            bail!("transition {k} does not have the car's dimensions");
        };
        f.predict(x, &mut scratch, &mut pf);
        q.predict::<Portable>(x, &mut particles, &mut pq);
        for d in 0..CAR_STATE_DIM {
            let s = sd[d];
            let y = f64::from(next[d]);
            let terms = [
                (f64::from(pf.mean[d]) - y) / s,
                (f64::from(pq.mean[d]) - y) / s,
                f64::from(pq.mean[d] - pf.mean[d]) / s,
                f64::from(pf.epistemic_std[d]) / s,
                f64::from(pq.epistemic_std[d] - pf.epistemic_std[d]) / s,
            ];
            for (acc, t) in sums.iter_mut().zip(terms) {
                *acc += t * t;
            }
        }
        n += 1;
    }
    let rms = |v: f64| (v / (n * CAR_STATE_DIM).max(1) as f64).sqrt();
    Ok(IntegerAccuracy {
        transitions: n,
        rmse_f32: rms(sums[0]),
        rmse_int: rms(sums[1]),
        mean_gap: rms(sums[2]),
        std_f32: rms(sums[3]),
        std_gap: rms(sums[4]),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A random 2×32 car image (ReLU, aleatoric stds) and inputs around the normaliser's means.
    fn image() -> Vec<u8> {
        crate::formats::images::random_image(
            &Preset::by_name("car-2x32").unwrap().arch(Activation::Relu),
            7,
            Some(0.1),
        )
        .unwrap()
    }

    fn data(img: &[u8], n: usize) -> Vec<(Vec<f32>, Vec<f32>)> {
        let m = ModelImage::parse(img).unwrap();
        let norm = m.norm().clone();
        let mut rng = pacoh_core::control::rng::SplitMix64::new(3);
        (0..n)
            .map(|_| {
                let x: Vec<f32> = (0..CAR_INPUT_DIM)
                    .map(|j| norm.input_mean[j] + norm.input_std[j] * (2.0 * unit(&mut rng) - 1.0))
                    .collect();
                let next: Vec<f32> = x[..CAR_STATE_DIM].to_vec();
                (x, next)
            })
            .collect()
    }

    #[test]
    fn the_integer_image_is_version_4_and_predicts_like_the_float_one() {
        let img = image();
        let d = data(&img, 300);
        let inputs: Vec<Vec<f32>> = d.iter().map(|(x, _)| x.clone()).collect();
        let int = integer_image(&img, &inputs, DEFAULT_MARGIN).unwrap();
        let parsed = ModelImage::parse(&int).unwrap();
        assert_eq!(
            parsed.version(),
            pacoh_core::image::format::FORMAT_VERSION_QUANT
        );
        // The f32 part is the original's.
        let orig = ModelImage::parse(&img).unwrap();
        assert!(
            parsed
                .ensemble_weights()
                .iter()
                .eq(orig.ensemble_weights().iter())
        );
        let acc = integer_accuracy(&int, &d).unwrap();
        assert_eq!(acc.transitions, 300);
        assert!(acc.std_f32 > 0.0);
        // Within 1 % of the ensemble's spread, means and stds alike.
        assert!(
            acc.mean_gap < 0.01 * acc.std_f32.max(acc.rmse_f32),
            "{acc:?}"
        );
        assert!(acc.std_gap < 0.02 * acc.std_f32, "{acc:?}");
        assert!(acc.mean_gap > 0.0);
    }

    #[test]
    fn images_without_an_integer_form_are_refused_with_the_reason() {
        let img = image();
        let tanh = crate::formats::images::random_image(
            &Preset::by_name("car-2x32").unwrap().arch(Activation::Tanh),
            7,
            None,
        )
        .unwrap();
        let err = integer_image(&tanh, &[], DEFAULT_MARGIN).unwrap_err();
        assert!(format!("{err:#}").contains("ReLU"), "{err:#}");
        let err = integer_image(&img, &[vec![0.0; 3]], DEFAULT_MARGIN).unwrap_err();
        assert!(
            format!("{err:#}").contains("calibration input 0"),
            "{err:#}"
        );
        let err = integer_image(&img, &[], 0.5).unwrap_err();
        assert!(format!("{err:#}").contains("margin"), "{err:#}");
        // A particle whose bias cannot be held at the calibrated range: refused with its layer named.
        let m = ModelImage::parse(&img).unwrap();
        let mut w: Vec<f32> = m.ensemble_weights().iter().collect();
        let first_bias = CAR_INPUT_DIM * 32;
        w[MlpParams::<8, 32, 2, 6>::LEN + first_bias] = 1e30;
        let bad = crate::formats::export::encode(&pacoh_core::ImageContents {
            arch: m.arch(),
            norm: m.norm(),
            weights: &w,
            aleatoric_std: None,
            actor: None,
            grbal: None,
            quant: None,
            target: None,
        })
        .unwrap();
        let err = integer_image(&bad, &[], DEFAULT_MARGIN).unwrap_err();
        let msg = format!("{err:#}");
        assert!(
            msg.contains("particle 1") && msg.contains("layer 0"),
            "{msg}"
        );
    }
}

//! The ensemble architectures the firmware is built for, shared by the firmware and the host tools.
//!
//! The car's dynamics model maps state (x, y, θ, v_x, v_y, ω) and action (steering, throttle) to the change
//! of the state, with K·L = 9 particles and two hidden layers.

use crate::arch::{Activation, Arch, Target};
use crate::ensemble::{Ensemble, EnsembleScratch, Prediction};
use crate::error::ImageError;
use crate::image::ModelImage;

/// Car state dimension.
pub const CAR_STATE_DIM: usize = 6;
/// Car action dimension.
pub const CAR_ACTION_DIM: usize = 2;
/// Particles of the car ensemble (K = 3 priors × L = 3 posterior particles each).
pub const CAR_PARTICLES: usize = 9;

/// The car ensemble with two hidden layers of 32 units.
pub type Car2x32<'a> = Ensemble<'a, 8, 6, 32, 2, 9>;
/// The car ensemble with two hidden layers of 64 units.
pub type Car2x64<'a> = Ensemble<'a, 8, 6, 64, 2, 9>;

/// A named firmware architecture.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Preset {
    /// Name used on the command line (`--arch`).
    pub name: &'static str,
    /// Hidden width.
    pub width: u16,
}

/// Every architecture a firmware build supports.
pub const PRESETS: [Preset; 2] = [
    Preset {
        name: "car-2x32",
        width: 32,
    },
    Preset {
        name: "car-2x64",
        width: 64,
    },
];

impl Preset {
    /// The preset's architecture with the given activation.
    pub const fn arch(&self, activation: Activation) -> Arch {
        Arch {
            input_dim: (CAR_STATE_DIM + CAR_ACTION_DIM) as u16,
            output_dim: CAR_STATE_DIM as u16,
            width: self.width,
            depth: 2,
            activation,
            particles: CAR_PARTICLES as u16,
            target: Target::Delta,
        }
    }

    /// Looks a preset up by name.
    pub fn by_name(name: &str) -> Option<Preset> {
        PRESETS.iter().copied().find(|p| p.name == name)
    }

    /// The preset an architecture belongs to, if any (activation does not matter).
    pub fn of(arch: &Arch) -> Option<Preset> {
        PRESETS
            .iter()
            .copied()
            .find(|p| p.arch(arch.activation) == *arch)
    }
}

/// Car state plus action, the input of a car ensemble.
pub type CarInput = [f32; CAR_STATE_DIM + CAR_ACTION_DIM];

/// Runs the image's ensemble with whichever preset it is built for (what a firmware of that preset would
/// compute); [`ImageError::ArchMismatch`] if it matches none.
pub fn predict_car(
    image: &ModelImage<'_>,
    input: &CarInput,
) -> Result<Prediction<CAR_STATE_DIM>, ImageError> {
    let mut out = Prediction::default();
    match Preset::of(image.arch()).map(|p| p.width) {
        Some(32) => {
            Car2x32::from_image(image)?.predict(input, &mut EnsembleScratch::new(), &mut out)
        }
        Some(64) => {
            Car2x64::from_image(image)?.predict(input, &mut EnsembleScratch::new(), &mut out)
        }
        _ => {
            return Err(ImageError::ArchMismatch {
                expected: PRESETS[0].arch(image.arch().activation),
                found: *image.arch(),
            });
        }
    }
    Ok(out)
}

//! Network architecture: what a model image declares and what a firmware is built for.
//!
//! An [`Arch`] is plain data. The host trains whatever architecture it is asked for and writes it into the
//! image header; the firmware compiles one architecture in (const generics, see [`crate::model::ensemble`]) and refuses
//! an image whose [`Arch`] differs ([`crate::ImageError::ArchMismatch`]).
//!
//! Network layout: `input_dim → width → … (depth hidden layers) … → width → output_dim`, the activation after
//! every hidden layer and none after the output layer.

use serde::{Deserialize, Serialize};

/// Largest input or output dimension an image may declare (bounds the header's fixed-capacity vectors).
pub const MAX_DIM: usize = 64;
/// Largest hidden width an image may declare.
pub const MAX_WIDTH: usize = 1024;
/// Largest number of hidden layers an image may declare.
pub const MAX_DEPTH: usize = 16;
/// Largest number of ensemble particles an image may declare.
pub const MAX_PARTICLES: usize = 256;

/// Hidden-layer activation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Activation {
    /// `max(x, 0)`.
    Relu,
    /// Hyperbolic tangent ([`crate::model::math::tanh`]: branch-free and made of `f32` arithmetic, so host and target
    /// agree bit for bit).
    Tanh,
}

impl Activation {
    /// Applies the activation to every element of `xs` in place.
    #[inline]
    pub fn apply(self, xs: &mut [f32]) {
        match self {
            Activation::Relu => {
                for x in xs {
                    // `max` would map NaN to 0; keep NaN visible instead. A select with an unconditional
                    // store, not a conditional store: x86 vectorises the latter into masked stores
                    // (`vmaskmovps`), slow on AMD.
                    *x = if *x < 0.0 { 0.0 } else { *x };
                }
            }
            Activation::Tanh => {
                for x in xs {
                    *x = crate::model::math::tanh(*x);
                }
            }
        }
    }

    /// Lower-case name used by the CLI and by `inspect`.
    pub fn name(self) -> &'static str {
        match self {
            Activation::Relu => "relu",
            Activation::Tanh => "tanh",
        }
    }
}

/// What the network's outputs mean.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Target {
    /// The outputs are the quantity itself (e.g. `y` of a regression task).
    Absolute,
    /// The outputs are the change of the state: `next_state = state + prediction`. The first
    /// `output_dim` inputs are the state, the remaining inputs the action.
    Delta,
}

impl Target {
    /// Lower-case name used by the CLI and by `inspect`.
    pub fn name(self) -> &'static str {
        match self {
            Target::Absolute => "absolute",
            Target::Delta => "delta-state",
        }
    }
}

/// The architecture of every particle of an ensemble (all particles share it).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Arch {
    /// Network input dimension (for dynamics models: state dimension + action dimension).
    pub input_dim: u16,
    /// Network output dimension (for delta-state models: the state dimension).
    pub output_dim: u16,
    /// Width of every hidden layer.
    pub width: u16,
    /// Number of hidden layers (at least 1).
    pub depth: u8,
    /// Activation after each hidden layer.
    pub activation: Activation,
    /// Number of networks in the ensemble (K·L posterior particles).
    pub particles: u16,
    /// What the outputs mean.
    pub target: Target,
}

/// Why an [`Arch`] is not usable.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum ArchError {
    /// A dimension, the width, the depth or the particle count is zero or above its maximum.
    OutOfRange,
    /// A delta-state model needs `input_dim > output_dim` (state plus at least one action input).
    DeltaNeedsStateInputs,
}

impl core::fmt::Display for ArchError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            ArchError::OutOfRange => "a size is zero or above its maximum",
            ArchError::DeltaNeedsStateInputs => {
                "a delta-state model needs more inputs than outputs (state + action)"
            }
        })
    }
}

impl Arch {
    /// Checks that every size is within the supported range and consistent with the target.
    pub fn validate(&self) -> Result<(), ArchError> {
        let in_range = |v: usize, max: usize| (1..=max).contains(&v);
        if !in_range(self.input_dim.into(), MAX_DIM)
            || !in_range(self.output_dim.into(), MAX_DIM)
            || !in_range(self.width.into(), MAX_WIDTH)
            || !in_range(self.depth.into(), MAX_DEPTH)
            || !in_range(self.particles.into(), MAX_PARTICLES)
        {
            return Err(ArchError::OutOfRange);
        }
        if self.target == Target::Delta && self.input_dim <= self.output_dim {
            return Err(ArchError::DeltaNeedsStateInputs);
        }
        Ok(())
    }

    /// Number of `f32` parameters of one particle (weights and biases of every layer).
    ///
    /// ```
    /// use pacoh_core::{Activation, Arch, Target};
    /// let car = Arch { input_dim: 8, output_dim: 6, width: 32, depth: 2,
    ///                  activation: Activation::Relu, particles: 9, target: Target::Delta };
    /// assert_eq!(car.params_per_particle(), (8 * 32 + 32) + (32 * 32 + 32) + (32 * 6 + 6));
    /// ```
    pub fn params_per_particle(&self) -> usize {
        let (i, o, w) = (
            usize::from(self.input_dim),
            usize::from(self.output_dim),
            usize::from(self.width),
        );
        let hidden = usize::from(self.depth).saturating_sub(1);
        (i * w + w) + hidden * (w * w + w) + (w * o + o)
    }

    /// Multiply-accumulates of one forward pass of one particle.
    pub fn macs_per_particle(&self) -> usize {
        let (i, o, w) = (
            usize::from(self.input_dim),
            usize::from(self.output_dim),
            usize::from(self.width),
        );
        i * w + usize::from(self.depth).saturating_sub(1) * w * w + w * o
    }

    /// Number of state inputs: `output_dim` for a delta-state model, 0 otherwise.
    pub fn state_dim(&self) -> usize {
        match self.target {
            Target::Delta => self.output_dim.into(),
            Target::Absolute => 0,
        }
    }
}

impl core::fmt::Display for Arch {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "{}→{}×{}→{} {} ×{} particles ({})",
            self.input_dim,
            self.depth,
            self.width,
            self.output_dim,
            self.activation.name(),
            self.particles,
            self.target.name()
        )
    }
}

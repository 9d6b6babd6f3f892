//! # pacoh-core
//!
//! The `no_std`, allocation-free, `unsafe`-free core of PACOH-RL: everything the car's microcontroller runs
//! and the host must agree on, bit for bit.
//!
//! - [`arch`]: the network architecture an image declares and a firmware is compiled for;
//! - [`weights`]: read-in-place views of little-endian `f32` arrays (flash, files), any alignment;
//! - [`mlp`]: the dense MLP forward (const-generic sizes, caller-provided scratch, column-major weights);
//! - [`norm`]: input/output standardisation;
//! - [`ensemble`]: the P-particle ensemble with predictive mean, epistemic and aleatoric std, delta-state
//!   prediction;
//! - [`image`]: the versioned model-image format (postcard header, payload, CRC-32C) with its validating
//!   decoder and its encoder;
//! - [`error`]: the decoder's errors, one variant per problem;
//! - [`presets`]: the car ensembles the firmware is built for;
//! - [`probe`]: golden-test inputs and the firmware's report format;
//! - [`log`]: transition records and the fixed-capacity log ring buffer;
//! - [`cobs`], [`protocol`]: the serial link's framing (COBS + postcard + CRC-32C) and messages;
//! - [`logfile`]: the log file the car's records are uploaded into (readers and writers with `std`);
//! - `link` (feature `std`): the host's side of the protocol over any byte stream, with resends;
//! - [`flash`]: the two model slots and the fail-safe boot rule;
//! - [`device`]: the car's firmware logic (controller step, log, slots, protocol), run by the virtual MCU
//!   and by the Cortex-M firmware;
//! - [`icem`]: the iCEM planner in caller-provided memory (colored noise, population decay, elite reuse);
//! - [`planning`]: the planning objective on a model (greedy, optimistic H-UCRL, sampled PETS-DS);
//! - [`math`]: branch-free, vectorisable `exp` and `tanh` (the networks' activation);
//! - [`rng`], [`noise`]: a seeded generator and colored (power-law) noise for exploration;
//! - [`reward`]: task rewards and terminations (car parking, pendulum and cart-pole swing-up).
//!
//! Floating point: `f32` everywhere, multiply then add (never fused), transcendental functions from `libm`
//! or [`math`] (`exp`, `tanh`), so the x86 host build and the Cortex-M4F build produce identical bits (checked
//! under QEMU by the workspace tests).
//!
//! ```
//! use pacoh_core::{Activation, Arch, Ensemble, EnsembleScratch, ImageContents, ModelImage, NormStats,
//!                  Prediction, Target};
//! type Car = Ensemble<'static, 8, 6, 4, 1, 2>;
//! let arch = Car::arch(Activation::Relu, Target::Delta);
//! let weights = vec![0.0f32; 2 * arch.params_per_particle()];
//! let norm = NormStats::identity(8, 6);
//! let contents = ImageContents { arch: &arch, norm: &norm, weights: &weights, aleatoric_std: None,
//!                                 actor: None };
//! let mut buf = vec![0u8; contents.encoded_len().unwrap()];
//! contents.encode(&mut buf).unwrap();
//! let image = ModelImage::parse(&buf).unwrap();
//! let car = Ensemble::<8, 6, 4, 1, 2>::from_image(&image).unwrap();
//! let mut out = Prediction::default();
//! car.predict(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 0.5, -0.5], &mut EnsembleScratch::new(), &mut out);
//! // All-zero weights predict no change of the state, with no disagreement between particles.
//! assert_eq!(out.mean, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
//! assert_eq!(out.epistemic_std, [0.0; 6]);
//! ```
#![cfg_attr(not(any(test, feature = "std")), no_std)]
#![forbid(unsafe_code)]
#![warn(missing_docs)]
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::indexing_slicing,
        clippy::panic
    )
)]

pub mod actor;
pub mod arch;
pub mod cobs;
pub mod device;
pub mod ensemble;
pub mod error;
pub mod flash;
pub mod icem;
pub mod image;
#[cfg(feature = "std")]
pub mod link;
pub mod log;
pub mod logfile;
pub mod math;
pub mod mlp;
pub mod noise;
pub mod norm;
pub mod planning;
pub mod presets;
pub mod probe;
pub mod protocol;
pub mod reward;
pub mod rng;
pub mod weights;

pub use arch::{Activation, Arch, Target};
pub use ensemble::{Ensemble, EnsembleScratch, Prediction};
pub use error::ImageError;
pub use image::{ActorArch, ActorContents, ImageContents, ModelImage};
pub use norm::NormStats;

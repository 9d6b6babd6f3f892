//! # pacoh-core
//!
//! The `no_std`, allocation-free, `unsafe`-free core of PACOH-RL: everything the car's microcontroller runs
//! and the host must agree on, bit for bit.
//!
//! The crate is five layers, one folder each; data flows one way, each layer using only those before it:
//!
//! **model ← image ← control ← link ← device**
//!
//! - [`model`]: the networks (architecture, weight views, the MLP forward, normalisation, the ensemble, the
//!   SAC actor, `exp`/`tanh`);
//! - [`image`]: the versioned model-image format, its errors, and binding an image to the model layer's
//!   networks;
//! - [`control`]: choosing actions (the iCEM planner, the planning objective on a model, rewards, seeded
//!   noise) and the observation/action vectors;
//! - [`link`]: what crosses the serial line (COBS framing, protocol messages, transition records, the log
//!   file, the host's client with feature `std`);
//! - [`device`]: the car's firmware logic (controller step, model slots, the protocol's car side), the
//!   presets a firmware is built for, and the golden-test probe.
//!
//! Control does not need images and link does not need control's planner, so "before" is an order, not a
//! chain of uses: the device layer is the only one that sees all others, and no layer uses the device layer.
//! Each layer's `mod.rs` says what it holds and how to use it; paths name the layer
//! (`pacoh_core::control::icem::Icem`, `pacoh_core::link::protocol::Request`). The types every user of a
//! model needs are also at the crate root ([`Arch`], [`Ensemble`], [`ModelImage`], ...).
//!
//! Floating point: `f32` everywhere, multiply then add (never fused), transcendental functions from `libm`
//! or [`model::math`] (`exp`, `tanh`), so the x86 host build and the Cortex-M4F build produce identical bits (checked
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
//!                                 actor: None, grbal: None, quant: None, target: None };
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

pub mod control;
pub mod device;
#[cfg(feature = "std")]
pub mod files;
pub mod image;
pub mod link;
pub mod model;

pub use image::error::ImageError;
pub use image::format::{ActorContents, ImageContents, ModelImage};
pub use model::actor::ActorArch;
pub use model::arch::{Activation, Arch, Target};
pub use model::ensemble::{Ensemble, EnsembleBlockScratch, EnsembleScratch, Prediction};
pub use model::norm::NormStats;

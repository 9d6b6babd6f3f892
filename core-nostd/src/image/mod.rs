//! The image layer: the versioned model-image format that carries trained weights from the host to the car.
//!
//! - [`format`](mod@format): the format itself (postcard header, payload, CRC-32C), its validating decoder
//!   ([`format::ModelImage::parse`]) and its encoder ([`format::ImageContents::encode`]);
//! - [`error`]: the decoder's and encoder's errors, one variant per problem ([`error::ImageError`]);
//! - [`bind`]: building the model layer's networks from a decoded image (`Ensemble::from_image`,
//!   `Actor::from_image`).
//!
//! Decode once, then bind: `ModelImage::parse(&bytes)?` checks everything about the bytes, and
//! `Car::from_image(&image)?` checks that the image is the architecture the caller was compiled for. The
//! layer uses the model layer ([`crate::model`]) only.

pub mod bind;
pub mod error;
pub mod format;

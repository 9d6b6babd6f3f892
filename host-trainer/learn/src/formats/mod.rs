//! The files the learners write and read, in one home.
//!
//! - [`model_file`]: versioned prior, posterior and policy files (magic, version, postcard, CRC-32C);
//! - [`export`]: a posterior (and a SAC actor) as a model image, and back;
//! - [`images`]: building random images, reading image files, predicting with an image;
//! - [`integer`]: a car image's 16-bit integer copy (format version 4), calibrated at export, and its accuracy.
//!
//! The model-image format itself is defined once, in `pacoh_core`.

pub mod export;
pub mod images;
pub mod integer;
pub mod model_file;

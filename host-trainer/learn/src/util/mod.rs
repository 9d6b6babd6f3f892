//! Small utilities every layer uses (atomic writes and file reads are `pacoh_core::files`, shared with the
//! simulator).
//!
//! - [`check`]: range checks of configuration values, one bound for every count;
//! - [`hash`]: content fingerprints (CRC-64 as hex);
//! - [`toml`]: reading a TOML file into a configuration type, with the line of a bad key.

pub mod check;
pub mod hash;
pub mod toml;

//! Small utilities every layer uses.
//!
//! - [`fs`]: atomic writes and file reads with the path in the error;
//! - [`check`]: range checks of configuration values, one bound for every count;
//! - [`toml`]: reading a TOML file into a configuration type, with the line of a bad key.

pub mod check;
pub mod fs;
pub mod toml;

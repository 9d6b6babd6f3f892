//! Errors of the model-image decoder and encoder: each variant names exactly one problem.

use crate::model::arch::{Arch, ArchError};
use crate::model::norm::NormError;

/// Why a byte string is not a usable model image (or why one cannot be written).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum ImageError {
    /// The first four bytes are not the image magic `PCOH`.
    BadMagic {
        /// The bytes found instead.
        found: [u8; 4],
    },
    /// The image declares a format version this build does not read.
    UnsupportedVersion {
        /// The declared version.
        found: u16,
    },
    /// The bytes end before the image does.
    Truncated {
        /// Bytes the image needs (a lower bound when the header itself is cut).
        needed: usize,
        /// Bytes available.
        available: usize,
    },
    /// Bytes follow the end of the image (the CRC).
    TrailingBytes {
        /// Number of extra bytes.
        extra: usize,
    },
    /// The header's fields do not decode (bad enum tag, over-long vector, non-zero padding...).
    MalformedHeader,
    /// The stored CRC-32C differs from the one computed over header and payload.
    CrcMismatch {
        /// CRC stored at the end of the image.
        stored: u32,
        /// CRC computed over the bytes before it.
        computed: u32,
    },
    /// The declared architecture is out of range or inconsistent.
    InvalidArch(ArchError),
    /// The image is valid but its architecture is not the one this firmware was built for.
    ArchMismatch {
        /// The compiled-in architecture.
        expected: Arch,
        /// The image's architecture.
        found: Arch,
    },
    /// The normalisation statistics have the wrong length, are not finite, or have a std ≤ 0.
    InvalidNormalization(NormError),
    /// A section's byte length, or the payload's, does not match what the architecture requires.
    SizeMismatch,
    /// A required section is absent.
    MissingSection {
        /// Section kind.
        kind: u16,
    },
    /// A section appears twice.
    DuplicateSection {
        /// Section kind.
        kind: u16,
    },
    /// A section kind this format version does not define (e.g. a later version's actor section).
    UnsupportedSection {
        /// Section kind.
        kind: u16,
    },
    /// A weight or std is NaN or infinite.
    NonFinite {
        /// Section kind holding the value.
        kind: u16,
        /// Index of the value within the section.
        index: usize,
    },
    /// An aleatoric standard deviation is zero or negative.
    NonPositiveStd {
        /// Index of the value within the aleatoric section.
        index: usize,
    },
    /// The actor's architecture is out of range or does not fit the dynamics model (its input must be the
    /// model's state and its output the model's action inputs), or an action bound has `low ≥ high` (or
    /// bounds so large that their midpoint or half-width overflows).
    InvalidActor,
    /// A GrBAL image (version 3) whose ensemble is not exactly one network, that carries an actor, or whose
    /// step size α is not finite and positive or whose window M is not in `1..=MAX_GRBAL_WINDOW`.
    InvalidGrbal,
    /// The integer copy of a version-4 image does not hold (a `tanh` model, or a particle whose encoding is
    /// malformed or could overflow its accumulators).
    InvalidQuant {
        /// The particle, 0 = the first.
        particle: u16,
        /// What is wrong with it.
        error: crate::model::quant::QuantError,
    },
    /// The output buffer given to the encoder is too small.
    BufferTooSmall {
        /// Bytes the image needs.
        needed: usize,
    },
}

impl core::fmt::Display for ImageError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        use ImageError::*;
        match self {
            BadMagic { found } => write!(f, "bad magic {found:02x?}: not a PACOH model image"),
            UnsupportedVersion { found } => {
                write!(
                    f,
                    "unsupported image format version {found} (this build reads versions 1 to 4)"
                )
            }
            Truncated { needed, available } => {
                write!(
                    f,
                    "truncated image: needs {needed} bytes, only {available} present"
                )
            }
            TrailingBytes { extra } => write!(f, "{extra} trailing bytes after the image's CRC"),
            MalformedHeader => write!(f, "malformed image header"),
            CrcMismatch { stored, computed } => write!(
                f,
                "CRC mismatch: stored {stored:#010x}, computed {computed:#010x} (image corrupted)"
            ),
            InvalidArch(e) => write!(f, "invalid architecture: {e}"),
            ArchMismatch { expected, found } => write!(
                f,
                "architecture mismatch: image is {found}, firmware is built for {expected}"
            ),
            InvalidNormalization(e) => write!(f, "invalid normalisation statistics: {e}"),
            SizeMismatch => write!(
                f,
                "section sizes do not add up for the declared architecture"
            ),
            MissingSection { kind } => write!(f, "required section {kind} is missing"),
            DuplicateSection { kind } => write!(f, "section {kind} appears twice"),
            UnsupportedSection { kind } => {
                write!(
                    f,
                    "section kind {kind} is not supported by the image's format version"
                )
            }
            NonFinite { kind, index } => {
                write!(f, "non-finite value at index {index} of section {kind}")
            }
            NonPositiveStd { index } => {
                write!(f, "aleatoric std at index {index} is not positive")
            }
            InvalidActor => write!(
                f,
                "the actor does not fit the model (input = state, output = action) or has low ≥ high bounds"
            ),
            InvalidGrbal => write!(
                f,
                "invalid GrBAL image: it needs one network, no actor, a finite step size > 0 and a window of 1 to {} transitions",
                crate::image::format::MAX_GRBAL_WINDOW
            ),
            InvalidQuant { particle, error } => {
                write!(f, "invalid integer copy of particle {particle}: {error}")
            }
            BufferTooSmall { needed } => write!(f, "output buffer too small: needs {needed} bytes"),
        }
    }
}

impl core::error::Error for ImageError {}

impl ImageError {
    /// A short stable name for the error kind (used in firmware reports and `--json` output).
    pub fn code(&self) -> &'static str {
        use ImageError::*;
        match self {
            BadMagic { .. } => "bad-magic",
            UnsupportedVersion { .. } => "unsupported-version",
            Truncated { .. } => "truncated",
            TrailingBytes { .. } => "trailing-bytes",
            MalformedHeader => "malformed-header",
            CrcMismatch { .. } => "crc-mismatch",
            InvalidArch(_) => "invalid-arch",
            ArchMismatch { .. } => "arch-mismatch",
            InvalidNormalization(_) => "invalid-normalization",
            SizeMismatch => "size-mismatch",
            MissingSection { .. } => "missing-section",
            DuplicateSection { .. } => "duplicate-section",
            UnsupportedSection { .. } => "unsupported-section",
            NonFinite { .. } => "non-finite",
            NonPositiveStd { .. } => "non-positive-std",
            InvalidActor => "invalid-actor",
            InvalidGrbal => "invalid-grbal",
            InvalidQuant { .. } => "invalid-quant",
            BufferTooSmall { .. } => "buffer-too-small",
        }
    }
}

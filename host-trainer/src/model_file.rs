//! Versioned files for meta-learned priors (`pacoh meta-train`) and trained posteriors (`pacoh adapt`).
//!
//! Layout: 8-byte magic (`PCOHPRIO` or `PCOHPOST`), format version (u16, little-endian), the contents
//! as postcard, then a CRC-32C (little-endian) of everything before it. Every `f32` is stored bit for bit,
//! so a file loads back exactly. Files are written atomically (temporary file, then rename).

use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::bnn::Posterior;
use crate::images::write_atomically;
use crate::pacoh::Priors;

/// Version of both file kinds written by this build.
pub const FILE_VERSION: u16 = 1;
/// Magic of a priors file.
pub const PRIORS_MAGIC: [u8; 8] = *b"PCOHPRIO";
/// Magic of a posterior file.
pub const POSTERIOR_MAGIC: [u8; 8] = *b"PCOHPOST";

const CRC: crc::Crc<u32> = pacoh_core::image::IMAGE_CRC;

fn encode<T: Serialize>(magic: [u8; 8], value: &T) -> Result<Vec<u8>> {
    let mut out = magic.to_vec();
    out.extend(FILE_VERSION.to_le_bytes());
    out.extend(postcard::to_stdvec(value).context("cannot serialise")?);
    let crc = CRC.checksum(&out);
    out.extend(crc.to_le_bytes());
    Ok(out)
}

fn decode<T: DeserializeOwned>(magic: [u8; 8], what: &str, bytes: &[u8]) -> Result<T> {
    if bytes.len() < 14 {
        bail!("too short to be a {what} file ({} bytes)", bytes.len());
    }
    if bytes[..8] != magic {
        let other = if bytes[..8] == PRIORS_MAGIC {
            " (it is a priors file)"
        } else if bytes[..8] == POSTERIOR_MAGIC {
            " (it is a posterior file)"
        } else if bytes[..4] == pacoh_core::image::MAGIC {
            " (it is a model image)"
        } else {
            ""
        };
        bail!("not a {what} file{other}");
    }
    let version = u16::from_le_bytes([bytes[8], bytes[9]]);
    if version != FILE_VERSION {
        bail!(
            "{what} file version {version} is not supported (this build reads version {FILE_VERSION})"
        );
    }
    let (body, tail) = bytes.split_at(bytes.len() - 4);
    let stored = u32::from_le_bytes([tail[0], tail[1], tail[2], tail[3]]);
    if CRC.checksum(body) != stored {
        bail!("{what} file is corrupted (CRC mismatch)");
    }
    postcard::from_bytes(&body[10..]).with_context(|| format!("{what} file contents do not decode"))
}

/// Serialises priors.
pub fn encode_priors(p: &Priors) -> Result<Vec<u8>> {
    encode(PRIORS_MAGIC, p)
}

/// Parses a priors file's bytes.
pub fn decode_priors(bytes: &[u8]) -> Result<Priors> {
    let p: Priors = decode(PRIORS_MAGIC, "priors", bytes)?;
    p.validate()?;
    Ok(p)
}

/// Serialises a posterior.
pub fn encode_posterior(p: &Posterior) -> Result<Vec<u8>> {
    encode(POSTERIOR_MAGIC, p)
}

/// Parses a posterior file's bytes.
pub fn decode_posterior(bytes: &[u8]) -> Result<Posterior> {
    let p: Posterior = decode(POSTERIOR_MAGIC, "posterior", bytes)?;
    p.validate()?;
    Ok(p)
}

/// Writes priors to `path` atomically.
pub fn save_priors(path: &Path, p: &Priors) -> Result<()> {
    write_atomically(path, &encode_priors(p)?)
}

/// Reads priors from `path`.
pub fn load_priors(path: &Path) -> Result<Priors> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    decode_priors(&bytes).with_context(|| path.display().to_string())
}

/// Writes a posterior to `path` atomically.
pub fn save_posterior(path: &Path, p: &Posterior) -> Result<()> {
    write_atomically(path, &encode_posterior(p)?)
}

/// Reads a posterior from `path`.
pub fn load_posterior(path: &Path) -> Result<Posterior> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    decode_posterior(&bytes).with_context(|| path.display().to_string())
}

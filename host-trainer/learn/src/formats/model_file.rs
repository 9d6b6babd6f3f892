//! Versioned files for meta-learned priors (`pacoh meta-train`), trained posteriors (`pacoh adapt`), SAC
//! policies (`pacoh train-policy`) and GrBAL's meta-learned networks (`pacoh experiment` with `grbal`).
//!
//! Layout: 8-byte magic (`PCOHPRIO`, `PCOHPOST`, `PCOHPOLI` or `PCOHGRBL`), format version (u16, little-endian), the contents
//! as postcard, then a CRC-32C (little-endian) of everything before it. Every `f32` is stored bit for bit,
//! so a file loads back exactly. Files are written atomically (temporary file, then rename).

use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::bayes::bnn::Posterior;
use crate::bayes::metrics::mean_std;
use crate::bayes::pacoh::Priors;
use crate::grbal::GrbalModel;
use crate::policy::sac::Policy;
use pacoh_core::files::write_atomically;

/// What kind of product file `bytes` holds, by its magic: "priors file", "posterior file", "policy file",
/// "transition log", "model image", or `None`.
pub fn file_kind(bytes: &[u8]) -> Option<&'static str> {
    [
        (&PRIORS_MAGIC[..], "priors file (pacoh meta-train)"),
        (&POSTERIOR_MAGIC[..], "posterior file (pacoh adapt)"),
        (&POLICY_MAGIC[..], "policy file (pacoh train-policy)"),
        (
            &GRBAL_MAGIC[..],
            "GrBAL network file (pacoh grbal-train, pacoh experiment)",
        ),
        (
            &pacoh_core::link::logfile::LOG_MAGIC[..],
            "transition log (pull-logs, collect)",
        ),
        (&pacoh_core::image::format::MAGIC[..], "model image"),
    ]
    .into_iter()
    .find(|(m, _)| bytes.starts_with(m))
    .map(|(_, k)| k)
}

/// Version of both file kinds written by this build.
pub const FILE_VERSION: u16 = 1;
/// Magic of a priors file.
pub const PRIORS_MAGIC: [u8; 8] = *b"PCOHPRIO";
/// Magic of a posterior file.
pub const POSTERIOR_MAGIC: [u8; 8] = *b"PCOHPOST";
/// Magic of a policy file.
pub const POLICY_MAGIC: [u8; 8] = *b"PCOHPOLI";
/// Magic of a GrBAL network file.
pub const GRBAL_MAGIC: [u8; 8] = *b"PCOHGRBL";

const CRC: crc::Crc<u32> = pacoh_core::image::format::IMAGE_CRC;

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
        } else if bytes[..8] == POLICY_MAGIC {
            " (it is a policy file)"
        } else if bytes[..8] == GRBAL_MAGIC {
            " (it is a GrBAL network file)"
        } else if bytes[..4] == pacoh_core::image::format::MAGIC {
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

/// Serialises a policy.
pub fn encode_policy(p: &Policy) -> Result<Vec<u8>> {
    encode(POLICY_MAGIC, p)
}

/// Parses a policy file's bytes.
pub fn decode_policy(bytes: &[u8]) -> Result<Policy> {
    let p: Policy = decode(POLICY_MAGIC, "policy", bytes)?;
    p.check()?;
    Ok(p)
}

/// Serialises a GrBAL network.
pub fn encode_grbal(m: &GrbalModel) -> Result<Vec<u8>> {
    encode(GRBAL_MAGIC, m)
}

/// Parses a GrBAL network file's bytes.
pub fn decode_grbal(bytes: &[u8]) -> Result<GrbalModel> {
    let m: GrbalModel = decode(GRBAL_MAGIC, "GrBAL network", bytes)?;
    m.validate()?;
    Ok(m)
}

/// Writes a GrBAL network to `path` atomically.
pub fn save_grbal(path: &Path, m: &GrbalModel) -> Result<()> {
    Ok(write_atomically(path, &encode_grbal(m)?)?)
}

/// Reads a GrBAL network from `path`.
pub fn load_grbal(path: &Path) -> Result<GrbalModel> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    decode_grbal(&bytes).with_context(|| path.display().to_string())
}

/// Writes a policy to `path` atomically.
pub fn save_policy(path: &Path, p: &Policy) -> Result<()> {
    Ok(write_atomically(path, &encode_policy(p)?)?)
}

/// Reads a policy from `path`.
pub fn load_policy(path: &Path) -> Result<Policy> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    decode_policy(&bytes).with_context(|| path.display().to_string())
}

/// Writes priors to `path` atomically.
pub fn save_priors(path: &Path, p: &Priors) -> Result<()> {
    Ok(write_atomically(path, &encode_priors(p)?)?)
}

/// Reads priors from `path`.
pub fn load_priors(path: &Path) -> Result<Priors> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    decode_priors(&bytes).with_context(|| path.display().to_string())
}

/// Writes a posterior to `path` atomically.
pub fn save_posterior(path: &Path, p: &Posterior) -> Result<()> {
    Ok(write_atomically(path, &encode_posterior(p)?)?)
}

/// Reads a posterior from `path`.
pub fn load_posterior(path: &Path) -> Result<Posterior> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    decode_posterior(&bytes).with_context(|| path.display().to_string())
}

/// A JSON summary of a priors or posterior file: shape, counts, and per prior (or posterior) the spread
/// of the network parameters and the likelihood std in data units.
pub fn summary(bytes: &[u8]) -> Result<serde_json::Value> {
    use serde_json::json;
    if bytes.starts_with(&POLICY_MAGIC) {
        let p = decode_policy(bytes)?;
        return Ok(
            json!({"kind": "policy", "version": FILE_VERSION, "shape": p.shape, "parameters": p.params.len(),
                  "state_dim": p.state_dim, "action_dim": p.action_dim, "mode": p.mode,
                  "low": p.low, "high": p.high}),
        );
    }
    if bytes.starts_with(&GRBAL_MAGIC) {
        let m = decode_grbal(bytes)?;
        return Ok(
            json!({"kind": "GrBAL network", "version": FILE_VERSION, "shape": m.shape,
                  "parameters": m.params.len(), "inner_lr": m.inner_lr, "window": m.window}),
        );
    }
    if bytes.starts_with(&PRIORS_MAGIC) {
        let p = decode_priors(bytes)?;
        let n = p.shape.n_params();
        let per: Vec<_> = p
            .priors
            .iter()
            .map(|g| {
                let (lv, _) = mean_std(g.log_var[..n].iter().map(|&v| f64::from(v)));
                let (m, ms) = mean_std(g.mean[..n].iter().map(|&v| f64::from(v)));
                let lik: Vec<f64> = (0..p.shape.output_dim)
                    .map(|d| f64::from(g.mean[n + d]).exp() * f64::from(p.norm.output_std[d]))
                    .collect();
                json!({"weight_mean_avg": m, "weight_mean_std": ms, "weight_std_avg": (0.5 * lv).exp(),
                       "likelihood_std_at_prior_mean": lik})
            })
            .collect();
        Ok(
            json!({"kind": "priors", "version": FILE_VERSION, "shape": p.shape, "parameters": n,
                  "priors": per, "target": p.target.name()}),
        )
    } else {
        let p = decode_posterior(bytes)?;
        let n = p.shape.n_params();
        let lik: Vec<f64> = (0..p.shape.output_dim)
            .map(|d| {
                mean_std(
                    p.particles
                        .iter()
                        .map(|t| f64::from(t[n + d]).exp() * f64::from(p.norm.output_std[d])),
                )
                .0
            })
            .collect();
        Ok(
            json!({"kind": "posterior", "version": FILE_VERSION, "shape": p.shape, "parameters": n,
                  "particles": p.particles.len(), "likelihood_std_avg": lik, "target": p.target.name()}),
        )
    }
}

/// One line of text from a [`summary`].
pub fn summary_text(v: &serde_json::Value) -> String {
    format!(
        "{} file, version {}, network {} → {} → {} ({} activation, {} parameters), {}",
        v["kind"].as_str().unwrap_or("?"),
        v["version"],
        v["shape"]["input_dim"],
        v["shape"]["hidden"],
        v["shape"]["output_dim"],
        v["shape"]["activation"].as_str().unwrap_or("?"),
        v["parameters"],
        if v["kind"] == "priors" {
            format!(
                "{} priors: {}",
                v["priors"].as_array().map_or(0, Vec::len),
                v["priors"]
            )
        } else if v["kind"] == "GrBAL network" {
            format!(
                "meta-learned initial weights adapted by one step of size {} on the last {} transitions",
                v["inner_lr"], v["window"]
            )
        } else if v["kind"] == "policy" {
            format!(
                "SAC actor (means and log-stds), {} observations → {} actions in [{}, {}], trained {}",
                v["state_dim"], v["action_dim"], v["low"], v["high"], v["mode"]
            )
        } else {
            format!(
                "{} particles, likelihood std {}",
                v["particles"], v["likelihood_std_avg"]
            )
        }
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numerics::density::DiagGaussian;
    use crate::numerics::net::MlpShape;
    use pacoh_core::{Activation, NormStats, Target};

    fn priors() -> Priors {
        let shape = MlpShape {
            input_dim: 1,
            hidden: vec![3],
            output_dim: 1,
            activation: Activation::Tanh,
        };
        let d = shape.n_params() + 1;
        let g = |k: f32| DiagGaussian {
            mean: (0..d).map(|i| (i as f32 * 0.37 + k).sin() / 3.0).collect(),
            log_var: (0..d).map(|i| -1.0 - (i as f32 * 0.11 + k).cos()).collect(),
        };
        Priors {
            shape,
            norm: NormStats::from_slices(&[0.1], &[2.5], &[5.0], &[1.5]).unwrap(),
            target: Target::Absolute,
            priors: vec![g(0.0), g(1.0)],
        }
    }

    #[test]
    fn grbal_networks_round_trip_and_bad_ones_are_refused() {
        let p = priors();
        let m = GrbalModel {
            shape: p.shape.clone(),
            norm: p.norm.clone(),
            params: p.priors[0].mean[..p.shape.n_params()].to_vec(),
            inner_lr: 0.003,
            window: 32,
        };
        let bytes = encode_grbal(&m).unwrap();
        assert_eq!(decode_grbal(&bytes).unwrap(), m);
        assert_eq!(
            file_kind(&bytes),
            Some("GrBAL network file (pacoh grbal-train, pacoh experiment)")
        );
        let text = summary_text(&summary(&bytes).unwrap());
        assert!(
            text.contains("GrBAL network file") && text.contains("last 32"),
            "{text}"
        );
        let err = decode_priors(&bytes).unwrap_err().to_string();
        assert!(err.contains("it is a GrBAL network file"), "{err}");
        for bad in [
            GrbalModel {
                window: 0,
                ..m.clone()
            },
            GrbalModel {
                inner_lr: -1.0,
                ..m.clone()
            },
            GrbalModel {
                params: vec![0.0; 3],
                ..m.clone()
            },
        ] {
            assert!(decode_grbal(&encode_grbal(&bad).unwrap()).is_err());
        }
    }

    #[test]
    fn priors_and_posteriors_round_trip_exactly() {
        let p = priors();
        let bytes = encode_priors(&p).unwrap();
        assert_eq!(decode_priors(&bytes).unwrap(), p);
        let post = Posterior {
            shape: p.shape.clone(),
            norm: p.norm.clone(),
            target: Target::Delta,
            particles: p.priors.iter().map(|g| g.mean.clone()).collect(),
        };
        let b = encode_posterior(&post).unwrap();
        let back = decode_posterior(&b).unwrap();
        assert_eq!(back, post);
        // bit for bit, not just ==
        for (a, b) in back
            .particles
            .iter()
            .flatten()
            .zip(post.particles.iter().flatten())
        {
            assert_eq!(a.to_bits(), b.to_bits());
        }
    }

    #[test]
    fn damaged_or_foreign_files_are_refused_with_a_reason() {
        let bytes = encode_priors(&priors()).unwrap();
        let mut bad = bytes.clone();
        bad[20] ^= 1;
        assert!(decode_priors(&bad).unwrap_err().to_string().contains("CRC"));
        assert!(decode_priors(&bytes[..bytes.len() - 3]).is_err());
        assert!(
            decode_posterior(&bytes)
                .unwrap_err()
                .to_string()
                .contains("it is a priors file")
        );
        let mut v = bytes.clone();
        v[8] = 9;
        assert!(
            decode_priors(&v)
                .unwrap_err()
                .to_string()
                .contains("version 9")
        );
        assert!(decode_priors(b"short").is_err());
    }
}

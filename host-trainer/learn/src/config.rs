//! The TOML configuration of the learners: every hyperparameter in one file, the reference's regression
//! defaults where a key is absent, and the resolved configuration written next to every result.
//!
//! ```toml
//! seed = 0
//! [model]
//! hidden = [32, 32, 32, 32]
//! activation = "relu"          # or "tanh"
//! [meta_train]                 # PACOH-NN (see `pacoh::MetaConfig`)
//! priors = 3
//! samples_per_prior = 10
//! iterations = 30000
//! bandwidth = { fixed = 10.0 } # or "median"
//! [adapt]                      # posterior inference (see `bnn::PosteriorConfig`)
//! particles_per_prior = 5
//! iterations = 5000
//! prior_scaling = "dataset-size"   # or "sqrt-dataset-size"
//! [sac]                        # SAC on the model (see `sac::SacConfig`), for `pacoh train-policy`
//! actor_hidden = [64, 64]
//! gradient_steps = 40000
//! [grbal]                      # GrBAL's MAML (see `grbal::train::GrbalConfig`), for `pacoh grbal-train`
//! past = 32
//! future = 32
//! inner_lr = 0.003
//! first_order = false
//! ```

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

use crate::bayes::bnn::PosteriorConfig;
use crate::bayes::pacoh::MetaConfig;
use crate::bayes::svgd::Bandwidth;
use crate::numerics::net::ActivationName;
use crate::numerics::net::MlpShape;
use crate::util::check::{MAX_COUNT, at_least_one, finite, positive, steps};
use pacoh_core::files::write_atomically;

/// The network every particle has.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// Widths of the hidden layers (the reference's regression default: 4 × 32).
    pub hidden: Vec<usize>,
    /// Activation after every hidden layer.
    pub activation: ActivationName,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            hidden: vec![32; 4],
            activation: ActivationName::Relu,
        }
    }
}

impl ModelConfig {
    /// The network shape for data of these dimensions.
    pub fn shape(&self, input_dim: usize, output_dim: usize) -> MlpShape {
        MlpShape {
            input_dim,
            hidden: self.hidden.clone(),
            output_dim,
            activation: self.activation.into(),
        }
    }
}

/// The whole configuration.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Seed of every random draw (the same seed gives the same numbers).
    pub seed: u64,
    /// Network shape.
    pub model: ModelConfig,
    /// Meta-training (PACOH-NN).
    pub meta_train: MetaConfig,
    /// Posterior inference on a target task.
    pub adapt: PosteriorConfig,
    /// SAC on a trained model (`pacoh train-policy`).
    pub sac: crate::policy::sac::SacConfig,
    /// GrBAL's meta-training (`pacoh grbal-train`).
    pub grbal: crate::grbal::train::GrbalConfig,
}

fn bandwidth(b: Bandwidth, what: &str) -> Result<()> {
    match b {
        Bandwidth::Fixed(h) => positive(h, what),
        Bandwidth::Median => Ok(()),
    }
}

impl Config {
    /// Reads a TOML file (absent keys keep their defaults) and checks it; `None` gives the defaults.
    pub fn load(path: Option<&Path>) -> Result<Self> {
        let cfg: Config = match path {
            None => Config::default(),
            Some(p) => crate::util::toml::load(p)?,
        };
        cfg.check()?;
        Ok(cfg)
    }

    /// Checks every value.
    pub fn check(&self) -> Result<()> {
        self.sac.check()?;
        self.grbal.check()?;
        if self.model.hidden.is_empty() || self.model.hidden.len() > 64 {
            bail!("model.hidden must list 1 to 64 layer widths");
        }
        for &w in &self.model.hidden {
            if w == 0 || w > 4096 {
                bail!("model.hidden: layer widths must be between 1 and 4096, got {w}");
            }
        }
        let m = &self.meta_train;
        steps(m.iterations, "meta_train.iterations")?;
        steps(self.adapt.iterations, "adapt.iterations")?;
        at_least_one(m.priors, "meta_train.priors")?;
        at_least_one(m.samples_per_prior, "meta_train.samples_per_prior")?;
        at_least_one(m.meta_batch_size, "meta_train.meta_batch_size")?;
        at_least_one(m.batch_size, "meta_train.batch_size")?;
        positive(m.lr, "meta_train.lr")?;
        bandwidth(m.bandwidth, "meta_train.bandwidth")?;
        for (v, w) in [
            (m.hyper_prior_weight, "meta_train.hyper_prior_weight"),
            (m.hyper_prior_nn_std, "meta_train.hyper_prior_nn_std"),
            (
                m.hyper_prior_likelihood_mean_std,
                "meta_train.hyper_prior_likelihood_mean_std",
            ),
            (
                m.hyper_prior_likelihood_log_var_std,
                "meta_train.hyper_prior_likelihood_log_var_std",
            ),
        ] {
            positive(v, w)?;
        }
        for (v, w) in [
            (
                m.hyper_prior_log_var_mean,
                "meta_train.hyper_prior_log_var_mean",
            ),
            (
                m.hyper_prior_likelihood_mean_mean,
                "meta_train.hyper_prior_likelihood_mean_mean",
            ),
            (
                m.hyper_prior_likelihood_log_var_mean,
                "meta_train.hyper_prior_likelihood_log_var_mean",
            ),
        ] {
            finite(v, w)?;
        }
        if m.priors.saturating_mul(m.samples_per_prior) > MAX_COUNT {
            bail!("meta_train.priors × meta_train.samples_per_prior must be at most {MAX_COUNT}");
        }
        let a = &self.adapt;
        at_least_one(a.batch_size, "adapt.batch_size")?;
        at_least_one(a.particles_per_prior, "adapt.particles_per_prior")?;
        at_least_one(a.particles, "adapt.particles")?;
        positive(a.lr, "adapt.lr")?;
        positive(a.prior_weight, "adapt.prior_weight")?;
        positive(a.prior_std, "adapt.prior_std")?;
        positive(a.likelihood_prior_std, "adapt.likelihood_prior_std")?;
        bandwidth(a.bandwidth, "adapt.bandwidth")?;
        finite(a.likelihood_prior_mean, "adapt.likelihood_prior_mean")?;
        if !(a.repulsion.is_finite() && a.repulsion >= 0.0) {
            bail!(
                "adapt.repulsion must be a finite number ≥ 0, got {}",
                a.repulsion
            );
        }
        if m.priors.saturating_mul(a.particles_per_prior) > MAX_COUNT {
            bail!("meta_train.priors × adapt.particles_per_prior must be at most {MAX_COUNT}");
        }
        Ok(())
    }

    /// The configuration as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# cannot serialise: {e}\n"))
    }

    /// Writes the resolved configuration next to `output` (as `<output>.config.toml`); returns its path.
    pub fn write_next_to(&self, output: &Path) -> Result<PathBuf> {
        let path = pacoh_core::files::sibling(output, ".config.toml");
        write_atomically(&path, self.to_toml().as_bytes())?;
        Ok(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_round_trip_through_toml_and_partial_files_keep_defaults() {
        let c = Config::default();
        let back: Config = toml::from_str(&c.to_toml()).unwrap();
        assert_eq!(back, c);
        let p: Config =
            toml::from_str("seed = 3\n[meta_train]\niterations = 7\nbandwidth = \"median\"\n")
                .unwrap();
        assert_eq!(p.seed, 3);
        assert_eq!(p.meta_train.iterations, 7);
        assert_eq!(p.meta_train.bandwidth, Bandwidth::Median);
        assert_eq!(p.meta_train.priors, 3);
        assert_eq!(p.adapt, PosteriorConfig::default());
        assert!(
            toml::from_str::<Config>("[meta_train]\nitertions = 7\n").is_err(),
            "typos are refused"
        );
        let mut bad = Config::default();
        bad.adapt.lr = -1.0;
        assert!(bad.check().unwrap_err().to_string().contains("adapt.lr"));
    }
}

//! The agents of `pacoh experiment`, each a type behind one interface.
//!
//! An agent is described before it runs by its [`AgentSpec`] (its name, what it is, whether it meta-learns,
//! trains a policy, how it plans, whether it can run on the car) and, once built for one test task, acts
//! through [`Agent`]: work before an episode (SAC trains its policy), a fresh planner per episode, an action
//! per step in process, the model image it can export to the car, and a re-fit after the episode. Where the
//! episode runs (in process, the car's planner in process, the firmware over the serial link) is the
//! [`crate::venue`]'s business, not the agent's.
//!
//! Adding an agent: a new file in this folder with a unit type implementing [`AgentSpec`], and one line in
//! the `registry!` below. Nothing else matches on agent names.

use anyhow::Result;
use clap::ValueEnum;
use clap::builder::PossibleValue;
use firmware_sim::plant::Plant;
use pacoh_core::control::icem::IcemConfig;
use pacoh_core::control::planning::Exploration;
use pacoh_learn::bayes::bnn::PosteriorConfig;
use pacoh_learn::bayes::pacoh::Priors;
use pacoh_learn::config::ModelConfig;
use pacoh_learn::grbal::GrbalModel;
use pacoh_learn::grbal::train::GrbalConfig;
use pacoh_learn::policy::sac::SacConfig;

use crate::mlgp::meta::{GpAgentConfig, MetaGp};
use crate::progress::Progress;
use crate::seeds::Seeds;
use crate::transition::History;

mod gp_based;
mod grbal;
mod hucrl;
mod ml_gp;
mod model_based;
mod oracle;
mod pacoh_rl;
mod pacoh_rl_greedy;
mod pacoh_rl_sac;
mod pets_ds;
mod pets_sac;
mod sgp_ml;

/// What an agent meta-learns from the meta-training tasks before it meets a test task.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MetaModel {
    /// Nothing: it learns on the test task alone.
    Nothing,
    /// PACOH-NN's priors over BNN weights.
    PacohPriors,
    /// GrBAL's MAML-meta-learned initial network.
    Grbal,
    /// ML-GP's sparse GP with a latent task variable, fitted on the meta-training transitions.
    LatentGp,
    /// SGP-ML's sparse GP on the meta-training transitions pooled.
    PooledGp,
}

/// What an agent is, known before it runs.
pub trait AgentSpec: Sync {
    /// Its name on the command line and in the results.
    fn name(&self) -> &'static str;
    /// One line saying what it is.
    fn about(&self) -> &'static str;
    /// What it meta-learns on the meta-training tasks.
    fn meta_model(&self) -> MetaModel;
    /// Whether it trains a SAC policy on its model (and runs that instead of planning).
    fn trains_policy(&self) -> bool {
        false
    }
    /// How it plans on its model with these parameters (`None`: it does not plan on a learned model).
    fn exploration(&self, p: &AgentParams<'_>) -> Option<Exploration>;
    /// Whether it runs on the car when the experiment does (`planner = "device"`, `via_firmware`).
    fn runs_on_the_car(&self) -> bool {
        true
    }
    /// The agent for one test task.
    fn build<'a>(&self, ctx: AgentCtx<'a, '_>) -> Result<Box<dyn Agent + 'a>>;
}

/// What an agent reads of the experiment's configuration.
#[derive(Clone, Copy, Debug)]
pub struct AgentParams<'a> {
    /// The iCEM planner.
    pub planner: IcemConfig,
    /// Every particle's network.
    pub model: &'a ModelConfig,
    /// The posterior's re-fits.
    pub adapt: &'a PosteriorConfig,
    /// SAC of the agents that train a policy.
    pub sac: &'a SacConfig,
    /// Std of the colored-noise exploration of an agent without a model.
    pub exploration_scale: f32,
    /// GrBAL's meta-training and run-time adaptation.
    pub grbal: &'a GrbalConfig,
    /// PACOH-RL's optimism β.
    pub beta: f32,
    /// H-UCRL's optimism β.
    pub hucrl_beta: f32,
    /// The GP agents' fits and online inference.
    pub gp: &'a GpAgentConfig,
}

/// What an agent is built from: its parameters, where in the experiment it runs, and the plant of its test
/// task (dimensions, reward, reset states).
pub struct AgentCtx<'a, 'p> {
    /// What it reads of the configuration.
    pub params: AgentParams<'a>,
    /// The seeds of this experiment seed.
    pub seeds: Seeds,
    /// Index of the test task within the seed.
    pub task_index: usize,
    /// Name of the test task.
    pub task: &'a str,
    /// The meta-learned priors of this seed (when an agent of the experiment needs them).
    pub priors: Option<&'a Priors>,
    /// GrBAL's meta-learned network of this seed (when an agent of the experiment needs it).
    pub grbal: Option<&'a GrbalModel>,
    /// The meta-learned GP this agent needs, of this seed (a GP agent's: ML-GP's or SGP-ML's).
    pub gp: Option<&'a MetaGp>,
    /// The test task's plant.
    pub plant: &'p mut dyn Plant,
}

/// An agent on one test task, episode after episode.
pub trait Agent {
    /// Work before episode `k` (from 0), such as a SAC agent training its policy on the current model;
    /// `Ok(true)` if it did any (the caller reports its time as the policy's).
    fn prepare(&mut self, k: usize, progress: &Progress) -> Result<bool>;
    /// A new episode with seed `episode_seed`, whose plant resets from `reset_seed`: fresh planner and noise.
    fn begin_episode(&mut self, episode_seed: u64, reset_seed: u64) -> Result<()>;
    /// Writes the action for observation `obs` at step `t` into `act` (zeroed by the caller); `plant` is the
    /// true plant in its current state, which only the oracle looks at. An error (a planner that cannot
    /// plan) ends the episode.
    fn act(&mut self, obs: &[f32], plant: &dyn Plant, t: usize, act: &mut [f32]) -> Result<()>;
    /// The model image the car runs instead of [`Agent::act`]: `None` while the agent has no model (the car
    /// then explores with its colored noise).
    fn export(&self) -> Result<Option<Vec<u8>>>;
    /// The optimism β of the car's planner on that image.
    fn car_beta(&self) -> f32;
    /// After an episode, with all of the task's transitions so far, episode by episode; `true` if it
    /// re-fitted a model.
    fn refit(&mut self, history: &History) -> bool;
}

macro_rules! registry {
    ($($variant:ident => $spec:expr),* $(,)?) => {
        /// The agents, parsed once from their names.
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
        pub enum AgentKind {
            $(
                #[allow(missing_docs)]
                $variant,
            )*
        }

        impl AgentKind {
            /// Every agent.
            pub const ALL: &'static [AgentKind] = &[$(AgentKind::$variant),*];

            /// Its description.
            pub fn spec(self) -> &'static dyn AgentSpec {
                match self {
                    $(AgentKind::$variant => &$spec,)*
                }
            }
        }
    };
}

registry! {
    PacohRl => pacoh_rl::PACOH_RL,
    PacohRlGreedy => pacoh_rl_greedy::PACOH_RL_GREEDY,
    Hucrl => hucrl::HUCRL,
    PetsDs => pets_ds::PETS_DS,
    PacohRlSac => pacoh_rl_sac::PACOH_RL_SAC,
    PetsSac => pets_sac::PETS_SAC,
    Grbal => grbal::Grbal,
    MlGp => ml_gp::ML_GP,
    SgpMl => sgp_ml::SGP_ML,
    Oracle => oracle::Oracle,
}

impl AgentKind {
    /// Its name.
    pub fn name(self) -> &'static str {
        self.spec().name()
    }
    /// What it meta-learns.
    pub fn meta_model(self) -> MetaModel {
        self.spec().meta_model()
    }
    /// Whether it meta-learns anything.
    pub fn meta_learns(self) -> bool {
        self.meta_model() != MetaModel::Nothing
    }
    /// Whether it trains a SAC policy.
    pub fn trains_policy(self) -> bool {
        self.spec().trains_policy()
    }
    /// How it plans.
    pub fn exploration(self, p: &AgentParams<'_>) -> Option<Exploration> {
        self.spec().exploration(p)
    }
    /// Whether it runs on the car when the experiment does.
    pub fn runs_on_the_car(self) -> bool {
        self.spec().runs_on_the_car()
    }
    /// The agent by its name.
    pub fn by_name(name: &str) -> Option<Self> {
        Self::ALL.iter().copied().find(|k| k.name() == name)
    }
}

impl std::fmt::Display for AgentKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl ValueEnum for AgentKind {
    fn value_variants<'a>() -> &'a [Self] {
        Self::ALL
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(self.name()).help(self.spec().about()))
    }
}

impl serde::Serialize for AgentKind {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> serde::Deserialize<'de> for AgentKind {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let name = String::deserialize(d)?;
        Self::by_name(&name).ok_or_else(|| {
            let valid: Vec<&str> = Self::ALL.iter().map(|k| k.name()).collect();
            serde::de::Error::custom(format!(
                "unknown agent '{name}' (valid: {})",
                valid.join(", ")
            ))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique_and_parse_back() {
        for &k in AgentKind::ALL {
            assert_eq!(AgentKind::by_name(k.name()), Some(k));
            assert_eq!(AgentKind::from_str(k.name(), false), Ok(k));
            assert!(!k.spec().about().is_empty());
        }
        let names: std::collections::HashSet<&str> =
            AgentKind::ALL.iter().map(|k| k.name()).collect();
        assert_eq!(names.len(), AgentKind::ALL.len());
        assert!(AgentKind::by_name("pacoh").is_none());
    }
}

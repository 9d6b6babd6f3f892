//! The oracle: iCEM on a copy of the true plant in its current state (greedy, no learning), with the same
//! start states and sensor noise as the agents it is compared with. It always runs in process.

use anyhow::Result;
use firmware_sim::oracle::{oracle_plan, planner};
use firmware_sim::plant::Plant;
use pacoh_core::control::icem::Icem;
use pacoh_core::control::planning::Exploration;

use super::{Agent, AgentCtx, AgentParams, AgentSpec, MetaModel};
use crate::progress::Progress;
use crate::transition::History;

/// The `oracle` agent.
pub struct Oracle;

impl AgentSpec for Oracle {
    fn name(&self) -> &'static str {
        "oracle"
    }
    fn about(&self) -> &'static str {
        "iCEM on the true plant: the upper bound the learners are measured against"
    }
    fn meta_model(&self) -> MetaModel {
        MetaModel::Nothing
    }
    fn exploration(&self, _: &AgentParams<'_>) -> Option<Exploration> {
        None
    }
    fn runs_on_the_car(&self) -> bool {
        false
    }
    fn build<'a>(&self, ctx: AgentCtx<'a, '_>) -> Result<Box<dyn Agent + 'a>> {
        let plant = ctx.plant;
        Ok(Box::new(OracleAgent {
            cfg: ctx.params.planner,
            da: plant.action_dim(),
            ds: plant.obs_dim(),
            icem: None,
        }))
    }
}

struct OracleAgent {
    cfg: pacoh_core::control::icem::IcemConfig,
    da: usize,
    ds: usize,
    icem: Option<Icem<Vec<f32>>>,
}

impl Agent for OracleAgent {
    fn prepare(&mut self, _: usize, _: &Progress) -> Result<bool> {
        Ok(false)
    }

    fn begin_episode(&mut self, _episode_seed: u64, reset_seed: u64) -> Result<()> {
        self.icem = Some(planner(
            self.cfg,
            self.da,
            self.ds,
            Exploration::Greedy,
            reset_seed,
        )?);
        Ok(())
    }

    fn act(&mut self, obs: &[f32], plant: &dyn Plant, _t: usize, act: &mut [f32]) -> Result<()> {
        if let Some(icem) = self.icem.as_mut() {
            oracle_plan(icem, plant, obs, act)?;
        }
        Ok(())
    }

    fn export(&self) -> Result<Option<Vec<u8>>> {
        Ok(None)
    }

    fn car_beta(&self) -> f32 {
        0.0
    }

    fn refit(&mut self, _: &History) -> bool {
        false
    }
}

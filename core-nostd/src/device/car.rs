//! The car's dimensions, below every part of the device layer that plans for it ([`crate::device::presets`],
//! [`crate::device::grbal`]), and the one planning step they share.

use crate::model::ensemble::Ensemble;

/// Car state dimension.
pub const CAR_STATE_DIM: usize = 6;
/// Car action dimension.
pub const CAR_ACTION_DIM: usize = 2;
/// Inputs of the car ensemble: the state, then the action.
pub const CAR_INPUT_DIM: usize = CAR_STATE_DIM + CAR_ACTION_DIM;
/// Hidden layers of every car network (the ensemble's particles and the actor).
pub const CAR_DEPTH: usize = 2;
/// Particles of the car ensemble (K = 3 priors × L = 3 posterior particles each).
pub const CAR_PARTICLES: usize = 9;
/// Planned dimensions of the car's optimistic planner: 2 actions and 6 hallucinated controls.
pub const CAR_PLAN_DIM: usize = CAR_ACTION_DIM + CAR_STATE_DIM;

/// One control step of a fresh planner configured by `cfg` (its seed one, [`CAR_PLAN_DIM`] planned dimensions)
/// on any car network ensemble of `P` particles from `state` in mode `mode`, reverse-parking reward, the
/// model evaluated in blocks of `block` (the same bits for every block): the action and the number of
/// ensemble forwards ([`crate::device::presets::car_plan_step`] and GrBAL's timed step).
pub(crate) fn plan_once<const H: usize, const P: usize>(
    cfg: crate::control::icem::IcemConfig,
    block: crate::control::planning::Block,
    ensemble: &Ensemble<'_, CAR_INPUT_DIM, CAR_STATE_DIM, H, CAR_DEPTH, P>,
    state: &[f32; CAR_STATE_DIM],
    mode: crate::control::planning::Exploration,
    storage: &mut [f32],
) -> Option<([f32; CAR_ACTION_DIM], u32)> {
    let mut model = crate::control::planning::EnsembleModel::new(ensemble).with_block(block);
    let action = plan_step(cfg, &mut model, state, mode, storage)?;
    Some((action, model.forwards))
}

/// One control step of a fresh planner configured by `cfg` (its seed one) on the car model `model` from
/// `state` in mode `mode`, reverse-parking reward: the action. `None` if `storage` is too short or `cfg`
/// is invalid.
pub(crate) fn plan_step(
    cfg: crate::control::icem::IcemConfig,
    model: &mut impl crate::control::planning::DynamicsModel,
    state: &[f32; CAR_STATE_DIM],
    mode: crate::control::planning::Exploration,
    storage: &mut [f32],
) -> Option<[f32; CAR_ACTION_DIM]> {
    use crate::control::planning::ModelObjective;
    let low = [-1.0f32; CAR_PLAN_DIM];
    let high = [1.0f32; CAR_PLAN_DIM];
    let mut icem = crate::control::icem::Icem::new(cfg, &low, &high, 1, storage).ok()?;
    let mut action = [0.0f32; CAR_ACTION_DIM];
    let mut obj = ModelObjective::new(
        model,
        state,
        CAR_ACTION_DIM,
        crate::control::reward::Task::car_parking(),
        mode,
    )?;
    icem.plan(&mut obj, &mut action).ok()?;
    Some(action)
}

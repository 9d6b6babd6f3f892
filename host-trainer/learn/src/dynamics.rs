//! The batched dynamics model: the one interface between a learned (or true) model of the plant and the
//! learners that use it. The BNN posterior implements it; SAC trains on it; one-point models (the core's
//! [`DynamicsModel`]) become batch models through [`PerPoint`].

use std::sync::{Mutex, PoisonError};

use pacoh_core::control::planning::DynamicsModel;

/// A batched dynamics model: predictive mean and epistemic std of the next observation.
pub trait BatchModel: Sync {
    /// Dimension of the observation (state) the model predicts.
    fn state_dim(&self) -> usize;
    /// Dimension of the (true) action the model takes.
    fn action_dim(&self) -> usize;
    /// `states` n×ds and `actions` n×da, point after point (row-major); writes n×ds `mean` and `std` of the
    /// next state, original units.
    fn next_state_moments(
        &self,
        states: &[f32],
        actions: &[f32],
        n: usize,
        mean: &mut [f32],
        std: &mut [f32],
    );
}

/// Any one-point [`DynamicsModel`] as a [`BatchModel`], looping over the points (behind a mutex, since
/// `predict` takes `&mut self`; the rollouts call the model from one thread).
pub struct PerPoint<M> {
    model: Mutex<M>,
    state_dim: usize,
    action_dim: usize,
}

impl<M: DynamicsModel + Send> PerPoint<M> {
    /// Wraps `model`, which predicts `state_dim` components from as many and `action_dim` actions.
    pub fn new(model: M, state_dim: usize, action_dim: usize) -> Self {
        Self {
            model: Mutex::new(model),
            state_dim,
            action_dim,
        }
    }

    /// The wrapped model back.
    pub fn into_inner(self) -> M {
        self.model
            .into_inner()
            .unwrap_or_else(PoisonError::into_inner)
    }
}

impl<M: DynamicsModel + Send> BatchModel for PerPoint<M> {
    fn state_dim(&self) -> usize {
        self.state_dim
    }

    fn action_dim(&self) -> usize {
        self.action_dim
    }

    fn next_state_moments(
        &self,
        states: &[f32],
        actions: &[f32],
        n: usize,
        mean: &mut [f32],
        std: &mut [f32],
    ) {
        let (ds, da) = (self.state_dim, self.action_dim);
        let mut model = self.model.lock().unwrap_or_else(PoisonError::into_inner);
        for i in 0..n {
            let pt = i * ds..(i + 1) * ds;
            model.predict(
                &states[pt.clone()],
                &actions[i * da..(i + 1) * da],
                &mut mean[pt.clone()],
                &mut std[pt],
            );
        }
    }
}

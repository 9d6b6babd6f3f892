//! Plant models: the physical systems the controller drives (RC car, pendulum, cart-pole), simulated in `f64`
//! with seeded randomness, behind one interface, [`Plant`].
//!
//! A plant has an internal true state (what the physics integrates) and an *observation* (what the sensors
//! report and what the models learn and the controller sees). Rewards and terminations are computed by
//! `pacoh_core::reward` on the noise-free observation, so the planner on the car and the simulator agree.

/// One control step's outcome.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// Reward of the task for this transition (computed on the noise-free next observation and the action).
    pub reward: f64,
    /// The episode ends here (goal reached, out of bounds, or the step limit).
    pub done: bool,
}

/// A simulated plant with a task: reset, step, observe.
pub trait Plant: Send {
    /// Short name (`car`, `pendulum`, `cartpole`, ...).
    fn name(&self) -> &'static str;
    /// The task (setting) this plant runs, as a name that [`by_name`] accepts back.
    fn task(&self) -> String;
    /// Dimension of the internal state.
    fn state_dim(&self) -> usize;
    /// Dimension of the observation.
    fn obs_dim(&self) -> usize;
    /// Dimension of the action; every component lies in [−1, 1].
    fn action_dim(&self) -> usize;
    /// Control period in seconds.
    fn dt(&self) -> f64;
    /// Steps per episode.
    fn max_steps(&self) -> usize;
    /// Starts a new episode from the task's reset distribution, drawn from `seed`.
    fn reset(&mut self, seed: u64);
    /// The internal state.
    fn state(&self) -> &[f64];
    /// Sets the internal state (for rollouts from a given initial state); errors on a wrong length or a
    /// non-finite value.
    fn set_state(&mut self, state: &[f64]) -> anyhow::Result<()>;
    /// The noise-free observation of the current state.
    fn observe(&self) -> Vec<f64>;
    /// The observation with the sensors' noise, drawn from the plant's own seeded noise stream.
    fn observe_noisy(&mut self) -> Vec<f64>;
    /// Applies `action` (clipped to [−1, 1]) for one control period.
    fn step(&mut self, action: &[f64]) -> Step;
}

//! The pendulum swing-up: Gymnasium's `Pendulum-v1` (a uniform rod of mass m and length l on a motor), the
//! plant behind PACOH-RL's `random-pendulum` and `random-sparse-pendulum` tasks.
//!
//! - State `[θ, ω]`, θ = 0 **upright**, counter-clockwise positive, not wrapped (continuous trajectories).
//! - Observation `[cos θ, sin θ, ω]`, optionally with Gaussian noise ([`Pendulum::with_obs_noise`]; default
//!   none, like the reference).
//! - Action `[torque]` ∈ [−1, 1], scaled to the maximum torque 2 N m (Gym's `max_torque`).
//! - Dynamics, Gym's equations and integrator (symplectic Euler, dt 0.05 s):
//!   `ω ← clip(ω + (3g/(2l)·sin θ + 3/(m l²)·u)·dt, ±8)`, then `θ ← θ + ω·dt`. Defaults g = 10, m = 1, l = 1,
//!   maximum speed 8 rad/s. `3g/(2l)` and `3/(m l²)` are the rod's gravity torque `m g (l/2) sin θ` and the
//!   motor torque divided by its inertia about the pivot, `m l²/3`.
//! - Start hanging down, `θ = π + U(±0.01)`, `ω = 0` (the reference's rllib swing-up starts at π ± 0.01; Gym's
//!   own `reset` draws from the whole circle, which is no swing-up). 250 steps per episode (the reference's
//!   `max_steps`).
//! - Rewards ([`pacoh_core::control::reward`]): dense `−(θ² + 0.1ω²) − 0.001·a²` for `pendulum`; the tolerance reward
//!   plus the sparse action reward (weight 0.1) for `sparse-pendulum`. No early termination.
//! - Tasks: `default`; `random-<seed>`: g, l and m each multiplied by `1.5^U(−3, 3)` (the reference's
//!   `RandomMBPendulumEnv`), drawn in that order.

use anyhow::{Result, bail};
use pacoh_core::control::reward::Task;
use rand::Rng;

use super::{
    Plant, PlantCore, RESET_STREAM, Step, TASK_STREAM, action_component, core_methods,
    log_uniform_factor, parse_random, rng, to_f32,
};

/// Steps per episode.
pub const MAX_STEPS: usize = 250;
/// Half-width of the uniform reset noise on θ around π (rad).
pub const INIT_THETA_HALF_WIDTH: f64 = 0.01;

/// Physical parameters of the pendulum.
#[derive(Clone, Debug, PartialEq)]
pub struct PendulumParams {
    /// Gravity (m/s²).
    pub g: f64,
    /// Mass of the rod (kg).
    pub m: f64,
    /// Length of the rod (m).
    pub l: f64,
    /// Control period and integration step (s).
    pub dt: f64,
    /// Speed limit (rad/s), applied after each velocity update.
    pub max_speed: f64,
    /// Torque at full action (N m).
    pub max_torque: f64,
}

impl Default for PendulumParams {
    /// Gymnasium's `Pendulum-v1` values.
    fn default() -> Self {
        Self {
            g: 10.0,
            m: 1.0,
            l: 1.0,
            dt: 0.05,
            max_speed: 8.0,
            max_torque: 2.0,
        }
    }
}

impl PendulumParams {
    /// One control step from `[θ, ω]` with torque `u` (N m).
    pub fn step(&self, x: &[f64; 2], u: f64) -> [f64; 2] {
        let [theta, omega] = *x;
        let acc =
            3.0 * self.g / (2.0 * self.l) * theta.sin() + 3.0 / (self.m * self.l * self.l) * u;
        let omega = (omega + acc * self.dt).clamp(-self.max_speed, self.max_speed);
        [theta + omega * self.dt, omega]
    }

    /// Mechanical energy divided by the inertia about the pivot: `ω²/2 + 3g/(2l)·cos θ`.
    pub fn energy_per_inertia(&self, x: &[f64; 2]) -> f64 {
        let [theta, omega] = *x;
        0.5 * omega * omega + 3.0 * self.g / (2.0 * self.l) * theta.cos()
    }
}

/// A pendulum task (setting).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PendulumTask {
    /// Gym's parameters.
    Default,
    /// g, l, m randomised from this seed.
    Random(u64),
}

impl PendulumTask {
    /// Parses `default` or `random-<seed>`; the error lists the valid forms.
    pub fn parse(name: &str) -> Result<Self> {
        if name == "default" {
            Ok(PendulumTask::Default)
        } else if let Some(seed) = parse_random(name) {
            Ok(PendulumTask::Random(seed))
        } else {
            bail!("unknown pendulum task '{name}' (valid: default, random-<seed>)")
        }
    }

    /// The task's name ([`PendulumTask::parse`] accepts it back).
    pub fn name(&self) -> String {
        match self {
            PendulumTask::Default => "default".into(),
            PendulumTask::Random(seed) => format!("random-{seed}"),
        }
    }

    /// The task's parameters.
    pub fn params(&self) -> PendulumParams {
        let base = PendulumParams::default();
        match self {
            PendulumTask::Default => base,
            PendulumTask::Random(seed) => {
                let mut r = rng(*seed, TASK_STREAM);
                let mut f = || log_uniform_factor(&mut r, 1.5, 3.0);
                PendulumParams {
                    g: base.g * f(),
                    l: base.l * f(),
                    m: base.m * f(),
                    ..base
                }
            }
        }
    }
}

/// The pendulum plant, dense (`pendulum`) or sparse (`sparse-pendulum`).
#[derive(Clone, Debug)]
pub struct Pendulum {
    task: PendulumTask,
    params: PendulumParams,
    sparse: bool,
    reward: Task,
    core: PlantCore<2, 3>,
}

impl Pendulum {
    /// The pendulum in `task` with the dense or the sparse reward, hanging straight down at rest.
    pub fn new(task: PendulumTask, sparse: bool) -> Self {
        Self {
            params: task.params(),
            task,
            sparse,
            reward: Task::pendulum(sparse),
            core: PlantCore::new([core::f64::consts::PI, 0.0], [0.0; 3]),
        }
    }

    /// Adds Gaussian noise of this std to each observation component in [`Plant::observe_noisy`].
    pub fn with_obs_noise(mut self, std: f64) -> Self {
        self.core.noise_std = [std.max(0.0); 3];
        self
    }

    /// The physical parameters.
    pub fn params(&self) -> &PendulumParams {
        &self.params
    }
}

impl Plant for Pendulum {
    fn state_from_obs(&self, obs: &[f64]) -> Vec<f64> {
        let g = |i: usize| obs.get(i).copied().unwrap_or(0.0);
        vec![g(1).atan2(g(0)), g(2)]
    }

    fn name(&self) -> &'static str {
        if self.sparse {
            "sparse-pendulum"
        } else {
            "pendulum"
        }
    }

    fn state_names(&self) -> &'static [&'static str] {
        &["theta", "omega"]
    }

    fn obs_names(&self) -> &'static [&'static str] {
        &["cos_theta", "sin_theta", "omega"]
    }

    fn action_names(&self) -> &'static [&'static str] {
        &["torque"]
    }

    fn dt(&self) -> f64 {
        self.params.dt
    }

    fn reset_mean(&self) -> Vec<f64> {
        vec![core::f64::consts::PI, 0.0]
    }

    fn reset(&mut self, seed: u64) {
        let mut r = rng(seed, RESET_STREAM);
        let w = INIT_THETA_HALF_WIDTH;
        let state = [core::f64::consts::PI + r.random_range(-w..=w), 0.0];
        self.core.restart(state, seed);
    }

    core_methods!("pendulum", MAX_STEPS);

    fn observe(&self) -> Vec<f64> {
        let [theta, omega] = self.core.state;
        vec![theta.cos(), theta.sin(), omega]
    }

    fn step(&mut self, action: &[f64]) -> Step {
        let a = action_component(action, 0);
        let state = self
            .params
            .step(&self.core.state, a * self.params.max_torque);
        self.core.advance(state);
        let [theta, omega] = self.core.state;
        let obs = to_f32(&[theta.cos(), theta.sin(), omega]);
        let reward = self.reward.reward(&obs, &[a as f32]);
        self.core.outcome(&self.reward, &obs, reward, MAX_STEPS)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::PI;

    #[test]
    fn energy_is_conserved_without_torque() {
        // A 1 rad swing from the bottom (peak speed 3.7 rad/s: no clipping), 20 000 steps (1000 s).
        let p = PendulumParams::default();
        let a = 3.0 * p.g / (2.0 * p.l);
        let x0 = [PI - 1.0, 0.0];
        let e0 = p.energy_per_inertia(&x0);
        let swing = e0 + a; // energy above the bottom
        // Symplectic Euler conserves a nearby energy, H + (dt/2)·a sin θ·ω, to O(dt²), and H itself to
        // O(dt) with no drift; explicit Euler would gain ~75 swing energies in the first 2000 steps alone.
        let modified = |x: &[f64; 2]| p.energy_per_inertia(x) + 0.5 * p.dt * a * x[0].sin() * x[1];
        let m0 = modified(&x0);
        let (mut x, mut max_err, mut max_mod, mut max_speed) = (x0, 0.0f64, 0.0f64, 0.0f64);
        let mut early = 0.0;
        let mut late = 0.0;
        for k in 0..20_000 {
            x = p.step(&x, 0.0);
            let e = p.energy_per_inertia(&x) - e0;
            max_err = max_err.max(e.abs());
            max_mod = max_mod.max((modified(&x) - m0).abs());
            max_speed = max_speed.max(x[1].abs());
            if k < 2000 {
                early += e / 2000.0;
            } else if k >= 18_000 {
                late += e / 2000.0;
            }
        }
        assert!(max_speed < 0.9 * p.max_speed, "{max_speed}");
        assert!(max_err < 0.12 * swing, "energy error {max_err} of {swing}");
        assert!(
            max_mod < 0.003 * swing,
            "modified energy error {max_mod} of {swing}"
        );
        assert!(
            (late - early).abs() < 1e-3 * swing,
            "drift {early} → {late}"
        );
        // And the swing really is a swing: the period is that of a 1 rad swing of the rod, 4K(sin ½)/√15 = 1.730 s.
        let mut x = x0;
        let crossing = (1..200).find(|_| {
            let prev = x;
            x = p.step(&x, 0.0);
            prev[0] < PI && x[0] >= PI
        });
        let quarter = crossing.unwrap() as f64 * p.dt;
        assert!((quarter - 1.730 / 4.0).abs() < 0.051, "{quarter}");
    }

    #[test]
    fn torque_and_clipping() {
        let p = PendulumParams::default();
        // Upright at rest, full torque: ω = 3/(m l²)·2·dt = 0.3, θ = 0.3·dt.
        let x = p.step(&[0.0, 0.0], 2.0);
        assert!((x[1] - 0.3).abs() < 1e-12 && (x[0] - 0.015).abs() < 1e-12);
        assert_eq!(p.step(&[0.0, 7.9], 2.0)[1], 8.0);
        // Through the plant: the action is scaled to the maximum torque and clipped.
        let mut pl = Pendulum::new(PendulumTask::Default, false);
        pl.set_state(&[0.0, 0.0]).unwrap();
        pl.step(&[3.0]);
        assert!((pl.state()[1] - 0.3).abs() < 1e-12);
    }

    #[test]
    fn rewards_at_known_states() {
        // Upright and still after a zero action: dense 0, sparse 1.
        for (sparse, r) in [(false, 0.0), (true, 1.0)] {
            let mut p = Pendulum::new(PendulumTask::Default, sparse);
            p.set_state(&[0.0, 0.0]).unwrap();
            assert_eq!(p.step(&[0.0]).reward, r);
        }
        // Hanging at rest, full torque for one step: ω = 0.3 and θ = π + 0.015 (wrapped: −π + 0.015).
        let mut p = Pendulum::new(PendulumTask::Default, false);
        p.set_state(&[PI, 0.0]).unwrap();
        let r = p.step(&[1.0]).reward;
        let th = -PI + 0.015;
        assert!((r - (-(th * th + 0.1 * 0.09) - 0.001)).abs() < 1e-5, "{r}");
        let mut p = Pendulum::new(PendulumTask::Default, true);
        p.set_state(&[PI, 0.0]).unwrap();
        // The state term is 0 (0.1^{42} is below f32's normal range); the action term 0.1·(0.1^{81} − 1) = −0.1.
        assert!((p.step(&[1.0]).reward + 0.1).abs() < 1e-6);
    }

    #[test]
    fn determinism_and_tasks() {
        let run = |task, seed| {
            let mut p = Pendulum::new(task, false).with_obs_noise(0.01);
            p.reset(seed);
            (0..100)
                .map(|k| {
                    let s = p.step(&[(k as f64 * 0.2).sin()]);
                    (s.reward, p.observe_noisy())
                })
                .collect::<Vec<_>>()
        };
        let t = PendulumTask::Random(5);
        assert_eq!(run(t, 1), run(t, 1));
        assert_ne!(run(t, 1), run(t, 2));
        assert_ne!(run(t, 1), run(PendulumTask::Random(6), 1));
        let p = t.params();
        for (v, b) in [(p.g, 10.0), (p.l, 1.0), (p.m, 1.0)] {
            assert!(v != b && v / b >= 1.5f64.powi(-3) && v / b <= 1.5f64.powi(3));
        }
        let mut pl = Pendulum::new(PendulumTask::Default, false);
        pl.reset(4);
        assert!((pl.state()[0] - PI).abs() <= 0.01 && pl.state()[1] == 0.0);
        // No noise configured: the noisy observation is the exact one.
        assert_eq!(pl.observe_noisy(), pl.observe());
        let dones: Vec<bool> = (0..MAX_STEPS).map(|_| pl.step(&[0.0]).done).collect();
        assert!(dones[..MAX_STEPS - 1].iter().all(|d| !d) && dones[MAX_STEPS - 1]);
    }
}

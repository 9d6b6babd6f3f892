//! The cart-pole swing-up with a continuous force: a cart on a straight track with a uniform rod hinged on
//! top, the plant behind PACOH-RL's `random-cart-pole` tasks and ML-GP's cart-pole grid.
//!
//! The reference runs MuJoCo's PETS cart-pole; this is a MuJoCo-free model with analytic equations of motion,
//! in PILCO's parameterisation (which ML-GP's cart-pole follows), so its pole mass and length mean what
//! ML-GP's task names say.
//!
//! # Model
//!
//! Cart mass `m_c`, pole mass `m_p`, pole **full length** `L` (a uniform rod: centre of mass at `h = L/2`,
//! inertia about the hinge `J = m_p L²/3`), viscous cart friction `b_c` (N s/m), viscous hinge damping `b_p`
//! (N m s/rad), force `F` on the cart. State `[x, θ, ẋ, θ̇]` with **θ = 0 hanging down**, θ = π upright,
//! counter-clockwise positive: the tip is at `(x + L sin θ, −L cos θ)` (the convention of
//! `pacoh_core::control::reward`'s cart-pole reward). From the Lagrangian
//! `T = ½(m_c + m_p)ẋ² + m_p h cos θ·ẋθ̇ + ½Jθ̇²`, `V = −m_p g h cos θ`:
//!
//! ```text
//! (m_c + m_p) ẍ + m_p h cos θ · θ̈ = F − b_c ẋ + m_p h sin θ · θ̇²
//! m_p h cos θ · ẍ + J θ̈          = −m_p g h sin θ − b_p θ̇
//! ```
//!
//! solved as a 2×2 linear system (its determinant `(m_c + m_p)J − (m_p h cos θ)²` is positive for every θ).
//! Without force and friction the energy `T + V` and the horizontal momentum
//! `(m_c + m_p)ẋ + m_p h cos θ·θ̇` are conserved (the tests check both, and the small-oscillation frequency).
//! The hinge damping is an internal torque, so it conserves the momentum too.
//!
//! # Settings and their reasons
//!
//! - Nominal parameters: `m_c = 0.5` kg, `m_p = 0.5` kg, `b_c = 0.1` N s/m, g = 9.81 (PILCO's cart-pole),
//!   `L = 0.6` m (PETS's pole length, the reward's length scale, and the middle of ML-GP's length grid),
//!   `b_p = 0.005` N m s/rad (a light hinge damping, H-UCRL's pendulum friction; nonzero so that the task
//!   distribution's damping factor has something to scale).
//! - Force `F = u·10` N (PILCO's limit; with the nominal 1 kg the cart accelerates at up to 10 m/s², enough to
//!   swing up in two or three pumps, and still enough for ML-GP's heaviest pole).
//! - Control period 0.05 s (20 Hz; 200 steps = 10 s, time to swing up and balance), integrated by classic
//!   RK4 in 10 substeps of 5 ms. With 5 substeps (MuJoCo's 0.01 s step in the PETS model) a nominal pole
//!   spinning over the top at 15–18 rad/s drifts by ~10⁻⁴ of its energy in an episode; with 10 the drift
//!   is ~4·10⁻⁶, and ~10⁻⁴ for the stiffest corner of the task distribution (short, heavy poles on a light
//!   cart spinning at 25–30 rad/s). A step costs 40 derivative evaluations, still microseconds.
//! - Start: hanging down at rest plus independent N(0, 0.1²) on every state component (PETS's reset).
//!   200 steps per episode (the reference's `max_steps`); no early termination (the sparse reward pays
//!   nothing beyond ±2.5 m, the dense one little).
//! - Observation `[x, cos θ, sin θ, ẋ, θ̇]`, optionally noisy ([`CartPole::with_obs_noise`], default none).
//! - Rewards: `cartpole` the dense tip-distance reward, `sparse-cartpole` the binary one, both with the
//!   nominal pole length (the planner needs no task knowledge; see `pacoh_core::control::reward`).
//! - **ML-GP's mode** (`cartpole-mlgp`, [`CartPole::mlgp`]), the setting of "Meta Reinforcement Learning with
//!   Latent Variable Gaussian Processes" (Sæmundsson, Hofmann, Deisenroth, UAI 2018): 10 Hz (RK4 in 20
//!   substeps of 5 ms), 30 steps per episode (3 s), force `F = u·15` N (the paper's limit), the same start
//!   and dense reward. Its success criterion, the tip within 8 cm of the upright tip above the track's
//!   centre for at least the last 10 steps, is [`CartPoleParams::tip_distance`] against
//!   [`MLGP_SUCCESS_RADIUS`].
//!
//! # Tasks ([`CartPoleTask`])
//!
//! - `default`: the nominal parameters.
//! - `random-<seed>`: pole mass, pole length, cart mass and cart friction each multiplied by `1.5^U(−3, 3)`,
//!   the hinge damping by `1.3^U(−3, 3)` (the reference scales MuJoCo's masses and friction by `1.5^U` and
//!   joint damping by `1.3^U`), drawn in that order.
//! - `m<mass>-l<length>`: ML-GP's grid, pole mass and length set, the rest nominal. Training tasks
//!   {0.4, 0.6, 0.8} × {0.6, 0.8} ([`mlgp_train_tasks`]), test tasks {0.7, 0.9} × {0.5, 0.7}
//!   ([`mlgp_test_tasks`]); any positive pair is accepted.

use anyhow::{Result, bail};
use pacoh_core::control::reward::Task;
use rand_distr::{Distribution, StandardNormal};

use super::rk4::rk4;
use super::{
    Plant, PlantCore, RESET_STREAM, Step, TASK_STREAM, action_component, core_methods, grid_name,
    grid_names, log_uniform_factor, parse_grid, parse_random, rng, to_f32,
};

/// Steps per episode.
pub const MAX_STEPS: usize = 200;
/// Standard deviation of the reset noise on each state component.
pub const INIT_STD: f64 = 0.1;
/// Steps per episode in ML-GP's mode (3 s at 10 Hz).
pub const MLGP_MAX_STEPS: usize = 30;
/// ML-GP's success radius (m) around the upright tip.
pub const MLGP_SUCCESS_RADIUS: f64 = 0.08;

/// Physical parameters of the cart-pole (SI units).
#[derive(Clone, Debug, PartialEq)]
pub struct CartPoleParams {
    /// Cart mass (kg).
    pub cart_mass: f64,
    /// Pole mass (kg), a uniform rod.
    pub pole_mass: f64,
    /// Pole full length (m).
    pub pole_length: f64,
    /// Viscous friction between cart and track (N s/m).
    pub cart_friction: f64,
    /// Viscous damping of the hinge (N m s/rad).
    pub pole_damping: f64,
    /// Gravity (m/s²).
    pub g: f64,
    /// Force at full action (N).
    pub max_force: f64,
    /// Control period (s).
    pub dt: f64,
    /// RK4 substeps per control period.
    pub substeps: usize,
}

impl Default for CartPoleParams {
    /// The nominal parameters (module docs).
    fn default() -> Self {
        Self {
            cart_mass: 0.5,
            pole_mass: 0.5,
            pole_length: 0.6,
            cart_friction: 0.1,
            pole_damping: 0.005,
            g: 9.81,
            max_force: 10.0,
            dt: 0.05,
            substeps: 10,
        }
    }
}

impl CartPoleParams {
    /// Time derivative of `[x, θ, ẋ, θ̇]` under force `f` (N).
    pub fn derivative(&self, s: &[f64; 4], f: f64) -> [f64; 4] {
        let [_, theta, xd, thd] = *s;
        let (st, ct) = theta.sin_cos();
        let mt = self.cart_mass + self.pole_mass;
        let h = 0.5 * self.pole_length;
        let j = self.pole_mass * self.pole_length * self.pole_length / 3.0;
        let c = self.pole_mass * h * ct;
        let r1 = f - self.cart_friction * xd + self.pole_mass * h * st * thd * thd;
        let r2 = -self.pole_mass * self.g * h * st - self.pole_damping * thd;
        let det = mt * j - c * c;
        [xd, thd, (j * r1 - c * r2) / det, (mt * r2 - c * r1) / det]
    }

    /// One control period from `s` with force `f` (N).
    pub fn step(&self, s: &[f64; 4], f: f64) -> [f64; 4] {
        rk4(|x| self.derivative(x, f), s, self.dt, self.substeps)
    }

    /// Mechanical energy `T + V` (J), zero potential at the hinge height.
    pub fn energy(&self, s: &[f64; 4]) -> f64 {
        let [_, theta, xd, thd] = *s;
        let h = 0.5 * self.pole_length;
        let j = self.pole_mass * self.pole_length * self.pole_length / 3.0;
        0.5 * (self.cart_mass + self.pole_mass) * xd * xd
            + self.pole_mass * h * theta.cos() * xd * thd
            + 0.5 * j * thd * thd
            - self.pole_mass * self.g * h * theta.cos()
    }

    /// The tip's distance from the upright tip above the track's centre, `(0, L)` (ML-GP's success
    /// criterion).
    pub fn tip_distance(&self, s: &[f64; 4]) -> f64 {
        let [x, theta, ..] = *s;
        let l = self.pole_length;
        (x + l * theta.sin()).hypot(-l * theta.cos() - l)
    }

    /// Horizontal momentum of cart and pole (kg m/s).
    pub fn momentum(&self, s: &[f64; 4]) -> f64 {
        let [_, theta, xd, thd] = *s;
        (self.cart_mass + self.pole_mass) * xd
            + self.pole_mass * 0.5 * self.pole_length * theta.cos() * thd
    }
}

/// A cart-pole task (setting).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CartPoleTask {
    /// The nominal parameters.
    Default,
    /// Randomised from this seed.
    Random(u64),
    /// ML-GP-style pole mass (kg) and length (m), the rest nominal.
    Grid {
        /// Pole mass (kg).
        mass: f64,
        /// Pole length (m).
        length: f64,
    },
}

/// ML-GP's training grid: pole mass × pole length.
const TRAIN_GRID: ([f64; 3], [f64; 2]) = ([0.4, 0.6, 0.8], [0.6, 0.8]);
/// ML-GP's test grid.
const TEST_GRID: ([f64; 2], [f64; 2]) = ([0.7, 0.9], [0.5, 0.7]);

/// ML-GP's six cart-pole training tasks, `m0.4-l0.6` ... `m0.8-l0.8`.
pub fn mlgp_train_tasks() -> Vec<String> {
    grid_names(&TRAIN_GRID.0, &TRAIN_GRID.1)
}

/// ML-GP's four cart-pole test tasks, `m0.7-l0.5` ... `m0.9-l0.7`.
pub fn mlgp_test_tasks() -> Vec<String> {
    grid_names(&TEST_GRID.0, &TEST_GRID.1)
}

impl CartPoleTask {
    /// Parses `default`, `random-<seed>` or `m<mass>-l<length>`; the error lists the valid forms.
    pub fn parse(name: &str) -> Result<Self> {
        if name == "default" {
            return Ok(CartPoleTask::Default);
        }
        if let Some(seed) = parse_random(name) {
            return Ok(CartPoleTask::Random(seed));
        }
        match parse_grid(name) {
            Some((mass, length)) => Ok(CartPoleTask::Grid { mass, length }),
            None => bail!(
                "unknown cart-pole task '{name}' (valid: default, random-<seed>, or m<pole mass>-l<pole length> \
                 with positive kg and m, e.g. m0.4-l0.6)"
            ),
        }
    }

    /// The task's name ([`CartPoleTask::parse`] accepts it back).
    pub fn name(&self) -> String {
        match self {
            CartPoleTask::Default => "default".into(),
            CartPoleTask::Random(seed) => format!("random-{seed}"),
            CartPoleTask::Grid { mass, length } => grid_name(*mass, *length),
        }
    }

    /// The task's parameters.
    pub fn params(&self) -> CartPoleParams {
        let base = CartPoleParams::default();
        match *self {
            CartPoleTask::Default => base,
            CartPoleTask::Random(seed) => {
                let mut r = rng(seed, TASK_STREAM);
                let mut f = |b| log_uniform_factor(&mut r, b, 3.0);
                CartPoleParams {
                    pole_mass: base.pole_mass * f(1.5),
                    pole_length: base.pole_length * f(1.5),
                    cart_mass: base.cart_mass * f(1.5),
                    cart_friction: base.cart_friction * f(1.5),
                    pole_damping: base.pole_damping * f(1.3),
                    ..base
                }
            }
            CartPoleTask::Grid { mass, length } => CartPoleParams {
                pole_mass: mass,
                pole_length: length,
                ..base
            },
        }
    }
}

/// The cart-pole plant, dense (`cartpole`) or sparse (`sparse-cartpole`).
#[derive(Clone, Debug)]
pub struct CartPole {
    task: CartPoleTask,
    params: CartPoleParams,
    sparse: bool,
    mlgp: bool,
    reward: Task,
    core: PlantCore<4, 5>,
}

impl CartPole {
    /// The cart-pole in `task` with the dense or the sparse reward, hanging straight down at rest.
    pub fn new(task: CartPoleTask, sparse: bool) -> Self {
        Self {
            params: task.params(),
            task,
            sparse,
            mlgp: false,
            reward: Task::cart_pole(sparse),
            core: PlantCore::new([0.0; 4], [0.0; 5]),
        }
    }

    /// The cart-pole in `task` in ML-GP's mode (module docs): 10 Hz, 30 steps, 15 N, the dense reward.
    pub fn mlgp(task: CartPoleTask) -> Self {
        let mut p = Self::new(task, false);
        p.params.dt = 0.1;
        p.params.substeps = 20;
        p.params.max_force = 15.0;
        p.mlgp = true;
        p
    }

    fn episode_steps(&self) -> usize {
        if self.mlgp { MLGP_MAX_STEPS } else { MAX_STEPS }
    }

    /// Adds Gaussian noise of this std to each observation component in [`Plant::observe_noisy`].
    pub fn with_obs_noise(mut self, std: f64) -> Self {
        self.core.noise_std = [std.max(0.0); 5];
        self
    }

    /// The physical parameters.
    pub fn params(&self) -> &CartPoleParams {
        &self.params
    }
}

fn observation(s: &[f64; 4]) -> [f64; 5] {
    let [x, theta, xd, thd] = *s;
    [x, theta.cos(), theta.sin(), xd, thd]
}

impl Plant for CartPole {
    fn state_from_obs(&self, obs: &[f64]) -> Vec<f64> {
        let g = |i: usize| obs.get(i).copied().unwrap_or(0.0);
        vec![g(0), g(2).atan2(g(1)), g(3), g(4)]
    }

    fn name(&self) -> &'static str {
        if self.mlgp {
            "cartpole-mlgp"
        } else if self.sparse {
            "sparse-cartpole"
        } else {
            "cartpole"
        }
    }

    fn state_names(&self) -> &'static [&'static str] {
        &["x", "theta", "x_dot", "theta_dot"]
    }

    fn obs_names(&self) -> &'static [&'static str] {
        &["x", "cos_theta", "sin_theta", "x_dot", "theta_dot"]
    }

    fn action_names(&self) -> &'static [&'static str] {
        &["force"]
    }

    fn dt(&self) -> f64 {
        self.params.dt
    }

    fn reset_mean(&self) -> Vec<f64> {
        vec![0.0; 4]
    }

    fn reset(&mut self, seed: u64) {
        let mut r = rng(seed, RESET_STREAM);
        let state = core::array::from_fn(|_| {
            let z: f64 = StandardNormal.sample(&mut r);
            INIT_STD * z
        });
        self.core.restart(state, seed);
    }

    core_methods!("cartpole", |p| p.episode_steps());

    fn observe(&self) -> Vec<f64> {
        observation(&self.core.state).to_vec()
    }

    fn step(&mut self, action: &[f64]) -> Step {
        let a = action_component(action, 0);
        let state = self
            .params
            .step(&self.core.state, a * self.params.max_force);
        self.core.advance(state);
        let obs = to_f32(&observation(&self.core.state));
        let reward = self.reward.reward(&obs, &[a as f32]);
        self.core
            .outcome(&self.reward, &obs, reward, self.episode_steps())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::PI;

    fn frictionless() -> CartPoleParams {
        CartPoleParams {
            cart_friction: 0.0,
            pole_damping: 0.0,
            ..CartPoleParams::default()
        }
    }

    #[test]
    fn energy_and_momentum_are_conserved_without_force_and_friction() {
        // A wild start: pole at 2 rad spinning fast enough to go over the top, cart moving; 10 s. The nominal
        // cart-pole, then a short heavy pole on the light cart (the stiff corner of the task distribution,
        // spinning at up to 28 rad/s), with the relative tolerances RK4 at 5 ms meets there.
        for (p, tol) in [
            (frictionless(), 1e-5),
            (
                CartPoleParams {
                    pole_length: 0.2,
                    pole_mass: 1.5,
                    ..frictionless()
                },
                1e-3,
            ),
        ] {
            let mut s = [0.1, 2.0, 0.5, -12.0];
            let (e0, p0) = (p.energy(&s), p.momentum(&s));
            let mut min_theta = f64::INFINITY;
            for _ in 0..MAX_STEPS {
                s = p.step(&s, 0.0);
                min_theta = min_theta.min(s[1]);
                assert!(
                    (p.energy(&s) - e0).abs() < tol * (1.0 + e0.abs()),
                    "{} vs {e0}",
                    p.energy(&s)
                );
                assert!(
                    (p.momentum(&s) - p0).abs() < tol * (1.0 + p0.abs()),
                    "{} vs {p0}",
                    p.momentum(&s)
                );
            }
            // The pole went over the top (past upright at θ = −π).
            assert!(min_theta < -PI, "{min_theta}");
        }
    }

    #[test]
    fn random_tasks_stay_finite_and_passive() {
        // Across the task distribution (stiff corners included), full random forcing stays finite, and with
        // no force the energy never grows (friction and damping only dissipate).
        use rand::Rng;
        let mut r = rng(1, 0);
        for seed in 0..30 {
            let p = CartPoleTask::Random(seed).params();
            let mut s = [0.0, 0.5, 0.0, 0.0];
            for _ in 0..MAX_STEPS {
                s = p.step(&s, p.max_force * r.random_range(-1.0..=1.0));
                assert!(s.iter().all(|v| v.is_finite()), "{seed}: {s:?}");
            }
            let mut e = p.energy(&s);
            for _ in 0..MAX_STEPS {
                s = p.step(&s, 0.0);
                assert!(p.energy(&s) <= e + 1e-6 * (1.0 + e.abs()), "{seed}");
                e = p.energy(&s);
            }
        }
    }

    #[test]
    fn damping_dissipates_and_keeps_momentum() {
        let p = CartPoleParams {
            cart_friction: 0.0,
            pole_damping: 0.02,
            ..CartPoleParams::default()
        };
        let mut s = [0.0, 1.0, 0.3, 0.0];
        let (mut e, p0) = (p.energy(&s), p.momentum(&s));
        for _ in 0..100 {
            s = p.step(&s, 0.0);
            assert!(p.energy(&s) <= e + 1e-9);
            assert!((p.momentum(&s) - p0).abs() < 1e-7);
            e = p.energy(&s);
        }
        // Cart friction alone brakes the cart: momentum decays.
        let p = CartPoleParams::default();
        let mut s = [0.0, 0.0, 1.0, 0.0];
        for _ in 0..20 {
            s = p.step(&s, 0.0);
        }
        assert!(
            p.momentum(&s) < 0.95 && p.momentum(&s) > 0.5,
            "{}",
            p.momentum(&s)
        );
    }

    #[test]
    fn small_oscillation_frequency_of_a_rod_on_a_free_cart() {
        // Linearised: ω² = m_p g h / (J − (m_p h)²/(m_c + m_p)) = 1.4715 / 0.0375 = 39.24 for the nominal
        // cart-pole; a point-mass pole or a fixed pivot would give another frequency.
        let p = frictionless();
        let w = 39.24f64.sqrt();
        let th0 = 1e-3;
        let mut s = [0.0, th0, 0.0, 0.0];
        for k in 1..=40 {
            s = p.step(&s, 0.0);
            let t = k as f64 * p.dt;
            assert!(
                (s[1] - th0 * (w * t).cos()).abs() < 1e-5 * th0 * 100.0,
                "t {t}: {}",
                s[1]
            );
        }
    }

    #[test]
    fn force_pushes_the_cart_and_swings_the_pole_back() {
        let p = CartPoleParams::default();
        let d = p.derivative(&[0.0; 4], 10.0);
        // At rest hanging down: ẍ = 4F/(4(m_c + m_p) − 3m_p) = 40/2.5, θ̈ = −3ẍ/(2L).
        assert!(
            (d[2] - 16.0).abs() < 1e-12 && (d[3] + 3.0 * 16.0 / 1.2).abs() < 1e-12,
            "{d:?}"
        );
        // Upright, a push to the right makes the pole fall the other way: θ̈ > 0 (towards θ > π).
        let d = p.derivative(&[0.0, PI, 0.0, 0.0], 10.0);
        assert!(d[2] > 0.0 && d[3] > 0.0, "{d:?}");
    }

    #[test]
    fn rewards_at_known_states() {
        // Upright over the centre at rest: dense 1 and sparse 1 (no action).
        for sparse in [false, true] {
            let mut c = CartPole::new(CartPoleTask::Default, sparse);
            c.set_state(&[0.0, PI, 0.0, 0.0]).unwrap();
            let r = c.step(&[0.0]).reward;
            assert!((r - 1.0).abs() < 1e-5, "{r}");
        }
        // Hanging at rest with no force (the state stays put): dense e^−4, sparse 0.
        let mut c = CartPole::new(CartPoleTask::Default, false);
        let r = c.step(&[0.0]).reward;
        assert!((r - (-4.0f64).exp()).abs() < 1e-6, "{r}");
        let mut c = CartPole::new(CartPoleTask::Default, true);
        assert_eq!(c.step(&[0.0]).reward, 0.0);
        // The dense reward uses the nominal length even for a longer pole: upright still pays 1.
        let mut c = CartPole::new(CartPoleTask::parse("m0.6-l0.8").unwrap(), false);
        c.set_state(&[0.0, PI, 0.0, 0.0]).unwrap();
        assert!((c.step(&[-1.0]).reward - (1.0 - 0.01)).abs() < 1e-4);
    }

    #[test]
    fn determinism_and_tasks() {
        let run = |task, seed| {
            let mut c = CartPole::new(task, false).with_obs_noise(0.01);
            c.reset(seed);
            (0..60)
                .map(|k| {
                    let s = c.step(&[(k as f64 * 0.3).sin()]);
                    (s.reward, c.observe_noisy())
                })
                .collect::<Vec<_>>()
        };
        let t = CartPoleTask::Random(2);
        assert_eq!(run(t, 1), run(t, 1));
        assert_ne!(run(t, 1), run(t, 2));
        let p = t.params();
        let b = CartPoleParams::default();
        for (v, b, base) in [
            (p.pole_mass, b.pole_mass, 1.5),
            (p.pole_length, b.pole_length, 1.5),
            (p.cart_mass, b.cart_mass, 1.5),
            (p.cart_friction, b.cart_friction, 1.5),
            (p.pole_damping, b.pole_damping, 1.3f64),
        ] {
            let f: f64 = v / b;
            assert!(v != b && f >= base.powi(-3) && f <= base.powi(3), "{v} {b}");
        }
        assert_eq!(
            mlgp_train_tasks(),
            [
                "m0.4-l0.6",
                "m0.4-l0.8",
                "m0.6-l0.6",
                "m0.6-l0.8",
                "m0.8-l0.6",
                "m0.8-l0.8"
            ]
        );
        assert_eq!(
            mlgp_test_tasks(),
            ["m0.7-l0.5", "m0.7-l0.7", "m0.9-l0.5", "m0.9-l0.7"]
        );
        for n in mlgp_train_tasks().iter().chain(&mlgp_test_tasks()) {
            assert_eq!(&CartPoleTask::parse(n).unwrap().name(), n);
        }
        let g = CartPoleTask::parse("m0.90-l0.5").unwrap();
        assert_eq!(g.name(), "m0.9-l0.5");
        assert_eq!((g.params().pole_mass, g.params().pole_length), (0.9, 0.5));
        for bad in [
            "m0-l0.5",
            "m0.5",
            "m0.5-l",
            "m0.5-linf",
            "x0.5-l0.5",
            "mNaN-l1",
        ] {
            assert!(CartPoleTask::parse(bad).is_err(), "{bad}");
        }
        // Reset noise is small and centred on hanging down.
        let mut c = CartPole::new(CartPoleTask::Default, false);
        c.reset(3);
        assert!(c.state().iter().all(|v| v.abs() < 0.5) && c.state() != [0.0; 4]);
    }

    #[test]
    fn mlgp_mode_runs_thirty_steps_at_ten_hertz_with_fifteen_newtons() {
        let mut p = CartPole::mlgp(CartPoleTask::parse("m0.7-l0.5").unwrap());
        assert_eq!(
            (p.name(), p.dt(), p.max_steps()),
            ("cartpole-mlgp", 0.1, 30)
        );
        assert_eq!(p.params().max_force, 15.0);
        // full force from rest for one period: at first ẍ = F / (m_c + m_p − (m_p h)²/J) = F / (m_c + m_p/4)
        // (the hanging rod swings back), so x ≈ ½ ẍ dt²
        p.set_state(&[0.0; 4]).unwrap();
        p.step(&[1.0]);
        let x = p.state()[0];
        let free = 0.5 * 15.0 / (0.5 + 0.7 / 4.0) * 0.01;
        assert!((x - free).abs() < 0.1 * free, "{x} vs {free}");
        p.reset(2);
        let dones: Vec<bool> = (0..MLGP_MAX_STEPS).map(|_| p.step(&[0.2]).done).collect();
        assert!(dones[..MLGP_MAX_STEPS - 1].iter().all(|d| !d) && dones[MLGP_MAX_STEPS - 1]);
        // the success distance: zero upright over the centre, twice the length hanging down
        let q = p.params();
        assert!(q.tip_distance(&[0.0, PI, 0.0, 0.0]) < 1e-12);
        assert!((q.tip_distance(&[0.0; 4]) - 2.0 * q.pole_length).abs() < 1e-12);
        // the original mode is unchanged
        let c = CartPole::new(CartPoleTask::Default, false);
        assert_eq!(
            (c.dt(), c.max_steps(), c.params().max_force),
            (0.05, MAX_STEPS, 10.0)
        );
    }
}

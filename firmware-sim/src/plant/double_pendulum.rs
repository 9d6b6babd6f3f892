//! The double-pendulum swing-up with two torques: two uniform rods hinged in series, the second plant of
//! "Meta Reinforcement Learning with Latent Variable Gaussian Processes" (S. Sæmundsson, K. Hofmann,
//! M. P. Deisenroth, UAI 2018), whose tasks vary the inner link's mass and length.
//!
//! The paper simulated in DART and gives only the varied parameters, the torque limit and the success
//! radius. Everything else is PILCO's double pendulum ("PILCO: A Model-Based and Data-Efficient Approach to
//! Policy Search", Deisenroth and Rasmussen, ICML 2011): uniform rods of 0.5 kg and 0.5 m, no joint friction,
//! and the two torques acting on the two absolute angles. The equations below are derived here from the
//! Lagrangian.
//!
//! # Model
//!
//! Link `i` has mass `m_i`, length `l_i`, and its centre of mass at half its length. Its inertia about that
//! centre is `m_i l_i²/12`. The absolute angles `θ_i` are measured from the upward vertical, **θ = 0
//! upright**, with the tip of link 1 at `(l₁ sin θ₁, l₁ cos θ₁)`. State `[θ₁, θ₂, θ̇₁, θ̇₂]`. With
//! `a₁₁ = (m₁/3 + m₂) l₁²`, `a₂₂ = m₂ l₂²/3`, `a₁₂ = ½ m₂ l₁ l₂ cos(θ₁ − θ₂)`:
//!
//! ```text
//! a₁₁ θ̈₁ + a₁₂ θ̈₂ = τ₁ − b₁θ̇₁ + (½m₁ + m₂) g l₁ sin θ₁ − ½ m₂ l₁ l₂ sin(θ₁ − θ₂) θ̇₂²
//! a₁₂ θ̈₁ + a₂₂ θ̈₂ = τ₂ − b₂θ̇₂ + ½ m₂ l₂ (g sin θ₂ + l₁ sin(θ₁ − θ₂) θ̇₁²)
//! ```
//!
//! This is solved as a 2 × 2 linear system. Its determinant `a₁₁a₂₂ − a₁₂²` is positive for every angle.
//! Without torque and friction the energy `T + V` is conserved: the tests check it, and also the
//! mirror symmetry and the integrator's order.
//!
//! # Settings and their reasons
//!
//! - Control period 0.1 s (the paper's 10 Hz), 30 steps per episode (3 s). The period is integrated by
//!   classic RK4 in 40 substeps of 2.5 ms. A chaotic free swing reaching 24 rad/s drifts in energy by
//!   2·10⁻⁴ over 10 s with 20 substeps, 7·10⁻⁶ with 40 and 2·10⁻⁷ with 80 (measured, relative to 1 + E).
//! - Torques `τ = a · 4` N m per joint (the paper's limit).
//! - Start: hanging down at rest (`θ₁ = θ₂ = π`) plus independent N(0, 0.1²) on every state component.
//! - Observation `[cos θ₁, sin θ₁, cos θ₂, sin θ₂, θ̇₁, θ̇₂]`; reward `pacoh_core::control::reward`'s dense
//!   tip reward with the nominal link lengths.
//! - Success, as the paper defines it: the outer tip within 0.22 m of `(0, l₁ + l₂)` for at least the last
//!   10 steps of an episode ([`DoublePendulumParams::tip_distance`], [`SUCCESS_RADIUS`]).
//!
//! # Tasks ([`DoublePendulumTask`])
//!
//! - `default`: the nominal parameters.
//! - `random-<seed>`: the inner link's mass and length each multiplied by `1.5^U(−1, 1)`.
//! - `m<mass>-l<length>`: ML-GP's grid, with the inner link's mass and length set and the rest nominal.
//!   The training tasks are {0.5, 0.7} × {0.4, 0.5, 0.7} ([`mlgp_train_tasks`]) and the test tasks
//!   {0.6, 0.8} × {0.6, 0.8} ([`mlgp_test_tasks`]). Any positive pair is accepted.

use anyhow::{Result, bail};
use pacoh_core::control::reward::Task;
use rand_distr::{Distribution, StandardNormal};

use super::rk4::rk4;
use super::{
    Plant, PlantCore, RESET_STREAM, Step, TASK_STREAM, action_component, core_methods, grid_name,
    grid_names, log_uniform_factor, parse_grid, parse_random, rng, to_f32,
};

/// Steps per episode (3 s at 10 Hz).
pub const MAX_STEPS: usize = 30;
/// Standard deviation of the reset noise on each state component.
pub const INIT_STD: f64 = 0.1;
/// The paper's success radius (m) around the upright outer tip.
pub const SUCCESS_RADIUS: f64 = 0.22;

/// Physical parameters of the double pendulum (SI units).
#[derive(Clone, Debug, PartialEq)]
pub struct DoublePendulumParams {
    /// Inner link mass (kg), a uniform rod.
    pub m1: f64,
    /// Outer link mass (kg).
    pub m2: f64,
    /// Inner link length (m).
    pub l1: f64,
    /// Outer link length (m).
    pub l2: f64,
    /// Viscous friction of the inner joint (N m s/rad).
    pub b1: f64,
    /// Viscous friction of the outer joint (N m s/rad).
    pub b2: f64,
    /// Gravity (m/s²).
    pub g: f64,
    /// Torque at full action (N m), both joints.
    pub max_torque: f64,
    /// Control period (s).
    pub dt: f64,
    /// RK4 substeps per control period.
    pub substeps: usize,
}

impl Default for DoublePendulumParams {
    /// The nominal parameters (module docs).
    fn default() -> Self {
        Self {
            m1: 0.5,
            m2: 0.5,
            l1: 0.5,
            l2: 0.5,
            b1: 0.0,
            b2: 0.0,
            g: 9.81,
            max_torque: 4.0,
            dt: 0.1,
            substeps: 40,
        }
    }
}

impl DoublePendulumParams {
    /// Time derivative of `[θ₁, θ₂, θ̇₁, θ̇₂]` under torques `tau` (N m).
    pub fn derivative(&self, s: &[f64; 4], tau: [f64; 2]) -> [f64; 4] {
        let [t1, t2, w1, w2] = *s;
        let Self {
            m1, m2, l1, l2, g, ..
        } = *self;
        let (s12, c12) = (t1 - t2).sin_cos();
        let a11 = (m1 / 3.0 + m2) * l1 * l1;
        let a22 = m2 * l2 * l2 / 3.0;
        let a12 = 0.5 * m2 * l1 * l2 * c12;
        let r1 = tau[0] - self.b1 * w1 + (0.5 * m1 + m2) * g * l1 * t1.sin()
            - 0.5 * m2 * l1 * l2 * s12 * w2 * w2;
        let r2 = tau[1] - self.b2 * w2 + 0.5 * m2 * l2 * (g * t2.sin() + l1 * s12 * w1 * w1);
        let det = a11 * a22 - a12 * a12;
        [
            w1,
            w2,
            (a22 * r1 - a12 * r2) / det,
            (a11 * r2 - a12 * r1) / det,
        ]
    }

    /// One control period from `s` with torques `tau` (N m).
    pub fn step(&self, s: &[f64; 4], tau: [f64; 2]) -> [f64; 4] {
        rk4(|x| self.derivative(x, tau), s, self.dt, self.substeps)
    }

    /// Mechanical energy `T + V` (J), zero potential at the inner hinge's height.
    pub fn energy(&self, s: &[f64; 4]) -> f64 {
        let [t1, t2, w1, w2] = *s;
        let Self {
            m1, m2, l1, l2, g, ..
        } = *self;
        let t = 0.5 * (m1 / 3.0 + m2) * l1 * l1 * w1 * w1
            + 0.5 * (m2 * l2 * l2 / 3.0) * w2 * w2
            + 0.5 * m2 * l1 * l2 * (t1 - t2).cos() * w1 * w2;
        let v = g * ((0.5 * m1 + m2) * l1 * t1.cos() + 0.5 * m2 * l2 * t2.cos());
        t + v
    }

    /// The outer tip's position `(x, y)` relative to the inner hinge.
    pub fn tip(&self, s: &[f64; 4]) -> [f64; 2] {
        [
            self.l1 * s[0].sin() + self.l2 * s[1].sin(),
            self.l1 * s[0].cos() + self.l2 * s[1].cos(),
        ]
    }

    /// The outer tip's distance from its upright position `(0, l₁ + l₂)` (the success criterion's).
    pub fn tip_distance(&self, s: &[f64; 4]) -> f64 {
        let [x, y] = self.tip(s);
        x.hypot(y - self.l1 - self.l2)
    }
}

/// A double-pendulum task (setting).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DoublePendulumTask {
    /// The nominal parameters.
    Default,
    /// Randomised from this seed.
    Random(u64),
    /// ML-GP's inner-link mass (kg) and length (m), the rest nominal.
    Grid {
        /// Inner link mass (kg).
        mass: f64,
        /// Inner link length (m).
        length: f64,
    },
}

/// ML-GP's training grid: inner mass × inner length.
const TRAIN_GRID: ([f64; 2], [f64; 3]) = ([0.5, 0.7], [0.4, 0.5, 0.7]);
/// ML-GP's test grid.
const TEST_GRID: ([f64; 2], [f64; 2]) = ([0.6, 0.8], [0.6, 0.8]);

/// ML-GP's six double-pendulum training tasks, `m0.5-l0.4` ... `m0.7-l0.7`.
pub fn mlgp_train_tasks() -> Vec<String> {
    grid_names(&TRAIN_GRID.0, &TRAIN_GRID.1)
}

/// ML-GP's four double-pendulum test tasks, `m0.6-l0.6` ... `m0.8-l0.8`.
pub fn mlgp_test_tasks() -> Vec<String> {
    grid_names(&TEST_GRID.0, &TEST_GRID.1)
}

impl DoublePendulumTask {
    /// Parses `default`, `random-<seed>` or `m<mass>-l<length>`; the error lists the valid forms.
    pub fn parse(name: &str) -> Result<Self> {
        if name == "default" {
            return Ok(Self::Default);
        }
        if let Some(seed) = parse_random(name) {
            return Ok(Self::Random(seed));
        }
        match parse_grid(name) {
            Some((mass, length)) => Ok(Self::Grid { mass, length }),
            None => bail!(
                "unknown double-pendulum task '{name}' (valid: default, random-<seed>, or \
                 m<inner mass>-l<inner length> with positive kg and m, e.g. m0.5-l0.4)"
            ),
        }
    }

    /// The task's name ([`DoublePendulumTask::parse`] accepts it back).
    pub fn name(&self) -> String {
        match self {
            Self::Default => "default".into(),
            Self::Random(seed) => format!("random-{seed}"),
            Self::Grid { mass, length } => grid_name(*mass, *length),
        }
    }

    /// The task's parameters.
    pub fn params(&self) -> DoublePendulumParams {
        let base = DoublePendulumParams::default();
        match *self {
            Self::Default => base,
            Self::Random(seed) => {
                let mut r = rng(seed, TASK_STREAM);
                let mut f = |b| log_uniform_factor(&mut r, b, 1.0);
                DoublePendulumParams {
                    m1: base.m1 * f(1.5),
                    l1: base.l1 * f(1.5),
                    ..base
                }
            }
            Self::Grid { mass, length } => DoublePendulumParams {
                m1: mass,
                l1: length,
                ..base
            },
        }
    }
}

/// The double-pendulum plant (`double-pendulum`).
#[derive(Clone, Debug)]
pub struct DoublePendulum {
    task: DoublePendulumTask,
    params: DoublePendulumParams,
    reward: Task,
    core: PlantCore<4, 6>,
}

impl DoublePendulum {
    /// The double pendulum in `task`, hanging straight down at rest.
    pub fn new(task: DoublePendulumTask) -> Self {
        Self {
            params: task.params(),
            task,
            reward: Task::double_pendulum(),
            core: PlantCore::new(DOWN, [0.0; 6]),
        }
    }

    /// The physical parameters.
    pub fn params(&self) -> &DoublePendulumParams {
        &self.params
    }
}

/// Hanging down at rest.
const DOWN: [f64; 4] = [core::f64::consts::PI, core::f64::consts::PI, 0.0, 0.0];

fn observation(s: &[f64; 4]) -> [f64; 6] {
    let [t1, t2, w1, w2] = *s;
    [t1.cos(), t1.sin(), t2.cos(), t2.sin(), w1, w2]
}

impl Plant for DoublePendulum {
    fn state_from_obs(&self, obs: &[f64]) -> Vec<f64> {
        let g = |i: usize| obs.get(i).copied().unwrap_or(0.0);
        vec![g(1).atan2(g(0)), g(3).atan2(g(2)), g(4), g(5)]
    }

    fn name(&self) -> &'static str {
        "double-pendulum"
    }

    fn state_names(&self) -> &'static [&'static str] {
        &["theta1", "theta2", "theta1_dot", "theta2_dot"]
    }

    fn obs_names(&self) -> &'static [&'static str] {
        &[
            "cos_theta1",
            "sin_theta1",
            "cos_theta2",
            "sin_theta2",
            "theta1_dot",
            "theta2_dot",
        ]
    }

    fn action_names(&self) -> &'static [&'static str] {
        &["torque1", "torque2"]
    }

    fn dt(&self) -> f64 {
        self.params.dt
    }

    fn reset_mean(&self) -> Vec<f64> {
        DOWN.to_vec()
    }

    fn reset(&mut self, seed: u64) {
        let mut r = rng(seed, RESET_STREAM);
        let state = core::array::from_fn(|i| {
            let z: f64 = StandardNormal.sample(&mut r);
            DOWN[i] + INIT_STD * z
        });
        self.core.restart(state, seed);
    }

    core_methods!("double-pendulum", MAX_STEPS);

    fn observe(&self) -> Vec<f64> {
        observation(&self.core.state).to_vec()
    }

    fn step(&mut self, action: &[f64]) -> Step {
        let a = [action_component(action, 0), action_component(action, 1)];
        let tau = a.map(|v| v * self.params.max_torque);
        let state = self.params.step(&self.core.state, tau);
        self.core.advance(state);
        let obs = to_f32(&observation(&self.core.state));
        let reward = self.reward.reward(&obs, &[a[0] as f32, a[1] as f32]);
        self.core.outcome(&self.reward, &obs, reward, MAX_STEPS)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frictionless_cases() -> Vec<DoublePendulumParams> {
        vec![
            DoublePendulumParams::default(),
            DoublePendulumTask::Grid {
                mass: 0.8,
                length: 0.4,
            }
            .params(),
        ]
    }

    #[test]
    fn energy_is_conserved_without_torque() {
        for p in frictionless_cases() {
            // a chaotic start: both links well off vertical and spinning
            let mut s = [2.0, -1.0, 3.0, -5.0];
            let e0 = p.energy(&s);
            for _ in 0..100 {
                s = p.step(&s, [0.0, 0.0]);
                let e = p.energy(&s);
                assert!((e - e0).abs() < 2e-5 * (1.0 + e0.abs()), "{e} vs {e0}");
            }
        }
    }

    #[test]
    fn a_constant_torque_does_the_work_it_should() {
        // energy gained = ∫ τ·θ̇ dt = τ₁ Δθ₁ + τ₂ Δθ₂ for constant torques
        let p = DoublePendulumParams::default();
        let tau = [0.7, -0.4];
        let mut s = [0.3, 0.2, 0.0, 0.0];
        let (e0, s0) = (p.energy(&s), s);
        for _ in 0..10 {
            s = p.step(&s, tau);
        }
        let work = tau[0] * (s[0] - s0[0]) + tau[1] * (s[1] - s0[1]);
        assert!(
            (p.energy(&s) - e0 - work).abs() < 1e-4 * work.abs(),
            "{} vs {work}",
            p.energy(&s) - e0
        );
    }

    #[test]
    fn the_mirror_image_of_a_trajectory_is_a_trajectory() {
        let p = DoublePendulumParams::default();
        let (mut a, mut b) = ([0.4, -0.9, 1.0, 0.5], [-0.4, 0.9, -1.0, -0.5]);
        for k in 0..30 {
            let tau = [(k as f64 * 0.3).sin() * 2.0, 1.0];
            a = p.step(&a, tau);
            b = p.step(&b, [-tau[0], -tau[1]]);
            for i in 0..4 {
                assert!((a[i] + b[i]).abs() < 1e-9, "step {k}: {a:?} vs {b:?}");
            }
        }
    }

    #[test]
    fn rk4_is_fourth_order_on_the_double_pendulum() {
        let base = DoublePendulumParams::default();
        let s0 = [2.5, 2.0, 1.0, -1.0];
        let run = |substeps: usize| {
            let p = DoublePendulumParams {
                substeps,
                ..base.clone()
            };
            p.step(&s0, [0.5, -0.5])
        };
        let exact = run(1280);
        let err = |s: [f64; 4]| (0..4).map(|i| (s[i] - exact[i]).abs()).fold(0.0, f64::max);
        let (e1, e2) = (err(run(10)), err(run(20)));
        let ratio = e1 / e2;
        assert!(
            (11.0..22.0).contains(&ratio),
            "error ratio {ratio} ({e1} → {e2})"
        );
    }

    #[test]
    fn upright_is_an_equilibrium_and_hanging_is_stable() {
        let p = DoublePendulumParams::default();
        let up = p.step(&[0.0; 4], [0.0, 0.0]);
        assert!(up.iter().all(|v| v.abs() < 1e-12), "{up:?}");
        // a small push off hanging swings back and forth around π
        let mut s = [
            core::f64::consts::PI + 0.05,
            core::f64::consts::PI,
            0.0,
            0.0,
        ];
        for _ in 0..30 {
            s = p.step(&s, [0.0, 0.0]);
            assert!((s[0] - core::f64::consts::PI).abs() < 0.2, "{s:?}");
        }
        assert_eq!(p.tip_distance(&[0.0; 4]), 0.0);
        assert!((p.tip_distance(&DOWN) - 2.0).abs() < 1e-12);
    }

    #[test]
    fn tasks_parse_round_trip_and_randomise_the_inner_link_only() {
        for n in mlgp_train_tasks().iter().chain(&mlgp_test_tasks()) {
            assert_eq!(&DoublePendulumTask::parse(n).unwrap().name(), n);
        }
        assert_eq!(mlgp_train_tasks().len(), 6);
        assert_eq!(mlgp_test_tasks()[0], "m0.6-l0.6");
        let base = DoublePendulumParams::default();
        for seed in 0..50 {
            let p = DoublePendulumTask::Random(seed).params();
            for (v, b) in [(p.m1, base.m1), (p.l1, base.l1)] {
                assert!(
                    (b / 1.5 - 1e-12..=b * 1.5 + 1e-12).contains(&v),
                    "{seed}: {v}"
                );
            }
            assert_eq!((p.m2, p.l2), (base.m2, base.l2));
        }
        assert!(DoublePendulumTask::parse("m-1-l0.5").is_err());
        assert!(DoublePendulumTask::parse("boat").is_err());
    }

    #[test]
    fn reset_is_seeded_around_hanging_down() {
        let mut p = DoublePendulum::new(DoublePendulumTask::Default);
        p.reset(3);
        let a = p.state().to_vec();
        p.reset(3);
        assert_eq!(a, p.state());
        p.reset(4);
        assert_ne!(a, p.state());
        assert!((a[0] - core::f64::consts::PI).abs() < 0.5);
        // the observation round-trips to the state (angles wrapped)
        let back = p.state_from_obs(&p.observe());
        let s = p.state();
        for i in 0..4 {
            let d = back[i] - s[i];
            let d = if i < 2 { d.sin() } else { d };
            assert!(d.abs() < 1e-12);
        }
    }

    #[test]
    fn upright_earns_the_most_and_an_episode_is_thirty_steps() {
        let mut p = DoublePendulum::new(DoublePendulumTask::Default);
        p.set_state(&[0.0; 4]).unwrap();
        let up = p.step(&[0.0, 0.0]).reward;
        assert!((up - 1.0).abs() < 1e-6, "{up}");
        p.reset(1);
        let dones: Vec<bool> = (0..MAX_STEPS).map(|_| p.step(&[0.3, -0.3]).done).collect();
        assert!(dones[..MAX_STEPS - 1].iter().all(|d| !d) && dones[MAX_STEPS - 1]);
        assert!(p.step(&[0.0, 0.0]).reward < 0.1);
    }
}

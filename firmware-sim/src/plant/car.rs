//! The RC car: a blended kinematic/dynamic bicycle with simplified Pacejka lateral tyre forces (the model of
//! the reference simulator, `lasgroup/model-based-meta-rl:lib/environments/rccar_envs/envs/dynamics_model.py`,
//! with its fitted tyre-model parameters), on the reverse-parking task.
//!
//! # State, action, time
//!
//! - State `[x, y, θ, v_x, v_y, ω]`: position (m) and heading (rad) in the arena, and **body-frame**
//!   velocities (forward and leftward m/s, yaw rate rad/s). The reference env stores global-frame velocities
//!   and rotates them into the body frame before each integration and back after; we keep the body frame,
//!   which is what the bicycle integrates, and save the two rotations. θ is not wrapped (continuous
//!   trajectories; the reward wraps the heading error).
//! - Observation = state plus Gaussian noise of std `0.05·exp([−3.317, −3.734, −2.708, −2.784, −2.707,
//!   −1.445])` ≈ [0.0018, 0.0012, 0.0033, 0.0031, 0.0033, 0.0118] (the reference's). The reference adds it to
//!   global-frame velocities; ours goes on the body-frame ones (the two velocity stds are almost equal, so the
//!   distribution barely differs).
//! - Action `[steering, throttle]` ∈ [−1, 1]²: steering angle `δ = steering·0.5739077` rad, motor duty
//!   `d = throttle`. The reference *env* takes `[throttle, steering]` and flips it for the model; we keep the
//!   model's order everywhere.
//! - Control period 1/30 s integrated by classic RK4 in 3 substeps of 1/90 s (the reference's substep; its
//!   RK variant is not classic RK4, see [`super::rk4`]). After each control step the body-frame velocities
//!   are clipped to ±[8, 8, 15] (the reference clips its global-frame ones; per-component clipping is not
//!   rotation invariant, but the limits are far beyond what the parking task reaches).
//! - Reset: `(−1.04, −1.42, π/2)` plus U(±0.10) m on each position, U(±0.1π) on θ, and velocities
//!   N(0, σ²) with **standard deviations** σ = [0.005, 0.005, 0.02] (the reference multiplies a standard
//!   normal by these numbers, so they are stds, not variances). 200 steps per episode.
//!
//! # Dynamics
//!
//! With `α_f = δ − atan((ω l_f + v_y)/(v_x + 10⁻⁶))`, `α_r = atan((ω l_r − v_y)/(v_x + 10⁻⁶))`,
//! `F_fy = D_f g·sin(C_f atan(B_f α_f))`, `F_ry = D_r g·sin(C_r atan(B_r α_r))` and the motor force
//! `F_rx = c_m1 d − c_m2² v_x − c_d² v_x|v_x|`:
//!
//! - dynamic: `v̇_x = (F_rx − F_fy sin δ + m v_y ω)/m`, `v̇_y = (F_ry + F_fy cos δ − m v_x ω)/m`,
//!   `ω̇ = (F_fy l_f cos δ − F_ry l_r)/I`;
//! - kinematic: `v̇_x = cos β·F_rx/m` with `β = atan(tan δ/(l_f + l_r))`, and `v_y`, `ω` relaxed within one
//!   substep `h` towards `l_r sin β·v_x` and `sin β·v_x`: `v̇_y = (l_r v_x sin β − v_y)/h`,
//!   `ω̇ = (v_x sin β − ω)/h` (the reference's model, including its `β`, which is not the textbook slip angle:
//!   `sin β ≈ tan δ/(l_f + l_r)` at small δ, so `ω ≈ v_x tan δ/L`, the textbook yaw rate, saturating at large
//!   δ; the fitted parameters belong to this form);
//! - both: `ẋ = v_x cos θ − v_y sin θ`, `ẏ = v_x sin θ + v_y cos θ`, `θ̇ = ω`;
//! - blend: `λ = clip((v_x − ub²)/(lb² + 10⁻⁶), 0, 1)`, derivative `λ·dynamic + (1 − λ)·kinematic`. With the
//!   fitted bounds (lb = −0.00057009, ub = −0.07274915) λ rises from 0 to 1 between v_x = 5.292 and
//!   5.294 mm/s: the car is dynamic when driving forward and kinematic when (nearly) stopped or **reversing**,
//!   which is how it parks. The dynamic branch is not evaluated where λ = 0 (its slip angles divide by
//!   `v_x + 10⁻⁶`, which can vanish there).
//!
//! # Parameters ([`CarParams::default`])
//!
//! The reference's fitted tyre/blend set, in full: m 1.65 kg, I 0.06707229 kg m², l_f 0.13 m, l_r 0.17 m,
//! B/C/D front 2.5134025/1.2525784/0.43698108, rear 3.8303657/1.2915123/0.43703166, c_m1 10.93334,
//! c_m2 1.0498677, steering limit 0.5739077 rad, g 9.81, blend bounds as above.
//! - `c_d` is fitted as −6.96·10⁻³⁷; it enters squared (≈ 5·10⁻⁷³), i.e. not at all, so we use 0.
//! - The fitted `angle_offset` (0.00731506 rad) is not a term of the ODE: the reference adds it to θ only
//!   when rotating its global-frame velocities into and out of the body frame (a calibration between the
//!   motion-capture heading and the car's axis). Our state keeps body-frame velocities, so there is no such
//!   rotation and no offset; [`REFERENCE_ANGLE_OFFSET`] records the value.
//!
//! # Tasks ([`CarTask`])
//!
//! - `default`: the parameters above.
//! - `random-<seed>`: c_m1, c_m2, c_d, D_f, D_r each multiplied by `1.5^U(−3, 3)` (the reference's
//!   `RandomRCCarSimEnv`), **on top of the full default set**. The reference's `set_task` rebuilds its
//!   parameters from those five values alone, so everything else silently falls back to a 50 g kinematic toy
//!   car on which the tyre parameters do nothing; we do not copy that. c_d stays 0 (0 times a factor), as it
//!   effectively is in the reference, so four parameters vary in practice.
//! - 24 hardware-like settings `{front}-{rear}-{mass}-{motor}` (e.g. `slick-grippy-200g-fast`), standing in
//!   for the paper's RC car settings (not published), built from the default car as follows:
//!   - **mass** `0g | 200g | 400g` of payload Δm: `m' = m + Δm`; `I' = I·m'/m` (the payload spread like the
//!     car's own mass); both tyres' `D` scaled by `m'/m`, because here `D` multiplies g alone, so `D·g` is a
//!     peak lateral force in N that grows with the normal load at a constant friction coefficient. Mass then
//!     slows the car's acceleration and yaw response, not its cornering grip.
//!   - **tyres** `grippy | slick` per axle: grippy is the fitted tyre; slick multiplies that axle's `D` (after
//!     the load scaling) by 0.6 (less peak friction, as a hard compound on a smooth floor) and its `B` by 0.8
//!     (a softer build-up of force with slip). `slick-grippy` understeers, `grippy-slick` oversteers.
//!   - **motor** `slow | fast`: slow is the fitted `c_m1`, fast is `1.5·c_m1` (a higher-power drive mode:
//!     more force per unit throttle, same drag `c_m2`).

use anyhow::{Result, bail};
use pacoh_core::control::reward::Task;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use super::rk4::rk4;
use super::{
    Plant, PlantCore, RESET_STREAM, Step, TASK_STREAM, action_component, core_methods,
    log_uniform_factor, parse_random, rng, to_f32,
};

/// Control period (s): 30 Hz.
pub const DT: f64 = 1.0 / 30.0;
/// RK4 substeps per control period (substep 1/90 s).
pub const SUBSTEPS: usize = 3;
/// Steps per episode.
pub const MAX_STEPS: usize = 200;
/// Nominal start pose `(x, y, θ)`.
pub const INIT_POSE: [f64; 3] = [-1.04, -1.42, core::f64::consts::FRAC_PI_2];
/// Half-width of the uniform reset noise on each position component (m).
pub const INIT_POS_HALF_WIDTH: f64 = 0.10;
/// Half-width of the uniform reset noise on the heading (rad).
pub const INIT_THETA_HALF_WIDTH: f64 = 0.1 * core::f64::consts::PI;
/// Standard deviations of the reset velocities `(v_x, v_y, ω)`.
pub const INIT_VEL_STD: [f64; 3] = [0.005, 0.005, 0.02];
/// Velocity limits `(v_x, v_y, ω)` applied after each step.
pub const MAX_VEL: [f64; 3] = [8.0, 8.0, 15.0];
/// Natural logs of the observation-noise stds divided by 0.05 (the reference's numbers).
pub const OBS_NOISE_LOG: [f64; 6] = [
    -3.3170326, -3.7336411, -2.7081904, -2.7841284, -2.7067015, -1.4446207,
];
/// The reference's fitted steering-angle offset, which our body-frame model has no use for (module docs).
pub const REFERENCE_ANGLE_OFFSET: f64 = 0.00731506;

/// Observation-noise standard deviations, `0.05·exp(OBS_NOISE_LOG)`.
pub fn obs_noise_std() -> [f64; 6] {
    OBS_NOISE_LOG.map(|l| 0.05 * l.exp())
}

/// Physical parameters of the car (SI units; see the module docs for the model).
#[derive(Clone, Debug, PartialEq)]
pub struct CarParams {
    /// Mass (kg).
    pub m: f64,
    /// Yaw moment of inertia about the centre of mass (kg m²).
    pub i_com: f64,
    /// Centre of mass to front axle (m).
    pub l_f: f64,
    /// Centre of mass to rear axle (m).
    pub l_r: f64,
    /// Gravity (m/s²).
    pub g: f64,
    /// Pacejka stiffness factor B, front.
    pub b_f: f64,
    /// Pacejka shape factor C, front.
    pub c_f: f64,
    /// Pacejka peak factor D, front (kg-equivalent: the peak force is `D·g`).
    pub d_f: f64,
    /// Pacejka stiffness factor B, rear.
    pub b_r: f64,
    /// Pacejka shape factor C, rear.
    pub c_r: f64,
    /// Pacejka peak factor D, rear (kg-equivalent).
    pub d_r: f64,
    /// Motor force per unit throttle (N).
    pub c_m1: f64,
    /// Square root of the linear drag coefficient (enters as `c_m2²·v_x`).
    pub c_m2: f64,
    /// Square root of the quadratic drag coefficient (enters as `c_d²·v_x|v_x|`).
    pub c_d: f64,
    /// Steering angle at full steering command (rad).
    pub steering_limit: f64,
    /// Blend lower bound (enters squared).
    pub blend_lb: f64,
    /// Blend upper bound (enters squared).
    pub blend_ub: f64,
    /// Blend the dynamic and the kinematic model (`false`: kinematic only).
    pub use_blend: bool,
}

impl Default for CarParams {
    /// The reference's fitted tyre-model parameters (module docs).
    fn default() -> Self {
        Self {
            m: 1.65,
            i_com: 0.06707229,
            l_f: 0.13,
            l_r: 0.17,
            g: 9.81,
            b_f: 2.5134025,
            c_f: 1.2525784,
            d_f: 0.43698108,
            b_r: 3.8303657,
            c_r: 1.2915123,
            d_r: 0.43703166,
            c_m1: 10.93334,
            c_m2: 1.0498677,
            c_d: 0.0,
            steering_limit: 0.5739077,
            blend_lb: -0.00057009,
            blend_ub: -0.07274915,
            use_blend: true,
        }
    }
}

impl CarParams {
    /// The blend weight of the dynamic model at forward speed `v_x`.
    pub fn blend(&self, v_x: f64) -> f64 {
        if !self.use_blend {
            return 0.0;
        }
        let (lb2, ub2) = (self.blend_lb * self.blend_lb, self.blend_ub * self.blend_ub);
        ((v_x - ub2) / (lb2 + 1e-6)).clamp(0.0, 1.0)
    }

    /// Longitudinal motor and drag force (N) at throttle `d` and forward speed `v_x`.
    fn drive_force(&self, d: f64, v_x: f64) -> f64 {
        self.c_m1 * d - self.c_m2 * self.c_m2 * v_x - self.c_d * self.c_d * v_x * v_x.abs()
    }

    /// Body-frame accelerations `(v̇_x, v̇_y, ω̇)` of the dynamic (tyre) model.
    fn dynamic_acc(&self, v_x: f64, v_y: f64, w: f64, delta: f64, d: f64) -> [f64; 3] {
        let alpha_f = delta - ((w * self.l_f + v_y) / (v_x + 1e-6)).atan();
        let alpha_r = ((w * self.l_r - v_y) / (v_x + 1e-6)).atan();
        let f_fy = self.d_f * self.g * (self.c_f * (self.b_f * alpha_f).atan()).sin();
        let f_ry = self.d_r * self.g * (self.c_r * (self.b_r * alpha_r).atan()).sin();
        let f_rx = self.drive_force(d, v_x);
        let (sd, cd) = delta.sin_cos();
        [
            (f_rx - f_fy * sd + self.m * v_y * w) / self.m,
            (f_ry + f_fy * cd - self.m * v_x * w) / self.m,
            (f_fy * self.l_f * cd - f_ry * self.l_r) / self.i_com,
        ]
    }

    /// Body-frame accelerations of the kinematic model with relaxation time `h` (the integration substep).
    fn kinematic_acc(&self, v_x: f64, v_y: f64, w: f64, delta: f64, d: f64, h: f64) -> [f64; 3] {
        let beta = (delta.tan() / (self.l_r + self.l_f)).atan();
        let (sb, cb) = beta.sin_cos();
        [
            cb * self.drive_force(d, v_x) / self.m,
            (v_x * sb * self.l_r - v_y) / h,
            (sb * v_x - w) / h,
        ]
    }

    /// Time derivative of the state `[x, y, θ, v_x, v_y, ω]` at steering angle `delta` (rad), throttle `d`,
    /// with kinematic relaxation time `h`.
    pub fn derivative(&self, x: &[f64; 6], delta: f64, d: f64, h: f64) -> [f64; 6] {
        let [_, _, theta, v_x, v_y, w] = *x;
        let (st, ct) = theta.sin_cos();
        let lambda = self.blend(v_x);
        let acc = if lambda <= 0.0 {
            self.kinematic_acc(v_x, v_y, w, delta, d, h)
        } else if lambda >= 1.0 {
            self.dynamic_acc(v_x, v_y, w, delta, d)
        } else {
            let dy = self.dynamic_acc(v_x, v_y, w, delta, d);
            let ki = self.kinematic_acc(v_x, v_y, w, delta, d, h);
            core::array::from_fn(|i| lambda * dy[i] + (1.0 - lambda) * ki[i])
        };
        [
            v_x * ct - v_y * st,
            v_x * st + v_y * ct,
            w,
            acc[0],
            acc[1],
            acc[2],
        ]
    }
}

/// Tyre of one axle in a hardware-like setting.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tyre {
    /// The fitted tyre.
    Grippy,
    /// `D × 0.6`, `B × 0.8` on that axle.
    Slick,
}

/// Motor mode in a hardware-like setting.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Motor {
    /// The fitted `c_m1`.
    Slow,
    /// `1.5·c_m1`.
    Fast,
}

/// Payloads of the hardware-like settings (g).
pub const PAYLOADS_G: [u32; 3] = [0, 200, 400];

/// A hardware-like setting: tyres per axle, payload, motor mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Hardware {
    /// Front tyres.
    pub front: Tyre,
    /// Rear tyres.
    pub rear: Tyre,
    /// Payload in grams (one of [`PAYLOADS_G`]).
    pub payload_g: u32,
    /// Motor mode.
    pub motor: Motor,
}

impl Tyre {
    fn name(self) -> &'static str {
        match self {
            Tyre::Grippy => "grippy",
            Tyre::Slick => "slick",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        [Tyre::Grippy, Tyre::Slick]
            .into_iter()
            .find(|t| t.name() == s)
    }
}

impl Motor {
    fn name(self) -> &'static str {
        match self {
            Motor::Slow => "slow",
            Motor::Fast => "fast",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        [Motor::Slow, Motor::Fast]
            .into_iter()
            .find(|t| t.name() == s)
    }
}

impl Hardware {
    /// All 24 settings, front tyre slowest-varying, motor fastest.
    pub fn all() -> Vec<Hardware> {
        let mut v = Vec::with_capacity(24);
        for front in [Tyre::Grippy, Tyre::Slick] {
            for rear in [Tyre::Grippy, Tyre::Slick] {
                for payload_g in PAYLOADS_G {
                    for motor in [Motor::Slow, Motor::Fast] {
                        v.push(Hardware {
                            front,
                            rear,
                            payload_g,
                            motor,
                        });
                    }
                }
            }
        }
        v
    }

    /// The name, `{front}-{rear}-{mass}-{motor}`.
    pub fn name(&self) -> String {
        format!(
            "{}-{}-{}g-{}",
            self.front.name(),
            self.rear.name(),
            self.payload_g,
            self.motor.name()
        )
    }

    /// Parses a name made by [`Hardware::name`].
    pub fn parse(s: &str) -> Option<Self> {
        let mut it = s.split('-');
        let front = Tyre::parse(it.next()?)?;
        let rear = Tyre::parse(it.next()?)?;
        let payload_g: u32 = it.next()?.strip_suffix('g')?.parse().ok()?;
        let motor = Motor::parse(it.next()?)?;
        (it.next().is_none() && PAYLOADS_G.contains(&payload_g)).then_some(Hardware {
            front,
            rear,
            payload_g,
            motor,
        })
    }

    /// The car's parameters in this setting (module docs).
    pub fn params(&self) -> CarParams {
        let base = CarParams::default();
        let m = base.m + f64::from(self.payload_g) / 1000.0;
        let load = m / base.m;
        let slick = |t: Tyre, b: f64, d: f64| match t {
            Tyre::Grippy => (b, d),
            Tyre::Slick => (0.8 * b, 0.6 * d),
        };
        let (b_f, d_f) = slick(self.front, base.b_f, base.d_f * load);
        let (b_r, d_r) = slick(self.rear, base.b_r, base.d_r * load);
        let c_m1 = match self.motor {
            Motor::Slow => base.c_m1,
            Motor::Fast => 1.5 * base.c_m1,
        };
        CarParams {
            m,
            i_com: base.i_com * load,
            b_f,
            d_f,
            b_r,
            d_r,
            c_m1,
            ..base
        }
    }
}

/// The names of the 24 hardware-like settings.
pub fn hardware_task_names() -> Vec<String> {
    Hardware::all().iter().map(Hardware::name).collect()
}

/// A car task (setting): which parameters the car runs with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CarTask {
    /// The fitted parameters.
    Default,
    /// A draw from the randomised distribution, from this seed.
    Random(u64),
    /// A hardware-like setting.
    Hardware(Hardware),
}

impl CarTask {
    /// Parses `default`, `random-<seed>` or a hardware-like name; the error lists the valid forms.
    pub fn parse(name: &str) -> Result<Self> {
        if name == "default" {
            return Ok(CarTask::Default);
        }
        if let Some(seed) = parse_random(name) {
            return Ok(CarTask::Random(seed));
        }
        match Hardware::parse(name) {
            Some(h) => Ok(CarTask::Hardware(h)),
            None => bail!(
                "unknown car task '{name}' (valid: default, random-<seed>, or {{front}}-{{rear}}-{{mass}}-{{motor}} \
                 with front/rear grippy|slick, mass 0g|200g|400g, motor slow|fast, e.g. slick-grippy-200g-fast)"
            ),
        }
    }

    /// The task's name ([`CarTask::parse`] accepts it back).
    pub fn name(&self) -> String {
        match self {
            CarTask::Default => "default".into(),
            CarTask::Random(seed) => format!("random-{seed}"),
            CarTask::Hardware(h) => h.name(),
        }
    }

    /// The task's parameters.
    pub fn params(&self) -> CarParams {
        match self {
            CarTask::Default => CarParams::default(),
            CarTask::Random(seed) => {
                let mut r = rng(*seed, TASK_STREAM);
                let mut f = || log_uniform_factor(&mut r, 1.5, 3.0);
                let base = CarParams::default();
                CarParams {
                    c_m1: base.c_m1 * f(),
                    c_m2: base.c_m2 * f(),
                    c_d: base.c_d * f(),
                    d_f: base.d_f * f(),
                    d_r: base.d_r * f(),
                    ..base
                }
            }
            CarTask::Hardware(h) => h.params(),
        }
    }
}

/// The RC car plant on the reverse-parking task.
#[derive(Clone, Debug)]
pub struct Car {
    task: CarTask,
    params: CarParams,
    reward: Task,
    core: PlantCore<6, 6>,
}

impl Car {
    /// The car in `task`, at the nominal start state (call [`Plant::reset`] for a random one).
    pub fn new(task: CarTask) -> Self {
        let [x, y, theta] = INIT_POSE;
        Self {
            params: task.params(),
            task,
            reward: Task::car_parking(),
            core: PlantCore::new([x, y, theta, 0.0, 0.0, 0.0], obs_noise_std()),
        }
    }

    /// The physical parameters.
    pub fn params(&self) -> &CarParams {
        &self.params
    }

    /// Replaces the task's reward (for example another control cost).
    pub fn with_reward(mut self, reward: Task) -> Self {
        self.reward = reward;
        self
    }
}

const STATE_NAMES: &[&str] = &["x", "y", "theta", "vx", "vy", "omega"];

impl Plant for Car {
    fn state_from_obs(&self, obs: &[f64]) -> Vec<f64> {
        obs.to_vec()
    }

    fn name(&self) -> &'static str {
        "car"
    }

    fn state_names(&self) -> &'static [&'static str] {
        STATE_NAMES
    }

    fn obs_names(&self) -> &'static [&'static str] {
        STATE_NAMES
    }

    fn action_names(&self) -> &'static [&'static str] {
        &["steering", "throttle"]
    }

    fn dt(&self) -> f64 {
        DT
    }

    fn reset_mean(&self) -> Vec<f64> {
        let [x, y, theta] = INIT_POSE;
        vec![x, y, theta, 0.0, 0.0, 0.0]
    }

    fn reset(&mut self, seed: u64) {
        let mut r = rng(seed, RESET_STREAM);
        let [x, y, theta] = INIT_POSE;
        let p = INIT_POS_HALF_WIDTH;
        let t = INIT_THETA_HALF_WIDTH;
        let mut vel = || -> f64 { StandardNormal.sample(&mut r) };
        let v = [vel(), vel(), vel()];
        let state = [
            x + r.random_range(-p..=p),
            y + r.random_range(-p..=p),
            theta + r.random_range(-t..=t),
            INIT_VEL_STD[0] * v[0],
            INIT_VEL_STD[1] * v[1],
            INIT_VEL_STD[2] * v[2],
        ];
        self.core.restart(state, seed);
    }

    core_methods!("car", MAX_STEPS);

    fn observe(&self) -> Vec<f64> {
        self.core.state.to_vec()
    }

    fn step(&mut self, action: &[f64]) -> Step {
        let u = [action_component(action, 0), action_component(action, 1)];
        let delta = u[0] * self.params.steering_limit;
        let h = DT / SUBSTEPS as f64;
        let p = &self.params;
        let mut s = rk4(
            |x| p.derivative(x, delta, u[1], h),
            &self.core.state,
            DT,
            SUBSTEPS,
        );
        for (v, lim) in s[3..].iter_mut().zip(MAX_VEL) {
            *v = v.clamp(-lim, lim);
        }
        self.core.advance(s);
        let obs = to_f32(&self.core.state);
        let act = to_f32(&u);
        let reward = self.reward.reward(&obs, &act)
            + self.reward.goal_bonus(&obs, self.core.steps, MAX_STEPS);
        self.core.outcome(&self.reward, &obs, reward, MAX_STEPS)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn car_at(state: [f64; 6]) -> Car {
        let mut c = Car::new(CarTask::Default);
        c.set_state(&state).unwrap();
        c
    }

    fn drive(c: &mut Car, actions: impl IntoIterator<Item = [f64; 2]>) -> Vec<[f64; 6]> {
        actions
            .into_iter()
            .map(|a| {
                c.step(&a);
                c.core.state
            })
            .collect()
    }

    #[test]
    fn straight_ahead_at_zero_steering() {
        // Along +x from rest, full throttle then braking then reversing: y and θ stay exactly on the line.
        let mut c = car_at([0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let acts = (0..90).map(|k| {
            [
                0.0,
                if k < 30 {
                    1.0
                } else if k < 60 {
                    -0.3
                } else {
                    -1.0
                },
            ]
        });
        for s in drive(&mut c, acts) {
            assert!(
                s[1].abs() < 1e-9 && s[2].abs() < 1e-9 && s[4].abs() < 1e-9 && s[5].abs() < 1e-9,
                "{s:?}"
            );
        }
        // At any heading: θ constant and the path on the line through the start along that heading.
        let th: f64 = 0.7;
        let mut c = car_at([0.3, -0.2, th, 0.0, 0.0, 0.0]);
        for s in drive(&mut c, (0..60).map(|k| [0.0, (k as f64 * 0.2).sin()])) {
            assert!((s[2] - th).abs() < 1e-9, "{s:?}");
            assert!(
                ((s[1] + 0.2) - th.tan() * (s[0] - 0.3)).abs() < 1e-9,
                "{s:?}"
            );
        }
    }

    #[test]
    fn straight_line_speed_matches_the_motor_law() {
        // Straight ahead m v̇ = c_m1 d − c_m2² v in both regimes: v(t) = v∞(1 − e^{−t c_m2²/m}), v∞ = c_m1/c_m2².
        let p = CarParams::default();
        let k = p.c_m2 * p.c_m2 / p.m;
        let v_inf = p.c_m1 / (p.c_m2 * p.c_m2);
        let mut c = car_at([0.0; 6]);
        let states = drive(&mut c, (0..30).map(|_| [0.0, 1.0]));
        for (i, s) in states.iter().enumerate() {
            let t = (i + 1) as f64 * DT;
            let v = v_inf * (1.0 - (-k * t).exp());
            assert!((s[3] - v).abs() < 1e-6, "t {t}: {} vs {v}", s[3]);
            // Position: the integral of v.
            let x = v_inf * (t - (1.0 - (-k * t).exp()) / k);
            assert!((s[0] - x).abs() < 1e-6, "t {t}: {} vs {x}", s[0]);
        }
        // After 1 s at full throttle: 4.833 m/s.
        assert!((states[29][3] - 4.8334).abs() < 1e-4, "{}", states[29][3]);
    }

    #[test]
    fn mirror_symmetry() {
        let start = [0.2, 0.0, 0.0, 1.5, 0.1, 0.4];
        let mirror = |s: [f64; 6]| [s[0], -s[1], -s[2], s[3], -s[4], -s[5]];
        let acts: Vec<[f64; 2]> = (0..80)
            .map(|k| [0.9 * (k as f64 * 0.13).sin(), 0.6 * (k as f64 * 0.07).cos()])
            .collect();
        let mut a = car_at(start);
        let mut b = car_at(mirror(start));
        let ta = drive(&mut a, acts.iter().copied());
        let tb = drive(&mut b, acts.iter().map(|u| [-u[0], u[1]]));
        let mut turned = 0.0f64;
        for (sa, sb) in ta.iter().zip(&tb) {
            for (x, y) in sa.iter().zip(mirror(*sb)) {
                assert!((x - y).abs() < 1e-9, "{sa:?} vs {sb:?}");
            }
            turned = turned.max(sa[2].abs());
        }
        // The test means something only if the car really turned and drove both ways.
        assert!(turned > 0.5, "{turned}");
        assert!(ta.iter().any(|s| s[3] < 0.0) && ta.iter().any(|s| s[3] > 0.5));
    }

    #[test]
    fn steering_left_turns_left_and_grip_matters() {
        // Forward at 3 m/s, full left: the yaw rate is positive (counter-clockwise), limited by the tyres'
        // grip: about a_y,max/v = (D_f + D_r)g/(m v) ≈ 1.7 rad/s for the fitted tyres, less on slicks.
        let yaw = |task: CarTask| {
            let mut c = Car::new(task);
            c.set_state(&[0.0, 0.0, 0.0, 3.0, 0.0, 0.0]).unwrap();
            let s = drive(&mut c, (0..15).map(|_| [1.0, 0.3]));
            s[14][5]
        };
        let grippy = yaw(CarTask::Default);
        let slick = yaw(CarTask::parse("slick-slick-0g-slow").unwrap());
        assert!(grippy > 1.0 && grippy < 3.0, "{grippy}");
        assert!(slick > 0.3 && slick < 0.8 * grippy, "{slick} vs {grippy}");
        // Reversing with left steering: kinematic yaw rate v sin β, negative.
        let mut c = car_at([0.0; 6]);
        let s = drive(&mut c, (0..20).map(|_| [1.0, -0.5]));
        assert!(s[19][3] < -0.5 && s[19][5] < 0.0, "{:?}", s[19]);
        let beta = (0.5739077f64.tan() / 0.3).atan();
        assert!(
            (s[19][5] - beta.sin() * s[19][3]).abs() < 0.05,
            "{:?}",
            s[19]
        );
    }

    #[test]
    fn velocity_clipping() {
        let mut c = Car::new(CarTask::parse("grippy-grippy-0g-fast").unwrap());
        c.set_state(&[-2.0, 0.0, 0.0, 7.9, 0.0, 0.0]).unwrap();
        c.step(&[0.0, 1.0]);
        assert_eq!(c.core.state[3], 8.0);
    }

    #[test]
    fn determinism_under_a_seed() {
        let run = |seed| {
            let mut c = Car::new(CarTask::Random(3));
            c.reset(seed);
            let mut out = vec![c.core.state.to_vec()];
            for k in 0..50 {
                c.step(&[(k as f64 * 0.1).sin(), -0.5]);
                out.push(c.observe_noisy());
            }
            out
        };
        assert_eq!(run(9), run(9));
        assert_ne!(run(9), run(10));
        // The reset lies within its distribution.
        let mut c = Car::new(CarTask::Default);
        for seed in 0..50 {
            c.reset(seed);
            let s = c.core.state;
            assert!((s[0] + 1.04).abs() <= 0.1 && (s[1] + 1.42).abs() <= 0.1);
            assert!((s[2] - INIT_POSE[2]).abs() <= 0.1 * core::f64::consts::PI);
            assert!(s[3].abs() < 0.03 && s[5].abs() < 0.1);
        }
    }

    #[test]
    fn reward_and_goal_bonus_at_the_goal() {
        use core::f64::consts::FRAC_PI_2;
        // Parked at the goal at rest: per-step 1.5, plus 1.5 per remaining step; the episode ends.
        let mut c = car_at([0.0, 0.0, -FRAC_PI_2, 0.0, 0.0, 0.0]);
        let s = c.step(&[0.0, 0.0]);
        assert!(s.done);
        assert!(
            (s.reward - (1.5 + 1.5 * 199.0)).abs() < 1e-4,
            "{}",
            s.reward
        );
        // Far from it: no bonus, no termination; with the default control cost on a full action.
        let mut c = car_at([-1.04, -1.42, FRAC_PI_2, 0.0, 0.0, 0.0]);
        let s = c.step(&[1.0, 0.0]);
        assert!(!s.done);
        assert!(
            (s.reward - (0.022_175 + 0.5 * 0.006_710 - 0.005)).abs() < 1e-4,
            "{}",
            s.reward
        );
        // The noisy observation is close to, not equal to, the state.
        let (o, n) = (c.observe(), c.observe_noisy());
        assert_ne!(o, n);
        assert!(o.iter().zip(&n).all(|(a, b)| (a - b).abs() < 0.1));
    }

    #[test]
    fn out_of_bounds_and_step_limit_end_the_episode() {
        // Fast towards the x = 1.6 wall.
        let mut c = car_at([1.55, 0.0, 0.0, 3.0, 0.0, 0.0]);
        assert!(c.step(&[0.0, 0.0]).done);
        let mut c = car_at([-1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let dones: Vec<bool> = (0..MAX_STEPS).map(|_| c.step(&[0.0, 0.0]).done).collect();
        assert!(dones[..MAX_STEPS - 1].iter().all(|d| !d) && dones[MAX_STEPS - 1]);
    }

    #[test]
    fn names_round_trip() {
        let names = hardware_task_names();
        assert_eq!(names.len(), 24);
        let unique: std::collections::BTreeSet<_> = names.iter().collect();
        assert_eq!(unique.len(), 24);
        assert!(names.contains(&"slick-grippy-200g-fast".to_string()));
        for n in names.iter().map(String::as_str).chain([
            "default",
            "random-0",
            "random-18446744073709551615",
        ]) {
            assert_eq!(CarTask::parse(n).unwrap().name(), n);
        }
        for bad in [
            "grippy-grippy-100g-fast",
            "grippy-grippy-0g",
            "grippy-grippy-0g-fast-x",
            "random-",
            "",
        ] {
            assert!(CarTask::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn hardware_parameters() {
        let base = CarParams::default();
        let p = CarTask::parse("slick-grippy-400g-fast").unwrap().params();
        let load = 2.05 / 1.65;
        assert!((p.m - 2.05).abs() < 1e-12);
        assert!((p.i_com - base.i_com * load).abs() < 1e-12);
        assert!(
            (p.d_f - 0.6 * base.d_f * load).abs() < 1e-12 && (p.b_f - 0.8 * base.b_f).abs() < 1e-12
        );
        assert!((p.d_r - base.d_r * load).abs() < 1e-12 && p.b_r == base.b_r);
        assert!((p.c_m1 - 1.5 * base.c_m1).abs() < 1e-12);
        assert_eq!(
            CarTask::parse("grippy-grippy-0g-slow").unwrap().params(),
            base
        );
        // Random tasks: only the five parameters change, each within [1.5^−3, 1.5^3].
        let r = CarTask::Random(42).params();
        for (v, b) in [
            (r.c_m1, base.c_m1),
            (r.c_m2, base.c_m2),
            (r.d_f, base.d_f),
            (r.d_r, base.d_r),
        ] {
            assert!(v != b && (v / b) >= 1.5f64.powi(-3) && (v / b) <= 1.5f64.powi(3));
        }
        assert_eq!(
            (r.m, r.i_com, r.c_d, r.use_blend),
            (base.m, base.i_com, 0.0, true)
        );
    }

    #[test]
    fn every_setting_stays_finite_under_random_actions() {
        use rand::Rng;
        let tasks = Hardware::all()
            .into_iter()
            .map(CarTask::Hardware)
            .chain((0..20).map(CarTask::Random));
        let mut r = rng(1, 0);
        for task in tasks {
            let mut c = Car::new(task);
            c.reset(5);
            for _ in 0..MAX_STEPS {
                let a = [r.random_range(-1.0..=1.0), r.random_range(-1.0..=1.0)];
                let s = c.step(&a);
                assert!(
                    c.core.state.iter().all(|v| v.is_finite()) && s.reward.is_finite(),
                    "{task:?}"
                );
                if s.done {
                    c.reset(6);
                }
            }
        }
    }

    #[test]
    fn blend_is_a_switch_at_5_3_mm_per_s() {
        let p = CarParams::default();
        assert_eq!(p.blend(-1.0), 0.0);
        assert_eq!(p.blend(0.005), 0.0);
        assert_eq!(p.blend(0.0054), 1.0);
        assert!(p.blend(0.005293) > 0.0 && p.blend(0.005293) < 1.0);
    }
}

//! Task rewards and terminations, on observations, in `f32`: the same functions for the simulator's episodes
//! and the planner's imagined ones.
//!
//! Every function here reads an *observation* (what the sensors report and the models predict), never a
//! plant's internal state, so the planner on the car needs no knowledge beyond what it sees. Actions are the
//! normalised actions in [−1, 1] that the controller emits (not torques or forces). Where an action slice is
//! longer than the task's action dimension (H-UCRL appends the hallucinated controls η), only the leading,
//! true action components count, as in the reference (`StateActionReward.action_reward` slices
//! `[..., :dim_action]`).
//!
//! # Tasks
//!
//! - **RC car reverse parking** (reference `rccar_env.py:RCCarEnvReward`): observation
//!   `[x, y, θ, v_x, v_y, ω]`, action `[steering, throttle]`, goal `(0, 0, −π/2)`.
//!   `r = tol(‖p − p_g‖) + 0.5·tol(|wrap(θ − θ_g)|) − ctrl_cost·‖a‖²`, with the dm_control long-tail
//!   tolerance (bounds [0, 0.1], margin 0.5, value 0.2 at the margin), so the best per-step reward is 1.5.
//!   The episode ends when the goal is reached ([`car_goal_reached`]) or the car leaves the arena
//!   ([`car_out_of_bounds`]); reaching the goal earns [`car_goal_bonus`] = 1.5 per remaining step, exactly what
//!   staying parked would have earned, so stopping early is never a loss.
//!   - `ctrl_cost` default [`CAR_CTRL_COST`] = 0.005, the reference env's default. The reference config says
//!     `action_cost: 0.05`, but that value only applies with a `--use-action-cost` flag that the launcher
//!     never passes, so the reference's runs actually use 0. We keep the env's 0.005 as the default (a small
//!     cost keeps the throttle from chattering) and make it a parameter.
//! - **Pendulum swing-up** (reference rllib `PendulumReward`): observation `[cos θ, sin θ, ω]` with θ = 0
//!   upright. Dense `−(θ² + 0.1 ω²) − c·Σa²` with θ = atan2(sin θ, cos θ) ∈ (−π, π]; sparse
//!   `tol(cos θ; [0.95, 1], margin 0.3) · tol(ω; [−0.5, 0.5], margin 0.5)` with the rllib Gaussian tolerance,
//!   plus the sparse action reward `c·Σ_i (tol(a_i; [−0.1, 0.1], margin 0.1) − 1)`.
//!   - Defaults: dense `c` = [`PENDULUM_ACTION_COST`] = 0.001 (rllib's `PendulumReward` default, the same
//!     weight as Gym's `0.001·u²`); sparse `c` = [`SPARSE_PENDULUM_ACTION_COST`] = 0.1 (H-UCRL's sparse
//!     pendulum `ACTION_COST`, the setting this action reward was designed with; 0.001 would make it
//!     invisible next to a reward of order 1).
//!   - The reference takes the *product* over action dimensions of `(tol − 1)`; for the pendulum's single
//!     action that is the same number, but for an even number of dimensions a product of negative factors is
//!     positive (a bonus for large actions), so we sum instead.
//! - **Cart-pole swing-up** (reference rllib `cart_pole.py` and PACOH-RL `random_sparse_cart_pole.py`):
//!   observation `[x, cos θ, sin θ, ẋ, θ̇]`. **Angle convention: θ = 0 is the pole hanging down**, θ = π
//!   upright, θ increasing counter-clockwise, so the tip of a pole of length `l` is at
//!   `(x + l sin θ, −l cos θ)` relative to the track and the upright tip above the track's centre is
//!   `(0, l)`. This is the reference's (PETS/MuJoCo) convention, in which the sparse reward's "upright cos" is
//!   `−cos θ`; the `firmware-sim` cart-pole plant uses the same convention.
//!   - Dense: `exp(−‖tip − goal‖² / 0.6²) − c·Σa²` (length scale [`CARTPOLE_LENGTH_SCALE`] = 0.6, the
//!     reference's `cost_lscale`).
//!   - Sparse: `tol(x; [−2.5, 2.5]) · tol(−cos θ; [0.995, 1]) − c·Σa²` with zero margins, so the state part
//!     is binary; the reference's sparse cart-pole keeps the quadratic action cost.
//!   - The pole length in the reward is the **nominal** length [`CARTPOLE_POLE_LENGTH`] = 0.6 m (a parameter
//!     of [`Task::CartPole`]), not the task's true length: the reward is then a function of `(x, θ)` alone,
//!     largest with the pole upright over `x = 0` whatever the true length, and the planner needs no task
//!     knowledge.
//!   - `c` default [`CARTPOLE_ACTION_COST`] = 0.01 (the PETS/rllib cart-pole action cost).
//! - **Double-pendulum swing-up** (the second plant of "Meta Reinforcement Learning with Latent Variable
//!   Gaussian Processes", Sæmundsson, Hofmann, Deisenroth, UAI 2018, PILCO's double pendulum): observation
//!   `[cos θ₁, sin θ₁, cos θ₂, sin θ₂, θ̇₁, θ̇₂]` with absolute link angles, **θ = 0 upright**, so the outer
//!   tip is at `(l₁ sin θ₁ + l₂ sin θ₂, l₁ cos θ₁ + l₂ cos θ₂)` and the goal at `(0, l₁ + l₂)`; action
//!   `[τ₁, τ₂]`. Dense: `exp(−‖tip − goal‖² / 0.5²) − c·Σa²`, with the **nominal** link lengths
//!   [`DOUBLE_PENDULUM_LINK_LENGTH`] (as the cart-pole's, the reward needs no task knowledge) and `c`
//!   default [`DOUBLE_PENDULUM_ACTION_COST`].
//!
//! - **MuJoCo plants** (the `firmware-sim` feature `mujoco`; Gymnasium's models, the PACOH-RL paper's
//!   randomised half-cheetah and sparse pusher, and the direction tasks of the meta-RL robustness study):
//!   - Half-cheetah ([`Task::HalfCheetah`]): observation `[v_x, qpos[1..9], qvel[0..9]]` (18; `v_x` the
//!     torso's displacement over the control period divided by it, as Gymnasium's `x_velocity`), action the 6
//!     joint torques; `r = d·v_x − c·Σa²` with the direction `d` = +1 (the randomised half-cheetah) or ±1
//!     (Half-Cheetah-Direction); `c` default [`HALF_CHEETAH_ACTION_COST`] = 0.1 (Gymnasium's and the PACOH-RL
//!     reference's), [`CHEETAH_DIR_ACTION_COST`] = 0.05 for the direction tasks (`0.5·0.1` in PEARL's
//!     `HalfCheetahDirEnv`).
//!   - Pusher ([`Task::Pusher`]): observation `[qpos[0..7], qvel[0..7], tip, object, goal]` (23, Gymnasium's
//!     order), action the 7 arm torques normalised to [−1, 1] (MuJoCo's control is `2a`). Dense (Gymnasium's
//!     Pusher-v5): `−‖obj − goal‖ − 0.5·‖obj − tip‖ − c·Σa²`; sparse (the PACOH-RL reference's
//!     `SparsePusherReward`): `tol(‖obj − tip‖; [0, 0.05], margin 0.3) · (0.5 + 0.5·tol(‖obj − goal‖;
//!     [0, 0.15], margin 0.1)) − c·Σa²` with the rllib Gaussian tolerance. `c` default
//!     [`PUSHER_ACTION_COST`] = 0.4 on the normalised action, the references' 0.1 on MuJoCo's control. The
//!     reference scores the observation *before* the step; here, as for every task, the one reached.
//!   - Ant-Direction ([`Task::AntDirection`]): observation `[v_x, v_y, qpos[2..15], qvel[0..14], f]` (107;
//!     `v` the torso's displacement over the control period divided by it, `f` the 13 bodies' external
//!     contact wrenches clipped to [−1, 1], Gymnasium's Ant-v5 `cfrc_ext[1:]`), action 8 torques;
//!     `r = (cos φ, sin φ)·v + 1[healthy] − c·Σa² − 5·10⁻⁴·Σf²` with the goal angle φ; healthy and not
//!     terminated while the torso height `qpos[2]` (observation component 2) lies in [0.2, 1.0];
//!     `c` default [`ANT_ACTION_COST`] = 0.5 (Gymnasium's Ant-v5 and PEARL's `AntDirEnv`).
//!
//! # Tolerances
//!
//! [`long_tail_tolerance`] (dm_control's `tolerance(..., sigmoid='long_tail')`) and [`gaussian_tolerance`]
//! (rllib's `tolerance`: `0.1^{(d/margin)²}`) are 1 inside the bounds and decay with the distance `d` outside
//! them; with a zero margin both are binary.
//!
//! # Malformed input
//!
//! The typed functions take fixed-size arrays. The slice entry points ([`Task::reward`], [`reward`],
//! [`terminated`]) return `NaN` for the reward, and `true` (stop) for termination, when a slice is shorter
//! than the task needs; extra trailing components are ignored. Nothing here panics.
//!
//! ```
//! use pacoh_core::control::reward::{Task, reward};
//! // The car parked exactly at the goal, at rest, with no action: both tolerance terms are 1.
//! let at_goal = [0.0, 0.0, -core::f32::consts::FRAC_PI_2, 0.0, 0.0, 0.0];
//! assert_eq!(reward(&Task::car_parking(), &at_goal, &[0.0, 0.0]), 1.5);
//! // The pendulum upright and still earns the dense reward's maximum, 0.
//! assert_eq!(reward(&Task::pendulum(false), &[1.0, 0.0, 0.0], &[0.0]), 0.0);
//! ```

use core::f32::consts::{FRAC_PI_2, PI, TAU};

/// Default control-cost weight of the car task (the reference env's default; see the module docs).
pub const CAR_CTRL_COST: f32 = 0.005;
/// The parking goal `(x, y, θ)`: the origin, facing −y (the car reverses into the spot).
pub const CAR_GOAL: [f32; 3] = [0.0, 0.0, -FRAC_PI_2];
/// Goal test: distance to the goal position below this (m).
pub const CAR_GOAL_DIST: f32 = 0.15;
/// Goal test: absolute heading error below this (rad).
pub const CAR_GOAL_ANGLE: f32 = 0.52;
/// Goal test: norm of `(v_x, v_y, ω)` below this.
pub const CAR_GOAL_SPEED: f32 = 0.8;
/// Reward per remaining step paid when the goal is reached: the best per-step reward, 1 + 0.5.
pub const CAR_GOAL_BONUS_PER_STEP: f32 = 1.5;
/// The arena in x (m): outside it the episode ends.
pub const CAR_X_BOUNDS: [f32; 2] = [-2.55, 1.6];
/// The arena in y (m): outside it the episode ends.
pub const CAR_Y_BOUNDS: [f32; 2] = [-3.2, 2.7];
/// Long-tail tolerance of the car reward: bounds `[0, 0.1]`.
const CAR_TOL_UPPER: f32 = 0.1;
/// Long-tail tolerance of the car reward: margin `5 · 0.1`.
const CAR_TOL_MARGIN: f32 = 0.5;
/// Long-tail tolerance of the car reward: value at the margin.
const CAR_TOL_VALUE_AT_MARGIN: f32 = 0.2;

/// Default action-cost weight of the dense pendulum (rllib's `PendulumReward` default).
pub const PENDULUM_ACTION_COST: f32 = 0.001;
/// Default weight of the sparse pendulum's sparse action reward (H-UCRL's `ACTION_COST`).
pub const SPARSE_PENDULUM_ACTION_COST: f32 = 0.1;

/// Nominal pole length (m) the cart-pole reward assumes for the tip position.
pub const CARTPOLE_POLE_LENGTH: f32 = 0.6;
/// Length scale (m) of the dense cart-pole reward's squared-exponential.
pub const CARTPOLE_LENGTH_SCALE: f32 = 0.6;
/// Default action-cost weight of both cart-pole variants.
pub const CARTPOLE_ACTION_COST: f32 = 0.01;
/// Half-length (m) of the track region in which the sparse cart-pole pays.
pub const CARTPOLE_RAIL_HALF_LENGTH: f32 = 2.5;

/// Nominal length (m) of each double-pendulum link the reward assumes for the tip position.
pub const DOUBLE_PENDULUM_LINK_LENGTH: f32 = 0.5;
/// Length scale (m) of the dense double-pendulum reward's squared-exponential.
pub const DOUBLE_PENDULUM_LENGTH_SCALE: f32 = 0.5;
/// Default action-cost weight of the double pendulum.
pub const DOUBLE_PENDULUM_ACTION_COST: f32 = 0.01;

/// Default action-cost weight of the randomised half-cheetah (Gymnasium's and the PACOH-RL reference's).
pub const HALF_CHEETAH_ACTION_COST: f32 = 0.1;
/// Default action-cost weight of Half-Cheetah-Direction (`0.5·0.1`, PEARL's `HalfCheetahDirEnv`).
pub const CHEETAH_DIR_ACTION_COST: f32 = 0.05;
/// Default action-cost weight of the pusher on the normalised action (0.1 on MuJoCo's control `2a`).
pub const PUSHER_ACTION_COST: f32 = 0.4;
/// Default action-cost weight of Ant-Direction (Gymnasium's Ant-v5, PEARL's `AntDirEnv`).
pub const ANT_ACTION_COST: f32 = 0.5;
/// Weight of Ant-Direction's contact cost on the clipped contact wrenches (Gymnasium's Ant-v5).
pub const ANT_CONTACT_COST: f32 = 5e-4;
/// Ant-Direction's reward per healthy step.
pub const ANT_HEALTHY_REWARD: f32 = 1.0;
/// The torso heights (m) within which the ant is healthy.
pub const ANT_HEALTHY_Z: [f32; 2] = [0.2, 1.0];
/// Observation length of the half-cheetah.
pub const HALF_CHEETAH_OBS: usize = 18;
/// Observation length of the pusher.
pub const PUSHER_OBS: usize = 23;
/// Observation length of the ant.
pub const ANT_OBS: usize = 107;
/// Where the ant's clipped contact wrenches start in its observation.
pub const ANT_CONTACT_START: usize = 29;

/// `ln(0.1)`: the rllib Gaussian tolerance is `0.1^{z²} = exp(ln(0.1)·z²)`.
const LN_0_1: f32 = -core::f32::consts::LN_10;
/// `z²` beyond which `0.1^{z²}` is below `f32::MIN_POSITIVE` (`0.1^{37.9} ≈ 1.26·10⁻³⁸`).
const GAUSSIAN_TOL_CUTOFF: f32 = 37.9;

/// Wraps an angle into `[−π, π)`.
///
/// ```
/// # use pacoh_core::control::reward::wrap_angle;
/// assert!((wrap_angle(3.0 * core::f32::consts::PI / 2.0) + core::f32::consts::PI / 2.0).abs() < 1e-6);
/// ```
pub fn wrap_angle(a: f32) -> f32 {
    a - TAU * libm::floorf((a + PI) / TAU)
}

/// How far `x` lies outside `[lower, upper]` (0 inside).
fn distance_outside(x: f32, lower: f32, upper: f32) -> f32 {
    if x < lower {
        lower - x
    } else if x > upper {
        x - upper
    } else {
        0.0
    }
}

/// dm_control's long-tail tolerance: 1 inside `[lower, upper]`, otherwise `1 / ((z·s)² + 1)` with
/// `z = d / margin` (`d` the distance outside the bounds) and `s = √(1/value_at_margin − 1)`, so the value is
/// `value_at_margin` at one margin outside. A margin ≤ 0 makes it binary.
///
/// ```
/// # use pacoh_core::control::reward::long_tail_tolerance;
/// assert_eq!(long_tail_tolerance(0.6, 0.0, 0.1, 0.5, 0.2), 0.2);
/// ```
pub fn long_tail_tolerance(
    x: f32,
    lower: f32,
    upper: f32,
    margin: f32,
    value_at_margin: f32,
) -> f32 {
    let d = distance_outside(x, lower, upper);
    if d <= 0.0 {
        1.0
    } else if margin <= 0.0 {
        0.0
    } else {
        let zs = d / margin * libm::sqrtf(1.0 / value_at_margin - 1.0);
        1.0 / (zs * zs + 1.0)
    }
}

/// rllib's tolerance: 1 inside `[lower, upper]`, otherwise `0.1^{(d/margin)²}` (`d` the distance outside the
/// bounds): a Gaussian worth 0.1 one margin outside. A margin ≤ 0 makes it binary. Values that would fall
/// below `f32::MIN_POSITIVE` (≈ 1.2·10⁻³⁸, beyond about 6.2 margins) are 0: subnormal results carry no
/// information for a reward and cost ~100 cycles per operation on x86 (a sparse pendulum hanging down sits
/// at 6.5 margins).
///
/// ```
/// # use pacoh_core::control::reward::gaussian_tolerance;
/// assert!((gaussian_tolerance(1.0, -0.5, 0.5, 0.5) - 0.1).abs() < 1e-6);
/// assert_eq!(gaussian_tolerance(0.3, -0.5, 0.5, 0.0), 1.0);
/// ```
pub fn gaussian_tolerance(x: f32, lower: f32, upper: f32, margin: f32) -> f32 {
    let d = distance_outside(x, lower, upper);
    if d <= 0.0 {
        1.0
    } else if margin <= 0.0 {
        0.0
    } else {
        let z = d / margin;
        let z2 = z * z;
        if z2 > GAUSSIAN_TOL_CUTOFF {
            0.0
        } else {
            libm::expf(LN_0_1 * z2)
        }
    }
}

/// Sum of squares of the action components.
fn sq_norm(a: &[f32]) -> f32 {
    a.iter().map(|v| v * v).sum()
}

/// Distance of the car from the goal position and its absolute heading error.
fn car_errors(obs: &[f32; 6]) -> (f32, f32) {
    let [x, y, theta, ..] = *obs;
    let [gx, gy, gtheta] = CAR_GOAL;
    let (dx, dy) = (x - gx, y - gy);
    (
        libm::sqrtf(dx * dx + dy * dy),
        libm::fabsf(wrap_angle(theta - gtheta)),
    )
}

/// Per-step reward of the car's reverse-parking task on the observation `[x, y, θ, v_x, v_y, ω]` reached and
/// the action `[steering, throttle]`: `tol(dist) + 0.5·tol(|Δθ|) − ctrl_cost·‖a‖²` (module docs). The goal
/// bonus is separate: [`car_goal_bonus`].
///
/// ```
/// # use pacoh_core::control::reward::car_reward;
/// // 0.6 m from the goal (one margin past the bound) with the right heading: 0.2 + 0.5.
/// let r = car_reward(&[0.6, 0.0, -core::f32::consts::FRAC_PI_2, 0.0, 0.0, 0.0], &[0.0, 0.0], 0.005);
/// assert!((r - 0.7).abs() < 1e-6);
/// ```
pub fn car_reward(obs: &[f32; 6], action: &[f32; 2], ctrl_cost: f32) -> f32 {
    let (dist, dtheta) = car_errors(obs);
    let tol = |v| {
        long_tail_tolerance(
            v,
            0.0,
            CAR_TOL_UPPER,
            CAR_TOL_MARGIN,
            CAR_TOL_VALUE_AT_MARGIN,
        )
    };
    tol(dist) + 0.5 * tol(dtheta) - ctrl_cost * sq_norm(action)
}

/// The car is parked: within [`CAR_GOAL_DIST`] of the goal, heading within [`CAR_GOAL_ANGLE`], and
/// `‖(v_x, v_y, ω)‖` below [`CAR_GOAL_SPEED`] (the norm does not depend on the frame of the velocities).
pub fn car_goal_reached(obs: &[f32; 6]) -> bool {
    let (dist, dtheta) = car_errors(obs);
    let [.., vx, vy, omega] = *obs;
    dist < CAR_GOAL_DIST
        && dtheta < CAR_GOAL_ANGLE
        && libm::sqrtf(vx * vx + vy * vy + omega * omega) < CAR_GOAL_SPEED
}

/// The car has left the arena: `x ∉ [−2.55, 1.6]` or `y ∉ [−3.2, 2.7]`.
pub fn car_out_of_bounds(obs: &[f32; 6]) -> bool {
    let [x, y, ..] = *obs;
    let [x_lo, x_hi] = CAR_X_BOUNDS;
    let [y_lo, y_hi] = CAR_Y_BOUNDS;
    !(x_lo..=x_hi).contains(&x) || !(y_lo..=y_hi).contains(&y)
}

/// The bonus for reaching the goal in the step that brings the episode to `steps_taken` steps (counting that
/// step): `1.5·(max_steps − steps_taken)`, zero if no steps remain.
///
/// ```
/// # use pacoh_core::control::reward::car_goal_bonus;
/// assert_eq!(car_goal_bonus(200, 150), 75.0);
/// assert_eq!(car_goal_bonus(200, 250), 0.0);
/// ```
pub fn car_goal_bonus(max_steps: usize, steps_taken: usize) -> f32 {
    CAR_GOAL_BONUS_PER_STEP * max_steps.saturating_sub(steps_taken) as f32
}

/// The pendulum's angle from upright, `atan2(sin θ, cos θ)` ∈ (−π, π].
fn pendulum_angle(obs: &[f32; 3]) -> f32 {
    let [c, s, _] = *obs;
    libm::atan2f(s, c)
}

/// The dense pendulum reward on `[cos θ, sin θ, ω]`: `−(θ² + 0.1 ω²) − action_cost·Σa²`.
///
/// ```
/// # use pacoh_core::control::reward::pendulum_dense_reward;
/// // Hanging down at rest: −π².
/// let r = pendulum_dense_reward(&[-1.0, 0.0, 0.0], &[0.0], 0.001);
/// assert!((r + core::f32::consts::PI * core::f32::consts::PI).abs() < 1e-5);
/// ```
pub fn pendulum_dense_reward(obs: &[f32; 3], action: &[f32; 1], action_cost: f32) -> f32 {
    let theta = pendulum_angle(obs);
    let [.., omega] = *obs;
    -(theta * theta + 0.1 * omega * omega) - action_cost * sq_norm(action)
}

/// The sparse action reward `weight·Σ_i (tol(a_i; [−0.1, 0.1], margin 0.1) − 1)` (Gaussian tolerance): 0 for
/// small actions, down to `−weight` per component for large ones.
pub fn sparse_action_reward(action: &[f32], weight: f32) -> f32 {
    weight
        * action
            .iter()
            .map(|&a| gaussian_tolerance(a, -0.1, 0.1, 0.1) - 1.0)
            .sum::<f32>()
}

/// The sparse pendulum reward on `[cos θ, sin θ, ω]`:
/// `tol(cos θ; [0.95, 1], 0.3)·tol(ω; [−0.5, 0.5], 0.5) + sparse_action_reward(a, action_cost)`.
///
/// ```
/// # use pacoh_core::control::reward::pendulum_sparse_reward;
/// assert_eq!(pendulum_sparse_reward(&[1.0, 0.0, 0.2], &[0.05], 0.1), 1.0);
/// ```
pub fn pendulum_sparse_reward(obs: &[f32; 3], action: &[f32; 1], action_cost: f32) -> f32 {
    let [c, _, omega] = *obs;
    gaussian_tolerance(c, 0.95, 1.0, 0.3) * gaussian_tolerance(omega, -0.5, 0.5, 0.5)
        + sparse_action_reward(action, action_cost)
}

/// The dense cart-pole reward on `[x, cos θ, sin θ, ẋ, θ̇]` (θ = 0 hanging down):
/// `exp(−‖tip − (0, l)‖² / 0.6²) − action_cost·Σa²` with the tip at `(x + l sin θ, −l cos θ)`.
///
/// ```
/// # use pacoh_core::control::reward::cartpole_dense_reward;
/// // Upright over the centre: the maximum, 1.
/// assert_eq!(cartpole_dense_reward(&[0.0, -1.0, 0.0, 0.0, 0.0], &[0.0], 0.6, 0.01), 1.0);
/// ```
pub fn cartpole_dense_reward(
    obs: &[f32; 5],
    action: &[f32; 1],
    pole_length: f32,
    action_cost: f32,
) -> f32 {
    let [x, c, s, ..] = *obs;
    let dx = x + pole_length * s;
    let dy = -pole_length * c - pole_length;
    let scale2 = CARTPOLE_LENGTH_SCALE * CARTPOLE_LENGTH_SCALE;
    libm::expf(-(dx * dx + dy * dy) / scale2) - action_cost * sq_norm(action)
}

/// The sparse cart-pole reward on `[x, cos θ, sin θ, ẋ, θ̇]` (θ = 0 hanging down): 1 while the cart is within
/// ±2.5 m and the pole within `−cos θ ≥ 0.995` of upright (about 5.7°), else 0; minus `action_cost·Σa²`.
///
/// ```
/// # use pacoh_core::control::reward::cartpole_sparse_reward;
/// assert_eq!(cartpole_sparse_reward(&[1.0, -1.0, 0.0, 0.0, 0.0], &[0.0], 0.01), 1.0);
/// assert_eq!(cartpole_sparse_reward(&[3.0, -1.0, 0.0, 0.0, 0.0], &[0.0], 0.01), 0.0);
/// ```
pub fn cartpole_sparse_reward(obs: &[f32; 5], action: &[f32; 1], action_cost: f32) -> f32 {
    let [x, c, ..] = *obs;
    let h = CARTPOLE_RAIL_HALF_LENGTH;
    gaussian_tolerance(x, -h, h, 0.0) * gaussian_tolerance(-c, 0.995, 1.0, 0.0)
        - action_cost * sq_norm(action)
}

/// The dense double-pendulum reward on `[cos θ₁, sin θ₁, cos θ₂, sin θ₂, θ̇₁, θ̇₂]` (θ = 0 upright):
/// `exp(−‖tip − (0, 2l)‖² / 0.5²) − action_cost·Σa²` with both links of the nominal length `l`.
///
/// ```
/// # use pacoh_core::control::reward::double_pendulum_reward;
/// // Both links upright: the maximum, 1.
/// assert_eq!(double_pendulum_reward(&[1.0, 0.0, 1.0, 0.0, 0.0, 0.0], &[0.0, 0.0], 0.01), 1.0);
/// ```
pub fn double_pendulum_reward(obs: &[f32; 6], action: &[f32; 2], action_cost: f32) -> f32 {
    let [c1, s1, c2, s2, ..] = *obs;
    let l = DOUBLE_PENDULUM_LINK_LENGTH;
    let dx = l * s1 + l * s2;
    let dy = l * c1 + l * c2 - 2.0 * l;
    let scale2 = DOUBLE_PENDULUM_LENGTH_SCALE * DOUBLE_PENDULUM_LENGTH_SCALE;
    libm::expf(-(dx * dx + dy * dy) / scale2) - action_cost * sq_norm(action)
}

/// Euclidean distance between two points.
fn distance3(a: [f32; 3], b: [f32; 3]) -> f32 {
    let d2: f32 = a.iter().zip(&b).map(|(x, y)| (x - y) * (x - y)).sum();
    libm::sqrtf(d2)
}

/// Per-step reward of the half-cheetah running in direction `direction` (±1) on the observation reached
/// (`obs[0]` its forward velocity) and the 6 torques: `direction·v_x − action_cost·Σa²`.
///
/// ```
/// # use pacoh_core::control::reward::half_cheetah_reward;
/// assert_eq!(half_cheetah_reward(2.0, &[0.5; 6], 1.0, 0.1), 2.0 - 0.1 * 1.5);
/// ```
pub fn half_cheetah_reward(v_x: f32, action: &[f32; 6], direction: f32, action_cost: f32) -> f32 {
    direction * v_x - action_cost * sq_norm(action)
}

/// Per-step reward of the pusher on the observation reached (23 values, tip, object and goal at 14, 17 and
/// 20) and the 7 normalised torques; dense or sparse (module docs).
///
/// ```
/// # use pacoh_core::control::reward::pusher_reward;
/// let mut obs = [0.0f32; 23];
/// obs[17] = 0.3; // the object 0.3 m from the tip and the goal, both at the origin
/// assert!((pusher_reward(&obs, &[0.0; 7], false, 0.4) + 0.3 + 0.15).abs() < 1e-6);
/// // Sparse: one margin from the tip (0.05 + 0.3 is the bound plus the margin) is worth 0.1 of the reach.
/// obs[17] = 0.35;
/// let r = pusher_reward(&obs, &[0.0; 7], true, 0.4);
/// assert!((r - 0.1 * (0.5 + 0.5 * 0.1f32.powf(4.0))).abs() < 1e-6);
/// ```
pub fn pusher_reward(obs: &[f32; 23], action: &[f32; 7], sparse: bool, action_cost: f32) -> f32 {
    let tip = [obs[14], obs[15], obs[16]];
    let object = [obs[17], obs[18], obs[19]];
    let goal = [obs[20], obs[21], obs[22]];
    let to_tip = distance3(object, tip);
    let to_goal = distance3(object, goal);
    let state = if sparse {
        gaussian_tolerance(to_tip, 0.0, 0.05, 0.3)
            * (0.5 + 0.5 * gaussian_tolerance(to_goal, 0.0, 0.15, 0.1))
    } else {
        -to_goal - 0.5 * to_tip
    };
    state - action_cost * sq_norm(action)
}

/// Whether the ant's torso height `z` lies in [`ANT_HEALTHY_Z`].
pub fn ant_healthy(z: f32) -> bool {
    (ANT_HEALTHY_Z[0]..=ANT_HEALTHY_Z[1]).contains(&z)
}

/// Per-step reward of Ant-Direction on the observation reached ([`ANT_OBS`] values) and the 8 torques, the
/// goal direction at angle `angle` (rad): velocity along it, plus the healthy reward, less the action and
/// contact costs (module docs).
///
/// ```
/// # use pacoh_core::control::reward::{ant_direction_reward, ANT_OBS};
/// let mut obs = [0.0f32; ANT_OBS];
/// obs[..3].copy_from_slice(&[0.0, 2.0, 0.5]); // 2 m/s along +y, torso 0.5 m up
/// let r = ant_direction_reward(&obs, &[0.0; 8], core::f32::consts::FRAC_PI_2, 0.5, 5e-4);
/// assert!((r - 3.0).abs() < 1e-6);
/// ```
pub fn ant_direction_reward(
    obs: &[f32; ANT_OBS],
    action: &[f32; 8],
    angle: f32,
    action_cost: f32,
    contact_cost: f32,
) -> f32 {
    let forward = libm::cosf(angle) * obs[0] + libm::sinf(angle) * obs[1];
    let healthy = if ant_healthy(obs[2]) {
        ANT_HEALTHY_REWARD
    } else {
        0.0
    };
    forward + healthy
        - action_cost * sq_norm(action)
        - contact_cost * sq_norm(&obs[ANT_CONTACT_START..])
}

/// A task: which reward and termination apply, with their parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Task {
    /// RC car reverse parking; observation `[x, y, θ, v_x, v_y, ω]`, action `[steering, throttle]`.
    CarParking {
        /// Weight of `‖a‖²` (default [`CAR_CTRL_COST`]).
        ctrl_cost: f32,
    },
    /// Pendulum swing-up; observation `[cos θ, sin θ, ω]` (θ = 0 upright), action `[torque]`.
    Pendulum {
        /// Sparse (tolerance) reward instead of the dense quadratic one.
        sparse: bool,
        /// Weight of the action term (defaults [`PENDULUM_ACTION_COST`], [`SPARSE_PENDULUM_ACTION_COST`]).
        action_cost: f32,
    },
    /// Cart-pole swing-up; observation `[x, cos θ, sin θ, ẋ, θ̇]` (θ = 0 hanging down), action `[force]`.
    CartPole {
        /// Binary reward instead of the dense tip-distance one.
        sparse: bool,
        /// Weight of `Σa²` (default [`CARTPOLE_ACTION_COST`]).
        action_cost: f32,
        /// Pole length (m) the dense reward assumes (default the nominal [`CARTPOLE_POLE_LENGTH`]).
        pole_length: f32,
    },
    /// Double-pendulum swing-up; observation `[cos θ₁, sin θ₁, cos θ₂, sin θ₂, θ̇₁, θ̇₂]` (θ = 0 upright),
    /// action `[τ₁, τ₂]`.
    DoublePendulum {
        /// Weight of `Σa²` (default [`DOUBLE_PENDULUM_ACTION_COST`]).
        action_cost: f32,
    },
    /// MuJoCo half-cheetah running along `direction`·x; observation [`HALF_CHEETAH_OBS`] values, 6 torques.
    HalfCheetah {
        /// +1 forwards, −1 backwards.
        direction: f32,
        /// Weight of `Σa²` (defaults [`HALF_CHEETAH_ACTION_COST`], [`CHEETAH_DIR_ACTION_COST`]).
        action_cost: f32,
    },
    /// MuJoCo pusher: the arm's tip brings the object to the goal; observation [`PUSHER_OBS`] values, 7
    /// normalised torques.
    Pusher {
        /// The reference's sparse reach-then-fetch reward instead of Gymnasium's dense one.
        sparse: bool,
        /// Weight of `Σa²` on the normalised action (default [`PUSHER_ACTION_COST`]).
        action_cost: f32,
    },
    /// MuJoCo ant running towards the goal angle; observation [`ANT_OBS`] values, 8 torques.
    AntDirection {
        /// Goal direction (rad, counter-clockwise from +x).
        angle: f32,
        /// Weight of `Σa²` (default [`ANT_ACTION_COST`]).
        action_cost: f32,
        /// Weight of the clipped contact wrenches' `Σf²` (default [`ANT_CONTACT_COST`]).
        contact_cost: f32,
    },
}

/// The first `N` components of `s`, if it has that many.
fn head<const N: usize>(s: &[f32]) -> Option<[f32; N]> {
    s.get(..N).and_then(|h| h.try_into().ok())
}

impl Task {
    /// The car-parking task with the default control cost.
    pub const fn car_parking() -> Self {
        Task::CarParking {
            ctrl_cost: CAR_CTRL_COST,
        }
    }

    /// The pendulum swing-up, dense or sparse, with that variant's default action cost.
    pub const fn pendulum(sparse: bool) -> Self {
        Task::Pendulum {
            sparse,
            action_cost: if sparse {
                SPARSE_PENDULUM_ACTION_COST
            } else {
                PENDULUM_ACTION_COST
            },
        }
    }

    /// The cart-pole swing-up, dense or sparse, with the default action cost and the nominal pole length.
    pub const fn cart_pole(sparse: bool) -> Self {
        Task::CartPole {
            sparse,
            action_cost: CARTPOLE_ACTION_COST,
            pole_length: CARTPOLE_POLE_LENGTH,
        }
    }

    /// The double-pendulum swing-up with the default action cost.
    pub const fn double_pendulum() -> Self {
        Task::DoublePendulum {
            action_cost: DOUBLE_PENDULUM_ACTION_COST,
        }
    }

    /// The half-cheetah running forwards (`direction` 1, the randomised half-cheetah) or in a direction ±1
    /// (Half-Cheetah-Direction), with that family's default action cost.
    pub const fn half_cheetah(direction: f32, direction_task: bool) -> Self {
        Task::HalfCheetah {
            direction,
            action_cost: if direction_task {
                CHEETAH_DIR_ACTION_COST
            } else {
                HALF_CHEETAH_ACTION_COST
            },
        }
    }

    /// The pusher, dense or sparse, with the default action cost.
    pub const fn pusher(sparse: bool) -> Self {
        Task::Pusher {
            sparse,
            action_cost: PUSHER_ACTION_COST,
        }
    }

    /// Ant-Direction towards `angle` (rad), with the default costs.
    pub const fn ant_direction(angle: f32) -> Self {
        Task::AntDirection {
            angle,
            action_cost: ANT_ACTION_COST,
            contact_cost: ANT_CONTACT_COST,
        }
    }

    /// The same task with the weight of its action term set to `cost` (the car's `ctrl_cost`, the
    /// pendulum's and cart-pole's `action_cost`).
    ///
    /// ```
    /// # use pacoh_core::control::reward::Task;
    /// let free = Task::pendulum(true).with_action_cost(0.0);
    /// assert_eq!(free.reward(&[-1.0, 0.0, 0.0], &[1.0]), 0.0);
    /// ```
    pub const fn with_action_cost(self, cost: f32) -> Self {
        match self {
            Task::CarParking { .. } => Task::CarParking { ctrl_cost: cost },
            Task::Pendulum { sparse, .. } => Task::Pendulum {
                sparse,
                action_cost: cost,
            },
            Task::CartPole {
                sparse,
                pole_length,
                ..
            } => Task::CartPole {
                sparse,
                action_cost: cost,
                pole_length,
            },
            Task::DoublePendulum { .. } => Task::DoublePendulum { action_cost: cost },
            Task::HalfCheetah { direction, .. } => Task::HalfCheetah {
                direction,
                action_cost: cost,
            },
            Task::Pusher { sparse, .. } => Task::Pusher {
                sparse,
                action_cost: cost,
            },
            Task::AntDirection {
                angle,
                contact_cost,
                ..
            } => Task::AntDirection {
                angle,
                action_cost: cost,
                contact_cost,
            },
        }
    }

    /// Length of the observation the task reads.
    pub const fn obs_dim(&self) -> usize {
        match self {
            Task::CarParking { .. } => 6,
            Task::Pendulum { .. } => 3,
            Task::CartPole { .. } => 5,
            Task::DoublePendulum { .. } => 6,
            Task::HalfCheetah { .. } => HALF_CHEETAH_OBS,
            Task::Pusher { .. } => PUSHER_OBS,
            Task::AntDirection { .. } => ANT_OBS,
        }
    }

    /// Number of true action components (any further components, such as hallucinated controls, are ignored).
    pub const fn action_dim(&self) -> usize {
        match self {
            Task::CarParking { .. } | Task::DoublePendulum { .. } => 2,
            Task::Pendulum { .. } | Task::CartPole { .. } => 1,
            Task::HalfCheetah { .. } => 6,
            Task::Pusher { .. } => 7,
            Task::AntDirection { .. } => 8,
        }
    }

    /// Per-step reward for reaching `next_obs` with `action`; `NaN` if a slice is too short. For the car this
    /// excludes the goal bonus ([`Task::goal_bonus`]).
    pub fn reward(&self, next_obs: &[f32], action: &[f32]) -> f32 {
        self.try_reward(next_obs, action).unwrap_or(f32::NAN)
    }

    fn try_reward(&self, next_obs: &[f32], action: &[f32]) -> Option<f32> {
        Some(match *self {
            Task::CarParking { ctrl_cost } => {
                car_reward(&head(next_obs)?, &head(action)?, ctrl_cost)
            }
            Task::Pendulum {
                sparse,
                action_cost,
            } => {
                let (o, a) = (head(next_obs)?, head(action)?);
                if sparse {
                    pendulum_sparse_reward(&o, &a, action_cost)
                } else {
                    pendulum_dense_reward(&o, &a, action_cost)
                }
            }
            Task::CartPole {
                sparse,
                action_cost,
                pole_length,
            } => {
                let (o, a) = (head(next_obs)?, head(action)?);
                if sparse {
                    cartpole_sparse_reward(&o, &a, action_cost)
                } else {
                    cartpole_dense_reward(&o, &a, pole_length, action_cost)
                }
            }
            Task::DoublePendulum { action_cost } => {
                double_pendulum_reward(&head(next_obs)?, &head(action)?, action_cost)
            }
            Task::HalfCheetah {
                direction,
                action_cost,
            } => {
                let o: [f32; HALF_CHEETAH_OBS] = head(next_obs)?;
                half_cheetah_reward(o[0], &head(action)?, direction, action_cost)
            }
            Task::Pusher {
                sparse,
                action_cost,
            } => pusher_reward(&head(next_obs)?, &head(action)?, sparse, action_cost),
            Task::AntDirection {
                angle,
                action_cost,
                contact_cost,
            } => ant_direction_reward(
                &head(next_obs)?,
                &head(action)?,
                angle,
                action_cost,
                contact_cost,
            ),
        })
    }

    /// The episode ends at `obs` before its step limit: for the car, goal reached or out of bounds; for the
    /// ant, the torso outside [`ANT_HEALTHY_Z`] (or a non-finite component); the pendulums, the cart-pole,
    /// the half-cheetah and the pusher never terminate early. `true` if `obs` is too short.
    pub fn terminated(&self, obs: &[f32]) -> bool {
        match self {
            Task::CarParking { .. } => {
                head(obs).is_none_or(|o| car_goal_reached(&o) || car_out_of_bounds(&o))
            }
            Task::AntDirection { .. } => head::<ANT_OBS>(obs)
                .is_none_or(|o| !ant_healthy(o[2]) || o.iter().any(|v| !v.is_finite())),
            Task::Pendulum { .. }
            | Task::CartPole { .. }
            | Task::DoublePendulum { .. }
            | Task::HalfCheetah { .. }
            | Task::Pusher { .. } => obs.len() < self.obs_dim(),
        }
    }

    /// The one-off bonus for the step that reaches `next_obs` as step number `steps_taken` (counting it) of an
    /// episode of `max_steps`: [`car_goal_bonus`] when the car reaches its goal, otherwise 0.
    pub fn goal_bonus(&self, next_obs: &[f32], steps_taken: usize, max_steps: usize) -> f32 {
        match self {
            Task::CarParking { .. } => match head(next_obs) {
                Some(o) if car_goal_reached(&o) => car_goal_bonus(max_steps, steps_taken),
                _ => 0.0,
            },
            Task::Pendulum { .. }
            | Task::CartPole { .. }
            | Task::DoublePendulum { .. }
            | Task::HalfCheetah { .. }
            | Task::Pusher { .. }
            | Task::AntDirection { .. } => 0.0,
        }
    }
}

/// Per-step reward of `task` for reaching `next_obs` with `action` ([`Task::reward`]).
pub fn reward(task: &Task, next_obs: &[f32], action: &[f32]) -> f32 {
    task.reward(next_obs, action)
}

/// Whether `task`'s episode ends at `obs` before its step limit ([`Task::terminated`]).
pub fn terminated(task: &Task, obs: &[f32]) -> bool {
    task.terminated(obs)
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOAL_OBS: [f32; 6] = [0.0, 0.0, -FRAC_PI_2, 0.0, 0.0, 0.0];

    fn close(a: f32, b: f32, tol: f32) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn wrap_angle_range() {
        for k in -20..=20 {
            let a = k as f32 * 0.77;
            let w = wrap_angle(a);
            assert!((-PI..PI).contains(&w), "{a} -> {w}");
            // Same angle: sin and cos unchanged.
            assert!(close(libm::sinf(w), libm::sinf(a), 1e-5));
            assert!(close(libm::cosf(w), libm::cosf(a), 1e-5));
        }
        assert!(close(wrap_angle(PI), -PI, 1e-6));
    }

    #[test]
    fn long_tail_values() {
        // Inside, on the bound, one margin out (0.2), two margins out: 1/((2·2)² + 1) = 1/17.
        assert_eq!(long_tail_tolerance(0.05, 0.0, 0.1, 0.5, 0.2), 1.0);
        assert_eq!(long_tail_tolerance(0.1, 0.0, 0.1, 0.5, 0.2), 1.0);
        assert!(close(
            long_tail_tolerance(0.6, 0.0, 0.1, 0.5, 0.2),
            0.2,
            1e-6
        ));
        assert!(close(
            long_tail_tolerance(1.1, 0.0, 0.1, 0.5, 0.2),
            1.0 / 17.0,
            1e-6
        ));
        // Below the lower bound too, and zero margin is binary.
        assert!(close(
            long_tail_tolerance(-0.5, 0.0, 0.1, 0.5, 0.2),
            0.2,
            1e-6
        ));
        assert_eq!(long_tail_tolerance(0.2, 0.0, 0.1, 0.0, 0.2), 0.0);
    }

    #[test]
    fn gaussian_values() {
        // 0.1^(z²): z = 1 → 0.1, z = 2 → 1e-4, z = 0.5 → 0.1^0.25 = 0.562341.
        assert!(close(gaussian_tolerance(1.0, -0.5, 0.5, 0.5), 0.1, 1e-6));
        assert!(close(gaussian_tolerance(-1.5, -0.5, 0.5, 0.5), 1e-4, 1e-8));
        assert!(close(
            gaussian_tolerance(0.75, -0.5, 0.5, 0.5),
            0.562_341_3,
            1e-6
        ));
        assert_eq!(gaussian_tolerance(0.501, -0.5, 0.5, 0.0), 0.0);
        assert_eq!(gaussian_tolerance(0.5, -0.5, 0.5, 0.0), 1.0);
    }

    #[test]
    fn car_reward_known_states() {
        // At the goal, no action: 1.5; with full action on both axes: 1.5 − 0.005·2.
        assert_eq!(car_reward(&GOAL_OBS, &[0.0, 0.0], CAR_CTRL_COST), 1.5);
        assert!(close(
            car_reward(&GOAL_OBS, &[1.0, -1.0], CAR_CTRL_COST),
            1.49,
            1e-6
        ));
        // Heading 0 instead of −π/2: |Δθ| = π/2, z = (π/2 − 0.1)/0.5 = 2.941593, tol = 1/(4z² + 1) = 0.028081.
        let r = car_reward(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0], &[0.0, 0.0], CAR_CTRL_COST);
        assert!(close(r, 1.0 + 0.5 * 0.028_081, 1e-5), "{r}");
        // Heading error wraps: θ = 3π/2 is the goal heading too.
        let r = car_reward(&[0.0, 0.0, 1.5 * PI, 0.0, 0.0, 0.0], &[0.0, 0.0], 0.0);
        assert!(close(r, 1.5, 1e-6), "{r}");
        // The start pose (−1.04, −1.42, π/2): dist = 1.760114, z = 3.320227, tol = 1/(4z²+1) = 0.022175;
        // |Δθ| = π, z = 6.083185, tol = 0.006710.
        let r = car_reward(&[-1.04, -1.42, FRAC_PI_2, 0.0, 0.0, 0.0], &[0.0, 0.0], 0.0);
        assert!(close(r, 0.022_175 + 0.5 * 0.006_710, 1e-5), "{r}");
    }

    #[test]
    fn car_goal_and_bounds() {
        assert!(car_goal_reached(&GOAL_OBS));
        // Just inside each threshold, then just outside.
        assert!(car_goal_reached(&[
            0.1,
            0.1,
            -FRAC_PI_2 + 0.5,
            0.5,
            0.3,
            0.5
        ]));
        assert!(!car_goal_reached(&[0.11, 0.11, -FRAC_PI_2, 0.0, 0.0, 0.0]));
        assert!(!car_goal_reached(&[
            0.0,
            0.0,
            -FRAC_PI_2 + 0.53,
            0.0,
            0.0,
            0.0
        ]));
        assert!(!car_goal_reached(&[0.0, 0.0, -FRAC_PI_2, 0.5, 0.5, 0.4]));
        assert!(!car_out_of_bounds(&GOAL_OBS));
        assert!(!car_out_of_bounds(&[-2.55, 2.7, 0.0, 0.0, 0.0, 0.0]));
        assert!(car_out_of_bounds(&[-2.56, 0.0, 0.0, 0.0, 0.0, 0.0]));
        assert!(car_out_of_bounds(&[1.61, 0.0, 0.0, 0.0, 0.0, 0.0]));
        assert!(car_out_of_bounds(&[0.0, -3.21, 0.0, 0.0, 0.0, 0.0]));
        assert!(car_out_of_bounds(&[0.0, 2.71, 0.0, 0.0, 0.0, 0.0]));
        assert!(car_out_of_bounds(&[f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]));
        assert_eq!(car_goal_bonus(200, 1), 298.5);
        assert_eq!(car_goal_bonus(200, 200), 0.0);
    }

    #[test]
    fn pendulum_rewards() {
        // θ = π/2 (cos 0, sin 1), ω = 2, a = 0.5: −(π²/4 + 0.4) − 0.001·0.25.
        let r = pendulum_dense_reward(&[0.0, 1.0, 2.0], &[0.5], PENDULUM_ACTION_COST);
        assert!(close(r, -(2.467_401 + 0.4) - 0.000_25, 1e-5), "{r}");
        // Sparse: cos θ = 0.65 (one margin below 0.95) and ω = 1 (one margin out): 0.1·0.1.
        let r = pendulum_sparse_reward(&[0.65, 0.76, 1.0], &[0.0], SPARSE_PENDULUM_ACTION_COST);
        assert!(close(r, 0.01, 1e-7), "{r}");
        // Upright and slow: 1; a = 0.2 (one margin out) costs 0.1·(0.1 − 1).
        let r = pendulum_sparse_reward(&[1.0, 0.0, 0.0], &[0.2], SPARSE_PENDULUM_ACTION_COST);
        assert!(close(r, 1.0 - 0.09, 1e-6), "{r}");
        // Hanging down: the state term 0.1^(6.5²) ≈ 5.6e−43 is subnormal in f32, so exactly 0.
        let r = pendulum_sparse_reward(&[-1.0, 0.0, 0.0], &[0.0], SPARSE_PENDULUM_ACTION_COST);
        assert_eq!(r, 0.0);
        // The cut-off is continuous enough: just inside it the value is the smallest normal magnitude.
        let z = libm::sqrtf(GAUSSIAN_TOL_CUTOFF);
        let v = gaussian_tolerance(0.5 + 0.5 * z, -0.5, 0.5, 0.5);
        assert!((f32::MIN_POSITIVE..2e-38).contains(&v), "{v}");
        assert_eq!(
            gaussian_tolerance(0.5 + 0.5 * (z + 1e-3), -0.5, 0.5, 0.5),
            0.0
        );
        assert!(close(sparse_action_reward(&[1.0, -1.0], 1.0), -2.0, 1e-6));
    }

    #[test]
    fn cartpole_rewards() {
        let l = CARTPOLE_POLE_LENGTH;
        // Hanging down at x = 0: tip (0, −0.6), distance 1.2 → exp(−1.44/0.36) = e^−4.
        let r = cartpole_dense_reward(&[0.0, 1.0, 0.0, 0.0, 0.0], &[0.0], l, 0.0);
        assert!(close(r, 0.018_315_64, 1e-7), "{r}");
        // Horizontal (θ = π/2, tip at (x + 0.6, 0)) with x = −0.6: tip (0, 0), distance 0.6 → e^−1; a = 1.
        let r = cartpole_dense_reward(&[-0.6, 0.0, 1.0, 0.0, 0.0], &[1.0], l, CARTPOLE_ACTION_COST);
        assert!(close(r, 0.367_879_4 - 0.01, 1e-6), "{r}");
        // Upright but 0.6 m off centre: e^−1.
        let r = cartpole_dense_reward(&[0.6, -1.0, 0.0, 0.0, 0.0], &[0.0], l, 0.0);
        assert!(close(r, 0.367_879_4, 1e-6), "{r}");
        // Sparse: 5° off upright pays (−cos 5° = 0.99619 > 0.995), 6° does not (0.99452).
        let (c5, s5) = (libm::cosf(PI - 0.087_266), libm::sinf(PI - 0.087_266));
        let (c6, s6) = (libm::cosf(PI - 0.104_72), libm::sinf(PI - 0.104_72));
        assert_eq!(
            cartpole_sparse_reward(&[2.4, c5, s5, 0.0, 0.0], &[0.0], 0.0),
            1.0
        );
        assert_eq!(
            cartpole_sparse_reward(&[0.0, c6, s6, 0.0, 0.0], &[0.0], 0.0),
            0.0
        );
        assert!(close(
            cartpole_sparse_reward(&[0.0, -1.0, 0.0, 0.0, 0.0], &[-0.5], CARTPOLE_ACTION_COST),
            1.0 - 0.0025,
            1e-7
        ));
    }

    #[test]
    fn task_entry_points() {
        let car = Task::car_parking();
        assert_eq!(reward(&car, &GOAL_OBS, &[0.0, 0.0]), 1.5);
        // Extra action components (hallucinated controls) are ignored.
        assert_eq!(reward(&car, &GOAL_OBS, &[0.0, 0.0, 1.0, 1.0, 1.0]), 1.5);
        assert!(reward(&car, &GOAL_OBS[..5], &[0.0, 0.0]).is_nan());
        assert!(reward(&car, &GOAL_OBS, &[0.0]).is_nan());
        assert!(terminated(&car, &GOAL_OBS));
        assert!(terminated(&car, &[0.0; 3]));
        assert!(!terminated(&car, &[-1.04, -1.42, FRAC_PI_2, 0.0, 0.0, 0.0]));
        assert_eq!(car.goal_bonus(&GOAL_OBS, 50, 200), 225.0);
        assert_eq!(
            car.goal_bonus(&[1.0, 0.0, 0.0, 0.0, 0.0, 0.0], 50, 200),
            0.0
        );

        let p = Task::pendulum(true);
        assert_eq!(p.obs_dim(), 3);
        assert_eq!(p.action_dim(), 1);
        assert_eq!(reward(&p, &[1.0, 0.0, 0.0], &[0.0]), 1.0);
        assert!(!terminated(&p, &[-1.0, 0.0, 8.0]));
        assert!(terminated(&p, &[-1.0]));
        assert_eq!(p.goal_bonus(&[1.0, 0.0, 0.0], 10, 250), 0.0);
        assert!(close(
            reward(&Task::pendulum(false), &[-1.0, 0.0, 0.0], &[1.0]),
            -PI * PI - 0.001,
            1e-5
        ));

        let cp = Task::cart_pole(false);
        assert_eq!((cp.obs_dim(), cp.action_dim()), (5, 1));
        assert_eq!(reward(&cp, &[0.0, -1.0, 0.0, 0.0, 0.0], &[0.0]), 1.0);
        assert_eq!(
            reward(&Task::cart_pole(true), &[0.0, 1.0, 0.0, 0.0, 0.0], &[0.0]),
            0.0
        );
        assert!(!terminated(&cp, &[100.0, 1.0, 0.0, 0.0, 0.0]));
    }
}

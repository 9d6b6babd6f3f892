//! The half-cheetah: Gymnasium's `half_cheetah.xml` (a planar two-legged runner, 9 positions, 9 velocities,
//! 6 torques in [−1, 1]), as two plants.
//!
//! - `half-cheetah`: the PACOH-RL paper's randomised half-cheetah. Reward `v_x − 0.1·Σa²`, 250 steps, tasks
//!   `default` and `random-<seed>` (the reference's physics randomisation, [`super`]).
//! - `cheetah-dir`: Half-Cheetah-Direction of the meta-RL robustness study (RL², MAML, PEARL, MACAW): nominal
//!   physics, reward `d·v_x − 0.05·Σa²` with the direction `d`, 200 steps; tasks `forward` (also
//!   `default`), `backward` and `random-<seed>` (either, with probability ½).
//! - Observation (18): `[v_x, qpos[1..9], qvel]`, Gymnasium's HalfCheetah-v5 observation behind the forward
//!   velocity `v_x` = (x after − x before) / 0.05 s (its `info["x_velocity"]`, the PACOH-RL reference's
//!   first component). State (19): `qpos`, `qvel`, `v_x`; the state of an observation puts x at 0 (the
//!   dynamics do not depend on it).
//! - Reset (Gymnasium's): `qpos = qpos0 + U(−0.1, 0.1)`, `qvel = 0.1·N(0, 1)` per component, `v_x` = 0.

use std::sync::LazyLock;

use anyhow::{Result, bail};
use pacoh_core::control::reward::Task;
use rand::Rng;

use super::{MjTask, leak_names, numbered};
use crate::plant::{TASK_STREAM, parse_random, rng};

/// Steps per episode of `half-cheetah` (the PACOH-RL reference's).
pub const MAX_STEPS: usize = 250;
/// Steps per episode of `cheetah-dir` (the robustness study's path length).
pub const DIRECTION_MAX_STEPS: usize = 200;

/// The actuated joints, in actuator order.
pub(crate) const ACTION_NAMES: &[&str] = &["bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot"];
/// The model's joints, in `qpos` order.
const JOINTS: [&str; 9] = [
    "rootx", "rootz", "rooty", "bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot",
];

/// `qpos_<joint>` …, `qvel_<joint>` …, `v_x`.
pub(crate) fn state_names() -> &'static [&'static str] {
    static N: LazyLock<&'static [&'static str]> = LazyLock::new(|| {
        let mut n: Vec<String> = JOINTS.iter().map(|j| format!("qpos_{j}")).collect();
        n.extend(JOINTS.iter().map(|j| format!("qvel_{j}")));
        n.push("v_x".into());
        leak_names(n)
    });
    &N
}

/// `v_x`, `qpos_<joint>` without rootx, `qvel_<joint>`.
pub(crate) fn obs_names() -> &'static [&'static str] {
    static N: LazyLock<&'static [&'static str]> = LazyLock::new(|| {
        let mut n = vec!["v_x".to_string()];
        n.extend(JOINTS[1..].iter().map(|j| format!("qpos_{j}")));
        n.extend(JOINTS.iter().map(|j| format!("qvel_{j}")));
        debug_assert_eq!(n.len(), numbered("", 0, 18).len());
        leak_names(n)
    });
    &N
}

/// The task named `name` of `half-cheetah` (`directions` false) or `cheetah-dir`.
pub(crate) fn parse_task(name: &str, directions: bool) -> Result<MjTask> {
    let (physics, direction) = match (directions, name) {
        (false, "default") => (None, 1.0),
        (false, _) => match parse_random(name) {
            Some(seed) => (Some(seed), 1.0),
            None => bail!("unknown half-cheetah task '{name}' (valid: default, random-<seed>)"),
        },
        (true, "default" | "forward") => (None, 1.0),
        (true, "backward") => (None, -1.0),
        (true, _) => match parse_random(name) {
            Some(seed) => (
                None,
                if rng(seed, TASK_STREAM).random_bool(0.5) {
                    1.0
                } else {
                    -1.0
                },
            ),
            None => bail!(
                "unknown cheetah-dir task '{name}' (valid: default, forward, backward, random-<seed>)"
            ),
        },
    };
    Ok(MjTask {
        name: name.to_string(),
        physics,
        reward: Task::half_cheetah(direction, directions),
    })
}

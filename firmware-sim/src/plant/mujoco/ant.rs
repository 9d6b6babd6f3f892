//! Ant-Direction (`ant-dir`), the meta-RL robustness study's locomotion task: Gymnasium's `ant.xml` (a
//! four-legged body on a free joint: 15 positions, 14 velocities, 8 torques in [−1, 1]) run towards a goal
//! angle.
//!
//! - Reward ([`pacoh_core::control::reward::ant_direction_reward`]): the torso's velocity along the goal
//!   direction + 1 while healthy − 0.5·Σa² − 5·10⁻⁴·Σf² (`f` the clipped contact wrenches); the episode
//!   ends when the torso height leaves [0.2, 1.0] m, or after 200 steps.
//! - Observation (107): `[v_x, v_y, qpos[2..15], qvel, f]` — Gymnasium's Ant-v5 observation (contact
//!   wrenches included) behind the torso's planar velocity over the control period (Gymnasium's
//!   `x_velocity`, `y_velocity`). State (111): `qpos`, `qvel`, `v_x, v_y`, the torso's frame position
//!   `x, y` (to difference at the next step), `f`.
//! - Reset (Gymnasium's): `qpos = qpos0 + U(−0.1, 0.1)`, `qvel = 0.1·N(0, 1)` per component.
//! - Tasks: `default` (angle 0, +x), `angle<degrees>` (e.g. `angle90`), `random-<seed>` (uniform on
//!   [0°, 360°)); nominal physics. [`TaskSet`] names a fixed set of tasks drawn once from a seed within an
//!   angle range (the study's sparse task sampling and out-of-distribution splits).

use std::sync::LazyLock;

use anyhow::{Context, Result, bail};
use pacoh_core::control::reward::Task;
use rand::Rng;

use super::{MjTask, leak_names, numbered};
use crate::plant::{TASK_STREAM, parse_random, rng};

/// Steps per episode (the robustness study's path length).
pub const MAX_STEPS: usize = 200;
/// The body whose planar velocity the reward reads.
pub(crate) const TORSO: &str = "torso";
/// The actuated joints, in actuator order.
pub(crate) const ACTION_NAMES: &[&str] = &[
    "hip_4", "ankle_4", "hip_1", "ankle_1", "hip_2", "ankle_2", "hip_3", "ankle_3",
];

/// The contact wrenches' names: `f<body>_<component>` for the 13 bodies after the world.
fn force_names() -> Vec<String> {
    (1..14)
        .flat_map(|b| (0..6).map(move |c| format!("f{b}_{c}")))
        .collect()
}

/// `qpos0` … `qpos14`, `qvel0` … `qvel13`, `v_x`, `v_y`, `torso_x`, `torso_y`, the contact wrenches.
pub(crate) fn state_names() -> &'static [&'static str] {
    static N: LazyLock<&'static [&'static str]> = LazyLock::new(|| {
        let mut n = numbered("qpos", 0, 15);
        n.extend(numbered("qvel", 0, 14));
        n.extend(["v_x", "v_y", "torso_x", "torso_y"].map(String::from));
        n.extend(force_names());
        leak_names(n)
    });
    &N
}

/// `v_x`, `v_y`, `qpos2` … `qpos14`, `qvel0` … `qvel13`, the contact wrenches.
pub(crate) fn obs_names() -> &'static [&'static str] {
    static N: LazyLock<&'static [&'static str]> = LazyLock::new(|| {
        let mut n = vec!["v_x".to_string(), "v_y".to_string()];
        n.extend(numbered("qpos", 2, 15));
        n.extend(numbered("qvel", 0, 14));
        n.extend(force_names());
        leak_names(n)
    });
    &N
}

/// The goal angle (degrees in [0, 360)) of the task named `name`.
fn angle_degrees(name: &str) -> Result<f64> {
    if name == "default" {
        return Ok(0.0);
    }
    if let Some(seed) = parse_random(name) {
        return Ok(rng(seed, TASK_STREAM).random_range(0.0..360.0));
    }
    match name
        .strip_prefix("angle")
        .and_then(|d| d.parse::<f64>().ok())
    {
        Some(d) if d.is_finite() => Ok(d.rem_euclid(360.0)),
        _ => bail!("unknown ant-dir task '{name}' (valid: default, angle<degrees>, random-<seed>)"),
    }
}

/// The task named `name`.
pub(crate) fn parse_task(name: &str) -> Result<MjTask> {
    let degrees = angle_degrees(name)?;
    Ok(MjTask {
        name: name.to_string(),
        physics: None,
        reward: Task::ant_direction(degrees.to_radians() as f32),
    })
}

/// A fixed set of Ant-Direction tasks: `count` goal angles drawn once, uniformly on `[from, to)` degrees,
/// from `seed` (the robustness study's fixed training directions, and its out-of-distribution splits: train
/// on `0-90`, test on `90-360`).
///
/// ```
/// # use firmware_sim::plant::mujoco::ant::TaskSet;
/// let set = TaskSet::parse("15@3:0-90").unwrap();
/// assert_eq!((set.count, set.seed, set.degrees), (15, 3, [0.0, 90.0]));
/// let names = set.names();
/// assert_eq!(names.len(), 15);
/// assert!(names.iter().all(|n| n.starts_with("angle")));
/// assert_eq!(TaskSet::parse("15").unwrap().degrees, [0.0, 360.0]);
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct TaskSet {
    /// Number of tasks.
    pub count: usize,
    /// The seed they are drawn from.
    pub seed: u64,
    /// The angle range `[from, to)` in degrees, `0 ≤ from < to ≤ 360`.
    pub degrees: [f64; 2],
}

impl TaskSet {
    /// Parses `<count>[@<seed>][:<from>-<to>]` (seed 0 and the whole circle when absent).
    pub fn parse(spec: &str) -> Result<Self> {
        let bad = || {
            format!("task set '{spec}': expected <count>[@<seed>][:<from>-<to>], e.g. 15@0:0-90")
        };
        let (head, range) = match spec.split_once(':') {
            Some((h, r)) => (h, Some(r)),
            None => (spec, None),
        };
        let (count, seed) = match head.split_once('@') {
            Some((c, s)) => (c, s.parse::<u64>().with_context(bad)?),
            None => (head, 0),
        };
        let count = count.parse::<usize>().with_context(bad)?;
        let degrees = match range {
            None => [0.0, 360.0],
            Some(r) => {
                let (a, b) = r.split_once('-').with_context(bad)?;
                [
                    a.parse::<f64>().with_context(bad)?,
                    b.parse::<f64>().with_context(bad)?,
                ]
            }
        };
        if count == 0
            || !(0.0..360.0).contains(&degrees[0])
            || !(degrees[0] < degrees[1] && degrees[1] <= 360.0)
        {
            bail!(
                "{}: needs at least one task and 0 <= from < to <= 360",
                bad()
            );
        }
        Ok(Self {
            count,
            seed,
            degrees,
        })
    }

    /// The tasks' names (`angle<degrees>`, to a thousandth of a degree).
    pub fn names(&self) -> Vec<String> {
        let mut r = rng(self.seed, TASK_STREAM);
        let [from, to] = self.degrees;
        (0..self.count)
            .map(|_| format!("angle{:.3}", r.random_range(from..to)))
            .collect()
    }
}

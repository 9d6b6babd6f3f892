//! The pusher: Gymnasium's `pusher_v5.xml` (a 7-joint arm pushing a cylinder to a goal on a table; 11
//! positions and velocities, the last four the object's and the goal's slides), as two plants.
//!
//! - `pusher`: Gymnasium's Pusher-v5 reward on the state reached, `−‖obj − goal‖ − 0.5·‖obj − tip‖ −
//!   0.1·‖ctrl‖²` (`ctrl` = 2a, so 0.4·Σa² on the normalised action).
//! - `sparse-pusher`: the PACOH-RL reference's sparse reach-then-fetch reward
//!   ([`pacoh_core::control::reward::pusher_reward`]).
//! - Both: 150 steps (the reference's), tasks `default` and `random-<seed>` (the reference's physics
//!   randomisation, [`super`]).
//! - Observation (23, Gymnasium's order): `[qpos[0..7], qvel[0..7], tip, object, goal]`, the bodies'
//!   frame positions as MuJoCo last computed them (see [`super`]). State (31): `qpos`, `qvel`, then the
//!   three observed positions. The object's velocity is not observed: the state of an observation puts it
//!   at 0.
//! - Reset (Gymnasium's): `qpos0` with the object's slides at `(U(−0.3, 0), U(−0.2, 0.2))` redrawn until
//!   0.17 m from the goal's (at 0), the arm's velocities `U(−0.005, 0.005)`, the slides' 0.

use std::sync::LazyLock;

use anyhow::{Result, bail};
use pacoh_core::control::reward::Task;
use rand_chacha::ChaCha8Rng;

use super::{MjTask, Sim, leak_names, uniform};
use crate::plant::parse_random;

/// Steps per episode (the PACOH-RL reference's).
pub const MAX_STEPS: usize = 150;
/// The bodies the observation reads, in its order.
pub(crate) const BODIES: [&str; 3] = ["tips_arm", "object", "goal"];
/// The joints, in `qpos` order: the arm's 7, then the object's and the goal's slides.
const JOINTS: [&str; 11] = [
    "shoulder_pan",
    "shoulder_lift",
    "upper_arm_roll",
    "elbow_flex",
    "forearm_roll",
    "wrist_flex",
    "wrist_roll",
    "obj_slidey",
    "obj_slidex",
    "goal_slidey",
    "goal_slidex",
];
/// The arm's joints, in actuator order.
pub(crate) const ACTION_NAMES: &[&str] = JOINTS.split_at(7).0;
/// Closest start of the object to the goal (m).
const MIN_GOAL_DISTANCE: f64 = 0.17;

/// The `x, y, z` names of the observed bodies.
fn body_names() -> Vec<String> {
    BODIES
        .iter()
        .flat_map(|b| ["x", "y", "z"].map(|c| format!("{b}_{c}")))
        .collect()
}

/// `qpos_<joint>` …, `qvel_<joint>` …, the bodies' positions.
pub(crate) fn state_names() -> &'static [&'static str] {
    static N: LazyLock<&'static [&'static str]> = LazyLock::new(|| {
        let mut n: Vec<String> = JOINTS.iter().map(|j| format!("qpos_{j}")).collect();
        n.extend(JOINTS.iter().map(|j| format!("qvel_{j}")));
        n.extend(body_names());
        leak_names(n)
    });
    &N
}

/// The arm's `qpos_<joint>`, its `qvel_<joint>`, the bodies' positions.
pub(crate) fn obs_names() -> &'static [&'static str] {
    static N: LazyLock<&'static [&'static str]> = LazyLock::new(|| {
        let mut n: Vec<String> = JOINTS[..7].iter().map(|j| format!("qpos_{j}")).collect();
        n.extend(JOINTS[..7].iter().map(|j| format!("qvel_{j}")));
        n.extend(body_names());
        leak_names(n)
    });
    &N
}

/// The task named `name` of `pusher` or `sparse-pusher`.
pub(crate) fn parse_task(name: &str, sparse: bool) -> Result<MjTask> {
    let physics = match name {
        "default" => None,
        _ => match parse_random(name) {
            Some(seed) => Some(seed),
            None => bail!("unknown pusher task '{name}' (valid: default, random-<seed>)"),
        },
    };
    Ok(MjTask {
        name: name.to_string(),
        physics,
        reward: Task::pusher(sparse),
    })
}

/// A reset draw (module docs).
pub(crate) fn reset(sim: &Sim, r: &mut ChaCha8Rng) -> (Vec<f64>, Vec<f64>) {
    let mut qpos = sim.qpos0();
    let n = qpos.len();
    let object = loop {
        let c = [uniform(r, -0.3, 0.0), uniform(r, -0.2, 0.2)];
        if c[0].hypot(c[1]) > MIN_GOAL_DISTANCE {
            break c;
        }
    };
    qpos[n - 4..n - 2].copy_from_slice(&object);
    qpos[n - 2..].fill(0.0);
    let mut qvel: Vec<f64> = (0..sim.qvel().len())
        .map(|_| uniform(r, -0.005, 0.005))
        .collect();
    let nv = qvel.len();
    qvel[nv - 4..].fill(0.0);
    (qpos, qvel)
}

/// The mean of the reset distribution: the object at the middle of its (unrejected) box, at rest.
pub(crate) fn reset_mean(sim: &Sim) -> (Vec<f64>, Vec<f64>) {
    let mut qpos = sim.qpos0();
    let n = qpos.len();
    qpos[n - 4..n - 2].copy_from_slice(&[-0.15, 0.0]);
    qpos[n - 2..].fill(0.0);
    (qpos, vec![0.0; sim.qvel().len()])
}

/// The state whose observation is `obs`: the arm's positions and velocities as observed, the object's and
/// the goal's slides from their observed positions (projected on the slide axes from the bodies' rest
/// positions), their velocities 0, and the observed positions.
pub(crate) fn state_from_obs(sim: &Sim, bodies: &[usize], obs: &[f64]) -> Vec<f64> {
    let g = |i: usize| obs.get(i).copied().unwrap_or(0.0);
    let m = sim.model();
    let (nq, nv) = (sim.qpos().len(), sim.qvel().len());
    let mut s = vec![0.0; nq + nv + 9];
    for i in 0..7 {
        s[i] = g(i);
        s[nq + i] = g(7 + i);
    }
    let axes = m.jnt_axis();
    let rest = m.body_pos();
    // Object (obs 17..20, body 1 of BODIES) drives joints 7, 8; goal (obs 20..23, body 2) joints 9, 10.
    for (k, (body, first)) in [(1usize, 7usize), (2, 9)].into_iter().enumerate() {
        let at = 17 + 3 * k;
        let offset: Vec<f64> = (0..3).map(|c| g(at + c) - rest[bodies[body]][c]).collect();
        for j in first..first + 2 {
            s[j] = (0..3).map(|c| offset[c] * axes[j][c]).sum();
        }
    }
    for i in 0..9 {
        s[nq + nv + i] = g(14 + i);
    }
    s
}

//! The MuJoCo plants against the peer: Gymnasium's own HalfCheetah-v5, Pusher-v5 and Ant-v5, stepped by the
//! Python `mujoco` package (the same MuJoCo 3.17.0 library) from our reset state with our controls, 100
//! steps: observations and rewards must agree. Needs `.mujoco/venv` (made by `bash scripts/setup.sh`); where
//! it is missing the test says so and passes, except under CI (`CI` set), where it fails.
#![cfg(feature = "mujoco")]

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Stdio};

use firmware_sim::plant;
use rand::{Rng, SeedableRng};
use serde_json::{Value, json};

/// The peer's Python, or `None` (with a note) where setup has not made it.
fn python() -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.mujoco/venv/bin/python");
    if p.is_file() {
        return Some(p);
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "{} missing under CI: scripts/setup.sh should have made it",
        p.display()
    );
    eprintln!(
        "skipped: {} missing (run `bash scripts/setup.sh`)",
        p.display()
    );
    None
}

/// Steps Gymnasium's `env` from `qpos`, `qvel` with `ctrl`.
fn gymnasium(py: &PathBuf, env: &str, qpos: &[f64], qvel: &[f64], ctrl: &[Vec<f64>]) -> Value {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/gym_peer.py");
    let mut child = Command::new(py)
        .arg(script)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let req = json!({"env": env, "qpos": qpos, "qvel": qvel, "ctrl": ctrl});
    child
        .stdin
        .take()
        .unwrap()
        .write_all(req.to_string().as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "the Gymnasium peer failed for {env}");
    serde_json::from_slice(&out.stdout).unwrap()
}

/// The values of a JSON array of numbers.
fn numbers(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Runs `plant` and Gymnasium's `env` side by side for 100 steps of random actions (MuJoCo's control =
/// `ctrl_scale`·a) and returns, per step, our observation and reward and theirs.
#[allow(clippy::type_complexity)]
fn side_by_side(
    plant: &str,
    env: &str,
    (nq, nv): (usize, usize),
    ctrl_scale: f64,
) -> Option<Vec<(Vec<f64>, f64, Vec<f64>, f64, Value)>> {
    let py = python()?;
    let mut p = plant::by_name(plant, None).unwrap();
    p.reset(5);
    let (qpos, qvel) = (p.state()[..nq].to_vec(), p.state()[nq..nq + nv].to_vec());
    // Arbitrary f64 actions (not only a uniform draw's dyadic grid): MuJoCo's control must be exactly
    // `ctrl_scale·a`, as Gymnasium passes it.
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let actions: Vec<Vec<f64>> = (0..100)
        .map(|k| {
            (0..p.action_dim())
                .map(|i| {
                    let wave = 0.9 * (0.37 * (k * 7 + i) as f64).sin();
                    (wave + r.random_range(-0.1..0.1)).clamp(-1.0, 1.0)
                })
                .collect()
        })
        .collect();
    let ctrl: Vec<Vec<f64>> = actions
        .iter()
        .map(|a| a.iter().map(|v| v * ctrl_scale).collect())
        .collect();
    let peer = gymnasium(&py, env, &qpos, &qvel, &ctrl);
    let mut rows = Vec::new();
    for (t, a) in actions.iter().enumerate() {
        let Some(their_obs) = peer["obs"].get(t) else {
            break;
        };
        let step = p.step(a);
        rows.push((
            p.observe(),
            step.reward,
            numbers(their_obs),
            peer["reward"][t].as_f64().unwrap(),
            peer["info"][t].clone(),
        ));
        if step.done {
            break;
        }
    }
    Some(rows)
}

/// Largest absolute difference of two equally long vectors.
fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn half_cheetah_steps_as_gymnasiums_half_cheetah_v5() {
    let Some(rows) = side_by_side("half-cheetah", "HalfCheetah-v5", (9, 9), 1.0) else {
        return;
    };
    assert_eq!(rows.len(), 100);
    for (t, (ours, reward, theirs, their_reward, info)) in rows.iter().enumerate() {
        // Ours is theirs behind the forward velocity, which is their info's x_velocity.
        assert_eq!(max_diff(&ours[1..], theirs), 0.0, "step {t}");
        assert_eq!(ours[0], info["x_velocity"].as_f64().unwrap(), "step {t}");
        // Our rewards are computed in f32.
        assert!(
            (reward - their_reward).abs() < 1e-5 * (1.0 + their_reward.abs()),
            "step {t}: {reward} vs {their_reward}"
        );
    }
    // The cheetah moved: a comparison of two resting bodies would prove little.
    assert!(rows.iter().map(|r| r.0[0].abs()).fold(0.0, f64::max) > 0.1);
}

#[test]
fn pusher_steps_as_gymnasiums_pusher_v5() {
    let Some(rows) = side_by_side("pusher", "Pusher-v5", (11, 11), 2.0) else {
        return;
    };
    assert_eq!(rows.len(), 100);
    for (t, (ours, reward, theirs, their_reward, _)) in rows.iter().enumerate() {
        assert_eq!(max_diff(ours, theirs), 0.0, "step {t}");
        assert!(
            (reward - their_reward).abs() < 1e-5 * (1.0 + their_reward.abs()),
            "step {t}: {reward} vs {their_reward}"
        );
    }
    let tip_moved = max_diff(&rows[0].0[14..17], &rows[99].0[14..17]);
    assert!(tip_moved > 0.01, "{tip_moved}");
}

#[test]
fn ant_dir_at_angle_zero_steps_as_gymnasiums_ant_v5() {
    let Some(rows) = side_by_side("ant-dir", "Ant-v5", (15, 14), 1.0) else {
        return;
    };
    assert!(rows.len() >= 10, "{}", rows.len());
    for (t, (ours, reward, theirs, their_reward, info)) in rows.iter().enumerate() {
        assert_eq!(max_diff(&ours[2..], theirs), 0.0, "step {t}");
        assert_eq!(ours[0], info["x_velocity"].as_f64().unwrap(), "step {t}");
        assert_eq!(ours[1], info["y_velocity"].as_f64().unwrap(), "step {t}");
        assert!(
            (reward - their_reward).abs() < 1e-5 * (1.0 + their_reward.abs()),
            "step {t}: {reward} vs {their_reward}"
        );
    }
}

"""Steps one of Gymnasium's own MuJoCo environments from a given state with given controls, for the peer test
(tests/mujoco_peer.rs): reads {"env", "qpos", "qvel", "ctrl": [[...], ...]} as JSON on stdin, writes
{"obs": [...], "reward": [...], "info": [{...}]} as JSON on stdout (one entry per step, the state after it)."""
import json
import sys

import gymnasium as gym
import numpy as np

req = json.load(sys.stdin)
env = gym.make(req["env"]).unwrapped
env.reset(seed=0)
env.set_state(np.array(req["qpos"]), np.array(req["qvel"]))
out = {"obs": [], "reward": [], "info": []}
for ctrl in req["ctrl"]:
    obs, reward, terminated, _, info = env.step(np.array(ctrl))
    out["obs"].append(obs.tolist())
    out["reward"].append(float(reward))
    out["info"].append({k: float(v) for k, v in info.items()})
    if terminated:
        break
json.dump(out, sys.stdout)

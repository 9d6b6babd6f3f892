"""Gymnasium's own stepping of its MuJoCo environments, the peer of `cargo bench -p firmware-sim --features mujoco
--bench plants -- plant_steps` (run by scripts/bench-mujoco.sh on the same core): the same deterministic action
pattern, 1000 control steps per repetition, reset (with a fresh seed) when an episode ends or is cut at the
plant's episode length; prints `env,steps_per_second` with the median of the repetitions."""
import sys
import time

import gymnasium as gym
import numpy as np

STEPS = 1000
REPEATS = int(sys.argv[1]) if len(sys.argv) > 1 else 20
# (Gymnasium id, our plant, episode length, control scale).
ENVS = [
    ("HalfCheetah-v5", "half-cheetah", 250, 1.0),
    ("Pusher-v5", "pusher", 150, 2.0),
    ("Ant-v5", "ant-dir", 200, 1.0),
]

for env_id, plant, length, scale in ENVS:
    env = gym.make(env_id).unwrapped
    dim = env.action_space.shape[0]
    k = np.arange(STEPS)[:, None]
    i = np.arange(dim)[None, :]
    actions = scale * np.sin(k * (0.05 + 0.03 * i))
    seed = 0
    env.reset(seed=seed)
    rates = []
    t_in_episode = 0
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        for a in actions:
            _, _, terminated, _, _ = env.step(a)
            t_in_episode += 1
            if terminated or t_in_episode >= length:
                seed += 1
                env.reset(seed=seed)
                t_in_episode = 0
        rates.append(STEPS / (time.perf_counter() - t0))
    print(f"{plant},{env_id},{np.median(rates):.0f}")

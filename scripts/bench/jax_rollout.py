#!/usr/bin/env python3
"""The JAX anchor of `scripts/bench-planning-vs-jax.sh`: the planner's model rollout as a JAX user writes it.

N action sequences rolled out over a horizon H through a P-particle MLP ensemble (6 + 2 inputs, depth x
width ReLU hidden layers, 6 outputs), jit-compiled with `lax.scan`: per step every particle's network on
all N state-action pairs (one batched `einsum` per layer), the particles' mean and std, next state =
state + mean. One model step = one state-action pair through all particles. Prints one line per shape
with min and median milliseconds per rollout over REPS runs after a warm-up (compilation) run.

Usage: python3 jax_rollout.py THREADS [REPS]   (THREADS only labels the line; the caller pins the CPUs)
"""
import sys
import time

import jax
import jax.numpy as jnp

SHAPES = [(2, 32, 100, 16), (2, 32, 32, 10), (2, 64, 500, 30), (2, 64, 100, 15), (4, 200, 500, 30)]
DS, DA, P = 6, 2, 9


def ensemble(key, sizes):
    layers = []
    for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
        key, sub = jax.random.split(key)
        w = jax.random.normal(sub, (P, fan_in, fan_out)) / jnp.sqrt(fan_in)
        layers.append((w, jnp.full((P, 1, fan_out), 0.01)))
    return layers


def run(threads, depth, width, n, h, reps):
    sizes = [DS + DA] + [width] * depth + [DS]
    layers = ensemble(jax.random.PRNGKey(0), sizes)

    def predict(x):  # x: (P, n, DS + DA) -> (P, n, DS)
        for i, (w, b) in enumerate(layers):
            x = jnp.einsum("pni,pio->pno", x, w) + b
            if i + 1 < len(layers):
                x = jax.nn.relu(x)
        return x

    @jax.jit
    def rollout(s0, actions):
        def step(s, a):
            y = predict(jnp.broadcast_to(jnp.concatenate([s, a], -1), (P, n, DS + DA)))
            mu = y.mean(0)
            sd = jnp.sqrt(((y - mu) ** 2).mean(0))
            return s + mu, sd.sum()

        s, sds = jax.lax.scan(step, s0, actions)
        return s, sds.sum()

    s0 = jnp.zeros((n, DS))
    actions = jax.random.uniform(jax.random.PRNGKey(1), (h, n, DA), minval=-1.0, maxval=1.0)
    jax.block_until_ready(rollout(s0, actions))
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(rollout(s0, actions))
        times.append(time.perf_counter() - t0)
    times.sort()
    med = times[len(times) // 2]
    macs = sum(a * b for a, b in zip(sizes[:-1], sizes[1:]))
    print(
        f"jax threads={threads} P={P} {DS}+{DA}->{depth}x{width}->{DS} N={n} H={h}: "
        f"min {times[0] * 1e3:.3f} ms, median {med * 1e3:.3f} ms/rollout, "
        f"{n * h / med:.0f} model steps/s, {2 * macs * P * n * h / med / 1e9:.1f} GFLOP/s",
        flush=True,
    )


if __name__ == "__main__":
    threads = sys.argv[1] if len(sys.argv) > 1 else "?"
    reps = int(sys.argv[2]) if len(sys.argv) > 2 else 5
    print(f"# jax {jax.__version__} on {jax.devices()}", flush=True)
    for shape in SHAPES:
        run(threads, *shape, reps)

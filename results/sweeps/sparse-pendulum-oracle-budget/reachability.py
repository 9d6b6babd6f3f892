"""Can any H-step action sequence from the hanging start earn the sparse pendulum's reward?

An independent NumPy re-derivation (not the product's code) of the sparse pendulum of
`firmware-sim/src/plant/pendulum.rs` and `pacoh_core::control::reward::pendulum_sparse_reward`: Gym's
Pendulum-v1 equations (symplectic Euler, dt 0.05 s, |ω| ≤ 8, torque ±2 N m at full action), the reward
tol(cos θ; [0.95, 1], 0.3)·tol(ω; [−0.5, 0.5], 0.5) + c·(tol(a; ±0.1, 0.1) − 1) with rllib's tolerance
0.1^((d/margin)²): the state in float64 and the reward in float32, like the product, but without the
product's cut-off of the tolerance at 37.9 squared margins (so this reward is never below the product's). For each task, horizon H and action cost c it searches
the H-step objective from θ = π + 0.01, ω = 0 with a large cross-entropy search (3 restarts × 60 iterations
× 3 000 sequences, a tenth of them bang-bang) and prints the best objective found: a lower bound on the
optimum. Far from upright the objective is flat (the reward is below 1e-30 and vanishes in float32), which
would leave the search blind; so the search ranks sequences by the objective plus 0.001 × the highest
cos θ the sequence reaches (it learns to pump energy), while the printed number is the objective alone. If it is 0 at a positive cost, doing nothing (|a| ≤ 0.1, objective exactly 0) is as good as the
search can do, and a receding-horizon planner with that horizon has no reason to move from the start.

The test tasks' parameters are those of `PendulumTask::Random(seed).params()` for the sweep's two test
tasks (printed by a two-line Rust program against `firmware_sim::plant::pendulum`).

Run: .mujoco/venv/bin/python results/sweeps/sparse-pendulum-oracle-budget/reachability.py
(the virtual environment of `bash scripts/setup.sh` has NumPy). About 15 minutes on one core.
"""
import numpy as np

f = np.float32
TASKS = {
    "default": (10.0, 1.0, 1.0),
    "random-1039257302": (14.59618448501336, 0.6610226711945052, 2.785524120986018),
    "random-689873875": (3.4034962235176955, 1.4694238934304233, 2.41541287493187),
}


def tol(x, lo, hi, margin):
    lo, hi, margin = f(lo), f(hi), f(margin)
    d = np.where(x < lo, lo - x, np.where(x > hi, x - hi, f(0)))
    return np.where(d == 0, f(1), f(0.1) ** ((d / margin) ** 2)).astype(f)


def objective(actions, cost, g, m, l):
    """The H-step objective of each sequence, and the highest cos θ it reaches."""
    n, horizon = actions.shape
    theta = np.full(n, np.pi + 0.01)
    omega = np.zeros(n)
    total = np.zeros(n, dtype=f)
    highest = np.full(n, -1.0)
    for t in range(horizon):
        a = np.clip(actions[:, t], -1, 1)
        omega = np.clip(omega + (3 * g / (2 * l) * np.sin(theta) + 3 / (m * l * l) * 2 * a) * 0.05, -8, 8)
        theta = theta + omega * 0.05
        r = tol(np.cos(theta).astype(f), 0.95, 1, 0.3) * tol(omega.astype(f), -0.5, 0.5, 0.5)
        r = r + f(cost) * (tol(a.astype(f), -0.1, 0.1, 0.1) - f(1))
        total = (total + r).astype(f)
        highest = np.maximum(highest, np.cos(theta))
    return total, highest


def best_objective(horizon, cost, params, rng):
    best = -np.inf
    for _ in range(3):
        mean, std = np.zeros(horizon), np.ones(horizon)
        for _ in range(60):
            a = np.clip(mean + std * rng.standard_normal((3000, horizon)), -1, 1)
            a[:300] = np.sign(a[:300])
            r, highest = objective(a, cost, *params)
            elites = a[np.argsort(r + 1e-3 * highest)[-30:]]
            best = max(best, float(r.max()))
            mean = 0.7 * elites.mean(0) + 0.3 * mean
            std = 0.7 * elites.std(0) + 0.3 * std + 1e-3
    return best


def main():
    rng = np.random.default_rng(0)
    print("task,horizon,action_cost,best_objective")
    for name, params in TASKS.items():
        for horizon in (40, 60, 80, 120, 160):
            for cost in (0.0, 0.01, 0.1):
                print(f"{name},{horizon},{cost},{best_objective(horizon, cost, params, rng):.4f}", flush=True)


if __name__ == "__main__":
    main()

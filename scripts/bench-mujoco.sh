#!/usr/bin/env bash
# Steps per second of the MuJoCo plants on one core (criterion, `plant_steps` of firmware-sim's `plants` bench)
# next to Gymnasium's own stepping of the same models (scripts/bench/gym_steps.py), in one run on the same
# core; writes OUT (default results/bench/<date>-mujoco-steps.txt). Needs `bash scripts/setup.sh`.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-results/bench/$(date +%F)-mujoco-steps.txt}
core=${PACOH_BENCH_CORE:-0}
mkdir -p "$(dirname "$out")"
{
  echo "# $(date -u +%FT%TZ) $(uname -m), $(nproc) cores, pinned to core $core; $(rustc --version)"
  echo "# Gymnasium $(.mujoco/venv/bin/python -c 'import gymnasium; print(gymnasium.__version__)'), MuJoCo $(.mujoco/venv/bin/python -c 'import mujoco; print(mujoco.__version__)')"
  echo "## Gymnasium: plant,env,steps_per_second (median of 20 × 1000 steps)"
  taskset -c "$core" .mujoco/venv/bin/python scripts/bench/gym_steps.py 20
  echo "## ours: cargo bench -p firmware-sim --features mujoco --bench plants -- plant_steps"
  taskset -c "$core" cargo bench -q -p firmware-sim --features mujoco --bench plants -- 'plant_steps/(half-cheetah|pusher|sparse-pusher|cheetah-dir|ant-dir)$' 2>&1 \
    | grep -E "^plant_steps|thrpt" || true
  echo "## Gymnasium again (drift check)"
  taskset -c "$core" .mujoco/venv/bin/python scripts/bench/gym_steps.py 20
} | tee "$out"

#!/usr/bin/env bash
# The planner's model rollout against JAX on this machine, alternated (issue "Host planning faster than
# JAX"): N sequences × horizon H through a 9-particle ensemble at five shapes, JAX (jit + lax.scan,
# scripts/bench/jax_rollout.py, in a virtual environment this script creates) and the product
# (`cargo bench -p pacoh-learn --bench rollout`, the planning objective), each pinned to one CPU
# (`taskset -c 0`, one thread) and to two (`taskset -c 0,1`, two threads), ROUNDS times in turn.
#
#   scripts/bench-planning-vs-jax.sh [ROUNDS] [OUT]      # defaults: 5, results/bench/planning-vs-jax-DATE
#
# Writes OUT.txt (every line of every run, with the machine and the commit) and OUT.md (per shape and
# thread count: the fastest and the median model steps per second over the rounds' medians, and ours
# over JAX's best). JAX_VENV names the virtual environment (default target/jax-venv); it needs PyPI once.
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=${1:-5}
out=${2:-results/bench/planning-vs-jax-$(date +%F)}
venv=${JAX_VENV:-target/jax-venv}
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import jax" 2>/dev/null; then
  echo "creating $venv with JAX (from PyPI)" >&2
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet "jax[cpu]==0.10.2"
fi
cargo bench -p pacoh-learn --bench rollout --no-run 2>&1 | tail -1 >&2
bin=$(ls -t target/release/deps/rollout-* | grep -v '\.d$' | head -1)
mkdir -p "$(dirname "$out")"
{
  echo "# $(date -u +%FT%TZ) commit $(git rev-parse --short HEAD)$(git diff --quiet HEAD || echo '+changes')"
  echo "# $(lscpu | sed -n 's/^Model name: *//p'), $(nproc) CPUs"
  RAYON_NUM_THREADS=1 "$bin" 1 | grep '^peak'
  for r in $(seq 1 "$rounds"); do
    for t in 1 2; do
      cpus=0
      [ "$t" = 2 ] && cpus=0,1
      echo "# round $r, $t thread(s), $(date -u +%T)"
      taskset -c "$cpus" "$venv/bin/python" scripts/bench/jax_rollout.py "$t" 5 2>/dev/null | grep '^jax'
      RAYON_NUM_THREADS=$t taskset -c "$cpus" "$bin" 5 P=9 | grep '^ours'
    done
  done
} | tee "$out.txt" >&2
python3 - "$out.txt" > "$out.md" <<'PY'
import re, sys, statistics
rows = {}
for line in open(sys.argv[1]):
    m = re.match(r"(jax|ours) threads=(\d) P=9 (\S+) N=(\d+) H=(\d+): min ([\d.]+) ms, median ([\d.]+) ms", line)
    if not m:
        continue
    who, t, net, n, h, mn, med = m.groups()
    shape = (net.split("->")[1], int(n), int(h))
    steps = int(n) * int(h)
    rows.setdefault(shape, {}).setdefault((who, t), []).append((steps / float(mn) * 1e3, steps / float(med) * 1e3))
def cell(v):
    if not v:
        return "–", 0.0
    best = max(b for b, _ in v)
    med = statistics.median(m for _, m in v)
    return f"{best / 1e3:,.0f} k / {med / 1e3:,.0f} k", med
print("| shape | JAX, 1 thread | JAX, 2 threads | ours, 1 thread | ours, 2 threads | ours / JAX, best medians |")
print("|---|---|---|---|---|---|")
for (net, n, h), d in rows.items():
    cells = [cell(d.get(k, [])) for k in [("jax", "1"), ("jax", "2"), ("ours", "1"), ("ours", "2")]]
    jax = max(cells[0][1], cells[1][1])
    ours = max(cells[2][1], cells[3][1])
    print(f"| {net}, N {n}, H {h} | " + " | ".join(c[0] for c in cells) + f" | {ours / jax:.2f} |")
print()
print("Model steps per second: the fastest rollout of all rounds / the median over the rounds of each run's")
print("median (5 timed rollouts after a warm-up). The ratio divides our best median (1 or 2 threads) by JAX's.")
PY
cat "$out.md"

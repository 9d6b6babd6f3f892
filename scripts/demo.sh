#!/usr/bin/env bash
# The quick start's main job: the closed loop on the simulated RC car at a small scale (meta-train priors on
# logs of 4 random car settings, then plan with iCEM on the posterior of a new setting, re-fitted after every
# episode, against H-UCRL without meta-learning and the oracle); then meta-learn BNN priors with PACOH-NN on
# the sinusoid benchmark, adapt to new tasks from 5 points each and score them against the BNN with a fixed
# prior, export one posterior as a model image; drive the simulated RC car: collect exploration logs on three
# hardware-like settings through the virtual MCU and meta-train on them, then serve a simulated car on a
# socket and flash it, run an episode and pull its log with the host tools; finally run a car model image on
# the real Cortex-M4F firmware under QEMU, which checks its predictions against the host bit for bit.
# The closed loop is `pacoh experiment`'s built-in default (a few minutes on 2 cores); the other steps are
# short runs (a few thousand steps); the full benchmarks are in README.md.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo build --release --quiet -p pacoh-host -p firmware-sim
pacoh=./target/release/pacoh
out=target/demo
rm -rf "$out" # a fresh run every time (pull-logs never overwrites a log)
mkdir -p "$out"

echo "==> the closed loop on the simulated RC car, built-in default (a few minutes): PACOH-RL vs H-UCRL vs the oracle"
# 3 seeds × 2 random test settings × 10 episodes; meta-training on 8 random settings × 4 exploration episodes
$pacoh experiment --out "$out/car-experiment"
echo

echo "==> PACOH-NN on the sinusoid benchmark (short run)"
$pacoh gen-data sinusoid --out "$out/sinusoid" --seed 0
cat > "$out/demo.toml" <<'TOML'
[meta_train]
iterations = 4000
[adapt]
iterations = 2000
TOML
$pacoh meta-train --data "$out/sinusoid" --out "$out/priors.pacoh" --config "$out/demo.toml" --seed 1
for mode in "--priors $out/priors.pacoh" "--no-meta"; do
  # shellcheck disable=SC2086
  $pacoh meta-eval $mode --context "$out/sinusoid/meta_test_context.csv" \
    --query "$out/sinusoid/meta_test_query.csv" --max-tasks 20 --config "$out/demo.toml" --seed 1
done
$pacoh adapt --priors "$out/priors.pacoh" --data "$out/sinusoid/meta_test_context.csv" --task 0 \
  --out "$out/posterior.pacoh" --config "$out/demo.toml"
$pacoh eval --model "$out/posterior.pacoh" --data "$out/sinusoid/meta_test_query.csv" --task 0
$pacoh build-image --model "$out/posterior.pacoh" --out "$out/sinusoid.img"
echo

echo "==> the simulated RC car: exploration logs from three settings, PACOH-NN priors on them"
fsim=./target/release/firmware-sim
$fsim collect --plant car --setting grippy-grippy-0g-slow,slick-grippy-200g-fast,grippy-slick-400g-slow \
  --episodes 3 --seed 1 --out "$out/car-logs"
$pacoh meta-train --data "$out/car-logs" --out "$out/car-priors.pacoh" --config configs/car.toml \
  --iterations 500 --seed 1
echo

echo "==> SAC on the car's model: a posterior on a new setting, a policy trained on it, the actor in the image"
$fsim collect --plant car --setting slick-slick-200g-fast --episodes 3 --seed 2 --out "$out/target-logs"
$pacoh adapt --priors "$out/car-priors.pacoh" --data "$out/target-logs" --out "$out/car-posterior.pacoh" \
  --config configs/car.toml --iterations 300
$pacoh train-policy --model "$out/car-posterior.pacoh" --data "$out/target-logs" --out "$out/car-policy.pacoh" \
  --config configs/car.toml --steps 2000 --eval-task slick-slick-200g-fast
$pacoh build-image --model "$out/car-posterior.pacoh" --policy "$out/car-policy.pacoh" --out "$out/car-sac.img"
echo

echo "==> a simulated car on a socket: status, flash, one episode, pull its log"
$pacoh build-image --random --seed 1 --arch car-2x32 --out "$out/car.img"
sock="$out/car.sock"
$fsim serve --plant car --setting slick-slick-200g-fast --port "$sock" &
server=$!
trap 'kill $server 2>/dev/null || true' EXIT
for _ in $(seq 100); do [ -S "$sock" ] && break; sleep 0.05; done
$pacoh flash --port "$sock" "$out/car.img"
$pacoh episode --port "$sock" --seed 3
$pacoh pull-logs --port "$sock" --out "$out/slick-slick-200g-fast.pcohlog"
$pacoh status --port "$sock"
kill $server; wait $server 2>/dev/null || true
echo

echo "==> a car model image on the Cortex-M4F firmware under QEMU"
$pacoh inspect "$out/car.img"
echo
$pacoh predict "$out/car.img" --input -1.04,-1.42,1.5708,0,0,0,0.2,-0.5
echo
./target/release/firmware-sim qemu "$out/car.img"
echo
echo "==> the SAC actor on the Cortex-M4F firmware under QEMU (it runs the actor instead of planning)"
./target/release/firmware-sim qemu "$out/car-sac.img"

#!/usr/bin/env bash
# The quick start's main job (until the car simulator lands): meta-learn BNN priors with PACOH-NN on the
# sinusoid benchmark, adapt to new tasks from 5 points each and score them against the BNN with a fixed
# prior, export one posterior as a model image; then build a car model image, inspect it, and run it on the
# real Cortex-M4F firmware under QEMU, which checks its predictions against the host bit for bit.
# Short runs (a few thousand steps) so that it takes a minute; the full benchmark is in README.md.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo build --release --quiet -p pacoh-host -p firmware-sim
pacoh=./target/release/pacoh
out=target/demo
mkdir -p "$out"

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

echo "==> a car model image on the Cortex-M4F firmware under QEMU"
$pacoh build-image --random --seed 1 --arch car-2x32 --out "$out/car.img"
$pacoh inspect "$out/car.img"
echo
$pacoh predict "$out/car.img" --input -1.04,-1.42,1.5708,0,0,0,0.2,-0.5
echo
./target/release/firmware-sim qemu "$out/car.img"

#!/usr/bin/env bash
# Does the meta-learned prior help the dynamics model of a new pendulum? Meta-trains on 10 random pendulums
# (5 colored-noise episodes each), adapts to 2 episodes of a test pendulum with and without the priors, and
# scores both posteriors on 4 further episodes (and on 4 livelier ones). Prints one `pacoh eval` line per case.
# Usage: bash scripts/pendulum-prior-diagnosis.sh OUT [SAMPLES_PER_PRIOR] [relu|tanh]   (about a minute on 2 cores)
set -euo pipefail
out=${1:?usage: pendulum-prior-diagnosis.sh OUT [SAMPLES_PER_PRIOR] [relu|tanh]}
samples=${2:-3}
activation=${3:-relu}
root=$(cd "$(dirname "$0")/.." && pwd)
cargo build --release --quiet -p pacoh-host -p firmware-sim --manifest-path "$root/Cargo.toml"
bin=$root/target/release
mkdir -p "$out"
cd "$out"
task=random-689873875
"$bin/firmware-sim" collect --plant pendulum --random-tasks 10 --episodes 5 --seed 1000 --out meta >/dev/null
"$bin/firmware-sim" collect --plant pendulum --setting $task --episodes 2 --seed 7 --out context >/dev/null
"$bin/firmware-sim" collect --plant pendulum --setting $task --episodes 4 --seed 8 --out query >/dev/null
"$bin/firmware-sim" collect --plant pendulum --setting $task --episodes 4 --seed 8 --noise-scale 1.0 \
  --out query-lively >/dev/null
sed -e "s/^samples_per_prior = 3/samples_per_prior = $samples/" -e "s/^activation = \"relu\"/activation = \"$activation\"/" \
  "$root/configs/car.toml" > config.toml
"$bin/pacoh" meta-train --data meta --out priors.pacoh --config config.toml --seed 1 | tail -n 1
"$bin/pacoh" adapt --priors priors.pacoh --data context --out meta-posterior.pacoh --config config.toml \
  --seed 1 | tail -n 1
"$bin/pacoh" adapt --data context --out fixed-posterior.pacoh --config config.toml --seed 1 | tail -n 1
for model in meta-posterior fixed-posterior; do
  for q in query query-lively; do
    echo "$model on $q: $("$bin/pacoh" eval --model $model.pacoh --data $q | tail -n 1)"
  done
done

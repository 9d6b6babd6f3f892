#!/usr/bin/env bash
# The sinusoid validation of issue 3 on the committed data (results/sinusoid/data) (20 meta-training tasks × 5 points; 100 meta-test
# tasks with 5 context and 100 query points each): PACOH-NN for several meta-training seeds, and the BNN with
# a fixed prior on the same context points. Resumable: a step whose output exists is skipped. About 2 to 3
# minutes per seed on 2 cores.
#
#   bash scripts/sinusoid-benchmark.sh OUT_DIR [CONFIG.toml|-] [SEEDS...]
#
# e.g. `bash scripts/sinusoid-benchmark.sh results/sinusoid/defaults - 1 2 3 4` (the reference's defaults)
# and `bash scripts/sinusoid-benchmark.sh results/sinusoid/17.5k configs/sinusoid.toml 1 2 3 4`.
# DATA (default results/sinusoid/data, the committed benchmark data) selects the data directory.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:?usage: sinusoid-benchmark.sh OUT_DIR [CONFIG|-] [SEEDS...]}
config=${2:--}
shift $(( $# >= 2 ? 2 : 1 ))
seeds=${*:-1 2 3 4}
data=${DATA:-results/sinusoid/data}
cargo build --release --quiet -p pacoh-host
pacoh=./target/release/pacoh
cfg=()
[ "$config" = "-" ] || cfg=(--config "$config")
mkdir -p "$out"
row() { # method seed json [meta-train log]
  local mt=""
  [ -n "${4:-}" ] && mt=$(grep -o 'steps in [0-9.]* s' "$4" | grep -o '[0-9.]*' | head -1)
  local j; j=$(tr -d ' \n' < "$3")
  local get; get() { echo "$j" | grep -o "\"$1\":[-0-9.e]*" | head -1 | cut -d: -f2; }
  # the summary's first "mean" block holds rmse, nll, calibration_error in that order of appearance
  local mean; mean=$(echo "$j" | grep -o '"mean":{[^}]*}' | head -1)
  local r n c
  r=$(echo "$mean" | grep -o '"rmse":[-0-9.e]*' | cut -d: -f2)
  n=$(echo "$mean" | grep -o '"nll":[-0-9.e]*' | cut -d: -f2)
  c=$(echo "$mean" | grep -o '"calibration_error":[-0-9.e]*' | cut -d: -f2)
  echo "$1,$2,$r,$n,$c,$mt,$(get adaptation_seconds_per_task),$(get wall_seconds)"
}
for s in $seeds; do
  [ -f "$out/priors-seed$s.pacoh" ] || $pacoh meta-train --data "$data/meta_train.csv" --out "$out/priors-seed$s.pacoh" \
      --seed "$s" "${cfg[@]}" | tee "$out/meta-train-seed$s.log"
  [ -f "$out/pacoh-seed$s.json" ] || $pacoh meta-eval --priors "$out/priors-seed$s.pacoh" \
      --context "$data/meta_test_context.csv" --query "$data/meta_test_query.csv" --seed "$s" "${cfg[@]}" \
      --out "$out/pacoh-seed$s.json" | tee "$out/meta-eval-seed$s.log"
done
[ -f "$out/no-meta.json" ] || $pacoh meta-eval --no-meta --context "$data/meta_test_context.csv" \
    --query "$data/meta_test_query.csv" --seed 0 "${cfg[@]}" --out "$out/no-meta.json" | tee "$out/no-meta.log"
{
  echo "method,seed,rmse,nll,calibration_error,meta_train_seconds,adaptation_seconds_per_task,meta_test_wall_seconds"
  for s in $seeds; do row pacoh-nn "$s" "$out/pacoh-seed$s.json" "$out/meta-train-seed$s.log"; done
  row bnn-svgd-fixed-prior 0 "$out/no-meta.json"
} > "$out/summary.csv"
cat "$out/summary.csv"

#!/usr/bin/env bash
# Chooses the number of PACOH-NN meta-training steps on the sinusoid benchmark on *validation* tasks (40 tasks
# of the same distribution, `pacoh gen-data sinusoid --seed 77`), never on the meta-test tasks: for each seed,
# one 30 000-step run saving the priors every 2 500 steps, each saved prior evaluated on the validation tasks.
# Writes OUT/validation-steps.csv (seed, steps, RMSE, NLL, calibration). Resumable; ~4 minutes per seed on 2 cores.
#
#   bash scripts/sinusoid-validation.sh OUT_DIR [SEEDS...]      (default seeds 1 2)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:?usage: sinusoid-validation.sh OUT_DIR [SEEDS...]}
shift
seeds=${*:-1 2}
data=${DATA:-results/sinusoid/data}
cargo build --release --quiet -p pacoh-host
pacoh=./target/release/pacoh
mkdir -p "$out"
[ -f "$out/validation/meta_test_query.csv" ] || $pacoh gen-data sinusoid --out "$out/validation" --seed 77 \
    --test-tasks 40 >/dev/null
echo "seed,meta_train_steps,rmse,nll,calibration_error" > "$out/validation-steps.csv.tmp"
for s in $seeds; do
  [ -f "$out/priors-seed$s.pacoh" ] || $pacoh meta-train --data "$data/meta_train.csv" \
      --out "$out/priors-seed$s.pacoh" --seed "$s" --save-every 2500 | tail -n 1
  for steps in $(seq 2500 2500 30000); do
    p="$out/priors-seed$s.pacoh.step$steps"
    [ "$steps" = 30000 ] && p="$out/priors-seed$s.pacoh"
    j="$out/val-seed$s-step$steps.json"
    [ -f "$j" ] || $pacoh meta-eval --priors "$p" --context "$out/validation/meta_test_context.csv" \
        --query "$out/validation/meta_test_query.csv" --seed "$s" --out "$j" >/dev/null
    mean=$(tr -d ' \n' < "$j" | grep -o '"mean":{[^}]*}' | head -1)
    get() { echo "$mean" | grep -o "\"$1\":[-0-9.e]*" | cut -d: -f2; }
    printf '%s,%s,%.4f,%.4f,%.4f\n' "$s" "$steps" "$(get rmse)" "$(get nll)" "$(get calibration_error)" \
        >> "$out/validation-steps.csv.tmp"
  done
done
mv "$out/validation-steps.csv.tmp" "$out/validation-steps.csv"
cat "$out/validation-steps.csv"

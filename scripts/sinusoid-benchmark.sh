#!/usr/bin/env bash
# The sinusoid validation of issue 3: PACOH-NN with the reference's regression defaults on the shared data
# (20 meta-training tasks × 5 points; 100 meta-test tasks, 5 context + 100 query points each), for several
# meta-training seeds, and the BNN with a fixed prior on the same context points. Resumable: a step whose
# output exists is skipped. About 2.5 minutes per seed on 2 cores. Usage:
#   bash scripts/sinusoid-benchmark.sh [DATA_DIR] [OUT_DIR] [SEEDS...]
set -euo pipefail
cd "$(dirname "$0")/.."
data=${1:-../shared/data/sinusoid}
out=${2:-results/sinusoid}
shift $(( $# > 2 ? 2 : $# )) || true
seeds=${*:-1 2 3 4}
cargo build --release --quiet -p pacoh-host
pacoh=./target/release/pacoh
mkdir -p "$out"
for s in $seeds; do
  [ -f "$out/priors-seed$s.pacoh" ] || $pacoh meta-train --data "$data/meta_train.csv" --out "$out/priors-seed$s.pacoh" --seed "$s" | tee "$out/meta-train-seed$s.log"
  [ -f "$out/pacoh-seed$s.json" ] || $pacoh meta-eval --priors "$out/priors-seed$s.pacoh" --context "$data/meta_test_context.csv" \
      --query "$data/meta_test_query.csv" --seed "$s" --out "$out/pacoh-seed$s.json" | tee "$out/meta-eval-seed$s.log"
done
[ -f "$out/no-meta.json" ] || $pacoh meta-eval --no-meta --context "$data/meta_test_context.csv" \
    --query "$data/meta_test_query.csv" --seed 0 --out "$out/no-meta.json" | tee "$out/no-meta.log"
# one table: method, seed, RMSE, NLL, calibration error (means over tasks), seconds
{
  echo "method,seed,rmse,nll,calibration_error,meta_train_seconds,adaptation_seconds_per_task,meta_test_wall_seconds"
  for s in $seeds; do
    mt=$(grep -o 'steps in [0-9.]* s' "$out/meta-train-seed$s.log" | grep -o '[0-9.]*' || echo "")
    python3 - "$out/pacoh-seed$s.json" "$s" "$mt" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))["summary"]; m = d["mean"]
print(f"pacoh-nn,{sys.argv[2]},{m['rmse']:.4f},{m['nll']:.4f},{m['calibration_error']:.4f},{sys.argv[3]},{d['adaptation_seconds_per_task']:.3f},{d['wall_seconds']:.1f}")
PY
  done
  python3 - "$out/no-meta.json" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))["summary"]; m = d["mean"]
print(f"bnn-svgd-fixed-prior,0,{m['rmse']:.4f},{m['nll']:.4f},{m['calibration_error']:.4f},,{d['adaptation_seconds_per_task']:.3f},{d['wall_seconds']:.1f}")
PY
} > "$out/summary.csv"
cat "$out/summary.csv"

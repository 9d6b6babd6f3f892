#!/usr/bin/env bash
# Alternates the training and planning benchmarks of two builds, so that both see the same machine:
#   scripts/bench-ab.sh OLD_TARGET_DIR NEW_TARGET_DIR ROUNDS > out.txt
# Each *_TARGET_DIR holds release/deps/{training,planning}-* from `cargo bench -p pacoh-learn --no-run`
# (build the old commit in a worktree with CARGO_TARGET_DIR=...). Every round runs both binaries' benches
# with rayon's default threads, then the learners' steps on one thread (RAYON_NUM_THREADS=1).
set -euo pipefail
old=$1 new=$2 rounds=${3:-3}
bin() { ls -t "$1"/release/deps/"$2"-* | grep -v '\.d$' | head -1; }
for r in $(seq 1 "$rounds"); do
  for v in old new; do
    dir=$old; [ "$v" = new ] && dir=$new
    echo "== round $r $v $(date +%T)"
    "$(bin "$dir" training)" --bench --noplot --output-format bencher 2>&1 | awk '/bench:/ {print $2, $5}'
    RAYON_NUM_THREADS=1 "$(bin "$dir" training)" --bench 'step' --noplot --output-format bencher 2>&1 |
      awk '/bench:/ {print "1-thread:" $2, $5}'
    "$(bin "$dir" planning)" --bench --noplot --output-format bencher 2>&1 | awk '/bench:/ {print $2, $5}'
  done
done

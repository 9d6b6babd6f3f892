#!/usr/bin/env bash
# Wall time of PACOH-RL episodes on the car, the pendulum and the cart-pole at the reference planner
# sizes, for two `pacoh` binaries alternated on one thread (RAYON_NUM_THREADS=1, as `pacoh sweep local`
# runs its jobs): one seed, one test task, EPISODES episodes (each refits the posterior and plans every
# control step; the meta-training is cut to 1 000 steps, which changes what is planned, not how long a
# plan takes).
#
#   scripts/bench-episodes.sh OLD_PACOH NEW_PACOH [ROUNDS] [EPISODES] > out.txt
#
# Prints one line per run: binary, environment, round, then every episode's `seconds` from the run's
# episodes.csv, and at the end the mean seconds per episode of each binary and environment.
set -euo pipefail
old=$1 new=$2 rounds=${3:-2} episodes=${4:-2}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
planner() {
  case $1 in
    car) echo "horizon = 16
population = 100
iterations = 3" ;;
    pendulum) echo "horizon = 40
population = 500
iterations = 5" ;;
    cartpole) echo "horizon = 40
population = 500
iterations = 5" ;;
  esac
}
for env in car pendulum cartpole; do
  cat > "$work/$env.toml" <<TOML
[experiment]
env = "$env"
agents = ["pacoh-rl"]
seeds = 1
train_tasks = 10
meta_episodes = 5
test_tasks = 1
episodes = $episodes

[planner]
$(planner "$env")

[meta_train]
iterations = 1000
TOML
done
for r in $(seq 1 "$rounds"); do
  for env in car pendulum cartpole; do
    for v in old new; do
      bin=$old
      [ "$v" = new ] && bin=$new
      rm -rf "$work/out"
      RAYON_NUM_THREADS=1 "$bin" experiment --config "$work/$env.toml" --out "$work/out" >/dev/null 2>&1
      secs=$(awk -F, 'NR == 1 {for (i = 1; i <= NF; i++) if ($i == "seconds") c = i; next} {printf "%s ", $c}' "$work/out/episodes.csv")
      echo "$v $env round $r: $secs"
    done
  done
done | tee "$work/lines"
awk '{for (i = 5; i <= NF; i++) {s[$1 " " $2] += $i; n[$1 " " $2]++}}
     END {for (k in s) printf "mean %s: %.2f s per episode\n", k, s[k] / n[k]}' "$work/lines" | sort

#!/usr/bin/env bash
# The integer copy's accuracy against the f32 ensemble, from the log of a `pacoh experiment --integer` run:
# one "integer model on the episode's N transitions" line per episode (every agent but the oracle; the
# transitions of the episode, which the image it ran had not been fitted or calibrated on), in units of the
# image's output standard deviations. Prints, over the episodes: the mean RMSE of both ensembles against the
# observed next states, and the median, 90th percentile and largest RMS gap of their means and of their
# epistemic stds (with the mean epistemic std of the f32 ensemble for scale).
#   bash accuracy.sh RUN.log
set -euo pipefail
rows=$(grep "integer model on the episode" "$1" \
  | sed -E 's/.*RMSE f32 ([0-9.]+) int ([0-9.]+); mean gap ([0-9.]+); epistemic std f32 ([0-9.]+), gap ([0-9.]+).*/\1 \2 \3 \4 \5/')
[ -n "$rows" ] || { echo "no integer lines in $1"; exit 1; }
quantiles() { # column, name
  sort -g -k"$1" <<<"$rows" | awk -v c="$1" -v name="$2" '{ v[NR] = $c } END {
    printf "%s gap: median %.5f, 90th percentile %.5f, largest %.5f\n", name, v[int((NR + 1) / 2)], v[int(0.9 * NR + 0.5)], v[NR] }'
}
awk '{ n++; rf += $1; ri += $2; sf += $4 } END {
  printf "episodes %d; RMSE f32 %.4f, int %.4f; epistemic std f32 (mean) %.4f\n", n, rf / n, ri / n, sf / n }' <<<"$rows"
quantiles 3 "mean"
quantiles 5 "std "

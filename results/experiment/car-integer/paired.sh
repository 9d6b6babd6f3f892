#!/usr/bin/env bash
# Paired comparison of two experiment folders run on the same seeds (episodes.csv of each): per agent, the
# mean return over episodes 1-5 and at episode 10 of every (seed, task) pair, the mean of B - A over the
# pairs and its standard error.
#   bash paired.sh A/episodes.csv B/episodes.csv
set -euo pipefail
awk -F, '
FNR == 1 { file++; next }
{
  key = $1 SUBSEP $3 SUBSEP $4
  if ($5 <= 5) early[file, key] += $6 / 5
  if ($5 == 10) last[file, key] = $6
  agents[$1] = 1; keys[key] = 1
}
END {
  printf "%-10s %5s %12s %12s %20s %12s %12s %20s\n", "agent", "pairs", "A eps 1-5", "B eps 1-5", "B-A (s.e.)", "A ep 10", "B ep 10", "B-A (s.e.)"
  for (a in agents) {
    n = 0; s1 = 0; q1 = 0; s2 = 0; q2 = 0; ea = 0; eb = 0; la = 0; lb = 0
    for (k in keys) {
      split(k, p, SUBSEP); if (p[1] != a) continue
      if (!((1, k) in early) || !((2, k) in early)) continue
      n++
      d1 = early[2, k] - early[1, k]; s1 += d1; q1 += d1 * d1
      d2 = last[2, k] - last[1, k]; s2 += d2; q2 += d2 * d2
      ea += early[1, k]; eb += early[2, k]; la += last[1, k]; lb += last[2, k]
    }
    m1 = s1 / n; m2 = s2 / n
    se1 = sqrt((q1 / n - m1 * m1) * n / (n - 1) / n); se2 = sqrt((q2 / n - m2 * m2) * n / (n - 1) / n)
    printf "%-10s %5d %12.2f %12.2f %11.2f (%5.2f) %12.2f %12.2f %11.2f (%5.2f)\n", a, n, ea / n, eb / n, m1, se1, la / n, lb / n, m2, se2
  }
}' "$1" "$2"

#!/usr/bin/env python3
"""The table of results/sweeps/sparse-pendulum-optimism/README.md from the sweep's merged episodes.csv.

One row per (action cost, horizon, agent), PACOH-RL named by its beta: the mean return over the 10 episodes /
over episodes 6-10 (the lowest to the highest episode), on the first and on the second seed's test task; a
cell not yet run shows a dash.

Usage: python3 scripts/optimism-table.py results/sweeps/sparse-pendulum-optimism/episodes.csv
"""
import csv, sys, statistics
rows = list(csv.DictReader(open(sys.argv[1])))
cells = {}
for r in rows:
    agent = r['agent']
    if agent == 'pacoh-rl':
        agent = f"PACOH-RL β {float(r['experiment.beta']):g}"
    elif agent == 'pacoh-rl-greedy':
        agent = 'greedy twin'
    key = (float(r['experiment.action_cost']), int(r['planner.horizon']), agent)
    cells.setdefault(key, {}).setdefault(int(r['seed']), []).append((int(r['episode']), float(r['return'])))
order = {'oracle': 0, 'greedy twin': 1}
def fmt(eps):
    eps.sort()
    rs = [v for _, v in eps]
    late = [v for e, v in eps if e >= 6]
    return f"{statistics.mean(rs):.1f} / {statistics.mean(late):.1f} ({min(rs):.1f} to {max(rs):.1f})"
print("| action cost | horizon | agent | first seed's task | second seed's task |")
print("|---|---|---|---|---|")
for key in sorted(cells, key=lambda k: (k[0], k[1], order.get(k[2], 2), k[2])):
    d = cells[key]
    c = [fmt(d[s]) if s in d else "–" for s in (0, 1)]
    print(f"| {key[0]:g} | {key[1]} | {key[2]} | {c[0]} | {c[1]} |")

#!/usr/bin/env python3
"""Trials until solved, per task, of ML-GP benchmark jobs ("Meta Reinforcement Learning with Latent
Variable Gaussian Processes", Sæmundsson, Hofmann, Deisenroth, UAI 2018; `pacoh gp-benchmark`).

Usage: python3 scripts/mlgp-trials.py OUT/jobs/ml-gp-init01.csv [more job CSVs ...]

Prints one Markdown table row per job: model, initialisation, the trial at which each training and each
test task was first solved (– when never, in the order the job ran them; SGP-I's extra single-shot
attempts are not trials of the task and are left out), and the task names as a header. The table's
interaction times are `pacoh gp-benchmark --report`'s (OUT/table.md), not this script's.
"""
import csv
import sys


def job(path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    if not rows:
        sys.exit(f"{path}: no trials")
    order, split, first = [], {}, {}
    for r in rows:
        task = r["task"]
        if task not in split:
            order.append(task)
            split[task] = r["split"]
        if r["kind"] == "attempt":
            continue
        if r["success"] == "1" and task not in first:
            first[task] = int(r["trial"])
    cells = {}
    for sp in ("train", "test"):
        tasks = [t for t in order if split[t] == sp]
        cells[sp] = (tasks, ", ".join(str(first.get(t, "–")) for t in tasks))
    return rows[0]["model"], rows[0]["init"], cells


def main(paths):
    if not paths:
        sys.exit(__doc__)
    header = None
    for p in paths:
        model, init, cells = job(p)
        names = (", ".join(cells["train"][0]), ", ".join(cells["test"][0]))
        if header != names:
            header = names
            print(f"| model | init | training tasks ({names[0]}) | test tasks ({names[1]}) |")
            print("|---|---|---|---|")
        print(f"| {model} | {init} | {cells['train'][1]} | {cells['test'][1]} |")


if __name__ == "__main__":
    main(sys.argv[1:])

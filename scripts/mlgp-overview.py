#!/usr/bin/env python3
"""Every ML-GP benchmark folder's table in one Markdown table ("Meta Reinforcement Learning with Latent
Variable Gaussian Processes", Sæmundsson, Hofmann, Deisenroth, UAI 2018; `pacoh gp-benchmark`).

Usage: python3 scripts/mlgp-overview.py results/mlgp [FOLDER ...]

Reads each benchmark folder's `table.csv` and `curve.csv` (as `pacoh gp-benchmark --report` writes them;
a folder given directly, or every subfolder of a parent that has a `table.csv`) and prints one row per
folder and model: the folder, the model, the initialisations done, train and test interaction time and
the single-shot rate (mean ± standard error, with table.csv's digits), the first trials at which the mean share
of test tasks solved reaches 80 % and 90 % (– when it never does), and the tasks solved. A folder run on a
subset of the grids (`train_tasks` or `test_tasks` in its `config.toml`) names its tasks beside its name.
The figures are those files' own; nothing is recomputed from the jobs.
"""
import csv
import os
import sys
import tomllib

MODELS = {"ml-gp": "ML-GP", "sgp-ml": "SGP-ML", "sgp-i": "SGP-I"}


def pm(mean, se):
    """`mean ± se` as table.csv writes them (no second rounding), or `mean` alone for one value."""
    return mean if se == "NaN" else f"{mean} ± {se}"


def first_reaching(shares, level):
    for k, s in enumerate(shares, start=1):
        if s >= level - 1e-9:
            return str(k)
    return "–"


def folder_rows(path):
    with open(os.path.join(path, "table.csv"), newline="") as f:
        table = list(csv.DictReader(f))
    shares = {}
    with open(os.path.join(path, "curve.csv"), newline="") as f:
        for r in csv.DictReader(f):
            if r["split"] == "test":
                shares.setdefault(r["model"], []).append(float(r["solved_share"]))
    name = f"`{os.path.basename(os.path.normpath(path))}`"
    config = os.path.join(path, "config.toml")
    if os.path.exists(config):
        with open(config, "rb") as f:
            b = tomllib.load(f).get("benchmark", {})
        subset = [
            f"{label} {', '.join(b[key])}"
            for key, label in (("train_tasks", "training"), ("test_tasks", "test"))
            if key in b
        ]
        if subset:
            name += f" (only {'; '.join(subset)})"
    for r in table:
        model = r["model"]
        if model not in shares:
            sys.exit(f"{path}: curve.csv has no test rows of {model}")
        by = f"{first_reaching(shares[model], 0.8)} / {first_reaching(shares[model], 0.9)}"
        yield (
            name,
            MODELS.get(model, model),
            r["inits"],
            pm(r["train_s"], r["train_s_se"]),
            pm(r["test_s"], r["test_s_se"]),
            pm(r["single_shot"], r["single_shot_se"]),
            by,
            r["train_solved"],
            r["test_solved"],
        )


def folders(args):
    for a in args:
        if os.path.exists(os.path.join(a, "table.csv")):
            yield a
            continue
        if not os.path.isdir(a):
            sys.exit(f"{a}: not a folder")
        subs = sorted(
            os.path.join(a, d)
            for d in os.listdir(a)
            if os.path.exists(os.path.join(a, d, "table.csv"))
        )
        if not subs:
            sys.exit(f"{a}: neither a benchmark folder nor a parent of one")
        yield from subs


def main():
    if len(sys.argv) >= 2 and sys.argv[1] in ("-h", "--help"):
        print(__doc__)
        return
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    paths = list(folders(sys.argv[1:]))
    print(
        "| folder | model | inits | train (s) | test (s) | single shot "
        "| test 80 % / 90 % by trial | train solved | test solved |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for path in paths:
        for row in folder_rows(path):
            print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()

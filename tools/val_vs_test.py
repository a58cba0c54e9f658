#!/usr/bin/env python
"""Does validation rank runs the way the test does? Over the finished runs of experiment
folders (``ROW/seedK/`` with ``metrics.jsonl`` and ``eval-test.json``), per row: the best
validation R@1 (the epoch early stopping keeps) and the test R@1 of all queries, mean +- std
over seeds, their correlation across the seeds, and the test R@1 spread of each query group;
then the correlation of validation with test pooled over every row's seed-to-seed deviations
(does a seed that validates better also test better?).

Example::

    python tools/val_vs_test.py docs/results/issue29/*
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def row_runs(row: Path) -> list[dict]:
    out = []
    for run in sorted(row.glob("seed*")):
        test, metrics = run / "eval-test.json", run / "metrics.jsonl"
        if not (test.is_file() and metrics.is_file()):
            continue
        val = [json.loads(line).get("val_recall@1") for line in metrics.read_text().splitlines()]
        val = [v for v in val if v is not None]
        groups = json.loads(test.read_text())["groups"]
        out.append({"val": max(val), "test": groups["all"]["recall"]["1"],
                    "groups": {g: v["recall"]["1"] for g, v in groups.items()}})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("experiments", nargs="+", type=Path, help="experiment folders")
    ap.add_argument("--min-seeds", type=int, default=3, help="rows with fewer are skipped")
    args = ap.parse_args()
    dev_val, dev_test = [], []
    print("| row | seeds | best val R@1 | test R@1 | corr(val, test) | test R@1 std per group |")
    print("|---|---|---|---|---|---|")
    for exp in args.experiments:
        for row in sorted(p for p in exp.iterdir() if p.is_dir()):
            runs = row_runs(row)
            if len(runs) < args.min_seeds:
                continue
            val = np.array([r["val"] for r in runs])
            test = np.array([r["test"] for r in runs])
            corr = np.corrcoef(val, test)[0, 1] if np.ptp(val) and np.ptp(test) else float("nan")
            spread = ", ".join(f"{g} {np.std([r['groups'][g] for r in runs], ddof=1):.1f}"
                               for g in runs[0]["groups"])
            print(f"| {exp.name}/{row.name} | {len(runs)} | {val.mean():.1f} ± {val.std(ddof=1):.1f} "
                  f"| {test.mean():.1f} ± {test.std(ddof=1):.1f} | {corr:+.2f} | {spread} |")
            dev_val += list(val - val.mean())
            dev_test += list(test - test.mean())
    if len(dev_val) > 2:
        print(f"\npooled over rows: corr(val deviation, test deviation) = "
              f"{np.corrcoef(dev_val, dev_test)[0, 1]:+.2f} over {len(dev_val)} runs")


if __name__ == "__main__":
    main()

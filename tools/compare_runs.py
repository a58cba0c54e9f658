"""Test Recall@1 of two sets of `ugna train` runs (the same data, several seeds each), with
intervals that resample seeds and test queries (`ugna.run.experiment.hierarchical_interval`).

    python tools/compare_runs.py --a runs/gs-seed0 runs/gs-seed1 runs/gs-seed2 \\
        --b runs/reg-seed0 runs/reg-seed1 runs/reg-seed2 [--label-a gaussians --label-b regular]

Prints, per set, each run's test R@1 (all queries), the mean and sample std over seeds and
the 95 % hierarchical interval of the mean; then the difference a - b with its interval
(seeds drawn independently per set, queries paired) and in how many (a, b) seed pairs a wins;
and, per run, its epochs' time and what its training saw (triplets and
failing queries per epoch, from metrics.jsonl), so that a run that never trained shows.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ugna.errors import UgnaError
from ugna.run.experiment import hierarchical_interval, query_hits


def test_hits(run: Path) -> dict[str, bool]:
    """Per test query name: whether its first positive is at rank 1 (eval-test.json)."""
    path = run / "eval-test.json"
    if not path.is_file():
        raise UgnaError(f"{run}: no eval-test.json (the run did not finish)")
    hits = query_hits(json.loads(path.read_text()))
    if hits is None:
        raise UgnaError(f"{path}: no per_query results (written by an older ugna)")
    return hits


def training_signal(run: Path) -> str:
    """What the run trained on, from metrics.jsonl: epochs, best validation R@1, and per
    epoch the triplets, the failing training queries and the views added."""
    path = run / "metrics.jsonl"
    if not path.is_file():
        return "no metrics.jsonl"
    recs = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
    ep = [r for r in recs if "triplets" in r]

    def series(key: str) -> str:
        vals = [str(r.get(key, "-")) for r in ep]
        return "/".join(vals[:5]) + ("/..." if len(vals) > 5 else "")

    best = max((r.get("val_recall@1", 0.0) for r in recs), default=0.0)
    secs = sum(r.get("time_s", 0.0) for r in recs)
    return (f"{len(ep)} training epochs ({secs:.0f} s), best val R@1 {best:.1f}; triplets "
            f"{series('triplets')}, failing queries {series('failing_queries')}, views added "
            f"{series('views_added')}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--a", nargs="+", type=Path, required=True, help="run directories of set a")
    ap.add_argument("--b", nargs="+", type=Path, required=True, help="run directories of set b")
    ap.add_argument("--label-a", default="a", help="name of set a in the output")
    ap.add_argument("--label-b", default="b", help="name of set b in the output")
    ap.add_argument("--resamples", type=int, default=10_000, help="bootstrap resamples")
    args = ap.parse_args(argv)
    hits = {lab: [test_hits(r) for r in runs]
            for lab, runs in ((args.label_a, args.a), (args.label_b, args.b))}
    names = sorted(set.intersection(*(set(h) for hs in hits.values() for h in hs)))
    if not names:
        raise UgnaError("the runs share no test query")
    mats = {lab: np.array([[h[n] for n in names] for h in hs], dtype=float)
            for lab, hs in hits.items()}
    for lab, runs in ((args.label_a, args.a), (args.label_b, args.b)):
        m = mats[lab]
        r1 = m.mean(axis=1) * 100
        lo, hi = hierarchical_interval(m, resamples=args.resamples)
        std = r1.std(ddof=1) if len(r1) > 1 else 0.0
        print(f"{lab}: test R@1 {' '.join(f'{x:.1f}' for x in r1)}; mean {r1.mean():.1f} "
              f"+- {std:.1f} (std, {len(r1)} seeds), 95% interval (seeds and queries) "
              f"[{lo:.1f}, {hi:.1f}], {len(names)} queries")
        for run in runs:
            print(f"  {run}: {training_signal(run)}")
    a, b = mats[args.label_a], mats[args.label_b]
    lo, hi = hierarchical_interval(a, b, resamples=args.resamples)
    wins = sum(x > y for x in a.mean(1) for y in b.mean(1))
    print(f"{args.label_a} - {args.label_b}: {100 * (a.mean() - b.mean()):+.1f} points, 95% "
          f"interval (seeds and queries) [{lo:+.1f}, {hi:+.1f}]; {args.label_a} higher in "
          f"{wins} of {len(a) * len(b)} seed pairs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

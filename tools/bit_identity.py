#!/usr/bin/env python
"""Behaviour before and after a refactor, bit for bit: run the reference commands into OUT with
the tree on PYTHONPATH, then compare two such folders.

    PYTHONPATH=/path/to/old-tree .venv/bin/python tools/bit_identity.py run runs/bitid/before
    .venv/bin/python tools/bit_identity.py run runs/bitid/after
    .venv/bin/python tools/bit_identity.py compare runs/bitid/before runs/bitid/after

The commands (one thread each, seed 0, the embedded default world and a tiny world made here,
each tree with its own empty cache):
``ugna train --preset quick --renderer mesh`` with ``--paradigm regular`` and ``ugna``, and
``ugna psnr --renderers mesh,points,gaussians --preset tiny`` on the tiny world. Compared:
every ``metrics.jsonl`` record without its wall times, ``eval-test.json`` and the psnr
``report.json`` without wall times and dataset paths, and every table row of the runs'
``report.md`` without its wall-time columns. Prints each difference and exits
1 when there is one.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

TIME_KEYS = {"time_s", "render_s", "ue_s", "fit_s", "seconds", "fit_seconds", "ms_per_view",
             "render_ms", "wall_s", "train_seconds", "fit s", "ms/frame",
             "render_ms_per_view", "renderer_fit_s", "data"}
"""Keys of wall times (and of the dataset path, which names each tree's own folder)."""
TIME_COLUMNS = {"s", "time", "seconds", "ms/frame", "fit s", "train min"}
"""Report table columns that hold wall times."""
RUNS = {"quick-mesh-regular": ["--paradigm", "regular"], "quick-mesh-ugna": ["--paradigm", "ugna"]}


def ugna(*args: str, env: dict) -> None:
    subprocess.run([sys.executable, "-m", "ugna", *args], check=True, env=env)


def run(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=False)
    env = {**os.environ, "UGNA_CACHE": str(out / "cache"), "OMP_NUM_THREADS": "1"}
    for name, extra in RUNS.items():
        ugna("train", "--preset", "quick", "--renderer", "mesh", *extra, "--threads", "1",
             "--out", str(out / name), "--quiet", env=env)
    ugna("data", "synth", "--preset", "tiny", "--seed", "0", str(out / "tiny-world"), env=env)
    ugna("psnr", "--renderers", "mesh,points,gaussians", "--preset", "tiny", "--data",
         str(out / "tiny-world"), str(out / "psnr"), "--quiet", env=env)


def _strip(value):
    if isinstance(value, dict):
        return {k: _strip(v) for k, v in value.items() if k not in TIME_KEYS}
    if isinstance(value, list):
        return [_strip(v) for v in value]
    return value


def _records(path: Path) -> list:
    return [_strip(json.loads(line)) for line in path.read_text().splitlines() if line.strip()]


def _report_rows(path: Path) -> list[list[str]]:
    """The cells of every table row of a report.md, less its wall-time columns."""
    rows, drop = [], set()
    for line in path.read_text().splitlines():
        if not line.startswith("|"):
            drop = set()
            continue
        cells = [c.strip() for c in line.strip("|").split("|")]
        if not drop and not set(cells) <= {"---"}:
            if any(c.lower() in TIME_COLUMNS for c in cells):
                drop = {i for i, c in enumerate(cells) if c.lower() in TIME_COLUMNS}
        rows.append([c for i, c in enumerate(cells) if i not in drop])
    return rows


def compare(a: Path, b: Path) -> int:
    diffs = []
    for name in RUNS:
        for rel, read in (("metrics.jsonl", _records), ("eval-test.json",
                                                         lambda p: _strip(json.loads(p.read_text()))),
                          ("report.md", _report_rows)):
            x, y = read(a / name / rel), read(b / name / rel)
            if x != y:
                diffs.append(f"{name}/{rel} differs")
    x, y = (_strip(json.loads((d / "psnr" / "report.json").read_text())) for d in (a, b))
    if x != y:
        diffs.append("psnr/report.json differs")
    for d in diffs:
        print(d)
    print("identical" if not diffs else f"{len(diffs)} differences")
    return 1 if diffs else 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run the reference commands into OUT (new)")
    r.add_argument("out", type=Path)
    c = sub.add_parser("compare", help="compare two `run` folders")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    args = p.parse_args()
    if args.cmd == "run":
        run(args.out)
        return 0
    return compare(args.a, args.b)


if __name__ == "__main__":
    sys.exit(main())

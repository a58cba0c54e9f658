#!/usr/bin/env python
"""Copy the light part of an `ugna experiment` folder - what its tables and `ugna report` are
computed from - into DEST, so that finished cells survive the machine (commit DEST; a later
`cp -r DEST OUT && ugna experiment SPEC --out OUT` reads the finished cells instead of running
them again and runs only the rest).

Kept: OUT/spec.json and, per finished cell ROW/seedK (it has eval-test.json), config.yaml,
eval-test.json, metrics.jsonl, run-info.json, views-quality.json and report.md. Left out:
checkpoints, the views store, the UE network (megabytes per cell; the report's pose map needs
the views and is skipped without them). Unfinished cells are not copied. Prints what it kept::

    .venv/bin/python tools/keep_results.py runs/table5 docs/results/table5
"""
from __future__ import annotations

import argparse
import shutil
from pathlib import Path

KEEP = ("config.yaml", "eval-test.json", "metrics.jsonl", "run-info.json", "views-quality.json",
        "report.md")


def keep(out: Path, dest: Path) -> list[Path]:
    if not (out / "spec.json").is_file():
        raise SystemExit(f"{out}: no spec.json; not an `ugna experiment --out` folder")
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copy2(out / "spec.json", dest / "spec.json")
    kept = []
    for done in sorted(out.glob("*/seed*/eval-test.json")):
        cell = done.parent
        target = dest / cell.relative_to(out)
        target.mkdir(parents=True, exist_ok=True)
        for name in KEEP:
            if (cell / name).is_file():
                shutil.copy2(cell / name, target / name)
        kept.append(cell.relative_to(out))
    return kept


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path, help="an `ugna experiment --out` folder")
    ap.add_argument("dest", type=Path, help="where the light copy goes (created or updated)")
    args = ap.parse_args()
    kept = keep(args.out, args.dest)
    print(f"kept {len(kept)} finished cells of {args.out} in {args.dest}: "
          + ", ".join(map(str, kept)))


if __name__ == "__main__":
    main()

#!/usr/bin/env python
"""Score the synthetic views of finished runs against the oracle (the embedded world only), as
`ugna train` now does itself at the end of every synthesising run (``views-quality.json``,
`ugna.synthesis.quality`): for runs made before that, or against another oracle fit.

Prints one JSON line per run: for the base renders (the training poses) and the added views,
the median / mean PSNR against the oracle at the same pose and appearance, the median
sharpness (1 = the oracle's) and, for added views, the share turned > 25 deg from their query.
Example::

    .venv/bin/python tools/views_quality.py runs/claims-nerf-h/ours/seed0 \\
        --oracle ~/.cache/ugna/renderers/KEY/oracle-default
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from ugna.data.store import FrameStore
from ugna.render import load_fitted
from ugna.run.config import load_run_config
from ugna.synthesis.quality import views_quality
from ugna.synthesis.views import VIEWS_DIR


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", type=Path, help="finished `ugna train` run directories")
    ap.add_argument("--oracle", required=True, type=Path,
                    help="a fitted oracle renderer of the runs' world (`ugna fit --renderer oracle`)")
    args = ap.parse_args()
    oracle = load_fitted(args.oracle)
    for run in args.runs:
        with FrameStore.open(load_run_config(run).data) as world, \
                FrameStore.open(run / VIEWS_DIR) as views:
            print(json.dumps({"run": str(run), **views_quality(views, world, oracle)}), flush=True)


if __name__ == "__main__":
    main()

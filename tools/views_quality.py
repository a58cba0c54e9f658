#!/usr/bin/env python
"""How good are a run's synthetic views? Score every view a finished run stored against the
oracle's render of the same pose in the same appearance (the embedded world only).

For each run directory (``ugna train`` output; its ``views/`` store holds the organisation's
base renders at the training poses, ``base/...``, and the paradigm's added views) this prints,
for the base renders and for the added views separately:

* **PSNR vs the oracle** (median and mean, dB): the oracle draws the world's exact geometry in
  the appearance the view was drawn with (the frame named in its provenance);
* **sharpness**: the mean image-gradient magnitude of the view over the oracle's at the same
  pose (median; 1 = as sharp as ground truth, a smooth colour field is near 0) - a blurred
  render can score a fair PSNR while holding none of the texture a descriptor responds to;
* for added views, the share turned more than 25 deg from their failing query.

Not a test: a diagnostic of a renderer inside the paradigm. Example::

    .venv/bin/python tools/views_quality.py runs/claims-nerf-h/ours/seed0 \\
        --oracle ~/.cache/ugna/renderers/KEY/oracle-default
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import yaml

from ugna.cameras import viewing_angle_deg
from ugna.data.store import FrameStore
from ugna.metrics import psnr
from ugna.render import Appearance, load_fitted


def gradient_energy(rgb: np.ndarray) -> float:
    """Mean absolute finite difference of the grey image, over both axes."""
    g = rgb.astype(np.float64).mean(-1)
    return float(np.abs(np.diff(g, axis=0)).mean() + np.abs(np.diff(g, axis=1)).mean())


def score_run(run: Path, oracle) -> dict:
    """{"base": {...}, "added": {...}} for one run directory's views store."""
    world = FrameStore.open(_run_data(run))
    by_name = {f.name: f for f in world.frames(split="train")}
    out: dict = {}
    with FrameStore.open(run / "views") as views:
        for kind in ("base", "added"):
            quality, sharp, turned = [], [], []
            for f in views.frames():
                if f.name.startswith("base/") != (kind == "base"):
                    continue
                src = by_name[f.provenance.extra["appearance"]]
                gt = oracle.render([f.camera], Appearance(image=world.image(src), session=src.session)).rgb[0]
                img = views.image(f)
                quality.append(psnr(img, gt))
                sharp.append(gradient_energy(img) / max(gradient_energy(gt), 1e-9))
                if kind == "added":
                    q = by_name[f.provenance.extra["source"]]
                    turned.append(float(viewing_angle_deg(f.camera.forward, q.camera.forward)) > 25)
            if quality:
                out[kind] = {"views": len(quality), "psnr_median": round(float(np.median(quality)), 2),
                             "psnr_mean": round(float(np.mean(quality)), 2),
                             "sharpness_median": round(float(np.median(sharp)), 2)}
                if turned:
                    out[kind]["turned_gt_25deg"] = round(float(np.mean(turned)), 2)
    return out


def _run_data(run: Path) -> str:
    """The dataset a run trained on (its config.yaml's `data`)."""
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    if not isinstance(cfg, dict) or not cfg.get("data"):
        raise SystemExit(f"{run / 'config.yaml'}: no `data` entry; is this a `ugna train` run directory?")
    return str(cfg["data"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", type=Path, help="finished `ugna train` run directories")
    ap.add_argument("--oracle", required=True, type=Path,
                    help="a fitted oracle renderer of the runs' world (`ugna fit --renderer oracle`)")
    args = ap.parse_args()
    oracle = load_fitted(args.oracle)
    for run in args.runs:
        print(json.dumps({"run": str(run), **score_run(run, oracle)}), flush=True)


if __name__ == "__main__":
    main()

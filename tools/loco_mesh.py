#!/usr/bin/env python
"""Choose the `mesh` / `points` render-time settings by leave-one-capture-out on validation views.

    .venv/bin/python tools/loco_mesh.py --capture NAME=FITS:DATA [--capture ...]
        [--renderers mesh,points] [--grid KEY=V1|V2 ...] [--variant KEY=V,KEY=V ...]
        [--split val] [--max-frames 24] [--out DIR]

Each `--capture` names a saved `ugna psnr` folder FITS (holding FITS/mesh and FITS/points fits
of DATA's real train frames) and the frame store DATA whose `--split` frames (held-out
*training* frames: validation, never the test views) are scored. Every variant (the factorial
product of the `--grid` values, then each `--variant`) changes only render-time fields of the
saved fits (colour, appearance, blend_*, texture_max_size, point_size, inpainting), so nothing is
refitted. Each view is rendered with its own appearance, as `ugna psnr` does.

For every capture left out in turn, the variant with the best mean PSNR over the *other*
captures is chosen and its score on the left-out capture reported beside the flat and
nearest-training-image baselines; the default is the variant best over all captures. Prints
markdown tables and writes OUT/loco.json.
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import time
from pathlib import Path

import numpy as np

from backends.mesh.renderer import texture_views
from ugna.data.store import FrameStore
from ugna.metrics import psnr, ssim
from ugna.render import Appearance, load_fitted
from ugna.render_eval import baseline_rows, heldout_frames


def parse_variants(grid: list[str], extra: list[str]) -> list[dict]:
    """The factorial product of `grid` (KEY=V1|V2) followed by each `extra` (KEY=V,KEY=V)."""
    axes = [(k, vals.split("|")) for k, vals in (g.split("=", 1) for g in grid)]
    out = [dict(zip([k for k, _ in axes], combo))
           for combo in itertools.product(*[v for _, v in axes])] if axes else []
    out += [dict(kv.split("=", 1) for kv in v.split(",")) for v in extra]
    return out or [{}]


def typed(config, variant: dict) -> dict:
    """`variant`'s string values converted to the types of `config`'s fields."""
    out = {}
    for key, val in variant.items():
        cur = getattr(config, key)
        out[key] = val.lower() in ("1", "true", "yes") if isinstance(cur, bool) else type(cur)(val)
    return out


def score_variant(renderer, base, variant: dict, store, frames, gts) -> dict:
    """PSNR / SSIM / ms per view of the saved fit rendered with `variant`'s settings."""
    renderer.config = dataclasses.replace(base, **typed(base, variant))
    renderer._raster, renderer._source_depths = None, {}
    train = store.frames(split="train", synthetic=False)
    renderer.textures = (texture_views(train, store, renderer.config)
                         if renderer.config.colour == "blend" else None)
    t0 = time.perf_counter()
    preds = [renderer.render([f.camera], Appearance(image=g, session=f.session)).rgb[0]
             for f, g in zip(frames, gts)]
    ms = 1000 * (time.perf_counter() - t0) / len(frames)
    return {"PSNR": float(np.mean([psnr(a, b) for a, b in zip(preds, gts)])),
            "SSIM": float(np.mean([ssim(a, b) for a, b in zip(preds, gts)])), "ms": ms}


def label(variant: dict) -> str:
    return ",".join(f"{k}={v}" for k, v in variant.items()) or "(saved config)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--capture", action="append", required=True, metavar="NAME=FITS:DATA",
                    help="a capture: its `ugna psnr` folder and its frame store (repeatable)")
    ap.add_argument("--renderers", default="mesh,points", help="saved fits under FITS/<name>")
    ap.add_argument("--grid", action="append", default=[], metavar="KEY=V1|V2",
                    help="a render-time field and its values (factorial over all --grid)")
    ap.add_argument("--variant", action="append", default=[], metavar="KEY=V,KEY=V",
                    help="one more variant after the grid (repeatable)")
    ap.add_argument("--split", default="val", help="held-out split scored (default: val)")
    ap.add_argument("--max-frames", type=int, default=24, help="at most this many views")
    ap.add_argument("--out", default="runs/loco-mesh", help="where loco.json goes")
    args = ap.parse_args()
    variants = parse_variants(args.grid, args.variant)
    captures = {}
    for spec in args.capture:
        name, rest = spec.split("=", 1)
        fits, data = rest.split(":", 1)
        captures[name] = (Path(fits), Path(data))
    scores: dict = {}  # renderer -> capture -> variant label -> score
    baselines: dict = {}
    for cname, (fits, data) in captures.items():
        with FrameStore.open(data) as store:
            frames = heldout_frames(store, args.split, args.max_frames)
            gts = [store.image(f) for f in frames]
            rows, _ = baseline_rows(store, frames, gts)
            baselines[cname] = {r["renderer"]: r["PSNR"] for r in rows}
            for rname in args.renderers.split(","):
                r = load_fitted(fits / rname)
                base = r.config
                for v in variants:
                    s = score_variant(r, base, v, store, frames, gts)
                    scores.setdefault(rname, {}).setdefault(cname, {})[label(v)] = s
                    print(f"{rname:7s} {cname:8s} {label(v):60s} PSNR {s['PSNR']:6.2f} "
                          f"SSIM {s['SSIM']:.3f} {s['ms']:6.0f} ms", flush=True)
    names = list(captures)
    report = {"split": args.split, "variants": [label(v) for v in variants],
              "baselines": baselines, "scores": scores, "loco": {}, "default": {}}
    for rname, per in scores.items():
        labels = [label(v) for v in variants]
        mean = lambda caps, lb: float(np.mean([per[c][lb]["PSNR"] for c in caps]))  # noqa: E731
        print(f"\n## {rname}: leave one capture out ({args.split} views)\n")
        print("| left out | chosen on the others | PSNR | flat | nearest image | over flat |")
        print("|---|---|---|---|---|---|")
        for c in names:
            others = [o for o in names if o != c]
            best = max(labels, key=lambda lb: mean(others, lb))
            got = per[c][best]["PSNR"]
            flat = baselines[c]["flat (training mean colour)"]
            near = baselines[c]["nearest training image"]
            report["loco"].setdefault(rname, {})[c] = {"chosen": best, "PSNR": got}
            print(f"| {c} | {best} | {got:.2f} | {flat:.2f} | {near:.2f} | {got - flat:+.2f} |")
        best_all = max(labels, key=lambda lb: mean(names, lb))
        report["default"][rname] = best_all
        print(f"\nbest over all captures: {best_all}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "loco.json").write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()

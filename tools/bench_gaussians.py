"""Benchmark `gaussians`: fit iterations/s, render ms per 96x128 and 224x224 frame, and
held-out PSNR after a wall-clock fit budget.

    .venv/bin/python tools/bench_gaussians.py [--data DATA] [--preset quick] [--budget 60]
        [--threads 2] [--set KEY=VALUE ...] [--max-test 16] [--out runs/bench-gaussians]
        [--device auto|cpu|cuda|cuda:N]

Without --data the tiny embedded world is generated once into OUT/world. The fit runs at
`--preset` with ``max_seconds = --budget`` (0 = the preset's own cap) and `--threads`; PSNR is
`ugna.metrics.psnr` on the real ``test`` frames at their stored size, each rendered with its
own appearance (image + session: a held-out image matches no training image, so this is the
session's mean transform) and without appearance. Render times are the mean over the
held-out cameras after one warm-up render. Fit and renders run on ``--device`` (on CUDA with
gsplat where it is installed and the preset's backend is auto). The fit is saved in OUT/fit
(``ugna render`` reads it); the numbers are printed as one JSON object and written to
OUT/bench.json.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import yaml

from bench_backends import render_ms  # tools/ is on sys.path when this script runs
from ugna.data.store import FrameStore
from ugna.devices import DEFAULT_DEVICE, resolve_device
from ugna.metrics import psnr
from ugna.render import Appearance, create_renderer, renderer_config, save_fitted


def heldout(store: FrameStore, max_test: int) -> list:
    frames = store.frames(split="test", synthetic=False)
    if max_test and len(frames) > max_test:
        frames = [frames[i] for i in np.linspace(0, len(frames) - 1, max_test).round().astype(int)]
    return frames


def held_out_psnr(r, store: FrameStore, frames: list) -> dict:
    own, static = [], []
    for f in frames:
        gt = store.image(f)
        own.append(psnr(r.render([f.camera], Appearance(image=gt, session=f.session)).rgb[0], gt))
        static.append(psnr(r.render([f.camera]).rgb[0], gt))
    return {"psnr": round(float(np.mean(own)), 2),
            "psnr_no_appearance": round(float(np.mean(static)), 2), "n_test": len(frames)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path)
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--budget", type=float, default=60.0, help="fit seconds (0 = the preset's)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--max-test", type=int, default=16)
    ap.add_argument("--out", type=Path, default=Path("runs/bench-gaussians"))
    ap.add_argument("--device", default=DEFAULT_DEVICE,
                    help="torch device: auto | cpu | cuda | cuda:N (default: %(default)s)")
    args = ap.parse_args()
    device = resolve_device(args.device)
    args.out.mkdir(parents=True, exist_ok=True)
    data = args.data
    if data is None:
        from ugna.data.synth import generate_world

        data = args.out / "world"
        if not (data / "manifest.sqlite").exists():
            generate_world(data, preset="tiny", seed=0, progress=False).close()
    overrides = {"threads": args.threads, **{k: yaml.safe_load(v) for k, v in
                                             (s.split("=", 1) for s in args.set)}}
    if args.budget:
        overrides["max_seconds"] = args.budget
    with FrameStore.open(data) as store:
        r = create_renderer("gaussians", renderer_config("gaussians", args.preset, overrides))
        r.to(device)
        t0 = time.perf_counter()
        report = r.fit(store.frames(split="train", synthetic=False), store, args.out / "fit",
                       progress=False)
        fit_s = time.perf_counter() - t0
        save_fitted(r, args.out / "fit", {"data": str(Path(data).resolve()), "preset": args.preset,
                                          "overrides": overrides, "fit_seconds": fit_s})
        scenes = report.details["scenes"]
        frames = heldout(store, args.max_test)
        doc = {"data": str(data), "preset": args.preset, "overrides": overrides,
               "device": str(device),
               "fit_seconds": round(fit_s, 1),
               "iterations": sum(s["iterations"] for s in scenes.values()),
               "iterations_per_second": round(sum(s["iterations"] for s in scenes.values())
                                              / sum(s["seconds"] for s in scenes.values()), 2),
               "gaussians": {k: s["gaussians"] for k, s in scenes.items()},
               "render_ms_96x128": round(render_ms(r, [f.camera for f in frames], 96, 128), 1),
               "render_ms_224x224": round(render_ms(r, [f.camera for f in frames], 224, 224), 1),
               **held_out_psnr(r, store, frames)}
    print(json.dumps(doc))
    (args.out / "bench.json").write_text(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()

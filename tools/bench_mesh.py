"""Benchmark `mesh` and `points`: fit time, render ms/frame at 224x224, held-out PSNR/SSIM.

    .venv/bin/python tools/bench_mesh.py DATA OUT [--set KEY=VALUE ...] [--max-test 24]

One fit (MeshRenderer) per run; `points` reuses the same reconstruction (it is the same fit).
Each is rendered on the real frames of the ``test`` split (evenly spread, at most --max-test),
with each background colour (black / mean): background is a render-time choice. PSNR and SSIM
are scikit-image's (``structural_similarity(..., channel_axis=-1, data_range=255)``).
Prints one JSON line per (renderer, background).
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import fields
from pathlib import Path

import numpy as np
import yaml
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from backends.mesh import MeshRenderer, PointsConfig, PointsRenderer
from ugna.data.store import FrameStore
from ugna.render import renderer_config


def heldout(store: FrameStore, max_test: int) -> list:
    frames = store.frames(split="test", synthetic=False)
    if max_test and len(frames) > max_test:
        frames = [frames[i] for i in np.linspace(0, len(frames) - 1, max_test).round().astype(int)]
    return frames


def as_points(mesh: MeshRenderer, point_size: float) -> PointsRenderer:
    """A PointsRenderer sharing `mesh`'s reconstruction."""
    shared = {f.name: getattr(mesh.config, f.name) for f in fields(mesh.config)}
    pts = PointsRenderer(PointsConfig(**shared, point_size=point_size))
    pts.dense, pts.sparse, pts.info = mesh.dense, mesh.sparse, dict(mesh.info)
    return pts


def evaluate(r, store: FrameStore, frames: list, background: list[int]) -> dict:
    r.info["background"], r._raster = background, None
    per_session: dict[str, list] = {}
    for f in frames:
        pred, gt = r.render([f.camera]).rgb[0], store.image(f)
        per_session.setdefault(f.session, []).append(
            (peak_signal_noise_ratio(gt, pred, data_range=255),
             structural_similarity(gt, pred, channel_axis=-1, data_range=255)))
    rows = [v for vs in per_session.values() for v in vs]
    cams = [f.camera.scaled(224, 224) for f in frames[:16]]
    r.render(cams[:1])
    t0 = time.perf_counter()
    for c in cams:
        r.render([c])
    ms = (time.perf_counter() - t0) / len(cams) * 1000
    return {"psnr": round(float(np.mean([p for p, _ in rows])), 2),
            "ssim": round(float(np.mean([s for _, s in rows])), 3), "n": len(rows),
            "render_ms_224": round(ms, 1),
            "sessions": {k: round(float(np.mean([p for p, _ in v])), 2)
                         for k, v in per_session.items()}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data")
    ap.add_argument("out")
    ap.add_argument("--preset", default="default")
    ap.add_argument("--set", action="append", default=[], help="config override KEY=VALUE")
    ap.add_argument("--max-test", type=int, default=24)
    ap.add_argument("--point-sizes", default="3", help="comma-separated splat sizes for points")
    args = ap.parse_args()
    overrides = {k: yaml.safe_load(v) for k, _, v in (s.partition("=") for s in args.set)}
    store = FrameStore.open(args.data)
    mesh = MeshRenderer(renderer_config("mesh", args.preset, overrides))
    t0 = time.perf_counter()
    report = mesh.fit(None, store, Path(args.out), progress=False)
    fit_s = time.perf_counter() - t0
    frames = heldout(store, args.max_test)
    train = store.frames(split="train", synthetic=False)
    mean = [int(round(c)) for c in np.mean([store.image(f).reshape(-1, 3).mean(0)
                                            for f in train], 0)]
    sizes = [float(x) for x in args.point_sizes.split(",")]
    for r in (mesh, *(as_points(mesh, size) for size in sizes)):
        for name, bg in (("black", [0, 0, 0]), ("mean", mean)):
            extra = {"point_size": r.config.point_size} if r.spec.name == "points" else {}
            print(json.dumps({"renderer": r.spec.name, "data": args.data, **overrides, **extra,
                              "background": name, "fit_s": round(fit_s, 1),
                              "train_frames": report.frames, "vertices": report.details["vertices"],
                              "points": report.details["points"],
                              **evaluate(r, store, frames, bg)}), flush=True)


if __name__ == "__main__":
    main()

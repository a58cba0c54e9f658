"""Benchmark `gaussians`: fit iterations/s, render ms per 96x128 and 224x224 frame, and
held-out PSNR after a wall-clock fit budget; with --compare, the rasterisers side by side.

    .venv/bin/python tools/bench_gaussians.py [--data DATA] [--preset quick] [--budget 60]
        [--threads N] [--set KEY=VALUE ...] [--max-test 16] [--split test|val]
        [--out runs/bench-gaussians]
        [--device auto|cpu|cuda|cuda:N] [--compare] [--fit DIR] [--steps 5]

--compare measures, on the fitted Gaussians of the first scene (so a real capture's count
and sizes) and its first held-out camera, in one process one after the other: render ms at
96x128, 224x224 and the native size, forward and backward ms of one training render at the
training size, and training iterations/s (render + L1/D-SSIM loss + backward + Adam, a fixed
Gaussian count, `--steps` steps) for the plain-PyTorch rasteriser (1 thread, the former
default) and the compiled one at 1 and `--threads` threads, with the ratios to the first.
--fit DIR skips the fit and loads a saved one (OUT/fit of an earlier run).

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
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import yaml

from bench_backends import render_ms  # tools/ is on sys.path when this script runs
from ugna.data.store import FrameStore
from ugna.devices import add_device_argument, resolve_device
from backends.nerf.precision import cpu_identity
from ugna.metrics import psnr, ssim
from ugna.render import (Appearance, create_renderer, fitted_info, load_fitted, renderer_config,
                         save_fitted)


def heldout(store: FrameStore, max_test: int, split: str = "test") -> list:
    frames = store.frames(split=split, synthetic=False)
    if max_test and len(frames) > max_test:
        frames = [frames[i] for i in np.linspace(0, len(frames) - 1, max_test).round().astype(int)]
    return frames


def held_out_psnr(r, store: FrameStore, frames: list) -> dict:
    own, own_ssim, static = [], [], []
    for f in frames:
        gt = store.image(f)
        img = r.render([f.camera], Appearance(image=gt, session=f.session)).rgb[0]
        own.append(psnr(img, gt))
        own_ssim.append(ssim(img, gt))
        static.append(psnr(r.render([f.camera]).rgb[0], gt))
    return {"psnr": round(float(np.mean(own)), 2), "ssim": round(float(np.mean(own_ssim)), 3),
            "psnr_no_appearance": round(float(np.mean(static)), 2), "n_test": len(frames)}


def _timed(fn, reps: int) -> float:
    """Best of `reps` wall milliseconds of fn() after one warm-up call."""
    fn()
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return 1000 * best


def compare_rasterisers(r, cam, train_size: int, threads: int, steps: int) -> list[dict]:
    """The rasterisers side by side on the renderer's first scene (see the module doc)."""
    import torch

    from backends.gaussians import native
    from backends.gaussians.losses import photometric_loss
    from backends.gaussians.model import Gaussians
    from backends.gaussians.raster import rasterize
    from backends.gaussians.raster import RasterSettings
    from backends.gaussians.train import _optimiser, camera_tensors
    from backends.common.views import fit_size
    from backends.common.runtime import torch_runtime

    scene = next(iter(r._scenes.values()))
    g0, cfg = scene.gaussians, r.config
    tw, th = fit_size(cam.width, cam.height, train_size)
    sizes = {"96x128": (128, 96), "224x224": (224, 224), "native": (cam.width, cam.height)}
    paths = [("torch", rasterize, 1), ("native", native.rasterize_native, 1)]
    if threads > 1:
        paths.append(("native", native.rasterize_native, threads))
    rows = []
    target = torch.rand(th, tw, 3, generator=torch.Generator().manual_seed(0))
    for name, fn, n in paths:
        settings = dataclasses.replace(RasterSettings.of(cfg), threads=n)
        row = {"rasteriser": name, "threads": n, "gaussians": g0.n}
        with torch_runtime(n):
            for label, (w, h) in sizes.items():
                w2c, K = camera_tensors(cam.scaled(w, h))
                with torch.no_grad():
                    row[f"render_ms_{label}"] = round(_timed(
                        lambda: fn(g0, w2c, K, w, h, g0.degree, settings), 2), 1)
            w2c, K = camera_tensors(cam.scaled(tw, th))
            g = Gaussians(**{k: v.clone() for k, v in g0.tensors().items()})
            opt = _optimiser(g, cfg, 1.0)
            state = {}

            def forward():
                out = fn(g, w2c, K, tw, th, g.degree, settings)
                state["loss"] = photometric_loss(out["colour"], target, cfg.ssim_weight)

            def backward():
                state["loss"].backward()
                opt.zero_grad(set_to_none=True)

            forward()
            backward()
            fwd, bwd = [], []
            for _ in range(2):
                t0 = time.perf_counter()
                forward()
                t1 = time.perf_counter()
                backward()
                fwd.append(t1 - t0)
                bwd.append(time.perf_counter() - t1)
            row["train_size"] = f"{tw}x{th}"
            row["forward_ms"] = round(1000 * min(fwd), 1)
            row["backward_ms"] = round(1000 * min(bwd), 1)
            t0 = time.perf_counter()
            for _ in range(steps):
                forward()
                state["loss"].backward()
                opt.step()
                opt.zero_grad(set_to_none=True)
            row["iterations_per_second"] = round(steps / (time.perf_counter() - t0), 2)
        rows.append(row)
    base = rows[0]
    for row in rows:
        row["speedup_it_s"] = round(row["iterations_per_second"] / base["iterations_per_second"], 1)
        for label in sizes:
            row[f"speedup_render_{label}"] = round(base[f"render_ms_{label}"]
                                                   / row[f"render_ms_{label}"], 1)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path,
                    help="a frame store (default: the tiny embedded world, made in OUT/world)")
    ap.add_argument("--preset", default="quick",
                    help="preset of ugna/configs/renderers/gaussians.yaml (default: %(default)s)")
    ap.add_argument("--budget", type=float, default=60.0, help="fit seconds (0 = the preset's)")
    ap.add_argument("--threads", type=int,
                    help="the config's threads (default: the preset's; 0 = every core)")
    ap.add_argument("--split", default="test",
                    help="the held-out split scored (val: validation, for choosing defaults)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override one GaussiansConfig field (repeatable)")
    ap.add_argument("--max-test", type=int, default=16,
                    help="held-out frames scored, evenly spread (default: %(default)s)")
    ap.add_argument("--out", type=Path, default=Path("runs/bench-gaussians"),
                    help="output folder: fit/, bench.json (default: %(default)s)")
    add_device_argument(ap)
    ap.add_argument("--compare", action="store_true",
                    help="also time the rasterisers side by side (module doc)")
    ap.add_argument("--fit", type=Path, help="load this saved fit instead of fitting")
    ap.add_argument("--steps", type=int, default=5, help="--compare: timed training steps")
    args = ap.parse_args()
    device = resolve_device(args.device)
    args.out.mkdir(parents=True, exist_ok=True)
    data = args.data
    if data is None:
        from ugna.data.synth import generate_world

        data = args.out / "world"
        if not (data / "manifest.sqlite").exists():
            generate_world(data, preset="tiny", seed=0, progress=False).close()
    overrides = {k: yaml.safe_load(v) for k, v in (s.split("=", 1) for s in args.set)}
    if args.threads is not None:
        overrides["threads"] = args.threads
    if args.budget:
        overrides["max_seconds"] = args.budget
    with FrameStore.open(data) as store:
        frames = heldout(store, args.max_test, args.split)
        if not frames:
            raise SystemExit(f"{data}: no real {args.split!r} frames to score")
        if args.fit:
            r = load_fitted(args.fit)
            r.to(device)
            info = fitted_info(args.fit) or {}
            fit_s = info.get("fit_seconds")
            scenes = {name: s.stats for name, s in r._scenes.items()}
        else:
            r = create_renderer("gaussians", renderer_config("gaussians", args.preset, overrides))
            r.to(device)
            t0 = time.perf_counter()
            report = r.fit(store.frames(split="train", synthetic=False), store,
                           args.out / "fit", progress=False)
            fit_s = time.perf_counter() - t0
            save_fitted(r, args.out / "fit", {"data": str(Path(data).resolve()),
                                              "preset": args.preset, "overrides": overrides,
                                              "fit_seconds": fit_s})
            scenes = report.details["scenes"]
        doc = {"data": str(data), "preset": args.preset, "overrides": overrides,
               "device": str(device), "cpu": cpu_identity()[0], "split": args.split,
               "fit_seconds": None if fit_s is None else round(fit_s, 1),
               "iterations": sum(s["iterations"] for s in scenes.values()),
               "iterations_per_second": round(sum(s["iterations"] for s in scenes.values())
                                              / sum(s["seconds"] for s in scenes.values()), 2),
               "gaussians": {k: s["gaussians"] for k, s in scenes.items()},
               "rasteriser": sorted({s.get("rasteriser", "torch") for s in scenes.values()}),
               "render_ms_96x128": round(render_ms(r, [f.camera for f in frames], 96, 128), 1),
               "render_ms_224x224": round(render_ms(r, [f.camera for f in frames], 224, 224), 1),
               **held_out_psnr(r, store, frames)}
        if args.compare:
            doc["compare"] = compare_rasterisers(r, frames[0].camera, r.config.train_max_size or 10 ** 9,
                                                 r.config.cpu_threads(), args.steps)
            for row in doc["compare"]:
                print(json.dumps(row))
    print(json.dumps(doc))
    (args.out / "bench.json").write_text(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()

"""Benchmark `nerf-o` and `nerf-h`: training speed, render time and held-out quality per budget.

    .venv/bin/python tools/bench_nerf.py [--world DIR] [--fern DIR] [--budget 600] [--steps 30]
                                         [--device auto|cpu|cuda|cuda:N] [--keep DIR]
    .venv/bin/python tools/bench_nerf.py --only d --saved LABEL=DIR [--render-samples 0,64]

In one run it prints (as a table, and one JSON line per measurement with --json):

(a) training rays/s of the CPU default (``default`` preset) and of the published recipe
    (``paper`` preset) for each of nerf-o and nerf-h, with their ratio: `--steps` optimiser steps
    of the default and `--paper-steps` of the paper preset (its steps take tens of seconds on a
    CPU) on the first scene of the world, after one warm-up step, fixed seed, no checkpoints;
(b) render seconds per 224 x 224 frame of the CPU default (the fits of (c); the mean over the
    held-out views of (c), each in its own appearance);
(c) PSNR / SSIM (`ugna.metrics`) on held-out views after a fit capped at `--budget` wall-clock
    seconds (the default preset with ``max_seconds = budget``, on the real ``train`` frames):
    on the embedded world, `--views` aligned test queries evenly spread (rendered with the held-out
    image's appearance: NeRF-H takes its histogram, NeRF-O ignores it); on fern (an LLFF import),
    the held-out test views (import with ``--split test=every:8``: views 0, 8, 16).
    The world's sessions differ in lighting, so its rows are also the NeRF-H vs NeRF-O comparison.

A/B of settings: ``--variant LABEL:KEY=VALUE,...`` also fits the default preset with those
overrides (each variant one after the other, same process), ``--data LABEL=DIR`` adds stores
(their ``test`` split), ``--renderers`` picks the NeRFs, and ``--validation`` scores views that
are not test views, for choosing settings: the world's ``val`` queries; every 6th training frame
from the 4th of the other stores, held out of the fit. ``--max-side`` scores at a reduced size.
Each (b/c) row also reports the fit's steps, rays/s, samples per ray, final grid occupancy and
render seconds per 96 x 128 frame (the same mean).

(d) render A/B on saved fits (``--saved LABEL=DIR``, a renderer saved by ``--keep`` or a
    ``ugna train`` cache entry; LABEL names its store: world, fern or a ``--data`` label):
    for each ``--render-samples`` value (0 = coarse + fine, N = the fine network marching the
    grid), PSNR / SSIM on the same views as (c) and render seconds per 96 x 128 and 224 x 224,
    the values timed in turn `--repeats` times in one process (medians), with their ratio to
    the first value.

Everything runs on ``--device`` (default auto: CUDA when available); timings wait for the
device's work. Timings depend on the machine's load: note it beside the numbers. Fits write
into `--out`.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from ugna.data.store import FrameStore
from ugna.devices import add_device_argument, resolve_device, synchronize
from ugna.metrics import psnr, ssim
from ugna.render import Appearance, create_renderer, renderer_config

NAMES = ("nerf-o", "nerf-h")


def default_world_path() -> Path:
    from ugna.data.synth import default_world

    return Path(default_world())


def train_rate(name: str, preset: str, store: FrameStore, steps: int, device) -> float:
    """Training rays/s of `name` at `preset` over `steps` steps on the store's first scene, on
    the torch `device`."""
    from backends.common.runtime import scene_seed, torch_runtime
    from backends.nerf.scene import frame_bounds, load_points, scene_frame
    import torch

    from backends.nerf.train import seeded_model, train_scene, training_rays

    renderer = create_renderer(name, renderer_config(name, preset, {"max_seconds": 0,
                                                                     "checkpoint_every": 0}))
    cfg = renderer.config
    frames = store.frames(split="train", synthetic=False)
    scene = frames[0].scene
    group = [f for f in frames if f.scene == scene]
    cams = [f.camera for f in group]
    frame = scene_frame(cams, cfg, load_points(store.root), frame_bounds(store.meta, group))
    rays = training_rays(cams, [store.image(f) for f in group], frame, cfg.train_scale,
                         renderer._bins()).to(device)
    with torch_runtime(cfg.threads):
        model = seeded_model(lambda: renderer._new_model(frame),
                             scene_seed(cfg.seed, scene)).to(device)
        gen = torch.Generator(device=device).manual_seed(0)
        train_scene(model, rays, cfg, renderer.recipe(), gen, None, "bench", progress=False,
                    stop_after=1)  # warm-up (allocations, oneDNN kernel selection)
        synchronize(device)
        t0 = time.perf_counter()
        train_scene(model, rays, cfg, renderer.recipe(), gen, None, "bench", progress=False,
                    stop_after=steps)
        synchronize(device)
        seconds = time.perf_counter() - t0
    return steps * cfg.batch_rays / seconds


def world_views(store: FrameStore, n: int) -> list:
    """`n` aligned test queries, evenly spread over the world's scenes and streets."""
    aligned = store.meta["viewpoint_groups"]["aligned"]
    frames = [f for f in store.frames(split="test", role="query", synthetic=False)
              if f.session in aligned]
    idx = np.linspace(0, len(frames) - 1, n).round().astype(int)
    return [frames[i] for i in idx]


VALIDATION_EVERY, VALIDATION_FROM = 6, 3
"""--validation: every 6th training frame from the 4th is held out of the fit and scored."""


def validation_split(store: FrameStore, world: bool, n: int) -> tuple[list, list]:
    """(fit frames, scored views) for choosing settings without the test views: the world's
    `val` queries (the fit keeps every training frame); other stores: every
    `VALIDATION_EVERY`-th training frame from the `VALIDATION_FROM`-th, up to `n` of them."""
    train = store.frames(split="train", synthetic=False)
    if world:
        views = store.frames(split="val", role="query", synthetic=False)
        idx = np.linspace(0, len(views) - 1, n).round().astype(int)
        return train, [views[i] for i in idx]
    held = set(range(VALIDATION_FROM, len(train), VALIDATION_EVERY))
    views = [train[i] for i in sorted(held)]
    idx = np.linspace(0, len(views) - 1, min(n, len(views))).round().astype(int)
    return [f for i, f in enumerate(train) if i not in held], [views[i] for i in idx]


def _scored_size(cam, max_side: int):
    """`cam` scaled so that its longest side is at most `max_side` (0 = as it is)."""
    if not max_side or max(cam.width, cam.height) <= max_side:
        return cam
    s = max_side / max(cam.width, cam.height)
    return cam.scaled(max(1, round(cam.width * s)), max(1, round(cam.height * s)))


def score_views(renderer, store: FrameStore, views: list, max_side: int = 0) -> list[tuple]:
    """(PSNR, SSIM) of `renderer` on each held-out view (rendered with the view's own
    appearance), at most `max_side` pixels on the longest side (0 = the stored size)."""
    import cv2

    scores = []
    for f in views:
        gt = store.image(f)
        cam = _scored_size(f.camera, max_side)
        if (cam.width, cam.height) != (f.camera.width, f.camera.height):
            gt = cv2.resize(gt, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
        pred = renderer.render([cam], Appearance(image=store.image(f), session=f.session)).rgb[0]
        scores.append((psnr(pred, gt), ssim(pred, gt)))
    return scores


def render_seconds(renderer, store: FrameStore, views: list, size: tuple[int, int],
                   device) -> float:
    """Mean seconds per render of every view in `views` at `size` (width, height), each in its
    own appearance, after one untimed warm-up render. Every view, not one: a view that looks
    past the reconstruction (its rays sample their whole range) costs several times another."""
    def one(f):
        renderer.render([f.camera.scaled(*size)], Appearance(image=store.image(f), session=f.session))

    one(views[0])
    synchronize(device)
    t0 = time.perf_counter()
    for f in views:
        one(f)
    synchronize(device)
    return (time.perf_counter() - t0) / len(views)


def fit_and_score(name: str, store: FrameStore, views: list, budget: float, out: Path,
                  device, overrides: dict | None = None, fit_frames: list | None = None,
                  max_side: int = 0, keep: Path | None = None) -> dict:
    """Fit `name` on `device` (default preset + `overrides`, capped at `budget` s) on
    `fit_frames` (default: the real train frames) and score the held-out `views` (at most
    `max_side` pixels on the longest side; 0 = their stored size). `keep`: save the fit there."""
    renderer = create_renderer(name, renderer_config(name, "default",
                                                     {**(overrides or {}), "max_seconds": budget}))
    renderer.to(device)
    t0 = time.perf_counter()
    renderer.fit(fit_frames or store.frames(split="train", synthetic=False), store, out,
                 progress=False)
    synchronize(device)
    fit_s = time.perf_counter() - t0
    if keep:
        renderer.save(keep)
    scores = score_views(renderer, store, views, max_side)
    render_s = render_seconds(renderer, store, views, (224, 224), device)
    render_s_small = render_seconds(renderer, store, views, (128, 96), device)
    stats = [s.stats for s in renderer._scenes.values()]
    return {"fit_s": round(fit_s, 1), "steps": int(sum(s["steps"] for s in stats)),
            "rays_s": round(float(np.mean([s["rays_per_s"] for s in stats]))),
            "samples_ray": round(float(np.mean([s["samples_per_ray"] for s in stats])), 1),
            "grid": round(float(np.mean([s["grid_occupancy"] for s in stats])), 3),
            "render_s_96x128": round(render_s_small, 2), "psnr": round(float(np.mean([p for p, _ in scores])), 2),
            "ssim": round(float(np.mean([s for _, s in scores])), 3), "views": len(views),
            "render_s_224": round(render_s, 2)}


def render_ab(saved: Path, store: FrameStore, views: list, values: list[int], repeats: int,
              device) -> list[dict]:
    """Part (d): the saved renderer at `saved`, rendered with each `render_samples` value:
    quality on `views`, and render seconds per 96 x 128 / 224 x 224 (`render_seconds`: the
    mean over the views), timed in turn `repeats` times (medians) so that the machine's drift
    hits every value."""
    import dataclasses

    from ugna.data.files import read_json_object

    name = read_json_object(saved / "nerf.json", "nerf.json").get("renderer")
    renderer = type(create_renderer(name, renderer_config(name, "default", {}))).load(saved)
    renderer.to(device)
    base = renderer.config
    rows, times = [], {v: ([], []) for v in values}
    for v in values:
        renderer.config = dataclasses.replace(base, render_samples=v)
        scores = score_views(renderer, store, views)
        rows.append({"renderer": name, "render_samples": v,
                     "psnr": round(float(np.mean([a for a, _ in scores])), 2),
                     "ssim": round(float(np.mean([b for _, b in scores])), 3), "views": len(views)})
    for _ in range(repeats):
        for v in values:
            renderer.config = dataclasses.replace(base, render_samples=v)
            for size, out in (((128, 96), times[v][0]), ((224, 224), times[v][1])):
                out.append(render_seconds(renderer, store, views, size, device))
    first = values[0]
    for row, v in zip(rows, values):
        s96, s224 = (float(np.median(t)) for t in times[v])
        row.update(render_s_96x128=round(s96, 3), render_s_224=round(s224, 3),
                   speedup_96x128=round(float(np.median(times[first][0])) / s96, 2),
                   speedup_224=round(float(np.median(times[first][1])) / s224, 2))
    renderer.config = base
    return rows


def parse_variant(text: str) -> tuple[str, dict]:
    """'LABEL:KEY=VALUE,KEY=VALUE' -> (label, overrides); values parsed as YAML scalars."""
    import yaml

    label, sep, body = text.partition(":")
    if not sep or not label:
        raise SystemExit(f"--variant {text!r}: expected LABEL:KEY=VALUE[,KEY=VALUE...]")
    overrides = {}
    for kv in filter(None, body.split(",")):
        key, eq, value = kv.partition("=")
        if not eq:
            raise SystemExit(f"--variant {text!r}: {kv!r} is not KEY=VALUE")
        overrides[key.strip()] = yaml.safe_load(value)
    return label, overrides


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="\n".join(__doc__.splitlines()[2:]))
    ap.add_argument("--world", type=Path, default=None,
                    help="embedded world store (default: the default world, generated if missing)")
    ap.add_argument("--fern", type=Path, default=Path("/tmp/fern-store"),
                    help="fern frame store (`ugna data import llff .../fern DIR --split "
                         "test=every:8`); skipped if missing (default: /tmp/fern-store)")
    ap.add_argument("--budget", type=float, default=600.0,
                    help="wall-clock seconds per fit in (c) (default: 600)")
    ap.add_argument("--steps", type=int, default=30,
                    help="optimiser steps of the default preset in (a) (default: 30)")
    ap.add_argument("--paper-steps", type=int, default=3,
                    help="optimiser steps of the paper preset in (a) (default: 3)")
    ap.add_argument("--views", type=int, default=6,
                    help="aligned test queries of the world scored in (c) (default: 6)")
    ap.add_argument("--only", default="abc",
                    help="which parts to run, a subset of 'abcd' (default: abc)")
    ap.add_argument("--keep", type=Path, default=None,
                    help="(b/c) save each fit under DIR/DATA-RENDERER-VARIANT, for (d) later")
    ap.add_argument("--saved", action="append", default=[], metavar="LABEL=DIR",
                    help="(d) a saved NeRF fit of the store LABEL (repeatable)")
    ap.add_argument("--render-samples", default="0,64",
                    help="(d) comma-separated render_samples values, the first the baseline "
                         "of the ratios (default: %(default)s)")
    ap.add_argument("--repeats", type=int, default=5,
                    help="(d) timed renders per value and size (default: 5)")
    ap.add_argument("--out", type=Path, default=Path("/tmp/bench-nerf"),
                    help="work directory for the fits (default: /tmp/bench-nerf)")
    ap.add_argument("--data", action="append", default=[], metavar="LABEL=DIR",
                    help="another frame store whose `test` split is scored in (c), e.g. "
                         "fox=runs/fox (repeatable)")
    ap.add_argument("--variant", action="append", default=[], metavar="LABEL:KEY=VALUE,...",
                    help="in (b/c), also fit the default preset with these config overrides "
                         "(repeatable; 'default' is always fitted first unless --no-default), "
                         "e.g. 'triplane:encoding=triplane,depth=2,width=64'")
    ap.add_argument("--no-default", action="store_true",
                    help="in (b/c), fit only the --variant configurations")
    ap.add_argument("--renderers", default=",".join(NAMES),
                    help="comma-separated renderers of (a) and (b/c) (default: %(default)s)")
    ap.add_argument("--skip-world", action="store_true", help="(b/c) without the embedded world")
    ap.add_argument("--validation", action="store_true",
                    help="(c) on validation views, for choosing settings: the world's val "
                         "queries; other stores' every 6th training frame from the 4th, held "
                         "out of the fit (the test views are never looked at)")
    ap.add_argument("--max-side", type=int, default=0,
                    help="(c) score views downscaled to this longest side (0 = stored size)")
    ap.add_argument("--json", action="store_true", help="also print one JSON line per row")
    add_device_argument(ap)
    args = ap.parse_args()
    device = resolve_device(args.device)
    world = FrameStore.open(args.world or default_world_path())
    rows: list[dict] = []

    def emit(row: dict) -> None:
        rows.append(row)
        if args.json:
            print(json.dumps(row), flush=True)

    print(f"# bench_nerf: budget {args.budget:.0f} s, load average {os.getloadavg()[0]:.2f} "
          f"at start, {os.cpu_count()} CPUs, device {device}", flush=True)
    names = [n for n in args.renderers.split(",") if n]
    variants = [] if args.no_default else [("default", {})]
    variants += [parse_variant(v) for v in args.variant]
    if "a" in args.only:
        for name in names:
            rates = {p: train_rate(name, p, world, n, device)
                     for p, n in (("default", args.steps), ("paper", args.paper_steps))}
            emit({"part": "a", "renderer": name, "default_rays_s": round(rates["default"]),
                  "paper_rays_s": round(rates["paper"]),
                  "ratio": round(rates["default"] / rates["paper"], 1)})
            print(f"(a) {name}: train rays/s default {rates['default']:.0f}, paper "
                  f"{rates['paper']:.0f}, ratio {rates['default'] / rates['paper']:.1f}x", flush=True)
    if any(part in args.only for part in "bcd"):
        stores = [] if args.skip_world else [("world", world)]
        if args.fern.is_dir():
            stores.append(("fern", FrameStore.open(args.fern)))
        else:
            print(f"(c) fern: {args.fern} missing, skipped", flush=True)
        for item in args.data:
            label, _, path = item.partition("=")
            stores.append((label, FrameStore.open(Path(path))))
        datasets = []
        for label, store in stores:
            if args.validation:
                datasets.append((label, store, *validation_split(store, store is world, args.views)))
            elif store is world:
                datasets.append((label, store, None, world_views(world, args.views)))
            else:
                datasets.append((label, store, None, store.frames(split="test", synthetic=False)))
        by_label = {label: (store, views) for label, store, _, views in datasets}
        for item in args.saved if "d" in args.only else []:
            label, _, path = item.partition("=")
            if label not in by_label:
                raise SystemExit(f"--saved {item!r}: no store labelled {label!r} "
                                 f"(have {', '.join(by_label) or 'none'})")
            store, views = by_label[label]
            values = [int(v) for v in args.render_samples.split(",") if v.strip()]
            for res in render_ab(Path(path), store, views, values, args.repeats, device):
                emit({"part": "d", "data": label, **res})
                print(f"(d) {label} {res['renderer']} render_samples {res['render_samples']}: "
                      f"PSNR {res['psnr']:.2f} dB, SSIM {res['ssim']:.3f} over {res['views']} "
                      f"views, render {res['render_s_96x128']:.3f} s per 96x128 "
                      f"({res['speedup_96x128']}x) / {res['render_s_224']:.3f} s per 224x224 "
                      f"({res['speedup_224']}x)", flush=True)
        for label, store, fit_frames, views in datasets if ("b" in args.only or "c" in args.only) else []:
            for name in names:
                for vlabel, overrides in variants:
                    res = fit_and_score(name, store, views, args.budget,
                                        args.out / f"{label}-{name}-{vlabel}", device, overrides,
                                        fit_frames, args.max_side,
                                        args.keep and args.keep / f"{label}-{name}-{vlabel}")
                    tag = name if vlabel == "default" else f"{name} [{vlabel}]"
                    emit({"part": "bc", "data": label, "renderer": tag, **res})
                    print(f"(b/c) {label} {tag}: fit {res['fit_s']} s ({res['steps']} steps, "
                          f"{res['rays_s']} rays/s, {res['samples_ray']} samples/ray, grid "
                          f"{res['grid']}), PSNR {res['psnr']:.2f} dB, SSIM {res['ssim']:.3f} "
                          f"over {res['views']} held-out views, render "
                          f"{res['render_s_96x128']:.2f} s per 96x128 / {res['render_s_224']:.2f} s "
                          "per 224x224 frame", flush=True)
    print(f"# load average {os.getloadavg()[0]:.2f} at the end", flush=True)
    print("| part | data | renderer | numbers |\n|---|---|---|---|")
    for r in rows:
        rest = {k: v for k, v in r.items() if k not in ("part", "data", "renderer")}
        print(f"| {r['part']} | {r.get('data', 'world')} | {r['renderer']} | "
              + ", ".join(f"{k} {v}" for k, v in rest.items()) + " |")


if __name__ == "__main__":
    main()

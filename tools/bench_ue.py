#!/usr/bin/env python
"""Benchmark the paper's premise: scoring a candidate pose with the UE network is far cheaper
than rendering it.

On a tiny embedded world (generated with `ugna.data.synth`, seed 0, unless ``--data`` names a
store): build a VPR network (``--vpr-size`` preset of MixVPR; weights random - time does not
depend on them), train a UE network on the real training frames (``--ue-size`` preset with
``--ue-epochs``), then time

* UE scoring: `UncertaintyModel.score` on ``--candidates`` poses sampled around training
  frames (+-3 m, +-30 deg yaw) in one batched call; per-candidate milliseconds = median call
  time over ``--repeats`` calls / candidates (reference features are cached per frame, as in
  training use);
* rendering one view at the VPR input size with each of ``--renderers`` (fitted on the same
  training frames with ``--render-preset``): median milliseconds over ``--renders`` single-view
  calls after one warm-up.

Printed: milliseconds per view and how many times cheaper scoring is (target: >= 20x cheaper
than a nerf-h render). ``--device`` places the VPR and UE networks and the torch renderers
(OpenGL ones ignore it); timings wait for the device's work. Not a test: numbers depend on the
machine and what else runs on it.
Example::

    .venv/bin/python tools/bench_ue.py --threads 2
    .venv/bin/python tools/bench_ue.py --vpr-size default --ue-size default --renderers nerf-h
    .venv/bin/python tools/bench_ue.py --device cuda --renderers nerf-h,gaussians
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads OpenMP (see ugna/cli.py)

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from ugna.cameras import rotation_xyz_deg  # noqa: E402
from ugna.data.store import FrameStore  # noqa: E402
from ugna.devices import add_device_argument, median_seconds, resolve_device, synchronize  # noqa: E402
from ugna.ue import resolve_ue_config  # noqa: E402
from ugna.ue.train import train_ue  # noqa: E402
from ugna.run.config import resolve_config  # noqa: E402
from ugna.vpr.data import ImageCache  # noqa: E402
from ugna.vpr.model import build_model  # noqa: E402


def candidate_cameras(frames, n: int, seed: int):
    """`n` cameras around the frames of the first scene: +-3 m in x / z, +-30 deg yaw."""
    rng = np.random.default_rng(seed)
    scene = frames[0].scene
    base = [f.camera for f in frames if f.scene == scene]
    out = []
    for i in range(n):
        cam = base[i % len(base)]
        c2w = cam.c2w.copy()
        c2w[:3, 3] += c2w[:3, :3] @ np.array([rng.uniform(-3, 3), 0.0, rng.uniform(-3, 3)])
        c2w[:3, :3] = c2w[:3, :3] @ rotation_xyz_deg(np.array(0.0), np.array(rng.uniform(-30, 30)),
                                                     np.array(0.0))
        out.append(cam.with_pose(c2w))
    return out, scene


def fit_renderer(name: str, preset: str, store, frames, workdir: Path, device: torch.device):
    """(fitted renderer on `device`, fit seconds, how it was created)."""
    from ugna.errors import UgnaError
    from ugna.render import create_renderer

    how = f"create_renderer({name!r}, preset={preset!r})"
    try:
        renderer = create_renderer(name, preset=preset)
    except UgnaError:
        if name != "nerf-h":
            raise
        from backends.nerf_h import NerfHConfig, NerfHRenderer
        from ugna.presets import load_preset

        renderer = NerfHRenderer(load_preset(NerfHConfig, "renderers", preset, component=name))
        how = "backends.nerf_h.NerfHRenderer (not registered here)"
    renderer.to(device)
    t0 = time.perf_counter()
    renderer.fit(frames, store, workdir / name, progress=False)
    synchronize(device)
    return renderer, time.perf_counter() - t0, how


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", default="", help="frame store to use (default: a fresh tiny world)")
    p.add_argument("--vpr-size", default="default", help="MixVPR preset (default: %(default)s)")
    p.add_argument("--ue-size", default="default", help="UE preset (default: %(default)s)")
    p.add_argument("--ue-epochs", type=int, default=1,
                   help="UE training epochs; time per score does not depend on them "
                        "(default: %(default)s)")
    p.add_argument("--candidates", type=int, default=200,
                   help="candidates per scoring call (default: %(default)s)")
    p.add_argument("--repeats", type=int, default=5, help="timed scoring calls (default: %(default)s)")
    p.add_argument("--renderers", default="mesh,nerf-h",
                   help="comma-separated renderers to compare (default: %(default)s)")
    p.add_argument("--render-preset", default="tiny", help="renderer preset (default: %(default)s)")
    p.add_argument("--renders", type=int, default=5, help="timed single-view renders (default: %(default)s)")
    p.add_argument("--threads", type=int, default=2, help="torch threads (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the world, nets, candidates")
    add_device_argument(p)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory(prefix="bench-ue-") as tmp:
        run(args, Path(tmp))


def run(args, tmp: Path) -> None:
    data = Path(args.data) if args.data else tmp / "world"
    if not args.data:
        from ugna.data.synth import generate_world

        generate_world(data, preset="tiny", seed=args.seed, progress=False).close()
    device = resolve_device(args.device)
    torch.manual_seed(args.seed)
    vcfg = resolve_config("mixvpr", args.vpr_size).model
    vpr = build_model(vcfg, device=device)
    h, w = vcfg.image_size
    cfg = resolve_ue_config(args.ue_size, {"epochs": args.ue_epochs, "threads": args.threads,
                                           "seed": args.seed})
    with FrameStore.open(data) as store:
        frames = store.frames(split="train", synthetic=False)
        t0 = time.perf_counter()
        ue = train_ue(vpr, store, frames, cfg, tmp / "ue", ImageCache(store, (h, w)), progress=False)
        ue_train_s = time.perf_counter() - t0
        cams, scene = candidate_cameras(frames, args.candidates, args.seed)
        score_ms = 1000 * median_seconds(lambda: ue.score(cams, scene), args.repeats,
                                         device) / len(cams)
        print(f"torch {torch.__version__}, {args.threads} threads, device {device}; "
              f"world {data.name}: "
              f"{len(frames)} real training frames; VPR mixvpr/{args.vpr_size} at {h}x{w} "
              f"(features {vpr.feature_channels}x{vpr.feature_hw[0]}x{vpr.feature_hw[1]}, "
              f"{vpr.descriptor_dim}-d); UE {args.ue_size} ({args.ue_epochs} epoch(s), "
              f"{ue_train_s:.1f} s incl. labels)")
        rows = [("UE score (batched)", score_ms, f"{len(cams)} candidates per call", "")]
        for name in filter(None, args.renderers.split(",")):
            renderer, fit_s, how = fit_renderer(name.strip(), args.render_preset, store, frames, tmp,
                                                device)
            view = [cams[0].scaled(w, h)]
            ms = 1000 * median_seconds(lambda: renderer.render(view), args.renders, device)
            rows.append((f"render {name} ({args.render_preset})", ms,
                         f"1 view {w}x{h}; fit {fit_s:.0f} s; {how}", f"{ms / score_ms:,.0f}x"))
    print(f"{'method':<24}{'ms / view':>12}  {'UE is cheaper':>14}  notes")
    for method, ms, notes, ratio in rows:
        print(f"{method:<24}{ms:>12.3f}  {ratio:>14}  {notes}")


if __name__ == "__main__":
    main()

#!/usr/bin/env python
"""Does a renderer's confidence predict how well it draws a view? And is it cheap?

On an embedded-world dataset (the oracle is the ground truth), for each renderer (fitted or
loaded where `ugna train` keeps it, at ``--preset``): ``--queries`` random real training frames,
``--per-query`` candidate poses around each drawn exactly as `ugna train` draws them
(`ugna.synthesis.candidates`), rendered at ``--size`` in the query's appearance and scored
against the oracle (PSNR). Printed per renderer: the Spearman rank correlation with that PSNR
of its own `Renderer.confidence` (where it declares one), of the backend-agnostic
`pose_confidence`, of their product, and of what selection uses (`candidate_confidence`), the
own confidence's spread, and the cost per candidate of what selection uses as a share of one
render's (timed in this process side by side: one call per query's candidates for both).

Not a test: a measurement for RESULTS.md and the conformance issue. Example::

    .venv/bin/python tools/bench_confidence.py ~/.cache/ugna/world-default-seed0 \
        --renderers points mesh gaussians nerf-h nerf-o oracle --out /tmp/confidence.json
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads OpenMP (see ugna/cli.py)

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy.stats import spearmanr  # noqa: E402


def candidates(store, queries: int, per_query: int, size, seed: int):
    """[(query frame, [camera, ...])] drawn as the ugna paradigm draws them."""
    from ugna.data.positives import Thresholds
    from ugna.synthesis.candidates import sample_candidates
    from ugna.synthesis.config import CandidateConfig
    from ugna.synthesis.views import camera_at

    rng = np.random.default_rng(seed)
    real = store.frames(split="train", synthetic=False)
    centres: dict[str, list] = {}
    for f in real:
        centres.setdefault(f.scene, []).append(f.camera.center)
    pos = Thresholds.from_meta(store.meta).pos_dist
    out = []
    for i in sorted(rng.choice(len(real), size=min(queries, len(real)), replace=False)):
        q = real[int(i)]
        poses = sample_candidates(q.camera.c2w, per_query, CandidateConfig(), pos,
                                  np.asarray(centres[q.scene]), rng)
        out.append((q, [camera_at(q.camera, p, size) for p in poses]))
    return out, real


def measure(name: str, renderer, oracle, store, groups, real) -> dict:
    from ugna.metrics import psnr
    from ugna.render import Appearance
    from ugna.synthesis.selection import candidate_confidence, pose_confidence

    by_scene: dict[str, list] = {}
    for f in real:
        by_scene.setdefault(f.scene, []).append(f.camera)
    cams = [c for _, cs in groups for c in cs]
    conf, conf_s = None, float("nan")
    if renderer.spec.confidence:
        renderer.confidence(cams[:2])  # first-call set-up is not the steady cost
        t0 = time.perf_counter()
        conf = np.asarray(renderer.confidence(cams))
        conf_s = time.perf_counter() - t0
    pose = np.concatenate([pose_confidence(cs, by_scene[q.scene]) for q, cs in groups])
    t0 = time.perf_counter()  # what selection uses: `candidate_confidence`, per query's candidates
    used = np.concatenate([candidate_confidence(renderer, cs, by_scene[q.scene]) for q, cs in groups])
    used_s = time.perf_counter() - t0
    quality, render_s = [], 0.0
    for q, cs in groups:
        app = Appearance(image=store.image(q), session=q.session)
        t0 = time.perf_counter()
        rgb = renderer.render(cs, app).rgb
        render_s += time.perf_counter() - t0
        gt = oracle.render(cs, app).rgb
        quality += [min(psnr(a, b), 60.0) for a, b in zip(rgb, gt)]
    quality = np.asarray(quality)

    def rho(x):
        if x is None or np.ptp(x) == 0 or np.ptp(quality) == 0:
            return None
        return round(float(spearmanr(x, quality)[0]), 3)

    return {"renderer": name, "candidates": len(cams),
            "psnr_median": round(float(np.median(quality)), 2),
            "rho_confidence": rho(conf), "rho_pose": rho(pose),
            "rho_product": None if conf is None else rho(conf * pose),
            "rho_used": rho(used), "used_ms": round(1000 * used_s / len(cams), 3),
            "confidence_mean": None if conf is None else round(float(conf.mean()), 3),
            "confidence_std": None if conf is None else round(float(conf.std()), 3),
            "confidence_ms": round(1000 * conf_s / len(cams), 3),
            "render_ms": round(1000 * render_s / len(cams), 2),
            "cost_share": round(used_s / render_s, 4)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data", type=Path, help="an embedded-world dataset (ugna data synth)")
    ap.add_argument("--renderers", nargs="+", default=["points", "mesh", "gaussians", "nerf-h",
                                                         "nerf-o", "oracle"])
    ap.add_argument("--preset", default="default", help="renderer preset (default: default)")
    ap.add_argument("--queries", type=int, default=10, help="training frames (default 10)")
    ap.add_argument("--per-query", type=int, default=20, help="candidates each (default 20)")
    ap.add_argument("--size", type=int, nargs=2, default=[48, 64], metavar=("H", "W"),
                    help="render size (default: the claims runs' 48 64)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, help="write the rows as JSON here")
    args = ap.parse_args()

    from dataclasses import replace

    from ugna.data.store import FrameStore
    from ugna.render import fit_or_load
    from ugna.run.config import resolve_config
    from ugna.run.pipeline import quality_oracle, renderer_cache_dir

    cfg = resolve_config("mixvpr", "default", overrides={"data": str(args.data)})
    rows = []
    with FrameStore.open(args.data) as store:
        oracle = quality_oracle(cfg, store)
        if oracle is None:
            raise SystemExit(f"{args.data}: not an embedded world (no world/): no ground truth")
        groups, real = candidates(store, args.queries, args.per_query, tuple(args.size),
                                  args.seed)
        for name in args.renderers:
            rcfg = replace(cfg, synthesis=replace(cfg.synthesis, renderer=name,
                                                  renderer_preset=args.preset))
            renderer = fit_or_load(name, store, renderer_cache_dir(rcfg), args.preset,
                                   progress=True, device="cpu")[0]
            rows.append(measure(name, renderer, oracle, store, groups, real))
            print(json.dumps(rows[-1]), flush=True)
    print(f"\nCPU: {platform.processor() or platform.machine()}; {args.data}, preset "
          f"{args.preset}, {args.queries} x {args.per_query} candidates at {args.size}")
    print("| renderer | PSNR median | rho(own, PSNR) | rho(pose, PSNR) | rho(own x pose, PSNR) | "
          "rho(used, PSNR) | own mean +- std | own ms | used ms | render ms | used / render |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        spread = ("-" if r["confidence_mean"] is None
                  else f"{r['confidence_mean']} +- {r['confidence_std']}")
        print(f"| {r['renderer']} | {r['psnr_median']} | {r['rho_confidence']} | "
              f"{r['rho_pose']} | {r['rho_product']} | {r['rho_used']} | {spread} | "
              f"{r['confidence_ms']} | {r['used_ms']} | {r['render_ms']} | {r['cost_share']} |")
    if args.out:
        args.out.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()

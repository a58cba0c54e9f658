#!/usr/bin/env python
"""Benchmark synthesis backends side by side: held-out PSNR after each backend's default fit,
fit seconds, fit iterations/s, and render ms per 96x128 and 224x224 frame, in one run.

    .venv/bin/python tools/bench_backends.py --data DATA [--data DATA ...]
        [--renderers gaussians,points,nerf-h] [--preset default] [--max-frames 24]
        [--renderer-dir NAME=DIR ...] [--out runs/bench-backends] [--device auto]

For each dataset this runs `ugna psnr` (`ugna.render_eval.evaluate_renderers`: fits or loads
each backend on the real train frames into OUT/<data name>/<renderer>, scores the held-out
split beside the flat and nearest-training-image baselines, writes that report and sheet), then
times renders of the first held-out cameras scaled to 96x128 and 224x224 (one warm-up render,
then the mean of up to 8) and reads the fit's own record of iterations (Gaussian iterations,
NeRF steps) and seconds. `--renderer-dir NAME=DIR` loads an existing fit of NAME on the same
data and preset (e.g. the one `ugna train` cached) instead of fitting into OUT again.

Prints one markdown table (rows: dataset x backend) and writes OUT/bench.json. Timings depend on
the machine and its load: compare rows of the same run only.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads OpenMP (see ugna/cli.py)

import argparse
import json
import time
from pathlib import Path

from ugna.data.store import FrameStore
from ugna.devices import add_device_argument
from ugna.render import fitted_info, load_fitted
from ugna.render_eval import EvalOptions, evaluate_renderers, heldout_frames

SIZES = ((96, 128), (224, 224))
TIMED_FRAMES = 8


def render_ms(renderer, cameras: list, height: int, width: int) -> float:
    """Mean wall milliseconds of one render at (height, width), after a warm-up render."""
    cams = [c.scaled(width, height) for c in cameras]
    renderer.render(cams[:1])
    t0 = time.perf_counter()
    for c in cams:
        renderer.render([c])
    return 1000 * (time.perf_counter() - t0) / len(cams)


def fit_rate(info: dict) -> tuple[int | None, float | None]:
    """(iterations, iterations per second) over the scenes of a fit record, where it counts
    them (Gaussian `iterations`, NeRF `steps`); (None, None) for reconstructions."""
    scenes = (info.get("details") or {}).get("scenes") or {}
    its = [s.get("iterations", s.get("steps")) for s in scenes.values()]
    secs = [s.get("seconds") for s in scenes.values()]
    if not scenes or any(i is None for i in its) or any(s is None for s in secs) or not sum(secs):
        return None, None
    return int(sum(its)), sum(its) / sum(secs)


def bench_dataset(data: Path, names: list[str], out: Path, opts: EvalOptions,
                  links: dict[str, Path]) -> list[dict]:
    out.mkdir(parents=True, exist_ok=True)
    for name, src in links.items():
        dst = out / name
        if name in names and not dst.exists():
            dst.symlink_to(Path(src).resolve(), target_is_directory=True)
    rows, _ = evaluate_renderers(names, data, out, opts, progress=False)
    with FrameStore.open(data) as store:
        cameras = [f.camera for f in heldout_frames(store, opts.split, TIMED_FRAMES)]
    result = []
    for row in rows:
        entry = {"data": data.name, **{k: row[k] for k in ("renderer", "PSNR", "SSIM", "fit s")}}
        name = row["renderer"]
        if name in names and fitted_info(out / name):
            renderer = load_fitted(out / name)
            its, rate = fit_rate(fitted_info(out / name))
            entry.update({"iterations": its, "it/s": rate})
            for h, w in SIZES:
                entry[f"ms {h}x{w}"] = render_ms(renderer, cameras, h, w)
        result.append(entry)
    return result


def markdown(rows: list[dict]) -> str:
    cols = ["data", "renderer", "PSNR", "SSIM", "fit s", "iterations", "it/s", "ms 96x128", "ms 224x224"]

    def cell(v):
        if v is None:
            return ""
        return f"{v:.2f}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(cell(r.get(c)) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, action="append", required=True,
                    help="a frame store (repeatable); its `test` split is held out")
    ap.add_argument("--renderers", default="gaussians,points,nerf-h",
                    help="comma-separated backends (default: %(default)s)")
    ap.add_argument("--preset", default="default", help="renderer preset (default: %(default)s)")
    ap.add_argument("--max-frames", type=int, default=24,
                    help="held-out frames scored per dataset, evenly spread (default: %(default)s)")
    ap.add_argument("--renderer-dir", action="append", default=[], metavar="NAME=DIR",
                    help="use this existing fit of NAME (only with a single --data)")
    ap.add_argument("--out", type=Path, default=Path("runs/bench-backends"))
    add_device_argument(ap)
    args = ap.parse_args()
    names = [n for n in args.renderers.split(",") if n]
    links = dict(s.split("=", 1) for s in args.renderer_dir)
    if links and len(args.data) != 1:
        ap.error("--renderer-dir needs exactly one --data")
    opts = EvalOptions(max_frames=args.max_frames, preset=args.preset, device=args.device)
    rows = []
    for data in args.data:
        rows += bench_dataset(data, names, args.out / data.name, opts,
                              {k: Path(v) for k, v in links.items()})
        print(markdown(rows), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench.json").write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()

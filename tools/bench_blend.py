"""Render time of `mesh` / `points` with `colour: vertex` against `colour: blend`, side by side.

    .venv/bin/python tools/bench_blend.py FITTED DATA [--views 8] [--repeats 3]

FITTED is a saved mesh or points fit (`ugna fit`, or a `ugna psnr` output's `mesh/` / `points/`)
and DATA its store. Both colourings render the same held-out cameras (the ``test`` split, evenly
spread, at most --views) at 96 x 128 (the loop's size), 224 x 224 and the capture's own size, in
alternating rounds so that load on the machine hits both alike; the source-depth cache is
warmed before timing (it is built once per fit). Prints one line per size with ms per view for
each colouring and their ratio, and the CPU it ran on.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import time

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402

from backends.mesh.renderer import texture_views  # noqa: E402
from backends.nerf.precision import cpu_identity  # noqa: E402
from ugna.data.store import FrameStore  # noqa: E402
from ugna.render import load_fitted  # noqa: E402


def colourings(fitted: str, store: FrameStore) -> dict:
    """The fit twice: as saved with `colour: vertex`, and with `colour: blend`."""
    out = {}
    train = store.frames(split="train", synthetic=False)
    for colour in ("vertex", "blend"):
        r = load_fitted(fitted)
        r.config = dataclasses.replace(r.config, colour=colour)
        r._raster, r._source_depths = None, {}
        r.textures = texture_views(train, store, r.config) if colour == "blend" else None
        out[colour] = r
    return out


def time_views(r, cams, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for c in cams:
            r.render([c])
        best = min(best, (time.perf_counter() - t0) / len(cams))
    return best * 1000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("fitted", help="a saved mesh or points fit")
    ap.add_argument("data", help="its dataset store")
    ap.add_argument("--views", type=int, default=8, help="held-out cameras to render")
    ap.add_argument("--repeats", type=int, default=3, help="timed rounds (the best is kept)")
    args = ap.parse_args()
    with FrameStore.open(args.data) as store:
        frames = store.frames(split="test", synthetic=False) or store.frames(synthetic=False)
        idx = np.linspace(0, len(frames) - 1, min(args.views, len(frames))).round().astype(int)
        base = [frames[i].camera for i in idx]
        rs = colourings(args.fitted, store)
        print(f"{args.fitted}: {rs['vertex'].spec.name}, {len(base)} views, "
              f"CPU {cpu_identity()[0]}, {os.cpu_count()} cores")
        full = (base[0].height, base[0].width)
        for h, w in ((96, 128), (224, 224), full):
            cams = [c.scaled(w, h) for c in base]
            for r in rs.values():  # warm: GL context, source depths at this size
                r.render(cams[:1])
            ms = {k: [] for k in rs}
            for _ in range(args.repeats):  # alternate rounds
                for k, r in rs.items():
                    ms[k].append(time_views(r, cams, 1))
            v, b = min(ms["vertex"]), min(ms["blend"])
            print(f"  {w:>4} x {h:<4} vertex {v:8.1f} ms/view   blend {b:8.1f} ms/view   "
                  f"blend/vertex {b / v:6.1f}x", flush=True)


if __name__ == "__main__":
    main()

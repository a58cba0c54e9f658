"""`ugna data info`: what a frame store holds, as text (and optionally a top-down plot)."""
from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from ugna.data.frame import ROLES, SPLITS
from ugna.data.positives import Thresholds, positives
from ugna.data.store import FrameStore


def dataset_summary(store: FrameStore) -> dict:
    """Plain-data summary: counts, sizes, extent, positives per query (per split)."""
    frames = store.frames()
    meta = store.meta
    counts = Counter((f.split, f.role, f.session, f.synthetic) for f in frames)
    sizes = Counter(f"{f.camera.width}x{f.camera.height}" for f in frames)
    extent = {}
    for scene in sorted({f.scene for f in frames}):
        c = np.array([f.camera.center for f in frames if f.scene == scene])
        lo, hi = c.min(0), c.max(0)
        extent[scene] = {"min": lo.tolist(), "max": hi.tolist(), "size": (hi - lo).tolist()}
    out = {"root": str(store.root), "format": meta.get("format"), "frames": len(frames),
           "counts": [{"split": s, "role": r, "session": ses, "synthetic": syn, "frames": n}
                      for (s, r, ses, syn), n in sorted(counts.items())],
           "image_sizes": dict(sizes), "extent": extent, "positives": {}}
    try:
        th = Thresholds.from_meta(meta)
    except KeyError:
        return out
    out["thresholds"] = th.describe()
    for split in SPLITS:
        q = [f for f in frames if f.split == split and f.role == "query" and not f.synthetic]
        db = [f for f in frames if f.split == split and f.role == "database"]
        if not q:
            continue
        n = np.array([len(p) for p in positives(q, db, th)])
        out["positives"][split] = {"queries": len(q), "database": len(db), "min": int(n.min()),
                                   "median": float(np.median(n)), "max": int(n.max()),
                                   "without_positive": int((n == 0).sum())}
    return out


POSITIONS_ONLY = "position"
"""Store meta ``poses`` of a store with camera positions but no 6-DoF poses (a VPR folder)."""

LAYOUT_HINT = ("re-import it without --split rules (the default layout carves val and test "
               "from train) or with rules that give every split places seen twice, e.g. "
               "`--split val=every:6:1 --split test=every:6:3` (`ugna data import --help`; "
               "`ugna data info DST` shows the result)")
"""What fixes a store that cannot be trained and evaluated: the import options that give it
the splits it lacks."""


def layout_problem(store: FrameStore) -> str | None:
    """Why a VPR network cannot be trained and evaluated on `store`, or None: `ugna train`
    needs real ``train`` frames of both roles (queries and database), and ``val`` (early
    stopping) and ``test`` splits each with database and query frames, at least one query of
    each split having a positive within the store's thresholds."""
    frames = store.frames(synthetic=False)
    try:
        th = Thresholds.from_meta(store.meta)
    except KeyError as e:
        return f"its manifest states no positive thresholds ({e.args[0]!r} missing)"
    for split in ("train", "val", "test"):
        q = [f for f in frames if f.split == split and f.role == "query"]
        db = [f for f in frames if f.split == split and f.role == "database"]
        if not q or not db:
            return (f"split {split!r} has {len(db)} database and {len(q)} query frames; "
                    "training and evaluation need both in train, val and test")
        if not any(len(p) for p in positives(q, db, th)):
            return (f"no query of split {split!r} has a positive ({th.describe()}): its "
                    "database frames are all too far away or turned")
    return None


def format_summary(s: dict) -> str:
    lines = [f"{s['root']}  (format: {s['format']}, {s['frames']} frames)", "",
             f"{'split':<6} {'role':<9} {'session':<24} {'kind':<9} {'frames':>6}"]
    for c in s["counts"]:
        kind = "synthetic" if c["synthetic"] else "real"
        lines.append(f"{c['split']:<6} {c['role']:<9} {c['session']:<24} {kind:<9} {c['frames']:>6}")
    lines += ["", "image sizes: " + ", ".join(f"{k} ({v})" for k, v in s["image_sizes"].items())]
    lines.append("spatial extent of camera centres (x, y, z):")
    for scene, e in s["extent"].items():
        size = " x ".join(f"{v:.2f}" for v in e["size"])
        lo = ", ".join(f"{v:.2f}" for v in e["min"])
        lines.append(f"  {scene}: {size}  (min {lo})")
    if "thresholds" not in s:
        lines.append("no VPR thresholds set (pos_dist): positives not computed")
        return "\n".join(lines)
    lines += ["", f"positives per query ({s['thresholds']}):"]
    for split, p in s["positives"].items():
        lines.append(f"  {split}: {p['queries']} queries vs {p['database']} database; "
                     f"min {p['min']}, median {p['median']:g}, max {p['max']}; "
                     f"{p['without_positive']} without a positive")
    if not s["positives"]:
        lines.append("  (no queries)")
    return "\n".join(lines)


def plot_trajectories(store: FrameStore, out: Path) -> Path:
    """Top-down (x, y) plot of camera centres and viewing directions, one panel per scene."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frames = store.frames()
    scenes = sorted({f.scene for f in frames})
    fig, axes = plt.subplots(1, len(scenes), figsize=(5 * len(scenes), 5), squeeze=False)
    colours = {(s, r): plt.cm.tab10(i) for i, (s, r) in enumerate((s, r) for s in SPLITS for r in ROLES)}
    for ax, scene in zip(axes[0], scenes):
        pts = np.array([f.camera.center for f in frames if f.scene == scene])
        arrow = 0.04 * max(float(np.ptp(pts[:, :2], axis=0).max()), 1e-6)  # world units
        for (split, role), col in colours.items():
            fs = [f for f in frames if f.scene == scene and f.split == split and f.role == role]
            if not fs:
                continue
            c = np.array([f.camera.center for f in fs])
            d = np.array([f.camera.forward for f in fs])
            ax.quiver(c[:, 0], c[:, 1], d[:, 0], d[:, 1], color=col, width=0.004,
                      angles="xy", scale_units="xy", scale=1.0 / arrow, label=f"{split}/{role} ({len(fs)})")
        ax.set_title(f"{scene} (top view, x-y)")
        ax.set_aspect("equal")
        ax.legend(fontsize=7)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out

"""Figures written as PNG with matplotlib's Agg backend (no display needed)."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def image_sheet(columns: dict[str, list], out: Path, title: str = "") -> Path:
    """A grid: one column per entry of `columns` (e.g. the real image, each backend), one row
    per view. An entry is an image [H, W, 3] or (image, PSNR dB or None): the PSNR is written
    on the image (the paper's Fig. 5, `ugna report`'s rendering sheet)."""
    plt = _pyplot()
    names = list(columns)
    rows = max(len(v) for v in columns.values())
    first = next(iter(columns.values()))[0]
    h, w = (first[0] if isinstance(first, tuple) else first).shape[:2]
    fig, axes = plt.subplots(rows, len(names), figsize=(2.0 * len(names) * w / h, 2.0 * rows + 0.3),
                             squeeze=False)
    for j, name in enumerate(names):
        for i in range(rows):
            ax = axes[i][j]
            ax.axis("off")
            if i < len(columns[name]):
                img, value = (columns[name][i] if isinstance(columns[name][i], tuple)
                              else (columns[name][i], None))
                ax.imshow(img)
                if value is not None:
                    ax.text(0.02, 0.04, f"{value:.1f} dB", transform=ax.transAxes, fontsize=7,
                            color="white", bbox={"facecolor": "black", "alpha": 0.6, "pad": 1})
            if i == 0:
                ax.set_title(name, fontsize=9)
    return _save(fig, out, title)


def _save(fig, path: Path, title: str = "") -> Path:
    """Title, tight layout, PNG at 100 dpi, figure closed."""
    import matplotlib.pyplot as plt

    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def plot_recall(result: dict, path: Path) -> Path:
    """Recall@N curves (N = 1..20) per query group, thresholds in the title (PNG, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    ns = np.arange(1, len(next(iter(result["groups"].values()))["curve"]) + 1)
    for name, g in result["groups"].items():
        ax.plot(ns, g["curve"], marker="o", ms=3, label=f"{name} ({g['queries']} queries)")
    ax.set_xlabel("N")
    ax.set_ylabel("Recall@N (%)")
    ax.set_xticks([1, 5, 10, 15, 20])
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    title = result.get("title", f"{result['split']} split")
    ax.set_title(f"{title}\n{result['thresholds']['text']}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_recall_rows(curves: dict[str, tuple[np.ndarray, np.ndarray, int]], path: Path,
                     title: str = "") -> Path:
    """Recall@N (N = 1..20) of every row: the mean over its seeds with a +-1 std band
    (`curves`: label -> (mean [20], std [20], seeds)); the paper's Fig. 3."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.0, 4.2))
    for i, (label, (mean, std, n)) in enumerate(curves.items()):
        ns = np.arange(1, len(mean) + 1)
        ax.plot(ns, mean, marker="o", ms=2.5, lw=1.2, color=f"C{i % 10}", label=f"{label} ({n})")
        ax.fill_between(ns, mean - std, mean + std, color=f"C{i % 10}", alpha=0.12, lw=0)
    ax.set_xlabel("N")
    ax.set_ylabel("test Recall@N (%)")
    ax.set_xticks([1, 5, 10, 15, 20])
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2, title="row (seeds)", title_fontsize=7)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def retrieval_sheet(queries: list[np.ndarray], columns: dict[str, list[tuple[np.ndarray, bool]]],
                    path: Path, title: str = "") -> Path:
    """The paper's Fig. 4: one line per query (its image framed in blue), then each row's
    top-1 database image framed green when it is a positive, red when not."""
    plt = _pyplot()
    names = list(columns)
    h, w = queries[0].shape[:2]
    fig, axes = plt.subplots(len(queries), 1 + len(names), squeeze=False,
                             figsize=(1.7 * (1 + len(names)) * w / h, 1.7 * len(queries) + 0.4))
    for i, q in enumerate(queries):
        cells = [("query", q, "#1f5fd6")] + [(n, *_hit(columns[n][i])) for n in names]
        for j, (name, img, colour) in enumerate(cells):
            ax = axes[i][j]
            ax.imshow(img)
            ax.set_xticks([])
            ax.set_yticks([])
            for side in ax.spines.values():
                side.set_edgecolor(colour)
                side.set_linewidth(3)
            if i == 0:
                ax.set_title(name, fontsize=7)
    return _save(fig, path, title)


def _hit(item: tuple[np.ndarray, bool]) -> tuple[np.ndarray, str]:
    img, correct = item
    return img, "#1a9e3a" if correct else "#d62728"


def pose_map(scenes: dict[str, dict[str, np.ndarray]], path: Path, title: str = "") -> Path:
    """Top-down map per scene (x, y of camera centres): the real training poses (grey), the
    failing queries views were made for (black crosses) and the chosen candidates coloured by
    their uncertainty. `scenes`: name -> {"real": [N, 3], "failing": [F, 3], "chosen": [C, 3],
    "uncertainty": [C] (NaN where the selection had none)}."""
    plt = _pyplot()
    names = list(scenes)
    fig, axes = plt.subplots(1, len(names), squeeze=False, figsize=(3.0 * len(names), 3.6))
    sc = None
    unc_all = np.concatenate([s["uncertainty"] for s in scenes.values()] or [np.zeros(0)])
    finite = unc_all[np.isfinite(unc_all)]
    vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    for ax, name in zip(axes[0], names):
        s = scenes[name]
        ax.scatter(s["real"][:, 0], s["real"][:, 1], s=5, c="0.7", label="real training poses")
        u = s["uncertainty"]
        if len(s["chosen"]):
            ok = np.isfinite(u)
            if (~ok).any():
                ax.scatter(s["chosen"][~ok, 0], s["chosen"][~ok, 1], s=9, c="C0",
                           label="chosen (no uncertainty)")
            if ok.any():
                sc = ax.scatter(s["chosen"][ok, 0], s["chosen"][ok, 1], s=9, c=u[ok],
                                cmap="viridis", vmin=vmin, vmax=vmax, label="chosen candidates")
        if len(s["failing"]):
            ax.scatter(s["failing"][:, 0], s["failing"][:, 1], s=22, marker="x", c="k", lw=0.8,
                       label="failing queries")
        ax.set_title(name, fontsize=8)
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=6)
    axes[0][0].legend(fontsize=6, loc="best")
    if sc is not None:
        fig.colorbar(sc, ax=list(axes[0]), shrink=0.8, label="UE uncertainty")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def plot_validation(path: Path, curves: dict[str, list[list[tuple[int, float]]]],
                    title: str) -> Path | None:
    """Validation Recall@1 per epoch of every run (one colour per row, one line per seed), so a
    reader sees whether the schedule let each row converge."""
    if not any(curves.values()):
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    for i, (label, runs) in enumerate(curves.items()):
        for k, pts in enumerate(r for r in runs if r):
            x, y = zip(*pts)
            ax.plot(x, y, color=f"C{i % 10}", lw=1, alpha=0.8, label=label if k == 0 else None)
    ax.set_xlabel("epoch")
    ax.set_ylabel("validation Recall@1 (%)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)

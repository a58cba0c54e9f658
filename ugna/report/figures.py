"""Figures written as PNG with matplotlib's Agg backend (no display needed)."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def image_sheet(columns: dict[str, list[np.ndarray]], out: Path, title: str = "") -> Path:
    """A grid: one column per entry of `columns` (e.g. ground truth, each backend), one row per view."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(columns)
    rows = max(len(v) for v in columns.values())
    h, w = next(iter(columns.values()))[0].shape[:2]
    fig, axes = plt.subplots(rows, len(names), figsize=(2.2 * len(names) * w / h, 2.2 * rows),
                             squeeze=False)
    for j, name in enumerate(names):
        for i in range(rows):
            ax = axes[i][j]
            ax.axis("off")
            if i < len(columns[name]):
                ax.imshow(columns[name][i])
            if i == 0:
                ax.set_title(name, fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return Path(out)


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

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

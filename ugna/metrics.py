"""Image-quality metrics (PSNR, SSIM) and retrieval metrics (Recall@N).

Images are uint8 RGB [H, W, 3] (or float in [0, 1] with `data_range=1`).
"""
from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter


def psnr(a: np.ndarray, b: np.ndarray, data_range: float = 255.0) -> float:
    """Peak signal-to-noise ratio in dB over all pixels and channels (inf when identical)."""
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(data_range ** 2 / mse)


def ssim(a: np.ndarray, b: np.ndarray, data_range: float = 255.0, sigma: float = 1.5) -> float:
    """Structural similarity (Wang et al. 2004): Gaussian window sigma 1.5 (11x11), K1 0.01,
    K2 0.03, population covariances, mean over channels, borders of half a window excluded —
    the settings of scikit-image's ``gaussian_weights=True`` path (checked in the tests)."""
    x = np.asarray(a, np.float64)
    y = np.asarray(b, np.float64)
    if x.shape != y.shape:
        raise ValueError(f"ssim: shapes differ {x.shape} vs {y.shape}")
    if x.ndim == 2:
        x, y = x[..., None], y[..., None]
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    truncate = 3.5
    pad = int(truncate * sigma + 0.5)
    vals = []
    for ch in range(x.shape[-1]):
        xc, yc = x[..., ch], y[..., ch]
        filt = lambda im: gaussian_filter(im, sigma=sigma, truncate=truncate, mode="reflect")  # noqa: E731
        mx, my = filt(xc), filt(yc)
        vx, vy, cxy = filt(xc * xc) - mx * mx, filt(yc * yc) - my * my, filt(xc * yc) - mx * my
        s = ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
        vals.append(s[pad:-pad or None, pad:-pad or None].mean())
    return float(np.mean(vals))


RECALL_NS: tuple[int, ...] = (1, 5, 10, 20)
"""The N of Recall@N reported everywhere (as the common VPR evaluation harness)."""


def recall_at_n(ranked: np.ndarray, positives: list[np.ndarray],
                ns: tuple[int, ...] = RECALL_NS) -> dict[int, float]:
    """Recall@N x 100: the share of queries with a positive among their first N retrievals.

    `ranked`: int [Q, K], database indices per query, nearest first (K may be < N: then the
    first K count). `positives`: per query, the database indices of its positives (a query
    without any counts as a miss).
    """
    ranked = np.asarray(ranked)
    if len(positives) != len(ranked):
        raise ValueError(f"{len(ranked)} rankings but {len(positives)} positive lists")
    if len(ranked) == 0:
        return {n: float("nan") for n in ns}
    first_hit = np.full(len(ranked), np.inf)
    for q, (row, pos) in enumerate(zip(ranked, positives)):
        hits = np.flatnonzero(np.isin(row, pos))
        if hits.size:
            first_hit[q] = hits[0]
    return {n: float(100.0 * np.mean(first_hit < n)) for n in ns}


def chance_recall_at_n(n_positives: np.ndarray, n_database: int,
                       ns: tuple[int, ...] = RECALL_NS) -> dict[int, float]:
    """Expected Recall@N x 100 of a uniformly random ranking (the floor a network must beat).

    For one query with P positives among M database frames: 1 - C(M-P, N) / C(M, N).
    """
    p = np.asarray(n_positives, dtype=np.float64)
    out = {}
    for n in ns:
        miss = np.ones_like(p)
        for i in range(min(n, n_database)):
            miss *= np.clip((n_database - p - i) / (n_database - i), 0.0, 1.0)
        out[n] = float(100.0 * np.mean(1.0 - miss)) if p.size else float("nan")
    return out

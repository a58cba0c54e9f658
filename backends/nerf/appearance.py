"""DFNet's histogram-assisted appearance: image -> luminance histogram -> embedding codes.

The histogram: luminance ``Y = 0.299 R + 0.587 G + 0.114 B`` of the image in [0, 1], `bins`
equal bins over [0, 1] (1.0 falls in the last), each bin's share as a **rounded integer
percentage**. Each percentage indexes a shared ``Embedding(vocab, app_per_bin)`` table (the
concatenation over bins is the appearance code: 10 x 5 = 50-d) and a shared
``Embedding(vocab, transient_per_bin)`` table (10 x 2 = 20-d transient code).

One addition to DFNet, stated here: table rows that no training histogram used are still at
their random initialisation after training, so an unseen percentage would pick a random
code. `HistogramCodes.infill_unused` sets each unused row by linear interpolation between the
nearest used rows (percentages are ordered, neighbouring ones mean similar images; rows past
the ends copy the end row), so a novel histogram maps to a blend of known appearances.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

LUMA = np.array([0.299, 0.587, 0.114])


def luminance_histogram(image: np.ndarray, bins: int = 10) -> np.ndarray:
    """image uint8 [H, W, 3] RGB -> int64 [bins]: rounded percentage of pixels per luminance bin."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[-1] != 3:
        raise ValueError(f"expected an RGB image [H, W, 3], got shape {img.shape}")
    y = (img.reshape(-1, 3).astype(np.float64) / 255.0) @ LUMA  # [H*W] in [0, 1]
    idx = np.clip((y * bins).astype(np.int64), 0, bins - 1)
    counts = np.bincount(idx, minlength=bins)
    return np.rint(100.0 * counts / max(len(y), 1)).astype(np.int64)


class HistogramCodes(nn.Module):
    """The two embedding tables indexed by histogram percentages."""

    def __init__(self, bins: int, vocab: int, app_per_bin: int, transient_per_bin: int):
        super().__init__()
        self.bins, self.vocab = bins, vocab
        self.appearance = nn.Embedding(vocab, app_per_bin)
        self.transient = nn.Embedding(vocab, transient_per_bin)

    @property
    def app_dim(self) -> int:
        return self.bins * self.appearance.embedding_dim

    @property
    def transient_dim(self) -> int:
        return self.bins * self.transient.embedding_dim

    def indices(self, histograms: np.ndarray) -> torch.Tensor:
        """int percentages [B, bins] -> long table indices [B, bins] (clamped into the vocab)."""
        return torch.as_tensor(np.clip(histograms, 0, self.vocab - 1), dtype=torch.long,
                               device=self.appearance.weight.device)

    def forward(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """idx [B, bins] long -> appearance codes [B, app_dim], transient codes [B, transient_dim]."""
        return self.appearance(idx).flatten(1), self.transient(idx).flatten(1)

    @torch.no_grad()
    def infill_unused(self, used: torch.Tensor) -> None:
        """Set rows not in `used` (long [K] row indices) by interpolating the used rows."""
        rows = torch.unique(used.flatten())
        if rows.numel() == 0:
            return
        for table in (self.appearance.weight, self.transient.weight):  # [vocab, E]
            table.copy_(_interpolate_rows(table, rows))


def _interpolate_rows(table: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """table [V, E] with rows outside sorted `rows` [K] replaced by linear interpolation."""
    v = table.shape[0]
    pos = torch.arange(v, dtype=torch.float32, device=table.device)
    idx = torch.searchsorted(rows, torch.arange(v, device=table.device))  # [V] first used >= pos
    lo, hi = (idx - 1).clamp_min(0), idx.clamp_max(rows.numel() - 1)
    r_lo, r_hi = rows[lo].float(), rows[hi].float()
    frac = torch.where(r_hi > r_lo, (pos - r_lo) / (r_hi - r_lo).clamp_min(1e-8),
                       torch.zeros_like(pos)).clamp(0, 1)[:, None]
    out = table[rows[lo]] * (1 - frac) + table[rows[hi]] * frac
    keep = torch.zeros(v, dtype=torch.bool, device=table.device)
    keep[rows] = True
    return torch.where(keep[:, None], table, out)
